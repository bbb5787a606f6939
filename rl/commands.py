"""Subcommands of the RL stage: ``evaluate``."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from forgerl.cli import Command
from forgerl.episode import BACKENDS
from forgerl.errors import InputError
from forgerl.process import GEOMETRIES


def _scales(text: str) -> list[float]:
    try:
        scales = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--scales must be comma-separated numbers, got {text!r}") from None
    if not scales or not all(math.isfinite(x) for x in scales):
        raise InputError(f"--scales must list at least one finite number, got {text!r}")
    return scales


def _configure(p: argparse.ArgumentParser) -> None:
    from forgerl.controllers import CONTROLLERS
    from forgerl.fe.surface import TEST_SCALES

    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    p.add_argument(
        "--controller",
        required=True,
        help=f"one of: {', '.join(CONTROLLERS)} (privileged-pid reads σ: a best-case reference, not a press)",
    )
    p.add_argument(
        "--scales",
        default=",".join(str(x) for x in TEST_SCALES),
        help="comma-separated λ_global of the test surfaces (default: the paper's five)",
    )
    p.add_argument("--backend", default="fe", help=f"one of: {', '.join(BACKENDS)} (default fe)")
    p.add_argument("--mesh", metavar="NRxNZ", help="FE mesh (default: 20x32 cylinder, 96x16 bone)")
    p.add_argument("--workers", type=int, default=1, help="episodes run in parallel (default 1)")
    p.add_argument("--plot", type=Path, metavar="DIR", help="write the paper's figures and the figures' JSON into DIR")


def _run(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.rl.evaluate import evaluate, plot_evaluation
    from forgerl.rl.metrics import summarise

    scales = _scales(args.scales)
    trajectories = evaluate(
        args.geometry,
        args.controller,
        scales,
        backend=args.backend,
        mesh=args.mesh,
        seed=args.seed,
        workers=args.workers,
        progress=not args.json,
    )
    figures = {"backend": args.backend, "mesh": args.mesh, "seed": args.seed, "scales": scales}
    figures.update(summarise(trajectories))
    if args.plot is not None:
        figures["plots"] = plot_evaluation(trajectories, args.plot)
        (args.plot / f"{args.geometry}_{args.controller}_evaluation.json").write_text(
            json.dumps(figures, indent=1, allow_nan=False)
        )
    return figures


def _summary(figures: dict[str, Any]) -> str:
    tag = " [privileged best-case reference]" if figures["privileged"] else ""
    lines = [f"{figures['geometry']} / {figures['controller']}{tag} on {figures['backend']}"]
    for row in figures["per_surface"]:
        lines.append(
            f"  λ={row['global_scale']:.4f}  {row['status']:<17} time={row['processing_time_s']}  "
            f"±2={row['share_within_2_mpa']}  ±5={row['share_within_5_mpa']}  max σ={row['max_stress_mpa']}  "
            f"reward={row['episode_reward']:.0f}  TV(v)={row['velocity_total_variation_mm_s']:.4f}"
        )
    lines.append(f"  overall: {json.dumps(figures['overall'])}")
    return "\n".join(lines)


COMMANDS = [
    Command(
        "evaluate",
        "run a baseline controller on the test surfaces and report the comparison figures",
        _configure,
        _run,
        _summary,
    )
]
