"""Baseline controllers (the Controller seam), shared by the evaluation, the dataset generator and
``forgerl simulate``; built by name and keyword arguments through ``forgerl.registry.CONTROLLERS``.

- ``ConstantStrainRate``: holds the global strain rate at 0.0013 1/s (SPEC §7's 615 s reference).
- ``ConstantVelocity``: one die velocity for the whole stroke (an open-loop program of ``forgerl simulate``).
- ``FixedProfileController``: the paper's open-loop acceleration profile (cylinder logistic, bone with reset, SPEC §3).
- ``PID`` on the measurable stress estimate σ̂ = F/A(d), A from volume conservation (``stress="estimate"``):
  what a press with a load cell and a stroke sensor can run.
- ``PID`` on the element stress σ itself (``stress="element"``, name ``privileged-pid``): no press can
  measure σ, so this is a **privileged best-case reference**, flagged ``privileged = True`` and reported
  as such in every table and figure.

The PIDs act on the logarithm of the global strain rate. The flow stress follows σ ∝ ε̇^m (m ≈ 0.5 on
this material), so ln σ is close to linear in ln ε̇ and one set of gains works from 0.0013 to 0.05 1/s
and on both geometries, where gains on the velocity itself would have to be scheduled. With the relative
error e_k = (σ_goal − s_k)/σ_goal (s = σ̂ or σ), the velocity form

    ln ε̇_{k+1} = ln ε̇_k + Kp·(e_k − e_{k−1}) + Ki·e_k + Kd·(e_k − 2e_{k−1} + e_{k−2})

is anchored to the strain rate the press actually ran (v_k/h_k), so the press limit on |Δv| cannot wind
the integral up. The new velocity is ε̇_{k+1} times the mid-interval height, always > 0; clipping a
slow-down to the press limit only makes it smaller, so the PID never stops or reverses the press.

Tuning (done once, ``tune_pid``): on the cylinder with the homogeneous process
(``forgerl.material.homogeneous``) and the material model without roughness (``base_surface``) at the median
scale λ = 1.115 (where the goal stress is defined) and the two ends of the training range (0.95, 1.28),
the grid ``PID_TUNING_GRID`` (Kp ∈ {0, 0.5, 1, 2, 3}, Ki ∈ {0.1, 0.3, 0.5, 1}, Kd ∈ {0, 0.25}) is ranked
by the mean episode reward over the three surfaces (the paper's reward, SPEC §5), ties broken by the
smaller total variation of the die velocity. Results: σ̂ PID Kp = 1, Ki = 0.3, Kd = 0 (mean reward 703,
about 3 per plastic interval); privileged σ PID Kp = 1, Ki = 1, Kd = 0 (700). A derivative term only adds
velocity variation. The same gains serve the bone: on the homogeneous bone the privileged PID scores 950,
while the σ̂ PID cannot hold the bone with any gain of the grid (−1822 at best, −2792 with the tuned
gains, measured with the bone's A(d) over the FE part's whole section, transitions included): F/A(d) averages
the softened bases with the less-strained transitions (and, once it touches, the fresh shaft), so holding σ̂
at 61 MPa puts the base below the band before the shaft contact and drives the shaft, which then sets σ,
into the −30 zone after it. That is a property of the measurable estimate,
not of the gains. No PID anticipates the shaft: both overshoot when it is reached (max σ ≈ 110 … 130 MPa on
the homogeneous bone), which the fixed profile's reset avoids by slowing down beforehand.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from forgerl.errors import InputError
from forgerl.limits import check_program_velocity
from forgerl.process import (
    CONTROL_INTERVAL_S,
    GOAL_STRESS_MPA,
    INITIAL_STRAIN_RATE,
    Geometry,
    Measurement,
    PressMeasurement,
)

if TYPE_CHECKING:
    from forgerl.material.profiles import FixedProfile


def _mid_interval_height_mm(geometry: Geometry, m: PressMeasurement) -> float:
    """Half-height (mm) half an interval ahead at the current velocity: the height the next interval's
    strain rate is computed on."""
    return geometry.half_height_mm - m.displacement_mm - 0.5 * m.die_velocity_mm_s * CONTROL_INTERVAL_S


def constant_rate_velocity_mm_s(geometry: Geometry, displacement_mm: float, rate_per_s: float) -> float:
    """The die velocity (mm/s) that runs one control interval from this displacement (mm) at the global true
    strain rate ``rate_per_s`` (1/s): v = ε̇·(h − v·Δt/2), i.e. v = ε̇·h / (1 + ε̇·Δt/2) with h = H − d, so the
    rate is that of the interval's mid-height, exact to second order in ε̇·Δt: the one constant-rate rule."""
    height = geometry.half_height_mm - displacement_mm
    return rate_per_s * height / (1.0 + 0.5 * rate_per_s * CONTROL_INTERVAL_S)


def _positive(name: str, value: float) -> float:
    """A controller argument that must be a finite number > 0; InputError naming it otherwise."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise InputError(f"{name} {value!r} is not allowed; it must be a finite number > 0")
    return float(value)


class ConstantStrainRate:
    """Keeps the global strain rate at ``rate_per_s`` (``constant_rate_velocity_mm_s``).

    :param rate_per_s: global true strain rate (1/s, > 0); the paper's 0.0013 1/s by default.
    """

    privileged = False

    def __init__(self, rate_per_s: float = INITIAL_STRAIN_RATE) -> None:
        self.name = "constant-rate"
        self.rate_per_s = _positive("rate_per_s", rate_per_s)
        self._geometry: Geometry | None = None

    def reset(self, geometry: Geometry) -> None:
        self._geometry = geometry

    def act(self, history: Sequence[PressMeasurement]) -> float:
        assert self._geometry is not None, "reset() first"
        m = history[-1]
        return constant_rate_velocity_mm_s(self._geometry, m.displacement_mm, self.rate_per_s) - m.die_velocity_mm_s


class ConstantVelocity:
    """One die velocity for the whole stroke.

    :param velocity_mm_s: die velocity (mm/s, > 0); None: the geometry's initial velocity (0.0013 1/s on the
        initial height).
    """

    privileged = False

    def __init__(self, velocity_mm_s: float | None = None) -> None:
        if velocity_mm_s is not None:
            check_program_velocity(velocity_mm_s)  # bounded: v/v0 FE steps per interval, a stroke's intervals
        self.name = "constant-velocity"
        self.velocity_mm_s = velocity_mm_s
        self._target = 0.0

    def reset(self, geometry: Geometry) -> None:
        self._target = geometry.initial_velocity_mm_s if self.velocity_mm_s is None else self.velocity_mm_s

    def act(self, history: Sequence[PressMeasurement]) -> float:
        return self._target - history[-1].die_velocity_mm_s


class FixedProfileController:
    """The paper's fixed acceleration profile (``forgerl.material.profiles.fixed_profile``: the logistic on the
    cylinder, the logistic with a reset on the bone), open loop in time.

    Each interval takes the profile's velocity at the interval's midpoint, so the displacement of an
    interval matches the profile's to second order.
    """

    privileged = False

    def __init__(self) -> None:
        self.name = "fixed"
        self._profile: FixedProfile | None = None

    def reset(self, geometry: Geometry) -> None:
        from forgerl.material.profiles import fixed_profile

        self._profile = fixed_profile(geometry)

    def act(self, history: Sequence[PressMeasurement]) -> float:
        assert self._profile is not None, "reset() first"
        m = history[-1]
        return float(self._profile.die_velocity_at_time(m.time_s + 0.5 * CONTROL_INTERVAL_S)) - m.die_velocity_mm_s


@dataclass(frozen=True)
class PIDGains:
    """Gains of the log-strain-rate PID (module docstring), all dimensionless.

    :param kp: proportional gain on the change of the relative stress error.
    :param ki: integral gain: change of ln ε̇ per unit relative error per interval.
    :param kd: derivative gain on the second difference of the relative error.
    """

    kp: float
    ki: float
    kd: float = 0.0

    def __post_init__(self) -> None:
        if min(self.kp, self.ki, self.kd) < 0.0:
            raise InputError(f"PID gains must be ≥ 0, got {self}")


PID_GAINS = PIDGains(kp=1.0, ki=0.3, kd=0.0)
"""Gains of the press PID on σ̂ = F/A(d), from ``tune_pid`` (module docstring)."""

PRIVILEGED_PID_GAINS = PIDGains(kp=1.0, ki=1.0, kd=0.0)
"""Gains of the privileged PID on σ, from ``tune_pid`` (module docstring)."""


def stress_estimate_mpa(geometry: Geometry, m: PressMeasurement) -> float:
    """Measurable stress estimate σ̂ = F/A(d) (MPa): die force over the homogeneous contact area
    (``Geometry.nominal_area_mm2``)."""
    return m.force_n / geometry.nominal_area_mm2(m.displacement_mm)


class PID:
    """PID on the log strain rate (module docstring).

    :param gains: the three gains.
    :param stress: ``"estimate"`` for σ̂ = F/A(d) (a press controller) or ``"element"`` for the element
        stress σ (privileged best-case reference).
    :param goal_mpa: target stress (MPa), the paper's 61 MPa by default.
    :param name: name in reports; defaults to ``pid`` / ``privileged-pid``.
    """

    def __init__(
        self,
        gains: PIDGains,
        stress: str = "estimate",
        goal_mpa: float = GOAL_STRESS_MPA,
        name: str | None = None,
    ) -> None:
        if stress not in ("estimate", "element"):
            raise InputError(f"unknown PID stress signal {stress!r}; allowed: estimate, element")
        self.gains = gains
        self.stress = stress
        self.goal_mpa = goal_mpa
        self.privileged = stress == "element"
        self.name = name or ("privileged-pid" if self.privileged else "pid")
        self._geometry: Geometry | None = None
        self._errors: list[float] = []

    def reset(self, geometry: Geometry) -> None:
        self._geometry = geometry
        self._errors = [0.0, 0.0]

    def act(self, history: Sequence[PressMeasurement] | Sequence[Measurement]) -> float:
        """Δv (mm/s); a privileged PID is handed full ``Measurement``s (``run_episode``) and reads σ."""
        g = self._geometry
        assert g is not None, "reset() first"
        m = history[-1]
        measured = m.element_stress_mpa if self.privileged else stress_estimate_mpa(g, m)  # type: ignore[union-attr]
        error = (self.goal_mpa - measured) / self.goal_mpa
        e1, e2 = self._errors
        step = self.gains.kp * (error - e1) + self.gains.ki * error + self.gains.kd * (error - 2 * e1 + e2)
        self._errors = [error, e1]
        rate = m.die_velocity_mm_s / (g.half_height_mm - m.displacement_mm)
        return rate * math.exp(step) * _mid_interval_height_mm(g, m) - m.die_velocity_mm_s


def press_pid(kp: float = PID_GAINS.kp, ki: float = PID_GAINS.ki, kd: float = PID_GAINS.kd,
              goal_mpa: float = GOAL_STRESS_MPA) -> PID:
    """The press PID on σ̂ = F/A(d) (registry entry ``pid``); gains default to the tuned ``PID_GAINS``.

    :param kp: proportional gain. :param ki: integral gain. :param kd: derivative gain (all ≥ 0).
    :param goal_mpa: target stress (MPa).
    """
    return PID(PIDGains(kp, ki, kd), "estimate", _positive("goal_mpa", goal_mpa))


def privileged_pid(kp: float = PRIVILEGED_PID_GAINS.kp, ki: float = PRIVILEGED_PID_GAINS.ki,
                   kd: float = PRIVILEGED_PID_GAINS.kd, goal_mpa: float = GOAL_STRESS_MPA) -> PID:
    """The privileged PID on σ (registry entry ``privileged-pid``: a best-case reference, no press can run it);
    gains default to the tuned ``PRIVILEGED_PID_GAINS``. Arguments as ``press_pid``."""
    return PID(PIDGains(kp, ki, kd), "element", _positive("goal_mpa", goal_mpa))


PID_TUNING_GRID = {"kp": (0.0, 0.5, 1.0, 2.0, 3.0), "ki": (0.1, 0.3, 0.5, 1.0), "kd": (0.0, 0.25)}
"""Gains ``tune_pid`` tries by default (every combination)."""

PID_TUNING_SCALES = (0.95, 1.115, 1.28)
"""λ_global of the tuning surfaces: the ends of the training range and the median, where 61 MPa is defined."""


def tune_pid(
    geometry: Geometry, stress: str, grid: dict[str, Sequence[float]] = PID_TUNING_GRID
) -> list[tuple[PIDGains, float, float]]:
    """The tuning procedure of the module docstring on the homogeneous process.

    :param geometry: the geometry to tune on (the stored gains come from the cylinder).
    :param stress: ``"estimate"`` (σ̂) or ``"element"`` (σ, privileged).
    :param grid: the gains to try, every combination of ``kp``, ``ki`` and ``kd``.
    :returns: (gains, mean episode reward, mean total variation of v in mm/s), best first.
    """
    from forgerl.episode import run_episode
    from forgerl.material.surface import base_surface
    from forgerl.registry import make_process

    process = make_process(geometry, "homogeneous")
    surfaces = [base_surface(geometry.surface_strain_max, scale) for scale in PID_TUNING_SCALES]
    ranked = []
    for kp, ki, kd in itertools.product(grid["kp"], grid["ki"], grid["kd"]):
        gains = PIDGains(kp, ki, kd)
        runs = [run_episode(process, PID(gains, stress), s) for s in surfaces]
        reward = sum(t.episode_reward for t in runs) / len(runs)
        variation = sum(t.velocity_total_variation_mm_s for t in runs) / len(runs)
        ranked.append((gains, reward, variation))
    ranked.sort(key=lambda row: (-row[1], row[2]))
    return ranked
