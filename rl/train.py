"""Training an agent on the surrogate: the training-reward wrapper, the logging/saving callback and the run.

A run folder holds ``settings.json`` (preset, seed, geometry, the surrogate's path and hash, the command
that retrains it), ``training.csv`` (one row per episode: reward, length, 50-episode average, Q0 — the
critic's value of the first observation and the actor's action, taken when the episode starts, as
MATLAB's "Episode Q0"), TensorBoard events under ``tb/`` when TensorBoard is installed, the agents
``agent_criterion.zip`` (saved when the 50-episode average first exceeds the paper's criterion, SPEC §6),
``agent_best.zip`` (the highest 50-episode average above the criterion so far) and ``agent_last.zip``, with
``selection_every`` > 0 also ``agent_selected.zip`` and ``selection.csv`` (the agent chosen by held-out
surrogate surfaces, ``forgerl.rl.selection``), and ``summary.json`` (episodes, steps, wall times, steps/s).
Ctrl-C (or SIGTERM) stops the run after the current step and still writes the last agent, the logs and the
summary.
"""

from __future__ import annotations

import csv
import json
import shlex
import signal
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn
from tqdm import tqdm

from forgerl.errors import InputError
from forgerl.process import geometry_by_name
from forgerl.rl.agent_file import BEST, CHOSEN, LAST, agent_record, save_agent
from forgerl.rl.presets import SAVE_CRITERION, AgentPreset, build_agent

AVERAGE_WINDOW = 50
"""Episodes in the running average of the save criterion (SPEC §6)."""

CSV_FIELDS = ("episode", "step", "wall_s", "reward", "length", "average_50", "q0")

RETRAIN = "forgerl train-policy --geometry {geometry} --algo {algo}{smooth}{budget} --seed {seed} --out RUN"
"""The command recorded in a run folder (the surrogate is the shipped one unless ``--surrogate`` is added)."""


class TrainingReward(VecEnvWrapper):
    """The reward the agent learns from: ``scale`` × (paper reward − ``penalty`` × |action|), |action| being
    |Δv| in units of the press limit (the ``--smooth`` variant when ``penalty`` > 0). The paper's reward of
    each step stays in ``info["paper_reward"]``, which the log and the save criterion use.

    :param venv: the env to wrap.
    :param scale: positive factor (a positive scale leaves the optimal policy unchanged).
    :param penalty: paper-reward units per full-limit Δv.
    """

    def __init__(self, venv: VecEnv, scale: float, penalty: float) -> None:
        super().__init__(venv)
        self.scale, self.penalty = float(scale), float(penalty)
        self._actions = np.zeros(venv.num_envs)

    def reset(self) -> Any:
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs), -1.0, 1.0)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for info, r in zip(infos, rewards, strict=True):
            info["paper_reward"] = float(r)
        shaped = self.scale * (rewards - self.penalty * np.abs(self._actions))
        return obs, shaped.astype(np.float32), dones, infos


def critic_value(model: Any, observations: np.ndarray) -> np.ndarray:
    """Q(s, π(s)) of the first critic for a batch of observations (the deterministic action)."""
    with torch.no_grad():
        obs = torch.as_tensor(observations, dtype=torch.float32)
        action = model.policy._predict(obs, deterministic=True)  # TD3: the actor; SAC: its squashed mean
        return model.policy.critic.q1_forward(obs, action).numpy().reshape(-1)


class TrainingLog(BaseCallback):
    """Logs every finished episode, saves at the criterion, stops at the episode budget.

    :param out: the run folder.
    :param record: the agent record saved with every zip.
    :param criterion: the 50-episode average that triggers the criterion save.
    :param episodes: stop after this many episodes (None: the step budget alone).
    :param progress: show a tqdm bar with the running average.
    :param total: the bar's total (episodes or steps).
    :param reward_scale: the training reward's scale; Q0 is logged divided by it, in paper-reward units.
    """

    def __init__(self, out: Path, record: dict[str, Any], criterion: float, episodes: int | None, progress: bool,
                 total: int, reward_scale: float = 1.0) -> None:
        super().__init__()
        self.reward_scale = reward_scale
        self.out, self.record, self.criterion, self.episodes = out, record, criterion, episodes
        self.window: deque[float] = deque(maxlen=AVERAGE_WINDOW)
        self.episode = 0
        self.best_average = -np.inf
        self.criterion_episode: int | None = None
        self.criterion_wall_s: float | None = None
        self.start = time.perf_counter()
        # Line-buffered: the log can be followed (and survives a kill) while the run goes on.
        self._file = (out / "training.csv").open("w", newline="", buffering=1)
        self._csv = csv.writer(self._file)
        self._csv.writerow(CSV_FIELDS)
        self._tb = _tensorboard(out / "tb")
        self._bar = tqdm(total=total, unit=" ep" if episodes else " steps", file=sys.stderr, disable=not progress)
        self._returns: np.ndarray | None = None
        self._lengths: np.ndarray | None = None
        self._q0: np.ndarray | None = None
        self._saved: dict[str, tuple[str, int, int]] = {}

    def saved(self) -> list[tuple[str, Path, int, int]]:
        """The agents saved by the paper's rule: (``criterion`` or ``best``, file, transitions, episode)."""
        return [(agent, self.out / name, step, episode) for name, (agent, step, episode) in self._saved.items()]

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._returns, self._lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
        self._q0 = critic_value(self.model, self.model._last_obs) / self.reward_scale

    def _on_step(self) -> bool:
        assert self._returns is not None and self._lengths is not None and self._q0 is not None
        dones, infos = self.locals["dones"], self.locals["infos"]
        rewards = np.array([info["paper_reward"] for info in infos])
        self._returns += rewards
        self._lengths += 1
        ended = np.flatnonzero(dones)
        if ended.size:
            for i in ended:
                self._finish(float(self._returns[i]), int(self._lengths[i]), float(self._q0[i]))
            self._returns[ended], self._lengths[ended] = 0.0, 0
            # new_obs of an ended env is already the next episode's first observation (auto-reset).
            self._q0[ended] = critic_value(self.model, self.locals["new_obs"][ended]) / self.reward_scale
        if self.episodes is None:
            self._bar.update(self.training_env.num_envs)
        return self.episodes is None or self.episode < self.episodes

    def _finish(self, reward: float, length: int, q0: float) -> None:
        self.episode += 1
        self.window.append(reward)
        average = float(np.mean(self.window))
        wall = time.perf_counter() - self.start
        self._csv.writerow([self.episode, self.num_timesteps, f"{wall:.2f}", f"{reward:.3f}", length,
                            f"{average:.3f}", f"{q0:.3f}"])
        if self._tb is not None:
            for name, value in (("episode_reward", reward), ("average_50", average), ("q0", q0)):
                self._tb.add_scalar(f"train/{name}", value, self.episode)
        full = len(self.window) == AVERAGE_WINDOW
        if full and average > self.criterion and self.criterion_episode is None:
            self.criterion_episode, self.criterion_wall_s = self.episode, wall
            self._saved[CHOSEN] = ("criterion", int(self.num_timesteps), self.episode)
            save_agent(self.model, self.out / CHOSEN, self.record)
        if full and average > self.best_average:
            self.best_average = average
            if average > self.criterion:  # the best agent above the criterion, the paper's choice among them
                self._saved[BEST] = ("best", int(self.num_timesteps), self.episode)
                save_agent(self.model, self.out / BEST, self.record)
        if self.episodes is not None:
            self._bar.update()
        self._bar.set_postfix(avg50=f"{average:.1f}", refresh=False)

    def close(self) -> None:
        self._file.close()
        self._bar.close()
        if self._tb is not None:
            self._tb.close()


def _tensorboard(directory: Path) -> Any:
    """A TensorBoard writer when TensorBoard is installed (optional), else None."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(directory))


def _interrupt(signum: int, frame: Any) -> None:
    """SIGTERM as Ctrl-C: a ``kill`` (or a background job, where SIGINT is ignored) also saves and exits."""
    raise KeyboardInterrupt


def check_out(out: Path) -> None:
    """The run folder must be new or empty (a finished run is never overwritten)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"--out {out} exists and is not an empty folder; choose a new one")


def _overrides(preset: AgentPreset) -> str:
    """The ``--set FIELD=VALUE`` flags that turn the algorithm's preset into this one (for the recorded command)."""
    from forgerl.rl.presets import preset_for

    base = preset_for(preset.algo, smooth=preset.smooth_penalty > 0).to_json()
    changed = {k: v for k, v in preset.to_json().items() if v != base[k]}
    # Lists and dicts as JSON, the form --set reads them in, shell-quoted so the command can be pasted.
    return "".join(f" --set {shlex.quote(f'{k}={_flag_value(v)}')}" for k, v in changed.items())


def _flag_value(value: Any) -> str:
    """A preset value as ``--set`` reads it: compact JSON (lists, dicts, numbers, booleans), text as written."""
    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))


def train_run(
    geometry: str,
    preset: AgentPreset,
    out: Path,
    *,
    surrogate: str | None = None,
    episodes: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Train one agent on the surrogate into the run folder ``out`` (module docstring); returns the summary.

    :param geometry: ``cylinder`` or ``bone``.
    :param preset: every training setting.
    :param out: the run folder (new or empty).
    :param surrogate: the surrogate (a model file or run folder; None: the shipped one).
    :param episodes: stop after this many episodes.
    :param steps: stop after this many env transitions (both: whichever comes first).
    :param seed: seed of the networks, the noise and the surfaces.
    :param progress: progress bar on stderr.
    """
    from forgerl.surrogate.artifact import model_hash, resolve
    from forgerl.surrogate.vec_env import SurrogateVecEnv

    g = geometry_by_name(geometry)
    if episodes is None and steps is None:
        raise InputError("give a budget: --episodes N or --steps N")
    check_out(out)
    model_file = resolve(surrogate, g.name)
    torch.set_num_threads(1)
    env: VecEnv = SurrogateVecEnv(model_file, preset.n_envs, seed=seed)
    env = TrainingReward(env, preset.reward_scale, preset.smooth_penalty)
    out.mkdir(parents=True, exist_ok=True)
    surrogate_sha256 = model_hash(surrogate, g.name)
    record = agent_record(g, preset.algo, preset.to_json(), surrogate_sha256, model_file.dataset_hash)
    settings = {
        "geometry": g.name,
        "seed": seed,
        "preset": preset.to_json(),
        "surrogate": surrogate or "shipped",
        "surrogate_sha256": surrogate_sha256,
        "surrogate_dataset_hash": model_file.dataset_hash,
        "episodes": episodes,
        "steps": steps,
        "criterion": SAVE_CRITERION[g.name],
        "command": RETRAIN.format(geometry=g.name, algo=preset.algo, seed=seed,
                                  smooth=" --smooth" if preset.smooth_penalty else "",
                                  budget=(f" --episodes {episodes}" if episodes else "")
                                  + (f" --steps {steps}" if steps else "") + _overrides(preset)),
    }
    (out / "settings.json").write_text(json.dumps(settings, indent=1))
    model = build_agent(preset, env, seed)
    total_steps = steps if steps is not None else 10**12
    log = TrainingLog(out, record, SAVE_CRITERION[g.name], episodes, progress, episodes or total_steps,
                      preset.reward_scale)
    callbacks: list[BaseCallback] = [log]
    if preset.teacher_transitions:
        from forgerl.rl.demonstrations import TeacherSeed

        # The teacher's env draws its own surfaces (another seed), so its episodes are not the agent's.
        teacher_env = TrainingReward(SurrogateVecEnv(model_file, preset.n_envs, seed=seed + 1),
                                     preset.reward_scale, preset.smooth_penalty)
        callbacks.insert(0, TeacherSeed(teacher_env, preset.teacher_transitions, preset.teacher_noise,
                                        preset.pretrain_steps, seed))
    selection = None
    if preset.selection_every:
        from forgerl.rl.selection import HeldOutSelection, held_out_set

        held_out, seeds, scales = held_out_set(model_file, seed, preset.selection_surfaces)
        selection = HeldOutSelection(held_out, seeds, scales, preset.selection_every, out, record,
                                     lambda: log.episode)
        callbacks.append(selection)
    start = time.perf_counter()
    interrupted = False
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        model.learn(total_timesteps=total_steps, callback=CallbackList(callbacks))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous)
        log.close()
    if selection is not None:  # the last agent and the paper rule's two are candidates too
        selection.evaluate("last")
        for agent, path, step, episode in log.saved():
            selection.evaluate_saved(path, agent, step, episode)
        selection.close()
    wall = time.perf_counter() - start
    save_agent(model, out / LAST, record)
    summary = {
        "geometry": g.name,
        "algo": preset.algo,
        "smooth": preset.smooth_penalty > 0,
        "episodes": log.episode,
        "steps": int(model.num_timesteps),
        "wall_s": wall,
        "steps_per_s": model.num_timesteps / wall if wall > 0 else None,
        "criterion": SAVE_CRITERION[g.name],
        "criterion_episode": log.criterion_episode,
        "criterion_wall_s": log.criterion_wall_s,
        "best_average_50": None if not np.isfinite(log.best_average) else float(log.best_average),
        "final_average_50": float(np.mean(log.window)) if log.window else None,
        "selected_step": None if selection is None else selection.best_step,
        "selected_mean_reward": None if selection is None else float(selection.best),
        "interrupted": interrupted,
        "out": str(out),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
