"""Synthetic stochastic flow-stress surfaces, one per episode (paper Eq. 16–17, SPEC §2).

``S_syn(ε, ε̇) = λ_global · S_mm(ε, ε̇) · L1 · L2 · L3`` with three Gaussian rough layers
``L_i = 1 + a_i · r_i`` (``a_i`` the layer's amplitude drawn up to its scale range, ``r_i`` a correlated
random field normalised to max |r_i| = 1), so each layer stays inside ``1 ± a_max,i``.

How the correlation length ``cl`` is read: the paper says "a larger cl corresponds to smaller spatial
variations" and calls cl "the filter frequency width", and layer 3 (cl = 30) holds the small-scale
roughness while layer 1 (cl = 1) decouples the softening level from the peak. That only holds when the
Gaussian ``G = exp(-(x² + y²)/(cl²/2))`` is the filter in the FFT (frequency) domain, with x and y the
wavenumbers in cycles per surface extent (0.8 strain; the 0.0013 … 0.05 1/s rate range). Filtered white
noise then has the power spectrum ``exp(-4 k²/cl²)`` and the spatial correlation function
``exp(-(π·cl·s/2)²)`` in units ``s`` of the extent: 1/e at ``2/(π·cl)`` of the extent (0.51, 0.085, 0.017
strain for cl = 1, 6, 30). Layer 1 is blended in by a sigmoid in strain that is ≈ 0 up to the peak strain.

Outside the tabulated rate range (the FE may visit any rate) the roughness factor is held at its edge value
and the base model carries the rate dependence, so the surface stays continuous and rate-sensitive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from forgerl.errors import InputError
from forgerl.material.material import MaterialParameters, flow_stress, load_parameters
from forgerl.material.yield_table import YieldTable

TEST_SCALES = (0.95, 1.0325, 1.115, 1.1975, 1.28)
"""λ_global of the paper's five test surfaces."""

SCALE_LIMITS = (0.785, 1.445)
"""Allowed fixed λ_global: the widest range the paper studies (out-of-range tests)."""

TEST_RATES = (0.0013, 0.005, 0.01, 0.05)
"""Strain rates (1/s) of the paper's compression tests."""

EXPERIMENTAL_PEAK_SPREAD_MPA = (6.9, 12.3, 20.5, 39.2)
"""Range of measured peak stresses at TEST_RATES (paper, SPEC §1)."""


@dataclass(frozen=True)
class SurfaceSettings:
    """Ranges the per-episode surface parameters are drawn from.

    :param global_scale_range: λ_global, uniform (training range of the paper).
    :param correlation_lengths: cl of layers 1, 2, 3 (frequency-domain filter width, module docstring).
    :param correlation_jitter: relative jitter of each cl, drawn uniformly in cl·(1 ± jitter).
    :param amplitude_max: largest |L_i − 1| of each layer (scale ranges 0.90…1.10, 0.96…1.04, 0.99…1.01).
    :param sigmoid_centre_range: strain of the midpoint of layer 1's blend-in sigmoid.
    :param sigmoid_steepness_range: steepness (1/strain) of that sigmoid.
    :param rate_range: tabulated strain-rate range (1/s), log-spaced.
    :param n_rates: number of tabulated rates.
    :param reference_strain: strain extent the correlation lengths refer to.
    :param n_reference_strain: strain points over the reference extent (spacing kept for longer surfaces).
    """

    global_scale_range: tuple[float, float] = (0.95, 1.28)
    correlation_lengths: tuple[float, float, float] = (1.0, 6.0, 30.0)
    correlation_jitter: float = 0.2
    amplitude_max: tuple[float, float, float] = (0.10, 0.04, 0.01)
    sigmoid_centre_range: tuple[float, float] = (0.15, 0.30)
    sigmoid_steepness_range: tuple[float, float] = (20.0, 40.0)
    rate_range: tuple[float, float] = (0.0013, 0.05)
    n_rates: int = 237
    reference_strain: float = 0.8
    n_reference_strain: int = 1000

    def strain_grid(self, strain_max: float) -> np.ndarray:
        """Evenly spaced true strains 0 … strain_max at the reference spacing."""
        if not 0.0 < strain_max <= 2.0:
            raise InputError(f"strain_max={strain_max} is not allowed; it must lie in (0, 2]")
        step = self.reference_strain / (self.n_reference_strain - 1)
        return np.linspace(0.0, strain_max, int(round(strain_max / step)) + 1)

    def rate_grid(self) -> np.ndarray:
        """Log-spaced strain rates (1/s) of the table."""
        return np.geomspace(self.rate_range[0], self.rate_range[1], self.n_rates)


DEFAULT_SETTINGS = SurfaceSettings()


@dataclass(frozen=True)
class FlowStressSurface:
    """One episode's flow stress σ(ε, ε̇) in MPa over true strain and strain rate.

    :param strain: (n_e,) true strain grid.
    :param strain_rate: (n_r,) log-spaced strain-rate grid (1/s).
    :param roughness: (n_e, n_r) product of the rough layers L1·L2·L3 (1 for the base surface).
    :param global_scale: λ_global.
    :param seed: the integer seed that generated the surface (None for the base surface).
    :param parameters: every drawn parameter by name (λ_global, cl_i, a_i, sigmoid centre and steepness).
    :param material: the base model's parameters.
    :param layers: the three layers L1, L2, L3 (n_e, n_r), kept for plots and checks.
    """

    strain: np.ndarray
    strain_rate: np.ndarray
    roughness: np.ndarray
    global_scale: float
    seed: int | None
    parameters: dict[str, float]
    material: MaterialParameters
    layers: tuple[np.ndarray, ...] = field(default=(), repr=False)

    @property
    def stress_mpa(self) -> np.ndarray:
        """(n_e, n_r) tabulated flow stress (MPa)."""
        return self.global_scale * _base_stress(self.strain, self.strain_rate, self.material) * self.roughness

    @property
    def strain_max(self) -> float:
        return float(self.strain[-1])

    def flow_stress(self, strain: np.ndarray | float, strain_rate: np.ndarray | float) -> np.ndarray:
        """σ (MPa) at true strain ε ≥ 0 and strain rate ε̇ > 0 (1/s), broadcasting like numpy.

        The roughness factor is interpolated bilinearly in (ε, log ε̇) and held at the grid edges; the base
        model is evaluated exactly, so the surface is rate-sensitive beyond the table too.
        """
        # Not broadcast first: for a table (a column of strains, a row of rates) the per-axis terms are then
        # computed once per strain and once per rate.
        e, rate = np.asarray(strain, dtype=float), np.asarray(strain_rate, dtype=float)
        base = flow_stress(e, rate, self.material)
        return self.global_scale * base * self.roughness_at(e, rate)

    def roughness_at(self, e: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """The rough layers' product L1·L2·L3 at true strains ``e`` and rates ``rate`` (1/s), broadcast
        against each other."""
        e_pos = _grid_position(e, self.strain[0], self.strain[1] - self.strain[0], self.strain.size)
        log_rate = np.log(self.strain_rate)
        r_pos = _grid_position(np.log(rate), log_rate[0], log_rate[1] - log_rate[0], log_rate.size)
        i0 = np.minimum(e_pos.astype(int), self.strain.size - 2)
        j0 = np.minimum(r_pos.astype(int), log_rate.size - 2)
        te = e_pos - i0
        tr = r_pos - j0
        g = self.roughness
        return (
            (1 - te) * (1 - tr) * g[i0, j0]
            + te * (1 - tr) * g[i0 + 1, j0]
            + (1 - te) * tr * g[i0, j0 + 1]
            + te * tr * g[i0 + 1, j0 + 1]
        )

    def peak_stress(self, strain_rate: float) -> float:
        """Largest flow stress (MPa) along the curve at this strain rate (1/s)."""
        return float(self.flow_stress(self.strain, strain_rate).max())

    def yield_table(
        self,
        youngs_modulus_mpa: float,
        *,
        start_strain: float = 0.002,
        rate_limits: tuple[float, float] = (1e-6, 10.0),
    ) -> YieldTable:
        """The surface as σ_y(ε̄p, ε̄̇p) for the FE solver.

        Plastic strain is ε − σ/E. The model has σ(0) = 0, so the table starts at ``start_strain`` (initial
        yield = σ(start_strain), about 0.6 of the peak) and holds that value for smaller plastic strains.
        The rate axis keeps the table's log spacing and spans ``rate_limits`` (1/s).
        """
        if youngs_modulus_mpa <= 0.0:
            raise InputError(f"Young's modulus {youngs_modulus_mpa} MPa must be > 0")
        lo, hi = rate_limits
        if not 0.0 < lo < hi:
            raise InputError(f"rate_limits={rate_limits} must satisfy 0 < low < high")
        step = math.log10(self.strain_rate[1] / self.strain_rate[0])
        n_rates = int(math.ceil(math.log10(hi / lo) / step)) + 1
        log10_rate = math.log10(lo) + step * np.arange(n_rates)
        strain = np.concatenate(([start_strain], self.strain[self.strain > start_strain]))
        stress = self.flow_stress(strain[:, None], 10.0 ** log10_rate[None, :])
        plastic = strain[:, None] - stress / youngs_modulus_mpa
        plastic_grid = np.linspace(0.0, float(plastic[-1].min()), self.strain.size)
        table = np.empty((plastic_grid.size, n_rates))
        for j in range(n_rates):
            if np.any(np.diff(plastic[:, j]) <= 0.0):
                raise InputError(
                    f"E = {youngs_modulus_mpa} MPa is too small: plastic strain is not monotone along the "
                    f"flow curve at {10.0 ** log10_rate[j]:.3g} 1/s"
                )
            table[:, j] = np.interp(plastic_grid, plastic[:, j], stress[:, j])
        return YieldTable(plastic_grid, log10_rate, np.ascontiguousarray(table))


def _grid_position(x: np.ndarray, start: float, step: float, n: int) -> np.ndarray:
    return np.clip((x - start) / step, 0.0, n - 1.0)


@lru_cache(maxsize=8)
def _cached_base(
    strain_max: float, n_e: int, n_r: int, rate_lo: float, rate_hi: float, material: MaterialParameters
) -> np.ndarray:
    strain = np.linspace(0.0, strain_max, n_e)
    rate = np.geomspace(rate_lo, rate_hi, n_r)
    base = flow_stress(strain[:, None], rate[None, :], material)
    base.setflags(write=False)
    return base


def _base_stress(strain: np.ndarray, strain_rate: np.ndarray, material: MaterialParameters) -> np.ndarray:
    return _cached_base(
        float(strain[-1]), strain.size, strain_rate.size, float(strain_rate[0]), float(strain_rate[-1]), material
    )


def check_scale(scale: float) -> float:
    """Validate a fixed λ_global against SCALE_LIMITS."""
    lo, hi = SCALE_LIMITS
    if not (math.isfinite(scale) and lo <= scale <= hi):
        raise InputError(f"scale factor {scale} is out of range; allowed: {lo} … {hi}")
    return float(scale)


def base_surface(
    strain_max: float = 0.8,
    scale: float = 1.0,
    *,
    settings: SurfaceSettings = DEFAULT_SETTINGS,
    material: MaterialParameters | None = None,
) -> FlowStressSurface:
    """The material model S_mm (no roughness) times ``scale``."""
    strain = settings.strain_grid(strain_max)
    rate = settings.rate_grid()
    return FlowStressSurface(
        strain=strain,
        strain_rate=rate,
        roughness=np.ones((strain.size, rate.size)),
        global_scale=check_scale(scale) if scale != 1.0 else 1.0,
        seed=None,
        parameters={"global_scale": scale},
        material=material or load_parameters(),
    )


def correlated_field(
    rng: np.random.Generator, shape: tuple[int, int], wavenumber_scale: tuple[float, float], cl: float
) -> np.ndarray:
    """White noise filtered in the FFT domain by exp(-(kx² + ky²)/(cl²/2)), normalised to max |r| = 1.

    ``wavenumber_scale`` converts FFT indices to cycles per reference extent along each axis.
    """
    noise = rng.standard_normal(shape)
    kx = np.fft.fftfreq(shape[0], d=1.0 / shape[0]) * wavenumber_scale[0]
    ky = np.fft.rfftfreq(shape[1], d=1.0 / shape[1]) * wavenumber_scale[1]
    gain = np.exp(-(kx[:, None] ** 2 + ky[None, :] ** 2) / (cl**2 / 2.0))
    filtered = np.fft.irfft2(np.fft.rfft2(noise) * gain, s=shape)
    return filtered / np.abs(filtered).max()


def layer_one_blend(strain: np.ndarray, centre: float, steepness: float) -> np.ndarray:
    """Sigmoid in strain that keeps layer 1 at ≈ 1 up to the peak strain."""
    return 1.0 / (1.0 + np.exp(-steepness * (strain - centre)))


def synthetic_surface(
    seed: int,
    *,
    scale: float | None = None,
    strain_max: float = 0.8,
    settings: SurfaceSettings = DEFAULT_SETTINGS,
    material: MaterialParameters | None = None,
) -> FlowStressSurface:
    """The synthetic surface of one integer seed, bit-identical across runs.

    λ_global is drawn first and always, so a fixed ``scale`` changes nothing else about the surface: the
    same seed at two scales has the same roughness.
    """
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed {seed!r} is not allowed; seeds are integers >= 0")
    rng = np.random.default_rng(int(seed))
    drawn_scale = float(rng.uniform(*settings.global_scale_range))
    global_scale = drawn_scale if scale is None else check_scale(scale)
    jitter = settings.correlation_jitter
    cls = [float(cl * rng.uniform(1 - jitter, 1 + jitter)) for cl in settings.correlation_lengths]
    amplitudes = [float(rng.uniform(0.0, a)) for a in settings.amplitude_max]
    centre = float(rng.uniform(*settings.sigmoid_centre_range))
    steepness = float(rng.uniform(*settings.sigmoid_steepness_range))

    strain = settings.strain_grid(strain_max)
    rate = settings.rate_grid()
    shape = (strain.size, rate.size)
    wavenumber_scale = (settings.reference_strain / strain_max, 1.0)
    fields_ = [correlated_field(rng, shape, wavenumber_scale, cl) for cl in cls]
    blend = layer_one_blend(strain, centre, steepness)[:, None]
    layers = (
        1.0 + amplitudes[0] * blend * fields_[0],
        1.0 + amplitudes[1] * fields_[1],
        1.0 + amplitudes[2] * fields_[2],
    )
    parameters = {
        "global_scale": global_scale,
        "drawn_global_scale": drawn_scale,
        **{f"cl_{i + 1}": cl for i, cl in enumerate(cls)},
        **{f"amplitude_{i + 1}": a for i, a in enumerate(amplitudes)},
        "sigmoid_centre": centre,
        "sigmoid_steepness": steepness,
    }
    return FlowStressSurface(
        strain=strain,
        strain_rate=rate,
        roughness=layers[0] * layers[1] * layers[2],
        global_scale=global_scale,
        seed=int(seed),
        parameters=parameters,
        material=material or load_parameters(),
        layers=layers,
    )


def surface_seeds(seed: int, n: int) -> list[int]:
    """``n`` independent surface seeds derived from one run seed (numpy SeedSequence)."""
    if n <= 0:
        raise InputError(f"number of surfaces {n} must be > 0")
    return [int(s) for s in np.random.SeedSequence(int(seed)).generate_state(n, dtype=np.uint32)]
