"""The validation's figures: training evolution (paper Fig. 17 / 23), σ at 100 s histogram (Fig. 21 / 27) and
σ at 100 s against λ_global (Fig. 22 / 28), FE and surrogate side by side."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from forgerl.episode import Trajectory
from forgerl.process import GOAL_STRESS_MPA

FIGURES = {"cylinder": {"training": 17, "histogram": 21, "range": 22}, "bone": {"training": 23, "histogram": 27,
                                                                           "range": 28}}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_training_log(path: Path) -> dict[str, np.ndarray]:
    """``training.csv`` of a train-policy run as arrays by column."""
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return {key: np.array([float(r[key]) for r in rows]) for key in ("episode", "reward", "average_50", "q0")}


def plot_training(log: Mapping[str, np.ndarray], geometry: str, criterion: float, path: Path) -> None:
    """Episode reward, 50-episode average and episode Q0 over episodes, with the save criterion."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(log["episode"], log["reward"], color="tab:blue", alpha=0.35, lw=0.8, label="episode reward")
    ax.plot(log["episode"], log["average_50"], color="tab:red", label="50-episode average")
    ax.plot(log["episode"], log["q0"], color="tab:orange", lw=0.8, label="episode Q0")
    ax.axhline(criterion, color="k", ls="--", lw=0.8, label=f"save criterion {criterion:g}")
    low = max(-1200.0, float(np.percentile(log["reward"], 5)) - 50.0) if log["reward"].size else -1200.0
    ax.set(xlabel="episode", ylabel="reward", ylim=(low, None),
           title=f"Fig. {FIGURES[geometry]['training']}: training on the surrogate, {geometry}")
    _save(plt, fig, ax, path)


def _save(plt: Any, fig: Any, ax: Any, path: Path) -> None:
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _band(ax: Any, axis: str) -> None:
    span = ax.axvspan if axis == "x" else ax.axhspan
    span(GOAL_STRESS_MPA - 5, GOAL_STRESS_MPA + 5, color="tab:orange", alpha=0.12, label="±5 MPa")
    span(GOAL_STRESS_MPA - 2, GOAL_STRESS_MPA + 2, color="tab:green", alpha=0.2, label="±2 MPa")


def plot_sigma_histogram(sigma: Mapping[str, np.ndarray], geometry: str, path: Path) -> None:
    """Histogram of σ at 100 s per arm (FE, surrogate)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    values = np.concatenate([v[np.isfinite(v)] for v in sigma.values()])
    bins = np.linspace(min(values.min(), GOAL_STRESS_MPA - 6), max(values.max(), GOAL_STRESS_MPA + 6), 41)
    _band(ax, "x")
    for label, v in sigma.items():
        ax.hist(v[np.isfinite(v)], bins=bins, histtype="step", lw=1.5, label=f"{label} ({v.size})")
    ax.set(xlabel="element stress σ at 100 s (MPa)", ylabel="surfaces",
           title=f"Fig. {FIGURES[geometry]['histogram']}: σ at 100 s, λ ∈ U(0.95, 1.28), {geometry}")
    _save(plt, fig, ax, path)


def plot_sigma_range(scales: Mapping[str, np.ndarray], sigma: Mapping[str, np.ndarray], held: Mapping[str, Any],
                     geometry: str, path: Path) -> None:
    """σ at 100 s against λ_global per arm, with the held ±2 MPa range of the FE arm."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    _band(ax, "y")
    for (label, v), marker in zip(sigma.items(), ("o", "x", "^"), strict=False):
        ax.scatter(scales[label], v, s=8, marker=marker, label=label, alpha=0.7)
    for band, style in (("2_mpa", "-"), ("5_mpa", ":")):
        rule = held.get(band)
        if rule is not None:
            for x in (rule["low"], rule["high"]):
                ax.axvline(x, color="k", ls=style, lw=0.8)
    ax.set(xlabel="λ_global", ylabel="element stress σ at 100 s (MPa)",
           title=f"Fig. {FIGURES[geometry]['range']}: σ at 100 s vs λ_global, {geometry} (lines: held range, FE)")
    _save(plt, fig, ax, path)


def sigma_arrays(runs: Mapping[str, Sequence[Trajectory]]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(λ_global, σ at the last interval) per arm."""
    from forgerl.rl.validate import sigma_at_end

    scales = {k: np.array([t.global_scale for t in v]) for k, v in runs.items()}
    sigma = {k: np.array([sigma_at_end(t) for t in v]) for k, v in runs.items()}
    return scales, sigma
