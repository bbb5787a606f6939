"""Dataset generation: rollouts of the exploration families (``samplers``) on a Process, stored in shards.

Resuming is by construction: a rollout is a pure function of (config, rollout id), shards are fixed
ranges of ids, and a shard exists only once the manifest lists it with its checksums. Rerunning the same
command skips the intact shards, recomputes missing or damaged ones and writes nothing twice. A rollout
that fails (the FE solve diverges, or anything else goes wrong in it) is stored with its status and
reason and the run goes on.
"""

from __future__ import annotations

import inspect
import json
import math
import time
import traceback
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from forgerl.controller import Controller
from forgerl.dataset import storage
from forgerl.dataset.engine import check_engine, check_workers, run_tasks
from forgerl.dataset.samplers import (
    DATASET_SCALE_RANGE,
    FAMILY_WEIGHTS,
    Banded,
    RolloutPlan,
    build_controller,
    plan_rollout,
)
from forgerl.episode import Trajectory, draw_surface, run_episode
from forgerl.errors import InputError
from forgerl.interrupts import Interrupted
from forgerl.limits import normal_mesh
from forgerl.locks import folder_lock
from forgerl.paths import check_output_folder
from forgerl.process import Process, geometry_by_name
from forgerl.registry import BACKENDS, CONTROLLERS, Registry, make_controller, make_process

GROUPS = ("base", "shaft")
"""Bone element groups stored as their own columns (``sigma_base``, ``sigma_shaft``)."""

MAX_DEFAULT_SHARD_SIZE = 10
SHARDS_PER_DATASET = 20
"""The default shard size gives about this many shards, at most ``MAX_DEFAULT_SHARD_SIZE`` rollouts each, so a
kill loses at most the shards being filled, a small share of any dataset (a small one runs shards of one)."""


def default_shard_size(episodes: int) -> int:
    """Rollouts per shard when ``--shard-size`` is not given and the folder holds no dataset yet."""
    return max(1, min(MAX_DEFAULT_SHARD_SIZE, math.ceil(episodes / SHARDS_PER_DATASET)))


def stored_shard_size(out: Path) -> int | None:
    """The shard size of the dataset in ``out`` (a resumed run keeps it), or None where there is none."""
    try:
        manifest = storage.read_manifest(out) if out.is_dir() else None
    except (InputError, OSError):
        return None
    size = manifest.get("config", {}).get("shard_size") if isinstance(manifest, dict) else None
    return size if isinstance(size, int) and size > 0 else None


def _with_defaults(registry: Registry, name: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """``kwargs`` with every argument the factory was not given at its default, as JSON would store it."""
    defaults = {k: p.default for k, p in registry.arguments(name).items() if p.default is not inspect.Parameter.empty}
    return {**json.loads(json.dumps(defaults, default=str)), **kwargs}


def normalised_config(config: dict[str, Any]) -> dict[str, Any]:
    """A stored or new config with its defaults filled in, so that the same dataset written out differently
    (``--mesh 20x32``, the default, or no ``--mesh``; a gain at its default or left out) compares equal."""
    try:
        backend_kwargs = _with_defaults(BACKENDS, config["backend"], dict(config.get("backend_kwargs") or {}))
        if config["backend"] == "fe":
            from forgerl.fe.process import check_model

            backend_kwargs["model"] = check_model(config["geometry"], backend_kwargs.get("model"))
            backend_kwargs["mesh"] = normal_mesh(config["geometry"], backend_kwargs.get("mesh"),
                                                 backend_kwargs["model"])
        normal = {**config, "backend_kwargs": backend_kwargs}
        if config.get("controller") is not None:
            normal["controller_kwargs"] = _with_defaults(
                CONTROLLERS, config["controller"], dict(config.get("controller_kwargs") or {})
            )
    except (InputError, KeyError, TypeError):
        return config  # not a config this code can fill in: it compares as written
    return normal


@dataclass(frozen=True)
class DatasetConfig:
    """What decides the content of a dataset (workers and engine do not: any of them gives the same rows).

    :param geometry: ``cylinder`` or ``bone``.
    :param episodes: number of rollouts N (> 0).
    :param seed: dataset seed; rollout i's plan depends on (seed, i) only.
    :param backend: a name of ``forgerl.registry.BACKENDS`` (``fe``, ``homogeneous``, ...).
    :param backend_kwargs: the backend factory's keyword arguments (the FE's ``mesh``, ...).
    :param controller: a name of ``forgerl.registry.CONTROLLERS`` that runs every rollout (inside the same
        velocity band as the families); None: the exploration families of ``samplers``.
    :param controller_kwargs: the controller factory's keyword arguments.
    :param shard_size: rollouts per shard (the unit of resumption).
    :param scale_range: λ_global range of the surfaces.
    :param family_weights: share of each profile family.
    """

    geometry: str
    episodes: int
    seed: int = 0
    backend: str = "fe"
    backend_kwargs: dict[str, Any] = field(default_factory=dict)
    controller: str | None = None
    controller_kwargs: dict[str, Any] = field(default_factory=dict)
    shard_size: int = 10
    scale_range: tuple[float, float] = DATASET_SCALE_RANGE
    family_weights: dict[str, float] = field(default_factory=lambda: dict(FAMILY_WEIGHTS))

    def __post_init__(self) -> None:
        if self.episodes <= 0:
            raise InputError(f"--episodes must be > 0, got {self.episodes}")
        if self.shard_size <= 0:
            raise InputError(f"--shard-size must be > 0, got {self.shard_size}")
        unknown = set(self.family_weights) - set(FAMILY_WEIGHTS)
        if unknown or min(self.family_weights.values()) < 0 or sum(self.family_weights.values()) <= 0:
            raise InputError(f"family weights must be ≥ 0, not all 0, over {', '.join(FAMILY_WEIGHTS)}")
        if self.controller is None and self.controller_kwargs:
            raise InputError(f"controller arguments {', '.join(self.controller_kwargs)} need a controller")
        if self.controller is not None:
            CONTROLLERS.check(self.controller, self.controller_kwargs)

    def to_json(self) -> dict[str, Any]:
        """The config as stored in the manifest (lists, not tuples, so it compares equal after a reload)."""
        return json.loads(json.dumps(asdict(self)))

    @property
    def shards(self) -> int:
        return math.ceil(self.episodes / self.shard_size)

    def shard_ids(self, shard: int) -> range:
        return range(shard * self.shard_size, min((shard + 1) * self.shard_size, self.episodes))


@dataclass(frozen=True)
class RolloutTask:
    """One rollout to run (picklable for process pools and Ray)."""

    config: DatasetConfig
    rollout_id: int


def _process(config: DatasetConfig) -> Process:
    """A new Process per rollout: a rollout is then a function of its task alone, whatever ran before it in
    the same worker, by construction; building one takes 10–50 ms, nothing next to a rollout."""
    return make_process(geometry_by_name(config.geometry), config.backend, config.backend_kwargs)


def _controller(config: DatasetConfig, plan: RolloutPlan) -> Controller:
    """The plan's exploration family, or the config's one controller inside the same velocity band."""
    if config.controller is None:
        return build_controller(plan)
    return Banded(make_controller(config.controller, config.controller_kwargs))


def interval_rows(rollout_id: int, trajectory: Trajectory) -> dict[str, list[Any]]:
    """Per-interval rows of one trajectory (``storage.INTERVAL_COLUMNS``)."""
    a = trajectory.arrays()
    infos = [m.info for m in trajectory.measurements[1:]]
    n = a["t"].size
    rows: dict[str, list[Any]] = {
        "rollout_id": [rollout_id] * n,
        "step": list(range(n)),
        **{k: a[k].tolist() for k in ("t", "dt", "d", "v", "dv", "F", "sigma", "reward")},
    }
    for group in GROUPS:
        rows[f"sigma_{group}"] = [float(i.get("group_stress_mpa", {}).get(group, math.nan)) for i in infos]
    for column, key in storage.PROCESS_INFO_COLUMNS.items():
        missing = math.nan if storage.INTERVAL_COLUMNS[column] == storage.FLOAT else 0
        rows[column] = [i.get(key, missing) for i in infos]
    return rows


def run_rollout(task: RolloutTask) -> dict[str, Any]:
    """Run one rollout; any failure is recorded in its row (status and reason), never raised."""
    config = task.config
    plan = plan_rollout(config.seed, task.rollout_id, config.family_weights, config.scale_range)
    start = time.perf_counter()
    intervals: dict[str, list[Any]] = {name: [] for name in storage.INTERVAL_COLUMNS}
    surface_params: dict[str, float] = {}
    status, reason, reward_sum, processing_time = "error", "", math.nan, math.nan
    try:
        geometry = geometry_by_name(config.geometry)
        surface = draw_surface(geometry, plan.surface_seed, plan.global_scale)
        surface_params = {k: float(v) for k, v in surface.parameters.items()}
        process = _process(config)
        trajectory = run_episode(process, _controller(config, plan), surface)
        intervals = interval_rows(task.rollout_id, trajectory)
        status, reason = trajectory.status, trajectory.reason
        reward_sum = trajectory.episode_reward
        if status == "done":
            processing_time = trajectory.measurements[-1].time_s
    except Exception as error:  # noqa: BLE001 - one broken rollout must not stop a long run
        reason = "".join(traceback.format_exception_only(error)).strip()
    rollout = {
        "rollout_id": task.rollout_id,
        "surface_seed": plan.surface_seed,
        "global_scale": plan.global_scale,
        "surface_params": json.dumps(surface_params, sort_keys=True),
        "family": plan.family if config.controller is None else config.controller,
        "family_params": json.dumps(plan.params, sort_keys=True),
        "status": status,
        "reason": reason,
        "intervals": len(intervals["t"]),
        "processing_time_s": processing_time,
        "episode_reward": reward_sum,
        "wall_time_s": time.perf_counter() - start,
    }
    return {"intervals": intervals, "rollout": rollout}


def _prepare_folder(out: Path, config: DatasetConfig, force: bool) -> dict[str, Any]:
    """The manifest to continue from: the folder's own when its config matches, a fresh one otherwise.

    Refuses (nothing touched) a folder that holds a dataset of another config or other files, unless
    ``force``; ``force`` then deletes this code's own files only (shards, manifest), never anything else.
    """
    # Stored with its defaults filled in, so the manifest names the FE model and mesh the rows came from.
    fresh = {"schema_version": storage.SCHEMA_VERSION, "config": normalised_config(config.to_json()), "shards": {}}
    if not out.exists():
        out.mkdir(parents=True)
        return fresh
    if not out.is_dir():
        raise InputError(f"--out {out} is not a folder")
    try:
        manifest = storage.read_manifest(out)
    except InputError:
        if not force:
            raise
        manifest = None
    stored, wanted = normalised_config(manifest["config"]) if manifest is not None else None, fresh["config"]
    if manifest is not None and stored == wanted:
        return manifest
    if manifest is not None and grows(stored, wanted):
        return _grown(manifest, wanted)
    if not force:
        if manifest is not None:
            differs = sorted(k for k in wanted if stored.get(k) != wanted[k])
            raise InputError(
                f"{out} holds a dataset made with another config (differs in: {', '.join(differs)}); "
                "use another --out, the same settings, or --force to replace it"
            )
        if any(not storage.is_temporary(p.name) for p in out.iterdir()):
            raise InputError(f"--out {out} is not empty and holds no dataset manifest; use --force to write into it")
    for path in storage.own_files(out):
        path.unlink()
    return fresh


def grows(stored: dict[str, Any], wanted: dict[str, Any]) -> bool:
    """True where ``wanted`` is ``stored`` with more rollouts: rollout i depends on (seed, i) only, so the
    stored rollouts are the first ones of the larger dataset."""
    same = all(stored.get(k) == wanted[k] for k in wanted if k != "episodes")
    return same and isinstance(stored.get("episodes"), int) and wanted["episodes"] > stored["episodes"]


def _grown(manifest: dict[str, Any], wanted: dict[str, Any]) -> dict[str, Any]:
    """The manifest of a dataset grown to ``wanted["episodes"]``; a last shard that was cut short by the old
    count is dropped, to be run again whole."""
    size, old_episodes = wanted["shard_size"], manifest["config"]["episodes"]
    short = old_episodes // size if old_episodes % size else None
    shards = {k: v for k, v in manifest["shards"].items() if int(k) != short}
    return {**manifest, "config": wanted, "shards": shards}


def generate(
    config: DatasetConfig,
    out: Path,
    *,
    workers: int = 1,
    engine: str = "local",
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Generate (or resume) the dataset of ``config`` in ``out``; returns the run's figures.

    :param config: what the dataset holds.
    :param out: the dataset folder (created, resumed, or with ``force`` replaced).
    :param workers: parallel rollouts (1 … CPU count).
    :param engine: ``local`` (process pool) or ``ray``.
    :param force: replace a dataset of another config.
    :param progress: show a progress bar on stderr.
    """
    check_workers(workers)
    check_engine(engine)
    # Building the process checks geometry, backend and mesh before any file is touched.
    _process(config)
    check_output_folder(out, "--out")
    with folder_lock(out, "--out"):
        return _generate_locked(config, out, workers, engine, force, progress)


def _generate_locked(
    config: DatasetConfig, out: Path, workers: int, engine: str, force: bool, progress: bool
) -> dict[str, Any]:
    """``generate`` while this run holds the folder's lock."""
    manifest = _prepare_folder(out, config, force)
    storage.remove_temporary_files(out)
    damaged = []
    for key, entry in list(manifest["shards"].items()):
        problem = storage.shard_problem(out, entry)
        if problem is not None:
            damaged.append(problem)
            del manifest["shards"][key]
    kept = len(manifest["shards"])
    todo = [s for s in range(config.shards) if str(s) not in manifest["shards"]]
    tasks = [RolloutTask(config, i) for s in todo for i in config.shard_ids(s)]
    pending: dict[int, dict[int, dict[str, Any]]] = {s: {} for s in todo}

    def on_result(index: int, result: dict[str, Any]) -> None:
        rollout_id = tasks[index].rollout_id
        shard = rollout_id // config.shard_size
        pending[shard][rollout_id] = result
        if len(pending[shard]) == len(config.shard_ids(shard)):
            manifest["shards"][str(shard)] = _write_shard(out, shard, pending.pop(shard))
            storage.write_manifest(out, manifest)

    storage.write_manifest(out, manifest)
    start = time.perf_counter()
    try:
        run_tasks(
            run_rollout, tasks, on_result, workers=workers, engine=engine, description=config.geometry,
            progress=progress,
        )
    except KeyboardInterrupt as interrupt:
        stored = sum(len(config.shard_ids(int(shard))) for shard in manifest["shards"])
        raise Interrupted.after(
            interrupt, f"interrupted after {stored} of {config.episodes} rollouts; the same command resumes"
        ) from None
    wall = time.perf_counter() - start
    statuses: Counter[str] = Counter()
    for entry in manifest["shards"].values():
        statuses.update(entry["statuses"])
    return {
        "out": str(out),
        "geometry": config.geometry,
        "backend": config.backend,
        "backend_kwargs": config.backend_kwargs,
        "controller": config.controller,
        "controller_kwargs": config.controller_kwargs,
        "mesh": config.backend_kwargs.get("mesh"),
        "engine": engine,
        "workers": workers,
        "episodes": config.episodes,
        "shards": config.shards,
        "shards_resumed": kept,
        "damaged_shards_recomputed": damaged,
        "rollouts_run": len(tasks),
        "statuses": dict(sorted(statuses.items())),
        "intervals": int(sum(e["files"]["intervals"]["rows"] for e in manifest["shards"].values())),
        "wall_time_s": wall,
        "rollouts_per_hour": 3600.0 * len(tasks) / wall if tasks and wall > 0 else None,
    }


def _write_shard(out: Path, shard: int, results: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """Write one finished shard's two tables; returns its manifest entry."""
    ids = sorted(results)
    intervals: dict[str, list[Any]] = {name: [] for name in storage.INTERVAL_COLUMNS}
    rollouts: dict[str, list[Any]] = {name: [] for name in storage.ROLLOUT_COLUMNS}
    for rollout_id in ids:
        for name, values in results[rollout_id]["intervals"].items():
            intervals[name].extend(values)
        for name, value in results[rollout_id]["rollout"].items():
            rollouts[name].append(value)
    tables = {"intervals": (intervals, storage.INTERVAL_SCHEMA), "rollouts": (rollouts, storage.ROLLOUT_SCHEMA)}
    files = {
        kind: storage.write_table(out / storage.shard_name(shard, kind), rows, schema)
        for kind, (rows, schema) in tables.items()
    }
    return {
        "rollout_ids": [ids[0], ids[-1]],
        "surface_seeds": rollouts["surface_seed"],
        "files": files,
        "statuses": dict(Counter(rollouts["status"])),
    }
