"""Hexahedral meshes of the 3D model: a box (verification) and the 1/8 bone (SPEC §4).

Coordinates in mm: x along the part (from the mid-length plane), y across its width (from the mid-width
plane), z up (from the mid-height plane). The top die moves down in −z. Symmetry planes: x = 0 (u_x = 0),
y = 0 (u_y = 0), z = 0 (u_z = 0).

The 1/8 bone is the plane-strain quarter section of ``forgerl.fe.bone_mesh`` (same profile, same base,
transition and shaft lengths, same columns and rows) extruded over the half-width 0 … W/2 in
``elements_width`` layers of equal thickness.

Width (``BoneSection.depth``, default 40 mm, a parameter: ``bone_depth_mm`` of the FE backend): the paper
gives none. A turbine-blade preform is a bar whose root block (the base) is about as wide as it is high, so
that the root of the blade forged from it is a compact, near-square section; 40 mm against the base's 44 mm
height is such a block, and it is the depth the plane-strain section and the homogeneous stand-in already
use for their force, so the three bone models describe the same part. With it the shaft (20 mm high) is
2 : 1 wide and the dies see a plan area of 151 × 40 mm.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from numbers import Integral, Real

import numpy as np

from forgerl.errors import InputError
from forgerl.fe.bone_mesh import BoneGeometry, bone_mesh
from forgerl.fe.mesh import Mesh, structured_quads
from forgerl.process import BONE_SECTION

GROUP_DEPTH_FRACTION = 0.5
"""The σ groups of the 3D bone take the width layers whose centres lie in the inner half of the half-width:
the part's middle, away from the free side face (whose bulge and die-edge corner depend on the mesh)."""

DEFAULT_BONE_3D_MESH = "24x4x4"
"""ALONG × WIDTH × THROUGH elements of the 1/8 bone (384 hexahedra): a fixed-profile episode in ≈ 30–40 s on
one shared core; its final force is within 0.6 % of the 32x6x6 mesh's (``README``, FE section)."""


@dataclass(frozen=True)
class HexMesh(Mesh):
    """A 3D mesh of 8-node hexahedra (node order of ``forgerl.fe.hex_kernels.HEX_NODE_XI``): a ``Mesh`` with
    nodes (n, 3) (x, y, z) in mm, elements (m, 8) of positive Jacobian and a third symmetry plane.

    :param symmetry_y_nodes: node ids on y = 0 (u_y = 0), besides ``symmetry_x_nodes`` (x = 0) and
        ``symmetry_z_nodes`` (z = 0).
    ``surface_nodes`` are every node of the free surfaces (top, end face, side face), so the sides that fold
    over as the part barrels land on the die; ``axisymmetric`` is False.
    """

    symmetry_y_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    axisymmetric: bool = False


def parse_mesh_size_3d(text: str) -> tuple[int, int, int]:
    """Parse ``"ALONGxWIDTHxTHROUGH"`` (e.g. ``"24x4x4"``) into positive element counts."""
    pattern = r"\s*(\d{1,9})\s*[xX]\s*(\d{1,9})\s*[xX]\s*(\d{1,9})\s*"
    match = re.fullmatch(pattern, text) if isinstance(text, str) else None
    if match is None:
        raise InputError(f"3D mesh {text!r} does not parse; expected ALONGxWIDTHxTHROUGH with positive integers, "
                         f"e.g. {DEFAULT_BONE_3D_MESH!r}")
    counts = (int(match.group(1)), int(match.group(2)), int(match.group(3)))
    if min(counts) < 1:
        raise InputError(f"3D mesh {text!r} needs at least one element in each direction")
    return counts


def extrude(nodes_2d: np.ndarray, quads: np.ndarray, y_edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hexahedra of a counter-clockwise (x, z) quad mesh extruded over the y layers ``y_edges``.

    Node id = layer · n_2d + the 2D node id; element id = layer · m_2d + the 2D element id.
    """
    n2, layers = nodes_2d.shape[0], y_edges.size - 1
    nodes = np.empty(((layers + 1) * n2, 3))
    nodes[:, 0] = np.tile(nodes_2d[:, 0], layers + 1)
    nodes[:, 1] = np.repeat(y_edges, n2)
    nodes[:, 2] = np.tile(nodes_2d[:, 1], layers + 1)
    k = np.repeat(np.arange(layers), quads.shape[0]) * n2
    q = np.tile(quads, (layers, 1))
    # (x, z) quad n0 … n3 = bottom-left, bottom-right, top-right, top-left; ξ → x, η → y, ζ → z.
    elements = np.column_stack([q[:, 0] + k, q[:, 1] + k, q[:, 1] + k + n2, q[:, 0] + k + n2,
                                q[:, 3] + k, q[:, 2] + k, q[:, 2] + k + n2, q[:, 3] + k + n2])
    return nodes, elements.astype(np.int64)


def box_mesh(nx: int, ny: int, nz: int, lengths: tuple[float, float, float]) -> HexMesh:
    """The box 0 … lx × 0 … ly × 0 … lz in nx × ny × nz equal hexahedra (1/8 of a block on flat dies).

    Surface nodes: the top face and the two free side faces x = lx, y = ly. Group ``"all"``: every element.
    """
    for name, count in (("nx", nx), ("ny", ny), ("nz", nz)):
        if not isinstance(count, Integral) or count < 1:
            raise InputError(f"box mesh {name} = {count!r}: must be an integer ≥ 1")
    lx, ly, lz = lengths
    for length in lengths:
        if not (isinstance(length, Real) and math.isfinite(length) and length > 0.0):
            raise InputError(f"box mesh lengths {lengths!r}: each must be a finite length > 0 mm")
    nodes_2d, quads = structured_quads(np.linspace(0.0, lx, nx + 1), np.linspace(0.0, lz, nz + 1))
    nodes, elements = extrude(nodes_2d, quads, np.linspace(0.0, ly, ny + 1))
    x, y, z = nodes.T
    tol = 1e-9 * max(lengths)
    free = (z > lz - tol) | (((x > lx - tol) | (y > ly - tol)) & (z > tol))
    return HexMesh(
        nodes=nodes, elements=elements, groups={"all": np.arange(elements.shape[0], dtype=np.int64)},
        symmetry_x_nodes=np.flatnonzero(x < tol), symmetry_y_nodes=np.flatnonzero(y < tol),
        symmetry_z_nodes=np.flatnonzero(z < tol), surface_nodes=np.flatnonzero(free),
    )


def bone_mesh_3d(elements_along: int = 24, elements_width: int = 4, elements_through: int = 4, *,
                 width_mm: float = BONE_SECTION.depth, settings: BoneGeometry | None = None) -> HexMesh:
    """The 1/8 bone (module docstring): the quarter section ``bone_mesh(elements_along, elements_through)``
    extruded over the half-width ``width_mm / 2`` in ``elements_width`` layers.

    Groups ``"base"`` and ``"shaft"``: the 2D section's groups (mid-height blocks in the middle of the base
    and at mid-length, ``forgerl.fe.bone_mesh``) in the width layers centred in the inner
    :data:`GROUP_DEPTH_FRACTION` of the half-width (at least the layer at y = 0).

    :raises InputError: for element counts out of range or a width that is not a length > 0.
    """
    if not isinstance(elements_width, Integral) or elements_width < 1:
        raise InputError(f"elements_width = {elements_width!r}: must be an integer ≥ 1")
    if not (isinstance(width_mm, Real) and not isinstance(width_mm, bool) and math.isfinite(width_mm)
            and width_mm > 0.0):
        raise InputError(f"bone width {width_mm!r} mm: must be a finite length > 0 mm")
    section = bone_mesh(elements_along, elements_through, settings=settings or BoneGeometry())
    half_width = 0.5 * width_mm
    y_edges = np.linspace(0.0, half_width, elements_width + 1)
    nodes, elements = extrude(section.nodes, section.elements, y_edges)
    n2, m2 = section.n_nodes, section.n_elements
    layer_centres = 0.5 * (y_edges[:-1] + y_edges[1:])
    layers = np.flatnonzero(layer_centres <= GROUP_DEPTH_FRACTION * half_width)
    layers = layers if layers.size else np.array([0])
    groups = {name: (layers[:, None] * m2 + ids[None, :]).ravel().astype(np.int64)
              for name, ids in section.groups.items()}
    all_layers = np.arange(elements_width + 1)
    surface_2d = section.surface_nodes
    side = np.arange(n2)[section.nodes[:, 1] > 0.0] + elements_width * n2  # side face y = W/2, off z = 0
    surface = np.unique(np.concatenate([(all_layers[:, None] * n2 + surface_2d[None, :]).ravel(), side]))

    def all_layers_of(ids_2d: np.ndarray) -> np.ndarray:
        return (all_layers[:, None] * n2 + ids_2d[None, :]).ravel().astype(np.int64)

    return HexMesh(
        nodes=nodes, elements=elements, groups=groups,
        symmetry_x_nodes=all_layers_of(section.symmetry_x_nodes),
        symmetry_y_nodes=np.arange(n2, dtype=np.int64),
        symmetry_z_nodes=all_layers_of(section.symmetry_z_nodes),
        surface_nodes=surface.astype(np.int64),
    )


def bone_mesh_3d_of_size(size: str, width_mm: float = BONE_SECTION.depth) -> HexMesh:
    """The 1/8 bone mesh of a size ``"ALONGxWIDTHxTHROUGH"``."""
    along, width, through = parse_mesh_size_3d(size)
    return bone_mesh_3d(along, width, through, width_mm=width_mm)

