"""``train-surrogate`` and ``eval-surrogate`` as functions: a run folder in, figures out.

A training run folder holds ``settings.json`` (the settings, seed, dataset folder, config and hash, the
split's rollout ids), ``losses.csv`` (loss per iteration), ``model.npz`` (``forgerl.surrogate.artifact``) and
``metrics.json`` (the held-out open-loop figures at the end of training). The same command with the same data
and seed reproduces the model bit for bit on the same machine.
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from forgerl.dataset.generate import grows, normalised_config
from forgerl.errors import InputError
from forgerl.files import write_atomically
from forgerl.locks import folder_lock
from forgerl.paths import check_output_folder, save
from forgerl.surrogate import data as D
from forgerl.surrogate import evaluate as E
from forgerl.surrogate.artifact import MODEL_FILE, Surrogate, regenerate_command, resolve
from forgerl.surrogate.train import TrainSettings, contact_events, fit, monitored_range, structure_for

RUN_FILES = ("settings.json", "losses.csv", MODEL_FILE, "metrics.json")


def _check_out(out: Path, force: bool) -> None:
    """Refuse, before any work, an output that is not a writable folder or a folder holding something else."""
    check_output_folder(out, "--out")
    if out.is_dir() and any(out.iterdir()) and not force:
        if not (out / MODEL_FILE).exists():
            raise InputError(f"--out {out} is a non-empty folder that holds no surrogate run; choose another")
        raise InputError(f"--out {out} holds a surrogate run already; pass --force to replace it")


def intervals_with_progress(dataset: Any, geometry: Any, ids: list[int], label: str, progress: bool) -> D.Intervals:
    """Intervals of these rollouts, a progress bar over the surface redraws (the slow part)."""
    chunks = [ids[i : i + 10] for i in range(0, len(ids), 10)]
    parts = [D.intervals(dataset, geometry, chunk) for chunk in tqdm(chunks, desc=label, disable=not progress)]
    return D.concatenate(parts)


def train_run(
    data: Path, out: Path, settings: TrainSettings, *, force: bool = False, progress: bool = True
) -> dict[str, Any]:
    """Train one surrogate into ``out`` (module docstring); returns the figures printed by the command."""
    dataset, geometry = D.load(data)
    _check_out(out, force)
    start = time.perf_counter()
    train_ids, held_ids = D.split(dataset, settings.seed)
    train = intervals_with_progress(dataset, geometry, train_ids, "surfaces (train)", progress)
    held = intervals_with_progress(dataset, geometry, held_ids, "surfaces (held out)", progress)
    prepared = time.perf_counter() - start
    events = contact_events(train, geometry.stroke_mm) if settings.contact_events else ()
    structure = structure_for(geometry, settings, events)
    weights, losses, fit_time = fit(structure, train, settings, progress=progress)
    low, high = monitored_range(structure, weights, train)
    dataset_hash = D.dataset_hash(data)
    meta = {
        "settings": settings.to_json(),
        "dataset": {"config": dataset.config, "train_rollouts": len(train_ids), "held_out_ids": held_ids},
        "regenerate": regenerate_command(dataset.config, settings.to_json()),
    }
    surrogate = Surrogate(geometry.name, structure, weights, low, high, dataset_hash, meta)
    metrics = E.error_table(held, E.open_loop(surrogate, held))
    figures: dict[str, Any] = {
        "geometry": geometry.name,
        "family": settings.family,
        "out": str(out),
        "train_rollouts": len(train_ids),
        "held_out_rollouts": len(held_ids),
        "train_intervals": train.size,
        "prepare_time_s": prepared,
        "fit_time_s": fit_time,
        "total_time_s": time.perf_counter() - start,
        "final_loss": losses[-1],
        "model_bytes": len(surrogate.to_bytes()),
        "held_out": {k: metrics[k] for k in ("all", "in_range", "out_of_range")},
    }
    settings_record = {**meta, "dataset_folder": str(data), "dataset_hash": dataset_hash, "train_ids": train_ids}

    def write_run() -> str:
        with folder_lock(out, "--out"):
            _write_json(out / "settings.json", settings_record)
            _write_losses(out / "losses.csv", losses)
            surrogate.save(out / MODEL_FILE)
            _write_json(out / "metrics.json", {**figures, "per_family": metrics["per_family"]})
        return str(out / MODEL_FILE)

    save(figures, "model", "--out", write_run)
    return figures


def _write_json(path: Path, value: Any) -> None:
    text = json.dumps(value, indent=1, sort_keys=True)
    write_atomically(path, lambda tmp: tmp.write_text(text))


def _write_losses(path: Path, losses: list[float]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["iteration", "loss"])
    writer.writerows([i, f"{v:.8g}"] for i, v in enumerate(losses))
    write_atomically(path, lambda tmp: tmp.write_text(buffer.getvalue()))


def unseen_rollouts(surrogate: Surrogate, dataset: Any, data: Path) -> tuple[list[int], str]:
    """The rollouts of the dataset in ``data`` that the model never trained on, and which they are: the held-out
    split on its own dataset; the split and every rollout added since on a grown one
    (``forgerl.dataset.generate.grows``); every rollout on any other dataset of the same geometry."""
    everything = [r["rollout_id"] for r in dataset.rollouts]
    record = surrogate.meta.get("dataset")
    if record is None:  # a model built in code, trained on no dataset
        return everything, "every rollout (the model names no dataset)"
    held = list(record["held_out_ids"])
    if D.dataset_hash(data) == surrogate.dataset_hash:
        return held, "held-out split"
    trained = normalised_config(record["config"])
    if grows(trained, normalised_config(dataset.config)):
        added = [i for i in everything if i >= trained["episodes"]]
        held_set = set(held)
        kept = [i for i in everything if i in held_set]
        return kept + added, "held-out split and the rollouts added since (a grown dataset)"
    return everything, "every rollout (another dataset)"


def evaluate_run(
    model: Path,
    data: Path,
    *,
    plot: Path | None = None,
    closed_loop: bool = True,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Every figure of ``forgerl.surrogate.evaluate`` for a model on a dataset.

    On the dataset the model was trained on, the held-out rollouts are those of its split; on any other
    dataset of the same geometry every rollout is new to the model.
    """
    dataset, geometry = D.load(data)
    surrogate = resolve(model, geometry.name)
    check_output_folder(plot, "--plot")
    ids, evaluated_on = unseen_rollouts(surrogate, dataset, data)
    held = intervals_with_progress(dataset, geometry, ids, "surfaces", progress)
    prediction = E.open_loop(surrogate, held)
    errors = E.error_table(held, prediction)
    positions = E.by_position(held, prediction, geometry.stroke_mm)
    step = E.error_table(held, E.one_step(surrogate, held))
    figures: dict[str, Any] = {
        "geometry": geometry.name,
        "family": surrogate.family,
        "model": str(model),
        "evaluated_on": evaluated_on,
        "open_loop": {k: errors[k] for k in ("all", "in_range", "out_of_range", "per_family")},
        "open_loop_by_position": positions,
        "one_step": {k: step[k] for k in ("all", "in_range", "out_of_range", "per_family")},
        "out_of_distribution_share": float(np.mean(prediction["ood"])),
        "max_displacement_mismatch_mm": float(np.max(np.abs(prediction["d"] - held.end_displacement()))),
    }
    loop = None
    if closed_loop:
        loop = E.closed_loop(surrogate, workers=workers)
        figures["closed_loop"] = loop["controllers"]
    if plot is not None:
        save(figures, "plots", "--plot", lambda: E.plot(held, prediction, errors, positions, loop, plot))
    return figures
