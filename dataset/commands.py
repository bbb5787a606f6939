"""Subcommands of the dataset stage: ``generate-dataset`` and ``dataset-info``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from forgerl.cli import (
    Command,
    add_backend_arguments,
    add_controller_arguments,
    backend_from_args,
    controller_from_args,
)
from forgerl.dataset.engine import ENGINES
from forgerl.process import GEOMETRIES


def _configure_generate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    p.add_argument("--episodes", type=int, required=True, help="number of rollouts N (> 0)")
    p.add_argument("--workers", type=int, default=1, help="parallel rollouts, at most the CPU count (default 1)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="dataset folder (created, or resumed)")
    p.add_argument("--engine", default="local", help=f"one of: {', '.join(ENGINES)} (default local)")
    add_backend_arguments(p)
    add_controller_arguments(p, required=False)
    p.add_argument("--shard-size", type=int, default=10, help="rollouts per shard, the unit of resuming (default 10)")
    p.add_argument("--force", action="store_true", help="replace a dataset made with another config")


def _run_generate(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.dataset.generate import DatasetConfig, generate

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
        shard_size=args.shard_size,
    )
    return generate(
        config, args.out, workers=args.workers, engine=args.engine, force=args.force, progress=not args.json
    )


def _configure_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", type=Path, help="dataset folder")
    p.add_argument("--plot", type=Path, metavar="DIR", help="write the coverage figure into DIR")


def _run_info(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.dataset.info import describe, plot_coverage
    from forgerl.dataset.loader import load_dataset

    dataset = load_dataset(args.directory)
    figures = describe(dataset)
    if args.plot is not None:
        figures["plots"] = plot_coverage(dataset, args.plot)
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
