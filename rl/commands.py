"""Subcommands of the RL stage: ``evaluate``."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from forgerl.cli import (
    Command,
    add_backend_arguments,
    add_controller_arguments,
    backend_from_args,
    controller_from_args,
)
from forgerl.errors import InputError
from forgerl.limits import MAX_SCALES
from forgerl.paths import check_output_folder, path_option, save
from forgerl.process import GEOMETRIES


def _scales(text: str) -> list[float]:
    try:
        scales = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--scales must be comma-separated numbers, got {text!r}") from None
    if not scales or not all(math.isfinite(x) for x in scales):
        raise InputError(f"--scales must list at least one finite number, got {text!r}")
    if len(scales) > MAX_SCALES:
        raise InputError(f"--scales lists {len(scales)} values; at most {MAX_SCALES} are allowed")
    return scales


def _configure(p: argparse.ArgumentParser) -> None:
    from forgerl.material.surface import TEST_SCALES

    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    add_controller_arguments(p)
    p.add_argument(
        "--scales",
        default=",".join(str(x) for x in TEST_SCALES),
        help="comma-separated λ_global of the test surfaces (default: the paper's five)",
    )
    add_backend_arguments(p)
    p.add_argument("--workers", type=int, default=1, help="episodes run in parallel (default 1)")
    p.add_argument("--plot", type=path_option, metavar="DIR",
                   help="write the paper's figures and the figures' JSON into DIR")


def _run(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.rl.evaluate import evaluate
    from forgerl.rl.metrics import summarise

    scales = _scales(args.scales)
    check_output_folder(args.plot, "--plot")
    backend, backend_kwargs = backend_from_args(args)
    controller, controller_kwargs = controller_from_args(args)
    trajectories = evaluate(
        args.geometry,
        controller,
        scales,
        controller_kwargs=controller_kwargs,
        backend=backend,
        backend_kwargs=backend_kwargs,
        seed=args.seed,
        workers=args.workers,
        progress=not args.json,
    )
    figures = {
        "backend": backend,
        "backend_kwargs": backend_kwargs,
        "controller_kwargs": controller_kwargs,
        "mesh": backend_kwargs.get("mesh"),
        "seed": args.seed,
        "scales": scales,
    }
    figures.update(summarise(trajectories))
    if args.plot is not None:
        save(figures, "plots", "--plot", lambda: _write_plots(trajectories, figures, args))
    return figures


def _write_plots(trajectories: list, figures: dict[str, Any], args: argparse.Namespace) -> list[str]:
    """The figures' PNGs, then their JSON (which lists them) into ``--plot``; returns the PNG paths."""
    from forgerl.files import write_atomically
    from forgerl.rl.evaluate import plot_evaluation

    plots = plot_evaluation(trajectories, args.plot)
    text = json.dumps({**figures, "plots": plots}, indent=1, allow_nan=False)
    write_atomically(args.plot / f"{args.geometry}_{args.controller}_evaluation.json", lambda tmp: tmp.write_text(text))
    return plots


def _number(value: float | None, digits: int) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _summary(figures: dict[str, Any]) -> str:
    tag = " [privileged best-case reference]" if figures["privileged"] else ""
    lines = [f"{figures['geometry']} / {figures['controller']}{tag} on {figures['backend']}"]
    for row in figures["per_surface"]:
        lines.append(
            f"  λ={row['global_scale']:.4f}  {row['status']:<10} time={_number(row['processing_time_s'], 1)} s  "
            f"|Δσ|≤2: {_number(row['share_within_2_mpa'], 2)}  ≤5: {_number(row['share_within_5_mpa'], 2)}  "
            f"max σ={_number(row['max_stress_mpa'], 1)} MPa  reward={row['episode_reward']:.0f}  "
            f"TV(v)={row['velocity_total_variation_mm_s']:.4f} mm/s"
        )
    overall = figures["overall"]
    lines.append(
        f"  overall: time {_number(overall['processing_time_mean_s'], 1)} s (mean), "
        f"|Δσ|≤2: {_number(overall['share_within_2_mpa'], 3)}, ≤5: {_number(overall['share_within_5_mpa'], 3)}, "
        f"max σ {_number(overall['max_stress_mpa'], 1)} MPa, spread {_number(overall['stress_spread_mpa'], 1)} MPa, "
        f"reward {overall['episode_reward_mean']:.1f} (mean)"
    )
    return "\n".join(lines)


COMMANDS = [
    Command(
        "evaluate",
        "run a controller on the test surfaces and report the comparison figures",
        _configure,
        _run,
        _summary,
    )
]
