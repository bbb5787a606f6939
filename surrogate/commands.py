"""Subcommands of the surrogate stage: ``train-surrogate`` and ``eval-surrogate``."""

from __future__ import annotations

import argparse
from typing import Any

from forgerl.cli import Command, positive_int
from forgerl.paths import path_option
from forgerl.surrogate.model import FAMILIES


def _configure_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=path_option, required=True, metavar="DIR", help="dataset folder (generate-dataset)")
    p.add_argument("--out", type=path_option, required=True, metavar="MODEL_DIR", help="run folder to create")
    p.add_argument("--family", default="grey", choices=FAMILIES, help="grey-box (default) or black-box ensemble")
    p.add_argument("--iterations", type=positive_int, default=None, help="Adam steps (default 1500 grey, 600 black)")
    p.add_argument(
        "--force-floor",
        type=float,
        default=1.0,
        metavar="F",
        help="grey-box force error in %% of max(|F|, F x the episode's peak), 0 < F <= 1 (default 1: %% of the peak)",
    )
    p.add_argument("--contact-events", action="store_true",
                   help="a sharp die-position step at each contact event of the FE mesh found in the data")
    p.add_argument("--force", action="store_true", help="replace a run already in --out")


DEFAULT_ITERATIONS = {"grey": 1500, "black": 600}


def _run_train(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.surrogate.runs import train_run
    from forgerl.surrogate.train import TrainSettings

    iterations = args.iterations or DEFAULT_ITERATIONS[args.family]
    settings = TrainSettings(family=args.family, iterations=iterations, seed=args.seed, force_floor=args.force_floor,
                             contact_events=args.contact_events)
    return train_run(args.data, args.out, settings, force=args.force, progress=not args.json)


def _configure_eval(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", type=path_option,
                   help="a train-surrogate run folder, a model file, or 'shipped' (the geometry's default model)")
    p.add_argument("--data", type=path_option, required=True, metavar="DIR", help="dataset folder")
    p.add_argument("--plot", type=path_option, metavar="OUT", help="write the figures into this folder")
    p.add_argument("--no-closed-loop", action="store_true", help="skip the closed-loop runs on the FE")
    p.add_argument("--workers", type=positive_int, default=1, help="parallel FE episodes (default 1)")


def _run_eval(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.surrogate.runs import evaluate_run

    return evaluate_run(
        args.model,
        args.data,
        plot=args.plot,
        closed_loop=not args.no_closed_loop,
        workers=args.workers,
        progress=not args.json,
    )


COMMANDS = [
    Command("train-surrogate", "train a surrogate of the step dynamics on an FE dataset", _configure_train, _run_train),
    Command(
        "eval-surrogate",
        "open-loop, one-step and closed-loop figures of a surrogate against the FE",
        _configure_eval,
        _run_eval,
    ),
]
