"""Loading a dataset for learning: verified shards, per-episode arrays ready for ``torch.from_numpy``,
and a held-out split by surface seed (a surface never appears on both sides)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from forgerl.dataset import storage
from forgerl.errors import InputError


@dataclass(frozen=True)
class Dataset:
    """A loaded dataset.

    :param config: the generation config (from the manifest).
    :param intervals: one array per column of ``storage.INTERVAL_COLUMNS``, all rollouts, sorted by
        (rollout_id, step).
    :param rollouts: one dict per rollout (``storage.ROLLOUT_COLUMNS``; JSON columns parsed), by id.
    :param missing: rollout ids of the config that no shard holds yet (an unfinished run).
    """

    config: dict[str, Any]
    intervals: dict[str, np.ndarray]
    rollouts: list[dict[str, Any]]
    missing: list[int]


def load_dataset(directory: Path) -> Dataset:
    """Read and verify every shard the manifest lists; a damaged shard raises naming its file."""
    manifest = storage.read_manifest(directory)
    if manifest is None:
        raise InputError(f"{directory} holds no dataset ({storage.MANIFEST} not found)")
    interval_tables, rollout_tables = [], []
    for key in sorted(manifest["shards"], key=int):
        intervals, rollouts = storage.read_shard(directory, manifest["shards"][key])
        interval_tables.append(intervals)
        rollout_tables.append(rollouts)
    intervals = (
        pa.concat_tables(interval_tables) if interval_tables else storage.INTERVAL_SCHEMA.empty_table()
    ).sort_by([("rollout_id", "ascending"), ("step", "ascending")])
    rollouts = (
        (pa.concat_tables(rollout_tables) if rollout_tables else storage.ROLLOUT_SCHEMA.empty_table())
        .sort_by("rollout_id")
        .to_pylist()
    )
    for row in rollouts:
        row["surface_params"] = json.loads(row["surface_params"])
        row["family_params"] = json.loads(row["family_params"])
    present = {row["rollout_id"] for row in rollouts}
    return Dataset(
        config=manifest["config"],
        intervals={name: intervals.column(name).to_numpy() for name in storage.INTERVAL_COLUMNS},
        rollouts=rollouts,
        missing=[i for i in range(manifest["config"]["episodes"]) if i not in present],
    )


def split_by_surface_seed(
    dataset: Dataset, holdout_fraction: float = 0.1, seed: int = 0
) -> tuple[list[int], list[int]]:
    """(train, held-out) rollout ids; a random ``holdout_fraction`` of the surface seeds is held out whole.

    Every rollout is on one side, whatever its status (a failed rollout's intervals up to the failure are
    valid data). The surface seed, not the rollout, is the unit: were a surface ever drawn twice, both of
    its rollouts would fall on the same side, so the held-out surfaces are truly unseen.

    :param dataset: the loaded dataset.
    :param holdout_fraction: share of the surface seeds held out (0 … < 1).
    :param seed: seed of the split.
    """
    if not 0.0 <= holdout_fraction < 1.0:
        raise InputError(f"holdout fraction must be in [0, 1), got {holdout_fraction}")
    seeds = sorted({row["surface_seed"] for row in dataset.rollouts})
    held = set(np.random.default_rng(seed).permutation(seeds)[: math.ceil(holdout_fraction * len(seeds))].tolist())
    train = [r["rollout_id"] for r in dataset.rollouts if r["surface_seed"] not in held]
    test = [r["rollout_id"] for r in dataset.rollouts if r["surface_seed"] in held]
    return train, test


def episode_arrays(
    dataset: Dataset, rollout_ids: Sequence[int], columns: Sequence[str] = ("t", "d", "v", "dv", "F", "sigma")
) -> list[np.ndarray]:
    """Per rollout a float32 (intervals, len(columns)) array, C-contiguous, ready for ``torch.from_numpy``.

    :param dataset: the loaded dataset.
    :param rollout_ids: the rollouts, e.g. one side of ``split_by_surface_seed``.
    :param columns: interval columns (``storage.INTERVAL_COLUMNS``; units there), in this order.
    """
    unknown = set(columns) - set(storage.INTERVAL_COLUMNS)
    if unknown:
        raise InputError(f"unknown columns {sorted(unknown)}; allowed: {', '.join(storage.INTERVAL_COLUMNS)}")
    absent = set(rollout_ids) - {row["rollout_id"] for row in dataset.rollouts}
    if absent:
        raise InputError(f"rollouts {sorted(absent)} are not in the dataset")
    ids = dataset.intervals["rollout_id"]
    bounds = np.searchsorted(ids, [(i, i + 1) for i in rollout_ids])
    table = np.stack([dataset.intervals[c].astype(np.float32) for c in columns], axis=1)
    return [np.ascontiguousarray(table[lo:hi]) for lo, hi in bounds]
