"""Frictionless homogeneous compression: a cheap analytic stand-in for the FE Process.

The workpiece is one or more rigid-plastic blocks squeezed between flat frictionless dies. A block of
initial half-height h_b (mm) and footprint A_b (mm², full part) touches the die once the die displacement d
reaches H − h_b (H = the geometry's half-height, the tallest block); from then on its current half-height
is h = H − d, its true strain ε = ln(h_b/h), its strain rate ε̇ = v/h, its stress σ = surface(ε, ε̇), and
volume conservation makes its footprint A_b·h_b/h. The die force is Σ σ·A over the blocks in contact.

- Cylinder: one block, h_b = 4 mm, A_b = π·2.5² mm² (the Ø 5 mm sample).
- Bone: the bases (h_b = 22 mm) and the shaft (h_b = 10 mm, in contact from d = 12 mm, global strain
  0.79), as in the FE's base-then-shaft contact sequence. The paper gives no width or base length, so the
  footprints are an equivalent choice: a constant depth of ``BONE_DEPTH_MM`` (plane strain, as in our FE
  section: volume conservation then stretches only the length) with two bases of ``BONE_BASE_LENGTH_MM``
  each and the shaft taking the rest of the 151 mm. The force at the stroke is ≈ 1.1 MN at
  61 MPa, well inside the observation scale ``BONE.force_scale_n`` (set by the FE, whose friction hill
  reaches ≈ 37 MN). The measured stress is the larger of the
  two group stresses, as SPEC §4 defines σ for the bone; a group not yet in contact reports 0 MPa.

Interval rule (SPEC §5, ``forgerl.process.interval_step_ends`` as in the FE): substeps of ``fe_step_length``
(the last one shortened to end the interval, or cut where the stroke is reached), σ and F averaged over the
substeps weighted by their length, v and d reported at the end. FE-only counters: ``fe_increments`` is the
number of substeps and ``newton_iterations`` and ``cutbacks`` are 0 (nothing is solved).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from forgerl.process import Geometry, Measurement, interval_step_ends

if TYPE_CHECKING:
    from forgerl.fe.surface import FlowStressSurface

CYLINDER_RADIUS_MM = 2.5
"""Initial radius (mm) of the Ø 5 mm cylinder."""

BONE_LENGTH_MM = 151.0
"""Total length (mm) of the bone preform."""
BONE_BASE_LENGTH_MM = 25.0
"""Length (mm) of each base: an equivalent choice, the paper gives none."""
BONE_DEPTH_MM = 40.0
"""Depth (mm) of the plane-strain bone section: an equivalent choice, the paper gives none."""
BONE_SHAFT_HALF_HEIGHT_MM = 10.0
"""Half-height (mm) of the bone's shaft (20 mm high)."""


@dataclass(frozen=True)
class Block:
    """One homogeneously deforming part of the workpiece.

    :param name: group name reported in ``info["group_stress_mpa"]``.
    :param half_height_mm: initial half-height (mm).
    :param area_mm2: initial footprint on the die (mm², full part).
    :param length_mm: initial contact length (mm) along the section; 0 for the axisymmetric cylinder.
    """

    name: str
    half_height_mm: float
    area_mm2: float
    length_mm: float = 0.0


def blocks(geometry: Geometry) -> tuple[Block, ...]:
    """The blocks of a geometry, tallest first."""
    if geometry.name == "cylinder":
        return (Block("cylinder", geometry.half_height_mm, math.pi * CYLINDER_RADIUS_MM**2),)
    if geometry.name == "bone":
        bases = 2.0 * BONE_BASE_LENGTH_MM
        shaft = BONE_LENGTH_MM - bases
        return (
            Block("base", geometry.half_height_mm, bases * BONE_DEPTH_MM, bases),
            Block("shaft", BONE_SHAFT_HALF_HEIGHT_MM, shaft * BONE_DEPTH_MM, shaft),
        )
    raise ValueError(f"no homogeneous blocks for geometry {geometry.name!r}")


def _in_contact(block: Block, geometry: Geometry, displacement_mm: np.ndarray | float) -> np.ndarray:
    """The die has reached the block: d ≥ H − h_b."""
    return np.asarray(displacement_mm) >= geometry.half_height_mm - block.half_height_mm


def _stretch(geometry: Geometry, displacement_mm: float) -> list[float]:
    """Per block, h_b/h (how much volume conservation has stretched its footprint), 0 before contact."""
    height = geometry.half_height_mm - displacement_mm
    return [b.half_height_mm / height if _in_contact(b, geometry, displacement_mm) else 0.0 for b in blocks(geometry)]


def nominal_contact_area_mm2(geometry: Geometry, displacement_mm: float) -> float:
    """Die contact area (mm², full part) of homogeneous compression at this die displacement (mm).

    This is what a press operator can compute from the part drawing and the stroke (volume conservation),
    so it is the area of the measurable stress estimate σ̂ = F/A(d).
    """
    stretch = _stretch(geometry, displacement_mm)
    return sum(b.area_mm2 * s for b, s in zip(blocks(geometry), stretch, strict=True))


class HomogeneousProcess:
    """The analytic Process of the module docstring.

    :param geometry: ``CYLINDER`` or ``BONE``.
    """

    def __init__(self, geometry: Geometry) -> None:
        self.geometry = geometry
        self._blocks = blocks(geometry)
        self._surface: FlowStressSurface | None = None
        self._time_s = 0.0
        self._displacement_mm = 0.0
        self._velocity_mm_s = geometry.initial_velocity_mm_s

    def reset(self, surface: FlowStressSurface) -> Measurement:
        """Start at d = 0, v = the geometry's initial velocity, no load."""
        self._surface = surface
        self._time_s = 0.0
        self._displacement_mm = 0.0
        self._velocity_mm_s = self.geometry.initial_velocity_mm_s
        return Measurement(
            time_s=0.0,
            force_n=0.0,
            die_velocity_mm_s=self._velocity_mm_s,
            displacement_mm=0.0,
            element_stress_mpa=0.0,
            done=False,
            info=self._info(np.zeros(len(self._blocks)), 0.0, 0.0, 0),
        )

    def step(self, die_velocity_mm_s: float) -> Measurement:
        """One control interval at this die velocity (mm/s, > 0)."""
        if self._surface is None:
            raise RuntimeError("reset() must be called before step()")
        g = self.geometry
        if self._at_stroke():
            raise RuntimeError("the episode is done: the stroke has been reached")
        v = die_velocity_mm_s
        ends, reaches_stroke = interval_step_ends(g, self._displacement_mm, v)
        weights = np.diff(ends, prepend=0.0)
        displacement = self._displacement_mm + v * ends
        if reaches_stroke:
            displacement[-1] = g.stroke_mm  # exactly, whatever the round-off of d + v·t
        height = g.half_height_mm - displacement
        rate = v / height
        stresses = np.zeros((len(self._blocks), len(ends)))
        force = np.zeros(len(ends))
        for i, b in enumerate(self._blocks):
            contact = _in_contact(b, g, displacement)
            if not contact.any():
                continue
            strain = np.log(b.half_height_mm / height[contact])
            stresses[i, contact] = self._surface.flow_stress(strain, rate[contact])
            force[contact] += stresses[i, contact] * b.area_mm2 * b.half_height_mm / height[contact]
        group = stresses @ weights / weights.sum()
        governing = int(np.argmax(group))
        self._time_s += float(ends[-1])
        self._displacement_mm = float(displacement[-1])
        self._velocity_mm_s = v
        last_height = float(height[-1])
        block = self._blocks[governing]
        strain_end = math.log(block.half_height_mm / last_height) if group[governing] > 0.0 else 0.0
        return Measurement(
            time_s=self._time_s,
            force_n=float(force @ weights / weights.sum()),
            die_velocity_mm_s=v,
            displacement_mm=self._displacement_mm,
            element_stress_mpa=float(group[governing]),
            done=self._at_stroke(),
            info=self._info(group, strain_end, v / last_height, len(ends)),
        )

    def _at_stroke(self) -> bool:
        return self._displacement_mm >= self.geometry.stroke_mm

    def _info(self, group: np.ndarray, strain: float, rate_per_s: float, substeps: int) -> dict[str, object]:
        stretch = _stretch(self.geometry, self._displacement_mm)
        if self.geometry.name == "cylinder":
            contact = CYLINDER_RADIUS_MM * math.sqrt(stretch[0])
        else:
            contact = sum(b.length_mm * s for b, s in zip(self._blocks, stretch, strict=True))
        return {
            "group_stress_mpa": {b.name: float(s) for b, s in zip(self._blocks, group, strict=True)},
            "plastic_strain": strain,
            "plastic_strain_rate_per_s": rate_per_s,
            "contact_size_mm": contact,
            "fe_increments": substeps,
            "newton_iterations": 0,
            "cutbacks": 0,
        }
