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
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from forgerl.errors import InputError

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface

GOAL_STRESS_MPA = 61.0
"""Goal element stress (MPa): the peak stress at 0.0013 1/s of the median surface (λ = 1.115)."""

INITIAL_STRAIN_RATE = 0.0013
"""Strain rate (1/s) of the initial die velocity and of the constant-rate baseline."""

CONTROL_INTERVAL_S = 1.0
"""Process time (s) between two controller actions."""


@dataclass(frozen=True)
class Block:
    """One part of the workpiece that the homogeneous model compresses as a whole (``forgerl.material.homogeneous``).

    :param name: the block's name.
    :param half_height_mm: initial half-height (mm): the die reaches the block at d = H − h_b.
    :param area_mm2: initial footprint on the die (mm², full part).
    :param length_mm: initial contact length (mm) along the section; 0 for the axisymmetric cylinder.
    :param group: the stress group the block belongs to (SPEC §4), or None when its stress is not measured
        (the bone's transitions: they carry force, but σ is measured in the base and the shaft).
    """

    name: str
    half_height_mm: float
    area_mm2: float
    length_mm: float = 0.0
    group: str | None = None


@dataclass(frozen=True)
class Geometry:
    """Every fact about one workpiece/die set-up, in the per-die convention of the module docstring; a new
    geometry is one new record plus its FE mesh builder.

    :param name: ``"cylinder"`` or ``"bone"``.
    :param half_height_mm: initial height of the symmetric model (mm), the reference for global strain.
    :param stroke_mm: die displacement (mm) at which the episode ends.
    :param initial_velocity_mm_s: die velocity (mm/s) at reset, 0.0013 1/s on ``half_height_mm``.
    :param max_velocity_change_mm_s: action range: |Δv| per control interval (mm/s).
    :param final_strain: global true strain at the stroke.
    :param force_scale_n: force (N) that maps to 1 in the observation scaling.
    :param velocity_scale_mm_s: die velocity (mm/s) that maps to 1 in the observation scaling.
    :param surface_strain_max: upper true strain of the surface drawn for an episode. Local plastic strains
        exceed the global one (at the cylinder's 0.8 the centre element reaches ε̄p ≈ 1.0, the die-edge corner
        ≈ 1.6), so both tables reach 1.6, where the material model is defined (SPEC §1).
    :param max_episode_steps: step limit per episode, ≈ 3× the constant-0.0013-1/s time to the stroke, so
        only a controller that stalls the press is cut off (status ``truncated``).
    :param default_mesh: FE mesh size ``NRxNZ`` used when none is given.
    :param mesh_builder: ``"module:function"`` building the FE mesh from a size ``NRxNZ``; resolved by the FE
        only (the core never imports it).
    :param stress_groups: element groups whose average von Mises stress is measured; σ is the largest
        (SPEC §4).
    :param fixed_profile: the paper's fixed profile (SPEC §3): ``"logistic"`` or ``"logistic-reset"``.
    :param blocks: the homogeneous model's blocks, tallest first; they give the nominal area A(d) of the
        measurable stress estimate σ̂ = F/A(d).
    """

    name: str
    half_height_mm: float
    stroke_mm: float
    initial_velocity_mm_s: float
    max_velocity_change_mm_s: float
    final_strain: float
    force_scale_n: float
    velocity_scale_mm_s: float
    surface_strain_max: float
    max_episode_steps: int
    default_mesh: str
    mesh_builder: str
    stress_groups: tuple[str, ...]
    fixed_profile: str
    blocks: tuple[Block, ...]

    def global_strain(self, displacement_mm: float) -> float:
        """Global true strain ln(h0/h) of the die displacement (mm)."""
        return -math.log1p(-displacement_mm / self.half_height_mm)

    def in_contact(self, block: Block, displacement_mm: np.ndarray | float) -> np.ndarray:
        """Whether the die has reached the block at this die displacement (mm): d ≥ H − h_b."""
        return np.asarray(displacement_mm) >= self.half_height_mm - block.half_height_mm

    def block_stretch(self, displacement_mm: float) -> list[float]:
        """Per block, h_b/h: how much volume conservation has stretched its footprint; 0 before contact."""
        height = self.half_height_mm - displacement_mm
        return [b.half_height_mm / height if self.in_contact(b, displacement_mm) else 0.0 for b in self.blocks]

    def nominal_area_mm2(self, displacement_mm: float) -> float:
        """Die contact area A(d) (mm², full part) of homogeneous compression at this die displacement (mm).

        What a press operator computes from the part drawing and the stroke (volume conservation), so the
        area of the measurable stress estimate σ̂ = F/A(d).
        """
        stretch = self.block_stretch(displacement_mm)
        return sum(b.area_mm2 * s for b, s in zip(self.blocks, stretch, strict=True))


CYLINDER_RADIUS_MM = 2.5
"""Initial radius (mm) of the Ø 5 mm cylinder."""


@dataclass(frozen=True)
class BoneSection:
    """Dimensions (mm) of the bone's section through its length, quarter model (SPEC §4); read by the FE mesh
    (``forgerl.fe.bone_mesh``) and by the homogeneous blocks, so both see the same part.

    :param base_half_height: half the base height (the full base is 44 mm high).
    :param shaft_half_height: half the shaft height (the full shaft is 20 mm high).
    :param half_length: half the part length, from mid-length to the end face of a base (151 / 2).
    :param base_length: length of one base's flat top, measured from the end face inwards. Not in the
        paper; 25 mm makes each base a compact block (25 × 44 mm in the full part) next to a long shaft.
    :param transition_length: length of the cosine transition between the shaft top and the base top. Not in
        the paper; 15 mm keeps the steepest slope of the profile at ≈ 51° for the default heights.
    :param depth: out-of-plane depth of the plane-strain part. Not in the paper; an equivalent choice.
    """

    base_half_height: float = 22.0
    shaft_half_height: float = 10.0
    half_length: float = 75.5
    base_length: float = 25.0
    transition_length: float = 15.0
    depth: float = 40.0

    @property
    def shaft_flat_length(self) -> float:
        """Length of the flat shaft top in the quarter, from x = 0 to the start of the transition (mm)."""
        return self.half_length - self.base_length - self.transition_length

    def transition_half_height(self, fraction: np.ndarray | float) -> np.ndarray:
        """Half-height (mm) of the cosine transition at this fraction (0 at the shaft, 1 at the base) of its
        length: zero slope at both ends."""
        lift = 0.5 * (1.0 - np.cos(np.pi * np.asarray(fraction, dtype=np.float64)))
        return self.shaft_half_height + (self.base_half_height - self.shaft_half_height) * lift


BONE_SECTION = BoneSection()
"""The bone part of every Process: the FE mesh and the homogeneous blocks."""

TRANSITION_SLICES = 24
"""Blocks the homogeneous model cuts each bone transition into (midpoint heights): A(d) then follows the FE
section's cosine profile to ≤ 0.4 % while the dies sweep over it (a slice counts whole once its midpoint is
reached), and exactly once the transition is all under the die."""


def bone_blocks(section: BoneSection = BONE_SECTION, slices: int = TRANSITION_SLICES) -> tuple[Block, ...]:
    """The homogeneous blocks of the bone's full part: the two bases, the two transitions in slices, the shaft.

    Lengths are those of the full part (twice the quarter's), areas length × depth; tallest first.
    """
    width = section.transition_length / slices
    heights = section.transition_half_height((np.arange(slices)[::-1] + 0.5) / slices)
    base = 2.0 * section.base_length
    shaft = 2.0 * section.shaft_flat_length
    transitions = tuple(
        Block(f"transition_{k}", float(h), 2.0 * width * section.depth, 2.0 * width) for k, h in enumerate(heights)
    )
    return (
        Block("base", section.base_half_height, base * section.depth, base, group="base"),
        *transitions,
        Block("shaft", section.shaft_half_height, shaft * section.depth, shaft, group="shaft"),
    )


CYLINDER = Geometry(
    name="cylinder",
    half_height_mm=4.0,
    stroke_mm=2.2027,
    initial_velocity_mm_s=0.0052,
    max_velocity_change_mm_s=3e-3,
    final_strain=0.8,
    force_scale_n=5000.0,
    velocity_scale_mm_s=0.05,
    surface_strain_max=1.6,
    max_episode_steps=2000,
    default_mesh="20x32",
    mesh_builder="forgerl.fe.mesh:cylinder_mesh",
    stress_groups=("chosen",),
    fixed_profile="logistic",
    blocks=(Block("cylinder", 4.0, math.pi * CYLINDER_RADIUS_MM**2, group="chosen"),),
)
BONE = Geometry(
    name="bone",
    half_height_mm=BONE_SECTION.base_half_height,
    stroke_mm=17.5067,
    initial_velocity_mm_s=0.0286,
    max_velocity_change_mm_s=5e-3,
    final_strain=1.588,
    # The default 3D FE bone with μ = 0.1 ends near 2.3 MN on the fixed profile (σ ≈ 61 MPa); the dataset's
    # fastest profiles (σ up to ≈ 180 MPa) reach ≈ 5.5 MN; the frictionless homogeneous stand-in ends near
    # 1.2 MN. (The plane-strain section, with no spread in width, ends near 37 MN.)
    force_scale_n=4.0e6,
    velocity_scale_mm_s=0.25,
    surface_strain_max=1.6,
    max_episode_steps=4000,
    default_mesh="96x16",
    mesh_builder="forgerl.fe.bone_mesh:bone_mesh_of_size",
    stress_groups=("base", "shaft"),
    fixed_profile="logistic-reset",
    blocks=bone_blocks(),
)
GEOMETRIES: Mapping[str, Geometry] = {g.name: g for g in (CYLINDER, BONE)}


def geometry_by_name(name: str) -> Geometry:
    """Look a geometry up by name; raises InputError naming the allowed ones."""
    try:
        return GEOMETRIES[name]
    except KeyError:
        raise InputError(f"unknown geometry {name!r}; allowed: {', '.join(GEOMETRIES)}") from None


@dataclass(frozen=True)
class PressMeasurement:
    """What a press measures after reset or one control interval: what a controller that is not privileged
    is handed (``forgerl.episode.run_episode``), by construction without σ or any Process-internal extra.

    :param time_s: process time at the end of the interval (s).
    :param force_n: die force averaged over the interval (N, full part, one die).
    :param die_velocity_mm_s: die velocity at the end of the interval (mm/s).
    :param displacement_mm: die displacement at the end of the interval (mm).
    :param done: the stroke has been reached.
    """

    time_s: float
    force_n: float
    die_velocity_mm_s: float
    displacement_mm: float
    done: bool


@dataclass(frozen=True)
class Measurement:
    """What the Process reports after reset or one control interval.

    :param time_s: process time at the end of the interval (s).
    :param force_n: die force averaged over the interval's FE steps (N, full part, one die).
    :param die_velocity_mm_s: die velocity at the end of the interval (mm/s).
    :param displacement_mm: die displacement at the end of the interval (mm).
    :param element_stress_mpa: measured von Mises stress averaged over the interval (MPa); not measurable
        on a press: only the reward and privileged controllers read it.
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

    def press(self) -> PressMeasurement:
        """The part of this measurement a press can measure (t, F, v, d, done)."""
        return PressMeasurement(self.time_s, self.force_n, self.die_velocity_mm_s, self.displacement_mm, self.done)


class ProcessFailure(RuntimeError):
    """A Process could not run an interval (an FE solve that does not converge, a surrogate that leaves its
    domain): the episode ends with ``forgerl.episode.FAILURE_REWARD`` and this message, by contract."""


class Process(Protocol):
    """One press: the FE solver, the homogeneous stand-in or a learned surrogate."""

    geometry: Geometry

    def reset(self, surface: FlowStressSurface) -> Measurement:
        """Start an episode on a fresh workpiece with this flow-stress surface."""
        ...

    def step(self, die_velocity_mm_s: float) -> Measurement:
        """Run one control interval with this die velocity (mm/s, > 0); raises ``ProcessFailure`` when it
        cannot."""
        ...


@runtime_checkable
class BranchableProcess(Process, Protocol):
    """A Process whose episode can be branched (MPC look-ahead, tests): optional, the FE and the homogeneous
    process implement it."""

    def get_state(self) -> Any:
        """An independent copy of everything the episode needs to continue from here."""
        ...

    def set_state(self, state: Any) -> None:
        """Continue from a state of ``get_state`` (it stays valid, so it can be restored again)."""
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


def reward(element_stress_mpa: Any, die_velocity_mm_s: Any) -> Any:
    """Paper Eq. 20 on Δσ = σ − 61 MPa; a negative die velocity gives −1000 (and ends the episode).

    Scalars give a float; arrays (a batch of envs) give an array, element by element.
    """
    delta = np.asarray(element_stress_mpa, dtype=np.float64) - GOAL_STRESS_MPA
    size = np.abs(delta)
    banded = np.where(size <= 2.0, 3.0, np.where(size <= 5.0, 1.0, np.where(delta < -5.0, 0.0, -30.0)))
    value = np.where(np.asarray(die_velocity_mm_s) < 0.0, NEGATIVE_VELOCITY_REWARD, banded)
    return float(value) if value.ndim == 0 else value


def terminated(m: Measurement) -> bool:
    """The episode ends at the stroke or when the die velocity turns negative."""
    return m.done or m.die_velocity_mm_s < 0.0


def scaled_observation(m: PressMeasurement | Measurement, geometry: Geometry) -> tuple[float, float, float]:
    """Observation (F, v, d) scaled to ≈ 0 … 1 by the geometry's force, velocity and stroke scales."""
    return (
        m.force_n / geometry.force_scale_n,
        m.die_velocity_mm_s / geometry.velocity_scale_mm_s,
        m.displacement_mm / geometry.stroke_mm,
    )
