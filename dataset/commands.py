"""Subcommands of the dataset stage: ``generate-dataset`` and ``dataset-info``."""

from __future__ import annotations

import argparse
from typing import Any

from forgerl.cli import (
    Command,
    add_backend_arguments,
    add_controller_arguments,
    backend_from_args,
    controller_from_args,
)
from forgerl.dataset.engine import ENGINES
from forgerl.limits import MAX_EPISODES, int_option
from forgerl.paths import check_output_folder, path_option, save
from forgerl.process import GEOMETRIES


def _configure_generate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    p.add_argument("--episodes", type=int_option(1, MAX_EPISODES), required=True,
                   help=f"number of rollouts N, 1 … {MAX_EPISODES}")
    p.add_argument("--workers", type=int, default=1, help="parallel rollouts, at most the CPU count (default 1)")
    p.add_argument("--out", type=path_option, required=True, metavar="DIR", help="dataset folder (created, or resumed)")
    p.add_argument("--engine", default="local", help=f"one of: {', '.join(ENGINES)} (default local)")
    add_backend_arguments(p)
    add_controller_arguments(p, required=False)
    p.add_argument("--shard-size", type=int_option(1, MAX_EPISODES),
                   help="rollouts per shard, the unit of resuming (default: the folder's own when resuming, "
                   "else N/20 rounded up, 1 … 10)")
    p.add_argument("--force", action="store_true", help="replace a dataset made with another config")


def _run_generate(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.dataset.generate import DatasetConfig, default_shard_size, generate, stored_shard_size

    backend, backend_kwargs = backend_from_args(args)
    controller, controller_kwargs = controller_from_args(args)
    config = DatasetConfig(
        geometry=args.geometry,
        episodes=args.episodes,
        seed=args.seed,
        backend=backend,
        backend_kwargs=backend_kwargs,
        controller=controller,
        controller_kwargs=controller_kwargs,
        shard_size=args.shard_size or stored_shard_size(args.out) or default_shard_size(args.episodes),
    )
    return generate(
        config, args.out, workers=args.workers, engine=args.engine, force=args.force, progress=not args.json
    )


def _configure_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", type=path_option, help="dataset folder")
    p.add_argument("--plot", type=path_option, metavar="DIR", help="write the coverage figure into DIR")


def _run_info(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.dataset.info import describe, plot_coverage
    from forgerl.dataset.loader import load_dataset

    check_output_folder(args.plot, "--plot")
    dataset = load_dataset(args.directory)
    figures = describe(dataset)
    if args.plot is not None:
        save(figures, "plots", "--plot", lambda: plot_coverage(dataset, args.plot))
    return figures


COMMANDS = [
    Command(
        "generate-dataset",
        "generate (or resume) a dataset of rollouts over random surfaces and profile families",
        _configure_generate,
        _run_generate,
    ),
    Command(
        "dataset-info",
        "counts, failures and coverage of (d, v, σ) and λ_global of a dataset",
        _configure_info,
        _run_info,
    ),
]
