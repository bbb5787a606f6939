"""What the MPC does not measure, estimated from what it does: the model state and λ_global.

**Model state.** The grey-box surrogate's state is the plastic strain of its material points, driven by the die
history (d, v, dt) alone, not by the surface (``forgerl.surrogate.model``). A press measures d and v, so the
state is propagated exactly, interval by interval, with the same interval function the MPC plans with
(``ModelTracker``): no estimation error at all. The black-box family's state is the previous σ, which no press
measures, so the MPC refuses it.

**λ_global.** The model's force is linear in the table's scale, F = λ·F₁ with F₁ the force on the base material
model's table (λ = 1, no roughness). Over a moving window of the last W plastic intervals, the least-squares
scale is closed-form:

    λ̂ = Σ F_meas·F₁ / Σ F₁²

(``ScaleEstimator``). Intervals below a global strain of ``ESTIMATION_START_STRAIN`` are left out: in the elastic
rise the force is set by the elastic modulus, not the flow stress, and a fit there would be biased low. Until
``MIN_SAMPLES`` plastic intervals are in, λ̂ is the prior, the top of the training range (1.28). It also absorbs
a systematic force error of the surrogate, which is why the error against the true λ_global is reported
(``forgerl.rl.metrics``), not assumed zero.

The window W (``SCALE_WINDOW``) is short, so λ̂ follows the surface's roughness along the stroke (the layers
move the local level by up to ± 10 %). Replayed on FE rollouts the model never trained on (the MPC's prediction
of σ from λ̂ and the measured die history, in-range surfaces, plastic intervals; ``forgerl mpc-observability``),
the share within ± 2 MPa is 0.985 with W = 10 and 0.915 with every interval so far on the cylinder, 0.908 and
0.889 on the 3D bone, where knowing λ_global exactly gives 0.81 and the true surface 0.99. The bone's rest is
roughness that its force does not tell: the force integrates bases and shaft at strains up to twice the
measured group's. (Against an earlier bone model whose force was 3 % off before the shaft contact, every
interval so far had read better than W = 10, 0.86 against 0.77; that was the model's error, not the bone's.)
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from forgerl.errors import InputError

PRIOR_SCALE = 1.28
"""λ̂ before any plastic interval is measured: the top of the training range 0.95 … 1.28. The fit starts near the
peak strain, so the first plans are made on the prior; the strongest material makes them slow (σ below the band
costs a few seconds, 0 reward) rather than fast (σ above +5 MPa costs −30 per interval). Measured on the
homogeneous cylinder at λ = 1.28: the median prior 1.115 overshot to 71.5 MPa."""

ESTIMATION_START_STRAIN = 0.02
"""Global true strain from which an interval's force enters the fit (past the elastic rise, at ≈ 0.005)."""

MIN_SAMPLES = 3
"""Plastic intervals needed before λ̂ leaves the prior."""

SCALE_WINDOW = 10
"""W, intervals in the fit (module docstring): a tenth of the shortest cylinder episode, far below the roughness
layers' correlation along the stroke."""


def check_window(window: int | None, name: str) -> None:
    """A fit window must hold ``MIN_SAMPLES`` intervals, or λ̂ would stay at the prior for ever."""
    if window is not None and not (isinstance(window, int) and window >= MIN_SAMPLES):
        raise InputError(f"{name} {window!r} is not allowed; it must be an integer ≥ {MIN_SAMPLES} (intervals)")


class ScaleEstimator:
    """Moving-horizon least-squares estimate of the table scale (module docstring).

    :param window: W, intervals in the fit; None: every interval added.
    :param prior: λ̂ until ``MIN_SAMPLES`` intervals are in.
    """

    def __init__(self, window: int | None, prior: float = PRIOR_SCALE) -> None:
        check_window(window, "window")
        self.prior = prior
        self._pairs: deque[tuple[float, float]] = deque(maxlen=window)

    def add(self, measured_force_n: float, unit_scale_force_n: float) -> None:
        """One plastic interval: the measured force and the model's force at scale 1 (N)."""
        self._pairs.append((measured_force_n, unit_scale_force_n))

    @property
    def estimate(self) -> float:
        """λ̂ (the prior until enough intervals are in)."""
        if len(self._pairs) < MIN_SAMPLES:
            return self.prior
        measured, model = np.array(self._pairs).T
        denominator = float(model @ model)
        return float(measured @ model) / denominator if denominator > 0.0 else self.prior


class ModelTracker:
    """The model state propagated from the measured die history (module docstring).

    :param interval: the interval function (``forgerl.surrogate.export.interval_function``).
    :param state_size: rows of the state.
    """

    def __init__(self, interval: Any, state_size: int) -> None:
        self._interval = interval
        self.state = np.zeros(state_size)

    def advance(
        self, displacement_mm: float, velocity_mm_s: float, dt_s: float, previous_velocity_mm_s: float, scale: float
    ) -> tuple[float, float]:
        """Move the state over one measured interval (start displacement, velocity, length, the velocity of the
        interval before); returns the model's (σ in MPa, F in N) of that interval on its table times ``scale``."""
        next_state, _, sigma, force = self._interval(
            self.state, displacement_mm, velocity_mm_s, dt_s, previous_velocity_mm_s, scale
        )
        self.state = np.asarray(next_state.full()).ravel()
        return float(sigma), float(force)
