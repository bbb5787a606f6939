"""Dataset storage: Parquet shards plus a JSON manifest, written atomically.

A dataset folder holds ``manifest.json`` and, per shard k (rollout ids k·S … k·S + S − 1):

- ``shard-kkkkk.intervals.parquet``: one row per control interval (``INTERVAL_COLUMNS``);
- ``shard-kkkkk.rollouts.parquet``: one row per rollout (``ROLLOUT_COLUMNS``).

The manifest records the schema version, the config (with the dataset seed), and per finished shard its
first and last rollout id, surface seeds, status counts and per file its name, row count and sha256. A
shard counts as written only once the manifest lists it; every file (shards and manifest) is written to a
temporary name, flushed to disk and moved into place with ``os.replace``, so a kill at any moment leaves
either the old or the new file, never a torn one.

Columns the process does not report are NaN (floats) or 0 (the FE counters; the homogeneous process
reports its substeps as increments and 0 Newton iterations and cut-backs). ``sigma_base`` /
``sigma_shaft`` are the bone's group stresses, NaN for the cylinder.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from forgerl.errors import InputError
from forgerl.files import TEMPORARY_SUFFIX, write_atomically

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
FLOAT, INT = pa.float64(), pa.int32()

INTERVAL_COLUMNS: Mapping[str, pa.DataType] = {
    "rollout_id": INT,
    "step": INT,
    "t": FLOAT,  # s, end of the interval
    "dt": FLOAT,  # s, interval length (shorter at the stroke)
    "d": FLOAT,  # mm, die displacement at the end
    "v": FLOAT,  # mm/s, die velocity of the interval
    "dv": FLOAT,  # mm/s, applied change before the interval
    "F": FLOAT,  # N, die force averaged over the interval
    "sigma": FLOAT,  # MPa, measured element stress averaged over the interval
    "sigma_base": FLOAT,  # MPa, bone base group (NaN for the cylinder)
    "sigma_shaft": FLOAT,  # MPa, bone shaft group (NaN for the cylinder)
    "plastic_strain": FLOAT,  # chosen element's ε̄p at the end (bone: of the governing group)
    "plastic_strain_rate": FLOAT,  # chosen element's ε̄̇p (1/s) at the end
    "contact_size_mm": FLOAT,  # contact radius (cylinder) or length (bone), mm
    "fe_increments": INT,  # FE increments in the interval (after cut-backs)
    "newton_iterations": INT,  # Newton iterations summed over the interval
    "cutbacks": INT,  # step halvings in the interval
    "reward": FLOAT,
}
"""Per-interval columns and types (units in the comments)."""

PROCESS_INFO_COLUMNS = {
    "plastic_strain": "plastic_strain",
    "plastic_strain_rate": "plastic_strain_rate_per_s",
    "contact_size_mm": "contact_size_mm",
    "fe_increments": "fe_increments",
    "newton_iterations": "newton_iterations",
    "cutbacks": "cutbacks",
}
"""Interval columns taken from ``Measurement.info``, by the info key; a key the process does not report
becomes NaN (float columns) or 0 (the counters)."""

ROLLOUT_COLUMNS: Mapping[str, pa.DataType] = {
    "rollout_id": INT,
    "surface_seed": pa.int64(),
    "global_scale": FLOAT,
    "surface_params": pa.string(),  # JSON: every drawn surface parameter
    "family": pa.string(),
    "family_params": pa.string(),  # JSON: the family's drawn parameters
    "status": pa.string(),  # done | negative_velocity | fe_failed | truncated | error
    "reason": pa.string(),  # why it failed, empty otherwise
    "intervals": INT,
    "processing_time_s": FLOAT,  # s, NaN unless status == done
    "episode_reward": FLOAT,  # sum of the interval rewards, with a failure's penalty
    "wall_time_s": FLOAT,  # s of computer time, the only column that differs between two runs
}
"""Per-rollout columns and types."""

INTERVAL_SCHEMA = pa.schema(list(INTERVAL_COLUMNS.items()))
ROLLOUT_SCHEMA = pa.schema(list(ROLLOUT_COLUMNS.items()))


class DamagedDatasetError(InputError):
    """A shard or the manifest is missing, unreadable or fails its checksum; the message names it."""


def shard_name(index: int, kind: str) -> str:
    """File name of one shard's ``intervals`` or ``rollouts`` table."""
    return f"shard-{index:05d}.{kind}.parquet"


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def own_files(directory: Path) -> list[Path]:
    """The files this module writes into a dataset folder (shards, manifest, temporaries)."""
    return [p for p in directory.iterdir() if p.name == MANIFEST or _is_shard(p.name) or is_temporary(p.name)]


def remove_temporary_files(directory: Path) -> None:
    """Delete temporaries a killed run left behind (a kill skips the clean-up of ``_replace_atomically``)."""
    for path in directory.iterdir():
        if is_temporary(path.name):
            path.unlink()


def _is_shard(name: str) -> bool:
    return name.startswith("shard-") and name.endswith(".parquet")


def is_temporary(name: str) -> bool:
    base = name[1:].split(TEMPORARY_SUFFIX)[0]
    return name.startswith(".") and TEMPORARY_SUFFIX in name and (base == MANIFEST or _is_shard(base))


def write_table(path: Path, rows: Mapping[str, list[Any]], schema: pa.Schema) -> dict[str, Any]:
    """Write one Parquet table atomically; returns its manifest entry (name, rows, sha256)."""
    table = pa.Table.from_pydict(dict(rows), schema=schema)
    write_atomically(path, lambda tmp: pq.write_table(table, tmp))
    return {"name": path.name, "rows": table.num_rows, "sha256": sha256(path)}


def write_manifest(directory: Path, manifest: Mapping[str, Any]) -> None:
    """Write the manifest atomically."""
    text = json.dumps(manifest, indent=1, sort_keys=True)
    write_atomically(directory / MANIFEST, lambda tmp: tmp.write_text(text))


def read_manifest(directory: Path) -> dict[str, Any] | None:
    """The manifest of a dataset folder, or None when there is none."""
    path = directory / MANIFEST
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise DamagedDatasetError(f"damaged manifest {path.name} in {directory}: {error}") from None
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise InputError(
            f"{directory} holds schema version {manifest.get('schema_version')}, this code reads {SCHEMA_VERSION}"
        )
    return manifest


def shard_problem(directory: Path, entry: Mapping[str, Any]) -> str | None:
    """Why a listed shard is unusable (missing file, checksum mismatch), or None when it is intact."""
    for kind in ("intervals", "rollouts"):
        file = entry["files"][kind]
        path = directory / file["name"]
        if not path.exists():
            return f"{file['name']} is missing"
        if sha256(path) != file["sha256"]:
            return f"{file['name']} fails its sha256 checksum"
    return None


def read_shard(directory: Path, entry: Mapping[str, Any]) -> tuple[pa.Table, pa.Table]:
    """Read one verified shard as (intervals, rollouts); a damaged shard raises naming its file."""
    problem = shard_problem(directory, entry)
    if problem is not None:
        raise DamagedDatasetError(f"damaged shard in {directory}: {problem}")
    tables = []
    for kind in ("intervals", "rollouts"):
        name = entry["files"][kind]["name"]
        try:
            tables.append(pq.read_table(directory / name))
        except (OSError, pa.ArrowException) as error:
            raise DamagedDatasetError(f"damaged shard in {directory}: {name} is unreadable ({error})") from None
    return tables[0], tables[1]
