"""The surrogate: one model function in three back-ends, its Process and VecEnv, artifacts, a small fit."""

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from forgerl.dataset.generate import DatasetConfig, generate, normalised_config
from forgerl.episode import draw_surface, run_episode
from forgerl.errors import InputError
from forgerl.process import BONE, CYLINDER
from forgerl.registry import make_controller
from forgerl.rl.env import CompressionEnv
from forgerl.surrogate import model as M
from forgerl.surrogate.artifact import SCHEMA_VERSION, Surrogate, load, regenerate_command
from forgerl.surrogate.export import interval_function
from forgerl.surrogate.ops import NumpyOps, TorchOps
from forgerl.surrogate.process import BatchedSurrogate, SurrogateProcess
from forgerl.surrogate.runs import evaluate_run, train_run
from forgerl.surrogate.tables import numpy_lookup, torch_lookup, yield_table
from forgerl.surrogate.train import TrainSettings, structure_for
from forgerl.surrogate.vec_env import SurrogateVecEnv
from tests.cli import assert_usage_error, run_in_process


def random_surrogate(geometry, family, seed=0):
    """A model with random weights (larger than the initial ones, so every path matters); the bone's with two
    contact-event steps, so the export, batch and round-trip tests cover them."""
    events = (0.3, 0.61) if geometry is BONE else ()
    s = structure_for(geometry, TrainSettings(family=family, hidden=16, ensemble=3, contact_events=True), events)
    rng = np.random.default_rng(seed)
    weights = {k: v + 0.3 * rng.standard_normal(v.shape) for k, v in M.initial_weights(s, rng).items()}
    n = len(M.monitored_features(s, NumpyOps, np.zeros((s.state_size, 1)), _kin(s, 0.0, 0.01)))
    return Surrogate(geometry.name, s, weights, np.full(n, -10.0), np.full(n, 10.0), "0" * 64, {})


def _kin(s, d0, v, dt=1.0):
    return M.interval_kinematics(s, NumpyOps, np.array([[d0]]), np.array([[v]]), np.array([[dt]]), np.array([[v]]))


@pytest.mark.parametrize("geometry", [CYLINDER, BONE], ids=["cylinder", "bone"])
@pytest.mark.parametrize("family", M.FAMILIES)
def test_casadi_export_equals_torch(geometry, family):
    surrogate = random_surrogate(geometry, family)
    s = surrogate.structure
    table = yield_table(draw_surface(geometry, 5, 1.2))
    function = interval_function(surrogate, table)
    weights = {k: torch.as_tensor(v) for k, v in surrogate.weights.items()}
    lookup = torch_lookup(torch.as_tensor(table.reshape(1, -1)), torch.zeros(1, dtype=torch.long))
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(20):
        state = rng.uniform(0.0, 1.2, s.state_size) if family == "grey" else rng.uniform([20, 500], [120, 3e6])
        d0 = rng.uniform(0.0, 0.95) * geometry.stroke_mm
        v, dt, scale = 10 ** rng.uniform(-2.5, -0.8), rng.uniform(0.2, 1.0), rng.uniform(0.8, 1.4)

        def t(x):
            return torch.tensor([[x]], dtype=torch.float64)

        v_prev = v * rng.uniform(0.7, 1.3)
        kin = M.interval_kinematics(s, TorchOps, t(d0), t(v), t(dt), t(v_prev))
        expected = M.step(s, TorchOps, weights, torch.as_tensor(state)[:, None], kin, t(dt),
                          lambda e, r, scale=scale: scale * lookup(e, r))
        got = function(state, d0, v, dt, v_prev, scale)
        for a, b in ((got[0], expected[0]), (got[1], expected[1]), (got[3], expected[2])):
            a, b = np.asarray(a.full()).ravel(), b.numpy().ravel()
            worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0))))
    assert worst < 1e-9


def test_casadi_export_has_a_jacobian():
    import casadi

    surrogate = random_surrogate(CYLINDER, "grey")
    function = interval_function(surrogate, yield_table(draw_surface(CYLINDER, 5, 1.0)))
    v = casadi.SX.sym("v")
    sigma = function(np.full(surrogate.structure.state_size, 0.3), 1.0, v, 1.0, 0.01, 1.0)[2]
    derivative = casadi.Function("dsigma", [v], [casadi.jacobian(sigma, v)])
    step = 1e-7
    numeric = (float(function(np.full(5, 0.3), 1.0, 0.01 + step, 1.0, 0.01, 1.0)[2])
               - float(function(np.full(5, 0.3), 1.0, 0.01 - step, 1.0, 0.01, 1.0)[2])) / (2 * step)
    assert float(derivative(0.01)) == pytest.approx(numeric, rel=1e-4)


def test_lookups_agree_and_match_the_fe_table():
    surface = draw_surface(CYLINDER, 3, 1.3)
    table = yield_table(surface)
    e = np.array([[0.03], [0.1], [0.5], [1.2]])
    r = np.log10(np.array([[0.0013], [0.003], [0.01], [0.05]]))
    a = numpy_lookup(table.reshape(1, -1), np.zeros(1, np.int64))(e, r)
    b = torch_lookup(torch.as_tensor(table.reshape(1, -1)), torch.zeros(1, dtype=torch.long))(
        torch.as_tensor(e), torch.as_tensor(r)
    ).numpy()
    np.testing.assert_allclose(a, b, rtol=1e-14)
    fe_table = surface.yield_table(surface.material.youngs_modulus_mpa)
    fe = [fe_table(float(x), float(10**y)) for x, y in zip(e.ravel(), r.ravel(), strict=True)]
    np.testing.assert_allclose(a.ravel(), fe, rtol=3e-3)  # measured 2.0e-3 at the peak strain


@pytest.mark.parametrize("geometry", [CYLINDER, BONE], ids=["cylinder", "bone"])
def test_batched_env_matches_single_env(geometry):
    surrogate = random_surrogate(geometry, "grey", seed=3)
    vec = SurrogateVecEnv(surrogate, 4, seed=11, pool_size=4)
    first = vec.reset()
    single = CompressionEnv(geometry.name, process=SurrogateProcess(surrogate))
    envs = []
    for i in range(4):
        single_env = CompressionEnv(geometry.name, process=SurrogateProcess(surrogate))
        surface = draw_surface(geometry, int(vec.surface_seed[i]), float(vec.global_scale[i]))
        single_env._measurement = single_env.process.reset(surface)
        envs.append(single_env)
    del single
    rng = np.random.default_rng(0)
    observations = [first]
    for _ in range(40):
        actions = rng.uniform(-0.3, 1.0, (4, 1)).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        assert not dones.any()
        for i, env in enumerate(envs):
            o, r, terminated, _, info = env.step(actions[i])
            np.testing.assert_allclose(o, obs[i], rtol=1e-6)  # float32 observations
            assert r == rewards[i]
            assert info["sigma_mpa"] == pytest.approx(infos[i]["sigma_mpa"], rel=1e-12)
        observations.append(obs)


def test_vec_env_ends_negative_velocity_with_the_penalty_and_resets():
    vec = SurrogateVecEnv(random_surrogate(CYLINDER, "grey"), 2, seed=0, pool_size=2)
    vec.reset()
    for _ in range(5):
        obs, rewards, dones, infos = vec.step(np.array([[-1.0], [0.0]], dtype=np.float32))
        if dones[0]:
            break
    assert dones[0] and rewards[0] == -1000.0 and "terminal_observation" in infos[0]
    assert obs[0][1] == pytest.approx(CYLINDER.initial_velocity_mm_s / CYLINDER.velocity_scale_mm_s, rel=1e-6)
    assert not dones[1]


def test_vec_env_refuses_a_non_finite_action_naming_the_env():
    vec = SurrogateVecEnv(random_surrogate(CYLINDER, "grey"), 3, seed=0, pool_size=3)
    vec.reset()
    with pytest.raises(InputError, match=r"actions of envs \[1\] are \[nan\]"):
        vec.step(np.array([[0.0], [np.nan], [2.0]], dtype=np.float32))


def test_surrogate_process_runs_controllers_and_branches():
    surrogate = random_surrogate(CYLINDER, "grey", seed=2)
    process = SurrogateProcess(surrogate)
    surface = draw_surface(CYLINDER, 4, 1.1)
    trajectory = run_episode(process, make_controller("fixed"), surface)
    assert trajectory.status == "done"
    assert trajectory.measurements[-1].displacement_mm == CYLINDER.stroke_mm
    process.reset(surface)
    for _ in range(10):
        process.step(0.01)
    branch = process.get_state()
    ahead = [process.step(0.02).element_stress_mpa for _ in range(5)]
    process.set_state(branch)
    again = [process.step(0.02).element_stress_mpa for _ in range(5)]
    assert ahead == again


def test_out_of_distribution_is_flagged_and_finite():
    surrogate = random_surrogate(CYLINDER, "grey")
    narrow = Surrogate(surrogate.geometry, surrogate.structure, surrogate.weights,
                       np.array([-1.0, -0.5, *[0.0] * 5]), np.array([1.0, 1.0, *[1.5] * 5]), "0" * 64)
    process = SurrogateProcess(narrow)
    process.reset(draw_surface(CYLINDER, 1, 1.0))
    assert not process.step(0.006).info["out_of_distribution"]
    fast = process.step(2.0)  # ln(v/v0) far beyond the training cloud
    assert fast.info["out_of_distribution"]
    assert math.isfinite(fast.element_stress_mpa) and math.isfinite(fast.force_n)


def test_batched_surrogate_refuses_nan_and_nonpositive_velocities():
    batch = BatchedSurrogate(random_surrogate(CYLINDER, "grey"), 3)
    batch.reset([0, 1, 2], np.stack([yield_table(draw_surface(CYLINDER, 1, 1.0)).reshape(-1)] * 3))
    with pytest.raises(InputError, match="episode 1 is nan"):
        batch.step(np.array([0.01, np.nan, 0.01]))
    with pytest.raises(InputError, match="episode 2 is -0.01"):
        batch.step(np.array([0.01, 0.01, -0.01]))


def test_artifact_round_trip_and_checks(tmp_path):
    surrogate = random_surrogate(BONE, "black")
    path = tmp_path / "model.npz"
    surrogate.save(path)
    loaded = load(tmp_path, "bone")
    assert loaded.structure == surrogate.structure and loaded.structure.event_positions == (0.3, 0.61)
    for k, v in surrogate.weights.items():
        np.testing.assert_array_equal(loaded.weights[k], v)
    with pytest.raises(InputError, match="surrogate of the bone, not of the cylinder"):
        load(path, "cylinder")
    (tmp_path / "junk.npz").write_bytes(b"not a model")
    with pytest.raises(InputError, match="is not a forgerl surrogate"):
        load(tmp_path / "junk.npz")
    data = dict(np.load(path))
    data["meta"] = np.array(str(data["meta"]).replace(f'"schema_version": {SCHEMA_VERSION}', '"schema_version": 99'))
    np.savez(tmp_path / "old.npz", **data)
    with pytest.raises(InputError, match="schema version 99; this code reads"):
        load(tmp_path / "old.npz")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """Twelve homogeneous cylinder rollouts (exact kinematics: ratio 1, F = A·σ_y)."""
    out = tmp_path_factory.mktemp("tiny")
    generate(DatasetConfig(geometry="cylinder", episodes=12, seed=3, backend="homogeneous", shard_size=6), out,
             progress=False)
    return out


def test_force_error_is_stated_against_the_peak_and_against_the_current_force(tiny_dataset):
    """A prediction 2 % above the FE's force everywhere is 2 % of the current force on every loaded interval,
    and less of the peak: the figure a policy reading F cares about is not hidden by the peak's scale."""
    from forgerl.surrogate import data as D
    from forgerl.surrogate.evaluate import error_table

    dataset, geometry = D.load(tiny_dataset)
    iv = D.intervals(dataset, geometry, [r["rollout_id"] for r in dataset.rollouts][:3])
    table = error_table(iv, {"sigma": iv.sigma(), "force": 1.02 * iv.force})["all"]
    assert table["sigma_rmse_mpa"] == 0.0
    assert table["force_rms_pct_of_current"] == pytest.approx(2.0, rel=1e-9)
    assert 0.0 < table["force_rms_pct_of_peak"] < 2.0


def test_the_open_loop_error_by_die_position_finds_an_error_at_one_place_in_the_stroke(tiny_dataset):
    """An error of 3 kN and 0.5 MPa on exactly the intervals ending between 40 and 45 % of the stroke shows up
    in the windows there and nowhere else; every interval is counted once."""
    from forgerl.surrogate import data as D
    from forgerl.surrogate.evaluate import POSITION_WINDOWS, by_position

    dataset, geometry = D.load(tiny_dataset)
    iv = D.intervals(dataset, geometry, [r["rollout_id"] for r in dataset.rollouts])
    end = iv.end_displacement() / geometry.stroke_mm
    place = (end >= 0.4) & (end < 0.45)
    assert place.any()
    rows = by_position(iv, {"sigma": iv.sigma() + 0.5 * place, "force": iv.force + 3000.0 * place},
                       geometry.stroke_mm)
    assert sum(r["intervals"] for r in rows) == iv.size
    assert len(rows) <= POSITION_WINDOWS
    for r in rows:
        lo, hi = r["from_mm"] / geometry.stroke_mm, r["to_mm"] / geometry.stroke_mm
        if lo >= 0.4 - 1e-9 and hi <= 0.45 + 1e-9:
            assert r["force_rmse_kn"] == pytest.approx(3.0) and r["sigma_rmse_mpa"] == pytest.approx(0.5)
        else:
            assert r["force_rmse_kn"] == 0.0 and r["sigma_rmse_mpa"] == 0.0


def test_contact_events_are_where_most_rollouts_jump_and_give_a_sharp_step(tiny_dataset):
    """The homogeneous process has no contact events; a 10 % force jump at 55 % of the stroke in every rollout
    is one, found within one interval's travel, and a model with it has a feature that steps there from −1 to
    +1 within ±0.6 % of the stroke (0.1 mm on the bone); the same jump in a third of the rollouts is a
    profile's, not the mesh's."""
    from forgerl.surrogate import data as D
    from forgerl.surrogate.train import contact_events

    dataset, geometry = D.load(tiny_dataset)
    iv = D.intervals(dataset, geometry, [r["rollout_id"] for r in dataset.rollouts])
    assert contact_events(iv, geometry.stroke_mm) == ()
    end = iv.end_displacement() / geometry.stroke_mm
    jumped = dataclasses.replace(iv, force=np.where(end > 0.55, 1.1, 1.0) * iv.force)
    (event,) = contact_events(jumped, geometry.stroke_mm)
    assert 0.55 <= event <= 0.55 + np.max(iv.v * iv.dt) / geometry.stroke_mm
    few = dataclasses.replace(iv, force=np.where((end > 0.55) & (iv.row % 3 == 0), 1.1, 1.0) * iv.force)
    assert contact_events(few, geometry.stroke_mm) == ()
    s = structure_for(geometry, TrainSettings(contact_events=True), (event,))
    assert s.feature_size == structure_for(geometry, TrainSettings()).feature_size + 1
    below, above = ((event + sign * 0.006) * geometry.stroke_mm for sign in (-1, 1))
    steps = [float(_kin(s, d, 1e-6)["features"][-1, 0]) for d in (below, above)]
    assert steps[0] < -0.95 and steps[1] > 0.95


def test_the_force_loss_is_relative_above_its_floor(tiny_dataset):
    """With a force floor f the training loss counts a 2 % force error as 2 % wherever |F| ≥ f × the episode's
    peak and as 2 |F| / (f × peak) below; at f = 1 it is the error in % of the peak, as before the option."""
    from forgerl.surrogate import data as D
    from forgerl.surrogate.train import force_error_pct, to_torch

    dataset, geometry = D.load(tiny_dataset)
    t = to_torch(D.intervals(dataset, geometry, [r["rollout_id"] for r in dataset.rollouts][:3]))
    force, peak = t.force.abs().numpy()[0], t.peak_force.numpy()[0]
    for floor in (1.0, 0.2, 0.02):
        error = force_error_pct(1.02 * t.force, t, floor).abs().numpy()[0]
        np.testing.assert_allclose(error, 2.0 * force / np.maximum(force, floor * peak), rtol=1e-12)
        assert np.all(error[force >= floor * peak] == pytest.approx(2.0, rel=1e-12))
    assert (force < 0.2 * peak).any() and (force >= 0.2 * peak).any()  # both sides of the floor are exercised


def test_small_fit_reaches_the_stated_error(tiny_dataset, tmp_path):
    figures = train_run(tiny_dataset, tmp_path / "run", TrainSettings(iterations=300, seed=1), progress=False)
    held = figures["held_out"]["all"]
    assert held["sigma_rmse_mpa"] < 1.0
    assert held["force_rms_pct_of_peak"] < 1.0
    assert figures["model_bytes"] < 2_000_000
    for name in ("settings.json", "losses.csv", "model.npz", "metrics.json"):
        assert (tmp_path / "run" / name).is_file()
    again = train_run(tiny_dataset, tmp_path / "run2", TrainSettings(iterations=300, seed=1), progress=False)
    assert again["final_loss"] == figures["final_loss"]  # the seed reproduces the run
    evaluation = evaluate_run(tmp_path / "run", tiny_dataset, closed_loop=False, progress=False,
                              plot=tmp_path / "figures")
    assert evaluation["open_loop"]["all"]["sigma_rmse_mpa"] == pytest.approx(held["sigma_rmse_mpa"], rel=1e-9)
    positions = evaluation["open_loop_by_position"]
    assert sum(w["intervals"] for w in positions) == evaluation["open_loop"]["all"]["intervals"]
    assert max(w["sigma_rmse_mpa"] for w in positions) >= held["sigma_rmse_mpa"]
    assert (tmp_path / "figures" / "error_vs_position.png").stat().st_size > 0
    assert evaluation["max_displacement_mismatch_mm"] < 1e-9
    # On its dataset grown by two rollouts, the model has not seen its held-out split nor the two new ones.
    grown = tmp_path / "grown"
    shutil.copytree(tiny_dataset, grown)
    generate(DatasetConfig(geometry="cylinder", episodes=14, seed=3, backend="homogeneous", shard_size=6), grown,
             progress=False)
    on_grown = evaluate_run(tmp_path / "run", grown, closed_loop=False, progress=False)
    assert on_grown["evaluated_on"].startswith("held-out split and the rollouts added since")
    assert on_grown["open_loop"]["all"]["episodes"] == held["episodes"] + 2
    shipped = evaluate_run(Path("shipped"), tiny_dataset, closed_loop=False, progress=False)
    assert shipped["evaluated_on"] == "every rollout (another dataset)"
    assert shipped["open_loop"]["all"]["episodes"] == 12


def test_train_command_bad_input(tiny_dataset, tmp_path):
    assert_usage_error(run_in_process("train-surrogate", "--data", str(tmp_path), "--out", str(tmp_path / "o")),
                       "holds no dataset")
    (tmp_path / "file").write_text("x")
    assert_usage_error(run_in_process("train-surrogate", "--data", str(tiny_dataset), "--out", str(tmp_path / "file")),
                       "not a folder")
    assert (tmp_path / "file").read_text() == "x"
    assert_usage_error(run_in_process("eval-surrogate", str(tmp_path / "nothing"), "--data", str(tiny_dataset)),
                       "no surrogate at")
    for floor in ("0", "1.5", "-0.1"):
        assert_usage_error(run_in_process("train-surrogate", "--data", str(tiny_dataset), "--out", str(tmp_path / "o"),
                                   "--force-floor", floor), "force floor")
    assert not (tmp_path / "o").exists()


def test_the_regenerate_command_names_the_fe_model_and_mesh_of_its_dataset():
    """A model's recorded command rebuilds its dataset with the FE model and mesh the rows came from, so it
    still does after a default changes; the command parses as the CLI's."""
    config = normalised_config(DatasetConfig(geometry="bone", episodes=80, backend="fe",
                                             backend_kwargs={"mesh": "16x3x3"}).to_json())
    command = regenerate_command(config, {"family": "grey", "seed": 0, "iterations": 1500})
    assert "--backend-arg model=3d" in command and "--mesh 16x3x3" in command and "--episodes 80" in command
    assert "--force-floor" not in command  # the default, so older models' commands read as they did
    floored = regenerate_command(config, {"family": "grey", "seed": 0, "iterations": 1500, "force_floor": 0.05})
    assert "--force-floor 0.05 " in floored
    homogeneous = normalised_config(DatasetConfig(geometry="cylinder", episodes=4, backend="homogeneous").to_json())
    assert "--backend homogeneous --backend-arg stress_factor=1.0" in regenerate_command(
        homogeneous, {"family": "grey", "seed": 0, "iterations": 10})
    from forgerl.cli import _commands, backend_from_args, build_parser

    args = build_parser(_commands()).parse_args(command.split(" && ")[0].split()[1:])
    backend, kwargs = backend_from_args(args)
    assert normalised_config({**config, "backend": backend, "backend_kwargs": kwargs}) == config
    assert build_parser(_commands()).parse_args(floored.split(" && ")[1].split()[1:]).force_floor == 0.05
