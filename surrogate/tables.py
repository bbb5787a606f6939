"""The episode's flow-stress surface as the surrogate reads it: σ_y(ε̄p, ε̄̇p) on a coarse uniform grid.

The FE reads the surface as a yield table over plastic strain and log10 plastic strain rate
(``FlowStressSurface.yield_table``, some 2000 × 1000 points). The surrogate needs the same function at a few
material points per interval, for up to thousands of episodes at once, so it keeps a coarser table per
episode (``PLASTIC_STRAIN_GRID`` × ``LOG10_RATE_GRID``, 801 × 81 points, 0.52 MB in float64): the strain
step 0.002 resolves the hardening rise to the peak (at strain 0.023 … 0.037) and is a ninth of the finest
roughness layer's correlation length (0.017); the rate step 0.0625 decades is finer than the base model's
curvature in rate. Lookups are bilinear with the edge values held,
as in the FE; ``torch_lookup``, ``numpy_lookup`` and ``casadi_lookup`` compute the same numbers.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from forgerl.material.material import MaterialParameters, flow_stress

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface

PLASTIC_STRAIN_GRID = np.linspace(0.0, 1.6, 801)
"""Equivalent plastic strain of the table's rows (the surfaces' strain range, SPEC §1)."""

LOG10_RATE_GRID = np.linspace(-5.0, 0.0, 81)
"""log10 of the plastic strain rate (1/s) of the table's columns: 1e-5 … 1 1/s, beyond every element rate
the controllers reach (the press limit caps the global rate near 0.06 1/s)."""

START_STRAIN = 0.002
"""Total strain below which the yield stress is held (the material model has σ(0) = 0; as the FE's table)."""


@functools.lru_cache(maxsize=4)
def _base_table(material: MaterialParameters, strain_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(total strain, base flow stress) at the table's nodes for λ_global = 1, shared by every surface."""
    plastic = PLASTIC_STRAIN_GRID[:, None]
    rate = 10.0 ** LOG10_RATE_GRID[None, :]
    stress = np.zeros((plastic.size, rate.size))
    for _ in range(3):
        total = np.clip(plastic + stress / material.youngs_modulus_mpa, START_STRAIN, strain_max)
        stress = flow_stress(total, rate, material)
    return total, stress


def yield_table(surface: FlowStressSurface) -> np.ndarray:
    """(801, 81) yield stress σ_y (MPa) of the surface over ``PLASTIC_STRAIN_GRID`` × ``LOG10_RATE_GRID``.

    The plastic strain is ε − σ/E as in the FE: three fixed-point passes of σ = S(ε̄p + σ/E, ε̄̇p) on the base
    model (σ/E < 1e-3, so they converge to round-off), cached, then λ_global and the rough layers at those
    total strains. The layers are read at the base model's σ/E, not the scaled one: the shift is below 4e-4
    strain against a finest correlation length of 0.017. Total strains beyond the surface's range hold its
    last value.
    """
    total, base = _base_table(surface.material, surface.strain_max)
    rate = np.broadcast_to(10.0 ** LOG10_RATE_GRID[None, :], total.shape)
    return np.ascontiguousarray(surface.global_scale * base * surface.roughness_at(total, rate))


TABLE_SIZE = PLASTIC_STRAIN_GRID.size * LOG10_RATE_GRID.size
"""Entries of one flattened table."""

_P0, _P1, _DP = float(PLASTIC_STRAIN_GRID[0]), float(PLASTIC_STRAIN_GRID[-1]), 1.6 / (PLASTIC_STRAIN_GRID.size - 1)
_R0, _R1, _DR = float(LOG10_RATE_GRID[0]), float(LOG10_RATE_GRID[-1]), 5.0 / (LOG10_RATE_GRID.size - 1)


def _positions(plastic_strain: Any, log10_rate: Any, clamp: Callable[[Any, float, float], Any]) -> tuple:
    """Fractional grid positions of clamped queries."""
    pe = (clamp(plastic_strain, _P0, _P1) - _P0) / _DP
    pr = (clamp(log10_rate, _R0, _R1) - _R0) / _DR
    return pe, pr, PLASTIC_STRAIN_GRID.size, LOG10_RATE_GRID.size


def _numpy_clamp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    # np.clip costs ~10× a minimum/maximum pair on the tiny arrays of one env.
    return np.minimum(np.maximum(x, lo), hi)


def _bilinear_lookup(
    flat: Any, offsets: Any, clamp: Callable[..., Any], to_index: Callable[[Any], Any]
) -> Callable[[Any, Any], Any]:
    """Bilinear σ_y of (S, B) queries on flattened tables; torch and NumPy index alike."""

    def lookup(plastic_strain: Any, log10_rate: Any) -> Any:
        pe, pr, n_p, n_r = _positions(plastic_strain, log10_rate, clamp)
        i0 = clamp(to_index(pe), 0, n_p - 2)
        j0 = clamp(to_index(pr), 0, n_r - 2)
        te, tr = pe - i0, pr - j0
        base = i0 * n_r + j0 + offsets
        return (
            (1 - te) * (1 - tr) * flat[base]
            + te * (1 - tr) * flat[base + n_r]
            + (1 - te) * tr * flat[base + 1]
            + te * tr * flat[base + n_r + 1]
        )

    return lookup


def torch_lookup(tables: torch.Tensor, rows: torch.Tensor) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """Bilinear σ_y (MPa) of (S, B) queries, sample b reading the flattened table ``tables[rows[b]]``.

    :param tables: (n_tables, TABLE_SIZE) flattened ``yield_table`` results.
    :param rows: (B,) int64, the table of each sample (column).
    """
    return _bilinear_lookup(tables.reshape(-1), rows * TABLE_SIZE, torch.clamp, lambda x: x.floor().long())


def numpy_lookup(tables: np.ndarray, rows: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The NumPy twin of ``torch_lookup`` (same arguments and layout)."""
    offsets = np.asarray(rows, dtype=np.int64) * TABLE_SIZE
    return _bilinear_lookup(tables.reshape(-1), offsets, _numpy_clamp, lambda x: x.astype(np.int64))


def casadi_lookup(table: np.ndarray, name: str = "yield_stress") -> Callable[[Any, Any], Any]:
    """A lookup of (S, 1) CasADi queries on one (801, 81) table, as a native linear interpolant.

    The queries are clamped to the grid first, so CasADi's linear extrapolation never applies and the values
    equal ``torch_lookup``'s.
    """
    import casadi

    grid = [PLASTIC_STRAIN_GRID.tolist(), LOG10_RATE_GRID.tolist()]
    interpolant = casadi.interpolant(name, "linear", grid, np.asarray(table, dtype=np.float64).ravel(order="F"))

    def lookup(plastic_strain: Any, log10_rate: Any) -> Any:
        e = casadi.fmin(casadi.fmax(plastic_strain, PLASTIC_STRAIN_GRID[0]), PLASTIC_STRAIN_GRID[-1])
        r = casadi.fmin(casadi.fmax(log10_rate, LOG10_RATE_GRID[0]), LOG10_RATE_GRID[-1])
        return casadi.vertcat(*[interpolant(casadi.vertcat(e[i], r[i])) for i in range(e.shape[0])])

    return lookup
