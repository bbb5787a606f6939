"""Speed benchmark of the FE Process (``forgerl bench fe``): full episodes of the fixed profile on one core.

The set-up is the paper's timing case: the fixed acceleration profile on the median surface (λ = 1.115), the
default mesh (cylinder 20 × 32; the 3D bone's ``forgerl.fe.hex_mesh.DEFAULT_BONE_3D_MESH``; the plane-strain
bone section 96 × 16).
The process is pinned to one CPU for the measurement (the
Numba kernels and the sparse LU are serial; pinning keeps any BLAS or OpenMP pool on that core too), and a
few intervals run first so that loading the compiled kernels is not timed. The figures are the median and
every episode's wall time, FE increments per second, Newton iterations per increment and cut-backs, next
to the paper's LS-Dyna time and the project's goal per episode.
"""

from __future__ import annotations

import statistics
from typing import Any

from forgerl.cores import one_core
from forgerl.process import Geometry

BENCH_SCALE = 1.115
"""λ_global of the benchmark surface: the median scale, where the goal stress is defined."""

WARM_UP_INTERVALS = 3
"""Control intervals run before timing, so that loading the compiled kernels is not timed."""

PAPER_EPISODE_S = {"cylinder": 180.0, "bone": 600.0}
"""The paper's FE time per episode (SPEC §7: ≈ 3 min cylinder, ≈ 10 min bone)."""

GOAL_EPISODE_S = {"cylinder": 10.0, "bone": 60.0}
"""The project's goal per episode (s)."""


def bench_fe(geometry: Geometry, mesh: str | None = None, repeats: int = 3, seed: int = 0,
             model: str | None = None) -> dict[str, Any]:
    """Time ``repeats`` fixed-profile episodes on one core (module docstring); returns the figures.

    :param geometry: ``CYLINDER`` or ``BONE``.
    :param mesh: ``NRxNZ``, default the geometry's.
    :param repeats: episodes timed (≥ 1).
    :param seed: seed of the surface's roughness (λ_global is fixed at ``BENCH_SCALE``).
    :param model: the FE model (None: the geometry's default; ``"3d"`` for the 1/8 hexahedral bone).
    """
    from forgerl.controllers import FixedProfileController
    from forgerl.episode import draw_surface, run_episode
    from forgerl.fe.process import FEProcess, FESettings, mesh_size
    from forgerl.fe.simulate import FAILED, simulate

    process = FEProcess(geometry, FESettings(mesh=mesh, model=model))
    surface = draw_surface(geometry, seed, scale=BENCH_SCALE)
    with one_core() as cpu:
        # A failure here ends the first timed episode too, which reports it.
        run_episode(process, FixedProfileController(), surface, max_steps=WARM_UP_INTERVALS, press_limit=False)
        runs = [simulate(process, FixedProfileController(), surface) for _ in range(repeats)]
    first = runs[0].figures()
    failed = [run for run in runs if run.status == FAILED]
    walls = [run.wall_time_s for run in runs]
    median = statistics.median(walls)
    increments = first["fe_increments"]
    return {
        "status": FAILED if failed else "done",
        "error": failed[0].error if failed else None,
        "geometry": geometry.name,
        "model": process.model,
        "mesh": mesh_size(geometry, mesh, model),
        "elements": process.mesh.n_elements,
        "global_scale": BENCH_SCALE,
        "seed": seed,
        "cpu": cpu,
        "repeats": repeats,
        "wall_time_s_median": median,
        "wall_time_s": walls,
        "intervals": first["intervals"],
        "processing_time_s": first["processing_time_s"],
        "fe_increments": increments,
        "increments_per_s": increments / median if median > 0.0 else None,
        "newton_iterations_per_increment": first["newton_iterations_mean"],
        "cutbacks": first["cutbacks"],
        "paper_episode_s": PAPER_EPISODE_S[geometry.name],
        "goal_episode_s": GOAL_EPISODE_S[geometry.name],
        "speed_up_vs_paper": PAPER_EPISODE_S[geometry.name] / median if median > 0.0 else None,
    }
