"""Fixed acceleration profiles (SPEC §3): the constant-peak-stress path, its logistic fit, the bone
profile with a reset, and their conversion to die velocity.

Conversion: with true strain ε and h = h0·exp(−ε), the engineering strain is 1 − exp(−ε) (the paper
prints 1 − 1/ε, a slip) and the die velocity is v = h0·dε_eng/dt = h·ε̇.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from scipy.integrate import cumulative_simpson
from scipy.optimize import curve_fit

from forgerl.errors import InputError
from forgerl.material.surface import FlowStressSurface, base_surface
from forgerl.process import INITIAL_STRAIN_RATE, Geometry


@dataclass(frozen=True)
class ConstantPeakStressPath:
    """Strain-rate path that holds the initial peak stress (SPEC §3, found on a surface).

    :param strain: true strains of the path.
    :param strain_rate: rate (1/s) at each strain: the initial rate up to the peak, then the rate at which
        the surface equals the peak stress.
    :param peak_stress_mpa: the held stress.
    :param peak_strain: strain of the initial curve's maximum.
    :param max_stress_error_mpa: largest |σ(path) − peak| along the path.
    """

    strain: np.ndarray
    strain_rate: np.ndarray
    peak_stress_mpa: float
    peak_strain: float
    max_stress_error_mpa: float

    def time_s(self) -> float:
        """Time (s) to run the whole path: ∫ dε/ε̇."""
        return float(np.trapezoid(1.0 / self.strain_rate, self.strain))


def constant_peak_stress_path(
    surface: FlowStressSurface,
    initial_rate: float = INITIAL_STRAIN_RATE,
    *,
    max_rate: float = 10.0,
    tolerance_mpa: float = 0.2,
) -> ConstantPeakStressPath:
    """Search the surface for the rate that keeps σ at the initial curve's peak, strain by strain.

    A bisection in log rate runs for all strains at once; σ rises with rate, so it brackets one root.
    """
    if not initial_rate > 0.0:
        raise InputError(f"initial strain rate {initial_rate} 1/s must be > 0")
    strain = surface.strain
    initial_curve = surface.flow_stress(strain, initial_rate)
    peak_index = int(np.argmax(initial_curve))
    peak = float(initial_curve[peak_index])
    lo = np.full(strain.size, math.log(initial_rate))
    hi = np.full(strain.size, math.log(max_rate))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        above = surface.flow_stress(strain, np.exp(mid)) > peak
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    rate = np.exp(0.5 * (lo + hi))
    rate[: peak_index + 1] = initial_rate
    error = np.abs(surface.flow_stress(strain, rate) - peak)[peak_index:]
    if error.max() > tolerance_mpa:
        worst = int(np.argmax(error)) + peak_index
        raise InputError(
            f"no rate up to {max_rate} 1/s holds {peak:.2f} MPa at strain {strain[worst]:.3f} "
            f"(off by {error.max():.2f} MPa, tolerance {tolerance_mpa} MPa)"
        )
    return ConstantPeakStressPath(strain, rate, peak, float(strain[peak_index]), float(error.max()))


class StrainRateProfile(ABC):
    """A strain-rate schedule ε̇(ε) (1/s) over true strain, with its time t(ε) (s)."""

    final_strain: float

    @abstractmethod
    def strain_rate(self, strain: np.ndarray | float) -> np.ndarray:
        """ε̇ (1/s) at true strain ε."""

    def time_at_strain(self, strain: np.ndarray | float) -> np.ndarray:
        """t(ε) = ∫0^ε dε'/ε̇(ε') (s), by Simpson's rule on a fine grid."""
        grid, time = self._time_table
        return np.interp(strain, grid, time)

    def strain_at_time(self, time_s: np.ndarray | float) -> np.ndarray:
        """Inverse of time_at_strain (t is strictly increasing); held at the final strain afterwards."""
        grid, time = self._time_table
        return np.interp(time_s, time, grid)

    @cached_property
    def _time_table(self) -> tuple[np.ndarray, np.ndarray]:
        grid = np.linspace(0.0, self.final_strain, 16001)
        return grid, cumulative_simpson(1.0 / self.strain_rate(grid), x=grid, initial=0.0)

    @property
    def processing_time_s(self) -> float:
        return float(self.time_at_strain(self.final_strain))


@dataclass(frozen=True)
class LogisticProfile(StrainRateProfile):
    """ε̇(ε) = L / (1 + exp(−k(ε − ε0))), paper Eq. 11, with the closed-form time of Eq. 12.

    :param L: the largest strain rate (1/s).
    :param k: steepness (1/strain).
    :param e0: strain of the midpoint.
    :param final_strain: strain at the end of the profile.
    """

    L: float
    k: float
    e0: float
    final_strain: float = 0.8

    def strain_rate(self, strain: np.ndarray | float) -> np.ndarray:
        return self.L / (1.0 + np.exp(-self.k * (np.asarray(strain, dtype=float) - self.e0)))

    def time_at_strain(self, strain: np.ndarray | float) -> np.ndarray:
        """Eq. 12: t(ε) = (ε − exp(k(ε0 − ε))/k)/L + c with t(0) = 0."""
        e = np.asarray(strain, dtype=float)
        return (e - (np.exp(self.k * (self.e0 - e)) - math.exp(self.k * self.e0)) / self.k) / self.L


@dataclass(frozen=True)
class ResetProfile(StrainRateProfile):
    """The bone profile (paper Eq. 13–14): the logistic, then the same logistic restarted at the switch
    strain, blended by a sigmoid so the rate falls back to ≈ the initial rate before the shaft is reached.

    :param logistic: the cylinder's logistic profile.
    :param switch_strain: ε_s, where the second logistic starts (0.8).
    :param sigmoid_steepness: k_σ (1/strain; 50), a press-capability setting.
    :param sigmoid_midpoint: ε_σ (0.7).
    :param final_strain: strain at the end of the stroke.
    """

    logistic: LogisticProfile
    switch_strain: float = 0.8
    sigmoid_steepness: float = 50.0
    sigmoid_midpoint: float = 0.7
    final_strain: float = 1.6

    def strain_rate(self, strain: np.ndarray | float) -> np.ndarray:
        e = np.asarray(strain, dtype=float)
        blend = 1.0 / (1.0 + np.exp(-self.sigmoid_steepness * (e - self.sigmoid_midpoint)))
        first = self.logistic.strain_rate(e)
        second = self.logistic.strain_rate(e - self.switch_strain)
        return (1.0 - blend) * first + blend * second


def logistic_fit(strain: np.ndarray, strain_rate: np.ndarray, final_strain: float) -> LogisticProfile:
    """Least-squares fit of Eq. 11 to a strain-rate path (on the rate, as the paper's regression)."""
    def model(e: np.ndarray, L: float, k: float, e0: float) -> np.ndarray:
        return L / (1.0 + np.exp(-k * (e - e0)))

    start = (float(strain_rate.max()), 5.0, float(np.median(strain)) / 2.0)
    (L, k, e0), _ = curve_fit(model, strain, strain_rate, p0=start, maxfev=20000)
    return LogisticProfile(float(L), float(k), float(e0), final_strain)


@lru_cache(maxsize=1)
def reference_logistic() -> LogisticProfile:
    """Logistic fit of the constant-peak-stress path on the base surface (λ does not change the path)."""
    path = constant_peak_stress_path(base_surface(0.8))
    return logistic_fit(path.strain, path.strain_rate, 0.8)


@dataclass(frozen=True)
class FixedProfile:
    """A strain-rate profile turned into die velocity for one geometry (a press schedule).

    :param rate_profile: ε̇(ε) over the global true strain.
    :param geometry: supplies h0 (half-height, mm).
    """

    rate_profile: StrainRateProfile
    geometry: Geometry

    def die_velocity_at_strain(self, strain: np.ndarray | float) -> np.ndarray:
        """v = h0·exp(−ε)·ε̇(ε) (mm/s)."""
        e = np.asarray(strain, dtype=float)
        return self.geometry.half_height_mm * np.exp(-e) * self.rate_profile.strain_rate(e)

    def die_velocity_at_time(self, time_s: np.ndarray | float) -> np.ndarray:
        """Die velocity (mm/s) of the schedule at process time t (s)."""
        return self.die_velocity_at_strain(self.rate_profile.strain_at_time(time_s))

    def die_velocity_at_displacement(self, displacement_mm: np.ndarray | float) -> np.ndarray:
        """Die velocity (mm/s) of the schedule at die displacement d (mm)."""
        d = np.asarray(displacement_mm, dtype=float)
        h0 = self.geometry.half_height_mm
        if np.any(d < 0.0) or np.any(d >= h0):
            raise InputError(f"displacement {d} mm is not allowed; it must lie in [0, {h0})")
        return self.die_velocity_at_strain(-np.log1p(-d / h0))

    @property
    def processing_time_s(self) -> float:
        return self.rate_profile.processing_time_s


def fixed_profile(geometry: Geometry) -> FixedProfile:
    """The geometry's fixed profile (``Geometry.fixed_profile``): the logistic (cylinder) or the logistic with
    a reset (bone)."""
    logistic = reference_logistic()
    if geometry.fixed_profile == "logistic":
        rate_profile: StrainRateProfile = LogisticProfile(logistic.L, logistic.k, logistic.e0, geometry.final_strain)
    elif geometry.fixed_profile == "logistic-reset":
        rate_profile = ResetProfile(logistic, final_strain=geometry.final_strain)
    else:
        raise InputError(f"unknown fixed profile {geometry.fixed_profile!r} of geometry {geometry.name!r}; "
                         "allowed: logistic, logistic-reset")
    return FixedProfile(rate_profile, geometry)
