"""The banded solve of the 2D global tangent: LU without pivoting, and LAPACK's pivoting LU where it fails."""

import numpy as np
import pytest

from forgerl.fe import kernels
from forgerl.fe.mesh import cylinder_mesh
from forgerl.fe.solver import Solver, SolverSettings
from forgerl.material.yield_table import YieldTable

TABLE = YieldTable(np.array([0.0, 1.0]), np.zeros(1), np.array([[100.0], [150.0]]))


def _dense(solver: Solver, element_tangents: np.ndarray) -> np.ndarray:
    """The global matrix assembled densely: element blocks, fixed dofs as identity rows and columns."""
    n = solver.pattern.n
    dofs = solver.element_dofs.reshape(-1, 8)
    matrix = np.zeros((n, n))
    for e, block in enumerate(element_tangents):
        matrix[np.ix_(dofs[e], dofs[e])] += block
    matrix[solver.fixed, :] = 0.0
    matrix[:, solver.fixed] = 0.0
    matrix[solver.fixed, solver.fixed] = 1.0
    return matrix


@pytest.fixture
def solver_and_tangents() -> tuple[Solver, np.ndarray, np.ndarray]:
    """A small cylinder's solver with random element blocks made positive definite (a tangent's character)."""
    solver = Solver(cylinder_mesh("3x4"), TABLE, SolverSettings(), top_z=4.0)
    rng = np.random.default_rng(3)
    blocks = rng.standard_normal((solver.mesh.n_elements, 8, 8))
    tangents = blocks @ blocks.transpose(0, 2, 1) + 0.1 * rng.standard_normal(blocks.shape)
    return solver, tangents, rng.standard_normal(solver.pattern.n)


@pytest.mark.parametrize("n,k", [(60, 7), (61, 7), (5, 9), (1, 0)])
def test_band_lu_without_pivoting_solves_a_band_system_to_round_off(n: int, k: int) -> None:
    """Even and odd orders (the elimination takes two columns at a time), a band wider than the matrix."""
    rng = np.random.default_rng(0)
    matrix = np.zeros((n, n))
    for i in range(n):
        for j in range(max(0, i - k), min(n, i + k + 1)):
            matrix[i, j] = rng.standard_normal()
        matrix[i, i] += 4.0 * k
    band = np.zeros((2 * k + 1, n), order="F")
    for j in range(n):
        for i in range(max(0, j - k), min(n, j + k + 1)):
            band[k + i - j, j] = matrix[i, j]
    rhs = rng.standard_normal(n)
    x = rhs.copy()
    assert kernels.band_lu_solve(band, k, x)
    np.testing.assert_allclose(x, np.linalg.solve(matrix, rhs), rtol=1e-12, atol=1e-14)


def test_the_global_solve_matches_a_dense_solve(solver_and_tangents) -> None:
    solver, tangents, rhs = solver_and_tangents
    contact = np.zeros((solver.mesh.surface_nodes.size, 2, 2))
    x = solver.pattern.solve(tangents, contact, rhs)
    np.testing.assert_allclose(x, np.linalg.solve(_dense(solver, tangents), rhs), rtol=1e-9, atol=1e-12)


def test_a_zero_pivot_falls_back_to_the_pivoting_lu(solver_and_tangents) -> None:
    """The first free dof's diagonal entry is 0: LU without pivoting stops there, LAPACK's row interchanges
    solve the (regular) matrix."""
    solver, tangents, rhs = solver_and_tangents
    first = int(solver.pattern.order[np.flatnonzero(~solver.fixed[solver.pattern.order])[0]])
    e, a = next((e, a) for e, dofs in enumerate(solver.element_dofs.reshape(-1, 8)) for a in range(8)
                if dofs[a] == first)
    tangents[e, a, a] -= _dense(solver, tangents)[first, first]
    contact = np.zeros((solver.mesh.surface_nodes.size, 2, 2))
    band = np.zeros((2 * solver.pattern.bandwidth + 1, solver.pattern.n), order="F")
    solver.pattern._assemble(band.ravel(order="F"), tangents, contact)
    assert not kernels.band_lu_solve(band, solver.pattern.bandwidth, rhs[solver.pattern.order])
    matrix = _dense(solver, tangents)
    assert matrix[first, first] == pytest.approx(0.0, abs=1e-12)
    x = solver.pattern.solve(tangents, contact, rhs)
    np.testing.assert_allclose(x, np.linalg.solve(matrix, rhs), rtol=1e-9, atol=1e-12)
