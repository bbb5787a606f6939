"""Subcommands of the RL stage: ``evaluate``, ``train-policy``, ``validate-policy``, ``ensemble-agents``."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from forgerl.cli import (
    Command,
    add_backend_arguments,
    add_controller_arguments,
    backend_from_args,
    check_mesh_flag,
    controller_from_args,
    positive_int,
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


def _configure_train(p: argparse.ArgumentParser) -> None:
    from forgerl.rl.presets import ALGORITHMS

    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    p.add_argument("--algo", default="ddpg", help=f"one of: {', '.join(ALGORITHMS)} (default ddpg)")
    p.add_argument("--smooth", action="store_true", help="add the |Δv| penalty to the reward (smooth variant)")
    budget = p.add_argument_group("budget (at least one; the first reached ends the run)")
    budget.add_argument("--episodes", type=positive_int, help="stop after this many episodes")
    budget.add_argument("--steps", type=positive_int, help="stop after this many env transitions")
    p.add_argument("--surrogate", help="surrogate model file or train-surrogate run folder (default: the shipped one)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", dest="preset_args",
                   help="override a preset field (repeatable), e.g. n_envs=16, tau=0.003")
    p.add_argument("--out", type=path_option, required=True, help="run folder (new or empty)")


def _run_train(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.rl.presets import preset_from_flags
    from forgerl.rl.train import train_run

    if args.geometry not in GEOMETRIES:
        raise InputError(f"--geometry {args.geometry!r} is not allowed; allowed: {', '.join(GEOMETRIES)}")
    preset = preset_from_flags(args.algo, args.smooth, args.preset_args)
    return train_run(args.geometry, preset, args.out, surrogate=args.surrogate, episodes=args.episodes,
                     steps=args.steps, seed=args.seed, progress=not args.json)


def _configure_validate(p: argparse.ArgumentParser) -> None:
    from forgerl.dataset.engine import ENGINES
    from forgerl.rl.validate import PROTOCOLS

    p.add_argument("agent", metavar="RUN_OR_MODEL", help="train-policy run folder, agent zip, or 'shipped'")
    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    p.add_argument("--protocol", required=True, help=f"one of: {', '.join(PROTOCOLS)}")
    p.add_argument("--surfaces", type=positive_int, help="surfaces of random/range (default 400/800)")
    p.add_argument("--workers", type=int, default=1, help="episodes run in parallel (default 1)")
    p.add_argument("--engine", default="local", help=f"one of: {', '.join(ENGINES)} (default local)")
    p.add_argument("--surrogate", help="surrogate for the same surfaces (default: the run's, else the shipped one)")
    p.add_argument("--mesh", metavar="NRxNZ", help="FE mesh (default: 20x32 cylinder, 24x4x4 bone)")
    p.add_argument("--out", type=path_option, help="cache folder of the episodes (default: RUN/validation)")
    p.add_argument("--plot", type=path_option, metavar="DIR", help="write the protocol's figures and JSON into DIR")


def _validation_inputs(args: argparse.Namespace) -> tuple[dict[str, Any], str, Path]:
    """(agent controller kwargs, surrogate, cache folder) of the validate-policy arguments."""
    from forgerl.rl.agent_file import agent_path

    if args.agent == "shipped":
        agent_kwargs: dict[str, Any] = {}
        surrogate, default_out = args.surrogate or "shipped", None
    else:
        path = Path(args.agent)
        agent_kwargs = {"agent": str(agent_path(path))}
        settings = path / "settings.json"
        recorded = json.loads(settings.read_text())["surrogate"] if path.is_dir() and settings.is_file() else "shipped"
        surrogate, default_out = args.surrogate or recorded, path / "validation" if path.is_dir() else None
    out = args.out or default_out
    if out is None:
        raise InputError("--out is needed for an agent zip or the shipped agent (the episodes' cache folder)")
    return agent_kwargs, surrogate, out


def _made_by(agent: str | None, geometry: str, surrogate: str, mesh: str | None) -> dict[str, Any]:
    """What makes a validation's episodes: the agent file's SHA-256, the surrogate file's SHA-256, the mesh."""
    from forgerl.rl.agent_file import agent_hash
    from forgerl.surrogate.artifact import model_hash

    return {"agent_sha256": agent_hash(agent, geometry), "surrogate_sha256": model_hash(surrogate, geometry),
            "mesh": mesh}


def _check_training_surrogate(record: dict[str, Any], args: argparse.Namespace, surrogate: str,
                              surrogate_sha256: str) -> bool:
    """Whether the surrogate arm runs on the surrogate the agent was trained on (``surrogate``, whose file hash is
    ``surrogate_sha256``); by default it must (a refitted model at the run's recorded path would measure a gap the
    agent never had), an explicit --surrogate may differ."""
    from forgerl.rl.agent_file import trained_on
    from forgerl.surrogate.artifact import resolve

    matches = trained_on(record, surrogate_sha256, resolve(surrogate, args.geometry).dataset_hash)
    if not matches and args.surrogate is None:
        raise InputError(f"agent {args.agent} was trained on another surrogate than {surrogate!r} (the default here); "
                         "pass --surrogate MODEL: the one it was trained on, or another one on purpose")
    return matches


def _run_validate(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.dataset.engine import check_engine, check_workers
    from forgerl.process import geometry_by_name
    from forgerl.rl import validate as V
    from forgerl.rl.agent_file import load_agent

    if args.geometry not in GEOMETRIES:
        raise InputError(f"--geometry {args.geometry!r} is not allowed; allowed: {', '.join(GEOMETRIES)}")
    check_workers(args.workers)
    check_engine(args.engine)
    # Before the surrogate arm runs or the cache folder is made: a bad mesh would otherwise surface at the first
    # FE episode and leave a folder recorded as made with it.
    check_mesh_flag(args.geometry, args.mesh)
    surfaces = V.protocol_surfaces(args.protocol, args.surfaces, args.seed)
    agent_kwargs, surrogate, out = _validation_inputs(args)
    _, record = load_agent(agent_kwargs.get("agent"), geometry_by_name(args.geometry))  # checks geometry, scaling
    made_by = _made_by(agent_kwargs.get("agent"), args.geometry, surrogate, args.mesh)
    on_its_surrogate = _check_training_surrogate(record, args, surrogate, made_by["surrogate_sha256"])
    fe_kwargs = {"mesh": args.mesh} if args.mesh else {}
    arms = V.protocol_arms(args.protocol, agent_kwargs, fe_kwargs, {"model": surrogate})
    folder = out / f"{args.protocol}_seed{args.seed}"
    V.check_made_by(folder, made_by)
    runs = V.run_protocol(args.geometry, args.protocol, arms, surfaces, folder, workers=args.workers,
                          engine=args.engine, progress=not args.json)
    figures: dict[str, Any] = {"geometry": args.geometry, "protocol": args.protocol, "agent": args.agent,
                               "surrogate": surrogate, "mesh": args.mesh, "seed": args.seed,
                               "surfaces": len(surfaces), "cache": str(folder),
                               "surrogate_is_the_agents_training_one": on_its_surrogate}
    if args.protocol == "test":
        figures.update(V.five_surface_figures(runs))
    else:
        figures.update(V.sigma_figures(runs, args.protocol))
        V.write_sigma_table(runs, folder / "sigma_at_100s.csv")
    if args.plot is not None:
        figures["plots"] = _validation_plots(args, runs, figures)
        (args.plot / f"{args.geometry}_validation_{args.protocol}.json").write_text(
            json.dumps(figures, indent=1, allow_nan=False))
    return figures


def _validation_plots(args: argparse.Namespace, runs: dict[str, Any], figures: dict[str, Any]) -> list[str]:
    from forgerl.rl import plots as P
    from forgerl.rl.evaluate import plot_evaluation
    from forgerl.rl.presets import SAVE_CRITERION

    args.plot.mkdir(parents=True, exist_ok=True)
    g, written = args.geometry, []
    if args.protocol == "test":
        written += plot_evaluation(runs["agent_fe"], args.plot)
    else:
        scales, sigma = P.sigma_arrays(runs)
        path = args.plot / f"fig{P.FIGURES[g]['histogram']}_{g}_sigma100_histogram_{args.protocol}.png"
        P.plot_sigma_histogram(sigma, g, path)
        written.append(str(path))
        if args.protocol == "range":
            path = args.plot / f"fig{P.FIGURES[g]['range']}_{g}_sigma100_vs_scale.png"
            P.plot_sigma_range(scales, sigma, figures["agent_fe"]["held_range"], g, path)
            written.append(str(path))
    # A run folder's log, or the log beside an agent zip of a run folder.
    agent = Path(args.agent)
    log = (agent if agent.is_dir() else agent.parent) / "training.csv"
    if log.is_file():
        path = args.plot / f"fig{P.FIGURES[g]['training']}_{g}_training.png"
        P.plot_training(P.read_training_log(log), g, SAVE_CRITERION[g], path)
        written.append(str(path))
    return written


def _summary_validate(figures: dict[str, Any]) -> str:
    lines = [f"{figures['geometry']} / validate-policy --protocol {figures['protocol']} ({figures['surfaces']} "
             f"surfaces, cache {figures['cache']})"]
    if figures["protocol"] == "test":
        for label, summary in figures["arms"].items():
            lines.append(_summary({**summary, "backend": label.rsplit("_", 1)[-1]}))
        ratios = ", ".join(_number(r, 3) for r in figures["time_ratio_to_privileged_pid"])
        lines.append(f"  time / privileged-PID time: {ratios}")
    else:
        for label in ("agent_fe", "agent_surrogate"):
            row = figures[label]
            lines.append(f"  {label}: outside ±2: {row['outside_2_mpa']}, outside ±5: {row['outside_5_mpa']} of "
                         f"{row['surfaces']}; σ@100 s {row['sigma_min_mpa']:.1f} … {row['sigma_max_mpa']:.1f} MPa"
                         + (f"; held ±2: {row['held_range']['2_mpa']}, ±5: {row['held_range']['5_mpa']}"
                            if "held_range" in row else ""))
    lines.append(f"  gap (FE vs surrogate): {json.dumps(figures['gap'])}")
    return "\n".join(lines)


def _configure_ensemble(p: argparse.ArgumentParser) -> None:
    p.add_argument("agents", nargs="+", metavar="RUN_OR_MODEL",
                   help="the members: agent zips or train-policy run folders (at least two)")
    p.add_argument("--geometry", required=True, help=f"one of: {', '.join(GEOMETRIES)}")
    p.add_argument("--surrogate", help="surrogate the held-out scores run on (default: the shipped one; it must be "
                                       "the one the members were trained on)")
    p.add_argument("--surfaces", type=positive_int, default=128,
                   help="held-out surrogate surfaces (those of --seed) the members and the ensemble are scored on "
                        "(default 128)")
    p.add_argument("--out", type=path_option, required=True, help="the ensemble's agent zip (a new file, *.zip)")


def _run_ensemble(args: argparse.Namespace) -> dict[str, Any]:
    from forgerl.files import file_hash
    from forgerl.process import geometry_by_name
    from forgerl.rl.agent_file import load_agent, save_agent, trained_on
    from forgerl.rl.ensemble import ensemble_agent, score_agents
    from forgerl.surrogate.artifact import model_hash, resolve

    if args.geometry not in GEOMETRIES:
        raise InputError(f"--geometry {args.geometry!r} is not allowed; allowed: {', '.join(GEOMETRIES)}")
    if args.out.suffix != ".zip" or args.out.exists():
        raise InputError(f"--out {args.out} must be a new file ending in .zip (an ensemble is never overwritten)")
    g = geometry_by_name(args.geometry)
    model, record = ensemble_agent(args.agents, g)
    surrogate = resolve(args.surrogate, g.name)
    if not trained_on(record, model_hash(args.surrogate, g.name), surrogate.dataset_hash):
        raise InputError(f"the members were trained on another surrogate than {args.surrogate or 'the shipped one'}; "
                         "pass --surrogate MODEL, the one they were trained on")
    members = {a: load_agent(a, g)[0] for a in args.agents}
    scores = score_agents({**members, "ensemble": model}, surrogate, args.seed, args.surfaces)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_agent(model, args.out, record)
    return {"geometry": g.name, "out": str(args.out), "agent_sha256": file_hash(args.out), "members": args.agents,
            "held_out": {"seed": args.seed, "surfaces": args.surfaces, "scores": scores}}


def _summary_ensemble(figures: dict[str, Any]) -> str:
    held = figures["held_out"]
    lines = [f"{figures['geometry']} ensemble of {len(figures['members'])} agents -> {figures['out']}",
             f"  held-out surrogate surfaces (seed {held['seed']}, {held['surfaces']}): mean reward, ±2 MPa, time"]
    for name, score in held["scores"].items():
        lines.append(f"  {score['mean_reward']:8.1f}  {score['share_within_2_mpa']:.3f}  {score['mean_time_s']:6.1f} s"
                     f"  {name}")
    return "\n".join(lines)


COMMANDS = [
    Command(
        "evaluate",
        "run a controller on the test surfaces and report the comparison figures",
        _configure,
        _run,
        _summary,
    ),
    Command(
        "train-policy",
        "train a DDPG/TD3/SAC agent on the batched surrogate into a run folder",
        _configure_train,
        _run_train,
    ),
    Command(
        "validate-policy",
        "validate a trained agent on the FE (test, random or range protocol), the same surfaces on the surrogate",
        _configure_validate,
        _run_validate,
        _summary_validate,
    ),
    Command(
        "ensemble-agents",
        "average several trained agents' actions into one agent zip; score them and it on held-out surrogate surfaces",
        _configure_ensemble,
        _run_ensemble,
        _summary_ensemble,
    ),
]
