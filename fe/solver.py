"""Implicit quasi-static finite-strain solver: Newton–Raphson on the F-bar quad mesh with rigid-die contact.

The element physics lives in ``forgerl.fe.kernels`` (Numba); this module does the bookkeeping around it:
reference geometry, the sparse pattern (computed once per mesh, assembled into band storage), boundary
conditions, the Newton loop (die-travel predictor, line search), automatic step cut-back and the committed
state.

Boundary conditions: u_x = 0 on the axis / mid-length plane, u_z = 0 on the mid-height plane, and a rigid
flat top die at height ``die_z = top − d`` acting on every surface node through penalty contact with
regularised Coulomb friction (see ``kernels.contact_forces``). The penalty stiffness per node is
``contact_penalty × E × L`` with L = 2π·(part radius) (axisymmetric) or 1 mm (plane strain): about 1e3
times the stiffness of an element in both cases (a plane-strain element per mm of depth is ~E × 1 mm stiff
whatever its size), so the penetration is ~1e-7 mm on the cylinder and at most 2.4e-4 mm on the bone (at
the end-of-stroke force); times the force–stroke slope that is ≤ 3e-4 of the force.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee

from forgerl.errors import InputError
from forgerl.fe import kernels
from forgerl.fe.mesh import Mesh
from forgerl.material.yield_table import YieldTable
from forgerl.process import ProcessFailure


@dataclass(frozen=True)
class SolverSettings:
    """Numerical settings of the implicit solver.

    :param youngs_modulus_mpa: Young's modulus E (MPa).
    :param poisson: Poisson's ratio ν.
    :param friction: Coulomb friction coefficient μ between part and die.
    :param contact_penalty: normal stiffness per node in units of E × L (see module docstring).
    :param stick_slip: slip (in units of the increment's die displacement) below which friction is a
        viscous stick: the regularisation length of the arctan friction law (see ``kernels.contact_forces``).
    :param residual_rtol: Newton converges when the residual norm |R| ≤ residual_rtol × max(die force, floor):
        an out-of-balance force of 1e-5 of the die force moves the nodes by ~1e-8 mm.
    :param max_iterations: Newton iterations before an increment counts as failed.
    :param max_cutbacks: step halvings allowed within one call of ``advance`` before FESolverError.
    :param slip_velocity_mm_s: when set, the arctan friction law's regularisation is this fixed slip
        velocity (mm/s): the width ℓ = v_s·Δt makes arctan(slip/ℓ) = arctan(slip rate/v_s), a property of
        the slip rate, not of the increment, so halving the step leaves the friction force unchanged.
        None (the 2D default, kept for its figures): ℓ = ``stick_slip`` × the increment's die travel, which
        makes friction depend on the step. The 3D model always sets it.
    """

    youngs_modulus_mpa: float = 134000.0
    poisson: float = 0.24
    friction: float = 0.1
    contact_penalty: float = 1e3
    stick_slip: float = 0.01
    residual_rtol: float = 1e-5
    max_iterations: int = 16
    max_cutbacks: int = 8
    slip_velocity_mm_s: float | None = None

    def __post_init__(self) -> None:
        if self.slip_velocity_mm_s is not None and not (
                math.isfinite(self.slip_velocity_mm_s) and self.slip_velocity_mm_s > 0.0):
            raise InputError(f"slip velocity {self.slip_velocity_mm_s!r} mm/s must be > 0")
        if not (math.isfinite(self.friction) and self.friction >= 0.0):
            raise InputError(f"friction coefficient μ = {self.friction!r} is not allowed; it must be ≥ 0")
        if not (math.isfinite(self.youngs_modulus_mpa) and self.youngs_modulus_mpa > 0.0):
            raise InputError(f"Young's modulus E = {self.youngs_modulus_mpa!r} MPa must be > 0")
        if not (math.isfinite(self.poisson) and -1.0 < self.poisson < 0.5):
            raise InputError(f"Poisson's ratio ν = {self.poisson!r} must lie in (-1, 0.5)")

    @property
    def bulk_mpa(self) -> float:
        return self.youngs_modulus_mpa / (3.0 * (1.0 - 2.0 * self.poisson))

    @property
    def shear_mpa(self) -> float:
        return self.youngs_modulus_mpa / (2.0 * (1.0 + self.poisson))


LINE_SEARCH_HALVINGS = 6
"""Halvings of a Newton step the line search tries before it keeps the shortest (1/64 of the step)."""
ARMIJO_SLOPE = 1e-4
"""Fraction of the linearised residual decrease a damped Newton step must achieve (Armijo condition)."""


class FESolverError(ProcessFailure):
    """An increment did not converge after all cut-backs; carries the state it failed in. A
    ``forgerl.process.ProcessFailure``, so the episode loop ends the episode without knowing the FE.

    :param time_s: process time of the last committed state (s).
    :param displacement_mm: die displacement of the last committed state (mm).
    :param increment: length (s) of the last increment tried.
    :param residual_history: residual norms (N) of the last Newton attempt.
    """

    def __init__(self, message: str, time_s: float, displacement_mm: float, increment: float,
                 residual_history: list[float]) -> None:
        super().__init__(
            f"{message} at t = {time_s:.6g} s, d = {displacement_mm:.6g} mm, last increment {increment:.3g} s, "
            f"residuals {[float(f'{r:.3g}') for r in residual_history]}"
        )
        self.time_s = time_s
        self.displacement_mm = displacement_mm
        self.increment = increment
        self.residual_history = residual_history


@dataclass
class SolverState:
    """Everything that evolves; ``copy()`` gives an independent branch point.

    Gauss-point arrays are (elements, 4, ·): F̄ flat (5), elastic b_e flat (4), ε̄p, ε̄̇p (1/s; times the next
    increment's length, its return map's first guess of Δγ).
    ``last_du``, ``last_dt`` and ``last_travel_mm`` are the displacement increment (mm), length (s) and die
    travel (mm) of the last committed increment, from which the next one's predictor is extrapolated.
    """

    u: np.ndarray
    fbar: np.ndarray
    be: np.ndarray
    plastic_strain: np.ndarray
    plastic_rate: np.ndarray
    tau: np.ndarray
    j_centre: np.ndarray
    contact_normal: np.ndarray
    last_du: np.ndarray
    last_dt: float = 0.0
    last_travel_mm: float = 0.0
    time_s: float = 0.0
    die_displacement_mm: float = 0.0

    def copy(self) -> SolverState:
        return copy.deepcopy(self)

    def snapshot(self) -> SolverState:
        """A branch point for the solver's own cut-backs: a shallow copy, since committing an increment
        (``Solver._commit``) binds new arrays and never writes into the committed ones."""
        return copy.copy(self)


@dataclass
class IncrementStats:
    """Counters of one ``advance`` call."""

    increments: int = 0
    iterations: int = 0
    cutbacks: int = 0
    residual_histories: list[list[float]] = field(default_factory=list)


def reference_geometry(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per element: shape gradients (m,5,4,2), shape values (5,4), radius (m,5), weights (m,4), size (m,) mm."""
    xi, eta = kernels.QUAD_POINTS[:, 0], kernels.QUAD_POINTS[:, 1]
    nxi, neta = kernels.NODE_XI[:, 0], kernels.NODE_XI[:, 1]
    shape = 0.25 * (1 + np.outer(xi, nxi)) * (1 + np.outer(eta, neta))
    dshape = np.stack([0.25 * nxi * (1 + np.outer(eta, neta)), 0.25 * neta * (1 + np.outer(xi, nxi))], axis=-1)
    coords = mesh.nodes[mesh.elements]  # (m, 4, 2)
    jac = np.einsum("qak,mai->mqik", dshape, coords)  # ∂X_i/∂ξ_k, (m, 5, 2, 2)
    det = jac[..., 0, 0] * jac[..., 1, 1] - jac[..., 0, 1] * jac[..., 1, 0]
    if np.any(det <= 0.0):
        raise ValueError("mesh has an inverted or clockwise element")
    dndx = np.einsum("qak,mqki->mqai", dshape, np.linalg.inv(jac))
    radius = np.einsum("qa,ma->mq", shape, coords[..., 0])
    weight = det[:, :4].copy()
    if mesh.axisymmetric:
        weight *= 2.0 * np.pi * radius[:, :4]
    size = np.sqrt(4.0 * det[:, 4])
    return (np.ascontiguousarray(dndx), np.ascontiguousarray(shape), np.ascontiguousarray(radius),
            np.ascontiguousarray(weight), size)


class TripletPattern:
    """Pattern of a global tangent assembled from per-element and per-surface-node blocks (fixed dofs as
    identity rows/cols): the distinct (row, column) pairs in column-major (CSC) order and, per triplet, the
    pair it adds to.

    :param element_dofs: (m, k) global dofs of each element, in the order of its tangent's rows.
    :param surface_dofs: (s, c) global dofs of each contact node, in the order of its contact block.
    :param fixed: (n,) True for a constrained dof.
    """

    def __init__(self, element_dofs: np.ndarray, surface_dofs: np.ndarray, fixed: np.ndarray) -> None:
        n = fixed.size
        k, c = element_dofs.shape[1], surface_dofs.shape[1]
        rows = np.concatenate([np.repeat(element_dofs, k, axis=1).ravel(), np.repeat(surface_dofs, c, axis=1).ravel()])
        cols = np.concatenate([np.tile(element_dofs, (1, k)).ravel(), np.tile(surface_dofs, (1, c)).ravel()])
        keys, self.inverse = np.unique(cols * n + rows, return_inverse=True)
        self.n = n
        self.rows, self.cols = keys % n, keys // n
        self.zero = fixed[self.rows] | fixed[self.cols]
        self.unit = np.flatnonzero(self.zero & (self.rows == self.cols))
        self._slots = (self.inverse, np.flatnonzero(self.zero), self.unit)
        """Where each triplet adds, which entries are zeroed and which set to 1, in the assembled storage."""

    def _assemble(self, out: np.ndarray, element_tangents: np.ndarray, contact_tangents: np.ndarray,
                  slots: tuple | None = None) -> None:
        """Write the assembled entries into the flat storage ``out`` at the positions of ``slots`` (default
        ``_slots``)."""
        kernels.assemble_triplets(out, *(self._slots if slots is None else slots), element_tangents.ravel(),
                                  contact_tangents.ravel())

    def values(self, element_tangents: np.ndarray, contact_tangents: np.ndarray) -> np.ndarray:
        """Assembled matrix entries, one per distinct (row, column) of the pattern, column-major."""
        data = np.empty(self.zero.size)
        self._assemble(data, element_tangents, contact_tangents)
        return data


class SparsePattern(TripletPattern):
    """Pattern of the global tangent, its assembly and its banded LU solve (fixed dofs as identity rows/cols).

    Triplets: 64 per element, then 4 per surface node (the contact 2×2 blocks), in that order. The solve is a
    banded LU in the node numbering or its reverse Cuthill–McKee permutation, whichever has the smaller
    bandwidth: the structured meshes of this project have bandwidths of 20–50 dofs, where a banded LU is ~4×
    faster than SciPy's SuperLU. The triplets are added straight into the band storage of
    ``kernels.band_lu_solve`` (LU without pivoting, see there), which factorises it in place; where that
    meets a pivot it does not accept, the matrix is assembled again for LAPACK's pivoting dgbtrf/dgbtrs.
    """

    def __init__(self, mesh: Mesh, fixed: np.ndarray) -> None:
        edofs = np.stack([2 * mesh.elements, 2 * mesh.elements + 1], axis=-1).reshape(-1, 8)
        sdofs = np.stack([2 * mesh.surface_nodes, 2 * mesh.surface_nodes + 1], axis=-1)
        super().__init__(edofs, sdofs, fixed)
        n, row_u, col_u = self.n, self.rows, self.cols
        self.order = self._narrowest_ordering(row_u, col_u)
        position = np.empty(n, np.int64)
        position[self.order] = np.arange(n)
        r, c = position[row_u], position[col_u]
        k = self.bandwidth = int(np.abs(r - c).max())
        self._band = np.zeros((2 * k + 1, n), order="F")
        # LAPACK's storage has k more rows on top for the fill-in of row interchanges.
        self._pivoting_shape = (3 * k + 1, n)
        triplet_slots = self._slots
        self._slots, self._pivoting_slots = (
            tuple(np.ravel_multi_index((top + r - c, c), shape, order="F")[slot] for slot in triplet_slots)
            for top, shape in ((k, self._band.shape), (2 * k, self._pivoting_shape))
        )

    def _narrowest_ordering(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """New-to-old dof permutation: identity or reverse Cuthill–McKee, whichever has the smaller bandwidth."""
        graph = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(self.n, self.n))
        rcm = reverse_cuthill_mckee(graph, symmetric_mode=True).astype(np.int64)
        position = np.empty(self.n, np.int64)
        position[rcm] = np.arange(self.n)
        natural = np.arange(self.n)
        return rcm if np.abs(position[rows] - position[cols]).max() < np.abs(rows - cols).max() else natural

    def solve(self, element_tangents: np.ndarray, contact_tangents: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
        """Solution of K x = rhs by banded LU (with partial pivoting where needed); None when K is singular."""
        self._assemble(self._band.ravel(order="F"), element_tangents, contact_tangents)
        k = self.bandwidth
        x = rhs[self.order]
        if not kernels.band_lu_solve(self._band, k, x):
            band = np.zeros(self._pivoting_shape, order="F")
            self._assemble(band.ravel(order="F"), element_tangents, contact_tangents, self._pivoting_slots)
            lu, pivots, info = lapack.dgbtrf(band, k, k, overwrite_ab=True)
            if info != 0:
                return None
            x, info = lapack.dgbtrs(lu, k, k, rhs[self.order], pivots)
        solution = np.empty(self.n)
        solution[self.order] = x
        return solution


class Solver:
    """Quasi-static implicit solver of one mesh and yield table, die moving down from ``top_z``.

    :param mesh: the model mesh.
    :param table: tabulated yield stress σ_y(ε̄p, ε̄̇p).
    :param settings: numerical and material settings.
    :param top_z: die height (mm) at zero displacement: the top of the part.
    :param fixed_dofs: extra constrained dofs (2·node + component) besides the symmetry planes, e.g. for
        a patch test; their values are set through ``advance(..., fixed_values=...)``.
    """

    def __init__(self, mesh: Mesh, table: YieldTable, settings: SolverSettings, top_z: float,
                 fixed_dofs: np.ndarray | None = None) -> None:
        self.mesh = mesh
        self.settings = settings
        self.top_z = top_z
        self.dndx, self.shape, self.radius, self.weight, self.size = reference_geometry(mesh)
        fixed = np.zeros(2 * mesh.n_nodes, bool)
        fixed[2 * mesh.symmetry_x_nodes] = True
        fixed[2 * mesh.symmetry_z_nodes + 1] = True
        if fixed_dofs is not None:
            fixed[fixed_dofs] = True
        self.fixed = fixed
        self.pattern = SparsePattern(mesh, fixed)
        self.element_dofs = (2 * mesh.elements.repeat(2, axis=1) + np.tile([0, 1], 4)).ravel()
        length = 2.0 * np.pi * float(mesh.nodes[:, 0].max()) if mesh.axisymmetric else 1.0
        self.contact_stiffness = settings.contact_penalty * settings.youngs_modulus_mpa * length
        self.force_floor = 1e-9 * settings.youngs_modulus_mpa * length * float(self.size.min())
        m, s = mesh.n_elements, mesh.surface_nodes.size
        self._force = np.zeros((m, 8))
        self._tangent = np.zeros((m, 8, 8))
        self._contact = (np.zeros(s), np.zeros(s), np.zeros((s, 2, 2)))
        self._pending: tuple[np.ndarray, float] | None = None
        self.reset(table)

    def reset(self, table: YieldTable) -> None:
        """Start over from the undeformed state with this yield table."""
        self.table_args = table.kernel_args()
        self.state = self.initial_state()

    def initial_state(self) -> SolverState:
        """The undeformed, stress-free state at t = 0."""
        m, s = self.mesh.n_elements, self.mesh.surface_nodes.size
        fbar = np.zeros((m, 4, 5))
        fbar[..., [0, 3, 4]] = 1.0
        be = np.zeros((m, 4, 4))
        be[..., [0, 2, 3]] = 1.0
        return SolverState(
            u=np.zeros(2 * self.mesh.n_nodes), fbar=fbar, be=be, plastic_strain=np.zeros((m, 4)),
            plastic_rate=np.zeros((m, 4)), tau=np.zeros((m, 4, 4)), j_centre=np.ones(m),
            contact_normal=np.zeros(s),
            last_du=np.zeros(2 * self.mesh.n_nodes),
        )

    # -- one increment -------------------------------------------------------------------------------------
    def _element_call(self, u: np.ndarray, dt: float, with_tangent: bool) -> tuple[bool, tuple]:
        """Element forces (and tangents) into ``_force`` (``_tangent``) at u; returns (finite, trial state)."""
        st, st_ = self.state, self.settings
        m = self.mesh.n_elements
        trial = (np.empty((m, 4, 5)), np.empty((m, 4, 4)), np.empty((m, 4, 4)), np.empty((m, 4)), np.empty(m))
        ok = kernels.element_forces_tangents(
            self.mesh.elements, u, (self.dndx, self.shape, self.radius, self.weight),
            (st.fbar, st.be, st.plastic_strain, st.plastic_rate), dt, (st_.bulk_mpa, st_.shear_mpa),
            self.mesh.axisymmetric, self.table_args, with_tangent, self._force, self._tangent, trial,
        )
        return ok, trial

    def _evaluate(self, u: np.ndarray, dt: float, die_z: float, slip_scale: float, tangent: bool = True):
        """Residual (N) at u with the contact tangents and, with ``tangent``, the element tangents (otherwise
        deferred to ``_linear_solve``: the analytic tangent costs ~0.6 force evaluations, and the point a line
        search accepts is most often the converged one, whose tangent is never needed)."""
        ok, trial = self._element_call(u, dt, tangent)
        self._pending = None if tangent else (u.copy(), dt)
        residual = np.bincount(self.element_dofs, weights=self._force.ravel(), minlength=u.size)
        self._add_contact(u, die_z, slip_scale, residual)
        residual[self.fixed] = 0.0
        return ok, residual, trial

    def _add_contact(self, u: np.ndarray, die_z: float, slip_scale: float, residual: np.ndarray) -> None:
        """Die contact at u: the forces and tangents into ``_contact``, the forces added to the residual."""
        normal, tangential, ctangent = self._contact
        sn = self.mesh.surface_nodes
        kernels.contact_forces(
            self.mesh.nodes, u, sn, self.mesh.nodes[sn, 0] + self.state.u[2 * sn], die_z, self.contact_stiffness,
            self.settings.friction, slip_scale, normal, tangential, ctangent, residual,
        )

    def _newton(self, dt: float, die_z: float, u: np.ndarray, slip_scale: float) -> tuple[bool, list[float], tuple]:
        """Newton iterations from the predictor u (modified in place); returns (converged, residuals, trial)."""
        history: list[float] = []
        ok, residual, trial = self._evaluate(u, dt, die_z, slip_scale)
        while True:
            norm = float(np.linalg.norm(residual))
            history.append(norm)
            if not (ok and math.isfinite(norm)):
                return False, history, trial
            reference = max(float(self._contact[0].sum()), self.force_floor)
            if norm <= self.settings.residual_rtol * reference:
                return True, history, trial
            if len(history) > self.settings.max_iterations or (len(history) > 4 and norm > history[0]):
                return False, history, trial
            du = self._linear_solve(residual)
            if du is None or not np.all(np.isfinite(du)):
                return False, history, trial
            ok, residual, trial = self._line_search(u, du, norm, dt, die_z, slip_scale)

    def _linear_solve(self, residual: np.ndarray) -> np.ndarray | None:
        """The Newton step: the solution of K du = −R with the tangent at the last evaluated point (its element
        tangents computed here when ``_evaluate`` deferred them)."""
        if self._pending is not None:
            u, dt = self._pending
            self._element_call(u, dt, True)
            self._pending = None
        return self.pattern.solve(self._tangent, self._contact[2], -residual)

    def _line_search(self, u: np.ndarray, du: np.ndarray, norm: float, dt: float, die_z: float,
                     slip_scale: float) -> tuple:
        """Move u (in place) along the Newton step du (mm), halved until |R| falls; returns ``_evaluate``'s result.

        Why: contact and friction make the residual switch, not bend. A node that enters contact changes its
        force by the penalty stiffness (1e3 × an element's), and the arctan friction of a node near the
        neutral point flips sign within a slip of ``slip_scale`` (~1e-4 mm), far below the size of a Newton
        step. The undamped iteration then overshoots and cycles between two states (seen at the bone's
        free-end fold-over: |R| alternating 380/310 N for 16 iterations, through all cut-backs, because the
        friction regularisation shrinks with the increment). Armijo backtracking (accept the first α = 2^-k
        with |R(u + α du)| ≤ (1 − 1e-4 α) |R(u)|) restores a monotone decrease: with the consistent tangent
        du is a descent direction of |R|², so a short enough step decreases |R| wherever R is smooth. Where
        no tried step does (at a kink), the shortest one is kept and the divergence check and cut-backs of
        the caller take over. The full step is tried first and is accepted in the quadratic phase, so a
        converging Newton iteration is left unchanged.
        """
        start = u.copy()
        alpha = 1.0
        for _ in range(LINE_SEARCH_HALVINGS + 1):
            u[:] = start + alpha * du
            ok, residual, trial = self._evaluate(u, dt, die_z, slip_scale, tangent=False)
            trial_norm = float(np.linalg.norm(residual))
            if ok and math.isfinite(trial_norm) and trial_norm <= (1.0 - ARMIJO_SLOPE * alpha) * norm:
                break
            alpha *= 0.5
        return ok, residual, trial

    def _predictor_scale(self, dt: float, travel: float) -> float:
        """Factor on the last increment's displacements that predicts the next one (dt in s, travel in mm).

        Proportional to the die travel, not to the time: the die velocity changes between control intervals,
        and a time-proportional predictor then moves every node in contact by (v_old − v)·dt more than the
        die, e.g. 4e-4 mm on the bone, 100 times the penalty penetration (~4e-6 mm at 500 N per node), so
        the first iterate released the whole contact and the next one overshot into the die. With the die at
        rest (patch tests) the time ratio is used.
        """
        st = self.state
        if st.last_travel_mm > 0.0:
            return travel / st.last_travel_mm
        return dt / st.last_dt if st.last_dt > 0.0 else 0.0

    def _try_increment(self, dt: float, die_displacement: float, fixed_values: np.ndarray | None,
                       stats: IncrementStats) -> bool:
        st = self.state
        die_z = self.top_z - die_displacement
        travel = die_displacement - st.die_displacement_mm
        u = st.u + self._predictor_scale(dt, travel) * st.last_du
        if fixed_values is not None:
            u[self.fixed] = fixed_values
        self._constrain(u)
        converged, history, trial = self._newton(dt, die_z, u, self._slip_scale(dt, travel))
        return self._commit(converged, history, trial, u, dt, travel, die_displacement, stats)

    def _constrain(self, u: np.ndarray) -> None:
        """Zero the symmetry-plane dofs of u in place."""
        u[2 * self.mesh.symmetry_x_nodes] = 0.0
        u[2 * self.mesh.symmetry_z_nodes + 1] = 0.0

    def _slip_scale(self, dt: float, travel: float) -> float:
        """Regularisation length (mm) of the arctan friction law for an increment of dt (s) and die travel (mm):
        ``stick_slip`` × travel by default, or ``slip_velocity_mm_s`` × dt when that is set (independent of the
        increment size, see ``SolverSettings``)."""
        if self.settings.slip_velocity_mm_s is not None:
            return self.settings.slip_velocity_mm_s * dt
        return self.settings.stick_slip * max(travel, 1e-9)

    def _commit(self, converged: bool, history: list[float], trial: tuple, u: np.ndarray, dt: float,
                travel: float, die_displacement: float, stats: IncrementStats) -> bool:
        """Count a Newton attempt and, when it converged, make its trial state the committed one."""
        st = self.state
        stats.residual_histories.append(history)
        stats.iterations += len(history) - 1
        if not converged:
            return False
        fbar, tau, be, dgamma, j_centre = trial
        st.contact_normal = self._contact[0].copy()
        st.last_du, st.last_dt, st.last_travel_mm = u - st.u, dt, travel
        st.u = u
        st.fbar, st.be, st.tau, st.j_centre = fbar, be, tau, j_centre
        st.plastic_strain = st.plastic_strain + dgamma
        st.plastic_rate = dgamma / dt
        st.time_s += dt
        st.die_displacement_mm = die_displacement
        stats.increments += 1
        return True

    def advance(self, dt: float, velocity_mm_s: float, fixed_values: np.ndarray | None = None) -> IncrementStats:
        """Move the die down at velocity (mm/s) for dt (s), halving the increment on non-convergence.

        :param fixed_values: values (mm) of all constrained dofs at the end of dt (only for extra fixed dofs;
            linear in time between the committed and the new values is not needed: it is one increment).
        :raises FESolverError: after ``max_cutbacks`` halvings without convergence; the state is unchanged.
        """
        stats = IncrementStats()
        start = self.state.snapshot()
        remaining, step = dt, dt
        while remaining > 1e-12 * dt:
            h = min(step, remaining)
            saved = self.state.snapshot()
            target = None
            if fixed_values is not None:
                target = start.u[self.fixed] + (fixed_values - start.u[self.fixed]) * ((dt - remaining + h) / dt)
            if self._try_increment(h, self.state.die_displacement_mm + velocity_mm_s * h, target, stats):
                remaining -= h
                continue
            self.state = saved
            stats.cutbacks += 1
            if stats.cutbacks > self.settings.max_cutbacks:
                history = stats.residual_histories[-1]
                self.state = start
                raise FESolverError(f"no convergence after {stats.cutbacks - 1} cut-backs", start.time_s,
                                    start.die_displacement_mm, h, history)
            step = 0.5 * h
        return stats

    # -- results ----------------------------------------------------------------------------------------------
    def die_force(self) -> float:
        """Force on the die (N) of the model: full ring (axisymmetric) or per mm depth (plane strain)."""
        return float(self.state.contact_normal.sum())

    def element_stress(self, elements: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Von Mises Cauchy stress (MPa) per element (default all; ``elements`` selects some, e.g. a measured
        group, which is all an interval needs), mean over its Gauss points (σ = τ̄ / J̄)."""
        t = self.state.tau[elements]
        vm = np.sqrt(0.5 * ((t[..., 0] - t[..., 2]) ** 2 + (t[..., 2] - t[..., 3]) ** 2
                            + (t[..., 3] - t[..., 0]) ** 2) + 3.0 * t[..., 1] ** 2)
        return vm.mean(axis=1) / self.state.j_centre[elements]

    def element_plastic_strain(self) -> np.ndarray:
        """Equivalent plastic strain per element (mean over Gauss points)."""
        return self.state.plastic_strain.mean(axis=1)

    def element_plastic_rate(self) -> np.ndarray:
        """Equivalent plastic strain rate (1/s) per element over the last increment."""
        return self.state.plastic_rate.mean(axis=1)

    def displaced_nodes(self) -> np.ndarray:
        """Current node coordinates (n, 2) in mm."""
        return self.mesh.nodes + self.state.u.reshape(self.mesh.nodes.shape)

    def contact_extent(self) -> float:
        """Largest x (mm) of a node touching the die, 0 when none does."""
        sn = self.mesh.surface_nodes[self.state.contact_normal > 0.0]
        return float(self.displaced_nodes()[sn, 0].max()) if sn.size else 0.0

    def contact_pressure(self) -> np.ndarray:
        """Die pressure (MPa) per surface node: its contact force over its share of the contact area (half of
        each boundary edge both of whose nodes touch; the edge's die-plane extent as a ring when axisymmetric,
        per mm of depth in plane strain); 0 off contact."""
        edges = boundary_facets(self.mesh.elements, QUAD_EDGES)
        x = self.displaced_nodes()[:, 0]
        x0, x1 = x[edges[:, 0]], x[edges[:, 1]]
        extent = np.pi * np.abs(x1 * x1 - x0 * x0) if self.mesh.axisymmetric else np.abs(x1 - x0)
        return facet_pressure(self.mesh, self.state.contact_normal, edges, extent)

    def volume(self) -> float:
        """Current volume (mm³) of the model: full ring (axisymmetric) or area per mm depth."""
        x = self.displaced_nodes()[self.mesh.elements]
        xr, zr = x[..., 0], x[..., 1]
        area2 = xr * np.roll(zr, -1, axis=1) - np.roll(xr, -1, axis=1) * zr  # shoelace terms
        if not self.mesh.axisymmetric:
            return float(0.5 * area2.sum())
        # Pappus on each quad: 2π × (area × centroid radius), centroid from the shoelace formula.
        centroid_term = (xr + np.roll(xr, -1, axis=1)) * area2
        return float(2.0 * np.pi * centroid_term.sum() / 6.0)


QUAD_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0))
"""The four edges of a quad as node positions."""


def boundary_facets(elements: np.ndarray, facets: tuple[tuple[int, ...], ...]) -> np.ndarray:
    """The facets (edges of quads, faces of hexahedra: node-position tuples) that belong to one element only:
    the boundary of the mesh, as node ids (k, nodes per facet)."""
    all_facets = np.concatenate([elements[:, list(f)] for f in facets])
    keys = np.sort(all_facets, axis=1)
    _, first, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
    return all_facets[first[counts == 1]]


def facet_pressure(mesh, contact_normal: np.ndarray, facets: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Per surface node: contact force / (its equal share of the area of the boundary facets all of whose nodes
    touch the die); 0 where it has none."""
    sn = mesh.surface_nodes
    touching = np.zeros(mesh.n_nodes, bool)
    touching[sn[contact_normal > 0.0]] = True
    full = touching[facets].all(axis=1)
    nodal = np.zeros(mesh.n_nodes)
    np.add.at(nodal, facets[full].ravel(), np.repeat(area[full] / facets.shape[1], facets.shape[1]))
    share = nodal[sn]
    return np.divide(contact_normal, share, out=np.zeros(sn.size), where=share > 0.0)
