"""Velocity-profile families that explore what RL and MPC will visit, and the plan of each rollout.

The mix (``FAMILY_WEIGHTS``) and why:

- ``perturbed_fixed`` (25 %): the fixed profile (as a function of displacement), sped up or slowed down
  (×0.7 … 1.5) and multiplied by a slow Ornstein–Uhlenbeck wobble (2 … 15 %, 20 s correlation time). This
  is the neighbourhood every good schedule lives in, and what DDPG with OU action noise visits early on.
- ``ou_walk`` (20 %): Δv itself an OU walk inside the action range (mean −0.05 … 0.15, σ 0.05 … 0.4 of
  the press limit, reversion 0.05 … 0.3 per interval): the oscillating, often saturated actions of a
  learning agent (paper Figs. 19, 25).
- ``pid_random`` (20 %): the σ̂ PID with gains ×⅓ … 3 and targets 48 … 74 MPa: closed-loop trajectories
  that hold a stress level, the regime MPC and a trained policy spend most of the stroke in, including
  targets on both sides of 61 MPa.
- ``steps`` (20 %): piecewise-constant strain rates (log-uniform 0.0008 … 0.02 1/s, held 10 … 60 s),
  reached at the press limit: step responses that separate the rate and the strain dependence of σ.
- ``overshoot`` (15 %): the fixed profile with 1 … 3 bursts at ×1.5 … 3 velocity for 5 … 25 s, anywhere in
  the stroke (on the bone also at the shaft contact): drives σ into the −30 zone (Δσ > 5 MPa) and back,
  which a surrogate must predict for an agent to learn to avoid.

Every family runs inside a velocity band [½·v0, the geometry's velocity scale] (``Banded``), so every
rollout ends in bounded time (≤ 2× the constant-rate time) and stays where the observation scaling is
meaningful. Negative velocities are not sampled: the env ends the episode there, nothing is to be learnt.

λ_global is drawn uniformly over 0.785 … 1.445 (the paper's out-of-range study, ``SCALE_LIMITS``): half of
the draws lie in the training range 0.95 … 1.28, the rest beyond it on both sides, so a surrogate can
extrapolate. Each rollout's plan depends only on (dataset seed, rollout id), so the same rollout is the
same whatever the worker count, the engine or the order of completion, which is what makes resuming exact.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from forgerl.controller import Controller
from forgerl.controllers import PID, PID_GAINS, PIDGains
from forgerl.material.surface import SCALE_LIMITS
from forgerl.process import CONTROL_INTERVAL_S, Geometry, PressMeasurement

if TYPE_CHECKING:
    from forgerl.material.profiles import FixedProfile

FAMILY_WEIGHTS = {
    "perturbed_fixed": 0.25,
    "ou_walk": 0.20,
    "pid_random": 0.20,
    "steps": 0.20,
    "overshoot": 0.15,
}
"""Share of each profile family (module docstring)."""

DATASET_SCALE_RANGE = SCALE_LIMITS
"""λ_global range of dataset surfaces: the training range 0.95 … 1.28 and beyond it (module docstring)."""

WOBBLE_CORRELATION_S = 20.0
"""Correlation time (s) of the OU wobble on the perturbed fixed profile: slower than the stress response."""


@dataclass(frozen=True)
class RolloutPlan:
    """Everything that decides one rollout.

    :param rollout_id: index in the dataset (0 … N−1).
    :param surface_seed: seed of the flow-stress surface.
    :param global_scale: λ_global of the surface.
    :param family: profile family (``FAMILY_WEIGHTS``).
    :param params: the family's drawn parameters, with the seed of its own noise (JSON-ready).
    """

    rollout_id: int
    surface_seed: int
    global_scale: float
    family: str
    params: dict[str, Any]


def plan_rollout(
    seed: int,
    rollout_id: int,
    weights: Mapping[str, float] = FAMILY_WEIGHTS,
    scale_range: Sequence[float] = DATASET_SCALE_RANGE,
) -> RolloutPlan:
    """The plan of one rollout, a function of its arguments only.

    :param seed: dataset seed.
    :param rollout_id: index of the rollout.
    :param weights: share of each family (normalised here).
    :param scale_range: λ_global range, drawn uniformly.
    """
    rng = np.random.default_rng([seed, rollout_id])
    surface_seed = int(rng.integers(2**31 - 1))
    scale = float(rng.uniform(*scale_range))
    names = list(weights)
    p = np.array([weights[n] for n in names], dtype=float)
    family = names[int(rng.choice(len(names), p=p / p.sum()))]
    controller_seed = int(rng.integers(2**31 - 1))
    if family == "perturbed_fixed":
        params: dict[str, Any] = {
            "speed": float(rng.uniform(0.7, 1.5)),
            "wobble": float(rng.uniform(0.02, 0.15)),
            "bursts": [],
        }
    elif family == "overshoot":
        params = {"speed": 1.0, "wobble": 0.0, "bursts": _bursts(rng)}
    elif family == "ou_walk":
        params = {
            "mean": float(rng.uniform(-0.05, 0.15)),
            "sigma": float(rng.uniform(0.05, 0.4)),
            "theta": float(rng.uniform(0.05, 0.3)),
        }
    elif family == "pid_random":
        factors = np.exp(rng.uniform(math.log(1 / 3), math.log(3), size=3))
        params = {
            "kp": PID_GAINS.kp * float(factors[0]),
            "ki": PID_GAINS.ki * float(factors[1]),
            # The tuned PID has no derivative term; a small one widens the explored dynamics.
            "kd": float(rng.uniform(0.0, 0.25)) * float(factors[2]),
            "goal_mpa": float(rng.uniform(48.0, 74.0)),
        }
    elif family == "steps":
        params = {"rate_range_per_s": [8e-4, 2e-2], "hold_range_s": [10.0, 60.0]}
    else:
        raise ValueError(f"unknown profile family {family!r}")
    params["controller_seed"] = controller_seed
    return RolloutPlan(rollout_id, surface_seed, scale, family, params)


def _bursts(rng: np.random.Generator) -> list[list[float]]:
    """1 … 3 bursts as [start, duration (s), velocity factor]; the start is a fraction (0.02 … 0.9) of the
    fixed profile's processing time, so bone bursts also hit the shaft contact."""
    count = int(rng.integers(1, 4))
    starts = np.sort(rng.uniform(0.02, 0.9, size=count))
    return [[float(s), float(rng.uniform(5.0, 25.0)), float(rng.uniform(1.5, 3.0))] for s in starts]


class Banded:
    """Any controller, with the die velocity kept inside [½·v0, the geometry's velocity scale] (mm/s).

    :param inner: the controller whose Δv is clipped.
    """

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = inner.name
        # The band only clips Δv; what the inner controller may see is its own business.
        self.privileged = inner.privileged
        self._geometry: Geometry | None = None

    def reset(self, geometry: Geometry) -> None:
        self._geometry = geometry
        self.inner.reset(geometry)

    def act(self, history: Sequence[PressMeasurement]) -> float:
        g = self._geometry
        assert g is not None, "reset() first"
        v = history[-1].die_velocity_mm_s
        target = v + self.inner.act(history)
        return float(np.clip(target, 0.5 * g.initial_velocity_mm_s, g.velocity_scale_mm_s)) - v


class ProfileVariant:
    """The fixed profile (by displacement) × speed × (1 + OU wobble), × a factor inside bursts.

    :param name: family name (``perturbed_fixed`` or ``overshoot``).
    :param speed: factor on the profile's velocity.
    :param wobble: stationary standard deviation of the relative OU wobble.
    :param bursts: [start (fraction of the fixed profile's time), duration (s), velocity factor] of each burst.
    :param seed: seed of the wobble.
    """

    privileged = False

    def __init__(self, name: str, speed: float, wobble: float, bursts: Sequence[Sequence[float]], seed: int) -> None:
        self.name = name
        self.speed, self.wobble, self.bursts = speed, wobble, bursts
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._noise = 0.0
        self._profile: FixedProfile | None = None
        self._burst_windows: list[tuple[float, float, float]] = []

    def reset(self, geometry: Geometry) -> None:
        from forgerl.material.profiles import fixed_profile

        self._profile = fixed_profile(geometry)
        duration_s = self._profile.processing_time_s
        self._burst_windows = [(f * duration_s, f * duration_s + length, burst) for f, length, burst in self.bursts]
        self._rng = np.random.default_rng(self._seed)
        self._noise = 0.0

    def act(self, history: Sequence[PressMeasurement]) -> float:
        assert self._profile is not None, "reset() first"
        m = history[-1]
        theta = CONTROL_INTERVAL_S / WOBBLE_CORRELATION_S
        # Euler step of an OU process; its stationary standard deviation is wobble/√(1 − θ/2) ≈ wobble.
        self._noise += -theta * self._noise + self.wobble * math.sqrt(2 * theta) * self._rng.standard_normal()
        factor = self.speed * (1.0 + self._noise)
        for start_s, end_s, burst in self._burst_windows:
            if start_s <= m.time_s < end_s:
                factor *= burst
        return factor * float(self._profile.die_velocity_at_displacement(m.displacement_mm)) - m.die_velocity_mm_s


class OUWalk:
    """Δv = press limit × clip(x, −1, 1), x an Ornstein–Uhlenbeck walk.

    :param mean: level x reverts to (fraction of the press limit).
    :param sigma: standard deviation of each interval's kick (fraction of the press limit).
    :param theta: reversion rate per interval.
    :param seed: seed of the kicks.
    """

    privileged = False

    def __init__(self, mean: float, sigma: float, theta: float, seed: int) -> None:
        self.name = "ou_walk"
        self.mean, self.sigma, self.theta = mean, sigma, theta
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._x = 0.0
        self._limit = 0.0

    def reset(self, geometry: Geometry) -> None:
        self._rng = np.random.default_rng(self._seed)
        self._x = 0.0
        self._limit = geometry.max_velocity_change_mm_s

    def act(self, history: Sequence[PressMeasurement]) -> float:
        self._x += self.theta * (self.mean - self._x) + self.sigma * self._rng.standard_normal()
        return self._limit * float(np.clip(self._x, -1.0, 1.0))


class RateSteps:
    """Piecewise-constant global strain rates, log-uniform in a range, each held for a uniform time.

    :param rate_range_per_s: (lowest, highest) strain rate (1/s).
    :param hold_range_s: (shortest, longest) hold (s).
    :param seed: seed of the draws.
    """

    privileged = False

    def __init__(self, rate_range_per_s: Sequence[float], hold_range_s: Sequence[float], seed: int) -> None:
        self.name = "steps"
        self.rate_range = tuple(rate_range_per_s)
        self.hold_range = tuple(hold_range_s)
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._rate_per_s = 0.0
        self._until_s = -1.0
        self._half_height_mm = 0.0

    def reset(self, geometry: Geometry) -> None:
        self._rng = np.random.default_rng(self._seed)
        self._until_s = -1.0
        self._half_height_mm = geometry.half_height_mm

    def act(self, history: Sequence[PressMeasurement]) -> float:
        m = history[-1]
        if m.time_s >= self._until_s:
            lo, hi = self.rate_range
            self._rate_per_s = math.exp(self._rng.uniform(math.log(lo), math.log(hi)))
            self._until_s = m.time_s + self._rng.uniform(*self.hold_range)
        return self._rate_per_s * (self._half_height_mm - m.displacement_mm) - m.die_velocity_mm_s


def build_controller(plan: RolloutPlan) -> Controller:
    """The (banded) controller that runs a plan."""
    p = plan.params
    seed = p["controller_seed"]
    inner: Controller
    if plan.family in ("perturbed_fixed", "overshoot"):
        inner = ProfileVariant(plan.family, p["speed"], p["wobble"], p["bursts"], seed)
    elif plan.family == "ou_walk":
        inner = OUWalk(p["mean"], p["sigma"], p["theta"], seed)
    elif plan.family == "steps":
        inner = RateSteps(p["rate_range_per_s"], p["hold_range_s"], seed)
    elif plan.family == "pid_random":
        inner = PID(PIDGains(p["kp"], p["ki"], p["kd"]), "estimate", p["goal_mpa"], name="pid_random")
    else:
        raise ValueError(f"unknown profile family {plan.family!r}")
    return Banded(inner)
