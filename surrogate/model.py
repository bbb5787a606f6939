"""The learned model of one control interval (SPEC §5), in two families, each written once.

Both families map (state, d at the interval's start, die velocity v, interval length dt, the episode's surface)
to (next state, the interval's group stresses σ_g, its force F). The math is written against
``forgerl.surrogate.ops`` so that torch (training, batched envs), NumPy (one env) and CasADi (the MPC) evaluate
the same function; weights live in a plain dict of float64 arrays (``Weights``).

**Grey-box** (``family = "grey"``). The kinematics of the measured material points follow the die, not the
surface (SPEC §6: the chosen element's ε̄p differs by 1e-4 between λ 0.95 and 1.28): a network of the die
position and velocity alone gives, per material point j, the ratio r_j of its plastic strain increment to the
global one, ε̄p_j ← ε̄p_j + r_j·Δε with Δε = ln(h₀/h₁). The stress is the episode's own yield surface at the
interval's mid-point strain and mean rate, σ_y(ε̄p_j + r_j·Δε/2, r_j·Δε/dt), times a learned factor
exp(0.5·tanh c_g) for the measured groups (the FE averages von Mises stress over elements that are not all at
the mean strain). The force is the homogeneous estimate A₀·H/h over learned force points,
F = A₀·(H/h_mid)·Σ_k softplus(w_k)·σ_y(k): the section's flow stress integrated over a few representative
material points, with friction and the contact area's growth in the learned weights. The state is the plastic
strain of the G measured groups and the K force points; nothing in it depends on the surface, which is why the
model extrapolates in λ_global.

**Black-box** (``family = "black"``). An ensemble of M networks over (die position features, ln v, the
previous σ and F, and the surface sampled along the homogeneous path σ_y(ε, ε̇) at the global strain and
rate), predicting normalised deltas of σ and F with a log-variance each; the ensemble mean is the prediction,
the spread its uncertainty. The state is the previous (σ, F).

Die position enters both through a fixed basis of smooth steps tanh((d/stroke − c)/0.02) at 24 centres, so a
small network can place a sharp change (the bone's shaft contact) anywhere in the stroke. A step of that basis is
0.35 mm wide on the bone, wider than a contact event of the FE mesh, where the force jumps by ≈ 10 % within one
interval as a row of nodes meets the die; a model can add one sharp step tanh((d₁/stroke − e)/0.003) per such
event, at the interval's end position d₁ (the measured force is the end's), at the positions e that
``forgerl.surrogate.train.contact_events`` finds in its training data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from forgerl.surrogate.ops import softplus

Weights = dict[str, np.ndarray]
Lookup = Callable[[Any, Any], Any]

FAMILIES = ("grey", "black")

BASIS_CENTRES = np.linspace(0.02, 0.98, 24)
"""Centres (fraction of the stroke) of the die-position step basis."""
BASIS_WIDTH = 0.02
"""Width (fraction of the stroke) of each basis step."""
EVENT_WIDTH = 0.003
"""Width (fraction of the stroke) of a contact-event step: 0.05 mm on the bone, about one interval's die travel."""

MIN_LOG10_RATE = -5.0
"""Floor of log10 of a material point's rate (1/s) before the lookup (the table's lowest rate)."""


@dataclass(frozen=True)
class Structure:
    """What a trained model needs besides its weights, all plain numbers (saved with it).

    :param family: ``"grey"`` or ``"black"``.
    :param half_height_mm: H, the geometry's initial half-height (mm).
    :param stroke_mm: stroke (mm).
    :param initial_velocity_mm_s: v₀ (mm/s), the velocity feature's reference.
    :param reference_area_mm2: A₀ (mm², full part), the force's homogeneous reference area.
    :param force_scale_n: force (N) that normalises the black-box's force.
    :param groups: names of the measured groups (σ = the largest group stress).
    :param force_points: K, the grey-box's force points.
    :param hidden: width of each hidden layer.
    :param ensemble: M, the black-box's members.
    :param event_positions: die positions (fractions of the stroke) of the FE mesh's contact events, one sharp
        step feature each (module docstring); none by default.
    """

    family: str
    half_height_mm: float
    stroke_mm: float
    initial_velocity_mm_s: float
    reference_area_mm2: float
    force_scale_n: float
    groups: tuple[str, ...]
    force_points: int = 4
    hidden: int = 48
    ensemble: int = 5
    event_positions: tuple[float, ...] = ()

    @property
    def state_size(self) -> int:
        """Rows of the state: plastic strains (grey) or the previous σ and F (black)."""
        return len(self.groups) + self.force_points if self.family == "grey" else 2

    @property
    def feature_size(self) -> int:
        return BASIS_CENTRES.size + 4 + (3 if self.family == "black" else 0) + len(self.event_positions)

    @property
    def output_size(self) -> int:
        g = len(self.groups)
        return 2 * g + 2 * self.force_points if self.family == "grey" else 4


def _mlp(ops: Any, w: Weights, prefix: str, x: Any) -> Any:
    """Two tanh hidden layers and a linear head: smooth, so IPOPT's derivatives are too."""
    h = ops.tanh(ops.mm(w[f"{prefix}w0"], x) + w[f"{prefix}b0"])
    h = ops.tanh(ops.mm(w[f"{prefix}w1"], h) + w[f"{prefix}b1"])
    return ops.mm(w[f"{prefix}w2"], h) + w[f"{prefix}b2"]


def interval_kinematics(s: Structure, ops: Any, d0: Any, v: Any, dt: Any, v_prev: Any) -> dict[str, Any]:
    """Global quantities of one interval (all (1, B)): Δε, the mid-point height, strain and rate, features.

    ``v_prev`` is the die velocity of the interval before (v₀ at reset): the jump ln(v/v_prev) lets the
    model follow the stress redistribution after a velocity change.
    """
    d1 = d0 + v * dt
    h0, h1 = s.half_height_mm - d0, s.half_height_mm - d1
    h_mid = s.half_height_mm - 0.5 * (d0 + d1)
    position = (0.5 * (d0 + d1)) / s.stroke_mm
    basis = ops.tanh((position - ops.const(BASIS_CENTRES[:, None], position)) / BASIS_WIDTH)
    log_speed = ops.log(v / s.initial_velocity_mm_s)
    jump = ops.log(v / v_prev)
    parts = [basis, 2.0 * position - 1.0, 0.5 * log_speed, 0.1 * log_speed * log_speed, jump]
    if s.event_positions:
        end = d1 / s.stroke_mm
        parts.append(ops.tanh((end - ops.const(np.array(s.event_positions)[:, None], end)) / EVENT_WIDTH))
    features = ops.vcat(parts)
    return {
        "strain_increment": ops.log(h0 / h1),
        "h_mid": h_mid,
        "mid_strain": ops.log(s.half_height_mm / h_mid),
        "log10_rate": ops.log(ops.maximum(v / h_mid, 1e-12)) / math.log(10.0),
        "features": features,
    }


def grey_heads(s: Structure, ops: Any, w: Weights, kin: dict[str, Any]) -> dict[str, Any]:
    """The state-free part of a grey-box interval: strain ratios, stress factors, force weights."""
    out = _mlp(ops, w, "", kin["features"])
    n = s.state_size
    g = len(s.groups)
    return {
        "ratios": softplus(ops, out[0:n]),
        "stress_factors": ops.exp(0.5 * ops.tanh(out[n : n + g])),
        "force_weights": softplus(ops, out[n + g : n + g + s.force_points]),
    }


def grey_outputs(
    s: Structure, ops: Any, start: Any, heads: dict[str, Any], kin: dict[str, Any], dt: Any, lookup: Lookup
) -> tuple[Any, Any, Any]:
    """(end-of-interval strains, group stresses (G, B) in MPa, force (1, B) in N) from the start strains."""
    increment = heads["ratios"] * kin["strain_increment"]
    rate = ops.maximum(increment / dt, 1e-12)
    flow = lookup(start + 0.5 * increment, ops.maximum(ops.log(rate) / math.log(10.0), MIN_LOG10_RATE))
    g = len(s.groups)
    groups = flow[0:g] * heads["stress_factors"]
    homogeneous = s.reference_area_mm2 * s.half_height_mm / kin["h_mid"]
    force = homogeneous * ops.sum_rows(heads["force_weights"] * flow[g:])
    return start + increment, groups, force


BLACK_STRESS_STEP_MPA = 10.0
"""Normalisation of the black-box's σ delta (MPa)."""
BLACK_FORCE_STEP = 0.05
"""Normalisation of the black-box's force delta (fraction of the force scale)."""


def black_members(s: Structure, ops: Any, w: Weights, state: Any, kin: dict[str, Any], lookup: Lookup) -> list[Any]:
    """Each member's (4, B) output: normalised Δσ, ΔF and their log-variances."""
    path = lookup(kin["mid_strain"], kin["log10_rate"])
    x = ops.vcat(
        [kin["features"], state[0:1] / 61.0 - 1.0, state[1:2] / s.force_scale_n, path / 61.0 - 1.0]
    )
    return [_mlp(ops, w, f"m{i}_", x) for i in range(s.ensemble)]


def black_outputs(s: Structure, ops: Any, state: Any, members: list[Any]) -> tuple[Any, Any, Any]:
    """(next state, σ (1, B), F (1, B)) from the ensemble mean of the deltas."""
    mean = sum(m[0:2] for m in members) / len(members)
    sigma = state[0:1] + BLACK_STRESS_STEP_MPA * mean[0:1]
    force = state[1:2] + BLACK_FORCE_STEP * s.force_scale_n * mean[1:2]
    return ops.vcat([sigma, force]), sigma, force


def step(s: Structure, ops: Any, w: Weights, state: Any, kin: dict[str, Any], dt: Any, lookup: Lookup) -> tuple:
    """One interval of either family from its ``interval_kinematics``: (next state, group stresses (G, B),
    force (1, B)). The black-box has one measured stress; it reports it for every group name."""
    if s.family == "grey":
        return grey_outputs(s, ops, state, grey_heads(s, ops, w, kin), kin, dt, lookup)
    new_state, sigma, force = black_outputs(s, ops, state, black_members(s, ops, w, state, kin, lookup))
    return new_state, ops.vcat([sigma] * len(s.groups)), force


def initial_weights(s: Structure, rng: np.random.Generator) -> Weights:
    """Glorot-initialised weights; the grey-box starts at ratio 1, factor 1 and equal force weights."""

    def layers(prefix: str, n_out: int) -> Weights:
        sizes = [s.feature_size, s.hidden, s.hidden, n_out]
        w: Weights = {}
        for i in range(3):
            bound = math.sqrt(6.0 / (sizes[i] + sizes[i + 1]))
            scale = 0.1 if i == 2 else 1.0
            w[f"{prefix}w{i}"] = scale * rng.uniform(-bound, bound, (sizes[i + 1], sizes[i]))
            w[f"{prefix}b{i}"] = np.zeros((sizes[i + 1], 1))
        return w

    if s.family == "grey":
        w = layers("", s.output_size)
        n, g = s.state_size, len(s.groups)
        inverse_softplus_one = math.log(math.e - 1.0)
        w["b2"][:n] = inverse_softplus_one
        w["b2"][n + g :] = math.log(math.exp(1.0 / s.force_points) - 1.0)
        return w
    w = {}
    for i in range(s.ensemble):
        w.update(layers(f"m{i}_", s.output_size))
    return w


def initial_state(s: Structure, batch: int) -> np.ndarray:
    """(state_size, batch) state at reset: no plastic strain (grey), no stress and force (black)."""
    return np.zeros((s.state_size, batch))


def governing_stress(ops: Any, groups: Any) -> Any:
    """σ (1, B): the largest group stress (SPEC §4)."""
    return ops.max_rows(groups) if groups.shape[0] > 1 else groups


def monitored_features(s: Structure, ops: Any, state: Any, kin: dict[str, Any]) -> Any:
    """(n, B) inputs whose training range flags an interval out of distribution: the die position, the log
    velocity and the state (plastic strains, or the previous σ and F)."""
    return ops.vcat([kin["features"][BASIS_CENTRES.size : BASIS_CENTRES.size + 2], state])
