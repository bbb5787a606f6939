"""Tabulated yield stress σ_y(ε̄p, ε̄̇p), the form the FE solver reads (like LS-Dyna's tabulated J-C)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class YieldTable:
    """Yield stress on uniform grids of plastic strain and log10 plastic strain rate.

    Lookups outside the grids hold the edge values (no extrapolation).

    :param plastic_strain: (n_p,) equivalent plastic strain, uniform, starting at 0.
    :param log10_rate: (n_r,) log10 of the plastic strain rate (1/s), uniform; n_r = 1 is rate-independent.
    :param stress_mpa: (n_p, n_r) yield stress (MPa), C-contiguous float64.
    """

    plastic_strain: np.ndarray
    log10_rate: np.ndarray
    stress_mpa: np.ndarray
