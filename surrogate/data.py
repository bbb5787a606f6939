"""FE rollouts as the surrogate learns from them: one row per control interval, one yield table per rollout.

Every interval becomes (d at its start, v, dt) → (group stresses, force, the governing group's ε̄p at its end).
The surface of each rollout is redrawn from its seed and λ_global (a pure function, SPEC §2), so the dataset
needs no stored tables. The split is by surface seed (``forgerl.dataset.loader.split_by_surface_seed``), so
held-out rollouts run on surfaces the model never saw.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forgerl.dataset import storage
from forgerl.dataset.loader import Dataset, load_dataset, split_by_surface_seed
from forgerl.episode import draw_surface
from forgerl.errors import InputError
from forgerl.process import Geometry, geometry_by_name
from forgerl.surrogate.tables import yield_table


def group_columns(geometry: Geometry) -> tuple[str, ...]:
    """Interval columns of the geometry's measured groups: ``sigma_<group>`` for several groups, ``sigma``
    for one (the cylinder's chosen element)."""
    groups = geometry.stress_groups
    return ("sigma",) if len(groups) == 1 else tuple(f"sigma_{g}" for g in groups)

HOLDOUT_FRACTION = 0.2
"""Share of the surface seeds held out of fitting (the issue's split)."""


@dataclass(frozen=True)
class Intervals:
    """Intervals of a set of rollouts, in (rollout, step) order; every array has one entry per interval.

    :param rollout_ids: the rollouts, in order; ``tables[i]`` belongs to ``rollout_ids[i]``.
    :param row: index into ``rollout_ids`` / ``tables`` of each interval's rollout.
    :param first: True on the first interval of each rollout.
    :param d0: die displacement at the interval's start (mm).
    :param v: die velocity (mm/s).
    :param v_prev: die velocity of the interval before (mm/s; the geometry's initial one on the first).
    :param dt: interval length (s).
    :param groups: (G, N) measured group stresses (MPa).
    :param force: die force (N).
    :param plastic_strain: the governing group's ε̄p at the interval's end.
    :param tables: (rollouts, 801·81) flattened yield tables (``forgerl.surrogate.tables``).
    :param global_scale: λ_global of each rollout.
    :param family: velocity-profile family of each rollout.
    """

    rollout_ids: np.ndarray
    row: np.ndarray
    first: np.ndarray
    d0: np.ndarray
    v: np.ndarray
    v_prev: np.ndarray
    dt: np.ndarray
    groups: np.ndarray
    force: np.ndarray
    plastic_strain: np.ndarray
    tables: np.ndarray
    global_scale: np.ndarray
    family: np.ndarray

    @property
    def size(self) -> int:
        return int(self.v.size)

    def episode_slices(self) -> list[slice]:
        """The slice of each rollout's intervals."""
        starts = np.flatnonzero(self.first)
        ends = np.append(starts[1:], self.size)
        return [slice(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]

    def sigma(self) -> np.ndarray:
        """σ (MPa): the largest group stress of each interval."""
        return self.groups.max(axis=0)

    def end_displacement(self) -> np.ndarray:
        """Die displacement (mm) at each interval's end, where σ and F are measured."""
        return self.d0 + self.v * self.dt


def dataset_hash(directory: Path) -> str:
    """SHA-256 of the manifest's config and shard checksums: what a model was trained on."""
    manifest = storage.read_manifest(directory)
    if manifest is None:
        raise InputError(f"{directory} holds no dataset ({storage.MANIFEST} not found)")
    text = json.dumps({"config": manifest["config"], "shards": manifest["shards"]}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def load(directory: Path) -> tuple[Dataset, Geometry]:
    """The dataset and its geometry; an empty or all-failed dataset is an InputError naming the folder."""
    if not Path(directory).is_dir():
        raise InputError(f"--data {directory} is not a folder")
    dataset = load_dataset(Path(directory))
    if not dataset.rollouts or dataset.intervals["t"].size == 0:
        raise InputError(f"{directory} holds no intervals (no finished shard, or every rollout failed at once)")
    return dataset, geometry_by_name(dataset.config["geometry"])


def split(dataset: Dataset, seed: int) -> tuple[list[int], list[int]]:
    """(train, held-out) rollout ids with ``HOLDOUT_FRACTION`` of the surface seeds held out."""
    train, held = split_by_surface_seed(dataset, HOLDOUT_FRACTION, seed)
    if not train or not held:
        raise InputError(f"the dataset has {len(dataset.rollouts)} rollouts: too few to hold out 20 % of them")
    return train, held


def intervals(dataset: Dataset, geometry: Geometry, rollout_ids: list[int]) -> Intervals:
    """The intervals of these rollouts with their yield tables."""
    by_id = {r["rollout_id"]: r for r in dataset.rollouts}
    ids = dataset.intervals["rollout_id"]
    columns = group_columns(geometry)
    kept = [i for i in rollout_ids if np.any(ids == i)]
    bounds = np.searchsorted(ids, [(i, i + 1) for i in kept])
    pieces: dict[str, list[np.ndarray]] = {
        k: [] for k in ("row", "first", "d0", "v", "v_prev", "dt", "F", "eps", "groups")
    }
    tables = []
    for row, (rollout, (lo, hi)) in enumerate(zip(kept, bounds, strict=True)):
        d = dataset.intervals["d"][lo:hi]
        pieces["row"].append(np.full(hi - lo, row))
        pieces["first"].append(np.arange(hi - lo) == 0)
        pieces["d0"].append(np.concatenate(([0.0], d[:-1])))
        v = dataset.intervals["v"][lo:hi]
        pieces["v"].append(v)
        pieces["v_prev"].append(np.concatenate(([geometry.initial_velocity_mm_s], v[:-1])))
        pieces["dt"].append(dataset.intervals["dt"][lo:hi])
        pieces["F"].append(dataset.intervals["F"][lo:hi])
        pieces["eps"].append(dataset.intervals["plastic_strain"][lo:hi])
        pieces["groups"].append(np.stack([dataset.intervals[c][lo:hi] for c in columns]))
        meta = by_id[rollout]
        tables.append(yield_table(draw_surface(geometry, int(meta["surface_seed"]), float(meta["global_scale"]))))
    return Intervals(
        rollout_ids=np.array(kept),
        row=np.concatenate(pieces["row"]),
        first=np.concatenate(pieces["first"]),
        d0=np.concatenate(pieces["d0"]),
        v=np.concatenate(pieces["v"]),
        v_prev=np.concatenate(pieces["v_prev"]),
        dt=np.concatenate(pieces["dt"]),
        groups=np.concatenate(pieces["groups"], axis=1),
        force=np.concatenate(pieces["F"]),
        plastic_strain=np.concatenate(pieces["eps"]),
        tables=np.stack([t.reshape(-1) for t in tables]),
        global_scale=np.array([float(by_id[i]["global_scale"]) for i in kept]),
        family=np.array([by_id[i]["family"] for i in kept]),
    )


def concatenate(parts: list[Intervals]) -> Intervals:
    """One ``Intervals`` of several, in order (the table rows renumbered)."""
    if not parts:
        raise InputError("no rollouts to concatenate")
    offsets = np.cumsum([0] + [p.rollout_ids.size for p in parts[:-1]])
    return Intervals(
        rollout_ids=np.concatenate([p.rollout_ids for p in parts]),
        row=np.concatenate([p.row + o for p, o in zip(parts, offsets, strict=True)]),
        first=np.concatenate([p.first for p in parts]),
        d0=np.concatenate([p.d0 for p in parts]),
        v=np.concatenate([p.v for p in parts]),
        v_prev=np.concatenate([p.v_prev for p in parts]),
        dt=np.concatenate([p.dt for p in parts]),
        groups=np.concatenate([p.groups for p in parts], axis=1),
        force=np.concatenate([p.force for p in parts]),
        plastic_strain=np.concatenate([p.plastic_strain for p in parts]),
        tables=np.concatenate([p.tables for p in parts]),
        global_scale=np.concatenate([p.global_scale for p in parts]),
        family=np.concatenate([p.family for p in parts]),
    )
