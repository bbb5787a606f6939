"""Dataset generation, storage, resuming, failure records, loading and the two dataset subcommands."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from forgerl.dataset import generate as generation
from forgerl.dataset import storage
from forgerl.dataset.generate import DatasetConfig, generate, normalised_config
from forgerl.dataset.loader import episode_arrays, load_dataset, split_by_surface_seed
from forgerl.dataset.samplers import FAMILY_WEIGHTS, Banded, build_controller, plan_rollout
from forgerl.episode import FAILURE_REWARD, draw_surface, run_episode
from forgerl.errors import InputError
from forgerl.fe.solver import FESolverError
from forgerl.material.homogeneous import HomogeneousProcess
from forgerl.process import CYLINDER, GOAL_STRESS_MPA
from forgerl.registry import make_process
from tests.cli import assert_usage_error, run_in_process, run_json


def _config(episodes=4, **kw):
    return DatasetConfig(geometry="cylinder", episodes=episodes, seed=7, backend="homogeneous", shard_size=2, **kw)


def _content(directory):
    """Everything a dataset holds but the computer time, comparable with ==."""
    dataset = load_dataset(directory)
    rollouts = [{k: v for k, v in row.items() if k != "wall_time_s"} for row in dataset.rollouts]
    # NaN-safe: the cylinder's bone-group columns are NaN.
    intervals = {k: np.nan_to_num(v, nan=-1.0).tolist() for k, v in dataset.intervals.items()}
    return rollouts, intervals


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A finished 4-rollout dataset of ``_config()`` (2 shards)."""
    out = tmp_path_factory.mktemp("reference")
    figures = generate(_config(), out, progress=False)
    return out, figures


def test_generate_writes_shards_manifest_and_every_column(reference):
    out, figures = reference
    assert figures["statuses"] == {"done": 4} and figures["shards"] == 2 and figures["rollouts_run"] == 4
    manifest = json.loads((out / storage.MANIFEST).read_text())
    assert manifest["schema_version"] == storage.SCHEMA_VERSION
    # The config as given, with the backend's defaults named (so the rows say what made them).
    assert manifest["config"] == {**_config().to_json(), "backend_kwargs": {"stress_factor": 1.0}}
    assert manifest["config"]["seed"] == 7
    for key, entry in manifest["shards"].items():
        assert entry["rollout_ids"] == [2 * int(key), 2 * int(key) + 1]
        assert len(entry["surface_seeds"]) == 2
        for file in entry["files"].values():
            assert storage.sha256(out / file["name"]) == file["sha256"]
    dataset = load_dataset(out)
    assert [r["rollout_id"] for r in dataset.rollouts] == [0, 1, 2, 3] and dataset.missing == []
    assert set(dataset.intervals) == set(storage.INTERVAL_COLUMNS)
    for row in dataset.rollouts:
        plan = plan_rollout(7, row["rollout_id"])
        assert row["surface_seed"] == plan.surface_seed and row["family"] == plan.family
        assert row["surface_params"]["global_scale"] == row["global_scale"] == plan.global_scale
        assert {"cl_1", "amplitude_3", "sigmoid_centre"} <= set(row["surface_params"])
        assert row["family_params"] == plan.params
        assert row["status"] == "done" and row["reason"] == ""
        mine = dataset.intervals["rollout_id"] == row["rollout_id"]
        assert mine.sum() == row["intervals"]
        assert dataset.intervals["t"][mine][-1] == pytest.approx(row["processing_time_s"])
        assert dataset.intervals["d"][mine][-1] == pytest.approx(CYLINDER.stroke_mm)
    a = dataset.intervals
    assert np.isnan(a["sigma_base"]).all() and np.isnan(a["sigma_shaft"]).all()  # bone groups only
    assert (a["plastic_strain"] > 0).all() and (a["plastic_strain_rate"] > 0).all()
    assert (a["contact_size_mm"] >= 2.5).all() and (a["fe_increments"] >= 1).all()
    same_rollout = np.diff(a["rollout_id"]) == 0
    assert np.allclose(np.diff(a["v"])[same_rollout], a["dv"][1:][same_rollout], rtol=0.0, atol=1e-15)


def test_loader_split_is_disjoint_by_surface_seed_and_arrays_feed_torch(reference):
    torch = pytest.importorskip("torch")
    dataset = load_dataset(reference[0])
    train, held = split_by_surface_seed(dataset, holdout_fraction=0.5, seed=1)
    assert len(held) == 2 and sorted(train + held) == [0, 1, 2, 3]
    seed_of = {r["rollout_id"]: r["surface_seed"] for r in dataset.rollouts}
    assert {seed_of[i] for i in train}.isdisjoint({seed_of[i] for i in held})
    assert split_by_surface_seed(dataset, 0.5, seed=1) == (train, held)
    arrays = episode_arrays(dataset, held, columns=("d", "v", "F", "sigma"))
    rows = {r["rollout_id"]: r["intervals"] for r in dataset.rollouts}
    assert [x.shape for x in arrays] == [(rows[i], 4) for i in held]
    tensor = torch.from_numpy(arrays[0])
    assert tensor.dtype == torch.float32 and tensor.shape == arrays[0].shape
    with pytest.raises(InputError, match="rollouts \\[9\\] are not in the dataset"):
        episode_arrays(dataset, [9])
    with pytest.raises(InputError, match="unknown columns \\['stress'\\]"):
        episode_arrays(dataset, train, columns=("stress",))


def test_interrupted_run_resumes_without_duplicates_or_gaps(reference, tmp_path, monkeypatch):
    """Kill the run while the second shard is being written, rerun: same content as an uninterrupted run."""
    real_write = storage.write_table
    calls = []

    def killed_on_third_table(path, rows, schema):
        calls.append(path.name)
        if len(calls) == 3:  # shard 0 written and listed; shard 1's first table is in flight
            raise KeyboardInterrupt
        return real_write(path, rows, schema)

    monkeypatch.setattr(storage, "write_table", killed_on_third_table)
    with pytest.raises(KeyboardInterrupt):
        generate(_config(), tmp_path, progress=False)
    monkeypatch.setattr(storage, "write_table", real_write)
    assert sorted(json.loads((tmp_path / storage.MANIFEST).read_text())["shards"]) == ["0"]
    assert not [p for p in tmp_path.iterdir() if storage.is_temporary(p.name)]
    assert load_dataset(tmp_path).missing == [2, 3]

    figures = generate(_config(), tmp_path, progress=False)
    assert figures["shards_resumed"] == 1 and figures["rollouts_run"] == 2
    assert _content(tmp_path) == _content(reference[0])

    # A shard deleted behind the manifest's back is recomputed, identically.
    (tmp_path / storage.shard_name(0, "rollouts")).unlink()
    figures = generate(_config(), tmp_path, progress=False)
    assert figures["damaged_shards_recomputed"] == ["shard-00000.rollouts.parquet is missing"]
    assert figures["rollouts_run"] == 2
    assert _content(tmp_path) == _content(reference[0])


def test_damaged_shard_is_named_on_load(reference, tmp_path):
    for path in reference[0].iterdir():
        (tmp_path / path.name).write_bytes(path.read_bytes())
    shard = tmp_path / storage.shard_name(1, "intervals")
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(storage.DamagedDatasetError, match="shard-00001.intervals.parquet fails its sha256"):
        load_dataset(tmp_path)
    assert_usage_error(run_in_process("dataset-info", str(tmp_path), "--json"), "shard-00001.intervals.parquet")


class _DivergingProcess(HomogeneousProcess):
    """Fails like the FE on hard surfaces (λ > 1.1) after 5 intervals; anything else is analytic."""

    def reset(self, surface):
        self._hard, self._steps = surface.global_scale > 1.1, 0
        return super().reset(surface)

    def step(self, die_velocity_mm_s):
        self._steps += 1
        if self._hard and self._steps > 5:
            raise FESolverError("no convergence after 8 cut-backs", 5.0, 0.03, 0.01, [1.0, 2.0])
        return super().step(die_velocity_mm_s)


class _BrokenProcess(HomogeneousProcess):
    def reset(self, surface):
        raise ValueError("table has NaN")


def test_failed_rollouts_are_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    monkeypatch.setattr(generation, "_process", lambda config: _DivergingProcess(CYLINDER))
    figures = generate(_config(6), tmp_path / "diverging", progress=False)
    dataset = load_dataset(tmp_path / "diverging")
    hard = [r["rollout_id"] for r in dataset.rollouts if r["global_scale"] > 1.1]
    assert 0 < len(hard) < 6
    assert figures["statuses"] == {"done": 6 - len(hard), "fe_failed": len(hard)}
    for row in dataset.rollouts:
        if row["rollout_id"] in hard:
            assert row["status"] == "fe_failed" and "no convergence" in row["reason"]
            assert row["intervals"] == 5 and math.isnan(row["processing_time_s"])
            rewards = dataset.intervals["reward"][dataset.intervals["rollout_id"] == row["rollout_id"]]
            assert row["episode_reward"] == rewards.sum() + FAILURE_REWARD  # the penalty is in the sum
    info = run_json("dataset-info", str(tmp_path / "diverging"))
    assert [f["rollout_id"] for f in info["failures"]] == hard

    monkeypatch.setattr(generation, "_process", lambda config: _BrokenProcess(CYLINDER))
    figures = generate(_config(2), tmp_path / "broken", progress=False)
    assert figures["statuses"] == {"error": 2}
    row = load_dataset(tmp_path / "broken").rollouts[0]
    assert row["status"] == "error" and row["reason"] == "ValueError: table has NaN" and row["intervals"] == 0


def test_process_pool_gives_the_same_rows(reference, tmp_path):
    figures = generate(_config(), tmp_path, workers=2, progress=False)
    assert figures["workers"] == 2
    assert _content(tmp_path) == _content(reference[0])


def test_ray_engine_gives_the_same_rows(reference, tmp_path):
    pytest.importorskip("ray")
    figures = generate(_config(), tmp_path, workers=2, engine="ray", progress=False)
    assert figures["engine"] == "ray"
    assert _content(tmp_path) == _content(reference[0])


def test_config_mismatch_is_refused_unless_forced(tmp_path):
    args = ("generate-dataset", "--geometry", "cylinder", "--backend", "homogeneous", "--out", str(tmp_path))
    run_json(*args, "--episodes", "2")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert_usage_error(run_in_process(*args, "--episodes", "1", "--json"), "another config (differs in: episodes)")
    assert_usage_error(run_in_process(*args, "--episodes", "2", "--seed", "1"), "another config (differs in: seed)")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # nothing lost
    again = run_json(*args, "--episodes", "2")  # the same command resumes: nothing left to run
    assert again["rollouts_run"] == 0 and again["shards_resumed"] == 2  # two rollouts: shards of one
    forced = run_json(*args, "--episodes", "1", "--force")
    assert forced["rollouts_run"] == 1 and load_dataset(tmp_path).config["episodes"] == 1


def test_a_dataset_grows_to_the_same_rows_as_one_made_at_its_new_size(reference, tmp_path):
    """Three rollouts in shards of two leave a short last shard: growing to four reruns it whole."""
    generate(_config(3), tmp_path, progress=False)
    figures = generate(_config(4), tmp_path, progress=False)
    assert figures["shards_resumed"] == 1 and figures["rollouts_run"] == 2
    assert load_dataset(tmp_path).config["episodes"] == 4
    assert _content(tmp_path) == _content(reference[0])


def test_dataset_info_counts_coverage_and_plot(reference, tmp_path):
    info = run_json("dataset-info", str(reference[0]), "--plot", str(tmp_path))
    assert info["rollouts"] == 4 and info["missing_rollouts"] == 0 and info["failures"] == []
    assert info["statuses"] == {"done": 4} and sum(info["families"].values()) == 4
    coverage = info["coverage"]
    assert coverage["d_mm"]["p100"] == pytest.approx(CYLINDER.stroke_mm)
    scales = [row["global_scale"] for row in load_dataset(reference[0]).rollouts]
    extremes = (coverage["global_scale"]["p0"], coverage["global_scale"]["p100"])
    assert extremes == pytest.approx((min(scales), max(scales)))
    assert 0.785 <= min(scales) and max(scales) <= 1.445
    assert sum(coverage["reward_zones"].values()) == pytest.approx(1.0)
    assert Path(info["plots"][0]).parent == tmp_path and Path(info["plots"][0]).stat().st_size > 20_000


@pytest.mark.parametrize(
    "extra,fragment",
    [
        (["--episodes", "0"], "--episodes: 0 is not allowed; it must be an integer 1 …"),
        (["--episodes", "2", "--workers", "999"], "--workers must be between 1 and"),
        (["--episodes", "2", "--engine", "dask"], "unknown engine 'dask'"),
        (["--episodes", "2", "--geometry", "disc"], "unknown geometry 'disc'"),
        (["--episodes", "2", "--backend", "abaqus"], "unknown backend 'abaqus'"),
        (["--episodes", "2", "--backend-arg", "mesh=6x10"], "unknown argument 'mesh' for backend homogeneous"),
        (["--episodes", "2", "--controller-arg", "kp=1"], "--controller-arg kp needs a --controller"),
        (["--episodes", "2", "--controller", "bang-bang"], "unknown controller 'bang-bang'"),
        (["--episodes", "2"], "is not empty and holds no dataset manifest"),
    ],
)
def test_generate_bad_input_touches_nothing(tmp_path, extra, fragment):
    (tmp_path / "notes.txt").write_text("mine")
    backend = [] if "--backend" in extra else ["--backend", "homogeneous"]
    geometry = [] if "--geometry" in extra else ["--geometry", "cylinder"]
    result = run_in_process("generate-dataset", *geometry, *backend, *extra, "--out", str(tmp_path), "--json")
    assert_usage_error(result, fragment)
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_dataset_info_of_a_folder_without_dataset(tmp_path):
    assert_usage_error(run_in_process("dataset-info", str(tmp_path), "--json"), "holds no dataset")


def test_every_family_runs_inside_the_band_and_the_mix_matches_its_weights():
    plans = [plan_rollout(0, i) for i in range(2000)]
    for family, weight in FAMILY_WEIGHTS.items():
        assert sum(p.family == family for p in plans) / len(plans) == pytest.approx(weight, abs=0.03)
    scales = np.array([p.global_scale for p in plans])
    assert 0.4 < np.mean((scales >= 0.95) & (scales <= 1.28)) < 0.6  # half beyond the training range
    process = make_process(CYLINDER, "homogeneous")
    for family in FAMILY_WEIGHTS:
        plan = next(p for p in plans if p.family == family)
        controller = build_controller(plan)
        assert isinstance(controller, Banded) and controller.name == family
        t = run_episode(process, controller, draw_surface(CYLINDER, plan.surface_seed, plan.global_scale))
        a = t.arrays()
        assert t.status == "done"
        assert a["v"].min() >= 0.5 * CYLINDER.initial_velocity_mm_s - 1e-15
        assert a["v"].max() <= CYLINDER.velocity_scale_mm_s + 1e-15
        if family == "overshoot":
            assert (a["sigma"] - GOAL_STRESS_MPA > 5.0).any()  # it does reach the −30 zone
    again = build_controller(plans[0])
    rerun = run_episode(process, again, draw_surface(CYLINDER, plans[0].surface_seed, plans[0].global_scale))
    first = run_episode(
        process, build_controller(plans[0]), draw_surface(CYLINDER, plans[0].surface_seed, plans[0].global_scale)
    )
    assert np.array_equal(rerun.arrays()["v"], first.arrays()["v"])  # a plan is one trajectory


def test_one_fe_rollout_with_a_tiny_mesh(tmp_path):
    config = DatasetConfig(geometry="cylinder", episodes=1, seed=3, backend="fe", backend_kwargs={"mesh": "6x10"},
                           shard_size=1)
    figures = generate(config, tmp_path, progress=False)
    row = load_dataset(tmp_path).rollouts[0]
    # Plan 0 of seed 3 is a ``steps`` rollout, which the FE runs to the stroke.
    assert figures["statuses"] == {"done": 1} and row["status"] == "done" and row["family"] == "steps"
    a = load_dataset(tmp_path).intervals
    assert (a["newton_iterations"] > 0).all() and (a["fe_increments"] >= 1).all()
    assert np.isfinite(a["plastic_strain"]).all() and a["contact_size_mm"][-1] > 2.5
    # The manifest names the FE model and mesh the rows came from, not None (whose meaning a default can change).
    kwargs = json.loads((tmp_path / storage.MANIFEST).read_text())["config"]["backend_kwargs"]
    assert kwargs["model"] == "axisymmetric" and kwargs["mesh"] == "6x10" and kwargs["friction"] == 0.1


def test_a_bone_fe_config_without_a_model_is_the_3d_one():
    """The bone's default FE model is the 3D one: a config that leaves it out equals one that names it."""
    plain = DatasetConfig(geometry="bone", episodes=1, backend="fe").to_json()
    named = DatasetConfig(geometry="bone", episodes=1, backend="fe",
                          backend_kwargs={"model": "3d", "mesh": "24X4X4"}).to_json()
    section = DatasetConfig(geometry="bone", episodes=1, backend="fe", backend_kwargs={"model": "plane-strain"})
    assert normalised_config(plain) == normalised_config(named)
    assert normalised_config(plain)["backend_kwargs"]["mesh"] == "24x4x4"
    assert normalised_config(section.to_json())["backend_kwargs"]["mesh"] == "96x16"


def test_bone_rows_carry_both_group_stresses(tmp_path):
    config = DatasetConfig(geometry="bone", episodes=1, seed=2, backend="homogeneous", shard_size=1)
    generate(config, tmp_path, progress=False)
    a = load_dataset(tmp_path).intervals
    assert np.isfinite(a["sigma_base"]).all() and np.isfinite(a["sigma_shaft"]).all()
    assert np.array_equal(a["sigma"], np.maximum(a["sigma_base"], a["sigma_shaft"]))  # SPEC §4: the larger one
    assert (a["sigma_shaft"][a["d"] < 11.9] == 0.0).all() and (a["sigma_shaft"][a["d"] > 12.1] > 0.0).all()


def test_generate_runs_a_backend_and_a_controller_with_arguments(tmp_path):
    """``generate-dataset`` by name + arguments: every rollout runs the one controller on the biased stand-in."""
    out = tmp_path / "pid"
    figures = run_json("generate-dataset", "--geometry", "cylinder", "--episodes", "2", "--shard-size", "2",
                       "--backend", "homogeneous", "--backend-arg", "stress_factor=1.1",
                       "--controller", "pid", "--controller-arg", "goal_mpa=55", "--out", str(out))
    assert figures["backend_kwargs"] == {"stress_factor": 1.1} and figures["controller"] == "pid"
    dataset = load_dataset(out)
    assert {row["family"] for row in dataset.rollouts} == {"pid"}
    stored = json.loads((out / storage.MANIFEST).read_text())["config"]
    assert stored["controller_kwargs"]["goal_mpa"] == 55 and stored["backend_kwargs"] == {"stress_factor": 1.1}
    # Held at 55 MPa, not at 61 (after the elastic rise and the press-limited approach).
    sigma = dataset.intervals["sigma"][dataset.intervals["t"] > 100.0]
    assert np.abs(np.median(sigma) - 55.0) < 2.0
