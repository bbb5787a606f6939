"""Seeding the replay buffer with a teacher's episodes on the surrogate (beyond the paper; off by default).

On the bone an agent that starts near Δv = 0 presses at about the initial velocity, where σ is below the
band and every interval earns 0: the reward has no slope there, and the noisy excursions upwards that would
find the band also meet its −30 edge. It learns, but slowly (SPEC §6's "what decides the wall time"). A
teacher's transitions in the replay buffer show the critic from the first gradient step what the band is
worth. The teacher is the privileged PID, run on the surrogate with its goal drawn per episode around
61 MPa and noise on its action, so the buffer holds the band and both of its edges. It reads σ, as the
reward does, during training only: the agent it trains still observes (F, v, d) and nothing else.

The transitions go through the same reward wrapper as the agent's own (scale, smooth penalty), are stored
like SB3 stores its own (the terminal observation of an ended episode as its next observation), and are
followed by ``pretrain_steps`` gradient steps on them before the first interaction.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from forgerl.controllers import privileged_pid
from forgerl.process import Measurement

TEACHER_GOALS_MPA = (58.0, 64.0)
"""Range of the teacher PID's goal, drawn per episode: the band (59 … 63 MPa) and a little beyond each edge."""


def _teacher_actions(env: Any, teachers: list[Any], sigma_mpa: np.ndarray) -> np.ndarray:
    """Each teacher's Δv as a fraction of the press limit, from the env's current state and σ."""
    base = env.unwrapped
    g = base.geometry
    actions = np.empty(base.num_envs)
    for i, teacher in enumerate(teachers):
        m = Measurement(0.0, float(base.force_n[i]), float(base.velocity_mm_s[i]),
                        float(base.batch.displacement_mm[i]), float(sigma_mpa[i]), False)
        actions[i] = teacher.act([m]) / g.max_velocity_change_mm_s
    return actions


def _new_teacher(rng: np.random.Generator, geometry: Any) -> Any:
    """A privileged PID for one episode, its goal drawn in ``TEACHER_GOALS_MPA``."""
    teacher = privileged_pid(goal_mpa=float(rng.uniform(*TEACHER_GOALS_MPA)))
    teacher.reset(geometry)
    return teacher


def fill_with_teacher(model: Any, env: VecEnv, transitions: int, noise: float, seed: int) -> int:
    """Run the teacher (module docstring) on ``env`` until ``transitions`` are in ``model.replay_buffer``.

    :param model: the SB3 off-policy algorithm whose buffer is filled.
    :param env: a reward-wrapped ``SurrogateVecEnv`` of its own (not the one the agent trains on).
    :param transitions: transitions to add.
    :param noise: standard deviation of the Gaussian noise on the teacher's action (fraction of the limit).
    :param seed: seed of the goals and the noise.
    :returns: the number of transitions added.
    """
    rng = np.random.default_rng(seed)
    base = env.unwrapped
    teachers = [_new_teacher(rng, base.geometry) for _ in range(env.num_envs)]
    obs = env.reset()
    sigma = np.zeros(env.num_envs)
    added = 0
    while added < transitions:
        action = _teacher_actions(env, teachers, sigma) + noise * rng.standard_normal(env.num_envs)
        action = np.clip(action, -1.0, 1.0).reshape(-1, 1).astype(np.float32)
        new_obs, rewards, dones, infos = env.step(action)
        next_obs = new_obs.copy()
        for i in np.flatnonzero(dones):
            next_obs[i] = infos[i]["terminal_observation"]
            teachers[i] = _new_teacher(rng, base.geometry)
        # σ of an ended env is its last interval's; the new episode's teacher starts from σ = 0, as at reset.
        sigma = np.where(dones, 0.0, [info["sigma_mpa"] for info in infos])
        model.replay_buffer.add(obs, next_obs, action, rewards, dones, infos)
        obs = new_obs
        added += env.num_envs
    return added


class TeacherSeed(BaseCallback):
    """Fills the buffer with the teacher's transitions and pretrains on them when training starts.

    :param env: the teacher's env (reward-wrapped ``SurrogateVecEnv``).
    :param transitions: teacher transitions to add.
    :param noise: teacher action noise (fraction of the press limit).
    :param pretrain_steps: gradient steps on the seeded buffer before the first interaction.
    :param seed: seed of the teacher's goals and noise.
    """

    def __init__(self, env: VecEnv, transitions: int, noise: float, pretrain_steps: int, seed: int) -> None:
        super().__init__()
        self.env, self.transitions, self.noise = env, transitions, noise
        self.pretrain_steps, self.seed = pretrain_steps, seed

    def _on_training_start(self) -> None:
        fill_with_teacher(self.model, self.env, self.transitions, self.noise, self.seed)
        if self.pretrain_steps:
            self.model.train(gradient_steps=self.pretrain_steps, batch_size=self.model.batch_size)

    def _on_step(self) -> bool:
        return True
