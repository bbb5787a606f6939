"""Metrics from trajectories and the ``forgerl evaluate`` command."""

import json
from pathlib import Path

import pytest

from forgerl.episode import Trajectory
from forgerl.process import CYLINDER, Measurement
from forgerl.rl.metrics import PLASTIC_STRAIN, episode_metrics, stress_spread_mpa, summarise
from tests.cli import assert_usage_error, run_cli, run_in_process, run_json


def _trajectory(stresses, displacements, status="done", dvs=None):
    ms = [Measurement(0.0, 0.0, 0.0052, 0.0, 0.0, False)]
    for i, (s, d) in enumerate(zip(stresses, displacements, strict=True)):
        ms.append(Measurement(float(i + 1), 1000.0, 0.0052, d, s, status == "done" and i == len(stresses) - 1))
    return Trajectory(
        geometry=CYLINDER,
        controller="test",
        privileged=False,
        surface_seed=1,
        global_scale=1.0,
        measurements=ms,
        velocity_changes=dvs or [0.001, -0.002, 0.0, 0.0],
        rewards=[1.0] * len(stresses),
        status=status,
    )


def test_episode_metrics_use_plastic_intervals_only():
    t = _trajectory([10.0, 61.5, 64.0, 70.0], [0.01, 1.0, 1.1, 1.2])
    m = episode_metrics(t)
    # The first interval (strain 0.0025) is below PLASTIC_STRAIN and left out; the second (0.29) is in.
    assert CYLINDER.global_strain(0.01) < PLASTIC_STRAIN < CYLINDER.global_strain(1.0)
    assert m["plastic_intervals"] == 3
    assert m["share_within_2_mpa"] == pytest.approx(1 / 3)
    assert m["share_within_5_mpa"] == pytest.approx(2 / 3)
    assert m["max_stress_mpa"] == 70.0
    assert m["processing_time_s"] == 4.0
    assert m["velocity_total_variation_mm_s"] == pytest.approx(0.003)
    assert m["episode_reward"] == 4.0


def test_processing_time_undefined_unless_done():
    t = _trajectory([61.0] * 4, [1.0, 1.1, 1.2, 1.3], status="negative_velocity")
    assert episode_metrics(t)["processing_time_s"] is None


def test_stress_spread_over_common_intervals():
    a = _trajectory([50.0, 60.0, 61.0, 61.0], [1.0, 1.1, 1.2, 1.3])
    b = _trajectory([55.0, 75.0, 61.0], [1.0, 1.1, 1.2], dvs=[0.0, 0.0, 0.0])
    assert stress_spread_mpa([a, b]) == 15.0
    assert stress_spread_mpa([a]) is None
    summary = summarise([a, b])
    assert summary["overall"]["stress_spread_mpa"] == 15.0
    assert len(summary["per_surface"]) == 2


PER_SURFACE_FIELDS = {
    "processing_time_s",
    "share_within_2_mpa",
    "share_within_5_mpa",
    "max_stress_mpa",
    "episode_reward",
    "velocity_total_variation_mm_s",
    "status",
    "global_scale",
}
OVERALL_FIELDS = {
    "processing_time_mean_s",
    "share_within_2_mpa",
    "share_within_5_mpa",
    "max_stress_mpa",
    "stress_spread_mpa",
    "episode_reward_mean",
    "velocity_total_variation_mean_mm_s",
}


def test_evaluate_command_fixed_profile_cylinder(tmp_path):
    figures = run_json(
        *("evaluate", "--geometry", "cylinder", "--controller", "fixed", "--backend", "homogeneous"),
        *("--plot", str(tmp_path)),
    )
    assert figures["privileged"] is False and figures["controller"] == "fixed"
    assert figures["scales"] == [0.95, 1.0325, 1.115, 1.1975, 1.28]
    assert [row["global_scale"] for row in figures["per_surface"]] == figures["scales"]
    assert all(PER_SURFACE_FIELDS <= set(row) for row in figures["per_surface"])
    overall = figures["overall"]
    assert OVERALL_FIELDS <= set(overall) and overall["completed"] == 5
    assert overall["processing_time_min_s"] == overall["processing_time_max_s"] == pytest.approx(234.8, abs=1.0)
    assert 14.0 < overall["stress_spread_mpa"] < 22.0  # paper: ≈ 17 MPa
    assert sorted(Path(p).name for p in figures["plots"]) == [
        "fig18_cylinder_fixed_observations.png",
        "fig19_cylinder_fixed_actions_rewards_stresses.png",
        "fig20_cylinder_fixed_stresses.png",
    ]
    for path in figures["plots"]:
        assert Path(path).parent == tmp_path and Path(path).stat().st_size > 20_000
    saved = json.loads((tmp_path / "cylinder_fixed_evaluation.json").read_text())
    assert saved["overall"] == overall


def test_evaluate_command_marks_privileged_on_the_bone(tmp_path):
    figures = run_json(
        *("evaluate", "--geometry", "bone", "--controller", "privileged-pid", "--backend", "homogeneous"),
        *("--scales", "1.115", "--plot", str(tmp_path)),
    )
    assert figures["privileged"] is True
    assert figures["per_surface"][0]["status"] == "done"
    assert figures["overall"]["stress_spread_mpa"] is None  # one surface has no spread
    assert sorted(Path(p).name for p in figures["plots"]) == [
        "fig24_bone_privileged-pid_observations.png",
        "fig25_bone_privileged-pid_actions_rewards_stresses.png",
    ]
    human = run_cli(
        "evaluate",
        "--geometry",
        "bone",
        "--controller",
        "privileged-pid",
        "--backend",
        "homogeneous",
        "--scales",
        "1.115",
    )
    assert "[privileged best-case reference]" in human.stdout


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["--geometry", "cylinder", "--controller", "ppo"], "unknown controller 'ppo'"),
        (["--geometry", "disc", "--controller", "pid"], "unknown geometry 'disc'"),
        (["--geometry", "cylinder", "--controller", "pid", "--backend", "abaqus"], "unknown backend 'abaqus'"),
        (["--geometry", "cylinder", "--controller", "pid", "--scales", "1.0,x"], "--scales"),
        (["--geometry", "cylinder", "--controller", "pid", "--scales", "2.0"], "scale factor 2.0 is out of range"),
        (["--geometry", "cylinder", "--controller", "pid", "--workers", "999"], "--workers must be between 1"),
        (["--geometry", "cylinder", "--controller", "pid", "--mesh", "6x10"],
         "unknown argument 'mesh' for backend homogeneous; allowed: stress_factor"),
        (["--geometry", "cylinder", "--controller", "pid", "--controller-arg", "kq=1"],
         "unknown argument 'kq' for controller pid; allowed: kp, ki, kd, goal_mpa"),
        (["--geometry", "cylinder", "--controller", "pid", "--controller-arg", "kp"], "--controller-arg 'kp' is not"),
        (["--geometry", "cylinder", "--controller", "pid", "--controller-arg", "kp=fast"], "kp='fast'"),
        (["--geometry", "cylinder", "--controller", "pid", "--backend-arg", "stress_factor=0"],
         "stress_factor 0 is not allowed"),
    ],
)
def test_evaluate_bad_input(args, fragment):
    backend = [] if "--backend" in args else ["--backend", "homogeneous"]
    assert_usage_error(run_in_process("evaluate", *args, *backend, "--json"), fragment)


def test_evaluate_fe_bad_mesh():
    result = run_in_process("evaluate", "--geometry", "cylinder", "--controller", "fixed", "--mesh", "6by10", "--json")
    assert_usage_error(result, "mesh '6by10' does not parse")


def test_evaluate_runs_a_backend_and_a_controller_with_arguments():
    """A surrogate stand-in (the homogeneous process biased by stress_factor) and a PID with other gains, by name
    and arguments from the command line: the arguments reach both."""
    common = ("evaluate", "--geometry", "cylinder", "--scales", "1.115", "--backend", "homogeneous")
    plain = run_json(*common, "--controller", "pid")
    biased = run_json(*common, "--controller", "pid", "--backend-arg", "stress_factor=1.1")
    sluggish = run_json(*common, "--controller", "pid", "--controller-arg", "kp=0", "--controller-arg", "ki=0.02")
    assert biased["backend_kwargs"] == {"stress_factor": 1.1}
    assert sluggish["controller_kwargs"] == {"kp": 0, "ki": 0.02}
    plain_row, biased_row, sluggish_row = (f["per_surface"][0] for f in (plain, biased, sluggish))
    # A 10 % stiffer press model: the PID holds the same σ̂ by pressing ≈ 16 % slower (σ ∝ ε̇^m, m ≈ 0.5,
    # less the softening).
    assert biased_row["processing_time_s"] > 1.1 * plain_row["processing_time_s"]
    # A 15× weaker integral gain cannot follow the softening within the stroke: fewer intervals in the band.
    assert sluggish_row["share_within_2_mpa"] < 0.5 * plain_row["share_within_2_mpa"]
