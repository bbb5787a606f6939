"""The Process seam: one 1 s control interval of the press (SPEC §5), shared by the FE and the surrogate.

Conventions (documented once, used everywhere):

- ``displacement_mm`` and ``die_velocity_mm_s`` are those of one die relative to the mid-height plane,
  as in the paper's symmetric models (cylinder: 0.0052 mm/s on a 4 mm half-height = 0.0013 1/s; bone:
  0.0286 mm/s on 22 mm). A press with one fixed die sees twice these values.
- ``force_n`` is the force on one die for the full part (what a press load cell reads).
- The paper's bone stroke 35.0134 mm is the full-height reduction 44 -> 8.9866 mm; per die it is
  17.5067 mm (true strain 1.588).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from forgerl.errors import InputError

if TYPE_CHECKING:
    from forgerl.fe.surface import FlowStressSurface

GOAL_STRESS_MPA = 61.0
"""Goal element stress (MPa): the peak stress at 0.0013 1/s of the median surface (λ = 1.115)."""

INITIAL_STRAIN_RATE = 0.0013
"""Strain rate (1/s) of the initial die velocity and of the constant-rate baseline."""

CONTROL_INTERVAL_S = 1.0
"""Process time (s) between two controller actions."""


@dataclass(frozen=True)
class Geometry:
    """One workpiece/die set-up, in the per-die convention of the module docstring.

    :param name: ``"cylinder"`` or ``"bone"``.
    :param half_height_mm: initial height of the symmetric model (mm), the reference for global strain.
    :param stroke_mm: die displacement (mm) at which the episode ends.
    :param initial_velocity_mm_s: die velocity (mm/s) at reset, 0.0013 1/s on ``half_height_mm``.
    :param max_velocity_change_mm_s: action range: |Δv| per control interval (mm/s).
    :param final_strain: global true strain at the stroke.
    :param force_scale_n: force (N) that maps to 1 in the observation scaling.
    :param velocity_scale_mm_s: die velocity (mm/s) that maps to 1 in the observation scaling.
    """

    name: str
    half_height_mm: float
    stroke_mm: float
    initial_velocity_mm_s: float
    max_velocity_change_mm_s: float
    final_strain: float
    force_scale_n: float
    velocity_scale_mm_s: float

    def global_strain(self, displacement_mm: float) -> float:
        """Global true strain ln(h0/h) of the die displacement (mm)."""
        return -math.log1p(-displacement_mm / self.half_height_mm)


CYLINDER = Geometry(
    name="cylinder",
    half_height_mm=4.0,
    stroke_mm=2.2027,
    initial_velocity_mm_s=0.0052,
    max_velocity_change_mm_s=3e-3,
    final_strain=0.8,
    force_scale_n=5000.0,
    velocity_scale_mm_s=0.05,
)
BONE = Geometry(
    name="bone",
    half_height_mm=22.0,
    stroke_mm=17.5067,
    initial_velocity_mm_s=0.0286,
    max_velocity_change_mm_s=5e-3,
    final_strain=1.588,
    # The FE plane-strain section with μ = 0.1 ends near 37 MN (the friction hill of a strip 57× longer
    # than high); the frictionless homogeneous stand-in near 1.1 MN.
    force_scale_n=4.0e7,
    velocity_scale_mm_s=0.25,
)
GEOMETRIES: Mapping[str, Geometry] = {g.name: g for g in (CYLINDER, BONE)}


def geometry_by_name(name: str) -> Geometry:
    """Look a geometry up by name; raises InputError naming the allowed ones."""
    try:
        return GEOMETRIES[name]
    except KeyError:
        raise InputError(f"unknown geometry {name!r}; allowed: {', '.join(GEOMETRIES)}") from None


@dataclass(frozen=True)
class Measurement:
    """What the Process reports after reset or one control interval.

    :param time_s: process time at the end of the interval (s).
    :param force_n: die force averaged over the interval's FE steps (N, full part, one die).
    :param die_velocity_mm_s: die velocity at the end of the interval (mm/s).
    :param displacement_mm: die displacement at the end of the interval (mm).
    :param element_stress_mpa: measured von Mises stress averaged over the interval (MPa); not measurable
        on a press: only the reward and the privileged controller may read it.
    :param done: the stroke has been reached.
    :param info: process-specific extras (group stresses, chosen element's ε̄p and ε̄̇p, FE counters ...).
    """

    time_s: float
    force_n: float
    die_velocity_mm_s: float
    displacement_mm: float
    element_stress_mpa: float
    done: bool
    info: Mapping[str, Any] = field(default_factory=dict)


class Process(Protocol):
    """One press: the FE solver or a learned surrogate."""

    geometry: Geometry

    def reset(self, surface: FlowStressSurface) -> Measurement:
        """Start an episode on a fresh workpiece with this flow-stress surface."""
        ...

    def step(self, die_velocity_mm_s: float) -> Measurement:
        """Run one control interval with this die velocity (mm/s, > 0)."""
        ...


def fe_step_length(die_velocity_mm_s: float, initial_velocity_mm_s: float) -> float:
    """FE step length (s) inside a control interval, paper Eq. 19: v0/v when v ≥ v0, else 1 s."""
    if die_velocity_mm_s >= initial_velocity_mm_s:
        return CONTROL_INTERVAL_S * initial_velocity_mm_s / die_velocity_mm_s
    return CONTROL_INTERVAL_S



def check_die_velocity(die_velocity_mm_s: float) -> None:
    """A die velocity (mm/s) a press can be driven at: a finite number > 0; InputError naming it otherwise."""
    v = die_velocity_mm_s
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
        raise InputError(f"die velocity {v!r} mm/s is not allowed; it must be a finite number > 0")


def interval_step_ends(geometry: Geometry, displacement_mm: float, die_velocity_mm_s: float) -> tuple[np.ndarray, bool]:
    """End times (s, from the interval's start) of the FE steps of one control interval, and whether it reaches
    the stroke.

    Steps of ``fe_step_length`` (Eq. 19), the last one shortened to end the interval; an interval that reaches
    the stroke is cut where it does (a step ending within 1e-9 step lengths before that is merged into the last).
    """
    ts = fe_step_length(die_velocity_mm_s, geometry.initial_velocity_mm_s)
    ends = np.minimum(np.arange(1, math.ceil(CONTROL_INTERVAL_S / ts - 1e-9) + 1) * ts, CONTROL_INTERVAL_S)
    t_stroke = (geometry.stroke_mm - displacement_mm) / die_velocity_mm_s
    if t_stroke > CONTROL_INTERVAL_S:
        return ends, False
    return np.append(ends[ends < t_stroke - 1e-9 * ts], t_stroke), True

NEGATIVE_VELOCITY_REWARD = -1000.0


def reward(element_stress_mpa: float, die_velocity_mm_s: float) -> float:
    """Paper Eq. 20 on Δσ = σ − 61 MPa; a negative die velocity gives −1000 (and ends the episode)."""
    if die_velocity_mm_s < 0.0:
        return NEGATIVE_VELOCITY_REWARD
    delta = element_stress_mpa - GOAL_STRESS_MPA
    if abs(delta) <= 2.0:
        return 3.0
    if abs(delta) <= 5.0:
        return 1.0
    if delta < -5.0:
        return 0.0
    return -30.0


def terminated(m: Measurement) -> bool:
    """The episode ends at the stroke or when the die velocity turns negative."""
    return m.done or m.die_velocity_mm_s < 0.0


def scaled_observation(m: Measurement, geometry: Geometry) -> tuple[float, float, float]:
    """Observation (F, v, d) scaled to ≈ 0 … 1 by the geometry's force, velocity and stroke scales."""
    return (
        m.force_n / geometry.force_scale_n,
        m.die_velocity_mm_s / geometry.velocity_scale_mm_s,
        m.displacement_mm / geometry.stroke_mm,
    )
