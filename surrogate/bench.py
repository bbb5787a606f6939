"""Speed benchmark of the surrogate (``forgerl bench surrogate``), beside the FE's, in one run on one core.

- **batched**: ``BatchedSurrogate`` with ``envs`` episodes (1024 by default), each on its own surface, stepped
  with random velocities inside the press's range for ``steps`` intervals; intervals per second. Building the
  tables is not timed (it is a reset cost, reported separately per surface).
- **vec_env**: the SB3 ``SurrogateVecEnv`` over the same number of envs with random actions, automatic resets
  included (roughness from a pool, λ_global fresh per episode).
- **single env**: the gymnasium env on the surrogate backend, one step at a time, resets not timed.
- **FE**: FE Process intervals per second of the fixed profile (the first ``fe_intervals`` intervals).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from forgerl.cores import one_core
from forgerl.episode import draw_surface
from forgerl.process import Geometry
from forgerl.surrogate.artifact import resolve
from forgerl.surrogate.process import BatchedSurrogate, SurrogateProcess
from forgerl.surrogate.tables import yield_table
from forgerl.surrogate.vec_env import SurrogateVecEnv

SURFACES = 16
"""Distinct surfaces the batch cycles through (the tables are per episode, the roughness repeats)."""


def _velocities(geometry: Geometry, rng: np.random.Generator, n: int) -> np.ndarray:
    return geometry.initial_velocity_mm_s * np.exp(rng.uniform(0.0, 1.5, n))


def bench_batched(surrogate: Any, geometry: Geometry, envs: int, steps: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    tables = [yield_table(draw_surface(geometry, seed + i, 1.115)).reshape(-1) for i in range(SURFACES)]
    table_s = (time.perf_counter() - start) / SURFACES
    batch = BatchedSurrogate(surrogate, envs)
    batch.reset(np.arange(envs), np.stack([tables[i % SURFACES] for i in range(envs)]))
    velocities = _velocities(geometry, rng, envs)
    batch.step(velocities)
    start = time.perf_counter()
    for _ in range(steps):
        batch.step(velocities)
    elapsed = time.perf_counter() - start
    return {"intervals_per_s": envs * steps / elapsed, "surface_table_s": table_s}


def bench_vec_env(surrogate: Any, envs: int, steps: int, seed: int) -> float:
    env = SurrogateVecEnv(surrogate, envs, seed=seed, pool_size=SURFACES)
    env.reset()
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps, envs, 1)).astype(np.float32)
    env.step(actions[0])
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return envs * steps / (time.perf_counter() - start)


def bench_single(surrogate: Any, geometry: Geometry, steps: int, seed: int) -> float:
    process = SurrogateProcess(surrogate, geometry)
    surface = draw_surface(geometry, seed, 1.115)
    rng = np.random.default_rng(seed)
    elapsed, done = 0.0, 0
    while done < steps:
        m = process.reset(surface)
        velocity = geometry.initial_velocity_mm_s
        start = time.perf_counter()
        while not m.done and done < steps:
            velocity = max(velocity + rng.uniform(-1.0, 1.0) * geometry.max_velocity_change_mm_s,
                           geometry.initial_velocity_mm_s)
            m = process.step(velocity)
            done += 1
        elapsed += time.perf_counter() - start
    return steps / elapsed


def bench_fe_intervals(geometry: Geometry, intervals: int, seed: int) -> float:
    from forgerl.episode import run_episode
    from forgerl.registry import make_controller, make_process

    process = make_process(geometry, "fe")
    surface = draw_surface(geometry, seed, 1.115)
    run_episode(process, make_controller("fixed"), surface, max_steps=3)
    start = time.perf_counter()
    trajectory = run_episode(process, make_controller("fixed"), surface, max_steps=intervals)
    return len(trajectory.rewards) / (time.perf_counter() - start)


def bench_surrogate(
    geometry: Geometry,
    model: str | None = None,
    envs: int = 1024,
    steps: int = 200,
    repeats: int = 3,
    fe_intervals: int = 30,
    seed: int = 0,
) -> dict[str, Any]:
    """All four figures of the module docstring (medians of ``repeats``) on one core."""
    surrogate = resolve(model, geometry.name)
    with one_core() as cpu:
        batched = [bench_batched(surrogate, geometry, envs, steps, seed) for _ in range(repeats)]
        vec = [bench_vec_env(surrogate, envs, steps, seed) for _ in range(repeats)]
        single = [bench_single(surrogate, geometry, 2000, seed) for _ in range(repeats)]
        fe = bench_fe_intervals(geometry, fe_intervals, seed)
    batched_rate = statistics.median(b["intervals_per_s"] for b in batched)
    return {
        "geometry": geometry.name,
        "family": surrogate.family,
        "cpu": cpu,
        "envs": envs,
        "repeats": repeats,
        "batched_intervals_per_s": batched_rate,
        "batched_runs": [b["intervals_per_s"] for b in batched],
        "vec_env_steps_per_s": statistics.median(vec),
        "single_env_steps_per_s": statistics.median(single),
        "surface_table_s": statistics.median(b["surface_table_s"] for b in batched),
        "fe_intervals_per_s": fe,
        "batched_speed_up_vs_fe": batched_rate / fe,
    }
