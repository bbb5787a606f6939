"""Every comparison figure, computed in one place from recorded trajectories, the same way for every
controller and every process (FE, homogeneous, surrogate).

Definitions:

- **Plastic interval**: an interval whose end-of-interval global true strain ln(h0/(h0 − d)) is at least
  ``PLASTIC_STRAIN`` = 0.05. Every flow curve of the surfaces peaks below that strain (0.023 at
  0.0013 1/s … 0.037 at 0.05 1/s), so from there on the workpiece flows plastically whatever the
  controller did, and the ramp through the elastic-hardening part (where no controller can hold 61 MPa)
  is left out. The definition uses only the die displacement, so it is the same stretch of stroke for
  every controller and every process; the band shares are taken over these intervals.
- **Processing time**: process time (s) when the stroke is reached; ``None`` when the episode ended
  otherwise (negative velocity, FE failure, step limit).
- **Band shares**: fraction of plastic intervals with |σ − 61 MPa| ≤ 2 MPa and ≤ 5 MPa.
- **Stress spread** across surfaces: the largest difference between the highest and the lowest σ of the
  episodes at the same interval (same process time), over the intervals all episodes have (paper: 17 MPa
  cylinder and 19 MPa bone for the fixed profile).
- **Total variation of the die velocity**: Σ|Δv| over the applied changes (mm/s), the press-wear figure.
- **Episode reward**: the sum of the paper's interval rewards, including a failure penalty.
- **Compute per control step**: wall time of each ``Controller.act`` call (ms), median and max.
- **Controller figures** (``controller``, for controllers that report them, ``forgerl.controller.Diagnosing``):
  the MPC's IPOPT solve times (ms) and failed solves (fallbacks to the shifted plan), and, for a controller
  that estimates λ_global (``scale_estimates``, one per control step), its error against the surface's true
  λ_global: final and median absolute error over the plastic intervals' steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from forgerl.episode import Trajectory
from forgerl.process import GOAL_STRESS_MPA

PLASTIC_STRAIN = 0.05
"""Global true strain from which an interval counts as plastic (module docstring)."""


def plastic_mask(trajectory: Trajectory) -> np.ndarray:
    """Boolean per interval: the interval is plastic (module docstring)."""
    d = trajectory.arrays()["d"]
    return -np.log1p(-d / trajectory.geometry.half_height_mm) >= PLASTIC_STRAIN


def _share(values: np.ndarray) -> float | None:
    return float(values.mean()) if values.size else None


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def controller_figures(trajectory: Trajectory) -> dict[str, Any]:
    """The figures a controller reported about itself (module docstring), summarised; {} when none."""
    raw = trajectory.controller_figures
    figures: dict[str, Any] = {}
    if "solve_times_ms" in raw:
        times = raw["solve_times_ms"]
        figures.update(
            solves=len(times),
            fallbacks=int(raw["fallbacks"]),
            solve_time_median_ms=_median(times),
            solve_time_max_ms=max(times, default=None),
        )
    if raw.get("scale_estimates"):
        estimates = np.asarray(raw["scale_estimates"])
        # Step k's estimate is the one interval k is planned with; a failed last interval has a step but no
        # measurement, so it is left out.
        mask = plastic_mask(trajectory)
        plastic = np.concatenate([mask, np.zeros(max(0, estimates.size - mask.size), bool)])[: estimates.size]
        error = np.abs(estimates - trajectory.global_scale)
        figures.update(
            scale_estimate_final=float(estimates[-1]),
            scale_error_final=float(error[-1]),
            scale_error_median_plastic=_median(error[plastic].tolist()),
        )
    return figures


def episode_metrics(trajectory: Trajectory) -> dict[str, Any]:
    """The per-episode figures of the module docstring (JSON-ready: ``None`` where undefined)."""
    a = trajectory.arrays()
    error = np.abs(a["sigma"] - GOAL_STRESS_MPA)[plastic_mask(trajectory)]
    return {
        "surface_seed": trajectory.surface_seed,
        "global_scale": trajectory.global_scale,
        "status": trajectory.status,
        "reason": trajectory.reason,
        "intervals": int(a["t"].size),
        "processing_time_s": float(a["t"][-1]) if trajectory.status == "done" else None,
        "plastic_intervals": int(error.size),
        "share_within_2_mpa": _share(error <= 2.0),
        "share_within_5_mpa": _share(error <= 5.0),
        "stress_rmse_mpa": float(np.sqrt(np.mean(error**2))) if error.size else None,
        "max_stress_mpa": float(a["sigma"].max()) if a["sigma"].size else None,
        "episode_reward": trajectory.episode_reward,
        "velocity_total_variation_mm_s": trajectory.velocity_total_variation_mm_s,
        "compute_per_step_median_ms": _median(trajectory.act_times_ms),
        "compute_per_step_max_ms": max(trajectory.act_times_ms, default=None),
        "controller": controller_figures(trajectory),
    }


def stress_spread_mpa(trajectories: Sequence[Trajectory]) -> float | None:
    """Largest across-episode difference of σ at the same interval (module docstring)."""
    stresses = [t.arrays()["sigma"] for t in trajectories]
    common = min(s.size for s in stresses)
    if len(stresses) < 2 or common == 0:
        return None
    stacked = np.stack([s[:common] for s in stresses])
    return float((stacked.max(axis=0) - stacked.min(axis=0)).max())


def summarise(trajectories: Sequence[Trajectory]) -> dict[str, Any]:
    """Per-surface figures and the overall ones for one controller on a set of surfaces."""
    rows = [episode_metrics(t) for t in trajectories]
    times = [r["processing_time_s"] for r in rows if r["processing_time_s"] is not None]
    errors = np.concatenate([np.abs(t.arrays()["sigma"] - GOAL_STRESS_MPA)[plastic_mask(t)] for t in trajectories])
    first = trajectories[0]
    return {
        "geometry": first.geometry.name,
        "controller": first.controller,
        "privileged": first.privileged,
        "per_surface": rows,
        "overall": {
            "episodes": len(rows),
            "completed": len(times),
            "processing_time_mean_s": float(np.mean(times)) if times else None,
            "processing_time_min_s": min(times) if times else None,
            "processing_time_max_s": max(times) if times else None,
            "share_within_2_mpa": _share(errors <= 2.0),
            "share_within_5_mpa": _share(errors <= 5.0),
            "stress_rmse_mpa": float(np.sqrt(np.mean(errors**2))) if errors.size else None,
            "max_stress_mpa": max((r["max_stress_mpa"] for r in rows if r["max_stress_mpa"] is not None), default=None),
            "stress_spread_mpa": stress_spread_mpa(trajectories),
            "episode_reward_mean": float(np.mean([r["episode_reward"] for r in rows])),
            "velocity_total_variation_mean_mm_s": float(np.mean([r["velocity_total_variation_mm_s"] for r in rows])),
            "compute_per_step_median_ms": _median([x for t in trajectories for x in t.act_times_ms]),
            "compute_per_step_max_ms": max((x for t in trajectories for x in t.act_times_ms), default=None),
            **_overall_controller_figures(trajectories),
        },
    }


def _overall_controller_figures(trajectories: Sequence[Trajectory]) -> dict[str, Any]:
    """Solve times and fallbacks over every episode (controllers that report them only)."""
    times = [x for t in trajectories for x in t.controller_figures.get("solve_times_ms", ())]
    if not times:
        return {}
    fallbacks = sum(int(t.controller_figures.get("fallbacks", 0)) for t in trajectories)
    return {
        "solve_time_median_ms": _median(times),
        "solve_time_max_ms": max(times),
        "solves": len(times),
        "fallbacks": fallbacks,
        "fallback_share": fallbacks / len(times),
    }
