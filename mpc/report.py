"""The comparison report: every controller on the same surfaces and the same Process, one table, figures and a
paragraph written from the numbers (``forgerl report``).

Controllers (``REPORT_CONTROLLERS``): constant rate, the fixed profile, the PID on σ̂ = F/A, the trained agent
(``ddpg``: the shipped one or ``--agent``), the MPC on measured signals, and the two bounds that see σ, the
privileged PID and the privileged MPC. An unknown controller name, and a ``--model`` or ``--agent`` that is
missing, of the other geometry or of the wrong kind, are refused before any run; a controller that fails on a
surface (an exception while it runs, a solver error, an FE failure) is reported on that surface, and the report
still completes.

Caching: every episode's figures and series are written to ``OUT/cache/`` under a key of (geometry, controller and
its arguments, backend and its arguments, surface seed and λ_global, SHA-256 of the learned file it loads — the
surrogate of the MPCs, the agent of ``ddpg`` —, ``CACHE_VERSION``); a rerun loads what is there and runs only
what is missing, and says how many it ran.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forgerl.errors import InputError
from forgerl.files import write_atomically
from forgerl.process import GOAL_STRESS_MPA, geometry_by_name
from forgerl.rl.evaluate import EvaluationTask

REPORT_CONTROLLERS = ("constant-rate", "fixed", "pid", "ddpg", "mpc", "privileged-pid", "privileged-mpc")
"""The rows of the report, in order."""

ARTIFACT_ARGUMENTS = {"mpc": "model", "privileged-mpc": "model", "ddpg": "agent"}
"""Controllers that load a learned file, and the argument naming it: their cache key holds the file's hash."""

CACHE_VERSION = 4
"""Bumped when what an episode record holds changes, or a default that shapes an episode (the MPC's λ window),
so old cache files are not read as new ones."""

STRESS_TIME_S = 100.0
"""The paper's σ-at-100-s figure (Figs. 27–28): σ of the interval ending nearest 100 s, the last one when the
episode ended before."""

TRAINING_SCALES = (0.95, 1.28)
"""λ_global range of random report surfaces (``--surfaces N``)."""

PAPER = {
    "cylinder": {"constant-rate": "615 s", "fixed": "235 s, spread 17 MPa", "ddpg": "130 … 215 s, σ(100 s) ±2 MPa"},
    "bone": {"fixed": "520 s, spread 19 MPa", "ddpg": "331 … 557 s, σ(100 s) ±5 MPa"},
}
"""The paper's figures beside ours (SPEC §7), where it has them."""


@dataclass(frozen=True)
class ReportTask:
    """One episode of the report (picklable for the process pool).

    :param evaluation: the episode (``forgerl.rl.evaluate.EvaluationTask``).
    :param artifact_hash: SHA-256 of the learned file the controller loads: the surrogate of the MPCs, the
        agent of ``ddpg`` ("" for the others).
    """

    evaluation: EvaluationTask
    artifact_hash: str = ""

    @property
    def key(self) -> str:
        fields = {"version": CACHE_VERSION, **asdict(self.evaluation), "artifact_hash": self.artifact_hash}
        # A learned file enters by its content (the hash), not by where it lies: a copy or a moved run folder
        # is the same model, and a retrained one at the same path is not.
        fields["controller_kwargs"] = {k: v for k, v in fields["controller_kwargs"].items()
                                       if k not in ARTIFACT_ARGUMENTS.values()}
        text = json.dumps(fields, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:20]

    @property
    def cache_name(self) -> str:
        return f"{self.evaluation.controller}_{self.evaluation.surface_seed}_{self.key}.json"


def report_surfaces(surfaces: str, seed: int) -> list[tuple[int, float]]:
    """(surface seed, λ_global) of the report: ``test`` = the five test scales, ``N`` = N random ones in the
    training range, both with seeds from ``surface_seeds(seed, n)``."""
    from forgerl.material.surface import TEST_SCALES, surface_seeds

    if surfaces == "test":
        scales = list(TEST_SCALES)
    else:
        try:
            n = int(surfaces)
        except ValueError:
            raise InputError(f"--surfaces {surfaces!r} is not allowed; it must be 'test' or a number > 0") from None
        if n <= 0:
            raise InputError(f"--surfaces {n} is not allowed; it must be 'test' or a number > 0")
        scales = np.random.default_rng(seed).uniform(*TRAINING_SCALES, n).tolist()
    return list(zip(surface_seeds(seed, len(scales)), [float(x) for x in scales], strict=True))


def run_report_episode(task: ReportTask) -> dict[str, Any]:
    """One episode as a JSON-ready record: its metrics and the t, v, σ series.

    Any exception of the controller or its set-up (a solver error, an FE failure) is caught and recorded: the
    report must complete and show the failure in its table, whatever went wrong in one row.
    """
    from forgerl.rl.evaluate import run_evaluation_episode
    from forgerl.rl.metrics import episode_metrics

    e = task.evaluation
    try:
        trajectory = run_evaluation_episode(e)
    except Exception as error:  # noqa: BLE001 - reported per surface (module docstring)
        return {"surface_seed": e.surface_seed, "global_scale": e.scale, "status": "controller_failed",
                "reason": f"{type(error).__name__}: {error}", "privileged": None}
    a = trajectory.arrays()
    record = episode_metrics(trajectory)
    record.update(privileged=trajectory.privileged, series={"t": a["t"].tolist(), "v": a["v"].tolist(),
                                                             "sigma": a["sigma"].tolist()})
    return record


@dataclass
class ReportRun:
    """What ``run_report`` did: the records per controller, and what it ran against what it loaded.

    :param records: controller → one record per surface (``run_report_episode``).
    :param ran: episodes run in this call.
    :param cached: episodes loaded from the cache.
    """

    records: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    ran: int = 0
    cached: int = 0


def report_tasks(
    geometry: str, controllers: Sequence[str], surfaces: Sequence[tuple[int, float]], backend: str,
    backend_kwargs: Mapping[str, Any], model: str | None, agent: str | None = None,
) -> dict[str, list[ReportTask]]:
    """The tasks of each controller (names are checked: an unknown one is an InputError naming the allowed).

    :param model: the MPCs' surrogate (None: the shipped one).
    :param agent: the ``ddpg`` row's agent zip or run folder (None: the shipped one).
    """
    from forgerl.registry import CONTROLLERS
    from forgerl.rl.agent_file import agent_hash
    from forgerl.surrogate.artifact import model_hash

    tasks: dict[str, list[ReportTask]] = {}
    files = {"model": (model, model_hash(model, geometry)), "agent": (agent, agent_hash(agent, geometry))}
    for name in controllers:
        if name not in CONTROLLERS.names():
            raise InputError(f"--controllers names {name!r}, which is not a controller; allowed: "
                             f"{', '.join(CONTROLLERS.names())}")
        argument = ARTIFACT_ARGUMENTS.get(name)
        path, tag = files[argument] if argument else (None, "")
        kwargs = {argument: str(path)} if argument and path is not None else {}
        tasks[name] = [ReportTask(EvaluationTask(geometry, name, kwargs, backend, dict(backend_kwargs), s, x), tag)
                       for s, x in surfaces]
        if argument:
            _check_learned_file(name, kwargs, geometry)
    return tasks


def _check_learned_file(name: str, kwargs: Mapping[str, Any], geometry: str) -> None:
    """Set up the controller of a row that loads a learned file once, now: a missing file, one of the other
    geometry or of the wrong kind is refused (InputError) before any episode runs instead of failing every
    surface of its row, long after the command was typed. Any other error is left to the episodes, which record
    it on each surface (``run_report_episode``)."""
    from forgerl.registry import make_controller

    try:
        make_controller(name, kwargs).reset(geometry_by_name(geometry))
    except InputError:
        raise
    except Exception:  # noqa: BLE001, S110 - recorded per surface by the episodes (module docstring)
        pass


def run_report(
    out: Path, geometry: str, controllers: Sequence[str], surfaces: Sequence[tuple[int, float]], *,
    backend: str = "fe", backend_kwargs: Mapping[str, Any] | None = None, model: str | None = None,
    agent: str | None = None, workers: int = 1, progress: bool = True,
) -> ReportRun:
    """Run (or load from ``out/cache``) every controller on every surface."""
    from forgerl.dataset.engine import run_tasks
    from forgerl.registry import make_process

    make_process(geometry_by_name(geometry), backend, dict(backend_kwargs or {}))  # bad input fails before any run
    tasks = report_tasks(geometry, controllers, surfaces, backend, backend_kwargs or {}, model, agent)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    run = ReportRun()
    missing = [task for rows in tasks.values() for task in rows if not (cache / task.cache_name).is_file()]

    def store(index: int, record: dict[str, Any]) -> None:
        text = json.dumps(record, allow_nan=False)
        write_atomically(cache / missing[index].cache_name, lambda tmp: tmp.write_text(text))

    run_tasks(run_report_episode, missing, store, workers=workers, description=f"report {geometry}",
              progress=progress)
    run.ran, run.cached = len(missing), sum(len(r) for r in tasks.values()) - len(missing)
    run.records = {name: [json.loads((cache / t.cache_name).read_text()) for t in rows] for name, rows in tasks.items()}
    return run


# -- figures of the table ---------------------------------------------------------------------------------


def _pooled_share(records: Sequence[dict[str, Any]], key: str) -> float | None:
    """Band share over every plastic interval of the completed-or-not episodes (weighted by their count)."""
    pairs = [(r[key], r["plastic_intervals"]) for r in records if r.get(key) is not None]
    total = sum(n for _, n in pairs)
    return sum(s * n for s, n in pairs) / total if total else None


def stress_at(record: dict[str, Any], time_s: float = STRESS_TIME_S) -> float | None:
    """σ (MPa) of the interval ending nearest ``time_s`` (the last one when the episode ended before)."""
    series = record.get("series")
    if not series or not series["t"]:
        return None
    t = np.asarray(series["t"])
    index = int(np.argmin(np.abs(t - time_s))) if t[-1] >= time_s else t.size - 1
    return float(series["sigma"][index])


def _mean(values: Sequence[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(np.mean(present)) if present else None


def controller_row(name: str, records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The table's figures of one controller over the report's surfaces."""
    ran = [r for r in records if r["status"] != "controller_failed"]
    times = [r.get("processing_time_s") for r in records]
    max_stress = [r["max_stress_mpa"] for r in ran if r.get("max_stress_mpa") is not None]
    solves = [r["controller"] for r in ran if r.get("controller", {}).get("solves")]
    row: dict[str, Any] = {
        "controller": name,
        "privileged": any(bool(r.get("privileged")) for r in records),
        "statuses": [r["status"] for r in records],
        "failures": [f"λ={r['global_scale']:.4f}: {r['reason'] or r['status']}" for r in records
                     if r["status"] != "done"],
        "processing_time_s": times,
        "processing_time_mean_s": _mean(times) if all(t is not None for t in times) else None,
        "share_within_2_mpa": _pooled_share(ran, "share_within_2_mpa"),
        "share_within_5_mpa": _pooled_share(ran, "share_within_5_mpa"),
        "max_overshoot_mpa": max(max_stress) - GOAL_STRESS_MPA if max_stress else None,
        "episode_reward_mean": _mean([r.get("episode_reward") for r in ran]),
        "velocity_total_variation_mean_mm_s": _mean([r.get("velocity_total_variation_mm_s") for r in ran]),
        "compute_per_step_ms": _mean([r.get("compute_per_step_median_ms") for r in ran]),
        "stress_at_100_s_mpa": [stress_at(r) for r in records],
    }
    if solves:
        total = sum(s["solves"] for s in solves)
        row.update(solve_time_max_ms=max(s["solve_time_max_ms"] for s in solves),
                   fallback_share=sum(s["fallbacks"] for s in solves) / total)
    errors = [r["controller"].get("scale_error_median_plastic") for r in ran if r.get("controller")]
    if any(e is not None for e in errors):
        row["scale_error_median"] = _mean(errors)
    return row


def _number(value: Any, digits: int = 1) -> str:
    return "—" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.{digits}f}"


def markdown_table(geometry: str, rows: Sequence[dict[str, Any]], scales: Sequence[float]) -> str:
    """The report's table (one line per controller; the paper's figure beside ours)."""
    head = " | ".join(f"λ={x:.3f}" for x in scales)
    lines = [
        f"| controller | {head} | mean time (s) | ±2 MPa | ±5 MPa | max overshoot (MPa) | reward | TV(v) (mm/s) "
        "| compute/step (ms) | paper |",
        "|" + "---|" * (len(scales) + 9),
    ]
    paper = PAPER.get(geometry, {})
    for row in rows:
        name = row["controller"] + (" (privileged bound)" if row["privileged"] else "")
        times = " | ".join(_number(t) if t is not None else s for t, s in zip(row["processing_time_s"],
                                                                                 row["statuses"], strict=True))
        lines.append(
            f"| {name} | {times} | {_number(row['processing_time_mean_s'])} | {_number(row['share_within_2_mpa'], 3)} "
            f"| {_number(row['share_within_5_mpa'], 3)} | {_number(row['max_overshoot_mpa'])} "
            f"| {_number(row['episode_reward_mean'], 0)} | {_number(row['velocity_total_variation_mean_mm_s'], 4)} "
            f"| {_number(row['compute_per_step_ms'], 2)} | {paper.get(row['controller'], '')} |"
        )
    return "\n".join(lines)


def paragraph(rows: Sequence[dict[str, Any]]) -> str:
    """Who wins on what, from the numbers alone."""
    complete = [r for r in rows if r["processing_time_mean_s"] is not None]
    holding = [r for r in complete if (r["share_within_2_mpa"] or 0.0) >= 0.95]
    parts = []
    if holding:
        fastest = min(holding, key=lambda r: r["processing_time_mean_s"])
        press = [r for r in holding if not r["privileged"]]
        parts.append(
            f"Of the controllers that keep ≥ 95 % of the plastic intervals within ±2 MPa "
            f"({', '.join(r['controller'] for r in holding)}), {fastest['controller']} is the fastest "
            f"({fastest['processing_time_mean_s']:.1f} s mean)."
        )
        if press:
            best = min(press, key=lambda r: r["processing_time_mean_s"])
            parts.append(f"The fastest that measures only d, F and v is {best['controller']} "
                         f"({best['processing_time_mean_s']:.1f} s).")
    else:
        parts.append("No controller keeps ≥ 95 % of the plastic intervals within ±2 MPa.")
    if complete:
        quickest = min(complete, key=lambda r: r["processing_time_mean_s"])
        parts.append(f"The shortest processing time overall is {quickest['controller']}'s "
                     f"({quickest['processing_time_mean_s']:.1f} s, ±2 MPa share "
                     f"{_number(quickest['share_within_2_mpa'], 2)}).")
        smooth = min(complete, key=lambda r: r["velocity_total_variation_mean_mm_s"] or math.inf)
        parts.append(f"The smoothest die velocity among those finishing every surface is {smooth['controller']}'s "
                     f"(total variation {smooth['velocity_total_variation_mean_mm_s']:.4f} mm/s).")
    by_name = {r["controller"]: r for r in complete}
    if "mpc" in by_name and "privileged-mpc" in by_name:
        ratio = by_name["mpc"]["processing_time_mean_s"] / by_name["privileged-mpc"]["processing_time_mean_s"]
        parts.append(f"The MPC on measured signals takes {ratio:.3f}× the privileged MPC's time.")
    failed = [r["controller"] for r in rows if r["failures"]]
    if failed:
        parts.append(f"Not every surface completed for: {', '.join(failed)} (see the table).")
    return " ".join(parts)


def plot_report(geometry: str, run: ReportRun, surfaces: Sequence[tuple[int, float]], directory: Path) -> list[str]:
    """σ(t) and v(t) of every controller on the median surface; processing time and σ at 100 s against λ."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scales = [x for _, x in surfaces]
    median = int(np.argsort(scales)[len(scales) // 2])
    histories, (axis_s, axis_v) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    timing, axis_t = plt.subplots(figsize=(7, 4))
    stress, axis_100 = plt.subplots(figsize=(7, 4))
    for name, records in run.records.items():
        style = "--" if any(r.get("privileged") for r in records) else "-"
        record = records[median]
        if record.get("series"):
            axis_s.plot(record["series"]["t"], record["series"]["sigma"], style, label=name)
            axis_v.plot(record["series"]["t"], record["series"]["v"], style, label=name)
        done = [(r["global_scale"], r["processing_time_s"]) for r in records if r.get("processing_time_s")]
        if done:
            axis_t.plot(*zip(*sorted(done), strict=True), style + "o", label=name)
        at_100 = [(r["global_scale"], stress_at(r)) for r in records if stress_at(r) is not None]
        if at_100:
            axis_100.plot(*zip(*sorted(at_100), strict=True), style + "o", label=name)
    for axis in (axis_s, axis_100):
        axis.axhspan(GOAL_STRESS_MPA - 2, GOAL_STRESS_MPA + 2, color="tab:green", alpha=0.2)
    axis_s.set(ylabel="σ (MPa)", title=f"{geometry}, median surface λ = {scales[median]:.4f} (dashed: privileged)")
    axis_s.set_ylim(GOAL_STRESS_MPA - 25, GOAL_STRESS_MPA + 20)
    axis_v.set(ylabel="die velocity (mm/s)", xlabel="time (s)")
    axis_t.set(xlabel="λ_global", ylabel="processing time (s)", title=f"{geometry}: processing time")
    axis_100.set(xlabel="λ_global", ylabel=f"σ at {STRESS_TIME_S:.0f} s (MPa)", title=f"{geometry}: σ at 100 s")
    written = {f"{geometry}_sigma_v_median_surface.png": histories, f"{geometry}_time_vs_lambda.png": timing,
               f"{geometry}_sigma_100s_vs_lambda.png": stress}
    for file, figure in written.items():
        for axis in figure.axes:
            axis.legend(fontsize=7)
        figure.tight_layout()
        figure.savefig(directory / file, dpi=120)
        plt.close(figure)
    return list(written)


def write_report(out: Path, geometry: str, run: ReportRun, surfaces: Sequence[tuple[int, float]],
                 settings: Mapping[str, Any]) -> dict[str, Any]:
    """report.md, report.json and the PNGs in ``out``; returns the report's figures."""
    rows = [controller_row(name, records) for name, records in run.records.items()]
    scales = [x for _, x in surfaces]
    text = paragraph(rows)
    figures = plot_report(geometry, run, surfaces, out)
    report = {
        "geometry": geometry,
        "settings": dict(settings),
        "surfaces": [{"seed": s, "global_scale": x} for s, x in surfaces],
        "rows": rows,
        "paragraph": text,
        "figures": figures,
        "episodes_run": run.ran,
        "episodes_cached": run.cached,
    }
    md = [
        f"# Comparison report: {geometry}",
        "",
        f"Backend {settings['backend']}, surfaces {settings['surfaces']} (seed {settings['seed']}); "
        f"{run.ran} episodes run, {run.cached} loaded from the cache. Privileged rows see σ (the MPC also the "
        "surface): bounds, not press controllers.",
        "",
        markdown_table(geometry, rows, scales),
        "",
        text,
        "",
        *[f"![{f}]({f})" for f in figures],
        "",
    ]
    failures = [f"- {r['controller']}: {f}" for r in rows for f in r["failures"]]
    if failures:
        md += ["## Episodes that did not reach the stroke", "", *failures, ""]
    (out / "report.md").write_text("\n".join(md))
    (out / "report.json").write_text(json.dumps(report, indent=1, allow_nan=False))
    return report
