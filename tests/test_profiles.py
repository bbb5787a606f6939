"""Fixed acceleration profiles (SPEC §3)."""

import numpy as np
import pytest
from scipy.integrate import quad

from forgerl.errors import InputError
from forgerl.material.profiles import (
    LogisticProfile,
    ResetProfile,
    constant_peak_stress_path,
    fixed_profile,
    reference_logistic,
)
from forgerl.material.surface import base_surface, synthetic_surface
from forgerl.process import BONE, CYLINDER


def test_constant_peak_stress_path_holds_the_peak_and_takes_about_235_s():
    path = constant_peak_stress_path(base_surface(0.8))
    assert path.max_stress_error_mpa <= 0.2
    assert path.time_s() == pytest.approx(235.0, rel=0.05)
    assert 0.8 / 0.0013 / path.time_s() > 2.5, "≈ −62 % against constant 0.0013 1/s"


def test_logistic_fit_and_its_time():
    fit = reference_logistic()
    assert (fit.L, fit.k, fit.e0) == pytest.approx((0.00646, 5.715, 0.2487), rel=0.01)
    assert fit.processing_time_s == pytest.approx(235.0, rel=0.05)


@pytest.mark.parametrize("strain", [0.05, 0.3, 0.8])
def test_closed_form_time_matches_numerical_integration(strain):
    fit = reference_logistic()
    numeric, _ = quad(lambda e: 1.0 / fit.strain_rate(e), 0.0, strain, epsabs=1e-12, epsrel=1e-12)
    assert fit.time_at_strain(strain) == pytest.approx(numeric, rel=1e-9)


def test_path_on_a_rough_surface_also_holds_its_peak():
    path = constant_peak_stress_path(synthetic_surface(5))
    assert path.max_stress_error_mpa <= 0.2


@pytest.mark.parametrize("geometry", [CYLINDER, BONE])
def test_die_velocity_integrates_to_the_stroke(geometry):
    """v = h·ε̇ with h = h0·exp(−ε): ∫ v dt must be the height change h0·(1 − exp(−ε_final))."""
    profile = fixed_profile(geometry)
    t = np.linspace(0.0, profile.processing_time_s, 200001)
    travel = np.trapezoid(profile.die_velocity_at_time(t), t)
    assert travel == pytest.approx(geometry.half_height_mm * (1 - np.exp(-geometry.final_strain)), rel=1e-3)
    assert travel == pytest.approx(geometry.stroke_mm, rel=2e-3)


def test_velocity_by_time_and_by_displacement_agree():
    profile = fixed_profile(CYLINDER)
    for t in (0.0, 50.0, 150.0, 230.0):
        strain = profile.rate_profile.strain_at_time(t)
        d = CYLINDER.half_height_mm * (1 - np.exp(-strain))
        assert profile.die_velocity_at_displacement(d) == pytest.approx(profile.die_velocity_at_time(t), rel=1e-9)
    with pytest.raises(InputError, match="displacement"):
        profile.die_velocity_at_displacement(-0.1)


def test_bone_profile_times_with_and_without_reset():
    fit = reference_logistic()
    with_reset = ResetProfile(fit, final_strain=1.6)
    without = LogisticProfile(fit.L, fit.k, fit.e0, 1.6)
    assert with_reset.processing_time_s == pytest.approx(520.0, rel=0.05)
    assert without.processing_time_s == pytest.approx(360.0, rel=0.05)
    # The reset brings the rate back to ≈ the initial rate before the shaft is reached at 0.8.
    assert with_reset.strain_rate(0.8) == pytest.approx(0.0013, rel=0.05)
    assert fixed_profile(BONE).processing_time_s == pytest.approx(520.0, rel=0.05)
