"""Phenomenological flow-stress model of TNM-B1 at 1150 °C (paper Table 2, SPEC §1).

The default parameter set (``forgerl/material/data/tnm_b1_pm_params.json``) is calibrated to the paper's figures; it is
not the authors' set, which the paper does not give.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np

from forgerl.errors import InputError

DEFAULT_PARAMETER_FILE = "tnm_b1_pm_params.json"


@dataclass(frozen=True)
class MaterialParameters:
    """Constants of the phenomenological model (rates in 1/s, stresses in MPa).

    :param Q: activation energy in Z (J/mol).
    :param R: gas constant (J/(mol K)).
    :param T: temperature (K).
    :param f1: peak-stress law prefactor, sinh(f3·σ_p) = f1·Z^f2.
    :param f2: peak-stress law exponent.
    :param f3: peak-stress sinh multiplier (1/MPa).
    :param h1: steady-state law prefactor, sinh(h3·σ_ss) = h1·Z^h2.
    :param h2: steady-state law exponent.
    :param h3: steady-state sinh multiplier (1/MPa).
    :param a1: peak-strain prefactor, ε_p = a1·Z^a3.
    :param a3: peak-strain exponent.
    :param alpha: critical strain over peak strain.
    :param C: hardening-curve exponent (Eq. 2).
    :param e2: steady-state-strain prefactor, ε_ss = e2·Z^e4.
    :param e4: steady-state-strain exponent.
    :param k: Avrami constant (negative).
    :param q: Avrami exponent.
    :param youngs_modulus_mpa: E (MPa), an extrapolated γ-TiAl value.
    :param poisson_ratio: ν.
    """

    Q: float
    R: float
    T: float
    f1: float
    f2: float
    f3: float
    h1: float
    h2: float
    h3: float
    a1: float
    a3: float
    alpha: float
    C: float
    e2: float
    e4: float
    k: float
    q: float
    youngs_modulus_mpa: float
    poisson_ratio: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise InputError(f"material parameter {f.name}={value} is not a finite number")
        positive = ("Q", "R", "T", "f1", "f3", "h1", "h3", "a1", "e2", "q", "youngs_modulus_mpa")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise InputError(f"material parameter {name}={getattr(self, name)} must be > 0")
        if self.k >= 0.0:
            raise InputError(f"material parameter k={self.k} must be < 0 (X = 1 - exp(k·...))")
        if not 0.0 < self.alpha < 1.0:
            raise InputError(f"material parameter alpha={self.alpha} must lie in (0, 1)")
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise InputError(f"poisson_ratio={self.poisson_ratio} must lie in [0, 0.5)")

    def zener_hollomon(self, strain_rate: np.ndarray) -> np.ndarray:
        """Z = ε̇·exp(Q/(R·T)) (1/s)."""
        return strain_rate * math.exp(self.Q / (self.R * self.T))


def load_parameters(path: str | Path | None = None) -> MaterialParameters:
    """Read a parameter file in the format of ``forgerl/material/data/tnm_b1_pm_params.json`` (default: that file)."""
    if path is None:
        text = resources.files("forgerl.material").joinpath("data", DEFAULT_PARAMETER_FILE).read_text()
        source = DEFAULT_PARAMETER_FILE
    else:
        try:
            text = Path(path).read_text()
        except OSError as error:
            raise InputError(f"cannot read parameter file {str(path)!r}: {error.strerror}") from None
        source = str(path)
    try:
        data = json.loads(text)
        params = {name: float(entry["value"]) for name, entry in data["params"].items()}
        constants = {name: float(entry["value"]) for name, entry in data["constants"].items()}
        elastic = data["elastic_suggestion"]
        values = {
            **{name: params[name] for name in ("Q", "f1", "f2", "f3", "h1", "h2", "h3", "a1", "a3")},
            **{name: params[name] for name in ("alpha", "C", "e2", "e4", "k", "q")},
            "R": constants["R"],
            "T": constants["T"],
            "youngs_modulus_mpa": float(elastic["E_GPa"]) * 1000.0,
            "poisson_ratio": float(elastic["nu"]),
        }
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise InputError(
            f"malformed parameter file {source!r}: {type(error).__name__}: {error}; expected the layout of "
            f"{DEFAULT_PARAMETER_FILE} (params.*.value, constants.R/T, elastic_suggestion.E_GPa/nu)"
        ) from None
    return MaterialParameters(**values)


def _check_domain(strain: np.ndarray, strain_rate: np.ndarray) -> None:
    if np.any(~np.isfinite(strain)) or np.any(strain < 0.0):
        bad = strain[~(np.isfinite(strain) & (strain >= 0.0))].flat[0]
        raise InputError(f"strain {bad} is not allowed; strains must be finite and >= 0")
    if np.any(~np.isfinite(strain_rate)) or np.any(strain_rate <= 0.0):
        bad = strain_rate[~(np.isfinite(strain_rate) & (strain_rate > 0.0))].flat[0]
        raise InputError(f"strain rate {bad} 1/s is not allowed; strain rates must be finite and > 0")


def characteristic_values(
    strain_rate: np.ndarray, p: MaterialParameters
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """σ_p, σ_ss (MPa) and ε_p, ε_cr, ε_ss at the given strain rates (1/s)."""
    z = p.zener_hollomon(np.asarray(strain_rate, dtype=float))
    peak_stress = np.arcsinh(p.f1 * z**p.f2) / p.f3
    steady_stress = np.arcsinh(p.h1 * z**p.h2) / p.h3
    peak_strain = p.a1 * z**p.a3
    return peak_stress, steady_stress, peak_strain, p.alpha * peak_strain, p.e2 * z**p.e4


def flow_stress(strain: np.ndarray | float, strain_rate: np.ndarray | float, p: MaterialParameters) -> np.ndarray:
    """Flow stress (MPa) of the base model S_mm at true strain ε ≥ 0 and strain rate ε̇ > 0 (1/s).

    Broadcasts like numpy: a column of strains against a row of rates gives the surface.
    """
    rates = np.asarray(strain_rate, dtype=float)
    e, rate = np.broadcast_arrays(np.asarray(strain, dtype=float), rates)
    _check_domain(e, rate)
    # At the rates as given, not broadcast: a surface's rates are a row, and these are functions of the rate alone.
    peak_stress, steady_stress, peak_strain, critical_strain, steady_strain = characteristic_values(rates, p)
    ratio = np.minimum(e / peak_strain, 1.0)
    # Table 2 leaves σ0 (the hardening branch the DRX fraction blends away from) open past the peak strain.
    # It is held at σ_p there (the ratio is capped at 1), so softening comes from recrystallisation alone; the
    # default parameters were calibrated with this choice to the figures of SPEC §1 (README, Specification).
    hardening = peak_stress * (ratio * np.exp(1.0 - ratio)) ** p.C
    progress = np.clip((e - critical_strain) / (steady_strain - critical_strain), 0.0, None)
    recrystallised = np.where(e > critical_strain, 1.0 - np.exp(p.k * progress**p.q), 0.0)
    return (1.0 - recrystallised) * hardening + recrystallised * steady_stress
