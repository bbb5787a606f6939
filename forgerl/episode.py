"""One episode of a Controller on a Process: the loop shared by the env, the evaluation and the dataset.

Everything an episode needs beyond the two seams lives here once: which Process a backend name means,
which surface a seed means, how an action becomes the next die velocity (the press limit), what happens
when the velocity turns negative or the FE solve fails, and the record of what happened (``Trajectory``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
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

SURFACE_STRAIN_MAX = {"cylinder": 0.8, "bone": 1.6}
"""Upper strain (true strain) of the surface drawn for each geometry (SPEC §1: 0.8 cylinder, 1.6 bone)."""

MAX_EPISODE_STEPS = {"cylinder": 2000, "bone": 4000}
"""Step limit per episode: ≈ 3× the constant-0.0013-1/s time to the stroke (615 s cylinder, 1222 s bone),
so only a controller that stalls the press is cut off (status ``truncated``)."""

FE_FAILURE_REWARD = NEGATIVE_VELOCITY_REWARD
"""Reward of the interval whose FE solve failed (the episode then ends). Failures come from extreme
velocity paths (distorted elements, no Newton convergence), so they are penalised like leaving the
feasible set: −1000, as for a negative die velocity."""

TRAINING_SCALE_RANGE = (0.95, 1.28)
"""λ_global range of training surfaces (SPEC §2)."""

TEST_SCALES = (0.95, 1.0325, 1.115, 1.1975, 1.28)
"""λ_global of the paper's 5 test surfaces (SPEC §2, Figs. 18–20 and 24–26)."""


def make_process(geometry: Geometry, backend: str) -> Process:
    """The Process of a back-end name (``BACKENDS``); the FE is imported only when asked for."""
    if backend == "homogeneous":
        from forgerl.fe.homogeneous import HomogeneousProcess

        return HomogeneousProcess(geometry)
    if backend == "fe":
        from forgerl.fe.process import FEProcess

        return FEProcess(geometry, None)
    raise InputError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")


def draw_surface(geometry: Geometry, seed: int, scale: float | None = None) -> FlowStressSurface:
    """The synthetic surface of one integer seed (SPEC §2); ``scale`` fixes λ_global instead of drawing it."""
    from forgerl.fe.surface import synthetic_surface

    return synthetic_surface(seed, scale=scale, strain_max=SURFACE_STRAIN_MAX[geometry.name])


def solver_failure_types() -> tuple[type[BaseException], ...]:
    """Exception classes that mean "the FE solve failed" (``forgerl.fe.solver.FESolverError``).

    Imported lazily so that the analytic back-end works without the FE; empty when the FE is absent.
    """
    try:
        from forgerl.fe.solver import FESolverError
    except ImportError:
        return ()
    return (FESolverError,)


def next_velocity(geometry: Geometry, die_velocity_mm_s: float, velocity_change_mm_s: float) -> float:
    """Die velocity (mm/s) of the next interval: the change is clipped to the press limit
    ``geometry.max_velocity_change_mm_s``, the same limit for every controller and for the env's actions."""
    limit = geometry.max_velocity_change_mm_s
    return die_velocity_mm_s + float(np.clip(velocity_change_mm_s, -limit, limit))


def advance(process: Process, previous: Measurement, die_velocity_mm_s: float) -> Measurement:
    """Run one interval at this velocity. A negative velocity cannot be run: the press stops, the
    measurement repeats the previous state with the negative velocity, and ``terminated`` ends the episode."""
    if die_velocity_mm_s < 0.0:
        return Measurement(
            time_s=previous.time_s + CONTROL_INTERVAL_S,
            force_n=previous.force_n,
            die_velocity_mm_s=die_velocity_mm_s,
            displacement_mm=previous.displacement_mm,
            element_stress_mpa=previous.element_stress_mpa,
            done=False,
            info=previous.info,
        )
    return process.step(die_velocity_mm_s)


STATUSES = ("done", "negative_velocity", "fe_failed", "truncated")
"""How an episode ended: stroke reached, die velocity below 0, FE solve failed, step limit reached."""


@dataclass
class Trajectory:
    """Everything recorded in one episode; every metric is computed from this alone.

    :param geometry: the geometry of the episode.
    :param controller: the controller's name.
    :param privileged: the controller read the element stress (best-case reference, not a press controller).
    :param surface_seed: the seed of the episode's surface (−1 for the unroughened material model).
    :param global_scale: λ_global of the surface.
    :param measurements: the reset measurement, then one per interval.
    :param velocity_changes: Δv applied in each interval (mm/s, after the press limit).
    :param rewards: reward of each interval (SPEC §5).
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
    failures = solver_failure_types()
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
        current = trajectory.measurements[-1]
        velocity = next_velocity(geometry, current.die_velocity_mm_s, controller.act(trajectory.measurements))
        try:
            measurement = advance(process, current, velocity)
        except failures as error:
            trajectory.status, trajectory.reason = "fe_failed", f"{type(error).__name__}: {error}"
            trajectory.velocity_changes.append(velocity - current.die_velocity_mm_s)
            trajectory.rewards.append(FE_FAILURE_REWARD)
            return trajectory
        trajectory.measurements.append(measurement)
        trajectory.velocity_changes.append(velocity - current.die_velocity_mm_s)
        trajectory.rewards.append(reward(measurement.element_stress_mpa, measurement.die_velocity_mm_s))
        if terminated(measurement):
            trajectory.status = "done" if measurement.done else "negative_velocity"
            return trajectory
    return trajectory
