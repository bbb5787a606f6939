"""The implicit solver on 3D hexahedral meshes: the 2D solver's Newton loop, line search and cut-backs
(``forgerl.fe.solver.Solver``) around the 3D kernels (``forgerl.fe.hex_kernels``).

What differs from 2D:

- elements: 8-node F-bar hexahedra, 8 Gauss points; the state per Gauss point is F̄ (9), b_e (6, Voigt),
  τ (6), ε̄p, ε̄̇p;
- boundary conditions: u_x = 0 on x = 0, u_y = 0 on y = 0, u_z = 0 on z = 0; the die acts on every free
  surface node (``HexMesh.surface_nodes``) by penalty contact with isotropic Coulomb friction in both
  tangential directions (``hex_kernels.contact_forces_3d``);
- friction regularisation: a fixed slip velocity (``SolverSettings.slip_velocity_mm_s``, required here), so
  the friction force does not depend on the increment size;
- penalty stiffness per node ``contact_penalty × E × h`` with h the mean element size (cube root of the mean
  element volume): ≈ 1e3 times an element's stiffness E·h, as in 2D;
- linear solver: SciPy's SuperLU (``splu``) on the CSC pattern, fill-reducing column ordering
  ``SPLU_ORDERING`` (chosen by measurement, ``README``); the band storage of the 2D solver would hold the
  3D mesh's ≈ (ny·nz)-node bandwidth densely.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, gmres, splu

from forgerl.errors import InputError
from forgerl.fe import hex_kernels
from forgerl.fe.hex_mesh import HexMesh
from forgerl.fe.solver import Solver, SolverSettings, SolverState, TripletPattern, boundary_facets, facet_pressure
from forgerl.material.yield_table import YieldTable

SPLU_ORDERING = "MMD_AT_PLUS_A"
"""SuperLU's column ordering: minimum degree on the structure of A + Aᵀ (the tangent is structurally
symmetric), measured faster than COLAMD on the bone meshes (61 against 76 ms, 32x6x6)."""
GMRES_RTOL = 1e-5
"""Relative (true) residual ‖K x − R‖/‖R‖ a GMRES solve of a Newton step must reach (``SuperLUPattern.solve``):
it leaves an out-of-balance force of 1e-5 of the residual, far below the Newton tolerance."""
GMRES_ITERATIONS = 25
"""GMRES iterations with the kept factorisation before the tangent is factorised afresh."""


def hex_reference_geometry(mesh: HexMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per element: reference shape gradients (m, 9, 8, 3) at the 8 Gauss points and the centre, Gauss
    weights × Jacobian (m, 8), and the element size (m,) (cube root of its volume, mm)."""
    xi = hex_kernels.HEX_POINTS  # (9, 3)
    nxi = hex_kernels.HEX_NODE_XI  # (8, 3)
    lin = 1.0 + xi[:, None, :] * nxi[None, :, :]  # (9, 8, 3): 1 + ξ_k ξ_a,k
    dshape = np.empty((9, 8, 3))
    for k in range(3):
        others = [j for j in range(3) if j != k]
        dshape[..., k] = 0.125 * nxi[None, :, k] * lin[..., others[0]] * lin[..., others[1]]
    coords = mesh.nodes[mesh.elements]  # (m, 8, 3)
    jac = np.einsum("qak,mai->mqik", dshape, coords)  # ∂X_i/∂ξ_k
    det = np.linalg.det(jac)
    if np.any(det <= 0.0):
        raise InputError("mesh has an inverted or left-handed hexahedron")
    dndx = np.einsum("qak,mqki->mqai", dshape, np.linalg.inv(jac))
    weight = det[:, :8].copy()
    return np.ascontiguousarray(dndx), np.ascontiguousarray(weight), np.cbrt(weight.sum(axis=1))


class SuperLUPattern(TripletPattern):
    """The global tangent's CSC pattern (24 × 24 per element, 3 × 3 per contact node) and its sparse LU solve."""

    def __init__(self, mesh: HexMesh, fixed: np.ndarray) -> None:
        edofs = (3 * mesh.elements[:, :, None] + np.arange(3)).reshape(-1, 24)
        sdofs = 3 * mesh.surface_nodes[:, None] + np.arange(3)
        super().__init__(edofs, sdofs, fixed)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(self.cols, minlength=self.n))]).astype(np.int32)
        self.indices = self.rows.astype(np.int32)
        self._lu = None

    def matrix(self, element_tangents: np.ndarray, contact_tangents: np.ndarray) -> sp.csc_matrix:
        """The assembled tangent as a CSC matrix."""
        data = self.values(element_tangents, contact_tangents)
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))

    def forget(self) -> None:
        """Drop the kept factorisation: the next ``solve`` factorises afresh."""
        self._lu = None

    def solve(self, element_tangents: np.ndarray, contact_tangents: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
        """Solution of K x = rhs; None when K is singular.

        Why not one factorisation per solve: SuperLU's factorisation of the 3D tangent takes ≈ 58 ms on the
        32x6x6 bone mesh (4,851 dofs) against ≈ 1.9 ms for a solve with it, and the tangent changes little
        from one increment to the next. So the last LU factors are kept and used as the preconditioner of
        GMRES on the current tangent, to a relative residual of ``GMRES_RTOL`` (an inexact Newton step);
        when GMRES needs more than ``GMRES_ITERATIONS`` iterations the tangent is factorised afresh (and
        then solved directly). GMRES takes ≈ 17–20 iterations, so this pays on the larger meshes (32x6x6:
        an episode segment 9.3 s against 15.0 s); on the default 24x4x4 (11 ms against 0.3 ms per solve)
        it costs about what a factorisation would.
        """
        matrix = self.matrix(element_tangents, contact_tangents)
        if self._lu is not None:
            x, _ = gmres(matrix, rhs, rtol=0.01 * GMRES_RTOL, atol=0.0, restart=GMRES_ITERATIONS, maxiter=1,
                         M=LinearOperator(matrix.shape, matvec=self._lu.solve))
            # Judged on the true residual: GMRES's own test (on the preconditioned one) stagnates near 1e-6
            # on these tangents (the penalty rows are 1e3 times stiffer than the elements), though the step
            # is then accurate to ≈ 1e-7 already.
            if np.all(np.isfinite(x)) and np.linalg.norm(matrix @ x - rhs) <= GMRES_RTOL * np.linalg.norm(rhs):
                return x
        try:
            self._lu = splu(matrix, permc_spec=SPLU_ORDERING)
        except RuntimeError:  # "Factor is exactly singular"
            self._lu = None
            return None
        return self._lu.solve(rhs)


class Solver3D(Solver):
    """Quasi-static implicit solver of a hexahedral mesh, die moving down from ``top_z`` (see the module
    docstring for what differs from ``Solver``; the arguments are the same)."""

    def __init__(self, mesh: HexMesh, table: YieldTable, settings: SolverSettings, top_z: float,
                 fixed_dofs: np.ndarray | None = None) -> None:
        if not isinstance(mesh, HexMesh):
            raise InputError(f"the 3D solver needs a HexMesh, not {type(mesh).__name__}")
        if settings.slip_velocity_mm_s is None:
            raise InputError("the 3D solver needs SolverSettings.slip_velocity_mm_s (a fixed friction "
                             "regularisation), not the increment-proportional one of the 2D models")
        self.mesh = mesh
        self.settings = settings
        self.top_z = top_z
        self.dndx, self.weight, self.size = hex_reference_geometry(mesh)
        fixed = np.zeros(3 * mesh.n_nodes, bool)
        fixed[3 * mesh.symmetry_x_nodes] = True
        fixed[3 * mesh.symmetry_y_nodes + 1] = True
        fixed[3 * mesh.symmetry_z_nodes + 2] = True
        if fixed_dofs is not None:
            fixed[fixed_dofs] = True
        self.fixed = fixed
        self.pattern = SuperLUPattern(mesh, fixed)
        self.element_dofs = (3 * mesh.elements[:, :, None] + np.arange(3)).ravel()
        length = float(np.mean(self.size))
        self.contact_stiffness = settings.contact_penalty * settings.youngs_modulus_mpa * length
        self.force_floor = 1e-9 * settings.youngs_modulus_mpa * length * float(self.size.min())
        m, s = mesh.n_elements, mesh.surface_nodes.size
        self._force = np.zeros((m, 24))
        self._tangent = np.zeros((m, 24, 24))
        self._contact = (np.zeros(s), np.zeros((s, 2)), np.zeros((s, 3, 3)))
        self._pending: tuple[np.ndarray, float] | None = None
        self._boundary_faces: np.ndarray | None = None
        self.reset(table)

    def initial_state(self) -> SolverState:
        """The undeformed, stress-free state at t = 0."""
        m, s = self.mesh.n_elements, self.mesh.surface_nodes.size
        fbar = np.zeros((m, 8, 9))
        fbar[..., [0, 4, 8]] = 1.0
        be = np.zeros((m, 8, 6))
        be[..., :3] = 1.0
        return SolverState(
            u=np.zeros(3 * self.mesh.n_nodes), fbar=fbar, be=be, plastic_strain=np.zeros((m, 8)),
            plastic_rate=np.zeros((m, 8)), tau=np.zeros((m, 8, 6)), j_centre=np.ones(m),
            contact_normal=np.zeros(s), last_du=np.zeros(3 * self.mesh.n_nodes),
        )

    @property
    def state(self) -> SolverState:
        return self._state

    @state.setter
    def state(self, value: SolverState) -> None:
        # A new branch point (reset, cut-back, set_state) drops the factorisation the Newton steps reuse, so
        # an episode's numbers depend on its own history only (``SuperLUPattern.solve``).
        self._state = value
        self.pattern.forget()

    def _element_call(self, u: np.ndarray, dt: float, with_tangent: bool) -> tuple[bool, tuple]:
        st, st_ = self.state, self.settings
        m = self.mesh.n_elements
        trial = (np.empty((m, 8, 9)), np.empty((m, 8, 6)), np.empty((m, 8, 6)), np.empty((m, 8)), np.empty(m))
        ok = hex_kernels.hex_forces_tangents(
            self.mesh.elements, u, (self.dndx, self.weight), (st.fbar, st.be, st.plastic_strain, st.plastic_rate),
            dt, (st_.bulk_mpa, st_.shear_mpa), self.table_args, with_tangent, self._force, self._tangent, trial,
        )
        return ok, trial

    def _add_contact(self, u: np.ndarray, die_z: float, slip_scale: float, residual: np.ndarray) -> None:
        normal, tangential, ctangent = self._contact
        sn = self.mesh.surface_nodes
        start = self.mesh.nodes[sn, :2] + self.state.u.reshape(-1, 3)[sn, :2]
        hex_kernels.contact_forces_3d(self.mesh.nodes, u, sn, start, die_z, self.contact_stiffness,
                                      self.settings.friction, slip_scale, normal, tangential, ctangent)
        residual[3 * sn] -= tangential[:, 0]
        residual[3 * sn + 1] -= tangential[:, 1]
        residual[3 * sn + 2] += normal

    def _constrain(self, u: np.ndarray) -> None:
        u[3 * self.mesh.symmetry_x_nodes] = 0.0
        u[3 * self.mesh.symmetry_y_nodes + 1] = 0.0
        u[3 * self.mesh.symmetry_z_nodes + 2] = 0.0

    # -- results ----------------------------------------------------------------------------------------------
    def die_force(self) -> float:
        """Force on the die (N) of the model: the quarter of the die (x ≥ 0, y ≥ 0) the 1/8 model touches."""
        return float(self.state.contact_normal.sum())

    def element_stress(self, elements: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Von Mises Cauchy stress (MPa) per element (default all, or those of ``elements``), mean over its
        Gauss points (σ = τ̄ / J̄)."""
        t = self.state.tau[elements]
        vm = np.sqrt(0.5 * ((t[..., 0] - t[..., 1]) ** 2 + (t[..., 1] - t[..., 2]) ** 2 + (t[..., 2] - t[..., 0]) ** 2)
                     + 3.0 * (t[..., 3] ** 2 + t[..., 4] ** 2 + t[..., 5] ** 2))
        return vm.mean(axis=1) / self.state.j_centre[elements]

    def volume(self) -> float:
        """Current volume (mm³) of the model: Σ w_q det F_q (2×2×2 Gauss is exact for a trilinear map)."""
        ue = self.state.u.reshape(-1, 3)[self.mesh.elements]  # (m, 8, 3)
        f = np.eye(3) + np.einsum("mai,mqaj->mqij", ue, self.dndx[:, :8])
        return float((np.linalg.det(f) * self.weight).sum())

    def contact_pressure(self) -> np.ndarray:
        """Die pressure (MPa) per surface node: its contact force over its share (a quarter) of the current plan
        (x, y) area of each boundary face all four of whose nodes touch the die; 0 off contact."""
        faces, area = self.contact_faces()
        return facet_pressure(self.mesh, self.state.contact_normal, faces, area)

    def contact_faces(self) -> tuple[np.ndarray, np.ndarray]:
        """The boundary faces (k, 4) and their current plan areas (k,) in mm² (shoelace in the (x, y) plane)."""
        if self._boundary_faces is None:
            self._boundary_faces = boundary_facets(self.mesh.elements, HEX_FACES)
        faces = self._boundary_faces
        p = self.displaced_nodes()[faces][..., :2]
        area = 0.5 * np.abs((p[..., 0] * np.roll(p[..., 1], -1, axis=1) - np.roll(p[..., 0], -1, axis=1) * p[..., 1])
                            .sum(axis=1))
        return faces, area

    def contact_area(self) -> float:
        """Plan area (mm²) of the model's faces in contact with the die (all four nodes touching)."""
        faces, area = self.contact_faces()
        touching = np.zeros(self.mesh.n_nodes, bool)
        touching[self.mesh.surface_nodes[self.state.contact_normal > 0.0]] = True
        return float(area[touching[faces].all(axis=1)].sum())


HEX_FACES = ((0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))
"""The six faces of a hexahedron as node positions, each cyclic."""
