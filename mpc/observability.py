"""How much of σ the measured force tells the MPC: its stress prediction replayed on FE rollouts.

The non-privileged MPC never sees σ. It predicts σ of the next interval as λ̂·σ₁, the grey-box σ on the base
material table (λ = 1, no roughness) along the measured die history, with λ̂ the least-squares scale of the
measured force so far (``forgerl.mpc.estimator``). How well that prediction can match the FE bounds the band any
such controller keeps, whatever its planner. ``observability`` replays it on FE rollouts the surrogate never
trained on, against two references:

- ``true surface``: σ from the rollout's own table (what the privileged MPC plans on): the surrogate's own error;
- ``λ_global known``: λ_global·σ₁, the true scale without the roughness layers;
- ``window W``: λ̂ fitted over the last W plastic intervals measured before the interval (``all``: every one);
- ``last interval``: the scale of the one interval before, F/F₁, all that a policy of the current observation
  (d, F, v) without memory has to go by (SPEC §5).

Figures per row, over the plastic intervals (``forgerl.rl.metrics.PLASTIC_STRAIN``) of the rollouts with λ_global
in the training range: RMSE of the predicted σ against the FE's and the share of intervals predicted within
± 2 and ± 5 MPa.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from forgerl.errors import InputError
from forgerl.mpc.estimator import (
    ESTIMATION_START_STRAIN,
    MIN_SAMPLES,
    PRIOR_SCALE,
    SCALE_WINDOW,
    ScaleEstimator,
    check_window,
)
from forgerl.rl.metrics import PLASTIC_STRAIN

ALL = "all"
"""The window token of "every plastic interval so far"."""


def parse_windows(text: str) -> list[int | None]:
    """``"10,40,all"`` → [10, 40, None]; anything else is an InputError naming the bad entry."""
    windows: list[int | None] = []
    for item in (t.strip() for t in text.split(",")):
        if item == ALL:
            windows.append(None)
        elif item.isdigit():
            check_window(int(item), "--windows entry")
            windows.append(int(item))
        else:
            raise InputError(f"--windows entry {item!r} is not allowed; give integers ≥ {MIN_SAMPLES} or '{ALL}', "
                             "e.g. 10,40,all")
    if not windows:
        raise InputError("--windows lists no window")
    return windows


def replayed_scale(measured_force_n: np.ndarray, unit_force_n: np.ndarray, estimating: np.ndarray,
                   window: int | None) -> np.ndarray:
    """λ̂ the MPC plans interval k of one episode with: the fit over the intervals before k that enter it."""
    estimator = ScaleEstimator(window)
    scales = np.empty(measured_force_n.size)
    for k in range(measured_force_n.size):
        scales[k] = estimator.estimate
        if estimating[k]:
            estimator.add(float(measured_force_n[k]), float(unit_force_n[k]))
    return scales


def _last_scale(iv: Any, unit_force_n: np.ndarray, end_strain: np.ndarray) -> np.ndarray:
    """F/F₁ of the interval before, per interval (the prior on each episode's first one and in the elastic rise)."""
    ratio = np.where(end_strain >= ESTIMATION_START_STRAIN, iv.force / np.maximum(unit_force_n, 1e-9), PRIOR_SCALE)
    previous = np.concatenate(([PRIOR_SCALE], ratio[:-1]))
    return np.where(iv.first, PRIOR_SCALE, previous)


def _figures(prediction: np.ndarray, sigma: np.ndarray) -> dict[str, float]:
    error = prediction - sigma
    return {
        "sigma_rmse_mpa": float(np.sqrt(np.mean(error**2))),
        "share_within_2_mpa": float(np.mean(np.abs(error) <= 2.0)),
        "share_within_5_mpa": float(np.mean(np.abs(error) <= 5.0)),
    }


def observability(
    model: Path | None, data: Path, windows: Sequence[int | None], progress: bool = True
) -> dict[str, Any]:
    """The table of the module docstring for a grey-box surrogate on an FE dataset of its geometry."""
    from forgerl.material.surface import base_surface
    from forgerl.surrogate import data as D
    from forgerl.surrogate.artifact import resolve
    from forgerl.surrogate.evaluate import TRAINING_RANGE, open_loop
    from forgerl.surrogate.runs import intervals_with_progress, unseen_rollouts
    from forgerl.surrogate.tables import yield_table

    dataset, geometry = D.load(data)
    surrogate = resolve(str(model) if model is not None else None, geometry.name)
    if surrogate.family != "grey":
        raise InputError(f"the MPC's estimator needs a grey-box surrogate; {model} is {surrogate.family}-box")
    ids, evaluated_on = unseen_rollouts(surrogate, dataset, data)
    iv = intervals_with_progress(dataset, geometry, ids, "surfaces", progress)
    base = yield_table(base_surface(geometry.surface_strain_max, 1.0)).reshape(1, -1)
    unit = open_loop(surrogate, dataclasses.replace(iv, tables=np.repeat(base, len(iv.rollout_ids), axis=0)))
    true = open_loop(surrogate, iv)
    sigma = iv.sigma()
    end_strain = -np.log1p(-np.minimum(iv.end_displacement(), geometry.stroke_mm) / geometry.half_height_mm)
    lam = iv.global_scale[iv.row]
    in_range = (lam >= TRAINING_RANGE[0]) & (lam <= TRAINING_RANGE[1])
    counted = in_range & (end_strain >= PLASTIC_STRAIN)
    if not counted.any():
        raise InputError(f"{data} holds no plastic interval of a surface with λ_global in "
                         f"{TRAINING_RANGE[0]} … {TRAINING_RANGE[1]} that the model did not train on")
    rows = {"true surface": true["sigma"], "λ_global known": lam * unit["sigma"],
            "last interval": _last_scale(iv, unit["force"], end_strain) * unit["sigma"]}
    for window in windows:
        scale = np.empty(iv.size)
        for piece in iv.episode_slices():
            scale[piece] = replayed_scale(iv.force[piece], unit["force"][piece],
                                          end_strain[piece] >= ESTIMATION_START_STRAIN, window)
        rows[f"window {ALL if window is None else window}"] = scale * unit["sigma"]
    return {
        "geometry": geometry.name,
        "model": str(model) if model is not None else "shipped",
        "evaluated_on": evaluated_on,
        "rollouts": len(iv.rollout_ids),
        "rollouts_in_range": int(len(np.unique(iv.row[in_range]))),
        "plastic_intervals": int(counted.sum()),
        "default_window": SCALE_WINDOW,
        "rows": {name: _figures(prediction[counted], sigma[counted]) for name, prediction in rows.items()},
    }
