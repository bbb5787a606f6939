"""Throughput benchmark of dataset generation (``forgerl bench dataset``): rollouts per hour, 1 vs W workers.

The same N rollouts (one config, one seed) are generated twice into temporary folders, once with one worker
and once with W, one run right after the other so that both see the same machine. Rollout lengths differ by
family (a slow PID run takes several times a fixed profile), so N should be several times W for the tail of
the parallel run not to dominate.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from forgerl.dataset.generate import DatasetConfig, generate

GOAL_SPEED_UP = 1.7
"""Required throughput ratio of 2 workers over 1 (issue 4)."""


def bench_dataset(geometry: str, episodes: int, workers: int, mesh: str | None, seed: int) -> dict[str, Any]:
    """Generate ``episodes`` FE rollouts with 1 and with ``workers`` workers; returns both rates and their ratio."""
    backend_kwargs = {} if mesh is None else {"mesh": mesh}
    config = DatasetConfig(geometry=geometry, episodes=episodes, seed=seed, backend_kwargs=backend_kwargs,
                           shard_size=episodes)
    runs = {}
    with tempfile.TemporaryDirectory(prefix="forgerl-bench-") as folder:
        for count in (1, workers):
            runs[count] = generate(config, Path(folder) / f"workers-{count}", workers=count, progress=False)
    single, parallel = runs[1]["rollouts_per_hour"], runs[workers]["rollouts_per_hour"]
    return {
        "geometry": geometry,
        "mesh": mesh,
        "episodes": episodes,
        "seed": seed,
        "workers": [1, workers],
        "wall_time_s": [runs[1]["wall_time_s"], runs[workers]["wall_time_s"]],
        "rollouts_per_hour": [single, parallel],
        "speed_up": parallel / single,
        "goal_speed_up": GOAL_SPEED_UP if workers == 2 else None,
        "statuses": runs[workers]["statuses"],
    }
