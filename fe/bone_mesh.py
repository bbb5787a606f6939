"""Plane-strain quarter mesh of the bone (turbine-blade preform) section through its length (SPEC §4).

The full part has two bases 44 mm high at its ends and a shaft 20 mm high between them; it is 151 mm long.
The model is the quarter of the section through the length, cut at mid-length (x = 0, the middle of the
shaft) and at mid-height (z = 0): x runs 0 … 75.5 mm towards the free end face of the base, z runs from the
mid-height plane to the top surface. The top die moves down from z = 22 mm.

The paper gives neither the base length nor the shape of the step between shaft and base, so both are
documented defaults here (:class:`BoneGeometry`): each base is 25 mm long with a flat top, and a 15 mm cosine
transition joins it to the shaft, so the flat shaft top spans 0 … 35.5 mm of the quarter::

    z
    22 |                                   ________________
       |                                 /                 |
    10 |________________________________/                  |   base: flat top, free end face at x = 75.5
       |          shaft                  transition        |
     0 +--------------------------------+-------+----------+-> x
       0                             35.5     50.5        75.5   (mm)

The cosine profile has zero slope where it meets the shaft and the base (a C¹ top surface without the corner
a sharp step or a tangent line would leave) and a steepest slope of (22 − 10)·π/(2·15) ≈ 1.26 (51.5°) at its
middle, so the mapped elements stay well shaped.

Contact sequence: the dies touch the flat tops of the bases first, sweep over the transition, and would reach
the shaft top (z = 10 mm) after a stroke of 12 mm per die, at global true strain ln(22/10) ≈ 0.79, if the shaft
kept its height. It does not quite: the bases, spreading under the dies, also flow inwards and upset the shaft
lengthwise (its flat top shortens by ≈ 7 % before contact), so its free top rises by ≈ 0.9 mm and the FE model
(both meshes, μ = 0.1) meets it after ≈ 11.2 mm, global strain ≈ 0.71, with a sharp rise of the force there.

Free end: the end face at x = 75.5 mm folds onto the die as the base barrels. Its nodes land one by one, each
adding a step of ≈ 3–5 % (default mesh) or ≈ 10 % (36 × 6) to the force; the corner element's angle at the
die edge approaches 180° before the next node lands. The solver's line search and die-travel predictor keep
Newton converging through these landings (``forgerl.fe.solver``), so the corner is left square.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from forgerl.errors import InputError
from forgerl.fe.mesh import Mesh, parse_mesh_size
from forgerl.process import BoneSection

# Element groups whose average von Mises stress is σ (SPEC §4: σ = the larger of the two). Both are blocks
# at mid-height, the region that deforms most under flat dies with friction (the shear zones from the die
# edges cross there, away from the dead zones under the dies), and both have the same size in the full part:
# GROUP_WIDTH_FRACTION of the base length wide and the central GROUP_HEIGHT_FRACTION of the local height
# (in the quarter, the lowest GROUP_HEIGHT_FRACTION of the local half-height). A trial compression of the
# default mesh (hardening curve, μ = 0.1, 8.6 mm stroke) put the base's largest mid-height strains at
# reference x ≈ 58 … 66 mm, around the base block. Only the elements at the die edge on the free end face
# strained more; they are left out on purpose: that corner folds onto the die and its strain depends on
# the mesh, so a controller tracking it would track the mesh.
GROUP_WIDTH_FRACTION = 1.0 / 3.0
GROUP_HEIGHT_FRACTION = 0.25

# Points per mm on which the transition's density integral is tabulated before it is inverted; far finer
# than any element, so the node positions do not depend on it.
_TABULATION_POINTS_PER_MM = 200


@dataclass(frozen=True)
class BoneGeometry(BoneSection):
    """The bone section (``forgerl.process.BoneSection``: its defaults are the part every Process uses),
    checked, with what the mesh needs on top. ``depth`` is not read by the mesh (the FE scales the force
    by ``FESettings.bone_depth_mm``)."""

    def __post_init__(self) -> None:
        for name in ("base_half_height", "shaft_half_height", "half_length", "base_length",
                     "transition_length"):
            value = getattr(self, name)
            is_length = isinstance(value, Real) and not isinstance(value, bool)
            if not (is_length and math.isfinite(value) and value > 0.0):
                raise InputError(f"BoneGeometry.{name} = {value!r}: must be a finite length > 0 mm")
        if self.shaft_half_height >= self.base_half_height:
            raise InputError(
                f"BoneGeometry.shaft_half_height = {self.shaft_half_height!r}: must be below "
                f"base_half_height = {self.base_half_height!r} (a bone has a thinner shaft)"
            )
        if self.shaft_flat_length <= 0.0:
            raise InputError(
                f"BoneGeometry: base_length + transition_length = "
                f"{self.base_length + self.transition_length!r} mm must be below half_length = "
                f"{self.half_length!r} mm, leaving a flat shaft at mid-length"
            )

    @property
    def transition_start(self) -> float:
        """x where the transition leaves the shaft top (mm)."""
        return self.shaft_flat_length

    @property
    def base_start(self) -> float:
        """x where the flat base top begins (mm)."""
        return self.half_length - self.base_length

    @property
    def shaft_contact_strain(self) -> float:
        """Global true strain ln(h_base / h_shaft) at which the dies reach the shaft top (≈ 0.79)."""
        return math.log(self.base_half_height / self.shaft_half_height)

    @property
    def shaft_contact_stroke(self) -> float:
        """Die stroke (mm) at which the dies reach the undeformed shaft top: h_base − h_shaft (12 mm)."""
        return self.base_half_height - self.shaft_half_height

    @property
    def area(self) -> float:
        """Area of the quarter section (mm²); the cosine transition averages the two heights."""
        return (self.shaft_half_height * self.shaft_flat_length
                + 0.5 * (self.shaft_half_height + self.base_half_height) * self.transition_length
                + self.base_half_height * self.base_length)

    def height(self, x: np.ndarray | float) -> np.ndarray:
        """Top of the quarter section z = h(x) (mm) at x (mm, 0 … half_length)."""
        x = np.asarray(x, dtype=np.float64)
        return self.transition_half_height(np.clip((x - self.transition_start) / self.transition_length, 0.0, 1.0))


def bone_mesh(elements_along: int = 96, elements_through: int = 16, *,
              settings: BoneGeometry = BoneGeometry()) -> Mesh:
    """Structured quadrilateral mesh of the plane-strain bone quarter.

    Each column of elements spans z = 0 … h(x) with ``elements_through`` elements of equal height, so the top
    edge follows the profile and every column line is vertical. Along x the element width follows the local
    height, dx ∝ h(x), so elements keep one aspect ratio everywhere instead of being 2.2 times flatter in the
    shaft than in the base; the columns are shared out between shaft, transition and base in proportion to
    ∫ dx / h, with nodes exactly at the two ends of the transition. The defaults (96 × 16 = 1536 elements)
    give near-square elements (width/height ≈ 0.95, longest/shortest edge ≤ 1.6; the most skewed, at the top
    of the transition's steepest part, keep corner angles ≥ 38°); ``bone_mesh(36, 6)`` (216 elements) is the
    same shape coarsened for tests. There is no remeshing: at the final stroke the base (strain ≈ 1.6) is
    pressed much flatter than the shaft (≈ 0.8), and its elements with it.

    Nodes are numbered column by column (z fastest), which keeps the half-bandwidth of the stiffness matrix
    at ``2 * (elements_through + 2)`` dofs.

    Element groups (:data:`GROUP_WIDTH_FRACTION`, :data:`GROUP_HEIGHT_FRACTION`):

    - ``"base"``: columns whose centres lie within ± base_length/6 of the middle of the flat base top
      (63 mm for the defaults, the middle of where the dies first press), lowest quarter of the height.
    - ``"shaft"``: columns whose centres lie within base_length/6 of x = 0 (mid-length), lowest quarter of
      the height.

    A mesh too coarse to have an element centre inside a block still gets the nearest column and the bottom
    row, so no group is ever empty.

    :param elements_along: number of elements along x (≥ 3: one at least in shaft, transition and base).
    :param elements_through: number of elements from mid-height to the top (≥ 1).
    :param settings: the section's dimensions (mm).
    :returns: the plane-strain (``axisymmetric=False``) quarter mesh, coordinates in mm.
    :raises InputError: for element counts out of range.
    """
    if not isinstance(elements_along, Integral) or elements_along < 3:
        raise InputError(f"elements_along = {elements_along!r}: must be an integer ≥ 3 "
                         f"(shaft, transition and base need one element each)")
    if not isinstance(elements_through, Integral) or elements_through < 1:
        raise InputError(f"elements_through = {elements_through!r}: must be an integer ≥ 1")
    g = settings
    x_nodes = _column_positions(g, elements_along)
    heights = g.height(x_nodes)
    # The transition's end nodes sit exactly on its ends; snap them to the flat heights so that round-off in
    # the cosine does not tilt the flat tops.
    heights[x_nodes <= g.transition_start] = g.shaft_half_height
    heights[x_nodes >= g.base_start] = g.base_half_height

    n_col = elements_along + 1
    n_row = elements_through + 1
    t = np.linspace(0.0, 1.0, n_row)
    nodes = np.empty((n_col * n_row, 2), dtype=np.float64)
    nodes[:, 0] = np.repeat(x_nodes, n_row)
    nodes[:, 1] = (heights[:, None] * t[None, :]).ravel()

    def node_id(i: np.ndarray | int, j: np.ndarray | int) -> np.ndarray:
        return np.asarray(i) * n_row + np.asarray(j)

    ii, jj = np.meshgrid(np.arange(elements_along), np.arange(elements_through), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    # Counter-clockwise in the (x, z) plane: bottom-left, bottom-right, top-right, top-left.
    elements = np.column_stack([node_id(ii, jj), node_id(ii + 1, jj), node_id(ii + 1, jj + 1),
                                node_id(ii, jj + 1)]).astype(np.int64)

    def element_id(cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        c, r = np.meshgrid(cols, rows, indexing="ij")
        return (c * elements_through + r).ravel().astype(np.int64)

    column_centres = 0.5 * (x_nodes[:-1] + x_nodes[1:])
    rows = _rows_below(elements_through, GROUP_HEIGHT_FRACTION)
    half_width = 0.5 * GROUP_WIDTH_FRACTION * g.base_length
    base_middle = g.half_length - 0.5 * g.base_length
    groups = {
        "base": element_id(_columns_within(column_centres, base_middle - half_width,
                                           base_middle + half_width), rows),
        "shaft": element_id(_columns_within(column_centres, 0.0, half_width), rows),
    }

    all_cols = np.arange(n_col)
    all_rows = np.arange(n_row)
    top = node_id(all_cols, elements_through)
    end_face = node_id(elements_along, all_rows[1:])  # the corner on z = 0 is held by symmetry
    return Mesh(
        nodes=nodes,
        elements=elements,
        groups=groups,
        symmetry_x_nodes=node_id(0, all_rows).astype(np.int64),
        symmetry_z_nodes=node_id(all_cols, 0).astype(np.int64),
        surface_nodes=np.unique(np.concatenate([top, end_face])).astype(np.int64),
        axisymmetric=False,
    )


def bone_mesh_of_size(size: str) -> Mesh:
    """The bone mesh of a size ``"ALONGxTHROUGH"`` (the builder named by ``forgerl.process.BONE``)."""
    along, through = parse_mesh_size(size)
    return bone_mesh(along, through)


def _column_positions(g: BoneGeometry, elements_along: int) -> np.ndarray:
    """x of the column lines (mm): spacing ∝ h(x), with nodes on both ends of the transition."""
    n_tab = max(int(g.transition_length * _TABULATION_POINTS_PER_MM), 2) + 1
    x_tab = np.linspace(g.transition_start, g.base_start, n_tab)
    inv_h = 1.0 / g.height(x_tab)
    # ∫ dx / h over the transition, cumulative (trapezoid rule on the fine table).
    f_tab = np.concatenate([[0.0], np.cumsum(0.5 * (inv_h[1:] + inv_h[:-1]) * np.diff(x_tab))])
    weights = np.array([g.shaft_flat_length / g.shaft_half_height, f_tab[-1],
                        g.base_length / g.base_half_height])
    counts = _share(elements_along, weights)
    shaft = np.linspace(0.0, g.transition_start, counts[0] + 1)
    transition = np.interp(np.linspace(0.0, f_tab[-1], counts[1] + 1), f_tab, x_tab)
    base = np.linspace(g.base_start, g.half_length, counts[2] + 1)
    return np.concatenate([shaft, transition[1:], base[1:]])


def _share(total: int, weights: np.ndarray) -> np.ndarray:
    """Split ``total`` into integers ≥ 1 proportional to ``weights`` (largest remainders)."""
    ideal = (total - len(weights)) * weights / weights.sum()
    counts = np.floor(ideal).astype(np.int64)
    left = total - len(weights) - int(counts.sum())
    counts[np.argsort(counts - ideal)[:left]] += 1
    return counts + 1


def _columns_within(centres: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Indices of the columns centred in [lo, hi]; the nearest column to the interval if none is."""
    inside = np.flatnonzero((centres >= lo) & (centres <= hi))
    if inside.size:
        return inside
    return np.array([int(np.argmin(np.abs(centres - 0.5 * (lo + hi))))])


def _rows_below(elements_through: int, fraction: float) -> np.ndarray:
    """Rows whose centres lie in the lowest ``fraction`` of the height; at least the bottom row."""
    centres = (np.arange(elements_through) + 0.5) / elements_through
    inside = np.flatnonzero(centres <= fraction)
    return inside if inside.size else np.array([0])
