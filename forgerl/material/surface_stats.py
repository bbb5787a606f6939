"""Statistics of many synthetic surfaces: peak-stress distributions and the ΔP-correlation (SPEC §2)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from forgerl.material.surface import (
    DEFAULT_SETTINGS,
    TEST_RATES,
    FlowStressSurface,
    SurfaceSettings,
    base_surface,
    surface_seeds,
    synthetic_surface,
)

QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)


def test_rate_curves(surface: FlowStressSurface, rates: Sequence[float] = TEST_RATES) -> np.ndarray:
    """(n_strain, n_rates) flow curves (MPa) at the given rates, on the surface's strain grid."""
    return surface.flow_stress(surface.strain[:, None], np.asarray(rates)[None, :])


def pairwise_correlations(curves: np.ndarray) -> np.ndarray:
    """Pearson correlations between every pair of flow curves (columns), upper triangle as a vector."""
    matrix = np.corrcoef(curves.T)
    return matrix[np.triu_indices(matrix.shape[0], k=1)]


def delta_p_correlation(surface: FlowStressSurface, reference: np.ndarray) -> float:
    """Paper Eq. 18 for one surface: mean |P_ref − P_syn| over the pairs of test-rate curves.

    ``reference`` holds the reference pairwise correlations (see ``SurfaceStatistics``).
    """
    return float(np.mean(np.abs(reference - pairwise_correlations(test_rate_curves(surface)))))


@dataclass(frozen=True)
class SurfaceStatistics:
    """Peak stresses of many surfaces and their ΔP-correlation.

    The paper computes ΔP against experimental curves; none are available here, so the reference is the
    base model's curves at the four test rates. Pearson correlations do not change under scaling, so
    this is the same as base-model curves spread over the paper's experimental peak-stress ranges.

    :param seeds: surface seeds.
    :param global_scales: λ_global of each surface.
    :param peak_stress_mpa: (n, 4) peak stress at the test rates.
    :param delta_p: (n,) ΔP-correlation of each surface.
    :param base_peak_mpa: base-model peak stresses at the test rates (× 1.115, the median scale).
    """

    seeds: list[int]
    global_scales: np.ndarray
    peak_stress_mpa: np.ndarray
    delta_p: np.ndarray
    base_peak_mpa: np.ndarray

    def figures(self) -> dict[str, object]:
        quantiles = {
            f"{rate:g}": {f"q{int(q * 100):02d}": float(v) for q, v in zip(QUANTILES, np.quantile(col, QUANTILES))}
            for rate, col in zip(TEST_RATES, self.peak_stress_mpa.T)
        }
        spread = self.peak_stress_mpa.max(axis=0) - self.peak_stress_mpa.min(axis=0)
        return {
            "surfaces": len(self.seeds),
            "peak_stress_quantiles_mpa": quantiles,
            "peak_stress_spread_mpa": {f"{r:g}": float(s) for r, s in zip(TEST_RATES, spread)},
            "base_peak_stress_at_1_115_mpa": {f"{r:g}": float(v) for r, v in zip(TEST_RATES, self.base_peak_mpa)},
            "delta_p_correlation_mean": float(self.delta_p.mean()),
            "delta_p_correlation_std": float(self.delta_p.std()),
            "delta_p_reference": "base-model curves at the four test rates (no experimental curves here)",
        }


def surface_statistics(
    n: int, seed: int, *, settings: SurfaceSettings = DEFAULT_SETTINGS, progress: bool = True
) -> SurfaceStatistics:
    """Draw ``n`` surfaces from one run seed and collect their statistics."""
    seeds = surface_seeds(seed, n)
    base = base_surface(0.8, settings=settings)
    reference = pairwise_correlations(test_rate_curves(base))
    scales = np.empty(n)
    peaks = np.empty((n, len(TEST_RATES)))
    delta_p = np.empty(n)
    for i, s in enumerate(tqdm(seeds, desc="surfaces", unit="surface", disable=not progress)):
        surface = synthetic_surface(s, settings=settings)
        curves = test_rate_curves(surface)
        scales[i] = surface.global_scale
        peaks[i] = curves.max(axis=0)
        delta_p[i] = float(np.mean(np.abs(reference - pairwise_correlations(curves))))
    base_peaks = 1.115 * test_rate_curves(base).max(axis=0)
    return SurfaceStatistics(seeds, scales, peaks, delta_p, base_peaks)


def measured_correlation_length(fields: list[np.ndarray], wavenumber_scale: float = 1.0) -> float:
    """Estimate cl from random fields by the width of their mean power spectrum along axis 0.

    The filter exp(-k²/(cl²/2)) gives the power exp(-4k²/cl²): cl follows from the slope of ln P against k².
    """
    power = np.mean([np.abs(np.fft.fft(f, axis=0)) ** 2 for f in fields], axis=0).sum(axis=1)
    k = np.fft.fftfreq(fields[0].shape[0], d=1.0 / fields[0].shape[0]) * wavenumber_scale
    keep = (k >= 0) & (power > 1e-8 * power[0])
    slope = np.polyfit(k[keep] ** 2, np.log(power[keep]), 1)[0]
    return float(np.sqrt(-4.0 / slope))
