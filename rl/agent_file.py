"""A trained agent on disk: the SB3 zip plus what the controller must check before it trusts it.

SB3 saves an algorithm's public attributes into the zip's ``data`` entry and restores them on load, so the
record travels inside the one file as the attribute ``forgerl``: the geometry, the observation scaling
(force, velocity and stroke scales), the press limit the action was scaled by, the algorithm, the preset
and the surrogate it was trained on (its file's SHA-256 and its dataset's hash; agents saved before the file's
hash was recorded, the shipped ones among them, hold the dataset's hash as ``surrogate_hash``). Loading
compares the geometry and the scaling with the current code's geometry record: an agent trained for other
scales would read wrong observations silently, so a mismatch is an InputError naming both values.
"""

from __future__ import annotations

import io
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from forgerl.errors import InputError
from forgerl.files import MISSING_FILE_HASH, file_hash
from forgerl.process import Geometry, geometry_by_name

SCALING_FIELDS = ("force_scale_n", "velocity_scale_mm_s", "stroke_mm", "max_velocity_change_mm_s")
"""Geometry fields the observation and the action depend on; stored with the agent and checked on load."""

SHIPPED = {"cylinder": "cylinder.zip", "bone": "bone.zip"}
"""The agents shipped in ``rl/agents/``, by geometry."""

CHOSEN = "agent_criterion.zip"
"""The agent saved when the 50-episode average first exceeds the paper's criterion."""

BEST = "agent_best.zip"
"""The agent at the highest 50-episode average above the criterion."""

LAST = "agent_last.zip"

SELECTED = "agent_selected.zip"
"""The agent with the best deterministic score on held-out surrogate surfaces (``forgerl.rl.selection``), when
the run scored them."""


def agent_record(geometry: Geometry, algo: str, preset: dict[str, Any], surrogate_sha256: str,
                 surrogate_dataset_hash: str) -> dict[str, Any]:
    """The record stored with an agent (module docstring)."""
    return {
        "geometry": geometry.name,
        "scaling": {name: getattr(geometry, name) for name in SCALING_FIELDS},
        "algo": algo,
        "preset": preset,
        "surrogate_sha256": surrogate_sha256,
        "surrogate_dataset_hash": surrogate_dataset_hash,
    }


def trained_on(record: dict[str, Any], surrogate_sha256: str, surrogate_dataset_hash: str) -> bool:
    """Whether the agent of this record was trained on the surrogate with this file hash and dataset hash: by
    the file where the record names it, else by the dataset (two fits of one dataset pass that weaker test)."""
    if "surrogate_sha256" in record:
        return bool(record["surrogate_sha256"] == surrogate_sha256)
    return bool(record.get("surrogate_hash") == surrogate_dataset_hash)


def save_agent(model: BaseAlgorithm, path: Path, record: dict[str, Any]) -> None:
    """Write the agent with its record (no replay buffer: the zip stays ≈ 100 kB)."""
    model.forgerl = record  # type: ignore[attr-defined]
    model.save(path)


def _shipped_resource(geometry_name: str) -> Any:
    """The shipped agent's file inside the installed package (it may be missing from an installation)."""
    return resources.files("forgerl.rl").joinpath("agents", SHIPPED.get(geometry_name, "-"))


def agent_hash(agent: str | Path | None, geometry_name: str) -> str:
    """SHA-256 of the agent zip an agent argument loads (a zip, a run folder, or None / ``"shipped"``: the shipped
    one); "missing" when there is none (whoever loads it then fails with the loader's reason)."""
    if agent is None or str(agent) == "shipped":
        return file_hash(_shipped_resource(geometry_name))
    try:
        return file_hash(agent_path(agent))
    except InputError:
        return MISSING_FILE_HASH


def agent_path(agent: str | Path) -> Path:
    """The zip of an agent argument: a zip file, or a train-policy run folder (its chosen agent)."""
    path = Path(agent)
    if path.is_dir():
        # The agent a run folder stands for: the held-out choice, else the best above the criterion, else the
        # first above it, else the last.
        for name in (SELECTED, BEST, CHOSEN, LAST):
            if (path / name).is_file():
                return path / name
        raise InputError(f"run folder {path} holds no agent ({SELECTED}, {BEST}, {CHOSEN} or {LAST})")
    if not path.is_file():
        raise InputError(f"no agent at {path} (an SB3 zip or a train-policy run folder is expected)")
    return path


def algorithm_class(algo: str) -> type[BaseAlgorithm]:
    """The SB3 class of an algorithm name of a record."""
    from stable_baselines3 import DDPG, SAC, TD3

    classes: dict[str, type[BaseAlgorithm]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}
    if algo not in classes:
        raise InputError(f"agent algorithm {algo!r} is unknown; allowed: {', '.join(classes)}")
    return classes[algo]


def _peek_algo(data: bytes, source: str) -> str:
    """The algorithm named in a zip's record, read before choosing the SB3 class to load it with."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            stored = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError) as error:
        raise InputError(f"{source} is not an SB3 agent zip ({type(error).__name__}: {error})") from None
    record = stored.get("forgerl")
    if not isinstance(record, dict) or "algo" not in record:
        raise InputError(f"{source} is an SB3 zip without the forgerl record (geometry, scaling); retrain it")
    return str(record["algo"])


def check_record(record: dict[str, Any], geometry: Geometry, source: str) -> None:
    """InputError unless the agent was trained for this geometry and its observation/action scaling."""
    if record["geometry"] != geometry.name:
        raise InputError(f"{source} is an agent of the {record['geometry']}, not of the {geometry.name}")
    for name in SCALING_FIELDS:
        stored, current = float(record["scaling"][name]), float(getattr(geometry, name))
        if stored != current:
            raise InputError(f"{source} was trained with {name}={stored}; this code's {geometry.name} has {current}")


@lru_cache(maxsize=8)
def _load_bytes(data: bytes, source: str) -> BaseAlgorithm:
    algo = _peek_algo(data, source)
    # The custom policies are imported so that the classes named in the zip resolve.
    import forgerl.rl.policies  # noqa: F401

    return algorithm_class(algo).load(io.BytesIO(data), device="cpu")


def load_agent(agent: str | Path | None, geometry: Geometry | str) -> tuple[BaseAlgorithm, dict[str, Any]]:
    """The agent (None or ``"shipped"``: the one shipped for the geometry) and its record, checked."""
    geometry = geometry_by_name(geometry) if isinstance(geometry, str) else geometry
    if agent is None or str(agent) == "shipped":
        if geometry.name not in SHIPPED:
            raise InputError(f"no shipped agent for geometry {geometry.name!r}; shipped: {', '.join(SHIPPED)}")
        resource = _shipped_resource(geometry.name)
        if not resource.is_file():
            raise InputError(f"the shipped {geometry.name} agent is missing from this installation")
        data, source = resource.read_bytes(), f"shipped agent {SHIPPED[geometry.name]}"
    else:
        path = agent_path(agent)
        data, source = path.read_bytes(), str(path)
    model = _load_bytes(data, source)
    record = model.forgerl  # type: ignore[attr-defined]
    check_record(record, geometry, source)
    return model, record
