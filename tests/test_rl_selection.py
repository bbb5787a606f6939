"""Choosing a run's agent by held-out surrogate surfaces: the held-out set, its score against whole
episodes through the Process seam, and the saved choice."""

import csv
import json

import numpy as np
import pytest

from forgerl.episode import draw_surface, run_episode
from forgerl.errors import InputError
from forgerl.material.surface import surface_seeds
from forgerl.process import CYLINDER
from forgerl.rl import train
from forgerl.rl.agent_file import LAST, SELECTED, agent_path, load_agent
from forgerl.rl.metrics import episode_metrics
from forgerl.rl.presets import SAVE_CRITERION, preset_for
from forgerl.rl.selection import HeldOutSelection, held_out_score, held_out_surfaces
from forgerl.rl.train import train_run
from forgerl.surrogate.process import SurrogateProcess
from forgerl.surrogate.vec_env import TRAINING_SCALES, SurrogateVecEnv
from tests.test_surrogate import random_surrogate

ACTION = 0.5
"""The fixed action (fraction of the press limit) of the policy the score is checked with."""


class FixedActionPolicy:
    """An agent stand-in whose deterministic action is always ``ACTION``."""

    def predict(self, obs, deterministic=True):
        return np.full((len(obs), 1), ACTION, dtype=np.float32), None


class FixedActionController:
    """The same policy as a Controller: Δv = ``ACTION`` × the press limit every interval."""

    name, privileged = "fixed-action", False

    def reset(self, geometry):
        self.step_mm_s = ACTION * geometry.max_velocity_change_mm_s

    def act(self, history):
        return self.step_mm_s


def test_held_out_surfaces_are_the_runs_own_spread_over_the_training_range():
    seeds, scales = held_out_surfaces(3, 16, TRAINING_SCALES)
    assert (seeds, scales) == held_out_surfaces(3, 16, TRAINING_SCALES)  # the same set at every evaluation
    assert len(set(seeds)) == 16 and not set(seeds) & set(held_out_surfaces(4, 16, TRAINING_SCALES)[0])
    assert not set(seeds) & set(surface_seeds(0, 5))  # never an FE test surface
    lo, hi = TRAINING_SCALES
    np.testing.assert_allclose(np.diff(scales), (hi - lo) / 16)
    assert lo < min(scales) and max(scales) < hi


def test_the_score_is_the_policys_whole_episodes_through_the_process_seam():
    """Held-out score of a fixed-action policy = the same controller's episodes, run one by one on the
    surrogate Process: reward, time and band share over the plastic intervals, for episodes that end at
    the step limit and at the stroke."""
    surrogate = random_surrogate(CYLINDER, "grey", seed=5)
    seeds, scales = held_out_surfaces(0, 3, TRAINING_SCALES)
    for max_steps in (40, 400):
        env = SurrogateVecEnv(surrogate, 3, seed=0, pool_size=1, max_steps=max_steps)
        score = held_out_score(FixedActionPolicy(), env, seeds, scales)
        episodes = [episode_metrics(run_episode(SurrogateProcess(surrogate), FixedActionController(),
                                                draw_surface(CYLINDER, s, x), max_steps=max_steps))
                    for s, x in zip(seeds, scales, strict=True)]
        assert score.mean_reward == pytest.approx(np.mean([e["episode_reward"] for e in episodes]))
        assert score.min_reward == pytest.approx(min(e["episode_reward"] for e in episodes))
        assert score.mean_time_s == pytest.approx(np.mean([e["intervals"] for e in episodes]))
        plastic = sum(e["plastic_intervals"] for e in episodes)
        within = sum(e["plastic_intervals"] * (e["share_within_2_mpa"] or 0.0) for e in episodes)
        assert score.share_within_2_mpa == pytest.approx(within / plastic if plastic else 0.0)
    assert plastic > 0 and max(e["intervals"] for e in episodes) < 400  # the long case reached the stroke


def test_the_selected_agent_is_the_best_scored_one_and_the_run_folder_stands_for_it(tmp_path, monkeypatch):
    """Checkpoints every 64 transitions, the last agent, and the paper rule's two saved agents (the criterion
    and its window shortened so that this short run saves them) are scored; the zip kept is the best-scoring
    one's."""
    monkeypatch.setitem(SAVE_CRITERION, "cylinder", -1e9)
    monkeypatch.setattr(train, "AVERAGE_WINDOW", 2)
    surrogate_file = tmp_path / "model.npz"
    random_surrogate(CYLINDER, "grey", seed=4).save(surrogate_file)
    preset = preset_for("ddpg", n_envs=4, learning_starts=32, batch_size=32, gradient_steps=1,
                        selection_every=64, selection_surfaces=3)
    out = tmp_path / "run"
    summary = train_run("cylinder", preset, out, surrogate=str(surrogate_file), steps=300, seed=1, progress=False)
    rows = list(csv.DictReader((out / "selection.csv").open()))
    assert [(r["agent"], int(r["step"])) for r in rows[:5]] == [
        ("checkpoint", 64), ("checkpoint", 128), ("checkpoint", 192), ("checkpoint", 256), ("last", 300)]
    assert [r["agent"] for r in rows[5:]] == ["criterion", "best"]
    assert int(rows[5]["step"]) < int(rows[6]["step"]) <= 300
    rewards = [float(r["mean_reward"]) for r in rows]
    best = int(np.argmax(rewards))
    assert summary["selected_step"] == int(rows[best]["step"])
    assert summary["selected_mean_reward"] == pytest.approx(rewards[best])
    assert [r["selected"] for r in rows] == ["1" if v > max(rewards[:i], default=-np.inf) else "0"
                                             for i, v in enumerate(rewards)]
    assert agent_path(out) == out / SELECTED
    # The saved zip is the agent that earned the score: scored again on the same set, it earns it again.
    model, record = load_agent(out, "cylinder")
    assert record["preset"]["selection_every"] == 64
    seeds, scales = held_out_surfaces(1, 3, TRAINING_SCALES)
    env = SurrogateVecEnv(random_surrogate(CYLINDER, "grey", seed=4), 3, pool_size=1)
    assert held_out_score(model, env, seeds, scales).mean_reward == pytest.approx(rewards[best], abs=1e-3)
    assert json.loads((out / "settings.json").read_text())["command"].endswith(
        "--set selection_every=64 --set selection_surfaces=3 --seed 1 --out RUN")
    # A saved agent that scores best becomes the choice as the very file.
    again = tmp_path / "again"
    again.mkdir()
    selection = HeldOutSelection(env, seeds, scales, 64, again, record, lambda: 0)
    selection.evaluate_saved(out / LAST, "last", 300, 6)
    selection.close()
    assert (again / SELECTED).read_bytes() == (out / LAST).read_bytes() and selection.best_step == 300


@pytest.mark.parametrize("field, value", [("selection_every", -1), ("selection_surfaces", 0)])
def test_bad_selection_settings_are_refused_by_name(field, value):
    with pytest.raises(InputError, match=f"{field}={value}"):
        preset_for("sac", **{field: value})


def test_the_held_out_env_refuses_a_set_of_the_wrong_size_or_range():
    env = SurrogateVecEnv(random_surrogate(CYLINDER, "grey"), 2, pool_size=1)
    with pytest.raises(InputError, match="3 seeds and 3 scales for 2 envs"):
        env.reset_on([1, 2, 3], [1.0, 1.0, 1.0])
    with pytest.raises(InputError, match="leave this env's range"):
        env.reset_on([1, 2], [1.0, 1.4])
