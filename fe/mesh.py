"""Quadrilateral meshes of the symmetric FE models (SPEC §4).

Coordinates are in mm: x is the radius r (axisymmetric) or the length coordinate (plane strain), z the
height above the mid-height symmetry plane. The top die moves down onto the part from above.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from forgerl.errors import InputError
from forgerl.process import CYLINDER, CYLINDER_RADIUS_MM

CYLINDER_HALF_HEIGHT_MM = CYLINDER.half_height_mm
DEFAULT_CYLINDER_MESH = CYLINDER.default_mesh


@dataclass(frozen=True)
class Mesh:
    """A 2D mesh of 4-node quadrilaterals.

    :param nodes: (n, 2) float64 reference coordinates (x, z) in mm.
    :param elements: (m, 4) int64 node ids per element, counter-clockwise.
    :param groups: named element-id sets (``"chosen"`` for the cylinder, ``"base"``/``"shaft"`` for the bone).
    :param symmetry_x_nodes: node ids on x = 0 (u_x = 0).
    :param symmetry_z_nodes: node ids on z = 0 (u_z = 0).
    :param surface_nodes: node ids that may touch the top die: the top face and the free lateral surface
        that folds over as the part barrels.
    :param axisymmetric: True: x is the radius and the model is a quarter of an axisymmetric part;
        False: plane strain per mm of depth.
    """

    nodes: np.ndarray
    elements: np.ndarray
    groups: dict[str, np.ndarray] = field(default_factory=dict)
    symmetry_x_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    symmetry_z_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    surface_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    axisymmetric: bool = True

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def n_elements(self) -> int:
        return int(self.elements.shape[0])


def parse_mesh_size(text: str) -> tuple[int, int]:
    """Parse ``"NRxNZ"`` (e.g. ``"20x32"``) into positive element counts (radial, axial)."""
    # At most 9 digits: longer ones are no mesh anyway, and int() refuses strings past 4300 digits.
    match = re.fullmatch(r"\s*(\d{1,9})\s*[xX]\s*(\d{1,9})\s*", text)
    if match is None:
        raise InputError(f"mesh {text!r} does not parse; expected NRxNZ with positive integers, e.g. '20x32'")
    nr, nz = int(match.group(1)), int(match.group(2))
    if nr < 1 or nz < 1:
        raise InputError(f"mesh {text!r} needs at least one element in each direction")
    return nr, nz


def structured_quads(x_edges: np.ndarray, z_edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and counter-clockwise quads of the tensor grid x_edges × z_edges (node id = j·(nx+1) + i)."""
    nx, nz = len(x_edges) - 1, len(z_edges) - 1
    xx, zz = np.meshgrid(x_edges, z_edges)
    nodes = np.column_stack([xx.ravel(), zz.ravel()]).astype(np.float64)
    i, j = np.meshgrid(np.arange(nx), np.arange(nz))
    first = (j * (nx + 1) + i).ravel()
    elements = np.column_stack([first, first + 1, first + nx + 2, first + nx + 1]).astype(np.int64)
    return nodes, elements


def cylinder_mesh(
    size: str | tuple[int, int] = DEFAULT_CYLINDER_MESH,
    radius_mm: float = CYLINDER_RADIUS_MM,
    half_height_mm: float = CYLINDER_HALF_HEIGHT_MM,
) -> Mesh:
    """Quarter axisymmetric cylinder (r 0 … radius, z 0 … half height), uniform NR × NZ quads.

    The group ``"chosen"`` holds the one element at the specimen centre (r = 0, z = 0): the dead zones under
    the dies push the deformation to the centre, so it has the largest equivalent plastic strain and strain
    rate of the bulk (ε̄p ≈ 1.0 at 0.8 global strain), hence the highest flow stress, where the paper chose
    its element. Only the die-edge corner, where the free surface folds onto the die, strains more
    (≈ 1.2); its stress is set by the contact corner, not by the material, so it is not a measurement
    point. ``FESettings.chosen_element`` (``--element``) picks another.
    """
    nr, nz = parse_mesh_size(size) if isinstance(size, str) else size
    if nr < 1 or nz < 1:
        raise InputError(f"mesh {nr}x{nz} needs at least one element in each direction")
    nodes, elements = structured_quads(np.linspace(0.0, radius_mm, nr + 1), np.linspace(0.0, half_height_mm, nz + 1))
    i = np.arange(nodes.shape[0]) % (nr + 1)
    j = np.arange(nodes.shape[0]) // (nr + 1)
    return Mesh(
        nodes=nodes,
        elements=elements,
        groups={"chosen": np.array([0], np.int64)},
        symmetry_x_nodes=np.flatnonzero(i == 0).astype(np.int64),
        symmetry_z_nodes=np.flatnonzero(j == 0).astype(np.int64),
        surface_nodes=np.flatnonzero((j == nz) | ((i == nr) & (j > 0))).astype(np.int64),
        axisymmetric=True,
    )
