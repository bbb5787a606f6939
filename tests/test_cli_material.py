"""The material-stage subcommands, run as a user runs them."""

import numpy as np
import pytest

from forgerl.material.surface import surface_seeds, synthetic_surface
from forgerl.material.surface_stats import test_rate_curves as rate_curves  # not a test
from tests.cli import assert_usage_error, run_in_process, run_json


def test_profile_cylinder_figures():
    figures = run_json("profile", "--geometry", "cylinder")
    assert figures["time_s"] == pytest.approx(235.0, rel=0.05)
    assert figures["constant_rate_time_s"] == pytest.approx(615.0, rel=0.01)
    assert set(figures["logistic"]) == {"L", "k", "e0"}


def test_profile_bone_figures_and_plot(tmp_path):
    figures = run_json("profile", "--geometry", "bone", "--plot", str(tmp_path))
    assert figures["time_to_strain_1_6_s"] == pytest.approx(520.0, rel=0.05)
    assert figures["time_without_reset_s"] == pytest.approx(360.0, rel=0.05)
    assert figures["time_s"] == pytest.approx(520.0, rel=0.05)
    assert (tmp_path / "fig07_bone_profile.png").stat().st_size > 20_000


def test_surface_is_reproducible_and_plots(tmp_path):
    first = run_json("surface", "--seed", "12", "--scale", "1.115", "--plot", str(tmp_path))
    second = run_json("surface", "--seed", "12", "--scale", "1.115")
    assert first["peak_stress_mpa"] == second["peak_stress_mpa"]
    assert first["peak_stress_mpa"]["0.0013"] == pytest.approx(61.0, rel=0.05)
    for name in ("fig04_surface.png", "fig09_layers.png", "fig10_flow_curves.png"):
        assert (tmp_path / name).stat().st_size > 20_000


def test_surface_stats_small_run(tmp_path):
    figures = run_json("surface-stats", "--n", "20", "--plot", str(tmp_path))
    assert figures["surfaces"] == 20
    # The quantiles are those of the 20 surfaces' own peaks, and their extremes span the spread reported.
    peaks = [rate_curves(synthetic_surface(seed)).max(axis=0)[0] for seed in surface_seeds(0, 20)]  # 0.0013 1/s
    q = figures["peak_stress_quantiles_mpa"]["0.0013"]
    expected = (min(peaks), float(np.median(peaks)), max(peaks))
    assert (q["q00"], q["q50"], q["q100"]) == pytest.approx(expected, rel=1e-9)
    assert figures["peak_stress_spread_mpa"]["0.0013"] == pytest.approx(q["q100"] - q["q00"], rel=1e-12)
    assert (tmp_path / "fig11_peak_histograms.png").exists()


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (("profile", "--geometry", "sphere"), ("'sphere'", "cylinder, bone")),
        (("surface", "--scale", "2.0"), ("2.0", "0.785 … 1.445")),
        (("surface-stats", "--n", "0"), ("0", "1 … 100000")),
        (("surface", "--strain-max", "-1"), ("strain_max=-1.0",)),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, fragments):
    assert_usage_error(run_in_process(*args), *fragments)


def test_malformed_parameter_file_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2")
    assert_usage_error(run_in_process("surface", "--material", str(bad)), "malformed parameter file")
