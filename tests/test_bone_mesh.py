"""The plane-strain bone quarter mesh (SPEC §4) and the FE figures drawn from a mesh."""

from __future__ import annotations

import math

import numpy as np
import pytest

from forgerl.errors import InputError
from forgerl.fe.bone_mesh import GROUP_HEIGHT_FRACTION, BoneGeometry, bone_mesh
from forgerl.fe.mesh import Mesh
from forgerl.fe.mesh_plot import plot_deformed_mesh, plot_force_displacement

GEOMETRY = BoneGeometry()
PRESETS = {"default": (), "small": (36, 6)}


@pytest.fixture(params=sorted(PRESETS), scope="module")
def mesh(request: pytest.FixtureRequest) -> Mesh:
    return bone_mesh(*PRESETS[request.param])


def _corners(mesh: Mesh) -> np.ndarray:
    return mesh.nodes[mesh.elements]


def _areas(mesh: Mesh) -> np.ndarray:
    """Signed (shoelace) area of each quad, mm²: positive for counter-clockwise corners."""
    x, z = _corners(mesh)[..., 0], _corners(mesh)[..., 1]
    return 0.5 * np.sum(x * np.roll(z, -1, axis=1) - np.roll(x, -1, axis=1) * z, axis=1)


def _corner_jacobians(mesh: Mesh) -> np.ndarray:
    """Cross products of the two edges at each corner (m, 4): the bilinear map's Jacobian there, × 4."""
    c = _corners(mesh)
    e_next = np.roll(c, -1, axis=1) - c
    e_prev = np.roll(c, 1, axis=1) - c
    return e_next[..., 0] * e_prev[..., 1] - e_next[..., 1] * e_prev[..., 0]


def _centroids(mesh: Mesh, ids: np.ndarray) -> np.ndarray:
    return _corners(mesh)[ids].mean(axis=1)


def test_preset_sizes() -> None:
    assert bone_mesh().n_elements == 96 * 16
    assert 1000 <= bone_mesh().n_elements <= 2500
    assert bone_mesh(36, 6).n_elements == 216
    assert bone_mesh().axisymmetric is False


def test_elements_are_counter_clockwise_and_well_shaped(mesh: Mesh) -> None:
    assert mesh.elements.dtype == np.int64 and mesh.nodes.dtype == np.float64
    assert np.all(_areas(mesh) > 0.0)
    # Positive at every corner, not only on average: no element folds or degenerates.
    assert np.all(_corner_jacobians(mesh) > 0.0)
    edges = np.linalg.norm(np.roll(_corners(mesh), -1, axis=1) - _corners(mesh), axis=2)
    assert np.max(edges.max(axis=1) / edges.min(axis=1)) < 2.0  # near-square elements everywhere
    c = _corners(mesh)
    e_next, e_prev = np.roll(c, -1, axis=1) - c, np.roll(c, 1, axis=1) - c
    lengths = np.linalg.norm(e_next, axis=2) * np.linalg.norm(e_prev, axis=2)
    cosines = np.sum(e_next * e_prev, axis=2) / lengths
    assert np.degrees(np.arccos(cosines)).min() > 35.0  # the skewed top of the transition stays usable


def test_total_area_matches_the_section(mesh: Mesh) -> None:
    # Shaft 10 × 35.5, cosine transition averaging 16 × 15, base 22 × 25 (mm²).
    assert GEOMETRY.area == pytest.approx(10 * 35.5 + 16 * 15 + 22 * 25)
    assert _areas(mesh).sum() == pytest.approx(GEOMETRY.area, rel=5e-3)


def test_every_node_is_used_and_inside_the_section(mesh: Mesh) -> None:
    assert np.array_equal(np.unique(mesh.elements), np.arange(mesh.n_nodes))
    x, z = mesh.nodes[:, 0], mesh.nodes[:, 1]
    assert x.min() == 0.0 and x.max() == pytest.approx(GEOMETRY.half_length)
    assert z.min() == 0.0
    assert np.all(z <= GEOMETRY.height(x) + 1e-9)


def test_symmetry_node_sets(mesh: Mesh) -> None:
    x, z = mesh.nodes[:, 0], mesh.nodes[:, 1]
    assert np.array_equal(np.sort(mesh.symmetry_x_nodes), np.flatnonzero(x == 0.0))
    assert np.array_equal(np.sort(mesh.symmetry_z_nodes), np.flatnonzero(z == 0.0))


def test_surface_nodes_are_the_top_and_the_free_end_face(mesh: Mesh) -> None:
    x, z = mesh.nodes[:, 0], mesh.nodes[:, 1]
    on_top = np.isclose(z, GEOMETRY.height(x), rtol=0.0, atol=1e-9)
    on_end_face = np.isclose(x, GEOMETRY.half_length) & (z > 0.0)
    assert np.array_equal(np.sort(mesh.surface_nodes), np.flatnonzero(on_top | on_end_face))
    surface = mesh.nodes[mesh.surface_nodes]
    in_transition = (surface[:, 0] > GEOMETRY.transition_start) & (surface[:, 0] < GEOMETRY.base_start)
    assert np.any(in_transition)
    assert np.any(np.isclose(surface[:, 1], GEOMETRY.shaft_half_height) & (surface[:, 0] == 0.0))


def test_top_follows_the_profile(mesh: Mesh) -> None:
    top = mesh.nodes[mesh.surface_nodes]
    top = top[top[:, 0] < GEOMETRY.half_length]
    flat_shaft = top[top[:, 0] <= GEOMETRY.transition_start]
    flat_base = top[top[:, 0] >= GEOMETRY.base_start]
    assert np.all(flat_shaft[:, 1] == GEOMETRY.shaft_half_height)
    assert np.all(flat_base[:, 1] == GEOMETRY.base_half_height)
    # Nodes land on both ends of the transition, so the flat tops are meshed exactly.
    assert np.any(top[:, 0] == GEOMETRY.transition_start) and np.any(top[:, 0] == GEOMETRY.base_start)


def test_groups_are_mid_height_blocks_in_the_base_and_the_shaft(mesh: Mesh) -> None:
    assert set(mesh.groups) == {"base", "shaft"}
    base = _centroids(mesh, mesh.groups["base"])
    shaft = _centroids(mesh, mesh.groups["shaft"])
    assert len(base) > 0 and len(shaft) > 0
    assert not set(mesh.groups["base"]) & set(mesh.groups["shaft"])
    base_middle = GEOMETRY.half_length - GEOMETRY.base_length / 2
    assert np.all(np.abs(base[:, 0] - base_middle) <= GEOMETRY.base_length / 6)
    assert np.all(base[:, 1] <= GROUP_HEIGHT_FRACTION * GEOMETRY.base_half_height)
    assert np.all(shaft[:, 0] <= GEOMETRY.base_length / 6)
    assert np.all(shaft[:, 1] <= GROUP_HEIGHT_FRACTION * GEOMETRY.shaft_half_height)
    # Both blocks touch the mid-height plane, where the deformation is largest.
    assert base[:, 1].min() < GEOMETRY.base_half_height / 10
    assert shaft[:, 1].min() < GEOMETRY.shaft_half_height / 5


def test_groups_survive_the_coarsest_mesh() -> None:
    coarse = bone_mesh(3, 1)
    assert len(coarse.groups["base"]) == 1 and len(coarse.groups["shaft"]) == 1
    assert coarse.groups["base"][0] != coarse.groups["shaft"][0]


def test_dies_reach_the_shaft_near_the_paper_strain() -> None:
    assert GEOMETRY.shaft_contact_strain == pytest.approx(math.log(22 / 10))
    assert GEOMETRY.shaft_contact_strain == pytest.approx(0.79, abs=0.01)


def test_custom_geometry_is_meshed() -> None:
    geometry = BoneGeometry(base_length=30.0, transition_length=8.0)
    custom = bone_mesh(40, 8, settings=geometry)
    assert _areas(custom).sum() == pytest.approx(geometry.area, rel=5e-3)
    assert np.all(_corner_jacobians(custom) > 0.0)


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        ({"base_half_height": 0.0}, "base_half_height"),
        ({"shaft_half_height": -1.0}, "shaft_half_height"),
        ({"half_length": float("nan")}, "half_length"),
        ({"transition_length": 0.0}, "transition_length"),
        ({"base_length": float("inf")}, "base_length"),
        ({"shaft_half_height": 25.0}, "shaft_half_height"),
        ({"base_length": 50.0, "transition_length": 30.0}, "half_length"),
    ],
)
def test_bad_geometry_is_refused(changes: dict[str, float], named: str) -> None:
    with pytest.raises(InputError, match=named):
        BoneGeometry(**changes)


@pytest.mark.parametrize(("along", "through"), [(2, 4), (40, 0), (40, 2.5)])
def test_bad_element_counts_are_refused(along: int, through: int) -> None:
    with pytest.raises(InputError, match="elements_"):
        bone_mesh(along, through)


def test_figures_are_written(tmp_path) -> None:
    small = bone_mesh(36, 6)
    # A made-up deformed state: squashed to 70 % height at constant area, strain peaking in the base.
    deformed = small.nodes * np.array([1 / 0.7, 0.7])
    centres = _centroids(small, np.arange(small.n_elements))
    strain = np.exp(-((centres[:, 0] - 63.0) / 10.0) ** 2)
    mesh_png = tmp_path / "mesh.png"
    plot_deformed_mesh(small, deformed, strain, mesh_png, title="bone", die_height_mm=0.7 * 22.0)
    force_png = tmp_path / "force.png"
    d = np.linspace(0.0, 35.0, 50)
    plot_force_displacement(d, 1e5 * (1.0 + d / 10.0), force_png, title="bone")
    for png in (mesh_png, force_png):
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 10_000


def test_figures_refuse_mismatched_arrays(tmp_path) -> None:
    small = bone_mesh(36, 6)
    with pytest.raises(ValueError, match="element_values"):
        plot_deformed_mesh(small, small.nodes, np.zeros(3), tmp_path / "x.png")
    with pytest.raises(ValueError, match="displaced_nodes"):
        plot_deformed_mesh(small, small.nodes[:-1], np.zeros(small.n_elements), tmp_path / "x.png")
    with pytest.raises(ValueError, match="force_n"):
        plot_force_displacement(np.zeros(4), np.zeros(5), tmp_path / "f.png")
