"""A trained surrogate as one small file: weights, structure, provenance and the training cloud's ranges.

The file is a NumPy ``.npz`` (no pickle): every weight array, plus ``meta``, a JSON string with the schema
version, the geometry, the structure, the hash of the dataset it was trained on, the training settings, the
feature ranges used to flag out-of-distribution intervals, and the figures measured at the end of training.
Loading checks the schema version and, when asked for one, the geometry: a mismatch is an InputError naming
both, never a silently wrong model.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from forgerl.errors import InputError
from forgerl.files import file_hash, write_atomically
from forgerl.surrogate.model import Structure, Weights

SCHEMA_VERSION = 1
MODEL_FILE = "model.npz"
SHIPPED = {"cylinder": "cylinder.npz", "bone": "bone.npz"}
"""The default surrogates shipped in ``surrogate/models/``, by geometry."""



def regenerate_command(dataset_config: dict[str, Any], settings: dict[str, Any]) -> str:
    """The commands that rebuild a model from scratch: its dataset (with the FE model, mesh and every other
    backend argument the dataset's manifest names), then the fit, with their seeds."""
    g = dataset_config["geometry"]
    backend = "" if dataset_config.get("backend", "fe") == "fe" else f" --backend {dataset_config['backend']}"
    backend += "".join(
        f" --mesh {value}" if key == "mesh" else f" --backend-arg {key}={value}"
        for key, value in sorted((dataset_config.get("backend_kwargs") or {}).items()) if value is not None
    )
    floor = settings.get("force_floor", 1.0)
    fit_options = ("" if floor == 1.0 else f" --force-floor {floor:g}") + (
        " --contact-events" if settings.get("contact_events") else "")
    return (
        f"forgerl generate-dataset --geometry {g} --episodes {dataset_config['episodes']} "
        f"--seed {dataset_config['seed']}{backend} --workers 2 --out runs/ds_{g} && "
        f"forgerl train-surrogate --data runs/ds_{g} --family {settings['family']} --seed {settings['seed']} "
        f"--iterations {settings['iterations']}{fit_options} --out runs/surrogate_{g}"
    )


@dataclass(frozen=True)
class Surrogate:
    """A trained model.

    :param geometry: the geometry it was trained for (``cylinder`` or ``bone``).
    :param structure: the model's structure (``forgerl.surrogate.model.Structure``).
    :param weights: float64 weight arrays by name.
    :param feature_low: lower end of the training cloud per monitored feature (``ood_features``).
    :param feature_high: upper end of it.
    :param dataset_hash: SHA-256 of the training dataset (``forgerl.surrogate.data.dataset_hash``).
    :param meta: everything else: settings, dataset config, figures, command.
    """

    geometry: str
    structure: Structure
    weights: Weights
    feature_low: np.ndarray
    feature_high: np.ndarray
    dataset_hash: str
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def family(self) -> str:
        return self.structure.family

    def to_bytes(self) -> bytes:
        header = {
            "schema_version": SCHEMA_VERSION,
            "geometry": self.geometry,
            "structure": asdict(self.structure),
            "dataset_hash": self.dataset_hash,
            "feature_low": self.feature_low.tolist(),
            "feature_high": self.feature_high.tolist(),
            **self.meta,
        }
        buffer = io.BytesIO()
        np.savez_compressed(buffer, meta=np.array(json.dumps(header)), **self.weights)
        return buffer.getvalue()

    def save(self, path: Path) -> None:
        """Write the model atomically (a kill leaves the old file or the new one)."""
        data = self.to_bytes()
        write_atomically(Path(path), lambda tmp: tmp.write_bytes(data))


def _parse(data: Any, source: str, geometry: str | None) -> Surrogate:
    try:
        with np.load(data, allow_pickle=False) as archive:
            header = json.loads(str(archive["meta"]))
            weights = {k: np.asarray(archive[k], dtype=np.float64) for k in archive.files if k != "meta"}
    except (OSError, ValueError, KeyError) as error:
        raise InputError(f"{source} is not a forgerl surrogate ({type(error).__name__}: {error})") from None
    if header.get("schema_version") != SCHEMA_VERSION:
        raise InputError(
            f"{source} has surrogate schema version {header.get('schema_version')}; this code reads {SCHEMA_VERSION}"
        )
    if geometry is not None and header["geometry"] != geometry:
        raise InputError(f"{source} is a surrogate of the {header['geometry']}, not of the {geometry}")
    structure = header.pop("structure")
    structure["groups"] = tuple(structure["groups"])
    structure["event_positions"] = tuple(structure.get("event_positions", ()))
    meta = {k: v for k, v in header.items() if k not in ("schema_version", "geometry", "dataset_hash")}
    return Surrogate(
        geometry=header["geometry"],
        structure=Structure(**structure),
        weights=weights,
        feature_low=np.asarray(meta.pop("feature_low")),
        feature_high=np.asarray(meta.pop("feature_high")),
        dataset_hash=header["dataset_hash"],
        meta=meta,
    )


def _model_path(path: str | Path) -> Path:
    """A model file, or a training run folder's ``model.npz``."""
    path = Path(path)
    return path / MODEL_FILE if path.is_dir() else path


def _shipped_resource(geometry: str) -> Any:
    return resources.files("forgerl.surrogate").joinpath("models", SHIPPED.get(geometry, "-"))


def load(path: str | Path, geometry: str | None = None) -> Surrogate:
    """A model from a file or a training run folder (its ``model.npz``); ``geometry`` is checked if given."""
    path = _model_path(path)
    if not path.is_file():
        raise InputError(f"no surrogate at {path} (a model file or a train-surrogate run folder is expected)")
    return _parse(path, str(path), geometry)


def model_hash(model: str | Path | None, geometry: str) -> str:
    """SHA-256 of the file ``resolve(model, geometry)`` loads (a path, a run folder, or the shipped one);
    "missing" when there is none (whoever loads it then fails with the loader's reason)."""
    return file_hash(_shipped_resource(geometry) if model is None or str(model) == "shipped" else _model_path(model))


def load_shipped(geometry: str) -> Surrogate:
    """The default surrogate shipped in the package for this geometry."""
    if geometry not in SHIPPED:
        raise InputError(f"no shipped surrogate for geometry {geometry!r}; shipped: {', '.join(SHIPPED)}")
    resource = _shipped_resource(geometry)
    if not resource.is_file():
        raise InputError(f"the shipped {geometry} surrogate is missing from this installation")
    return _parse(io.BytesIO(resource.read_bytes()), f"shipped surrogate {SHIPPED[geometry]}", geometry)


def resolve(model: str | Path | None, geometry: str) -> Surrogate:
    """The shipped model (``None`` or ``"shipped"``) or the one at this path, checked against the geometry."""
    if model is None or str(model) == "shipped":
        return load_shipped(geometry)
    return load(model, geometry)
