"""``forgerl simulate`` and ``forgerl bench fe``, run as a user runs them, and the FE's answers to bad input.

The runs use a 2x3 cylinder mesh and a flat 60 MPa flow curve without friction, where the exact answer is
known: homogeneous compression, σ = 60 MPa, F = 60 MPa × A(h), ε̄p = ln(h0/h) − σ/E.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from forgerl import cli
from forgerl.errors import InputError
from forgerl.fe.mesh import parse_mesh_size
from forgerl.fe.process import FEProcess, FESettings
from forgerl.fe.simulate import CSV_COLUMNS
from forgerl.fe.solver import FESolverError, SolverSettings
from forgerl.material.profiles import fixed_profile
from forgerl.material.yield_table import load_flow_curve_csv, rate_independent_table
from forgerl.process import CYLINDER, INITIAL_STRAIN_RATE, Measurement
from tests.cli import assert_usage_error, run_cli, run_in_process, run_json

FLOW_STRESS_MPA = 60.0
E_MPA = 134000.0
AREA_AT_STROKE_MM2 = math.pi * 2.5**2 * CYLINDER.half_height_mm / (CYLINDER.half_height_mm - CYLINDER.stroke_mm)


@pytest.fixture
def flat_curve(tmp_path: Path) -> Path:
    path = tmp_path / "flat.csv"
    path.write_text(f"plastic strain,stress MPa\n0,{FLOW_STRESS_MPA}\n2,{FLOW_STRESS_MPA}\n")
    return path


def _homogeneous_args(curve: Path) -> list[str]:
    return ["--geometry", "cylinder", "--mesh", "2x3", "--friction", "0", "--flow-curve", str(curve),
            "--E", str(E_MPA)]


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == CSV_COLUMNS
    return {name: np.array([float(r[k]) for r in rows[1:]]) for k, name in enumerate(CSV_COLUMNS)}


def test_simulate_writes_figures_csv_and_plots_that_match_homogeneous_compression(
    flat_curve: Path, tmp_path: Path
) -> None:
    """Constant 0.05 mm/s: 45 intervals of 1 s (the last one cut at the stroke), the flow curve replaces the
    surface, and every reported number is the analytic one."""
    out = tmp_path / "run"
    figures = run_json("simulate", *_homogeneous_args(flat_curve), "--controller", "constant-velocity",
                       "--velocity", "0.05", "--csv", str(out / "intervals.csv"), "--plot", str(out))
    assert figures["status"] == "done" and figures["error"] is None
    assert figures["global_scale"] is None and figures["flow_curve"] == str(flat_curve)
    assert figures["intervals"] == math.ceil(CYLINDER.stroke_mm / 0.05) == 45
    assert figures["processing_time_s"] == pytest.approx(CYLINDER.stroke_mm / 0.05)
    assert figures["final_displacement_mm"] == CYLINDER.stroke_mm
    # Eq. 19: FE steps of v0/v s, so 0.05 mm/s runs ⌈0.05/0.0052⌉ = 10 increments per full interval.
    assert figures["fe_increments"] == 44 * 10 + 1
    assert 1.0 <= figures["newton_iterations_mean"] < 3.0 and figures["cutbacks"] == 0
    assert figures["wall_time_s"] > 0.0 and figures["increments_per_s"] > 0.0
    # Cauchy stress = 60 MPa / J with J − 1 = −p/K ≈ −2e-4.
    assert figures["max_element_stress_mpa"] == pytest.approx(FLOW_STRESS_MPA, rel=1e-3)
    # The last interval's mean force, over FE steps that end at d = 2.2000 and 2.2027 mm.
    assert figures["final_force_n"] == pytest.approx(FLOW_STRESS_MPA * AREA_AT_STROKE_MM2, rel=2e-3)

    rows = _read_csv(Path(figures["csv"]))
    assert rows["t_s"].size == figures["intervals"]
    np.testing.assert_allclose(np.diff(rows["t_s"][:-1]), 1.0)
    np.testing.assert_allclose(rows["v_mm_s"], 0.05)
    np.testing.assert_allclose(rows["d_mm"], np.minimum(0.05 * rows["t_s"], CYLINDER.stroke_mm), atol=1e-9)
    height = CYLINDER.half_height_mm - rows["d_mm"]
    np.testing.assert_allclose(rows["sigma_mpa"], FLOW_STRESS_MPA, rtol=1e-3)
    strain = np.log(CYLINDER.half_height_mm / height) - FLOW_STRESS_MPA / E_MPA
    np.testing.assert_allclose(rows["plastic_strain"], strain, atol=1e-6)
    # ε̄̇p is the rate of the interval's last FE step: v over the height at that step's midpoint.
    np.testing.assert_allclose(rows["plastic_strain_rate_per_s"][:-1], 0.05 / height[:-1], rtol=2e-3)
    assert figures["final_force_n"] == rows["force_n"][-1]

    assert [Path(p).name for p in figures["plots"]] == ["cylinder_deformed_plastic_strain.png",
                                                        "cylinder_force_displacement.png"]
    for plot in figures["plots"]:
        assert Path(plot).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left behind


@pytest.mark.parametrize(
    ("program", "time_s"),
    [
        ("constant-velocity", CYLINDER.stroke_mm / CYLINDER.initial_velocity_mm_s),  # 423.6 s
        ("constant-rate", CYLINDER.final_strain / INITIAL_STRAIN_RATE),  # 615.4 s (SPEC §7)
        ("fixed", 234.8),  # the logistic profile (SPEC §3)
    ],
)
def test_velocity_programs_take_their_processing_time(flat_curve: Path, tmp_path: Path, program: str,
                                                      time_s: float) -> None:
    figures = run_json("simulate", *_homogeneous_args(flat_curve), "--controller", program,
                       "--csv", str(tmp_path / "run.csv"))
    assert figures["processing_time_s"] == pytest.approx(time_s, abs=0.6)
    rows = _read_csv(tmp_path / "run.csv")
    if program == "constant-rate":
        mid_height = CYLINDER.half_height_mm - rows["d_mm"] + 0.5 * rows["v_mm_s"]
        np.testing.assert_allclose((rows["v_mm_s"] / mid_height)[:-1], INITIAL_STRAIN_RATE, rtol=1e-9)
    if program == "fixed":
        # Each interval runs the profile's velocity at its midpoint in time.
        starts = np.concatenate([[0.0], rows["t_s"][:-1]])
        np.testing.assert_allclose(rows["v_mm_s"], fixed_profile(CYLINDER).die_velocity_at_time(starts + 0.5))


def test_the_press_limit_is_a_flag_of_simulate(flat_curve: Path, tmp_path: Path) -> None:
    """Programs set v directly; ``--press-limit`` makes the press ramp up at its |Δv| limit instead."""
    args = ("simulate", *_homogeneous_args(flat_curve), "--controller", "constant-velocity", "--velocity", "0.05")
    free = run_json(*args, "--csv", str(tmp_path / "free.csv"))
    limited = run_json(*args, "--press-limit", "--csv", str(tmp_path / "limited.csv"))
    assert free["press_limit"] is False and limited["press_limit"] is True
    assert _read_csv(tmp_path / "free.csv")["v_mm_s"][0] == pytest.approx(0.05)
    ramp = _read_csv(tmp_path / "limited.csv")["v_mm_s"][:3]
    steps = CYLINDER.max_velocity_change_mm_s * np.arange(1, 4)
    np.testing.assert_allclose(ramp, CYLINDER.initial_velocity_mm_s + steps)
    assert limited["processing_time_s"] > free["processing_time_s"]


def test_progress_bar_goes_to_stderr_without_json(flat_curve: Path) -> None:
    result = run_cli("simulate", *_homogeneous_args(flat_curve), "--controller", "constant-velocity",
                     "--velocity", "0.2")
    assert result.returncode == 0, result.stderr
    assert "cylinder:" in result.stderr and "2.203/2.203 mm" in result.stderr
    assert "status: done" in result.stdout


def test_bench_reports_the_median_of_its_episodes() -> None:
    figures = run_json("bench", "fe", "--mesh", "2x3", "--repeats", "2")
    assert figures["status"] == "done" and figures["mesh"] == "2x3" and figures["global_scale"] == 1.115
    walls = figures["wall_time_s"]
    assert len(walls) == 2 and figures["wall_time_s_median"] == pytest.approx(sum(walls) / 2)
    assert figures["processing_time_s"] == pytest.approx(234.8, abs=0.6)
    assert figures["increments_per_s"] == pytest.approx(figures["fe_increments"] / figures["wall_time_s_median"])
    assert figures["newton_iterations_per_increment"] >= 1.0
    assert (figures["paper_episode_s"], figures["goal_episode_s"]) == (180.0, 10.0)


@pytest.mark.parametrize("failing_from_s", [0.0, 3.0])
def test_a_failed_solve_reports_status_failed_and_keeps_the_intervals_done(
    flat_curve: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    failing_from_s: float,
) -> None:
    """The FE fails in the interval after ``failing_from_s``: exit code 1, one JSON object with the error,
    no NaN, and the CSV holds the intervals run before."""
    step = FEProcess.step

    def failing_step(self: FEProcess, die_velocity_mm_s: float) -> Measurement:
        if self.solver.state.time_s >= failing_from_s:
            raise FESolverError("no convergence after 8 cut-backs", self.solver.state.time_s,
                                self.solver.state.die_displacement_mm, 0.004, [1.0, 2.0])
        return step(self, die_velocity_mm_s)

    monkeypatch.setattr(FEProcess, "step", failing_step)
    code = cli.main(["simulate", *_homogeneous_args(flat_curve), "--controller", "constant-velocity",
                     "--csv", str(tmp_path / "run.csv"), "--json"])
    assert code == 1
    figures = json.loads(capsys.readouterr().out, parse_constant=lambda name: pytest.fail(f"{name} in JSON"))
    assert figures["status"] == "failed" and "no convergence after 8 cut-backs" in figures["error"]
    intervals = int(failing_from_s)
    assert figures["intervals"] == intervals and figures["processing_time_s"] == pytest.approx(failing_from_s)
    assert _read_csv(tmp_path / "run.csv")["t_s"].size == intervals
    if intervals == 0:
        assert figures["final_force_n"] is None and figures["max_element_stress_mpa"] is None
        assert figures["newton_iterations_mean"] is None
    else:
        assert figures["final_force_n"] > 0.0


# -- bad input: one line naming the value, exit 2 (CLI) / InputError (API) ------------------------------------
@pytest.mark.parametrize(
    ("extra", "fragments"),
    [
        (["--controller", "constant-velocity", "--velocity", "-0.01"], ["-0.01", "mm/s"]),
        (["--controller", "constant-velocity", "--velocity", "0"], ["0.0", "mm/s"]),
        (["--controller", "constant-rate", "--velocity", "0.01"], ["'velocity_mm_s'", "constant-rate", "rate_per_s"]),
        (["--controller", "ppo"], ["'ppo'", "constant-velocity"]),
        (["--controller", "fixed", "--backend-arg", "mesh=3x4", "--mesh", "3x4"], ["mesh is given twice"]),
        (["--controller", "fixed", "--mesh", "20by32"], ["'20by32'", "NRxNZ"]),
        (["--controller", "fixed", "--friction", "-0.1"], ["-0.1", "≥ 0"]),
        (["--controller", "fixed", "--nu", "0.5"], ["0.5", "Poisson"]),
        (["--controller", "fixed", "--element", "5000"], ["5000", "not in the mesh"]),
        (["--geometry", "bone", "--controller", "fixed", "--element", "3"], ["chosen element 3", "base, shaft"]),
        (["--controller", "fixed", "--scale", "1.1", "--flow-curve", "curve.csv"], ["--scale 1.1", "--flow-curve"]),
    ],
)
def test_simulate_rejects_bad_input(extra: list[str], fragments: list[str]) -> None:
    geometry = [] if "--geometry" in extra else ["--geometry", "cylinder"]
    assert_usage_error(run_in_process("simulate", *geometry, *extra), *fragments)


@pytest.mark.parametrize(
    ("rows", "fragments"),
    [
        ("0,60\n0.5,70\n0.3,80\n", ["line 4", "0.3", "after 0.5", "increase"]),  # file lines, header = 1
        ("0,60\n0.5,0\n", ["line 3", "0.0", "> 0 MPa"]),
        ("0,60\n0.5,-5\n", ["line 3", "-5.0", "> 0 MPa"]),
    ],
)
def test_flow_curves_that_are_not_monotone_or_positive_are_rejected(tmp_path: Path, rows: str,
                                                                    fragments: list[str]) -> None:
    path = tmp_path / "curve.csv"
    path.write_text("plastic strain,stress\n" + rows)
    with pytest.raises(InputError) as error:
        load_flow_curve_csv(path)
    for fragment in fragments:
        assert fragment in str(error.value)
    result = run_in_process("simulate", "--geometry", "cylinder", "--controller", "fixed", "--flow-curve", str(path))
    assert_usage_error(result, *fragments)


def test_the_fe_api_raises_input_errors_naming_the_value() -> None:
    with pytest.raises(InputError, match="'20by32'"):
        parse_mesh_size("20by32")
    with pytest.raises(InputError, match="-0.1"):
        SolverSettings(friction=-0.1)
    with pytest.raises(InputError, match="point 2 has 0.0"):
        rate_independent_table(np.array([0.0, 0.0]), np.array([60.0, 60.0]))
    with pytest.raises(InputError, match="point 1 has -1.0"):
        rate_independent_table(np.array([0.0, 1.0]), np.array([-1.0, 60.0]))
    flat = rate_independent_table(np.array([0.0, 2.0]), np.array([FLOW_STRESS_MPA] * 2))
    process = FEProcess(CYLINDER, FESettings(mesh="2x3", flow_curve=flat))
    process.reset(None)
    for velocity in (-0.0052, 0.0, math.nan):
        with pytest.raises(InputError, match=f"die velocity {velocity!r} mm/s"):
            process.step(velocity)
    assert process.step(CYLINDER.initial_velocity_mm_s).displacement_mm == pytest.approx(0.0052)
