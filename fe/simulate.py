"""One press episode for ``forgerl simulate``: a simple die-velocity program on any Process, the record of
its intervals (CSV), its figures (JSON) and its pictures.

Velocity programs choose the die velocity (mm/s, per die) of the next 1 s control interval from the last
measurement. They are schedules a press runs open loop, so they set v directly, without the controllers'
press limit on |Δv| (``forgerl.episode.limited_change``):

- ``constant-velocity``: v fixed (default: the geometry's initial velocity, 0.0013 1/s on the initial height);
- ``constant-rate``: global true strain rate ε̇ = 0.0013 1/s (SPEC §7's 615 s reference) on the height at
  mid-interval: v = ε̇·(h − v·Δt/2), i.e. v = ε̇·h / (1 + ε̇·Δt/2) with h = half-height − d, so the rate
  over the interval is exact to second order in ε̇·Δt;
- ``fixed``: the paper's fixed acceleration profile (``forgerl.fe.profiles.fixed_profile``), a schedule in
  time, taken at the interval's midpoint.

An FE failure (``FESolverError``) ends the episode with status ``failed``; everything up to the last
converged interval is kept, so the CSV and the figures describe the part of the stroke that was run.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from forgerl.errors import InputError
from forgerl.fe.solver import FESolverError
from forgerl.files import write_atomically
from forgerl.process import (
    CONTROL_INTERVAL_S,
    INITIAL_STRAIN_RATE,
    Geometry,
    Measurement,
    Process,
    check_die_velocity,
)

if TYPE_CHECKING:
    from forgerl.fe.process import FEProcess
    from forgerl.fe.surface import FlowStressSurface

VelocityProgram = Callable[[Measurement], float]
"""Die velocity (mm/s) of the next control interval from the last measurement."""

PROGRAMS = ("constant-velocity", "constant-rate", "fixed")

DONE, FAILED = "done", "failed"
"""Episode status: the stroke was reached / the FE solve failed (the CLI then exits with code 1)."""

CSV_COLUMNS = ("t_s", "d_mm", "v_mm_s", "force_n", "sigma_mpa", "plastic_strain", "plastic_strain_rate_per_s")
"""One CSV row per control interval: end time (s), die displacement (mm) and velocity (mm/s) at its end,
die force (N, full part) and measured stress σ (MPa) averaged over it, and the measured element's (the
governing group's on the bone) equivalent plastic strain and its rate (1/s) at its end."""


def velocity_program(name: str, geometry: Geometry, velocity_mm_s: float | None = None) -> VelocityProgram:
    """The velocity program of this name (module docstring) for the geometry.

    :param velocity_mm_s: the die velocity of ``constant-velocity`` (mm/s, > 0); not allowed for the others.
    :raises InputError: for an unknown name, a velocity that is not > 0, or a velocity the program ignores.
    """
    if name not in PROGRAMS:
        raise InputError(f"unknown velocity program {name!r}; allowed: {', '.join(PROGRAMS)}")
    if name != "constant-velocity" and velocity_mm_s is not None:
        raise InputError(f"a velocity ({velocity_mm_s!r} mm/s) only applies to constant-velocity, not to {name}")
    if name == "constant-velocity":
        v = geometry.initial_velocity_mm_s if velocity_mm_s is None else velocity_mm_s
        check_die_velocity(v)
        return lambda m: v
    if name == "constant-rate":
        rate, dt = INITIAL_STRAIN_RATE, CONTROL_INTERVAL_S
        return lambda m: rate * (geometry.half_height_mm - m.displacement_mm) / (1.0 + 0.5 * rate * dt)
    from forgerl.fe.profiles import fixed_profile

    profile = fixed_profile(geometry)
    return lambda m: float(profile.die_velocity_at_time(m.time_s + 0.5 * CONTROL_INTERVAL_S))


@dataclass
class Simulation:
    """What one episode did.

    :param geometry: the episode's geometry.
    :param measurements: the reset measurement, then one per control interval run.
    :param wall_time_s: wall-clock time of the episode (s), reset included.
    :param error: the solver's message when the episode failed, empty otherwise.
    """

    geometry: Geometry
    measurements: list[Measurement] = field(default_factory=list)
    wall_time_s: float = 0.0
    error: str = ""

    @property
    def status(self) -> str:
        return FAILED if self.error else DONE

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
        }


def simulate(
    process: Process, program: VelocityProgram, surface: FlowStressSurface | None, *, progress: bool = False
) -> Simulation:
    """Run one episode from reset to the stroke (or to an FE failure).

    :param process: the press (FE or a stand-in).
    :param program: chooses each interval's die velocity.
    :param surface: the episode's flow-stress surface (None when the FE's flow curve replaces it).
    :param progress: show a progress bar over the stroke on stderr.
    """
    geometry = process.geometry
    simulation = Simulation(geometry)
    start = time.perf_counter()
    simulation.measurements.append(process.reset(surface))
    bar_format = "{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} mm [{elapsed}<{remaining}{postfix}]"
    with tqdm(total=geometry.stroke_mm, desc=geometry.name, bar_format=bar_format, file=sys.stderr,
              disable=not progress) as bar:
        while not simulation.measurements[-1].done:
            last = simulation.measurements[-1]
            try:
                m = process.step(program(last))
            except FESolverError as error:
                simulation.error = str(error)
                break
            simulation.measurements.append(m)
            bar.update(m.displacement_mm - last.displacement_mm)
            bar.set_postfix_str(f"t={m.time_s:.0f} s, F={m.force_n:.0f} N, σ={m.element_stress_mpa:.1f} MPa")
    simulation.wall_time_s = time.perf_counter() - start
    return simulation


def write_interval_csv(simulation: Simulation, path: Path) -> Path:
    """Write ``CSV_COLUMNS``, one row per interval, atomically (``forgerl.files.write_atomically``), so a
    reader never sees a half-written file. Returns ``path``."""

    def write(tmp: Path) -> None:
        with tmp.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(CSV_COLUMNS)
            for m in simulation.intervals:
                writer.writerow([m.time_s, m.displacement_mm, m.die_velocity_mm_s, m.force_n, m.element_stress_mpa,
                                 m.info.get("plastic_strain", math.nan),
                                 m.info.get("plastic_strain_rate_per_s", math.nan)])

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
    plot_deformed_mesh(process.mesh, process.solver.displaced_nodes(), process.solver.element_plastic_strain(),
                       mesh_png, title=title, die_height_mm=g.half_height_mm - state.die_displacement_mm,
                       highlight=np.concatenate(list(process.groups.values())))
    force_png = directory / f"{g.name}_force_displacement.png"
    plot_force_displacement(np.array([m.displacement_mm for m in simulation.measurements]),
                            np.array([m.force_n for m in simulation.measurements]), force_png,
                            title=f"{g.name}: die force (full part)")
    return [str(mesh_png), str(force_png)]
