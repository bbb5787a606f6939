"""The analytic element tangent is the derivative of the element force (checked by central differences)."""

import dataclasses
import math

import numpy as np
import pytest

from forgerl.fe import kernels
from forgerl.fe.mesh import cylinder_mesh
from forgerl.fe.solver import Solver, SolverSettings
from forgerl.material.yield_table import YieldTable

# Bilinear in ε̄p and log10 ε̄̇p on one grid cell: smooth, so finite differences see no table kinks.
SMOOTH_TABLE = YieldTable(np.array([0.0, 2.0]), np.array([-6.0, 1.0]), np.array([[100.0, 140.0], [160.0, 200.0]]))


def _element_forces(solver: Solver, u: np.ndarray, dt: float, with_tangent: bool):
    st, settings = solver.state, solver.settings
    m = solver.mesh.n_elements
    force, tangent = np.zeros((m, 8)), np.zeros((m, 8, 8))
    trial = (np.empty((m, 4, 5)), np.empty((m, 4, 4)), np.empty((m, 4, 4)), np.empty((m, 4)), np.empty(m))
    ok = kernels.element_forces_tangents(
        solver.mesh.elements, u, (solver.dndx, solver.shape, solver.radius, solver.weight),
        (st.fbar, st.be, st.plastic_strain, st.plastic_rate), dt, (settings.bulk_mpa, settings.shear_mpa),
        solver.mesh.axisymmetric, solver.table_args, with_tangent, force, tangent, trial,
    )
    assert ok
    return force, tangent, trial


@pytest.mark.parametrize(
    "axisymmetric,tolerance", [(True, 6e-8), (False, 5e-7)], ids=["axisymmetric", "plane-strain"]
)
def test_element_tangent_matches_central_differences(axisymmetric, tolerance):
    """Every element column at a barrelled, rotated, plastic trial point; tolerance ≈ 10× the error measured,
    6.3e-9 (axisymmetric) and 4.6e-8 (plane strain), relative to the element's largest entry."""
    mesh = dataclasses.replace(cylinder_mesh("3x4"), axisymmetric=axisymmetric)
    solver = Solver(mesh, SMOOTH_TABLE, SolverSettings(youngs_modulus_mpa=134000.0, poisson=0.24), top_z=4.0)
    for _ in range(6):  # compress with friction to a barrelled, rotated, plastic state
        solver.advance(2.0, 0.05)
    rng = np.random.default_rng(1)
    dt = 0.5
    # A trial point of the next increment, off the equilibrium path in every direction.
    u = solver.state.u + 0.6 * solver.state.last_du + 2e-4 * rng.standard_normal(solver.state.u.size)
    _, tangent, trial = _element_forces(solver, u, dt, with_tangent=True)
    assert np.all(trial[3] > 0.0), "every Gauss point must be on the plastic branch"
    worst = 0.0
    for e in range(mesh.n_elements):
        for k in range(8):
            dof = 2 * mesh.elements[e, k // 2] + k % 2
            h = 1e-6
            up, um = u.copy(), u.copy()
            up[dof] += h
            um[dof] -= h
            column = (_element_forces(solver, up, dt, False)[0][e] - _element_forces(solver, um, dt, False)[0][e])
            error = np.abs(column / (2 * h) - tangent[e, :, k]).max() / np.abs(tangent[e]).max()
            worst = max(worst, error)
    assert worst < tolerance, f"analytic tangent differs from central differences by {worst:.2e} (relative)"


def _global_tangent(solver: Solver) -> np.ndarray:
    """The dense global tangent of the last ``_evaluate``: element blocks and the contact 2×2 blocks."""
    n = 2 * solver.mesh.n_nodes
    k = np.zeros((n, n))
    edofs = solver.element_dofs.reshape(-1, 8)
    np.add.at(k, (edofs[:, :, None], edofs[:, None, :]), solver._tangent)
    sn = solver.mesh.surface_nodes
    sdofs = np.stack([2 * sn, 2 * sn + 1], axis=-1)
    np.add.at(k, (sdofs[:, :, None], sdofs[:, None, :]), solver._contact[2])
    return k


def test_contact_and_friction_tangent_matches_central_differences():
    """The full Newton matrix (elements + penalty contact + arctan friction) against central differences of the
    residual, at a trial point with nodes in contact and slipping: the step h stays 1000× below the smallest
    penetration (≈ 0.01 mm) and the friction's slip scale (5e-4 mm), so no node changes its contact state
    between the two evaluations and the arctan law's curvature stays below the round-off.

    Measured: 3.4e-9 (relative to the largest entry, the penalty stiffness), with 5 nodes in contact.
    """
    settings = SolverSettings(youngs_modulus_mpa=134000.0, poisson=0.24, friction=0.3)
    solver = Solver(cylinder_mesh("4x6"), SMOOTH_TABLE, settings, top_z=4.0)
    for _ in range(8):
        solver.advance(2.0, 0.05)
    dt, travel = 1.0, 0.05
    die_z = solver.top_z - solver.state.die_displacement_mm - travel
    slip_scale = solver.settings.stick_slip * travel
    # Nodes travel 0.04 mm where the die travels 0.05 mm: the top nodes penetrate by ≈ 0.01 mm.
    noise = 1e-5 * np.random.default_rng(2).standard_normal(solver.state.u.size)
    u = solver.state.u + 0.4 * solver.state.last_du + noise
    u[2 * solver.mesh.symmetry_x_nodes] = 0.0
    u[2 * solver.mesh.symmetry_z_nodes + 1] = 0.0
    ok, residual, _ = solver._evaluate(u, dt, die_z, slip_scale)
    assert ok
    tangent = _global_tangent(solver)
    sn = solver.mesh.surface_nodes
    gaps = solver.mesh.nodes[sn, 1] + u[2 * sn + 1] - die_z
    active = gaps > 0.0
    assert active.sum() >= 4, "the trial point must press nodes into the die"
    h = 1e-4 * min(np.abs(gaps).min(), slip_scale)
    free = np.flatnonzero(~solver.fixed)
    worst = 0.0
    for dof in free:
        up, um = u.copy(), u.copy()
        up[dof] += h
        um[dof] -= h
        _, r_plus, _ = solver._evaluate(up, dt, die_z, slip_scale)
        _, r_minus, _ = solver._evaluate(um, dt, die_z, slip_scale)
        column = (r_plus - r_minus)[free] / (2 * h)
        worst = max(worst, np.abs(column - tangent[free, dof]).max())
    relative = worst / np.abs(tangent[np.ix_(free, free)]).max()
    assert relative < 3e-8, f"global tangent differs from central differences by {relative:.2e} (relative)"


def test_a_rigid_rotation_leaves_the_stress_unchanged():
    """Objectivity: rotating a plastically deformed plane-strain state rigidly by 40° rotates the Kirchhoff
    stress (τ' = R τ Rᵀ) and the nodal forces (f' = R f), and leaves Δγ, J̄ and the von Mises stress unchanged.

    Measured: 1.0e-14 relative on τ and on the forces, Δγ (≈ 0.2) to 5e-16.
    """
    mesh = dataclasses.replace(cylinder_mesh("2x3"), axisymmetric=False)
    solver = Solver(mesh, SMOOTH_TABLE, SolverSettings(youngs_modulus_mpa=134000.0, poisson=0.24), top_z=4.0)
    x = mesh.nodes
    gradient = np.array([[1.15, 0.08], [-0.05, 0.82]])  # a plastic stretch with shear
    u = (x @ gradient.T - x).ravel()
    angle = math.radians(40.0)
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    rotated = ((x + u.reshape(-1, 2)) @ rotation.T - x).ravel()
    force, _, trial = _element_forces(solver, u, 1.0, with_tangent=False)
    force_r, _, trial_r = _element_forces(solver, rotated, 1.0, with_tangent=False)
    assert trial[3].min() > 0.0
    np.testing.assert_allclose(trial_r[3], trial[3], rtol=1e-14, atol=0.0)
    expected = np.einsum("ij,enj->eni", rotation, force.reshape(-1, 4, 2)).reshape(force.shape)
    np.testing.assert_allclose(force_r, expected, rtol=0.0, atol=1e-13 * np.abs(force).max())
    tau, tau_r = _tensor(trial[1]), _tensor(trial_r[1])
    np.testing.assert_allclose(tau_r[..., :2, :2], rotation @ tau[..., :2, :2] @ rotation.T, rtol=0.0,
                               atol=1e-13 * np.abs(tau).max())
    np.testing.assert_allclose(tau_r[..., 2, 2], tau[..., 2, 2], rtol=1e-12)
    np.testing.assert_allclose(trial_r[4], trial[4], rtol=1e-12)


def _tensor(flat: np.ndarray) -> np.ndarray:
    """Symmetric tensors stored (xx, xz, zz, yy) as 3×3 arrays in (x, z, y) order."""
    t = np.zeros((*flat.shape[:-1], 3, 3))
    t[..., 0, 0], t[..., 0, 1], t[..., 1, 0], t[..., 1, 1], t[..., 2, 2] = (
        flat[..., 0], flat[..., 1], flat[..., 1], flat[..., 2], flat[..., 3])
    return t
