"""The MPC: band on the homogeneous process, the λ estimator, the fallback path, the privileged hook, bad input."""

from pathlib import Path

import numpy as np
import pytest

from forgerl.dataset.generate import DatasetConfig, generate
from forgerl.episode import draw_surface, run_episode
from forgerl.errors import InputError
from forgerl.material.surface import base_surface
from forgerl.mpc.estimator import PRIOR_SCALE, ScaleEstimator
from forgerl.mpc.observability import observability
from forgerl.process import CYLINDER
from forgerl.registry import make_controller, make_process
from forgerl.rl.metrics import episode_metrics
from forgerl.surrogate import model as M
from forgerl.surrogate.artifact import Surrogate
from forgerl.surrogate.train import TrainSettings, structure_for
from tests.cli import assert_usage_error, run_cli, run_in_process


def homogeneous_grey_box(geometry):
    """A grey-box model whose heads are constant: every strain ratio 1, stress factor 1, force weights 1/K, so
    it is homogeneous compression of one block with the nominal area (the cylinder's homogeneous Process up to
    the table's plastic-strain offset σ/E and its bilinear interpolation): a model whose truth is known."""
    s = structure_for(geometry, TrainSettings(family="grey"))
    weights = M.initial_weights(s, np.random.default_rng(0))
    weights["w2"][:] = 0.0
    n = s.state_size + 2
    return Surrogate(geometry.name, s, weights, np.full(n, -1e3), np.full(n, 1e3), "0" * 64, {})


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("mpc") / "cylinder_homogeneous.npz"
    homogeneous_grey_box(CYLINDER).save(path)
    return str(path)


@pytest.fixture(scope="module")
def homogeneous_episode(model_path):
    """The measured-signals MPC on the homogeneous cylinder, unroughened surface at a known λ = 1.2."""
    controller = make_controller("mpc", {"model": model_path})
    return run_episode(make_process(CYLINDER, "homogeneous"), controller, base_surface(1.6, 1.2))


def test_mpc_holds_the_band_on_the_homogeneous_cylinder(homogeneous_episode):
    figures = episode_metrics(homogeneous_episode)
    assert figures["status"] == "done"
    assert figures["share_within_2_mpa"] >= 0.95
    assert figures["max_stress_mpa"] <= 63.5
    solves = homogeneous_episode.controller_figures
    assert solves["fallbacks"] <= 0.01 * len(solves["solve_times_ms"])
    assert np.median(solves["solve_times_ms"]) <= 50.0


def test_estimator_recovers_the_known_scale(homogeneous_episode):
    estimates = np.array(homogeneous_episode.controller_figures["scale_estimates"])
    assert estimates[0] == PRIOR_SCALE  # nothing measured yet
    # From a quarter of the stroke on, the fit is within 1 % of the true 1.2 (the rest is the table's σ/E shift).
    assert np.all(np.abs(estimates[len(estimates) // 4 :] - 1.2) <= 0.012)
    figures = episode_metrics(homogeneous_episode)
    assert abs(figures["controller"]["scale_estimate_final"] - 1.2) <= 0.012


def test_scale_estimator_is_the_least_squares_fit():
    estimator = ScaleEstimator(window=3)
    for measured, model in ((10.0, 9.0), (1.0, 1.0), (24.0, 20.0), (36.0, 30.0)):
        estimator.add(measured, model)
    # Only the last three pairs are in the window.
    assert estimator.estimate == pytest.approx((1 + 24 * 20 + 36 * 30) / (1 + 400 + 900))
    unbounded = ScaleEstimator(window=None)
    for measured, model in ((10.0, 9.0), (1.0, 1.0), (24.0, 20.0), (36.0, 30.0)):
        unbounded.add(measured, model)
    assert unbounded.estimate == pytest.approx((90 + 1 + 24 * 20 + 36 * 30) / (81 + 1 + 400 + 900))


def test_privileged_mpc_beats_the_privileged_pid_on_the_homogeneous_cylinder(model_path):
    surface = draw_surface(CYLINDER, 3, 1.28)
    process = make_process(CYLINDER, "homogeneous")
    mpc = episode_metrics(run_episode(process, make_controller("privileged-mpc", {"model": model_path}), surface))
    pid = episode_metrics(run_episode(process, make_controller("privileged-pid"), surface))
    assert mpc["share_within_2_mpa"] >= 0.95
    assert mpc["processing_time_s"] <= pid["processing_time_s"]


def test_a_failing_solve_falls_back_to_the_shifted_plan(model_path):
    # One IPOPT iteration never converges: every solve fails, the plan is the shifted one (all zeros from the
    # start), so the press holds its velocity, and the episode goes on.
    controller = make_controller("mpc", {"model": model_path, "max_iterations": 1})
    trajectory = run_episode(make_process(CYLINDER, "homogeneous"), controller, base_surface(1.6, 1.1), max_steps=6)
    figures = trajectory.controller_figures
    assert figures["fallbacks"] == len(figures["solve_times_ms"]) == 6
    assert trajectory.velocity_changes == [0.0] * 6
    assert trajectory.status == "truncated"


def test_an_interrupt_that_casadi_turns_into_an_error_still_stops_the_episode(model_path, monkeypatch):
    # CasADi converts an exception raised in Python during a solve (the SIGTERM handler's) into a RuntimeError;
    # the fallback must not take it for a failed solve and carry on (found: a report ignored SIGTERM).
    import os
    import signal
    import time

    from forgerl.interrupts import Interrupted, interrupts_raise
    from forgerl.mpc import controller as C

    controller = make_controller("mpc", {"model": model_path})
    process = make_process(CYLINDER, "homogeneous")
    run_episode(process, controller, base_surface(1.6, 1.1), max_steps=2)  # builds the problem
    problem = next(iter(C._PROBLEMS.values()))
    solver = problem._solver

    def converting_solver(**kwargs):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)
        except KeyboardInterrupt:
            raise RuntimeError("Error in Function::call for 'solver' [IpoptInterface]: KeyboardInterrupt") from None
        return solver(**kwargs)

    monkeypatch.setattr(problem, "_solver", converting_solver)
    with pytest.raises(Interrupted), interrupts_raise():
        run_episode(process, controller, base_surface(1.6, 1.1), max_steps=3)
    # Outside an interrupted block the same RuntimeError is a failed solve: counted, not raised.
    monkeypatch.setattr(problem, "_solver", lambda **kwargs: (_ for _ in ()).throw(RuntimeError("IPOPT failed")))
    trajectory = run_episode(process, controller, base_surface(1.6, 1.1), max_steps=3)
    assert trajectory.controller_figures["fallbacks"] == 3


def test_only_privileged_controllers_see_the_surface():
    seen = []

    class Peeking:
        name, privileged = "peek", False

        def reset(self, geometry):
            pass

        def see_surface(self, surface):
            seen.append(surface)

        def act(self, history):
            return 0.0

    surface = base_surface(1.6, 1.0)
    run_episode(make_process(CYLINDER, "homogeneous"), Peeking(), surface, max_steps=2)
    assert seen == []
    Peeking.privileged = True
    run_episode(make_process(CYLINDER, "homogeneous"), Peeking(), surface, max_steps=2)
    assert seen == [surface]


@pytest.mark.parametrize(
    ("argument", "fragment"),
    [("horizon=0", "horizon"), ("velocity_change_limit_mm_s=-0.001", "velocity_change_limit_mm_s"),
     ("min_velocity_mm_s=-1", "min_velocity_mm_s"), ("progress_weight=-1", "progress_weight"),
     ("scale_window=0", "scale_window"), ("scale_window=2", "integer ≥ 3")],
)
def test_bad_mpc_settings_are_one_line_and_exit_2(argument, fragment):
    result = run_in_process("evaluate", "--geometry", "cylinder", "--controller", "mpc", "--backend", "homogeneous",
                            "--controller-arg", argument, "--json")
    assert_usage_error(result, fragment)


def test_a_missing_model_or_one_of_the_other_geometry_is_one_line(tmp_path):
    assert_usage_error(run_in_process("evaluate", "--geometry", "cylinder", "--controller", "mpc", "--backend",
                                      "homogeneous", "--controller-arg", f"model={tmp_path / 'none.npz'}", "--json"),
                       "no surrogate at")
    from forgerl.process import BONE

    homogeneous_grey_box(BONE).save(tmp_path / "bone.npz")
    assert_usage_error(run_in_process("evaluate", "--geometry", "cylinder", "--controller", "mpc", "--backend",
                                      "homogeneous", "--controller-arg", f"model={tmp_path / 'bone.npz'}", "--json"),
                       "not of the cylinder")


def test_a_limit_above_the_press_limit_is_refused(model_path):
    controller = make_controller("mpc", {"model": model_path, "velocity_change_limit_mm_s": 0.01})
    with pytest.raises(InputError, match="press limit"):
        controller.reset(CYLINDER)


def _report(out, model, *extra):
    return run_cli("report", "--geometry", "cylinder", "--backend", "homogeneous", "--surfaces", "2",
                   "--controllers", "constant-rate,pid,mpc", "--model", model, "--out", str(out),
                   *extra, "--json")


def test_report_caches_and_reruns_only_what_is_missing(tmp_path, model_path):
    import json

    first = _report(tmp_path, model_path)
    assert first.returncode == 0, first.stderr
    report = json.loads(first.stdout)
    assert (report["episodes_run"], report["episodes_cached"]) == (6, 0)
    rows = {r["controller"]: r for r in report["rows"]}
    assert rows["mpc"]["share_within_2_mpa"] >= 0.95
    assert rows["constant-rate"]["processing_time_mean_s"] == pytest.approx(615.39, abs=0.01)
    for name in ("report.md", "report.json", *report["figures"]):
        assert (tmp_path / name).is_file()
    again = json.loads(_report(tmp_path, model_path).stdout)
    assert (again["episodes_run"], again["episodes_cached"]) == (0, 6)
    assert again["rows"] == report["rows"]
    # The key is the model's content, not its path: a copy is cached, a changed model runs the MPC again.
    copy = tmp_path / "copy.npz"
    copy.write_bytes(open(model_path, "rb").read())
    assert json.loads(_report(tmp_path, str(copy)).stdout)["episodes_run"] == 0
    changed = homogeneous_grey_box(CYLINDER)
    changed.weights["b2"][0] += 0.01
    changed.save(tmp_path / "changed.npz")
    assert json.loads(_report(tmp_path, str(tmp_path / "changed.npz")).stdout)["episodes_run"] == 2


def test_report_completes_when_a_controller_fails(tmp_path, model_path, monkeypatch):
    import json

    from forgerl.mpc.controller import MPC

    def solver_error(self, history):
        raise RuntimeError("IPOPT: restoration failed")

    # Set-up passes (the model is fine), the failure comes while the MPC runs: recorded per surface, not raised.
    monkeypatch.setattr(MPC, "act", solver_error)
    result = run_in_process("report", "--geometry", "cylinder", "--backend", "homogeneous", "--surfaces", "2",
                            "--controllers", "constant-rate,pid,mpc", "--model", model_path, "--out", str(tmp_path),
                            "--json")
    assert result.returncode == 0, result.stderr
    rows = {r["controller"]: r for r in json.loads(result.stdout)["rows"]}
    assert rows["mpc"]["statuses"] == ["controller_failed"] * 2
    assert "restoration failed" in rows["mpc"]["failures"][0]
    assert rows["pid"]["statuses"] == ["done", "done"]
    assert "controller_failed" in (tmp_path / "report.md").read_text()


def test_report_refuses_a_learned_file_it_cannot_use_before_any_run(tmp_path):
    from forgerl.process import BONE

    homogeneous_grey_box(BONE).save(tmp_path / "bone.npz")
    bone_agent = Path(__file__).resolve().parents[1] / "rl" / "agents" / "bone.zip"
    for flag, value, fragment in (("--model", str(tmp_path / "none.npz"), "no surrogate at"),
                                  ("--model", str(tmp_path / "bone.npz"), "not of the cylinder"),
                                  ("--agent", str(tmp_path / "none.zip"), "no agent at"),
                                  ("--agent", str(bone_agent), "not of the cylinder")):
        out = tmp_path / "report"
        assert_usage_error(run_in_process("report", "--geometry", "cylinder", "--backend", "homogeneous",
                                          "--surfaces", "2", "--controllers", "pid,mpc,ddpg", flag, value,
                                          "--out", str(out), "--json"), fragment)
        assert not out.exists(), flag
    # A file no requested row loads is not looked at.
    result = run_in_process("report", "--geometry", "cylinder", "--backend", "homogeneous", "--surfaces", "1",
                            "--controllers", "pid", "--agent", str(tmp_path / "none.zip"), "--out",
                            str(tmp_path / "pid_only"), "--json")
    assert result.returncode == 0, result.stderr


def test_report_unknown_controller_is_one_line_before_any_run(tmp_path):
    result = run_in_process("report", "--geometry", "cylinder", "--backend", "homogeneous", "--controllers", "pid,mcp",
                            "--out", str(tmp_path / "r"), "--json")
    assert_usage_error(result, "'mcp'", "allowed:")
    assert not (tmp_path / "r").exists()


def test_report_bad_surfaces_is_one_line():
    assert_usage_error(run_in_process("report", "--geometry", "cylinder", "--surfaces", "-3", "--out", "unused",
                                      "--json"), "--surfaces")


def test_report_ddpg_key_follows_the_agent_file_not_its_path(tmp_path):
    from importlib import resources

    from forgerl.mpc.report import report_tasks

    shipped = resources.files("forgerl.rl").joinpath("agents", "cylinder.zip").read_bytes()
    (tmp_path / "copy.zip").write_bytes(shipped)
    (tmp_path / "other.zip").write_bytes(shipped + b"\0")

    def key(agent):
        tasks = report_tasks("cylinder", ["ddpg", "pid"], [(7, 1.1)], "homogeneous", {}, None, agent)
        return tasks["ddpg"][0].key, tasks["pid"][0].key

    assert key(None) == key(str(tmp_path / "copy.zip"))
    assert key(str(tmp_path / "other.zip"))[0] != key(None)[0]
    assert key(str(tmp_path / "other.zip"))[1] == key(None)[1]  # rows without a learned file do not change
    tasks = report_tasks("cylinder", ["ddpg"], [(7, 1.1)], "homogeneous", {}, None, str(tmp_path / "copy.zip"))
    assert tasks["ddpg"][0].evaluation.controller_kwargs == {"agent": str(tmp_path / "copy.zip")}


def test_observability_on_the_homogeneous_cylinder_tracks_the_roughness_with_a_short_window(tmp_path, model_path):
    """In homogeneous compression the force and σ read the same material point, so the force's scale of the last
    intervals is the roughness σ meets next: a short window beats both the true λ_global and the whole history,
    and the model on the true surface is exact up to its table interpolation."""
    data = tmp_path / "data"
    generate(DatasetConfig(geometry="cylinder", episodes=8, backend="homogeneous", shard_size=4), data, progress=False)
    figures = observability(Path(model_path), data, [3, None], progress=False)
    rows = figures["rows"]
    assert figures["evaluated_on"].startswith("every rollout") and figures["rollouts_in_range"] >= 2
    assert rows["true surface"]["sigma_rmse_mpa"] <= 0.1
    assert rows["window 3"]["share_within_2_mpa"] >= 0.99
    assert rows["window 3"]["sigma_rmse_mpa"] < 0.5 * rows["window all"]["sigma_rmse_mpa"]
    assert rows["window 3"]["sigma_rmse_mpa"] < 0.5 * rows["λ_global known"]["sigma_rmse_mpa"]


@pytest.mark.parametrize("windows", ["2", "10,x", ","])
def test_bad_observability_windows_are_one_line(tmp_path, windows):
    assert_usage_error(run_in_process("mpc-observability", "--data", str(tmp_path), "--windows", windows), "--windows")
