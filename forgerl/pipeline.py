"""``forgerl run-all``: dataset → surrogate → policy → FE validation → MPC and the comparison report.

Every stage is one of the documented subcommands, run in this process with the arguments its preset gives
it, so a stage does exactly what the same command typed by hand does (``commands`` in the JSON summary lists
them). ``DIR/pipeline.json`` records each finished stage's arguments (with ``DIR`` written as ``{out}``, so a
moved folder still matches), its wall time and its figures. A rerun skips every stage recorded with the same
arguments; a stage that was stopped half-way resumes: the dataset, the validation and the report from their
own per-rollout / per-episode caches, the surrogate and the policy from scratch (their unfinished folders are
removed first — they are deterministic given the seed, and a half-written run folder is never read). A folder
made with another preset, geometry or seed is refused before any work, naming the first stage that differs.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from forgerl.cli import Command
from forgerl.errors import InputError
from forgerl.files import write_atomically
from forgerl.paths import path_option

RECORD = "pipeline.json"
"""The run's record of finished stages, in the run folder."""

RESTARTED_STAGES = ("surrogate", "policy")
"""Stages whose unfinished output is removed before they run again (the others resume from their caches)."""


@dataclass(frozen=True)
class PipelinePreset:
    """The settings of one whole run (each stage's own defaults fill in the rest).

    :param meshes: FE mesh ``NRxNZ`` of the dataset, the validation and the report, per geometry (a geometry
        not listed: its default mesh).
    :param dataset_episodes: FE rollouts of the dataset, per geometry.
    :param surrogate_iterations: Adam steps of the grey-box surrogate, per geometry.
    :param algo: the agent's algorithm (``ddpg``, ``td3``, ``sac``), per geometry.
    :param policy_steps: env transitions of the agent's training on the surrogate, per geometry.
    :param random_surfaces: surfaces of the validation's ``random`` protocol.
    :param range_surfaces: surfaces of the validation's ``range`` protocol.
    :param report_surfaces: ``test`` or a number of random surfaces for the report.
    :param workers: parallel FE episodes (2: the cores of the CI machine).
    :param wall_estimate: what the preset takes on 2 cores, for the help text.
    """

    meshes: dict[str, str]
    dataset_episodes: dict[str, int]
    surrogate_iterations: dict[str, int]
    algo: dict[str, str]
    policy_steps: dict[str, int]
    random_surfaces: int
    range_surfaces: int
    report_surfaces: str
    workers: int
    wall_estimate: str


SHIPPED_ALGORITHMS = {"cylinder": "sac", "bone": "ddpg"}
"""The algorithm of each geometry's shipped agent (``forgerl.rl.presets`` says why)."""

PRESETS: dict[str, PipelinePreset] = {
    "quick": PipelinePreset(meshes={"cylinder": "10x16", "bone": "12x2x2"},
                            dataset_episodes={"cylinder": 40, "bone": 40},
                            surrogate_iterations={"cylinder": 400, "bone": 400}, algo=SHIPPED_ALGORITHMS,
                            policy_steps={"cylinder": 120_000, "bone": 120_000}, random_surfaces=20,
                            range_surfaces=20, report_surfaces="test", workers=2, wall_estimate="≈ 15 min"),
    "paper": PipelinePreset(meshes={}, dataset_episodes={"cylinder": 300, "bone": 80},
                            surrogate_iterations={"cylinder": 800, "bone": 3000}, algo=SHIPPED_ALGORITHMS,
                            policy_steps={"cylinder": 1_200_000, "bone": 3_000_000}, random_surfaces=400,
                            range_surfaces=800, report_surfaces="test", workers=2,
                            wall_estimate="≈ 5 h (cylinder), ≈ 4 h (bone)"),
}
"""``quick``: every figure and the report on coarse meshes and short budgets (the CI-sized path); ``paper``: the
full protocol of SPEC §7 on the default meshes, with the budgets of the shipped surrogates and agents (a test
checks that they agree), so that it retrains them."""


@dataclass(frozen=True)
class Stage:
    """One stage: its name, the subcommand's arguments (with ``{out}`` for the run folder) and its folder."""

    name: str
    argv: tuple[str, ...]
    folder: str

    def resolved(self, out: Path) -> list[str]:
        return [a.replace("{out}", str(out)) for a in self.argv]

    @property
    def command(self) -> str:
        """The stage as a shell command (arguments quoted where a shell would split or strip them)."""
        return shlex.join(["forgerl", *self.argv])


POLICY_SETTINGS: dict[str, tuple[str, ...]] = {
    "bone": ("--set", "n_envs=128", "--set", "teacher_transitions=200000", "--set", "pretrain_steps=10000",
             "--set", "selection_every=50000"),
}
"""``train-policy`` settings per geometry beyond the algorithm's preset: the bone's agent learns from 128 envs
and a privileged-PID teacher's transitions (``forgerl.rl.demonstrations``) and is chosen by held-out surrogate
surfaces (``forgerl.rl.selection``), the recipe of the shipped agent's first member (the shipped agent averages
three such runs, ``forgerl.rl.ensemble``; the pipeline trains one)."""


SURROGATE_SETTINGS: dict[str, tuple[str, ...]] = {"bone": ("--force-floor", "0.05")}
"""``train-surrogate`` settings per geometry: the bone's force error is counted relative to the force down to
5 % of the peak, because its force before the shaft contact, which the agent reads, is ≈ 1/15 of the peak."""


def plan(geometry: str, preset: PipelinePreset, seed: int) -> list[Stage]:
    """The stages of one run, in order."""
    mesh = ("--mesh", preset.meshes[geometry]) if geometry in preset.meshes else ()
    common = ("--geometry", geometry, "--seed", str(seed))
    workers = ("--workers", str(preset.workers))
    stages = [
        Stage("dataset", ("generate-dataset", *common, "--episodes", str(preset.dataset_episodes[geometry]), *mesh,
                          *workers, "--out", "{out}/dataset"), "dataset"),
        Stage("surrogate", ("train-surrogate", "--seed", str(seed), "--data", "{out}/dataset", "--iterations",
                            str(preset.surrogate_iterations[geometry]), *SURROGATE_SETTINGS.get(geometry, ()), "--out",
                            "{out}/surrogate"), "surrogate"),
        Stage("policy", ("train-policy", *common, "--algo", preset.algo[geometry], "--steps",
                         str(preset.policy_steps[geometry]), *POLICY_SETTINGS.get(geometry, ()), "--surrogate",
                         "{out}/surrogate", "--out", "{out}/policy"), "policy"),
    ]
    for protocol, surfaces in (("test", None), ("random", preset.random_surfaces), ("range", preset.range_surfaces)):
        count = ("--surfaces", str(surfaces)) if surfaces else ()
        stages.append(Stage(f"validate-{protocol}", ("validate-policy", "{out}/policy", *common, "--protocol",
                                                     protocol, *count, "--surrogate", "{out}/surrogate", *mesh,
                                                     *workers, "--out", "{out}/validation/cache", "--plot",
                                                     "{out}/validation"), "validation"))
    stages.append(Stage("report", ("report", *common, "--surfaces", preset.report_surfaces, "--model",
                                   "{out}/surrogate", "--agent", "{out}/policy", *mesh, *workers, "--out",
                                   "{out}/report"), "report"))
    return stages


def _read_record(out: Path) -> dict[str, Any]:
    path = out / RECORD
    if not path.is_file():
        return {"stages": {}}
    try:
        return json.loads(path.read_text())
    except ValueError as error:
        raise InputError(f"{path} is not a run-all record ({error}); choose a new --out") from None


def _check_same_run(record: dict[str, Any], stages: Sequence[Stage], out: Path) -> None:
    """Refuse a folder whose finished stages were run with other arguments, naming the first."""
    for stage in stages:
        done = record["stages"].get(stage.name)
        if done is not None and tuple(done["argv"]) != stage.argv:
            raise InputError(f"--out {out} holds a run whose {stage.name} stage had other settings "
                             f"({shlex.join(done['argv'])}); choose a new --out or the same preset, geometry and seed")


def _write_record(out: Path, record: dict[str, Any]) -> None:
    text = json.dumps(record, indent=1, allow_nan=False)
    write_atomically(out / RECORD, lambda tmp: tmp.write_text(text))


HEADLINES = {
    "generate-dataset": ("rollouts_done", "intervals", "wall_time_s"),
    "train-surrogate": ("train_rollouts", "held_out", "total_time_s"),
    "train-policy": ("episodes", "steps", "wall_s", "criterion_episode", "best_average_50", "final_average_50"),
    "validate-policy": ("agent_fe", "gap", "time_ratio_to_privileged_pid"),
    "report": ("paragraph", "episodes_run", "episodes_cached"),
}
"""The figures of each subcommand that the summary shows (the full figures are in the record)."""


def _headline(stage: Stage, figures: dict[str, Any]) -> dict[str, Any]:
    return {k: figures[k] for k in HEADLINES[stage.argv[0]] if k in figures}


def run_all(geometry: str, preset_name: str, out: Path, seed: int, quiet: bool) -> dict[str, Any]:
    """Run (or resume) the whole pipeline into ``out``; returns the JSON summary."""
    from forgerl.cli import run_subcommand
    from forgerl.process import GEOMETRIES

    if preset_name not in PRESETS:
        raise InputError(f"--preset {preset_name!r} is not allowed; allowed: {', '.join(PRESETS)}")
    if geometry not in GEOMETRIES:
        raise InputError(f"--geometry {geometry!r} is not allowed; allowed: {', '.join(GEOMETRIES)}")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; a run folder is expected")
    if out.is_dir() and any(out.iterdir()) and not (out / RECORD).is_file():
        raise InputError(f"--out {out} is a non-empty folder that holds no run-all run; choose another")
    preset = PRESETS[preset_name]
    stages = plan(geometry, preset, seed)
    record = _read_record(out)
    _check_same_run(record, stages, out)
    out.mkdir(parents=True, exist_ok=True)
    record.update(geometry=geometry, preset=preset_name, seed=seed, settings=asdict(preset))
    _write_record(out, record)
    start = time.perf_counter()
    summary: dict[str, Any] = {"geometry": geometry, "preset": preset_name, "seed": seed, "out": str(out),
                               "stages": {}, "commands": [s.command for s in stages]}
    for number, stage in enumerate(stages, 1):
        label = f"run-all [{number}/{len(stages)}] {stage.name}"
        done = record["stages"].get(stage.name)
        if done is not None:
            print(f"{label}: done before with the same settings, skipped", file=sys.stderr)
            summary["stages"][stage.name] = {"skipped": True, "wall_s": done["wall_s"], **done["headline"]}
            continue
        folder = out / stage.folder
        if stage.name in RESTARTED_STAGES and folder.exists():
            print(f"{label}: removing the unfinished {folder} (a stopped run) and starting it again", file=sys.stderr)
            shutil.rmtree(folder)
        print(f"{label}: {stage.command}", file=sys.stderr)
        began = time.perf_counter()
        figures = run_subcommand([*stage.resolved(out), *(["--json"] if quiet else [])])
        wall = time.perf_counter() - began
        headline = _headline(stage, figures)
        summary["stages"][stage.name] = {"skipped": False, "wall_s": wall, **headline}
        if figures.get("status") == "failed" or figures.get("write_errors"):
            summary.update(status="failed", failed_stage=stage.name,
                           reason=figures.get("reason") or figures.get("write_errors"))
            break
        record["stages"][stage.name] = {"argv": list(stage.argv), "wall_s": wall, "headline": headline,
                                        "figures": figures}
        _write_record(out, record)
        print(f"{label}: finished in {wall:.0f} s", file=sys.stderr)
    summary["wall_s"] = time.perf_counter() - start
    summary["report"] = str(out / "report" / "report.md")
    return summary


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", required=True, help="; ".join(f"{name}: {preset.wall_estimate} on 2 cores"
                                                          for name, preset in PRESETS.items()))
    p.add_argument("--geometry", default="cylinder", help="cylinder (default) or bone")
    p.add_argument("--out", type=path_option, required=True, metavar="DIR", help="run folder (created, or resumed)")


def _run(args: argparse.Namespace) -> dict[str, Any]:
    return run_all(args.geometry, args.preset, args.out, args.seed, quiet=args.json)


def _summary(summary: dict[str, Any]) -> str:
    lines = [f"run-all --preset {summary['preset']} ({summary['geometry']}, seed {summary['seed']}): "
             f"{summary['wall_s']:.0f} s"]
    for name, stage in summary["stages"].items():
        lines.append(f"  {name}: " + ("skipped (done before)" if stage["skipped"] else f"{stage['wall_s']:.0f} s"))
    if "failed_stage" in summary:
        lines.append(f"  stopped: {summary['failed_stage']} failed ({summary['reason']})")
    else:
        lines.append(f"  report: {summary['report']}")
    return "\n".join(lines)


COMMANDS = [Command("run-all", "the whole pipeline: dataset, surrogate, policy, FE validation, MPC and report",
                    _configure, _run, _summary)]
