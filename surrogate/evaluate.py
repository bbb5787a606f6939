"""Every figure of a surrogate, measured where it matters: whole held-out episodes, open and closed loop.

- **Open loop**: each held-out FE rollout's velocity program replayed on the batched surrogate from reset, on
  the rollout's own surface; σ RMSE (MPa) and F RMS error (% of the episode's peak force, and % of the
  current force over the intervals whose force is at least ``RELATIVE_FORCE_FLOOR`` of the peak: on the bone
  the force before the shaft is ≈ 1/15 of its peak, and that stretch is what a policy reading F steers by)
  over the whole episode, reported for λ_global inside the training range 0.95 … 1.28 and outside it, per
  velocity-profile family, with the best, median and worst episode; and by die position (``by_position``),
  which finds errors tied to one place in the stroke, such as a contact event of the FE mesh that the model's
  smooth die-position features spread out.
- **One step**: the error of a single interval from the FE's own state — for the black-box the FE's previous
  σ and F (teacher forcing); for the grey-box the FE's plastic strain of the governing group at the interval's
  start (its other state entries, which the FE does not store, from the model's own open-loop run).
- **Closed loop**: the fixed profile, constant rate and the privileged PID run on the surrogate and on the FE
  over the five test surfaces; processing time and share of plastic intervals within ±2 MPa, side by side.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from forgerl.episode import Trajectory, run_episode
from forgerl.process import geometry_by_name
from forgerl.surrogate import model as M
from forgerl.surrogate.artifact import Surrogate
from forgerl.surrogate.data import Intervals
from forgerl.surrogate.ops import TorchOps
from forgerl.surrogate.process import BatchedSurrogate, SurrogateProcess
from forgerl.surrogate.train import start_states, to_torch

TRAINING_RANGE = (0.95, 1.28)
CLOSED_LOOP_CONTROLLERS = ("fixed", "constant-rate", "privileged-pid")


def open_loop(surrogate: Surrogate, iv: Intervals) -> dict[str, np.ndarray]:
    """Replay every rollout's velocities on the batched surrogate: σ, F, d and the OOD flag per interval."""
    pieces = iv.episode_slices()
    lengths = np.array([p.stop - p.start for p in pieces])
    batch = BatchedSurrogate(surrogate, len(pieces))
    batch.reset(np.arange(len(pieces)), iv.tables)
    out = {k: np.zeros(iv.size) for k in ("sigma", "force", "d")}
    out["ood"] = np.zeros(iv.size, dtype=bool)
    starts = np.array([p.start for p in pieces])
    for k in range(int(lengths.max())):
        running = k < lengths
        index = starts + np.minimum(k, lengths - 1)
        result = batch.step(np.where(running, iv.v[index], 1.0), active=running)
        rows = index[running]
        out["sigma"][rows] = result.sigma_mpa[running]
        out["force"][rows] = result.force_n[running]
        out["d"][rows] = result.displacement_mm[running]
        out["ood"][rows] = result.out_of_distribution[running]
    return out


def one_step(surrogate: Surrogate, iv: Intervals) -> dict[str, np.ndarray]:
    """σ and F of every interval from the FE's state at its start (module docstring)."""
    s = surrogate.structure
    t = to_torch(iv)
    w = {k: torch.as_tensor(v) for k, v in surrogate.weights.items()}
    with torch.inference_mode():
        kin, start = start_states(s, w, t)
        if s.family == "grey":
            previous = torch.roll(t.strain, 1, dims=1)
            previous[0, torch.as_tensor(iv.first)] = 0.0
            known = torch.roll(t.strain_known, 1, dims=1).bool() | torch.as_tensor(iv.first)[None]
            governing = t.governing[None]
            start = start.scatter(0, governing, torch.where(known, previous, start.gather(0, governing)))
        _, groups, force = M.step(s, TorchOps, w, start, kin, t.dt, t.lookup)
    return {"sigma": groups.max(dim=0).values.numpy(), "force": force.numpy()[0]}


RELATIVE_FORCE_FLOOR = 0.02
"""Share of the episode's peak force below which an interval is left out of the force error relative to the
current force (the elastic first intervals, where the force starts from 0)."""


def _episode_errors(iv: Intervals, prediction: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    sigma = iv.sigma()
    rows = []
    for i, piece in enumerate(iv.episode_slices()):
        force = iv.force[piece]
        error = prediction["force"][piece] - force
        peak = max(float(np.abs(force).max()), 1e-9)
        loaded = np.abs(force) >= RELATIVE_FORCE_FLOOR * peak
        relative = 100.0 * error[loaded] / np.abs(force[loaded])
        rows.append(
            {
                "rollout_id": int(iv.rollout_ids[i]),
                "global_scale": float(iv.global_scale[i]),
                "family": str(iv.family[i]),
                "intervals": int(piece.stop - piece.start),
                "sigma_sq": float(np.sum((prediction["sigma"][piece] - sigma[piece]) ** 2)),
                "force_sq_pct": float(np.sum((100.0 * error / peak) ** 2)),
                "force_relative_sq_pct": float(np.sum(relative**2)),
                "loaded_intervals": int(loaded.sum()),
                "ood_share": float(np.mean(prediction["ood"][piece])) if "ood" in prediction else 0.0,
            }
        )
    for r in rows:
        r["sigma_rmse_mpa"] = float(np.sqrt(r["sigma_sq"] / r["intervals"]))
        r["force_rms_pct_of_peak"] = float(np.sqrt(r["force_sq_pct"] / r["intervals"]))
        r["force_rms_pct_of_current"] = float(np.sqrt(r["force_relative_sq_pct"] / max(r["loaded_intervals"], 1)))
    return rows


def _pool(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """RMS over every interval of these episodes, and the episode spread."""
    if not rows:
        return None
    n = sum(r["intervals"] for r in rows)
    per_episode = sorted(r["sigma_rmse_mpa"] for r in rows)
    return {
        "episodes": len(rows),
        "intervals": n,
        "sigma_rmse_mpa": float(np.sqrt(sum(r["sigma_sq"] for r in rows) / n)),
        "force_rms_pct_of_peak": float(np.sqrt(sum(r["force_sq_pct"] for r in rows) / n)),
        "force_rms_pct_of_current": float(np.sqrt(sum(r["force_relative_sq_pct"] for r in rows)
                                                  / max(sum(r["loaded_intervals"] for r in rows), 1))),
        "episode_sigma_rmse_median_mpa": float(np.median(per_episode)),
        "episode_sigma_rmse_max_mpa": float(per_episode[-1]),
    }


def error_table(iv: Intervals, prediction: dict[str, np.ndarray]) -> dict[str, Any]:
    """Pooled errors overall, in and out of the training λ range, and per family; plus every episode."""
    rows = _episode_errors(iv, prediction)
    lo, hi = TRAINING_RANGE
    inside = [r for r in rows if lo <= r["global_scale"] <= hi]
    outside = [r for r in rows if not lo <= r["global_scale"] <= hi]
    families = sorted({r["family"] for r in rows})
    return {
        "all": _pool(rows),
        "in_range": _pool(inside),
        "out_of_range": _pool(outside),
        "per_family": {f: _pool([r for r in rows if r["family"] == f]) for f in families},
        "episodes": [{k: v for k, v in r.items() if not k.endswith("_sq") and not k.endswith("_sq_pct")}
                     for r in rows],
    }


POSITION_WINDOWS = 40
"""Equal windows of the stroke in the open-loop error by die position: 0.44 mm on the bone (its die-position
features are 0.35 mm wide, 0.73 mm apart), 0.055 mm on the cylinder."""


def by_position(iv: Intervals, prediction: dict[str, np.ndarray], stroke_mm: float) -> list[dict[str, float]]:
    """σ RMSE (MPa) and F RMSE (kN) of the intervals ending in each of ``POSITION_WINDOWS`` equal windows of the
    stroke (mm), by the FE's die position at the interval's end; windows no interval ends in are left out."""
    edges = np.linspace(0.0, stroke_mm, POSITION_WINDOWS + 1)
    window = np.clip(np.searchsorted(edges, iv.end_displacement(), side="right") - 1, 0, POSITION_WINDOWS - 1)
    sigma_error = prediction["sigma"] - iv.sigma()
    force_error_kn = (prediction["force"] - iv.force) / 1000.0
    rows = []
    for k in np.unique(window):
        inside = window == k
        rows.append({
            "from_mm": float(edges[k]),
            "to_mm": float(edges[k + 1]),
            "intervals": int(inside.sum()),
            "sigma_rmse_mpa": float(np.sqrt(np.mean(sigma_error[inside] ** 2))),
            "force_rmse_kn": float(np.sqrt(np.mean(force_error_kn[inside] ** 2))),
        })
    return rows


def closed_loop(surrogate: Surrogate, *, workers: int = 1, mesh: str | None = None, seed: int = 0) -> dict[str, Any]:
    """The baselines on the surrogate and on the FE, five test surfaces each (module docstring)."""
    from forgerl.episode import draw_surface
    from forgerl.material.surface import TEST_SCALES
    from forgerl.registry import make_controller
    from forgerl.rl.evaluate import evaluate
    from forgerl.rl.metrics import summarise

    geometry = geometry_by_name(surrogate.geometry)
    process = SurrogateProcess(surrogate)
    table: dict[str, Any] = {}
    runs: dict[str, dict[str, list[Trajectory]]] = {}
    for name in CLOSED_LOOP_CONTROLLERS:
        fe = evaluate(geometry.name, name, TEST_SCALES, backend="fe", backend_kwargs={"mesh": mesh}, seed=seed,
                      workers=workers)
        # The FE episodes' own surfaces, so both processes meet the same ones by construction.
        model = [
            run_episode(process, make_controller(name), draw_surface(geometry, t.surface_seed, t.global_scale))
            for t in fe
        ]
        runs[name] = {"fe": fe, "surrogate": model}
        table[name] = _compare(summarise(fe), summarise(model))
    return {"controllers": table, "trajectories": runs}


def _compare(fe: dict[str, Any], model: dict[str, Any]) -> dict[str, Any]:
    rows = []
    for a, b in zip(fe["per_surface"], model["per_surface"], strict=True):
        ta, tb = a["processing_time_s"], b["processing_time_s"]
        rows.append(
            {
                "global_scale": a["global_scale"],
                "fe_time_s": ta,
                "surrogate_time_s": tb,
                "time_error_pct": None if ta is None or tb is None else 100.0 * (tb - ta) / ta,
                "fe_share_within_2_mpa": a["share_within_2_mpa"],
                "surrogate_share_within_2_mpa": b["share_within_2_mpa"],
                "share_gap_points": None
                if a["share_within_2_mpa"] is None or b["share_within_2_mpa"] is None
                else 100.0 * (b["share_within_2_mpa"] - a["share_within_2_mpa"]),
            }
        )
    gaps = [abs(r["time_error_pct"]) for r in rows if r["time_error_pct"] is not None]
    shares = [abs(r["share_gap_points"]) for r in rows if r["share_gap_points"] is not None]
    return {
        "per_surface": rows,
        "max_abs_time_error_pct": max(gaps) if gaps else None,
        "max_abs_share_gap_points": max(shares) if shares else None,
        "fe_overall": fe["overall"],
        "surrogate_overall": model["overall"],
    }


def plot(
    iv: Intervals,
    prediction: dict[str, np.ndarray],
    errors: dict[str, Any],
    positions: list[dict[str, float]],
    loop: dict[str, Any] | None,
    out: Path,
) -> list[str]:
    """σ and F of surrogate vs FE over the best, median and worst held-out episode; the error against
    λ_global and against the die position; the closed-loop σ(t) on both processes. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    episodes = errors["episodes"]
    order = np.argsort([e["sigma_rmse_mpa"] for e in episodes])
    picks = {"best": order[0], "median": order[len(order) // 2], "worst": order[-1]}
    pieces = iv.episode_slices()
    figure, axes = plt.subplots(2, 3, figsize=(14, 7), sharex="col")
    t_all = np.zeros(iv.size)
    for piece in pieces:
        t_all[piece] = np.cumsum(iv.dt[piece])
    for col, (label, i) in enumerate(picks.items()):
        piece, e = pieces[i], episodes[i]
        t = t_all[piece]
        axes[0, col].plot(t, iv.sigma()[piece], "k", label="FE")
        axes[0, col].plot(t, prediction["sigma"][piece], "tab:orange", linestyle="--", label="surrogate")
        axes[0, col].set(
            title=f"{label}: rollout {e['rollout_id']}, {e['family']}, λ {e['global_scale']:.3f}\n"
            f"σ RMSE {e['sigma_rmse_mpa']:.2f} MPa, F {e['force_rms_pct_of_peak']:.2f} %",
            ylabel="σ (MPa)",
        )
        axes[1, col].plot(t, iv.force[piece] / 1000, "k")
        axes[1, col].plot(t, prediction["force"][piece] / 1000, "tab:orange", linestyle="--")
        axes[1, col].set(xlabel="time (s)", ylabel="F (kN)")
    axes[0, 0].legend()
    figure.tight_layout()
    figure.savefig(out / "open_loop_episodes.png", dpi=110)
    plt.close(figure)
    written.append("open_loop_episodes.png")

    figure, axis = plt.subplots(figsize=(7, 4))
    scales = [e["global_scale"] for e in episodes]
    axis.scatter(scales, [e["sigma_rmse_mpa"] for e in episodes], s=14)
    axis.axvspan(*TRAINING_RANGE, color="tab:green", alpha=0.15, label="training range of λ")
    axis.set(xlabel="λ_global", ylabel="open-loop σ RMSE (MPa)", title="held-out episodes")
    axis.legend()
    figure.tight_layout()
    figure.savefig(out / "error_vs_scale.png", dpi=110)
    plt.close(figure)
    written.append("error_vs_scale.png")

    figure, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    centres = [0.5 * (w["from_mm"] + w["to_mm"]) for w in positions]
    width = positions[0]["to_mm"] - positions[0]["from_mm"]
    axes[0].bar(centres, [w["sigma_rmse_mpa"] for w in positions], width=0.9 * width)
    axes[0].set(ylabel="σ RMSE (MPa)", title="open-loop error by die position (interval end)")
    axes[1].bar(centres, [w["force_rmse_kn"] for w in positions], width=0.9 * width, color="tab:orange")
    axes[1].set(xlabel="die displacement (mm)", ylabel="F RMSE (kN)")
    figure.tight_layout()
    figure.savefig(out / "error_vs_position.png", dpi=110)
    plt.close(figure)
    written.append("error_vs_position.png")

    if loop is not None:
        figure, axes = plt.subplots(1, len(loop["trajectories"]), figsize=(15, 4), sharey=True)
        for axis, (name, runs) in zip(np.atleast_1d(axes), loop["trajectories"].items(), strict=True):
            for fe, model in zip(runs["fe"], runs["surrogate"], strict=True):
                a, b = fe.arrays(), model.arrays()
                line = axis.plot(a["t"], a["sigma"], linewidth=1)[0]
                axis.plot(b["t"], b["sigma"], color=line.get_color(), linestyle="--", linewidth=1)
            axis.axhspan(59, 63, color="tab:green", alpha=0.2, label="61 ± 2 MPa")
            axis.set(title=f"{name}: FE solid, surrogate dashed", xlabel="time (s)")
        np.atleast_1d(axes)[0].set(ylabel="σ (MPa)")
        np.atleast_1d(axes)[0].legend()
        figure.tight_layout()
        figure.savefig(out / "closed_loop.png", dpi=110)
        plt.close(figure)
        written.append("closed_loop.png")
    return [str(out / name) for name in written]
