"""``forgerl bench``: the speed benchmarks of the stages, one target each (commands, not timed tests)."""

from __future__ import annotations

import argparse

from forgerl.cli import Command, Figures, check_mesh_flag, positive_int
from forgerl.errors import InputError
from forgerl.limits import MAX_EPISODES, MAX_REPEATS, int_option
from forgerl.process import GEOMETRIES, geometry_by_name
from forgerl.registry import Registry

BENCHMARKS = Registry(
    "benchmark",
    {
        "fe": "forgerl.fe.bench:bench_fe",
        "dataset": "forgerl.dataset.bench:bench_dataset",
        "surrogate": "forgerl.surrogate.bench:bench_surrogate",
    },
)
"""The benchmark of each target, imported when it runs (the core names the FE without importing it)."""

TARGETS = BENCHMARKS.names()


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", choices=TARGETS, help="fe: full FE episodes of the fixed profile on one core; "
                   "dataset: rollouts per hour with 1 and --workers workers; surrogate: intervals per second of "
                   "the batched, vectorised and single-env surrogate beside the FE's, on one core")
    p.add_argument("--geometry", default="cylinder", help=f"one of: {', '.join(GEOMETRIES)} (default cylinder)")
    p.add_argument("--repeats", type=int_option(1, MAX_REPEATS), default=3,
                   help=f"fe: timed episodes, 1 … {MAX_REPEATS}; the median is reported (3)")
    p.add_argument("--episodes", type=int_option(1, MAX_EPISODES), default=12,
                   help=f"dataset: rollouts per run, 1 … {MAX_EPISODES} (12)")
    p.add_argument("--workers", type=positive_int, default=2, help="dataset: workers of the parallel run (2)")
    p.add_argument("--mesh", metavar="NRxNZ", help="FE mesh (default: 20x32 cylinder, 24x4x4 bone; the bone's "
                        "plane-strain section 96x16)")
    p.add_argument("--model", help="surrogate: a model file or train-surrogate run (default: the shipped one)")
    p.add_argument("--fe-model", choices=("axisymmetric", "plane-strain", "3d"),
                   help="fe: the FE model (default: the geometry's; bone 3d: the 1/8 hexahedral model, mesh "
                        "ALONGxWIDTHxTHROUGH)")
    p.add_argument("--envs", type=positive_int, default=1024, help="surrogate: episodes in the batch (1024)")


def _run(args: argparse.Namespace) -> Figures:
    geometry = geometry_by_name(args.geometry)
    check_mesh_flag(geometry.name, args.mesh, args.fe_model)
    if args.target == "fe":
        return BENCHMARKS.factory("fe")(geometry, args.mesh, args.repeats, args.seed, model=args.fe_model)
    if args.target == "surrogate":
        return BENCHMARKS.factory("surrogate")(geometry, args.model, args.envs, repeats=args.repeats, seed=args.seed)
    from forgerl.dataset.engine import check_workers

    check_workers(args.workers)
    if args.workers < 2:
        raise InputError(f"--workers {args.workers} is not allowed for the comparison with 1 worker; it must be ≥ 2")
    return BENCHMARKS.factory("dataset")(geometry.name, args.episodes, args.workers, args.mesh, args.seed)


def _summary(figures: Figures) -> str:
    if "batched_intervals_per_s" in figures:
        return (f"{figures['geometry']} surrogate: {figures['batched_intervals_per_s']:.3g} intervals/s batched "
                f"({figures['envs']} envs), {figures['single_env_steps_per_s']:.3g} single-env steps/s; FE "
                f"{figures['fe_intervals_per_s']:.3g} intervals/s")
    if "speed_up" in figures:
        single, parallel = figures["rollouts_per_hour"]
        return (f"{figures['geometry']}: {single:.0f} rollouts/h with 1 worker, {parallel:.0f} with "
                f"{figures['workers'][1]}: ×{figures['speed_up']:.2f}")
    model = f"{figures['model']} " if figures.get("model") else ""
    return (f"{figures['geometry']} {model}{figures['mesh']}: median {figures['wall_time_s_median']:.2f} s per "
            f"episode, {figures['increments_per_s']:.0f} increments/s")


COMMANDS: list[Command] = [
    Command("bench", "speed benchmarks: FE episodes on one core, or dataset rollouts per hour", _configure, _run,
            _summary),
]
