"""Synthetic stochastic surfaces (SPEC §2)."""

import numpy as np
import pytest

from forgerl.errors import InputError
from forgerl.material.surface import (
    DEFAULT_SETTINGS,
    EXPERIMENTAL_PEAK_SPREAD_MPA,
    TEST_RATES,
    base_surface,
    correlated_field,
    surface_seeds,
    synthetic_surface,
)
from forgerl.material.surface_stats import measured_correlation_length, surface_statistics


def test_one_seed_gives_one_surface_bit_identically():
    a, b = synthetic_surface(7), synthetic_surface(7)
    assert np.array_equal(a.stress_mpa, b.stress_mpa)
    assert a.parameters == b.parameters
    assert not np.array_equal(a.stress_mpa, synthetic_surface(8).stress_mpa)


def test_a_fixed_scale_keeps_the_roughness_of_the_seed():
    a, b = synthetic_surface(3, scale=0.95), synthetic_surface(3, scale=1.28)
    assert np.array_equal(a.roughness, b.roughness)
    assert np.allclose(b.stress_mpa / 1.28, a.stress_mpa / 0.95)


def test_layer_factors_stay_in_their_ranges():
    for seed in surface_seeds(11, 40):
        s = synthetic_surface(seed)
        assert DEFAULT_SETTINGS.global_scale_range[0] <= s.global_scale <= DEFAULT_SETTINGS.global_scale_range[1]
        for layer, a_max in zip(s.layers, DEFAULT_SETTINGS.amplitude_max):
            assert np.all(np.abs(layer - 1.0) <= a_max + 1e-12)


@pytest.mark.parametrize("cl", [1.0, 6.0, 30.0])
def test_measured_correlation_length_matches_cl(cl):
    rng = np.random.default_rng(5)
    fields = [correlated_field(rng, (1000, 237), (1.0, 1.0), cl) for _ in range(60)]
    assert measured_correlation_length(fields) == pytest.approx(cl, rel=0.10)


def test_each_surface_layer_has_its_drawn_correlation_length():
    s = synthetic_surface(21)
    for i in (2, 3):
        assert measured_correlation_length([s.layers[i - 1] - 1.0]) == pytest.approx(s.parameters[f"cl_{i}"], rel=0.2)


def test_correlation_length_is_physical_on_the_longer_bone_surface():
    """cl refers to the 0.8-strain extent, so a 1.6-strain surface varies on the same strain scale."""
    rng = np.random.default_rng(2)
    long_fields = [correlated_field(rng, (1999, 60), (0.5, 1.0), 6.0) for _ in range(30)]
    assert measured_correlation_length(long_fields, wavenumber_scale=0.5) == pytest.approx(6.0, rel=0.1)


def test_layer_one_is_one_before_the_peak_strain():
    peak_strain = 0.0371  # largest strain at peak over the rate range
    for seed in surface_seeds(4, 50):
        layer1 = synthetic_surface(seed).layers[0]
        before = DEFAULT_SETTINGS.strain_grid(0.8) <= peak_strain
        assert np.max(np.abs(layer1[before] - 1.0)) <= 0.01


@pytest.mark.slow
def test_peak_stress_spread_covers_the_experimental_ranges():
    stats = surface_statistics(150, seed=0, progress=False)
    spread = stats.peak_stress_mpa.max(axis=0) - stats.peak_stress_mpa.min(axis=0)
    assert np.all(spread >= np.asarray(EXPERIMENTAL_PEAK_SPREAD_MPA))
    # The scale range alone already covers them (paper Fig. 8).
    base = base_surface(0.8)
    for rate, measured in zip(TEST_RATES, EXPERIMENTAL_PEAK_SPREAD_MPA):
        assert (1.28 - 0.95) * base.peak_stress(rate) >= measured
    assert 0.0 < stats.delta_p.mean() < 0.05


def test_surface_is_continuous_and_rate_sensitive_beyond_the_table():
    s = synthetic_surface(9)
    edge = s.flow_stress(0.3, 0.05)
    assert s.flow_stress(0.3, 0.05 * (1 + 1e-9)) == pytest.approx(edge, rel=1e-6)
    assert s.flow_stress(0.3, 0.5) > edge > s.flow_stress(0.3, 0.0013) > s.flow_stress(0.3, 1e-4)


def test_yield_table_reproduces_the_surface_in_plastic_strain():
    s = synthetic_surface(2)
    e_mpa = 134000.0
    table = s.yield_table(e_mpa)
    assert table.plastic_strain[0] == 0.0 and np.all(np.diff(table.plastic_strain) > 0)
    assert np.allclose(np.diff(table.log10_rate), np.diff(table.log10_rate)[0])
    j = int(np.argmin(np.abs(table.log10_rate - np.log10(0.005))))
    rate = 10.0 ** table.log10_rate[j]
    eps_p = table.plastic_strain[200:800:50]
    sigma = table.stress_mpa[200:800:50, j]
    assert np.allclose(sigma, s.flow_stress(eps_p + sigma / e_mpa, rate), rtol=2e-3)
    assert table.stress_mpa[0, j] == pytest.approx(float(s.flow_stress(0.002, rate)), rel=1e-6)


@pytest.mark.parametrize("scale", [0.5, 1.5, float("nan")])
def test_out_of_range_scale_is_named(scale):
    with pytest.raises(InputError, match=f"scale factor {scale}"):
        synthetic_surface(1, scale=scale)


def test_bad_seed_and_strain_range_are_named():
    with pytest.raises(InputError, match="seed -1"):
        synthetic_surface(-1)
    with pytest.raises(InputError, match="strain_max=0.0"):
        synthetic_surface(1, strain_max=0.0)
