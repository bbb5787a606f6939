"""The analytic element tangent is the derivative of the element force (checked by central differences)."""

import dataclasses

import numpy as np
import pytest

from forgerl.fe import kernels
from forgerl.fe.mesh import cylinder_mesh
from forgerl.fe.solver import Solver, SolverSettings
from forgerl.fe.yield_table import YieldTable

# Bilinear in ε̄p and log10 ε̄̇p on one grid cell: smooth, so finite differences see no table kinks.
SMOOTH_TABLE = YieldTable(np.array([0.0, 2.0]), np.array([-6.0, 1.0]), np.array([[100.0, 140.0], [160.0, 200.0]]))


def _element_forces(solver: Solver, u: np.ndarray, dt: float, with_tangent: bool):
    st, settings = solver.state, solver.settings
    m = solver.mesh.n_elements
    force, tangent = np.zeros((m, 8)), np.zeros((m, 8, 8))
    trial = (np.empty((m, 4, 5)), np.empty((m, 4, 4)), np.empty((m, 4, 4)), np.empty((m, 4)), np.empty(m))
    ok = kernels.element_forces_tangents(
        solver.mesh.elements, u, (solver.dndx, solver.shape, solver.radius, solver.weight),
        (st.fbar, st.be, st.plastic_strain), dt, (settings.bulk_mpa, settings.shear_mpa), solver.mesh.axisymmetric,
        solver.table_args, with_tangent, force, tangent, trial,
    )
    assert ok
    return force, tangent, trial[3]


@pytest.mark.parametrize("axisymmetric", [True, False], ids=["axisymmetric", "plane-strain"])
def test_element_tangent_matches_central_differences(axisymmetric):
    mesh = dataclasses.replace(cylinder_mesh("3x4"), axisymmetric=axisymmetric)
    solver = Solver(mesh, SMOOTH_TABLE, SolverSettings(youngs_modulus_mpa=134000.0, poisson=0.24), top_z=4.0)
    for _ in range(6):  # compress with friction to a barrelled, rotated, plastic state
        solver.advance(2.0, 0.05)
    rng = np.random.default_rng(1)
    dt = 0.5
    # A trial point of the next increment, off the equilibrium path in every direction.
    u = solver.state.u + 0.6 * solver.state.last_du + 2e-4 * rng.standard_normal(solver.state.u.size)
    _, tangent, dgamma = _element_forces(solver, u, dt, with_tangent=True)
    assert np.all(dgamma > 0.0), "every Gauss point must be on the plastic branch"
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
    assert worst < 1e-5, f"analytic tangent differs from central differences by {worst:.2e} (relative)"
