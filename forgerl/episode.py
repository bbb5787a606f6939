"""One episode of a Controller on a Process: the loop shared by the env, the evaluation and the dataset.

Everything an episode needs beyond the two seams lives here once: which surface a seed means, how an
action becomes the next die velocity (the press limit), what one control interval does (``transition``:
reward, termination, a failed Process), what a controller may see (``run_episode``: a controller that is not
privileged is handed ``PressMeasurement``s, without σ and without the Process's ``info``), and the record of
what happened (``Trajectory``). Backends and controllers are built by name in ``forgerl.registry``; nothing
here imports the FE.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from forgerl.controller import Controller, Diagnosing, SurfaceAware
from forgerl.errors import InputError
from forgerl.process import (
    CONTROL_INTERVAL_S,
    NEGATIVE_VELOCITY_REWARD,
    Geometry,
    Measurement,
    PressMeasurement,
    Process,
    ProcessFailure,
    reward,
    terminated,
)

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface

FAILURE_REWARD = NEGATIVE_VELOCITY_REWARD
"""Reward of the interval whose Process failed (``ProcessFailure``; the episode then ends). FE failures come
from extreme velocity paths (distorted elements, no Newton convergence), so they are penalised like leaving
the feasible set: −1000, as for a negative die velocity."""

STATUSES = ("done", "negative_velocity", "fe_failed", "truncated")
"""How an episode ended: stroke reached, die velocity below 0, the Process failed (``fe_failed``, the name the
datasets store), step limit reached."""


def draw_surface(geometry: Geometry, seed: int, scale: float | None = None) -> FlowStressSurface:
    """The synthetic surface of one integer seed (SPEC §2); ``scale`` fixes λ_global instead of drawing it."""
    from forgerl.material.surface import synthetic_surface

    return synthetic_surface(seed, scale=scale, strain_max=geometry.surface_strain_max)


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
    :param reward: the interval's reward (SPEC §5), ``FAILURE_REWARD`` for a failed Process.
    :param status: None while the episode goes on, else ``done``, ``negative_velocity`` or ``fe_failed``.
    :param reason: the Process's message when it failed, empty otherwise.
    """

    measurement: Measurement | None
    velocity_change_mm_s: float
    reward: float
    status: str | None
    reason: str = ""


def transition(
    process: Process, current: Measurement, velocity_change_mm_s: float, *, press_limit: bool = True
) -> Transition:
    """Run one control interval from ``current`` with this requested Δv (mm/s).

    A Process that cannot run the interval (``forgerl.process.ProcessFailure``, e.g. the FE's
    ``FESolverError``) is part of the contract: it ends the episode with ``FAILURE_REWARD``; any other error
    propagates.

    :param press_limit: clip Δv to the press limit (``limited_change``); False only for open-loop programs that
        set the velocity directly (``forgerl simulate``), which no press controller may do.
    """
    if not math.isfinite(velocity_change_mm_s):
        # NaN passes every comparison as False: the die would idle at v = NaN to the step limit, unseen.
        raise InputError(f"die-velocity change {velocity_change_mm_s!r} mm/s is not a finite number; a "
                         "controller's or agent's action must be one")
    change = limited_change(process.geometry, velocity_change_mm_s) if press_limit else float(velocity_change_mm_s)
    velocity = current.die_velocity_mm_s + change
    try:
        measurement = process.step(velocity) if velocity > 0.0 else _idle(current, velocity)
    except ProcessFailure as error:
        return Transition(None, change, FAILURE_REWARD, "fe_failed", f"{type(error).__name__}: {error}")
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
    :param reason: why the episode failed (the Process's message), empty otherwise.
    :param controller_figures: what a ``Diagnosing`` controller reported about itself (solve times, ...).
    :param act_times_ms: wall time (ms) of each ``controller.act`` call: the compute per control step.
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
    controller_figures: dict[str, Any] = field(default_factory=dict)
    act_times_ms: list[float] = field(default_factory=list)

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
    *,
    press_limit: bool = True,
    on_interval: Callable[[Measurement], None] | None = None,
) -> Trajectory:
    """Run the controller on the process over one surface until the episode ends.

    Fair information by construction: a controller that is not ``privileged`` is handed the history as
    ``PressMeasurement``s (t, F, v, d, done), so it cannot read σ or the Process's ``info``; a privileged one
    gets the full ``Measurement``s, and a privileged ``SurfaceAware`` one (the privileged MPC) is also given the
    surface itself, right after ``reset``.

    :param process: the press (FE, homogeneous or surrogate).
    :param controller: chooses Δv (mm/s) from the measurements so far.
    :param surface: the episode's flow-stress surface (None only for a Process that replaces it, such as the
        FE with a flow curve).
    :param max_steps: step limit; defaults to the geometry's ``max_episode_steps``.
    :param press_limit: clip every Δv to the press limit (see ``transition``).
    :param on_interval: called with each interval's measurement as it arrives (progress bars).
    """
    geometry = process.geometry
    limit = geometry.max_episode_steps if max_steps is None else max_steps
    trajectory = Trajectory(
        geometry=geometry,
        controller=controller.name,
        privileged=controller.privileged,
        surface_seed=-1 if surface is None or surface.seed is None else int(surface.seed),
        global_scale=math.nan if surface is None else float(surface.global_scale),
    )
    controller.reset(geometry)
    if controller.privileged and isinstance(controller, SurfaceAware):
        controller.see_surface(surface)
    trajectory.measurements.append(process.reset(surface))
    seen: list[Measurement] | list[PressMeasurement]
    seen = trajectory.measurements if controller.privileged else [trajectory.measurements[0].press()]
    while len(trajectory.rewards) < limit:
        start = time.perf_counter()
        action = controller.act(seen)
        trajectory.act_times_ms.append(1000.0 * (time.perf_counter() - start))
        step = transition(process, trajectory.measurements[-1], action, press_limit=press_limit)
        trajectory.velocity_changes.append(step.velocity_change_mm_s)
        trajectory.rewards.append(step.reward)
        if step.measurement is not None:
            trajectory.measurements.append(step.measurement)
            if not controller.privileged:
                seen.append(step.measurement.press())
            if on_interval is not None:
                on_interval(step.measurement)
        if step.status is not None:
            trajectory.status, trajectory.reason = step.status, step.reason
            break
    if isinstance(controller, Diagnosing):
        trajectory.controller_figures = controller.diagnostics()
    return trajectory
