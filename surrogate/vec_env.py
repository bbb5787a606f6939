"""Many compression episodes on the surrogate as one stable-baselines3 ``VecEnv``.

The same contract as ``forgerl/CylinderCompression-v0`` / ``BoneCompression-v0`` (``forgerl.rl.env``), for N
envs in one torch call per interval: observation (F, v, d) scaled by ``forgerl.process.scaled_observation``,
action in [−1, 1] times the press limit added to the die velocity, the paper's reward
(``forgerl.process.reward``), termination at the stroke or when the velocity turns negative (−1000),
truncation at the geometry's step limit. Envs reset automatically; the last observation of an episode is in
``info["terminal_observation"]``, as SB3 expects, and ``info`` carries σ, λ_global and the
``out_of_distribution`` flag.

Surfaces: each episode draws a surface seed and λ_global (uniform in ``scale_range``). Drawing a surface
costs ≈ 0.1–0.4 s (three FFTs on a 2001 × 237 grid), far more than thousands of surrogate intervals, so the
roughness is taken from a pool of ``pool_size`` seeds, each built once on first use; λ_global is drawn fresh
for every episode and scales the table exactly (``forgerl.surrogate.tables.yield_table`` is linear in it).
``pool_size = None`` draws every episode's surface from a new seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvObs, VecEnvStepReturn

from forgerl.episode import draw_surface
from forgerl.errors import InputError
from forgerl.process import NEGATIVE_VELOCITY_REWARD, reward
from forgerl.surrogate.artifact import Surrogate
from forgerl.surrogate.process import BatchedSurrogate
from forgerl.surrogate.tables import yield_table

TRAINING_SCALES = (0.95, 1.28)
"""λ_global range of training episodes (SPEC §2)."""


class SurfacePool:
    """Yield tables at λ_global = 1 by surface seed, built on first use.

    :param geometry: the geometry the surfaces are drawn for.
    :param seeds: the pool's surface seeds (None: every request is a new seed, nothing kept).
    """

    def __init__(self, geometry: Any, seeds: Sequence[int] | None) -> None:
        self.geometry = geometry
        self.seeds = None if seeds is None else list(seeds)
        self._tables: dict[int, np.ndarray] = {}

    def table(self, seed: int) -> np.ndarray:
        """The flattened λ = 1 table of this seed."""
        if seed in self._tables:
            return self._tables[seed]
        table = yield_table(draw_surface(self.geometry, seed, 1.0)).reshape(-1)
        if self.seeds is not None:
            self._tables[seed] = table
        return table


class SurrogateVecEnv(VecEnv):
    """N surrogate episodes (module docstring).

    :param surrogate: the trained model.
    :param n_envs: number of envs.
    :param seed: seed of the surface draws.
    :param scale_range: λ_global range of the episodes.
    :param pool_size: roughness seeds in the pool (None: a new seed every episode).
    :param max_steps: step limit (default: the geometry's).
    """

    def __init__(
        self,
        surrogate: Surrogate,
        n_envs: int,
        seed: int = 0,
        scale_range: tuple[float, float] = TRAINING_SCALES,
        pool_size: int | None = 256,
        max_steps: int | None = None,
    ) -> None:
        lo, hi = scale_range
        if not 0.785 <= lo <= hi <= 1.445:
            raise InputError(f"scale range {scale_range} is not allowed; it must lie within 0.785 … 1.445")
        if pool_size is not None and pool_size < 1:
            raise InputError(f"pool size {pool_size} is not allowed; it must be ≥ 1 (or None)")
        self.batch = BatchedSurrogate(surrogate, n_envs)
        self.geometry = self.batch.geometry
        self.scale_range = (float(lo), float(hi))
        self.max_steps = self.geometry.max_episode_steps if max_steps is None else int(max_steps)
        self._rng = np.random.default_rng(seed)
        pool = None if pool_size is None else self._rng.integers(0, 2**31 - 1, pool_size).tolist()
        self.pool = SurfacePool(self.geometry, pool)
        observation_space = gym.spaces.Box(-1.0, 10.0, shape=(3,), dtype=np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.render_mode = None
        super().__init__(n_envs, observation_space, action_space)
        self.force_n = np.zeros(n_envs)
        self.velocity_mm_s = np.full(n_envs, self.geometry.initial_velocity_mm_s)
        self.steps = np.zeros(n_envs, dtype=np.int64)
        self.global_scale = np.zeros(n_envs)
        self.surface_seed = np.zeros(n_envs, dtype=np.int64)
        self._actions = np.zeros(n_envs)

    def _start(self, index: np.ndarray) -> None:
        seeds, scales = [], []
        for _ in index:  # seed, then λ, env by env: the order of draws of a seeded run
            pooled = self.pool.seeds
            seeds.append(int(self._rng.choice(pooled)) if pooled else int(self._rng.integers(2**31 - 1)))
            scales.append(float(self._rng.uniform(*self.scale_range)))
        self._start_on(index, seeds, scales)

    def _start_on(self, index: np.ndarray, seeds: Sequence[int], scales: Sequence[float]) -> None:
        self.surface_seed[index], self.global_scale[index] = seeds, scales
        tables = [scale * self.pool.table(seed) for seed, scale in zip(seeds, scales, strict=True)]
        self.batch.reset(index, np.stack(tables))
        self.force_n[index] = 0.0
        self.velocity_mm_s[index] = self.geometry.initial_velocity_mm_s
        self.steps[index] = 0

    def _observations(self) -> np.ndarray:
        g = self.geometry
        return np.stack(
            [
                self.force_n / g.force_scale_n,
                self.velocity_mm_s / g.velocity_scale_mm_s,
                self.batch.displacement_mm / g.stroke_mm,
            ],
            axis=1,
        ).astype(np.float32)

    def reset(self) -> VecEnvObs:
        self._start(np.arange(self.num_envs))
        return self._observations()

    def reset_on(self, seeds: Sequence[int], scales: Sequence[float]) -> VecEnvObs:
        """Start every env on a given surface (roughness seed and λ_global, one per env), e.g. a fixed held-out
        set; episodes after these draw their surfaces as usual."""
        if len(seeds) != self.num_envs or len(scales) != self.num_envs:
            raise InputError(f"{len(seeds)} seeds and {len(scales)} scales for {self.num_envs} envs; give one each")
        lo, hi = self.scale_range
        if not all(lo <= x <= hi for x in scales):
            raise InputError(f"scales {min(scales)} … {max(scales)} leave this env's range {lo} … {hi}")
        self._start_on(np.arange(self.num_envs), [int(x) for x in seeds], [float(x) for x in scales])
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs)
        if not np.isfinite(actions).all():
            # A NaN action would leave its env idling at v = NaN (no comparison holds) to the step limit.
            bad = np.flatnonzero(~np.isfinite(actions))
            raise InputError(f"actions of envs {bad[:5].tolist()} are {actions[bad[:5]].tolist()}; an action must "
                             "be a finite number (−1 … 1, clipped)")
        self._actions = np.clip(actions, -1.0, 1.0)

    def step_wait(self) -> VecEnvStepReturn:
        g = self.geometry
        velocity = self.velocity_mm_s + self._actions * g.max_velocity_change_mm_s
        moving = velocity > 0.0
        # An idle (v = 0) or reversing env is not stepped; it reports the commanded velocity.
        result = self.batch.step(np.where(moving, velocity, g.initial_velocity_mm_s), active=moving)
        self.velocity_mm_s = velocity
        self.force_n = np.where(moving, result.force_n, self.force_n)
        self.steps += 1
        rewards = np.where(moving, reward(result.sigma_mpa, velocity), 0.0)
        rewards = np.where(velocity < 0.0, NEGATIVE_VELOCITY_REWARD, rewards)
        terminated = result.done | (velocity < 0.0)
        truncated = ~terminated & (self.steps >= self.max_steps)
        observations = self._observations()
        infos: list[dict[str, Any]] = [
            {
                "sigma_mpa": float(result.sigma_mpa[i]),
                "global_scale": float(self.global_scale[i]),
                "surface_seed": int(self.surface_seed[i]),
                "out_of_distribution": bool(result.out_of_distribution[i] and moving[i]),
            }
            for i in range(self.num_envs)
        ]
        ended = np.flatnonzero(terminated | truncated)
        for i in ended:
            infos[i]["terminal_observation"] = observations[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(truncated[i])
        if ended.size:
            self._start(ended)
            observations[ended] = self._observations()[ended]
        return observations, rewards.astype(np.float32), terminated | truncated, infos

    def close(self) -> None:
        """Nothing to release: the batch lives in this process."""

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        raise AttributeError(f"SurrogateVecEnv has no per-env method {method_name!r}: its envs are one batch")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)
