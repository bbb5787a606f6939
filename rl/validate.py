"""Validation of a trained agent on the FE (SPEC §7), with the same surfaces on the surrogate.

Protocols:

- ``test``: the five test surfaces (λ 0.95, 1.0325, 1.115, 1.1975, 1.28; surface seeds as ``forgerl evaluate``)
  run to the stroke by the agent on the FE, by the privileged PID on the FE (the best-case reference the
  processing time is compared with) and by the agent on the surrogate.
- ``random``: N surfaces (default 400), λ uniform in 0.95 … 1.28; every episode stops at 100 s of process
  time (σ at 100 s is the figure; the last σ when the stroke is reached sooner), on the FE and on the
  surrogate.
- ``range``: N surfaces (default 800), λ uniform in 0.785 … 1.445, stopped at 100 s like ``random``; the λ
  range held within the band by the rule of ``held_range``.

Resumable: every episode's trajectory is written into the cache folder as it arrives
(``<cache>/<protocol>_seed<S>/<backend>_<controller>/<index>.pkl``, pickles of ``forgerl.episode.Trajectory``
written atomically), and a rerun only runs the missing ones. A cached file is checked against the surface
(seed and λ) it must hold, and the folder's ``made_by.json`` against what makes the episodes now (the
agent file's SHA-256, the surrogate file's SHA-256, the FE mesh): a rerun with another agent into the same
folder is refused instead of mixing its episodes with the cached ones.
"""

from __future__ import annotations

import csv
import json
import pickle
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from forgerl.episode import Trajectory
from forgerl.errors import InputError
from forgerl.files import write_atomically
from forgerl.process import GOAL_STRESS_MPA
from forgerl.rl.evaluate import EvaluationTask, run_evaluation_episode

PROTOCOLS = ("test", "random", "range")
DEFAULT_SURFACES = {"test": 5, "random": 400, "range": 800}
PROTOCOL_SCALES = {"random": (0.95, 1.28), "range": (0.785, 1.445)}
"""λ_global range of the random protocols (SPEC §2, §7)."""

SIGMA_TIME_S = 100
"""Process time (s, = intervals) at which ``random`` and ``range`` read σ and stop the episode."""

RANGE_CENTRE = 1.115
"""λ_global the held range must contain: the median training surface (the goal stress is its peak)."""

RANGE_SHARE = 0.98
"""Share of the points of an interval that must lie inside the band for the interval to count as held."""

BANDS_MPA = (2.0, 5.0)
REFERENCE = "privileged-pid"


@dataclass(frozen=True)
class Surface:
    """One surface of a protocol: its index, roughness seed and λ_global."""

    index: int
    seed: int
    scale: float


def protocol_surfaces(protocol: str, n: int | None, seed: int) -> list[Surface]:
    """The surfaces of a protocol; a prefix of the list is the same for any larger ``n`` (resumable)."""
    from forgerl.material.surface import TEST_SCALES, surface_seeds

    if protocol not in PROTOCOLS:
        raise InputError(f"unknown protocol {protocol!r}; allowed: {', '.join(PROTOCOLS)}")
    if protocol == "test":
        if n not in (None, 5):
            raise InputError(f"--surfaces {n} is not allowed with --protocol test: it has the five test surfaces")
        return [Surface(i, s, x) for i, (s, x) in enumerate(zip(surface_seeds(seed, 5), TEST_SCALES, strict=True))]
    n = DEFAULT_SURFACES[protocol] if n is None else n
    if n < 1:
        raise InputError(f"--surfaces {n} is not allowed; it must be ≥ 1")
    key = PROTOCOLS.index(protocol)
    # Separate generators for seeds and scales: both sequences are prefix-stable in n.
    seeds = np.random.default_rng([seed, key, 0]).integers(0, 2**31 - 1, n)
    scales = np.random.default_rng([seed, key, 1]).uniform(*PROTOCOL_SCALES[protocol], n)
    return [Surface(i, int(s), float(x)) for i, (s, x) in enumerate(zip(seeds, scales, strict=True))]


@dataclass(frozen=True)
class Arm:
    """One controller on one backend over the protocol's surfaces.

    :param label: name in the figures (``agent_fe``, ``agent_surrogate``, ``privileged_pid_fe``).
    :param controller: a controller name of the registry.
    :param controller_kwargs: its arguments.
    :param backend: a backend name.
    :param backend_kwargs: its arguments.
    """

    label: str
    controller: str
    controller_kwargs: Mapping[str, Any]
    backend: str
    backend_kwargs: Mapping[str, Any]


def protocol_arms(protocol: str, agent_kwargs: Mapping[str, Any], fe_kwargs: Mapping[str, Any],
                  surrogate_kwargs: Mapping[str, Any]) -> list[Arm]:
    """The arms of a protocol: the agent on the FE and on the surrogate, plus the reference on the FE for
    ``test``."""
    arms = [Arm("agent_fe", "ddpg", agent_kwargs, "fe", fe_kwargs),
            Arm("agent_surrogate", "ddpg", agent_kwargs, "surrogate", surrogate_kwargs)]
    if protocol == "test":
        arms.append(Arm("privileged_pid_fe", REFERENCE, {}, "fe", fe_kwargs))
    return arms


def _cache_file(folder: Path, arm: Arm, surface: Surface) -> Path:
    return folder / arm.label / f"{surface.index:04d}.pkl"


def _cached(path: Path, surface: Surface) -> Trajectory | None:
    if not path.is_file():
        return None
    with path.open("rb") as f:
        trajectory: Trajectory = pickle.load(f)
    if trajectory.surface_seed != surface.seed or not np.isclose(trajectory.global_scale, surface.scale):
        raise InputError(f"cache {path} holds another surface (seed {trajectory.surface_seed}); use a new --out")
    return trajectory


def check_made_by(folder: Path, made_by: Mapping[str, Any]) -> None:
    """Record what makes the folder's episodes, or InputError if it holds another agent's (module docstring)."""
    stamp = folder / "made_by.json"
    wanted = json.loads(json.dumps(dict(made_by)))
    if stamp.is_file():
        cached = json.loads(stamp.read_text())
        changed = sorted(k for k in set(cached) | set(wanted) if cached.get(k) != wanted.get(k))
        if changed:
            raise InputError(f"cache {folder} holds episodes made with another {', '.join(changed)} "
                             f"({cached.get(changed[0])!r}, now {wanted.get(changed[0])!r}); use a new --out")
        return
    folder.mkdir(parents=True, exist_ok=True)
    write_atomically(stamp, lambda tmp: tmp.write_text(json.dumps(wanted, indent=1)))


def run_protocol(
    geometry: str,
    protocol: str,
    arms: Sequence[Arm],
    surfaces: Sequence[Surface],
    folder: Path,
    *,
    workers: int = 1,
    engine: str = "local",
    progress: bool = True,
) -> dict[str, list[Trajectory]]:
    """Every arm's trajectory on every surface, from the cache where present (module docstring)."""
    from forgerl.dataset.engine import run_tasks

    max_steps = None if protocol == "test" else SIGMA_TIME_S
    results: dict[str, dict[int, Trajectory]] = {arm.label: {} for arm in arms}
    todo: list[tuple[Arm, Surface]] = []
    for arm in arms:
        (folder / arm.label).mkdir(parents=True, exist_ok=True)
        for surface in surfaces:
            cached = _cached(_cache_file(folder, arm, surface), surface)
            if cached is None:
                todo.append((arm, surface))
            else:
                results[arm.label][surface.index] = cached
    # Surrogate episodes first: they take milliseconds, so the first figures exist before the FE runs.
    todo.sort(key=lambda pair: pair[0].backend != "surrogate")
    tasks = [
        EvaluationTask(geometry, arm.controller, dict(arm.controller_kwargs), arm.backend, dict(arm.backend_kwargs),
                       surface.seed, surface.scale, max_steps)
        for arm, surface in todo
    ]

    def store(i: int, trajectory: Trajectory) -> None:
        arm, surface = todo[i]
        data = pickle.dumps(trajectory)
        write_atomically(_cache_file(folder, arm, surface), lambda tmp: tmp.write_bytes(data))
        results[arm.label][surface.index] = trajectory

    if tasks:
        run_tasks(run_evaluation_episode, tasks, store, workers=workers, engine=engine,
                  description=f"{geometry} {protocol}", progress=progress)
    return {label: [by_index[s.index] for s in surfaces] for label, by_index in results.items()}


def sigma_at_end(trajectory: Trajectory) -> float:
    """σ (MPa) of the last interval run: at 100 s, or at the stroke when the episode ended sooner."""
    sigma = trajectory.arrays()["sigma"]
    return float(sigma[-1]) if sigma.size else float("nan")


def band_counts(sigma_mpa: np.ndarray, bands: Sequence[float] = BANDS_MPA) -> dict[str, int]:
    """Points outside each band |σ − 61| ≤ b (a NaN, an episode without an interval, counts as outside)."""
    error = np.abs(np.asarray(sigma_mpa, dtype=np.float64) - GOAL_STRESS_MPA)
    return {f"outside_{b:g}_mpa": int(np.sum(~(error <= b))) for b in bands}


def held_range(scales: np.ndarray, inside: np.ndarray, centre: float = RANGE_CENTRE,
               share: float = RANGE_SHARE) -> dict[str, Any] | None:
    """The widest λ interval [λ_i, λ_j] with λ_i ≤ ``centre`` ≤ λ_j, bounded by sampled points, in which at
    least ``share`` of the points are inside the band; None when no interval qualifies (no point on one side
    of the centre, or too few inside around it).

    :param scales: λ_global of the points.
    :param inside: whether each point is inside the band.
    """
    order = np.argsort(scales)
    lam, ok = np.asarray(scales, dtype=np.float64)[order], np.asarray(inside, dtype=bool)[order]
    below, above = np.flatnonzero(lam <= centre), np.flatnonzero(lam >= centre)
    if not below.size or not above.size:
        return None
    counts = np.concatenate([[0], np.cumsum(ok)])
    i, j = below[:, None], above[None, :]
    n = j - i + 1
    good = (counts[j + 1] - counts[i]) >= share * n
    if not good.any():
        return None
    width = np.where(good, lam[j] - lam[i], -np.inf)
    a, b = np.unravel_index(int(np.argmax(width)), width.shape)
    lo, hi = int(below[a]), int(above[b])
    points = hi - lo + 1
    return {"low": float(lam[lo]), "high": float(lam[hi]), "points": int(points),
            "share_inside": float(ok[lo:hi + 1].mean()), "rule": f"widest λ interval around {centre} with ≥ "
            f"{share:.0%} of its points inside the band"}


def _mean(values: Sequence[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(np.mean(present)) if present else None


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def five_surface_figures(runs: Mapping[str, list[Trajectory]]) -> dict[str, Any]:
    """The ``test`` protocol's figures: each arm's summary, time ratio to the reference, FE-surrogate gap."""
    from forgerl.rl.metrics import summarise

    summaries = {label: summarise(trajectories) for label, trajectories in runs.items()}
    agent, reference = summaries["agent_fe"]["per_surface"], summaries["privileged_pid_fe"]["per_surface"]
    ratios = [_ratio(a["processing_time_s"], r["processing_time_s"]) for a, r in zip(agent, reference, strict=True)]
    known = [r for r in ratios if r is not None]
    return {
        "arms": summaries,
        "time_ratio_to_privileged_pid": ratios,
        "time_ratio_max": max(known) if len(known) == len(ratios) else None,
        "gap": _gap(summaries["agent_fe"]["overall"], summaries["agent_surrogate"]["overall"]),
    }


def _gap(fe: Mapping[str, Any], surrogate: Mapping[str, Any]) -> dict[str, Any]:
    keys = ("episode_reward_mean", "processing_time_mean_s", "share_within_2_mpa", "share_within_5_mpa")
    return {key: {"fe": fe[key], "surrogate": surrogate[key], "fe_over_surrogate": _ratio(fe[key], surrogate[key])}
            for key in keys}


def sigma_figures(runs: Mapping[str, list[Trajectory]], protocol: str) -> dict[str, Any]:
    """The ``random``/``range`` figures per arm: σ at 100 s, band counts, the held range (``range``)."""
    figures: dict[str, Any] = {}
    for label, trajectories in runs.items():
        sigma = np.array([sigma_at_end(t) for t in trajectories])
        scales = np.array([t.global_scale for t in trajectories])
        row: dict[str, Any] = {
            "surfaces": len(trajectories),
            **band_counts(sigma),
            "sigma_min_mpa": float(np.nanmin(sigma)),
            "sigma_max_mpa": float(np.nanmax(sigma)),
            "negative_velocity_or_failed": sum(t.status in ("negative_velocity", "fe_failed") for t in trajectories),
            "episode_reward_mean": float(np.mean([t.episode_reward for t in trajectories])),
        }
        if protocol == "range":
            error = np.abs(sigma - GOAL_STRESS_MPA)
            row["held_range"] = {f"{b:g}_mpa": held_range(scales, error <= b) for b in BANDS_MPA}
        figures[label] = row
    fe, sur = figures["agent_fe"], figures["agent_surrogate"]
    figures["gap"] = {"episode_reward_mean": {"fe": fe["episode_reward_mean"], "surrogate": sur["episode_reward_mean"],
                                              "fe_over_surrogate": _ratio(fe["episode_reward_mean"],
                                                                          sur["episode_reward_mean"])},
                      "sigma_fe_minus_surrogate_mean_mpa": float(np.nanmean(
                          [sigma_at_end(a) - sigma_at_end(b) for a, b in
                           zip(runs["agent_fe"], runs["agent_surrogate"], strict=True)]))}
    return figures


def write_sigma_table(runs: Mapping[str, list[Trajectory]], path: Path) -> None:
    """One CSV row per surface: λ, seed, σ at 100 s and status per arm."""
    labels = list(runs)
    first = runs[labels[0]]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["index", "surface_seed", "global_scale", *[f"sigma_{a}" for a in labels],
                    *[f"status_{a}" for a in labels]])
        for i, t in enumerate(first):
            w.writerow([i, t.surface_seed, f"{t.global_scale:.5f}",
                        *[f"{sigma_at_end(runs[a][i]):.3f}" for a in labels], *[runs[a][i].status for a in labels]])
