"""Subcommands of the MPC stage: ``report`` and ``mpc-observability``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from forgerl.cli import Command, add_backend_arguments, backend_from_args
from forgerl.errors import InputError
from forgerl.paths import path_option
from forgerl.process import GEOMETRIES


def _configure(p: argparse.ArgumentParser) -> None:
    from forgerl.mpc.report import REPORT_CONTROLLERS

    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    p.add_argument("--surfaces", default="test",
                   help="'test' (the five test scales) or N random surfaces in λ 0.95 … 1.28 (default test)")
    p.add_argument("--controllers", default=",".join(REPORT_CONTROLLERS),
                   help=f"comma-separated rows (default: {', '.join(REPORT_CONTROLLERS)})")
    p.add_argument("--model", help="surrogate of the MPCs: a model file or train-surrogate run folder "
                                   "(default: the shipped one)")
    p.add_argument("--agent", help="agent of the ddpg row: an agent zip or train-policy run folder "
                                   "(default: the shipped one)")
    add_backend_arguments(p)
    p.add_argument("--workers", type=int, default=1, help="episodes run in parallel (default 1)")
    p.add_argument("--out", type=Path, required=True, help="folder of report.md, report.json, figures, cache")


def _run(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.mpc.report import report_surfaces, run_report, write_report

    start = time.perf_counter()
    if args.geometry not in GEOMETRIES:
        raise InputError(f"unknown geometry {args.geometry!r}; allowed: {', '.join(GEOMETRIES)}")
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not controllers:
        raise InputError("--controllers lists no controller")
    backend, backend_kwargs = backend_from_args(args)
    surfaces = report_surfaces(args.surfaces, args.seed)
    run = run_report(args.out, args.geometry, controllers, surfaces, backend=backend, backend_kwargs=backend_kwargs,
                     model=args.model, agent=args.agent, workers=args.workers, progress=not args.json)
    settings = {"backend": backend, "backend_kwargs": backend_kwargs, "surfaces": args.surfaces, "seed": args.seed,
                "model": args.model or "shipped",
                "agent": args.agent or "shipped", "controllers": controllers}
    report = write_report(args.out, args.geometry, run, surfaces, settings)
    report["wall_time_s"] = time.perf_counter() - start
    return report


def _summary(report: dict[str, Any]) -> str:
    return (f"{report['geometry']} report: {report['episodes_run']} episodes run, {report['episodes_cached']} cached, "
            f"{report['wall_time_s']:.1f} s\n{report['paragraph']}")


def _configure_observability(p: argparse.ArgumentParser) -> None:
    from forgerl.mpc.observability import ALL

    p.add_argument("--data", type=path_option, required=True, metavar="DIR",
                   help="FE dataset folder (generate-dataset)")
    p.add_argument("--model", type=path_option, help="grey-box surrogate: a model file or train-surrogate run folder "
                                                     "(default: the shipped one of the dataset's geometry)")
    p.add_argument("--windows", default=f"10,40,{ALL}",
                   help=f"comma-separated λ-fit windows in intervals, '{ALL}' for every interval (default 10,40,{ALL})")


def _run_observability(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.mpc.observability import observability, parse_windows

    return observability(args.model, args.data, parse_windows(args.windows), progress=not args.json)


def _observability_summary(figures: dict[str, Any]) -> str:
    lines = [f"{figures['geometry']}: σ predicted from the measured force on {figures['plastic_intervals']} plastic "
             f"intervals of {figures['rollouts_in_range']} rollouts ({figures['evaluated_on']}); MPC default window "
             f"{figures['default_window']}"]
    for name, row in figures["rows"].items():
        lines.append(f"  {name:16s} RMSE {row['sigma_rmse_mpa']:5.2f} MPa, within ±2 MPa "
                     f"{row['share_within_2_mpa']:.3f}, within ±5 MPa {row['share_within_5_mpa']:.3f}")
    return "\n".join(lines)


COMMANDS = [
    Command("mpc-observability", "how well the MPC's λ fit predicts σ from the measured force, replayed on FE rollouts",
            _configure_observability, _run_observability, _observability_summary),
    Command("report", "run every controller on the same surfaces and write the comparison report", _configure, _run,
            _summary)
]
