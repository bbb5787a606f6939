"""Frictionless homogeneous compression: a cheap analytic stand-in for the FE Process.

The workpiece is one or more rigid-plastic blocks squeezed between flat frictionless dies. A block of
initial half-height h_b (mm) and footprint A_b (mm², full part) touches the die once the die displacement d
reaches H − h_b (H = the geometry's half-height, the tallest block); from then on its current half-height
is h = H − d, its true strain ε = ln(h_b/h), its strain rate ε̇ = v/h, its stress σ = surface(ε, ε̇), and
volume conservation makes its footprint A_b·h_b/h. The die force is Σ σ·A over the blocks in contact.

The blocks are part of the geometry record (``Geometry.blocks``, ``forgerl.process``):

- Cylinder: one block, h_b = 4 mm, A_b = π·2.5² mm² (the Ø 5 mm sample).
- Bone: the FE part's section (``forgerl.process.BONE_SECTION``, the one ``forgerl.fe.bone_mesh`` meshes):
  the two bases (h_b = 22 mm), the two cosine transitions cut into thin slices, each touched when the die
  reaches its height, and the shaft (h_b = 10 mm, in contact from d = 12 mm, global strain 0.79), at the
  FE's plane-strain depth, so volume conservation stretches only the length. The force at the stroke is
  ≈ 1.2 MN at 61 MPa, inside the observation scale ``BONE.force_scale_n`` (set by the 3D FE, whose
  friction raises it to ≈ 2.3 MN). The measured stress is the larger of the base and shaft group stresses,
  as SPEC §4 defines σ for the bone; a group not yet in contact reports 0 MPa; the transitions carry force
  but are not measured, as in the FE.

``stress_factor`` scales every flow stress the model reads: a biased model of the same press, the
cheapest stand-in for a learned surrogate with a systematic error (tests and CLI runs of the registries).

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

from forgerl.errors import InputError
from forgerl.process import Geometry, Measurement, interval_step_ends

if TYPE_CHECKING:
    from forgerl.material.surface import FlowStressSurface

@dataclass(frozen=True)
class HomogeneousState:
    """A branch point of a homogeneous episode (``get_state``): immutable, so it can be restored again."""

    surface: FlowStressSurface | None
    time_s: float
    displacement_mm: float
    velocity_mm_s: float


class HomogeneousProcess:
    """The analytic Process of the module docstring.

    :param geometry: ``CYLINDER`` or ``BONE`` (any geometry record with blocks).
    :param stress_factor: factor (> 0) on every flow stress read from the surface: 1 is the plain model, other
        values a biased stand-in.
    """

    def __init__(self, geometry: Geometry, stress_factor: float = 1.0) -> None:
        if not (isinstance(stress_factor, (int, float)) and math.isfinite(stress_factor) and stress_factor > 0.0):
            raise InputError(f"stress_factor {stress_factor!r} is not allowed; it must be a finite number > 0")
        self.geometry = geometry
        self.stress_factor = float(stress_factor)
        self._blocks = geometry.blocks
        self._heights = np.array([b.half_height_mm for b in self._blocks])
        self._areas = np.array([b.area_mm2 for b in self._blocks])
        self._groups = tuple(dict.fromkeys(b.group for b in self._blocks if b.group is not None))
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
            info=self._info(np.zeros(len(self._groups)), 0.0, 0.0, 0),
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
        # All blocks × substeps at once (the bone has dozens of transition slices): one surface lookup.
        block_heights = self._heights[:, None]
        contact = displacement[None, :] >= g.half_height_mm - block_heights
        stretch = np.where(contact, block_heights / height[None, :], 1.0)
        stresses = np.zeros(contact.shape)
        strain_rate = np.broadcast_to(rate, contact.shape)
        stresses[contact] = self.stress_factor * self._surface.flow_stress(np.log(stretch[contact]),
                                                                           strain_rate[contact])
        force = (stresses * self._areas[:, None] * stretch).sum(axis=0)
        block_means = stresses @ weights / weights.sum()
        group = np.array([block_means[self._members(name)].mean() for name in self._groups])
        governing = int(np.argmax(group))
        self._time_s += float(ends[-1])
        self._displacement_mm = float(displacement[-1])
        self._velocity_mm_s = v
        last_height = float(height[-1])
        block = self._blocks[self._members(self._groups[governing])[0]]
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

    def _members(self, group: str) -> list[int]:
        """Indices of the blocks of a stress group; a group's stress is the mean of its blocks'."""
        return [i for i, b in enumerate(self._blocks) if b.group == group]

    def _at_stroke(self) -> bool:
        return self._displacement_mm >= self.geometry.stroke_mm

    def _info(self, group: np.ndarray, strain: float, rate_per_s: float, substeps: int) -> dict[str, object]:
        stretch = self.geometry.block_stretch(self._displacement_mm)
        # Plane blocks widen along their length; an axisymmetric block (length 0) along its radius.
        contact = sum(b.length_mm * s if b.length_mm else math.sqrt(b.area_mm2 * s / math.pi)
                      for b, s in zip(self._blocks, stretch, strict=True))
        return {
            "group_stress_mpa": {name: float(s) for name, s in zip(self._groups, group, strict=True)},
            "plastic_strain": strain,
            "plastic_strain_rate_per_s": rate_per_s,
            "contact_size_mm": contact,
            "fe_increments": substeps,
            "newton_iterations": 0,
            "cutbacks": 0,
        }

    def get_state(self) -> HomogeneousState:
        """The branch point of the episode so far (``forgerl.process.BranchableProcess``)."""
        return HomogeneousState(self._surface, self._time_s, self._displacement_mm, self._velocity_mm_s)

    def set_state(self, state: HomogeneousState) -> None:
        """Continue from a state of ``get_state``."""
        self._surface = state.surface
        self._time_s, self._displacement_mm = state.time_s, state.displacement_mm
        self._velocity_mm_s = state.velocity_mm_s
