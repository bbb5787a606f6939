"""``forgerl bench dataset``: both runs hold the same rollouts; bad worker counts are refused."""

import os

from tests.cli import assert_usage_error, run_in_process, run_json


def test_dataset_bench_compares_one_and_two_workers_on_the_same_rollouts():
    figures = run_json("bench", "dataset", "--geometry", "cylinder", "--mesh", "2x3", "--episodes", "2")
    assert figures["workers"] == [1, 2]
    assert figures["statuses"] == {"done": 2}
    single, parallel = figures["rollouts_per_hour"]
    assert single > 0 and parallel > 0
    assert figures["speed_up"] == parallel / single
    assert figures["goal_speed_up"] == 1.7


def test_dataset_bench_refuses_worker_counts_it_cannot_compare():
    assert_usage_error(run_in_process("bench", "dataset", "--workers", "1"), "--workers 1", "≥ 2")
    too_many = str((os.cpu_count() or 1) + 1)
    assert_usage_error(run_in_process("bench", "dataset", "--workers", too_many), too_many)
