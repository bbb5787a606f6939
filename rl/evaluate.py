"""Evaluation of one controller on the test surfaces: trajectories, metrics (``rl.metrics``) and the
paper's figures (Figs. 18–20 cylinder, 24–26 bone)."""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from forgerl.dataset.engine import run_tasks
from forgerl.episode import Trajectory, draw_surface, run_episode
from forgerl.process import GOAL_STRESS_MPA, geometry_by_name
from forgerl.registry import make_controller, make_process

PAPER_FIGURES = {"cylinder": (18, 19, 20), "bone": (24, 25, 26)}
"""Paper figure numbers per geometry: observations; actions, rewards and stresses; stresses of the fixed
profile."""


@dataclass(frozen=True)
class EvaluationTask:
    """One episode of an evaluation (picklable for the process pool).

    :param geometry: geometry name.
    :param controller: controller name (``forgerl.registry.CONTROLLERS``).
    :param controller_kwargs: its factory's keyword arguments.
    :param backend: Process backend name (``forgerl.registry.BACKENDS``).
    :param backend_kwargs: its factory's keyword arguments (the FE's ``mesh``, ...).
    :param surface_seed: seed of the surface's roughness.
    :param scale: λ_global of the surface.
    :param max_steps: stop after this many intervals (None: the geometry's step limit); the validation's
        σ-at-100-s protocols stop at 100.
    """

    geometry: str
    controller: str
    controller_kwargs: Mapping[str, Any]
    backend: str
    backend_kwargs: Mapping[str, Any]
    surface_seed: int
    scale: float
    max_steps: int | None = None


def evaluation_surface_seed(seed: int, scale: float) -> int:
    """Roughness seed of the test surface at λ_global = ``scale`` for run seed ``seed``: a function of
    (seed, λ) alone, so a surface, and every figure of it, does not depend on which other λ are listed or in
    what order. The paper's five λ keep the seeds the default list gave them (``surface_seeds(seed, 5)`` in
    ``TEST_SCALES`` order, which the published tables used); any other λ mixes its exact float bits with
    the seed (numpy SeedSequence)."""
    from forgerl.material.surface import TEST_SCALES, surface_seeds

    if scale in TEST_SCALES:
        return surface_seeds(seed, len(TEST_SCALES))[TEST_SCALES.index(scale)]
    (bits,) = struct.unpack("<Q", struct.pack("<d", scale))
    return int(np.random.SeedSequence([int(seed), bits]).generate_state(1, dtype=np.uint32)[0])


def run_evaluation_episode(task: EvaluationTask) -> Trajectory:
    """Run one evaluation episode."""
    geometry = geometry_by_name(task.geometry)
    surface = draw_surface(geometry, task.surface_seed, task.scale)
    process = make_process(geometry, task.backend, task.backend_kwargs)
    controller = make_controller(task.controller, task.controller_kwargs)
    return run_episode(process, controller, surface, max_steps=task.max_steps)


def evaluate(
    geometry: str,
    controller: str,
    scales: Sequence[float],
    *,
    controller_kwargs: Mapping[str, Any] | None = None,
    backend: str = "fe",
    backend_kwargs: Mapping[str, Any] | None = None,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
) -> list[Trajectory]:
    """Run a controller on one surface per scale, in the order of ``scales``.

    The surface at λ has seed ``evaluation_surface_seed(seed, λ)``, so every controller meets the same
    surfaces for the same seed, whatever the order of ``scales``. Everything is checked before the first
    episode starts.

    :param geometry: ``cylinder`` or ``bone``.
    :param controller: a name of ``forgerl.registry.CONTROLLERS``.
    :param scales: λ_global of the surfaces (0.785 … 1.445).
    :param controller_kwargs: the controller factory's keyword arguments (gains, ...).
    :param backend: a name of ``forgerl.registry.BACKENDS``.
    :param backend_kwargs: the backend factory's keyword arguments (the FE's ``mesh``, ...).
    :param seed: seed of the surfaces' roughness.
    :param workers: episodes run in parallel (1 … CPU count).
    :param progress: show a progress bar on stderr.
    """
    from forgerl.material.surface import check_scale

    backend_kwargs, controller_kwargs = dict(backend_kwargs or {}), dict(controller_kwargs or {})
    make_process(geometry_by_name(geometry), backend, backend_kwargs)
    make_controller(controller, controller_kwargs)
    checked = [check_scale(x) for x in scales]
    seeds = [evaluation_surface_seed(seed, x) for x in checked]
    tasks = [
        EvaluationTask(geometry, controller, controller_kwargs, backend, backend_kwargs, s, x)
        for s, x in zip(seeds, checked, strict=True)
    ]
    trajectories: dict[int, Trajectory] = {}
    run_tasks(
        run_evaluation_episode,
        tasks,
        trajectories.__setitem__,
        workers=workers,
        description=f"{geometry} {controller}",
        progress=progress,
    )
    return [trajectories[i] for i in range(len(tasks))]


def plot_evaluation(trajectories: Sequence[Trajectory], directory: Path) -> list[str]:
    """The paper's evaluation figures, one line per surface from blue (lowest λ) to red (highest).

    Figs. 18/24: die velocity, displacement and force over time. Figs. 19/25: actions, rewards and element
    stresses. Figs. 20/26 (fixed profile only): the element stresses alone. On the bone the base group is
    drawn solid and the shaft dotted, as in the paper. A privileged controller is labelled as the
    best-case reference in every title. Returns the paths of the files written into ``directory``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    directory.mkdir(parents=True, exist_ok=True)
    first = trajectories[0]
    geometry = first.geometry.name
    label = f"{first.controller}{' (privileged best-case reference)' if first.privileged else ''}"
    observations_fig, actions_fig, stresses_fig = PAPER_FIGURES[geometry]
    colours = plt.cm.coolwarm(np.linspace(0.0, 1.0, len(trajectories)))
    observations, axes_o = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    actions, axes_a = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    stresses, axis_s = plt.subplots(figsize=(8, 4))
    for trajectory, colour in zip(trajectories, colours, strict=True):
        a = trajectory.arrays()
        name = f"λ = {trajectory.global_scale:.4f}"
        axes_o[0].plot(a["t"], a["v"], color=colour, label=name)
        axes_o[1].plot(a["t"], a["d"], color=colour)
        axes_o[2].plot(a["t"], a["F"] / 1000.0, color=colour)
        axes_a[0].plot(a["t"], a["dv"] * 1000.0, color=colour, label=name)
        axes_a[1].plot(a["t"], a["reward"], color=colour)
        for axis in (axes_a[2], axis_s):
            groups = first.geometry.stress_groups
            if len(groups) > 1:
                # One line per measured group (bone: base solid, shaft dotted, as in the paper).
                stresses_by_group = [m.info["group_stress_mpa"] for m in trajectory.measurements[1:]]
                for group, style in zip(groups, ("-", ":", "--", "-."), strict=False):
                    axis.plot(a["t"], [g[group] for g in stresses_by_group], color=colour, linestyle=style,
                              label=name if style == "-" else None)
            else:
                axis.plot(a["t"], a["sigma"], color=colour, label=name)
    axes_o[0].set(ylabel="die velocity (mm/s)", title=f"Fig. {observations_fig}: {geometry}, {label}")
    axes_o[1].set(ylabel="die displacement (mm)")
    axes_o[2].set(ylabel="die force (kN)", xlabel="time (s)")
    axes_a[0].set(ylabel="action Δv (10⁻³ mm/s)", title=f"Fig. {actions_fig}: {geometry}, {label}")
    axes_a[1].set(ylabel="reward")
    axis_s.set(title=f"Fig. {stresses_fig}: {geometry}, element stresses, {label}")
    for axis in (axes_a[2], axis_s):
        axis.axhspan(GOAL_STRESS_MPA - 2, GOAL_STRESS_MPA + 2, color="tab:green", alpha=0.2,
                     label=f"{GOAL_STRESS_MPA:g} ± 2 MPa")
        axis.set(ylabel="element stress σ (MPa)", xlabel="time (s)")
    axes_a[2].legend(handles=axes_a[2].patches[-1:], fontsize=8)  # the band; the λ legend is the one above
    for axis in (axes_o[0], axes_a[0], axis_s):
        axis.legend(fontsize=8)
    stem = f"{geometry}_{first.controller}"
    written = {
        f"fig{observations_fig}_{stem}_observations.png": observations,
        f"fig{actions_fig}_{stem}_actions_rewards_stresses.png": actions,
    }
    if first.controller == "fixed":
        written[f"fig{stresses_fig}_{stem}_stresses.png"] = stresses
    for name, figure in written.items():
        figure.tight_layout()
        figure.savefig(directory / name, dpi=120)
    for figure in (observations, actions, stresses):
        plt.close(figure)
    return [str(directory / name) for name in written]
