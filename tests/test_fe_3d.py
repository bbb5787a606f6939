"""Verification of the 3D hexahedral model against physics, on small meshes (each test a few seconds).

The values measured when the tests were written are quoted in each docstring.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forgerl.errors import InputError
from forgerl.fe import hex_kernels
from forgerl.fe.bone_mesh import BoneGeometry
from forgerl.fe.hex_mesh import HexMesh, bone_mesh_3d, box_mesh, extrude, parse_mesh_size_3d
from forgerl.fe.mesh import CYLINDER_HALF_HEIGHT_MM, CYLINDER_RADIUS_MM, cylinder_mesh, structured_quads
from forgerl.fe.process import FEProcess, FESettings, fe_process
from forgerl.fe.solver import SolverSettings
from forgerl.fe.solver3d import Solver3D
from forgerl.fe.vtk import VTKSeries, read_vtu
from forgerl.limits import check_mesh
from forgerl.material.material import load_parameters
from forgerl.material.surface import FlowStressSurface, synthetic_surface
from forgerl.material.yield_table import YieldTable, rate_independent_table
from forgerl.process import BONE, BONE_SECTION, CYLINDER
from tests.test_fe_verification import assert_patch_reproduced

MATERIAL = load_parameters()
E_MPA, NU = MATERIAL.youngs_modulus_mpa, MATERIAL.poisson_ratio
SMOOTH_TABLE = YieldTable(np.array([0.0, 2.0]), np.array([-6.0, 1.0]), np.array([[100.0, 140.0], [160.0, 200.0]]))
"""Bilinear in ε̄p and log10 ε̄̇p on one grid cell: smooth, so finite differences see no table kinks."""
PERFECTLY_PLASTIC = rate_independent_table(np.array([0.0, 2.0]), np.array([60.0, 60.0]))


def _settings(friction: float, slip_velocity_mm_s: float = 1e-4) -> SolverSettings:
    return SolverSettings(youngs_modulus_mpa=E_MPA, poisson=NU, friction=friction,
                          slip_velocity_mm_s=slip_velocity_mm_s)


def _element_state(solver: Solver3D, u: np.ndarray, dt: float, with_tangent: bool):
    """Element forces (m, 24), tangents (m, 24, 24) and the trial state at u from the committed state."""
    ok, trial = solver._element_call(u, dt, with_tangent)
    assert ok
    return solver._force.copy(), solver._tangent.copy(), trial


@pytest.fixture(scope="module")
def surface() -> FlowStressSurface:
    return synthetic_surface(0, scale=1.115)


def test_frictionless_block_follows_the_surface_with_uniform_plastic_strain(surface: FlowStressSurface) -> None:
    """1/8 of a block (2.5 × 2.5 × 4 mm, 2×2×3 hexahedra) with the cylinder's material (the rate-dependent
    surface, λ = 1.115) pressed frictionless at 0.02 mm/s to 0.8 true strain in 40 increments: every Gauss
    point has the same ε̄p, and the die force is σ_y(ε̄p, ε̄̇p)·A(h), A(h) = A_0·h_0/h.

    Measured: ε̄p spread ≤ 2.1e-5 relative (first increment; 1.1e-6 at the end), force error ≤ 5.5e-7.
    """
    table = surface.yield_table(E_MPA)
    solver = Solver3D(box_mesh(2, 2, 3, (2.5, 2.5, 4.0)), table, _settings(0.0), top_z=4.0)
    velocity, increments = 0.02, 40
    dt = CYLINDER.stroke_mm / velocity / increments
    for k in range(1, increments + 1):
        solver.advance(dt, velocity)
        if k not in (1, 10, 25, 40):
            continue
        strain, rate = solver.state.plastic_strain, solver.state.plastic_rate
        assert np.ptp(strain) <= 1e-4 * strain.mean() and np.ptp(rate) <= 1e-4 * rate.mean()
        flow = table(float(strain.mean()), float(rate.mean()))
        area = 2.5 * 2.5 * 4.0 / (4.0 - solver.state.die_displacement_mm)
        assert abs(solver.die_force() / (flow * area) - 1.0) < 1e-4
    assert solver.state.plastic_strain.mean() == pytest.approx(math.log(4.0 / (4.0 - CYLINDER.stroke_mm)), rel=2e-3)


def test_patch_test_reproduces_a_linear_field_on_a_distorted_mesh() -> None:
    """A homogeneous deformation (full gradient with shear, ε̄p ≈ 0.2) prescribed on the boundary of a distorted
    3×3×3 patch (interior nodes moved by up to ±1/4 of an element) is reproduced exactly inside, with the
    same stress at every Gauss point.

    Measured: displacement error 1.0e-14 mm, stress spread 6e-15 relative, ε̄p = 0.215 uniform to 1e-14.
    """
    nodes_2d, quads = structured_quads(np.linspace(1.0, 3.0, 4), np.linspace(0.0, 3.0, 4))
    nodes, elements = extrude(nodes_2d, quads, np.linspace(0.5, 2.5, 4))
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    boundary = np.any(np.isclose(nodes, lo) | np.isclose(nodes, hi), axis=1)
    rng = np.random.default_rng(1)
    nodes[~boundary] += rng.uniform(-0.17, 0.17, (int((~boundary).sum()), 3))
    patch = HexMesh(nodes=nodes, elements=elements)  # no symmetry planes, no die
    gradient = np.array([[-0.1, 0.07, 0.02], [0.05, 0.15, -0.04], [0.15, 0.03, 0.2]])
    exact = nodes @ gradient.T
    fixed = np.flatnonzero(np.repeat(boundary, 3))
    table = rate_independent_table(np.array([0.0, 2.0]), np.array([60.0, 90.0]))
    solver = Solver3D(patch, table, _settings(0.0), top_z=100.0, fixed_dofs=fixed)
    assert_patch_reproduced(solver, exact, fixed, min_strain=0.1)


@pytest.fixture(scope="module")
def barrelled() -> tuple[Solver3D, np.ndarray]:
    """2×2×2 box compressed with friction μ = 0.3 to a barrelled, plastic state; and a trial point of the next
    increment off the equilibrium path in every direction."""
    solver = Solver3D(box_mesh(2, 2, 2, (2.5, 2.0, 3.0)), SMOOTH_TABLE,
                      SolverSettings(youngs_modulus_mpa=134000.0, poisson=0.24, friction=0.3, slip_velocity_mm_s=1e-3),
                      top_z=3.0)
    for _ in range(6):
        solver.advance(2.0, 0.05)
    rng = np.random.default_rng(1)
    u = solver.state.u + 0.6 * solver.state.last_du + 2e-4 * rng.standard_normal(solver.state.u.size)
    return solver, u


def test_element_tangent_matches_central_differences(barrelled: tuple[Solver3D, np.ndarray]) -> None:
    """Every column of every element tangent at a barrelled, plastic trial point against central differences
    of the element force (h = 1e-6 mm); tolerance ≈ 10× the error measured, 1.4e-9 relative to the element's
    largest entry."""
    solver, u = barrelled
    dt = 0.5
    _, tangent, trial = _element_state(solver, u, dt, with_tangent=True)
    assert np.all(trial[3] > 0.0), "every Gauss point must be on the plastic branch"
    worst = 0.0
    for e in range(solver.mesh.n_elements):
        for k in range(24):
            dof = 3 * solver.mesh.elements[e, k // 3] + k % 3
            h = 1e-6
            up, um = u.copy(), u.copy()
            up[dof] += h
            um[dof] -= h
            column = (_element_state(solver, up, dt, False)[0][e] - _element_state(solver, um, dt, False)[0][e])
            worst = max(worst, np.abs(column / (2 * h) - tangent[e, :, k]).max() / np.abs(tangent[e]).max())
    assert worst < 1.5e-8, f"analytic tangent differs from central differences by {worst:.2e} (relative)"


def test_global_newton_matrix_with_contact_and_friction_matches_central_differences(
        barrelled: tuple[Solver3D, np.ndarray]) -> None:
    """The assembled Newton matrix (elements, penalty contact, isotropic arctan friction μ = 0.3) against central
    differences of the residual, every free dof of the barrelled box at a trial point with the top nodes in
    contact and slipping (|f_t| up to 0.54 μ f_n: inside the arctan transition). Measured 1.6e-9 relative
    to the largest entry; tolerance about 10× that."""
    solver, u = barrelled
    dt = 0.5
    travel = 0.6 * solver.state.last_travel_mm
    die_z = solver.top_z - solver.state.die_displacement_mm - travel
    slip = solver._slip_scale(dt, travel)
    solver._evaluate(u, dt, die_z, slip)
    assert np.count_nonzero(solver._contact[0]) >= 4, "the test needs nodes in contact"
    matrix = solver.pattern.matrix(solver._tangent, solver._contact[2]).toarray()
    worst = 0.0
    for dof in np.flatnonzero(~solver.fixed):
        h = 1e-7
        up, um = u.copy(), u.copy()
        up[dof] += h
        um[dof] -= h
        column = (solver._evaluate(up, dt, die_z, slip)[1] - solver._evaluate(um, dt, die_z, slip)[1]) / (2 * h)
        free = ~solver.fixed
        worst = max(worst, np.abs(column[free] - matrix[free, dof]).max())
    assert worst < 2e-8 * np.abs(matrix).max(), worst / np.abs(matrix).max()


def test_a_rigid_rotation_rotates_forces_and_stresses(barrelled: tuple[Solver3D, np.ndarray]) -> None:
    """Objectivity of the incremental update: rotating the current configuration of a plastic trial point by
    35° about an oblique axis rotates every nodal force (f' = R f) and the Kirchhoff stress (τ' = R τ Rᵀ)
    and leaves Δγ unchanged. Measured: force error 2.0e-13, stress error 2.6e-13, Δγ 1.2e-14 (relative to the
    largest)."""
    solver, u = barrelled
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    angle = math.radians(35.0)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rotation = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k
    x = solver.mesh.nodes + u.reshape(-1, 3)
    u_rotated = (x @ rotation.T - solver.mesh.nodes).ravel()
    force, _, trial = _element_state(solver, u, 0.5, False)
    force_r, _, trial_r = _element_state(solver, u_rotated, 0.5, False)
    expected = (force.reshape(-1, 8, 3) @ rotation.T).reshape(force.shape)
    assert np.abs(force_r - expected).max() <= 1e-10 * np.abs(force).max()
    i, j = np.array(hex_kernels.VOIGT).T
    tau = np.zeros(trial[1].shape[:2] + (3, 3))
    tau[..., i, j] = trial[1]
    tau[..., j, i] = trial[1]
    rotated = rotation @ tau @ rotation.T
    assert np.abs(trial_r[1] - rotated[..., i, j]).max() <= 1e-10 * np.abs(trial[1]).max()
    np.testing.assert_allclose(trial_r[3], trial[3], rtol=1e-10)


class _FixedSlipLength(Solver3D):
    """Control for the step test: a fixed regularisation *length* (2e-4 mm), which the slip of an increment
    is measured against, so its friction depends on the increment size."""

    def _slip_scale(self, dt: float, travel: float) -> float:
        return 2e-4


def _friction_forces(solver_class: type[Solver3D]) -> list[float]:
    """Die force of a 3×3×3 box, perfectly plastic, μ = 0.3, pressed by 0.4 mm in 20, 40 and 80 increments."""
    forces = []
    for increments in (20, 40, 80):
        solver = solver_class(box_mesh(3, 3, 3, (3.0, 3.0, 2.0)), PERFECTLY_PLASTIC, _settings(0.3, 1e-3), top_z=2.0)
        velocity, stroke = 0.01, 0.4
        for _ in range(increments):
            solver.advance(stroke / velocity / increments, velocity)
        forces.append(solver.die_force())
    return forces


def test_friction_force_does_not_change_when_the_step_is_halved() -> None:
    """1/8 of a 6 × 6 × 4 mm block, perfectly plastic 60 MPa, μ = 0.3, pressed by 0.4 mm (20 % of its height) in
    20, 40 and 80 increments. With the fixed slip-velocity regularisation (1e-3 mm/s) halving the step changes
    the die force by 4.4e-4 and then 2.0e-4: what is left is the first-order error of the backward-Euler path
    (it halves with the step), not the friction law. The control, a fixed slip length, changes it by −1.0e-3
    and then −2.5e-3: friction weakens as the steps shrink, without limit. Friction is active: the
    frictionless force is exact (675.000 N = 60 MPa × 9 mm² × 2/1.6) and 15 % lower."""
    fixed = _friction_forces(Solver3D)
    control = _friction_forces(_FixedSlipLength)
    changes = [abs(fixed[1] / fixed[0] - 1.0), abs(fixed[2] / fixed[1] - 1.0)]
    assert changes[0] < 1e-3 and changes[1] < 0.6 * changes[0], changes
    control_changes = [abs(control[1] / control[0] - 1.0), abs(control[2] / control[1] - 1.0)]
    assert control_changes[1] > 1.5 * control_changes[0] and control_changes[1] > 5.0 * changes[1], control_changes
    assert fixed[2] > 1.1 * 60.0 * 3.0 * 3.0 * 2.0 / 1.6


def test_vtk_series_reads_back_the_solver_state(tmp_path, barrelled: tuple[Solver3D, np.ndarray]) -> None:
    """A written VTU holds the deformed points, ε̄p, von Mises stress and a contact pressure whose integral over
    the contact faces is the die force; the .pvd lists it. Also for the 2D cylinder section."""
    solver, _ = barrelled
    series = VTKSeries(tmp_path, "box")
    path = series.write(solver, 12.0)
    data = read_vtu(path)
    np.testing.assert_allclose(data["Points"], solver.displaced_nodes(), rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(data["plastic_strain"], solver.element_plastic_strain(), rtol=1e-8)
    np.testing.assert_allclose(data["von_mises_mpa"], solver.element_stress(), rtol=1e-8)
    assert data["connectivity"].size == 8 * solver.mesh.n_elements
    pressure = data["contact_pressure_mpa"][solver.mesh.surface_nodes]
    faces, area = solver.contact_faces()
    touching = np.zeros(solver.mesh.n_nodes, bool)
    touching[solver.mesh.surface_nodes[solver.state.contact_normal > 0.0]] = True
    assert pressure.max() > 0.0 and solver.contact_area() > 0.0
    # Σ p_node × share_node = the force of the nodes that have a share (corner-only contacts have none).
    share = np.divide(solver.state.contact_normal, pressure, out=np.zeros_like(pressure), where=pressure > 0.0)
    assert share.sum() == pytest.approx(solver.contact_area(), rel=1e-8)
    assert 'file="box_0000.vtu"' in series.pvd_path.read_text() and 'timestep="12"' in series.pvd_path.read_text()
    # 2D: the axisymmetric section as quads at y = 0, pressure × ring area = the die force.
    from forgerl.fe.solver import Solver

    cylinder = Solver(cylinder_mesh("3x4"), PERFECTLY_PLASTIC, SolverSettings(youngs_modulus_mpa=E_MPA, poisson=NU),
                      top_z=CYLINDER_HALF_HEIGHT_MM)
    cylinder.advance(5.0, 0.01)
    data = read_vtu(VTKSeries(tmp_path / "2d", "cylinder").write(cylinder, 5.0))
    assert data["Points"].shape == (cylinder.mesh.n_nodes, 3) and np.all(data["Points"][:, 1] == 0.0)
    np.testing.assert_allclose(data["plastic_strain"], cylinder.element_plastic_strain(), rtol=1e-8)
    p = data["contact_pressure_mpa"][cylinder.mesh.surface_nodes]
    # Nearly homogeneous at 1.25 % strain: the contact area is the end face, the mean pressure the flow stress.
    normal = cylinder.state.contact_normal
    area = np.divide(normal, p, out=np.zeros_like(p), where=p > 0.0).sum()
    assert area == pytest.approx(math.pi * CYLINDER_RADIUS_MM**2, rel=0.03)
    assert normal[p > 0.0].sum() / area == pytest.approx(60.0, rel=0.03)


def test_the_3d_bone_runs_through_the_fe_backend() -> None:
    """``fe_process(BONE, model="3d")``: the 1/8 hexahedral bone; the first intervals press the bases only (the
    shaft stays elastic-low), the full-part force is 4 × the model's die force, and the σ groups are the
    2D section's blocks in the inner width layers."""
    process = fe_process(BONE, model="3d", mesh="6x2x2")
    assert process.model == "3d" and isinstance(process.mesh, HexMesh)
    assert process.mesh.n_elements == 24 and process.force_scale == 4.0
    assert {"base", "shaft"} == set(process.groups)
    assert process.solver.settings.slip_velocity_mm_s == pytest.approx(0.01 * BONE.initial_velocity_mm_s)
    process.reset(synthetic_surface(0, scale=1.115))
    volume = process.solver.volume()
    assert volume == pytest.approx(0.5 * BONE_SECTION.depth * BoneGeometry().area, rel=0.01)
    for _ in range(5):
        m = process.step(BONE.initial_velocity_mm_s)
    assert m.force_n == pytest.approx(4.0 * process.solver.die_force(), rel=0.05)
    stresses = m.info["group_stress_mpa"]
    assert stresses["base"] > 20.0 and stresses["shaft"] < 0.5 * stresses["base"]
    assert process.solver.volume() == pytest.approx(volume, rel=2e-3)
    # The 3D model is the bone's default; the plane-strain section is there by name.
    assert FEProcess(BONE, FESettings(mesh="6x2x2")).model == "3d"
    assert FEProcess(BONE, FESettings(mesh="6x2", model="plane-strain")).model == "plane-strain"


@pytest.mark.parametrize(
    "call,fragment",
    [
        (lambda: bone_mesh_3d(6, 2, 2, width_mm=-1.0), "bone width -1.0 mm"),
        (lambda: bone_mesh_3d(6, 2, 2, width_mm=float("nan")), "bone width nan mm"),
        (lambda: bone_mesh_3d(6, 0, 2), "elements_width = 0"),
        (lambda: parse_mesh_size_3d("32x6"), "ALONGxWIDTHxTHROUGH"),
        (lambda: parse_mesh_size_3d("32x0x6"), "at least one element"),
        (lambda: check_mesh("bone", "32x6x6", "plane-strain"), "needs the 3D model"),
        (lambda: check_mesh("bone", "96x16"), "model=plane-strain"),
        (lambda: check_mesh("bone", "96x16", "3d"), "ALONGxWIDTHxTHROUGH"),
        (lambda: check_mesh("bone", "2x2x2", "3d"), "too coarse"),
        (lambda: check_mesh("bone", "200x200x200", "3d"), "too fine"),
        (lambda: fe_process(CYLINDER, model="3d"), "not available for the cylinder"),
        (lambda: fe_process(BONE, model="3D"), "allowed: 3d, plane-strain"),
        (lambda: fe_process(BONE, model="3d", mesh="6x2x2", bone_depth_mm=0.0), "must be > 0"),
        (lambda: fe_process(BONE, model="3d", mesh="6x2x2", slip_velocity_mm_s=-1.0), "slip velocity -1.0"),
        (lambda: Solver3D(cylinder_mesh("2x2"), PERFECTLY_PLASTIC, _settings(0.1), top_z=4.0), "needs a HexMesh"),
        (lambda: Solver3D(box_mesh(1, 1, 1, (1.0, 1.0, 1.0)), PERFECTLY_PLASTIC,
                          SolverSettings(youngs_modulus_mpa=E_MPA, poisson=NU), top_z=1.0), "slip_velocity_mm_s"),
        (lambda: box_mesh(1, 1, 1, (1.0, -1.0, 1.0)), "finite length > 0"),
    ],
)
def test_bad_input_is_refused_with_the_value_named(call, fragment: str) -> None:
    with pytest.raises(InputError) as error:
        call()
    assert fragment in str(error.value)


def test_an_inverted_hexahedron_is_refused() -> None:
    mesh = box_mesh(1, 1, 1, (1.0, 1.0, 1.0))
    flipped = HexMesh(nodes=mesh.nodes, elements=mesh.elements[:, [4, 5, 6, 7, 0, 1, 2, 3]])
    with pytest.raises(InputError, match="inverted"):
        Solver3D(flipped, PERFECTLY_PLASTIC, _settings(0.1), top_z=1.0)


@pytest.mark.slow
def test_the_default_bone_is_3d_and_its_force_is_a_few_meganewtons() -> None:
    """The bone's default FE model is the 1/8 3D part: over the fixed profile's whole stroke its full-part force
    stays a few MN (the 2D section's friction hill reached ≈ 37 MN), inside the observation scale, and the
    shaft group takes over σ once the dies land on the shaft (≈ 11.4 mm per die, SPEC §4)."""
    from forgerl.episode import draw_surface, run_episode
    from forgerl.process import scaled_observation
    from forgerl.registry import make_controller

    process = fe_process(BONE, mesh="12x2x2")
    assert process.model == "3d"
    trajectory = run_episode(process, make_controller("fixed", {}), draw_surface(BONE, 0, 1.115))
    a = trajectory.arrays()
    last = trajectory.measurements[-1]
    assert last.done and a["d"][-1] == pytest.approx(BONE.stroke_mm)
    assert 1.8e6 < a["F"][-1] < 3.0e6  # 24x4x4: 2.32 MN, 48x8x8: 2.29 MN
    assert 0.3 < scaled_observation(last, BONE)[0] < 1.0
    shaft = np.array([m.info["group_stress_mpa"]["shaft"] for m in trajectory.measurements[1:]])
    base = np.array([m.info["group_stress_mpa"]["base"] for m in trajectory.measurements[1:]])
    before, after = a["d"] < 10.5, a["d"] > 12.5
    assert (shaft[before] < 0.7 * base[before]).all() and (shaft[after] > base[after]).mean() > 0.9
