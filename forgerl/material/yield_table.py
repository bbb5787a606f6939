"""Tabulated yield stress σ_y(ε̄p, ε̄̇p), the form the FE solver reads (like LS-Dyna's tabulated J-C)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from forgerl.errors import InputError


@njit(cache=True, inline="always")
def _grid_coordinate(position: float, n: int) -> tuple[float, float]:
    """Position in grid steps clamped to 0 … n − 1, and 1.0 inside the grid or 0.0 where it was clamped."""
    if position <= 0.0:
        return 0.0, 0.0
    if position >= n - 1:
        return float(n - 1), 0.0
    return position, 1.0


@njit(cache=True, inline="always")
def yield_stress(plastic_strain: float, log10_rate: float, flow: tuple) -> tuple[float, float, float]:
    """Bilinear σ_y (MPa) and its derivatives ∂σ/∂ε̄p, ∂σ/∂log10(ε̄̇p); edge values held outside the grids.

    :param flow: the yield table as ``YieldTable.kernel_args()``: (ε̄p origin, ε̄p step, log10-rate origin,
        log10-rate step, stress (n_p, n_r) in MPa).
    """
    e0, de, r0, dr, table = flow
    n_e, n_r = table.shape
    # Reciprocals, which the return map's Newton loop computes once: a division there is on its critical path.
    inv_de, inv_dr = 1.0 / de, 1.0 / dr
    u, inside_e = _grid_coordinate((plastic_strain - e0) * inv_de, n_e)
    w, inside_r = _grid_coordinate((log10_rate - r0) * inv_dr, n_r)
    i = min(int(u), max(n_e - 2, 0))
    j = min(int(w), max(n_r - 2, 0))
    i1 = min(i + 1, n_e - 1)
    j1 = min(j + 1, n_r - 1)
    fu = u - i
    fw = w - j
    s00, s10, s01, s11 = table[i, j], table[i1, j], table[i, j1], table[i1, j1]
    low = (1.0 - fu) * s00 + fu * s10
    high = (1.0 - fu) * s01 + fu * s11
    sigma = (1.0 - fw) * low + fw * high
    d_strain = inside_e * ((1.0 - fw) * (s10 - s00) + fw * (s11 - s01)) * inv_de
    d_lograte = inside_r * (high - low) * inv_dr
    return sigma, d_strain, d_lograte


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

    def __post_init__(self) -> None:
        if self.stress_mpa.shape != (self.plastic_strain.size, self.log10_rate.size):
            raise ValueError(
                f"stress_mpa shape {self.stress_mpa.shape} does not match the grids "
                f"({self.plastic_strain.size}, {self.log10_rate.size})"
            )

    def kernel_args(self) -> tuple[float, float, float, float, np.ndarray]:
        """(strain origin, strain step, log10-rate origin, log10-rate step, stress) for the Numba kernels.

        A single-point grid gets step 1 (any lookup lands on its only node).
        """

        def step(grid: np.ndarray) -> float:
            return float(grid[1] - grid[0]) if grid.size > 1 else 1.0

        return (
            float(self.plastic_strain[0]),
            step(self.plastic_strain),
            float(self.log10_rate[0]),
            step(self.log10_rate),
            np.ascontiguousarray(self.stress_mpa, dtype=np.float64),
        )

    def __call__(self, plastic_strain: float, rate_per_s: float) -> float:
        """Bilinear yield stress (MPa) at ε̄p and ε̄̇p (1/s), edge values held outside the grids."""
        log_rate = math.log10(max(rate_per_s, 1e-300))
        return float(yield_stress(plastic_strain, log_rate, self.kernel_args())[0])


FLOW_CURVE_MIN_POINTS = 401
"""Fewest points of the uniform plastic-strain grid a flow curve is put on."""

FLOW_CURVE_MAX_POINTS = 200_001
"""Most points of that grid (1.6 MB of float64): the kernels' lookup is O(1) whatever the size."""


def flow_curve_grid(plastic_strain: np.ndarray) -> np.ndarray:
    """The uniform grid (0 … last strain) a flow curve is put on: the kernels need a uniform grid, so its step
    is the input's smallest strain step (the first point counted from 0 when it is above 0), which keeps the
    steep initial rise the input resolves, with at least ``FLOW_CURVE_MIN_POINTS`` and at most
    ``FLOW_CURVE_MAX_POINTS`` points. Input points on a multiple of the step (a uniformly spaced curve, or
    any curve on a decimal grid) are grid points, so the table reproduces them exactly."""
    steps = np.diff(plastic_strain)
    smallest = float(steps.min()) if plastic_strain[0] <= 0.0 else min(float(steps.min()), float(plastic_strain[0]))
    last = float(plastic_strain[-1])
    points = math.ceil(last / smallest - 1e-9) + 1
    return np.linspace(0.0, last, min(max(points, FLOW_CURVE_MIN_POINTS), FLOW_CURVE_MAX_POINTS))


def rate_independent_table(
    plastic_strain: np.ndarray, stress_mpa: np.ndarray, lines: Sequence[int] | None = None
) -> YieldTable:
    """A rate-independent YieldTable from a flow curve (plastic strain, stress in MPa).

    The curve is resampled linearly on the uniform grid of ``flow_curve_grid`` (from 0 to its last strain, as
    fine as the input's smallest step); before its first point the first stress is held. Raises InputError
    naming the first non-increasing strain or non-positive stress by its file line (``lines``, one per point,
    when the curve was read from a file) or its point number.
    """

    def where(k: int) -> str:
        return f"line {lines[k]}" if lines is not None else f"point {k + 1}"

    strain = np.asarray(plastic_strain, dtype=np.float64)
    stress = np.asarray(stress_mpa, dtype=np.float64)
    if strain.ndim != 1 or strain.shape != stress.shape or strain.size < 2:
        raise InputError(f"a flow curve needs two equal-length columns of ≥ 2 points, got {strain.size}")
    if not (np.all(np.isfinite(strain)) and np.all(np.isfinite(stress))):
        raise InputError("a flow curve holds a non-finite value")
    bad = np.flatnonzero(np.diff(strain) <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1
        value, before = float(strain[k]), float(strain[k - 1])
        raise InputError(f"flow-curve plastic strain must increase: {where(k)} has {value!r} after {before!r}")
    if strain[0] < 0.0:
        raise InputError(f"flow-curve plastic strain must be ≥ 0: {where(0)} has {float(strain[0])!r}")
    nonpositive = np.flatnonzero(stress <= 0.0)
    if nonpositive.size:
        k = int(nonpositive[0])
        raise InputError(f"flow-curve stress must be > 0 MPa: {where(k)} has {float(stress[k])!r}")
    grid = flow_curve_grid(strain)
    return YieldTable(
        plastic_strain=grid,
        log10_rate=np.zeros(1),
        stress_mpa=np.ascontiguousarray(np.interp(grid, strain, stress)[:, None]),
    )


def load_flow_curve_csv(path: str | Path) -> YieldTable:
    """Read a CSV of (plastic strain, stress MPa) rows, an optional text header, into a rate-independent table."""
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise InputError(f"cannot read flow curve {str(path)!r}: {error.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"flow curve {str(path)!r} is not a text file") from None
    values: list[tuple[float, float]] = []
    lines: list[int] = []  # the file line of each data row, so every message counts lines the same way
    header_allowed = True
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        cells = [c.strip() for c in line.replace(";", ",").split(",")]
        try:
            values.append((float(cells[0]), float(cells[1])))
            lines.append(number)
        except (ValueError, IndexError):
            if header_allowed:
                header_allowed = False
                continue  # header row
            raise InputError(f"flow curve {str(path)!r} line {number}: {line!r} is not two numbers") from None
        header_allowed = False
    if not values:
        raise InputError(f"flow curve {str(path)!r} holds no data rows")
    strain, stress = np.array(values).T
    return rate_independent_table(strain, stress, lines)
