"""The agent: the paper's add-join critic, presets, training runs, the agent file, the controller, the
validation rules and the CLI's bad-input paths."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from forgerl.episode import draw_surface, run_episode
from forgerl.errors import InputError
from forgerl.process import BONE, CYLINDER
from forgerl.registry import make_controller
from forgerl.rl.agent_file import LAST, load_agent
from forgerl.rl.policies import AddJoinCritic, AddJoinQ
from forgerl.rl.presets import build_agent, preset_for
from forgerl.rl.train import TrainingReward, train_run
from forgerl.rl.validate import band_counts, held_range, protocol_surfaces
from forgerl.surrogate.process import SurrogateProcess
from forgerl.surrogate.vec_env import SurrogateVecEnv
from tests.cli import assert_usage_error, run_cli, run_in_process
from tests.test_surrogate import random_surrogate


@pytest.fixture(scope="module")
def surrogate_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("surrogate") / "model.npz"
    random_surrogate(CYLINDER, "grey", seed=4).save(path)
    return path


@pytest.fixture(scope="module")
def short_run(tmp_path_factory, surrogate_file):
    """A tiny DDPG run (4 envs, 300 transitions) on a random-weight surrogate."""
    out = tmp_path_factory.mktemp("runs") / "ddpg"
    preset = preset_for("ddpg", n_envs=4, learning_starts=64, batch_size=32, gradient_steps=1)
    summary = train_run("cylinder", preset, out, surrogate=str(surrogate_file), steps=300, progress=False)
    return out, summary


def test_add_join_q_is_the_sum_of_the_two_paths_and_passes_gradients_to_both():
    torch.manual_seed(0)
    q = AddJoinQ(3, 1)
    obs, act = torch.randn(7, 3), torch.randn(7, 1, requires_grad=True)
    value = q(obs, act)
    assert value.shape == (7, 1)
    joined = q.observation_path(obs) + q.action_path(act)
    assert torch.allclose(value, q.common_path(joined))
    assert q.observation_path[0].in_features == 3 and q.observation_path[-1].out_features == 50
    assert q.action_path.in_features == 1 and q.action_path.out_features == 50
    assert [m.out_features for m in q.common_path if isinstance(m, torch.nn.Linear)] == [50, 1]
    value.sum().backward()
    assert q.observation_path[0].weight.grad.abs().sum() > 0
    assert q.action_path.weight.grad.abs().sum() > 0
    assert act.grad.abs().sum() > 0  # the actor's gradient flows through the action path


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_every_algorithm_builds_the_paper_networks(algo, surrogate_file):
    from forgerl.surrogate.artifact import load

    env = TrainingReward(SurrogateVecEnv(load(surrogate_file), 2, pool_size=1), 0.01, 0.0)
    model = build_agent(preset_for(algo), env, seed=0)
    critic = model.policy.critic
    assert isinstance(critic, AddJoinCritic)
    assert all(isinstance(q, AddJoinQ) for q in critic.q_networks)
    assert len(critic.q_networks) == (1 if algo == "ddpg" else 2)
    # No concatenating layer (4 = 3 observations + 1 action inputs) is left in the critic.
    assert not any(isinstance(m, torch.nn.Linear) and m.in_features == 4 for m in critic.modules())
    q = critic(torch.zeros(5, 3), torch.zeros(5, 1))
    assert all(v.shape == (5, 1) for v in q)
    actor_widths = [m.out_features for m in model.policy.actor.modules() if isinstance(m, torch.nn.Linear)]
    assert actor_widths[:3] == [50, 50, 50]


def test_the_teacher_holds_the_band_and_its_transitions_fill_the_buffer():
    """The privileged-PID teacher on the shipped cylinder surrogate earns the band's reward where the agent's
    starting point, Δv = 0, earns next to nothing; its transitions land in the buffer with the training reward."""
    from forgerl.rl.demonstrations import TEACHER_GOALS_MPA, fill_with_teacher
    from forgerl.surrogate.artifact import resolve

    class Buffer:
        def __init__(self):
            self.rows = []

        def add(self, obs, next_obs, action, reward, done, infos):
            self.rows.append((action.copy(), reward.copy(), done.copy(), [i["paper_reward"] for i in infos]))

    def per_interval(rows):
        return float(np.mean(np.concatenate([paper for *_, paper in rows])))

    class Model:
        replay_buffer = Buffer()

    surrogate = resolve(None, "cylinder")
    env = TrainingReward(SurrogateVecEnv(surrogate, 8, seed=1), 0.01, 0.0)
    added = fill_with_teacher(Model, env, 8 * 300, noise=0.0, seed=0)
    rows = Model.replay_buffer.rows
    assert added == 8 * 300 == 8 * len(rows)
    actions = np.concatenate([a for a, _, _, _ in rows])
    assert np.all(np.abs(actions) <= 1.0) and actions.std() > 0.05
    assert np.allclose(np.concatenate([r for _, r, _, _ in rows]), 0.01 * np.concatenate([p for *_, p in rows]))
    idle = TrainingReward(SurrogateVecEnv(surrogate, 8, seed=1), 0.01, 0.0)
    idle.reset()
    steady = [(None, None, None, [i["paper_reward"] for i in idle.step(np.zeros((8, 1), np.float32))[3]])
              for _ in range(300)]
    # Measured: teacher 2.14 per interval (goals in 58 … 64 MPa, mostly within ±2 / ±5 MPa), idle −0.87.
    assert per_interval(rows) > 1.5 and per_interval(steady) < 0.5
    assert TEACHER_GOALS_MPA[0] < 59.0 and TEACHER_GOALS_MPA[1] > 63.0  # both band edges are demonstrated
    with pytest.raises(InputError, match="pretrain_steps=5 needs teacher transitions"):
        preset_for("sac", pretrain_steps=5)


def test_training_reward_scales_and_penalises_and_keeps_the_paper_reward(surrogate_file):
    from forgerl.surrogate.artifact import load

    env = TrainingReward(SurrogateVecEnv(load(surrogate_file), 3, pool_size=1), 0.5, 2.0)
    env.reset()
    _, shaped, _, infos = env.step(np.array([[1.0], [-0.5], [0.0]]))
    paper = np.array([i["paper_reward"] for i in infos])
    assert np.allclose(shaped, 0.5 * (paper - 2.0 * np.array([1.0, 0.5, 0.0])))


def test_short_run_writes_the_run_folder_and_the_agent_checks_geometry(short_run):
    out, summary = short_run
    assert summary["steps"] >= 300 and summary["interrupted"] is False
    for name in ("settings.json", "training.csv", "summary.json", LAST):
        assert (out / name).is_file()
    header = (out / "training.csv").read_text().splitlines()[0]
    assert header == "episode,step,wall_s,reward,length,average_50,q0"
    model, record = load_agent(out, CYLINDER)
    assert record["geometry"] == "cylinder" and record["scaling"]["force_scale_n"] == CYLINDER.force_scale_n
    with pytest.raises(InputError, match="agent of the cylinder, not of the bone"):
        load_agent(out, BONE)


def test_agent_with_other_scaling_is_refused(short_run):
    import dataclasses

    out, _ = short_run
    changed = dataclasses.replace(CYLINDER, force_scale_n=2 * CYLINDER.force_scale_n)
    with pytest.raises(InputError, match="force_scale_n=5000.0; this code's cylinder has 10000.0"):
        load_agent(out, changed)


def test_controller_acts_within_the_press_limit_on_press_measurements(short_run, surrogate_file):
    from forgerl.surrogate.artifact import load

    out, _ = short_run
    controller = make_controller("ddpg", {"agent": str(out)})
    assert controller.privileged is False
    process = SurrogateProcess(load(surrogate_file))
    trajectory = run_episode(process, controller, draw_surface(CYLINDER, 3, 1.1), max_steps=20)
    dv = np.array(trajectory.velocity_changes)
    assert dv.size > 0 and np.all(np.abs(dv) <= CYLINDER.max_velocity_change_mm_s + 1e-15)
    model, _ = load_agent(out, CYLINDER)
    first = trajectory.measurements[0]
    obs = np.array([first.force_n / 5000.0, first.die_velocity_mm_s / 0.05, 0.0], dtype=np.float32)
    expected = float(model.predict(obs, deterministic=True)[0][0]) * CYLINDER.max_velocity_change_mm_s
    assert dv[0] == pytest.approx(expected, rel=1e-6)


def test_shipped_agents_load_for_their_geometry():
    from importlib import resources

    shipped = [g for g in (CYLINDER, BONE)
               if resources.files("forgerl.rl").joinpath("agents", f"{g.name}.zip").is_file()]
    assert shipped == [CYLINDER, BONE]
    for geometry in shipped:
        _, record = load_agent(None, geometry)
        assert record["geometry"] == geometry.name


def test_held_range_is_the_widest_interval_around_the_centre():
    scales = np.linspace(0.8, 1.4, 61)  # step 0.01
    inside = (scales >= 0.9 - 1e-9) & (scales <= 1.3 + 1e-9)
    strict = held_range(scales, inside, share=1.0)
    assert strict["low"] == pytest.approx(0.9) and strict["high"] == pytest.approx(1.3)
    # One stray point outside at 1.2 breaks the all-inside interval there, not the 98 % one.
    inside_stray = inside.copy()
    inside_stray[np.argmin(np.abs(scales - 1.2))] = False
    assert held_range(scales, inside_stray, share=1.0)["high"] < 1.2
    loose = held_range(scales, inside_stray, share=0.97)
    assert loose["low"] == pytest.approx(0.9) and loose["high"] == pytest.approx(1.3)
    assert loose["share_inside"] == pytest.approx(40 / 41)
    assert held_range(scales, np.zeros_like(inside)) is None
    assert held_range(np.array([1.2, 1.3]), np.array([True, True])) is None  # nothing below the centre


def test_band_counts_count_nan_as_outside():
    counts = band_counts(np.array([61.0, 63.5, 59.1, 66.5, np.nan]))
    assert counts == {"outside_2_mpa": 3, "outside_5_mpa": 2}


def test_protocol_surfaces_are_prefix_stable_and_in_range():
    a, b = protocol_surfaces("random", 10, 0), protocol_surfaces("random", 400, 0)
    assert a == b[:10]
    assert all(0.95 <= s.scale <= 1.28 for s in b)
    assert all(0.785 <= s.scale <= 1.445 for s in protocol_surfaces("range", 800, 0))
    assert [s.scale for s in protocol_surfaces("test", None, 0)] == [0.95, 1.0325, 1.115, 1.1975, 1.28]
    with pytest.raises(InputError, match="five test surfaces"):
        protocol_surfaces("test", 7, 0)


def test_bad_input_is_one_line_and_exit_2(tmp_path, surrogate_file):
    out = str(tmp_path / "run")
    assert_usage_error(run_in_process("train-policy", "--geometry", "cylinder", "--algo", "ppo", "--steps", "5",
                                      "--out", out), "unknown algorithm 'ppo'; allowed: ddpg, td3, sac")
    assert_usage_error(run_in_process("train-policy", "--geometry", "disc", "--steps", "5", "--out", out),
                       "--geometry 'disc' is not allowed")
    assert_usage_error(run_in_process("train-policy", "--geometry", "cylinder", "--out", out,
                                      "--surrogate", str(surrogate_file)), "give a budget")
    assert_usage_error(run_in_process("train-policy", "--geometry", "cylinder", "--steps", "5", "--out", out,
                                      "--set", "n_envs=0", "--surrogate", str(surrogate_file)),
                       "n_envs=0 is not allowed")
    assert_usage_error(run_in_process("train-policy", "--geometry", "cylinder", "--steps", "5", "--out", out,
                                      "--set", "gama=0.9"), "unknown preset field(s) gama")
    assert_usage_error(run_in_process("validate-policy", str(tmp_path / "none.zip"), "--geometry", "cylinder",
                                      "--protocol", "test", "--out", out), "no agent at")
    assert_usage_error(run_in_process("validate-policy", "shipped", "--geometry", "cylinder", "--protocol", "all",
                                      "--out", out), "unknown protocol 'all'")
    assert_usage_error(run_in_process("validate-policy", "shipped", "--geometry", "cylinder", "--protocol", "test",
                                      "--out", out, "--workers", "99"), "--workers must be between 1 and")
    # A bad mesh is refused before the surrogate arm runs, and no cache folder is left recorded as made with it.
    for geometry, mesh, fragment in (("cylinder", "3x", "does not parse"), ("bone", "2x2", "a 2D mesh"),
                                     ("cylinder", "1000x1000", "too fine")):
        assert_usage_error(run_in_process("validate-policy", "shipped", "--geometry", geometry, "--protocol", "test",
                                          "--mesh", mesh, "--out", str(tmp_path / "mesh_cache")), mesh, fragment)
        assert not (tmp_path / "mesh_cache").exists()


def test_a_validation_cache_made_by_another_agent_is_refused(tmp_path, short_run, surrogate_file):
    from forgerl.rl.validate import check_made_by

    folder = tmp_path / "cache" / "random_seed0"
    made_by = {"agent_sha256": "a" * 64, "surrogate_sha256": "b" * 64, "mesh": None}
    check_made_by(folder, made_by)
    check_made_by(folder, made_by)  # the same agent resumes
    with pytest.raises(InputError, match="another mesh .*None, now '10x16'"):
        check_made_by(folder, {**made_by, "mesh": "10x16"})
    # The CLI stamps the folder with the agent file's hash before any episode runs.
    out, _ = short_run
    result = run_in_process("validate-policy", str(out / LAST), "--geometry", "cylinder", "--protocol", "random",
                            "--surfaces", "1", "--surrogate", str(surrogate_file), "--out", str(tmp_path / "cache"))
    assert_usage_error(result, "holds episodes made with another agent_sha256, surrogate_sha256")
    assert json.loads((folder / "made_by.json").read_text()) == made_by  # the old record is kept


def test_a_validation_cache_tells_apart_surrogates_trained_on_the_same_dataset(tmp_path, short_run, surrogate_file):
    """Two models fitted to one dataset (other iterations, another force floor) share its hash but not their
    episodes: the stamp holds the model file's SHA-256."""
    from forgerl.rl.commands import _made_by
    from forgerl.rl.validate import check_made_by
    from forgerl.surrogate.artifact import load

    out, _ = short_run
    fitted = load(surrogate_file)
    settings = {**fitted.meta.get("settings", {}), "iterations": 1}
    refit = dataclasses.replace(fitted, meta={**fitted.meta, "settings": settings})
    refit.save(tmp_path / "refit.npz")
    assert load(tmp_path / "refit.npz").dataset_hash == fitted.dataset_hash
    first, second = (_made_by(str(out / LAST), "cylinder", str(path), None)
                     for path in (surrogate_file, tmp_path / "refit.npz"))
    assert first["agent_sha256"] == second["agent_sha256"]
    assert first["surrogate_sha256"] != second["surrogate_sha256"]
    check_made_by(tmp_path / "cache", first)
    with pytest.raises(InputError, match="another surrogate_sha256"):
        check_made_by(tmp_path / "cache", second)


def test_validation_refuses_by_default_a_surrogate_the_agent_was_not_trained_on(tmp_path, short_run, surrogate_file):
    """The agent's record names its surrogate by file hash (a refit of the same dataset is another surrogate);
    records without it (the shipped agents) by dataset hash. The default surrogate must be the training one."""
    from forgerl.rl.agent_file import trained_on
    from forgerl.surrogate.artifact import load, load_shipped, model_hash

    out, _ = short_run
    _, record = load_agent(out / LAST, "cylinder")
    fitted = load(surrogate_file)
    refit = dataclasses.replace(fitted, meta={**fitted.meta, "note": "refit"})
    refit.save(tmp_path / "refit.npz")
    assert trained_on(record, model_hash(str(surrogate_file), "cylinder"), fitted.dataset_hash)
    assert not trained_on(record, model_hash(str(tmp_path / "refit.npz"), "cylinder"), fitted.dataset_hash)
    old_style = {"surrogate_hash": fitted.dataset_hash}
    assert trained_on(old_style, "any", fitted.dataset_hash) and not trained_on(old_style, "any", "f" * 64)
    _, shipped = load_agent(None, "bone")
    assert trained_on(shipped, model_hash(None, "bone"), load_shipped("bone").dataset_hash)
    result = run_in_process("validate-policy", str(out / LAST), "--geometry", "cylinder", "--protocol", "random",
                            "--surfaces", "1", "--out", str(tmp_path / "cache"))
    assert_usage_error(result, "was trained on another surrogate than 'shipped' (the default here); pass --surrogate")
    assert not (tmp_path / "cache").exists()  # refused before any episode or stamp


def test_train_policy_command_runs_and_records_the_settings(tmp_path, surrogate_file):
    out = tmp_path / "run"
    result = run_cli("train-policy", "--geometry", "cylinder", "--steps", "64", "--surrogate", str(surrogate_file),
                     "--set", "n_envs=2", "--set", "learning_starts=32", "--smooth", "--out", str(out), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["smooth"] is True and summary["steps"] >= 64
    settings = json.loads((out / "settings.json").read_text())
    assert settings["preset"]["n_envs"] == 2 and settings["preset"]["smooth_penalty"] > 0
    assert len(settings["surrogate_dataset_hash"]) == 64 and len(settings["surrogate_sha256"]) == 64
    # The recorded command is the one that ran (budget, overrides; the surrogate is named separately).
    assert settings["command"] == ("forgerl train-policy --geometry cylinder --algo ddpg --smooth --steps 64 "
                                   "--set n_envs=2 --set learning_starts=32 --seed 0 --out RUN")
    assert_usage_error(run_in_process("train-policy", "--geometry", "cylinder", "--steps", "64", "--out", str(out)),
                       "exists and is not an empty folder")


@pytest.mark.slow
def test_a_short_seeded_sac_run_on_the_shipped_surrogate_learns_to_stop_reversing_the_die(tmp_path):
    """16,000 transitions (≈ 1 min): the first episodes mostly reverse the die (−1000 and more) or overshoot;
    the last ones mostly run to the stroke. Measured on this seed: first 30 episodes −2128 mean, 90 %
    reversing; last 30 −688, 30 % reversing."""
    import csv

    train_run("cylinder", preset_for("sac", n_envs=16), tmp_path / "run", steps=16_000, seed=0, progress=False)
    rows = list(csv.DictReader((tmp_path / "run" / "training.csv").open()))
    rewards = np.array([float(row["reward"]) for row in rows])
    first, last = rewards[:30], rewards[-30:]
    assert last.mean() > first.mean() + 1000
    assert (last <= -1000).mean() < 0.5 < (first <= -1000).mean()


def test_the_recorded_command_reads_back_into_the_same_preset_through_a_shell():
    """Dicts, lists, floats and ints round-trip: the recorded ``--set`` flags, split as a shell splits
    them, give back the preset that ran (a Python repr of a dict would not parse, and unquoted JSON would
    be split by the shell)."""
    import shlex

    from forgerl.rl.presets import preset_from_flags
    from forgerl.rl.train import _overrides

    preset = preset_for("sac", actor_layers=(64, 64), tau=0.003, n_envs=16,
                        extra={"ent_coef": "auto", "target_entropy": -3})
    words = shlex.split(_overrides(preset))
    assert words[::2] == ["--set"] * 4 and "extra={\"ent_coef\":\"auto\",\"target_entropy\":-3}" in words
    assert preset_from_flags("sac", False, words[1::2]) == preset
    assert _overrides(preset_for("sac")) == ""


def test_validation_plots_are_listed_by_the_paths_they_were_written_to(tmp_path, short_run, surrogate_file):
    """Figs. 21, 22 and 17 of a range run: each listed path is the file written into --plot DIR."""
    from pathlib import Path

    out, _ = short_run
    result = run_cli("validate-policy", str(out), "--geometry", "cylinder", "--protocol", "range", "--surfaces", "2",
                     "--mesh", "10x16", "--surrogate", str(surrogate_file), "--out", str(tmp_path / "cache"),
                     "--plot", str(tmp_path / "figs"), "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["surrogate_is_the_agents_training_one"] is True
    plots = json.loads(result.stdout)["plots"]
    assert sorted(Path(p).name for p in plots) == ["fig17_cylinder_training.png",
                                                   "fig21_cylinder_sigma100_histogram_range.png",
                                                   "fig22_cylinder_sigma100_vs_scale.png"]
    for path in plots:
        assert Path(path).parent == tmp_path / "figs" and Path(path).stat().st_size > 10_000


def test_a_final_learning_rate_decays_the_step_size_linearly_over_the_budget(surrogate_file):
    from forgerl.surrogate.artifact import load

    env = SurrogateVecEnv(load(surrogate_file), 2, pool_size=1)
    model = build_agent(preset_for("ddpg", learning_rate_final=1e-4), env, seed=0)
    assert [model.lr_schedule(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([1e-3, 5.5e-4, 1e-4])
    assert build_agent(preset_for("ddpg"), env, seed=0).lr_schedule(0.0) == pytest.approx(1e-3)  # Table 3
    with pytest.raises(InputError, match="learning_rate_final=0.0 must be > 0"):
        preset_for("sac", learning_rate_final=0.0)
