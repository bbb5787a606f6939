"""Several agents as one: the ensemble acts as the mean of its members, loads like any agent, records its
members, and refuses members that cannot be averaged."""

import json

import numpy as np
import pytest

from forgerl.errors import InputError
from forgerl.process import BONE, CYLINDER
from forgerl.rl.agent_file import LAST, load_agent
from forgerl.rl.ensemble import ensemble_agent
from forgerl.rl.presets import preset_for
from forgerl.rl.selection import held_out_score, held_out_surfaces
from forgerl.rl.train import train_run
from forgerl.surrogate.vec_env import TRAINING_SCALES, SurrogateVecEnv
from tests.cli import assert_usage_error, run_in_process
from tests.test_surrogate import random_surrogate


def _tiny_run(out, surrogate_file, algo="ddpg", seed=0, **overrides):
    preset = preset_for(algo, n_envs=4, learning_starts=32, batch_size=32, gradient_steps=1, **overrides)
    train_run("cylinder", preset, out, surrogate=str(surrogate_file), steps=64, seed=seed, progress=False)
    return out


@pytest.fixture(scope="module")
def members(tmp_path_factory):
    root = tmp_path_factory.mktemp("ensemble")
    surrogate_file = root / "model.npz"
    random_surrogate(CYLINDER, "grey", seed=4).save(surrogate_file)
    runs = [_tiny_run(root / f"seed{s}", surrogate_file, seed=s) for s in (1, 2, 3)]
    sac = [_tiny_run(root / f"sac{s}", surrogate_file, algo="sac", seed=s) for s in (1, 2)]
    return root, surrogate_file, runs, sac


def test_the_ensemble_acts_as_the_mean_of_its_members_and_survives_its_zip(members, tmp_path):
    root, surrogate_file, runs, _ = members
    out = tmp_path / "ensemble.zip"
    result = run_in_process("ensemble-agents", *map(str, runs), "--geometry", "cylinder", "--surrogate",
                            str(surrogate_file), "--surfaces", "3", "--seed", "5", "--out", str(out), "--json")
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    model, record = load_agent(out, "cylinder")  # an ordinary agent zip of the members' algorithm
    obs = np.random.default_rng(0).uniform(0.0, 1.5, (64, 3)).astype(np.float32)
    each = [load_agent(run, "cylinder")[0].predict(obs, deterministic=True)[0] for run in runs]
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], np.mean(each, axis=0), atol=1e-6)
    assert not np.allclose(each[0], each[1])  # the members differ, so the mean is a new policy
    # The record names each member by file hash and the command that retrains it.
    assert [m["seed"] for m in record["members"]] == [1, 2, 3] and record["algo"] == "ddpg"
    assert all(len(m["sha256"]) == 64 and m["command"].startswith("forgerl train-policy") for m in record["members"])
    # The reported scores are those of the held-out set of --seed, the ensemble's as loaded from its zip.
    seeds, scales = held_out_surfaces(5, 3, TRAINING_SCALES)
    env = SurrogateVecEnv(random_surrogate(CYLINDER, "grey", seed=4), 3, pool_size=1)
    assert figures["held_out"]["scores"]["ensemble"]["mean_reward"] == pytest.approx(
        held_out_score(model, env, seeds, scales).mean_reward)
    assert set(figures["held_out"]["scores"]) == {*map(str, runs), "ensemble"}


def test_members_that_cannot_be_averaged_are_refused_by_name(members, tmp_path):
    root, surrogate_file, runs, (sac, _) = members
    with pytest.raises(InputError, match="at least two agents, got 1"):
        ensemble_agent([runs[0]], CYLINDER)
    with pytest.raises(InputError, match="'shipped' cannot be a member"):
        ensemble_agent([runs[0], "shipped"], CYLINDER)
    with pytest.raises(InputError, match="is a sac agent"):
        ensemble_agent([runs[0], sac], CYLINDER)
    wide = _tiny_run(tmp_path / "wide", surrogate_file, actor_layers=(16, 16))
    with pytest.raises(InputError, match="actor_layers"):
        ensemble_agent([runs[0], wide], CYLINDER)
    other_file = tmp_path / "other.npz"
    random_surrogate(CYLINDER, "grey", seed=9).save(other_file)
    other = _tiny_run(tmp_path / "other", other_file)
    with pytest.raises(InputError, match="different surrogates"):
        ensemble_agent([runs[0], other], CYLINDER)
    with pytest.raises(InputError, match="not of the bone"):
        ensemble_agent(runs[:2], BONE)


def test_bad_ensemble_input_is_one_line_and_exit_2(members, tmp_path):
    root, surrogate_file, runs, _ = members
    args = ("ensemble-agents", str(runs[0] / LAST), str(runs[1]), "--geometry", "cylinder", "--surfaces", "2")
    existing = tmp_path / "e.zip"
    existing.write_text("keep")
    for extra, fragment in (((str(surrogate_file), str(tmp_path / "e.txt")), "must be a new file ending in .zip"),
                            ((str(surrogate_file), str(existing)), "never overwritten"),
                            (("shipped", str(tmp_path / "f.zip")), "trained on another surrogate")):
        assert_usage_error(run_in_process(*args, "--surrogate", extra[0], "--out", extra[1]), fragment)
    assert existing.read_text() == "keep" and not (tmp_path / "f.zip").exists()


def test_a_sac_ensemble_averages_its_members_deterministic_actions(members, tmp_path):
    *_, runs = members
    model, record = ensemble_agent(runs, CYLINDER)
    obs = np.random.default_rng(1).uniform(0.0, 1.5, (32, 3)).astype(np.float32)
    each = [load_agent(run, "cylinder")[0].predict(obs, deterministic=True)[0] for run in runs]
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], np.mean(each, axis=0), atol=1e-6)
    assert record["algo"] == "sac" and len(record["members"]) == 2
