"""The base material model against the paper's figures (SPEC §1)."""

import json

import numpy as np
import pytest

from forgerl.errors import InputError
from forgerl.material.material import characteristic_values, flow_stress, load_parameters

P = load_parameters()
STRAIN = np.linspace(0.0, 1.6, 4001)
RATES = np.geomspace(0.0013, 0.05, 60)


def test_goal_stress_is_the_median_scaled_peak_at_the_initial_rate():
    peak = flow_stress(STRAIN, 0.0013, P).max()
    assert 1.115 * peak == pytest.approx(61.0, abs=0.5)


@pytest.mark.parametrize(("rate", "peak_mpa"), [(0.0013, 54.71), (0.005, 111.34), (0.01, 155.92), (0.05, 297.42)])
def test_curve_maxima_match_the_calibration(rate, peak_mpa):
    assert flow_stress(STRAIN, rate, P).max() == pytest.approx(peak_mpa, abs=0.05)


def test_flow_curves_have_one_peak_then_soften_to_steady_state():
    curves = flow_stress(STRAIN[:, None], RATES[None, :], P)
    _, steady, _, _, _ = characteristic_values(RATES, P)
    for j in range(RATES.size):
        slope = np.diff(curves[:, j])
        peak = int(np.argmax(curves[:, j]))
        assert np.all(slope[:peak] > 0.0), "hardening branch must rise monotonically"
        assert np.all(slope[peak:] <= 1e-12), "past the peak the curve only softens"
        assert curves[-1, j] == pytest.approx(steady[j], rel=0.01), "softens to the steady-state stress"
        assert curves[-1, j] < 0.6 * curves[peak, j], "softening is strong (≈ 0.45 × peak by 0.8)"


def test_stress_rises_with_strain_rate_everywhere():
    curves = flow_stress(STRAIN[1:, None], RATES[None, :], P)
    assert np.all(np.diff(curves, axis=1) > 0.0)


def test_constant_rate_time_to_0_8_strain():
    # At constant true strain rate the time is ε/ε̇; the paper quotes ≈ 615 s.
    assert 0.8 / 0.0013 == pytest.approx(615.0, rel=0.01)


@pytest.mark.parametrize(
    ("strain", "rate", "fragment"),
    [(-0.1, 0.01, "strain -0.1"), (0.1, 0.0, "strain rate 0.0"), (0.1, -1e-3, "strain rate -0.001"),
     (np.nan, 0.01, "strain nan")],
)
def test_bad_strain_or_rate_is_named(strain, rate, fragment):
    with pytest.raises(InputError, match=fragment):
        flow_stress(strain, rate, P)


def test_malformed_parameter_file_is_reported(tmp_path):
    bad = tmp_path / "params.json"
    bad.write_text(json.dumps({"params": {"Q": {"value": 1.0}}}))
    with pytest.raises(InputError, match="malformed parameter file"):
        load_parameters(bad)
    bad.write_text("{not json")
    with pytest.raises(InputError, match="malformed parameter file"):
        load_parameters(bad)
    with pytest.raises(InputError, match="cannot read parameter file"):
        load_parameters(tmp_path / "missing.json")


def test_out_of_range_parameter_is_named(tmp_path):
    from importlib import resources

    data = json.loads(resources.files("forgerl.material").joinpath("data", "tnm_b1_pm_params.json").read_text())
    data["params"]["alpha"]["value"] = 1.5
    path = tmp_path / "params.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="alpha=1.5"):
        load_parameters(path)
