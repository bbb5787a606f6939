"""One press episode for ``forgerl simulate``: a controller on the one episode loop
(``forgerl.episode.run_episode``), the record of its intervals (CSV), its figures (JSON) and its pictures.

The open-loop programs are controllers of ``forgerl.registry.CONTROLLERS`` like any other:
``constant-velocity`` (argument ``velocity_mm_s``, default the geometry's initial velocity), ``constant-rate``
(``rate_per_s``, default 0.0013 1/s, the one constant-rate rule ``forgerl.controllers.constant_rate_velocity_mm_s``)
and ``fixed`` (the paper's profile, taken at each interval's midpoint). They are schedules that set v
directly, so ``simulate`` runs them without the press limit on |Δv| unless ``press_limit`` is set
(``--press-limit``); a closed-loop controller (``pid``) can run here too.

A failed Process (``forgerl.process.ProcessFailure``: the FE solve did not converge after all cut-backs)
ends the episode with status ``failed``; everything up to the last converged interval is kept, so the CSV and
the figures describe the part of the stroke that was run. An episode cut by the geometry's step limit is
``failed`` as well, with that reason.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from forgerl.controller import Controller
from forgerl.episode import Trajectory, run_episode
from forgerl.files import write_atomically
from forgerl.process import Geometry, Measurement, Process

if TYPE_CHECKING:
    from forgerl.fe.process import FEProcess
    from forgerl.material.surface import FlowStressSurface

DONE, FAILED = "done", "failed"
"""Episode status: the stroke was reached / the episode ended early (the CLI then exits with code 1)."""

CSV_COLUMNS = ("t_s", "d_mm", "v_mm_s", "force_n", "sigma_mpa", "plastic_strain", "plastic_strain_rate_per_s")
"""One CSV row per control interval: end time (s), die displacement (mm) and velocity (mm/s) at its end,
die force (N, full part) and measured stress σ (MPa) averaged over it, and the measured element's (the
governing group's on the bone) equivalent plastic strain and its rate (1/s) at its end. A geometry measured
on several element groups (the bone) adds each group's average stress (MPa), ``sigma_<group>_mpa``."""


@dataclass
class Simulation:
    """What one episode did.

    :param trajectory: the episode as the episode loop recorded it.
    :param wall_time_s: wall-clock time of the episode (s), reset included.
    """

    trajectory: Trajectory
    wall_time_s: float = 0.0

    @property
    def geometry(self) -> Geometry:
        return self.trajectory.geometry

    @property
    def measurements(self) -> list[Measurement]:
        """The reset measurement, then one per control interval run."""
        return self.trajectory.measurements

    @property
    def status(self) -> str:
        return DONE if self.trajectory.status == "done" else FAILED

    @property
    def error(self) -> str:
        """Why the episode ended early (the Process's message, or the step limit); empty when it is done."""
        if self.status == DONE:
            return ""
        return self.trajectory.reason or f"episode ended: {self.trajectory.status}"

    @property
    def intervals(self) -> list[Measurement]:
        """The measurements of the control intervals (the reset measurement left out)."""
        return self.measurements[1:]

    def counter(self, name: str) -> int:
        """Sum over the intervals of an FE counter of ``Measurement.info`` (0 where a Process has none)."""
        return int(sum(m.info.get(name, 0) for m in self.intervals))

    def figures(self) -> dict[str, Any]:
        """The episode's figures, JSON-ready: no NaN, None where no interval was run."""
        run = self.intervals
        last = self.measurements[-1]
        increments, iterations = self.counter("fe_increments"), self.counter("newton_iterations")
        return {
            "status": self.status,
            "error": self.error or None,
            "processing_time_s": last.time_s,
            "final_displacement_mm": last.displacement_mm,
            "wall_time_s": self.wall_time_s,
            "intervals": len(run),
            "fe_increments": increments,
            "newton_iterations_mean": iterations / increments if increments else None,
            "cutbacks": self.counter("cutbacks"),
            "increments_per_s": increments / self.wall_time_s if self.wall_time_s > 0.0 else None,
            "max_element_stress_mpa": max(m.element_stress_mpa for m in run) if run else None,
            "final_force_n": run[-1].force_n if run else None,
            "velocity_total_variation_mm_s": self.trajectory.velocity_total_variation_mm_s,
            **self._shaft_contact(),
        }

    def _shaft_contact(self) -> dict[str, Any]:
        """Bone: die displacement (mm) and global strain at the end of the first interval whose state has the
        dies on the shaft top (``FEProcess.shaft_in_contact``); None when they never reach it."""
        if not any("shaft_contact" in m.info for m in self.intervals):
            return {}
        first = next((m for m in self.intervals if m.info.get("shaft_contact")), None)
        d = None if first is None else first.displacement_mm
        return {"shaft_contact_displacement_mm": d,
                "shaft_contact_global_strain": None if d is None else self.geometry.global_strain(d)}


def simulate(
    process: Process,
    controller: Controller,
    surface: FlowStressSurface | None,
    *,
    press_limit: bool = False,
    progress: bool = False,
    on_interval: Callable[[Measurement], None] | None = None,
) -> Simulation:
    """Run one episode from reset to the stroke (or until it ends early) on the one episode loop.

    :param process: the press (FE or a stand-in).
    :param controller: chooses each interval's Δv (an open-loop program or any other controller).
    :param surface: the episode's flow-stress surface (None when the FE's flow curve replaces it).
    :param press_limit: clip Δv to the press limit; off by default, since the programs set v directly.
    :param progress: show a progress bar over the stroke on stderr.
    :param on_interval: called with each interval's measurement (e.g. to write the VTK series).
    """
    geometry = process.geometry
    start = time.perf_counter()
    bar_format = "{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} mm [{elapsed}<{remaining}{postfix}]"
    with tqdm(total=geometry.stroke_mm, desc=geometry.name, bar_format=bar_format, file=sys.stderr,
              disable=not progress) as bar:

        def show(m: Measurement) -> None:
            bar.update(m.displacement_mm - bar.n)
            bar.set_postfix_str(f"t={m.time_s:.0f} s, F={m.force_n:.0f} N, σ={m.element_stress_mpa:.1f} MPa")
            if on_interval is not None:
                on_interval(m)

        trajectory = run_episode(process, controller, surface, press_limit=press_limit, on_interval=show)
    return Simulation(trajectory, time.perf_counter() - start)


def write_interval_csv(simulation: Simulation, path: Path) -> Path:
    """Write ``CSV_COLUMNS``, one row per interval, atomically (``forgerl.files.write_atomically``), so a
    reader never sees a half-written file. Returns ``path``."""

    run = simulation.intervals
    groups = list(run[0].info.get("group_stress_mpa", {})) if run else []
    groups = groups if len(groups) > 1 else []  # σ is the one group's stress otherwise

    def write(tmp: Path) -> None:
        with tmp.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(CSV_COLUMNS + tuple(f"sigma_{name}_mpa" for name in groups))
            for m in run:
                writer.writerow([m.time_s, m.displacement_mm, m.die_velocity_mm_s, m.force_n, m.element_stress_mpa,
                                 m.info.get("plastic_strain", math.nan),
                                 m.info.get("plastic_strain_rate_per_s", math.nan)]
                                + [m.info["group_stress_mpa"][name] for name in groups])

    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, write)
    return path


def plot_simulation(process: FEProcess, simulation: Simulation, directory: Path) -> list[str]:
    """Draw the FE mesh at the end of the episode coloured by ε̄p, the measured elements outlined (paper
    Figs. 13–14), and the force–displacement curve from zero load. Returns the PNG paths."""
    import numpy as np

    from forgerl.fe.mesh_plot import plot_deformed_mesh, plot_force_displacement

    directory.mkdir(parents=True, exist_ok=True)
    g = simulation.geometry
    # The solver's own state: after a failure it is the last converged FE step, which may lie inside the
    # interval that failed, past the last measurement.
    state = process.solver.state
    title = f"{g.name}, d = {state.die_displacement_mm:.3f} mm, t = {state.time_s:.0f} s"
    mesh_png = directory / f"{g.name}_deformed_plastic_strain.png"
    mesh, nodes, strain = process.mesh, process.solver.displaced_nodes(), process.solver.element_plastic_strain()
    highlight = np.concatenate(list(process.groups.values()))
    if nodes.shape[1] == 3:
        # The 3D model drawn by its mid-width section (y = 0): the first layer's front faces.
        from forgerl.fe.mesh import Mesh

        section = mesh.elements[:, [0, 1, 5, 4]]
        front = np.unique(section)
        nodes = nodes[front][:, [0, 2]]
        renumber = np.full(mesh.n_nodes, -1, np.int64)
        renumber[front] = np.arange(front.size)
        layer = np.flatnonzero(np.all(renumber[section] >= 0, axis=1))
        mesh = Mesh(nodes=nodes, elements=renumber[section[layer]], axisymmetric=False)
        strain, highlight = strain[layer], np.flatnonzero(np.isin(layer, highlight))
        title += " (mid-width section)"
    plot_deformed_mesh(mesh, nodes, strain, mesh_png, title=title,
                       die_height_mm=g.half_height_mm - state.die_displacement_mm, highlight=highlight)
    force_png = directory / f"{g.name}_force_displacement.png"
    plot_force_displacement(np.array([m.displacement_mm for m in simulation.measurements]),
                            np.array([m.force_n for m in simulation.measurements]), force_png,
                            title=f"{g.name}: die force (full part)")
    return [str(mesh_png), str(force_png)]
