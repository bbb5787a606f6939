"""One episode of a Controller on a Process: the loop shared by the env, the evaluation and the dataset.

Everything an episode needs beyond the two seams lives here once: which Process a backend name means,
which surface a seed means, how an action becomes the next die velocity (the press limit), what one
control interval does (``transition``: reward, termination, a failed FE solve), and the record of what
happened (``Trajectory``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from forgerl.controller import Controller
from forgerl.errors import InputError
from forgerl.process import (
    CONTROL_INTERVAL_S,
    NEGATIVE_VELOCITY_REWARD,
    Geometry,
    Measurement,
    Process,
    reward,
    terminated,
)

if TYPE_CHECKING:
    from forgerl.fe.surface import FlowStressSurface

BACKENDS = ("fe", "homogeneous")
"""Process back-ends by name: the implicit FE (``FEProcess``) and the analytic ``HomogeneousProcess``."""

SURFACE_STRAIN_MAX = {"cylinder": 1.6, "bone": 1.6}
"""Upper strain (true strain) of the surface drawn for each geometry. Local plastic strains exceed the global
one: at the cylinder's 0.8 global strain the centre element reaches ε̄p ≈ 1.0 and the die-edge corner ≈ 1.6,
so both tables reach 1.6, where the material model is defined (SPEC §1); beyond it the solver holds the
last value."""

MAX_EPISODE_STEPS = {"cylinder": 2000, "bone": 4000}
"""Step limit per episode: ≈ 3× the constant-0.0013-1/s time to the stroke (615 s cylinder, 1222 s bone),
so only a controller that stalls the press is cut off (status ``truncated``)."""

FE_FAILURE_REWARD = NEGATIVE_VELOCITY_REWARD
"""Reward of the interval whose FE solve failed (the episode then ends). Failures come from extreme
velocity paths (distorted elements, no Newton convergence), so they are penalised like leaving the
feasible set: −1000, as for a negative die velocity."""

STATUSES = ("done", "negative_velocity", "fe_failed", "truncated")
"""How an episode ended: stroke reached, die velocity below 0, FE solve failed, step limit reached."""


def make_process(geometry: Geometry, backend: str, mesh: str | None = None) -> Process:
    """The Process of a back-end name (``BACKENDS``); the FE is imported only when asked for.

    :param geometry: the press set-up.
    :param backend: ``"fe"`` or ``"homogeneous"``.
    :param mesh: FE mesh ``"NRxNZ"`` (None: the geometry's default); the homogeneous process has none.
    """
    if backend == "homogeneous":
        if mesh is not None:
            raise InputError(f"--mesh {mesh} applies to the fe backend only, not to homogeneous")
        from forgerl.fe.homogeneous import HomogeneousProcess

        return HomogeneousProcess(geometry)
    if backend == "fe":
        from forgerl.fe.process import FEProcess, FESettings

        return FEProcess(geometry, FESettings(mesh=mesh))
    raise InputError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")


def draw_surface(geometry: Geometry, seed: int, scale: float | None = None) -> FlowStressSurface:
    """The synthetic surface of one integer seed (SPEC §2); ``scale`` fixes λ_global instead of drawing it."""
    from forgerl.fe.surface import synthetic_surface

    return synthetic_surface(seed, scale=scale, strain_max=SURFACE_STRAIN_MAX[geometry.name])


def limited_change(geometry: Geometry, velocity_change_mm_s: float) -> float:
    """The die-velocity change (mm/s) the press makes of a requested one: clipped to the press limit
    ``geometry.max_velocity_change_mm_s``, the same limit for every controller and for the env's actions."""
    limit = geometry.max_velocity_change_mm_s
    return float(np.clip(velocity_change_mm_s, -limit, limit))


def _idle(previous: Measurement, die_velocity_mm_s: float) -> Measurement:
    """An interval the press cannot run (v ≤ 0): the workpiece keeps its state, time goes on.

    v < 0 ends the episode (``terminated``). v = 0 exactly (an exact float cancellation) is no FE step
    either; the previous σ and F are repeated, since neither the FE nor the analytic model defines a
    standstill.
    """
    return replace(
        previous, time_s=previous.time_s + CONTROL_INTERVAL_S, die_velocity_mm_s=die_velocity_mm_s, done=False
    )


@dataclass(frozen=True)
class Transition:
    """The outcome of one control interval.

    :param measurement: the measurement at the end of the interval; None when the FE solve failed.
    :param velocity_change_mm_s: Δv applied (mm/s, after the press limit).
    :param reward: the interval's reward (SPEC §5), ``FE_FAILURE_REWARD`` for a failed solve.
    :param status: None while the episode goes on, else ``done``, ``negative_velocity`` or ``fe_failed``.
    :param reason: the solver's message when it failed, empty otherwise.
    """

    measurement: Measurement | None
    velocity_change_mm_s: float
    reward: float
    status: str | None
    reason: str = ""


def transition(process: Process, current: Measurement, velocity_change_mm_s: float) -> Transition:
    """Run one control interval from ``current`` with this requested Δv (mm/s).

    A failed FE solve (``forgerl.fe.solver.FESolverError``) is part of the contract: it ends the episode
    with ``FE_FAILURE_REWARD``; any other error propagates.
    """
    change = limited_change(process.geometry, velocity_change_mm_s)
    velocity = current.die_velocity_mm_s + change
    try:
        measurement = process.step(velocity) if velocity > 0.0 else _idle(current, velocity)
    except Exception as error:
        # Imported only here: the analytic back-end runs without loading the FE solver (and Numba).
        from forgerl.fe.solver import FESolverError

        if not isinstance(error, FESolverError):
            raise
        return Transition(None, change, FE_FAILURE_REWARD, "fe_failed", f"{type(error).__name__}: {error}")
    status = None
    if terminated(measurement):
        status = "done" if measurement.done else "negative_velocity"
    return Transition(
        measurement, change, reward(measurement.element_stress_mpa, measurement.die_velocity_mm_s), status
    )


@dataclass
class Trajectory:
    """Everything recorded in one episode; every metric is computed from this alone.

    :param geometry: the geometry of the episode.
    :param controller: the controller's name.
    :param privileged: the controller read the element stress (best-case reference, not a press controller).
    :param surface_seed: the seed of the episode's surface (−1 for the unroughened material model).
    :param global_scale: λ_global of the surface.
    :param measurements: the reset measurement, then one per interval run.
    :param velocity_changes: Δv applied in each interval (mm/s, after the press limit); one more than the
        intervals run when the last one failed.
    :param rewards: reward of each interval (SPEC §5), including that of a failed one.
    :param status: one of ``STATUSES``.
    :param reason: why the episode failed (the solver's message), empty otherwise.
    """

    geometry: Geometry
    controller: str
    privileged: bool
    surface_seed: int
    global_scale: float
    measurements: list[Measurement] = field(default_factory=list)
    velocity_changes: list[float] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    status: str = "truncated"
    reason: str = ""

    @property
    def episode_reward(self) -> float:
        """Sum of the interval rewards, a failure's penalty included."""
        return float(sum(self.rewards))

    @property
    def velocity_total_variation_mm_s(self) -> float:
        """Σ|Δv| over the applied velocity changes (mm/s): the press-wear figure."""
        return float(np.abs(self.velocity_changes).sum())

    def arrays(self) -> dict[str, np.ndarray]:
        """Per-interval arrays (one entry per interval run): ``t`` (s, end), ``dt`` (s), ``d`` (mm, end),
        ``v`` (mm/s), ``dv`` (mm/s, applied), ``F`` (N, mean), ``sigma`` (MPa, mean), ``reward``."""
        run = self.measurements[1:]
        times = np.array([m.time_s for m in self.measurements])
        return {
            "t": times[1:],
            "dt": np.diff(times),
            "d": np.array([m.displacement_mm for m in run]),
            "v": np.array([m.die_velocity_mm_s for m in run]),
            "dv": np.array(self.velocity_changes[: len(run)]),
            "F": np.array([m.force_n for m in run]),
            "sigma": np.array([m.element_stress_mpa for m in run]),
            "reward": np.array(self.rewards[: len(run)]),
        }


def run_episode(
    process: Process,
    controller: Controller,
    surface: FlowStressSurface,
    max_steps: int | None = None,
) -> Trajectory:
    """Run the controller on the process over one surface until the episode ends.

    :param process: the press (FE, homogeneous or surrogate).
    :param controller: chooses Δv (mm/s) from the measurements so far.
    :param surface: the episode's flow-stress surface.
    :param max_steps: step limit; defaults to ``MAX_EPISODE_STEPS`` of the geometry.
    """
    geometry = process.geometry
    limit = MAX_EPISODE_STEPS[geometry.name] if max_steps is None else max_steps
    trajectory = Trajectory(
        geometry=geometry,
        controller=controller.name,
        privileged=controller.privileged,
        surface_seed=-1 if surface.seed is None else int(surface.seed),
        global_scale=float(surface.global_scale),
    )
    controller.reset(geometry)
    trajectory.measurements.append(process.reset(surface))
    while len(trajectory.rewards) < limit:
        step = transition(process, trajectory.measurements[-1], controller.act(trajectory.measurements))
        trajectory.velocity_changes.append(step.velocity_change_mm_s)
        trajectory.rewards.append(step.reward)
        if step.measurement is not None:
            trajectory.measurements.append(step.measurement)
        if step.status is not None:
            trajectory.status, trajectory.reason = step.status, step.reason
            break
    return trajectory
