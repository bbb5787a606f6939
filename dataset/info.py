"""What a dataset holds: counts, failures, and coverage of (d, v, σ) and λ_global."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from forgerl.dataset.loader import Dataset
from forgerl.material.surface import DEFAULT_SETTINGS

TRAINING_SCALE_RANGE = DEFAULT_SETTINGS.global_scale_range
"""λ_global range the paper trains on (SPEC §2), marked in the coverage figures."""

COVERAGE_PERCENTILES = (0, 1, 50, 99, 100)


def _coverage(values: np.ndarray) -> dict[str, float] | None:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    return {f"p{p}": float(v) for p, v in zip(COVERAGE_PERCENTILES, np.percentile(finite, COVERAGE_PERCENTILES))}


def _reward_zones(rewards: np.ndarray) -> dict[str, float] | None:
    """Share of intervals in each zone of the paper's reward (SPEC §5), keyed by the reward."""
    if rewards.size == 0:
        return None
    values, counts = np.unique(rewards, return_counts=True)
    return {f"{v:g}": float(c) / rewards.size for v, c in zip(values, counts, strict=True)}


def describe(dataset: Dataset) -> dict[str, Any]:
    """Counts by status and family, failures with reasons, and coverage percentiles."""
    rows = dataset.rollouts
    scales = np.array([r["global_scale"] for r in rows])
    lo, hi = TRAINING_SCALE_RANGE
    failures = [
        {"rollout_id": r["rollout_id"], "status": r["status"], "reason": r["reason"]}
        for r in rows
        if r["status"] in ("fe_failed", "error")
    ]
    times = [r["processing_time_s"] for r in rows if r["status"] == "done"]
    return {
        "geometry": dataset.config["geometry"],
        "backend": dataset.config["backend"],
        "episodes_planned": dataset.config["episodes"],
        "rollouts": len(rows),
        "missing_rollouts": len(dataset.missing),
        "intervals": int(dataset.intervals["t"].size),
        "statuses": dict(sorted(Counter(r["status"] for r in rows).items())),
        "families": dict(sorted(Counter(r["family"] for r in rows).items())),
        "failures": failures,
        "processing_time_s": _coverage(np.array(times)),
        "coverage": {
            "d_mm": _coverage(dataset.intervals["d"]),
            "v_mm_s": _coverage(dataset.intervals["v"]),
            "sigma_mpa": _coverage(dataset.intervals["sigma"]),
            "global_scale": _coverage(scales),
            "share_in_training_scale_range": float(np.mean((scales >= lo) & (scales <= hi))) if rows else None,
            "reward_zones": _reward_zones(dataset.intervals["reward"]),
        },
    }


def plot_coverage(dataset: Dataset, directory: Path) -> list[str]:
    """(d, v) coloured by σ, σ over d, and the λ_global histogram; returns the paths of the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    directory.mkdir(parents=True, exist_ok=True)
    a = dataset.intervals
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    points = axes[0].scatter(a["d"], a["v"], c=a["sigma"], s=2, cmap="viridis", rasterized=True)
    fig.colorbar(points, ax=axes[0], label="σ (MPa)")
    axes[0].set(xlabel="die displacement d (mm)", ylabel="die velocity v (mm/s)", title="coverage of (d, v)")
    axes[1].scatter(a["d"], a["sigma"], s=2, alpha=0.3, rasterized=True)
    axes[1].axhspan(59.0, 63.0, color="tab:green", alpha=0.2, label="61 ± 2 MPa")
    axes[1].set(xlabel="die displacement d (mm)", ylabel="element stress σ (MPa)", title="coverage of σ")
    axes[1].legend()
    axes[2].hist([r["global_scale"] for r in dataset.rollouts], bins=20)
    axes[2].axvspan(*TRAINING_SCALE_RANGE, color="tab:orange", alpha=0.2, label="training range")
    axes[2].set(xlabel="λ_global", ylabel="rollouts", title="surface scales")
    axes[2].yaxis.set_major_locator(MaxNLocator(integer=True))  # a count: no ticks at 0.5 rollouts
    axes[2].legend()
    fig.suptitle(f"{dataset.config['geometry']} dataset, {len(dataset.rollouts)} rollouts")
    fig.tight_layout()
    name = f"{dataset.config['geometry']}_dataset_coverage.png"
    fig.savefig(directory / name, dpi=120)
    plt.close(fig)
    return [str(directory / name)]
