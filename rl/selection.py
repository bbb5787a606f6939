"""Choosing the agent of a run by held-out surrogate surfaces (beyond the paper; off by default).

The paper keeps the agent whose 50-episode training average first passes the criterion; ``agent_best.zip``
keeps the highest such average. Both judge the *noisy* policy on the surfaces it is learning from, while the
agent is then used deterministically on surfaces it never saw. With ``selection_every`` > 0 the run also
scores its deterministic policy every ``selection_every`` transitions on one fixed set of held-out surfaces
on the surrogate, then scores the last agent and the two the paper's rule saved (``agent_criterion.zip``,
``agent_best.zip``), and keeps the best-scoring of them all as ``agent_selected.zip``; ``selection.csv``
holds every score. The score is the mean paper reward (Eq. 20) per episode: the objective itself, which pays the band
and, through the number of intervals, the time. Band share and processing time are logged beside it.

The held-out set: ``selection_surfaces`` roughness seeds from a stream of their own (a function of the
run's seed, never one of the training pool's or the FE test surfaces' streams) at λ_global evenly spaced
over the training range, the same set at every evaluation, so that scores along a run are comparable.
"""

from __future__ import annotations

import csv
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from forgerl.process import GOAL_STRESS_MPA
from forgerl.rl.agent_file import SELECTED, load_agent, save_agent
from forgerl.rl.metrics import PLASTIC_STRAIN

SELECTION_STREAM = 0x5E1EC7
"""Entropy mixed with the run's seed for the held-out surfaces' roughness seeds."""

SELECTION_FIELDS = ("agent", "step", "episode", "mean_reward", "min_reward", "share_within_2_mpa", "mean_time_s",
                    "selected")
"""Columns of ``selection.csv``; ``agent`` is ``checkpoint`` (a periodic score), ``last``, or the saved
``criterion`` / ``best`` agent, ``step`` the transitions it was trained on, ``selected`` 1 where it became the
choice."""


def held_out_surfaces(seed: int, count: int, scale_range: tuple[float, float]) -> tuple[list[int], list[float]]:
    """Roughness seeds and λ_global of the held-out set of a run with this seed (module docstring)."""
    seeds = np.random.SeedSequence([int(seed), SELECTION_STREAM]).generate_state(count, dtype=np.uint32) >> 1
    lo, hi = scale_range
    scales = lo + (hi - lo) * (np.arange(count) + 0.5) / count
    return [int(s) for s in seeds], [float(x) for x in scales]


def held_out_set(surrogate: Any, seed: int, count: int) -> tuple[Any, list[int], list[float]]:
    """The held-out set of ``seed`` over the training range, with a ``SurrogateVecEnv`` of one env per surface:
    (env, roughness seeds, λ_global)."""
    from forgerl.surrogate.vec_env import TRAINING_SCALES, SurrogateVecEnv

    seeds, scales = held_out_surfaces(seed, count, TRAINING_SCALES)
    return SurrogateVecEnv(surrogate, count, seed=seed, pool_size=1), seeds, scales


@dataclass(frozen=True)
class HeldOutScore:
    """The deterministic policy on the held-out set.

    :param mean_reward: paper reward per episode, mean over the surfaces (the selection score).
    :param min_reward: the lowest episode reward (−1000 or less: an episode reversed the die).
    :param share_within_2_mpa: intervals within ±2 MPa among the plastic ones (``forgerl.rl.metrics``), all
        episodes pooled.
    :param mean_time_s: processing time per episode (s), mean.
    """

    mean_reward: float
    min_reward: float
    share_within_2_mpa: float
    mean_time_s: float


def held_out_score(model: Any, env: Any, seeds: list[int], scales: list[float]) -> HeldOutScore:
    """Run the deterministic policy of ``model`` once on each surface (one env per surface) and score it.

    :param model: an SB3 agent.
    :param env: a ``SurrogateVecEnv`` with one env per surface (unwrapped: the paper's reward).
    :param seeds: roughness seed per surface.
    :param scales: λ_global per surface.
    """
    g = env.geometry
    obs = env.reset_on(seeds, scales)
    running = np.ones(env.num_envs, dtype=bool)
    rewards, lengths = np.zeros(env.num_envs), np.zeros(env.num_envs, dtype=np.int64)
    in_band = plastic = 0
    with torch.inference_mode():
        while running.any():
            actions, _ = model.predict(obs, deterministic=True)
            obs, step_rewards, dones, infos = env.step(actions)
            # The interval's end state: an ended env's next observation is already its next episode's.
            ends = np.stack([info.get("terminal_observation", o) for o, info in zip(obs, infos, strict=True)])
            strain = -np.log1p(-ends[:, 2] * g.stroke_mm / g.half_height_mm)
            sigma = np.array([info["sigma_mpa"] for info in infos])
            counted = running & (strain >= PLASTIC_STRAIN)
            plastic += int(counted.sum())
            in_band += int((counted & (np.abs(sigma - GOAL_STRESS_MPA) <= 2.0)).sum())
            rewards += np.where(running, step_rewards, 0.0)
            lengths += running
            running &= ~dones
    return HeldOutScore(float(rewards.mean()), float(rewards.min()), in_band / plastic if plastic else 0.0,
                        float(lengths.mean()))


class HeldOutSelection(BaseCallback):
    """Scores the agent every ``every`` transitions on the held-out set and saves the best (module docstring).

    :param env: a ``SurrogateVecEnv`` with one env per held-out surface.
    :param seeds: the held-out roughness seeds.
    :param scales: the held-out λ_global.
    :param every: transitions between two evaluations.
    :param out: the run folder (``selection.csv``, ``agent_selected.zip``).
    :param record: the agent record saved with the zip.
    :param episodes: a callable giving the run's finished episodes so far (for the log).
    """

    def __init__(self, env: Any, seeds: list[int], scales: list[float], every: int, out: Path,
                 record: dict[str, Any], episodes: Any) -> None:
        super().__init__()
        self.env, self.seeds, self.scales, self.every = env, seeds, scales, every
        self.out, self.record, self.episodes = out, record, episodes
        self.best: float = -np.inf
        self.best_step: int | None = None
        self._next = every
        self._scored_at = -1
        self._file = (out / "selection.csv").open("w", newline="", buffering=1)
        self._csv = csv.writer(self._file)
        self._csv.writerow(SELECTION_FIELDS)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate("checkpoint")
        return True

    def evaluate(self, agent: str) -> None:
        """Score the current agent, log it as ``agent`` and keep it if it is the best so far (once per step)."""
        if self.num_timesteps == self._scored_at:
            return
        self._scored_at = self.num_timesteps
        score = held_out_score(self.model, self.env, self.seeds, self.scales)
        if self._log(agent, int(self.num_timesteps), self.episodes(), score):
            save_agent(self.model, self.out / SELECTED, self.record)

    def evaluate_saved(self, path: Path, agent: str, step: int, episode: int) -> None:
        """Score an agent the run saved earlier (``path``) the same way; copy it to the choice if it is better."""
        model, _ = load_agent(path, self.env.geometry)
        if self._log(agent, step, episode, held_out_score(model, self.env, self.seeds, self.scales)):
            shutil.copyfile(path, self.out / SELECTED)

    def _log(self, agent: str, step: int, episode: int, score: HeldOutScore) -> bool:
        selected = score.mean_reward > self.best
        if selected:
            self.best, self.best_step = score.mean_reward, step
        self._csv.writerow([agent, step, episode, f"{score.mean_reward:.3f}", f"{score.min_reward:.3f}",
                            f"{score.share_within_2_mpa:.4f}", f"{score.mean_time_s:.2f}", int(selected)])
        return selected

    def close(self) -> None:
        self._file.close()
