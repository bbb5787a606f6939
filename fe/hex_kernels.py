"""Numba leaf kernels of the 3D model: the Hencky J2 return map in 3D, F-bar hexahedra, 3D die contact.

The formulation is that of ``forgerl.fe.kernels`` (the 2D models), carried to three dimensions:
multiplicative hyperelasto-plasticity with Hencky elastic strain, the exponential-map radial return in
principal log-strain space (the same ``_plastic_multiplier`` and ``_principal_tangent``, so the same yield
table and rate term), and F-bar against volumetric locking: at each of the 2×2×2 Gauss points of the
trilinear hexahedron, F̄ = (J_0/J)^{1/3} F with J_0 = det F at the element centre.

Tensors are stored flat: a deformation gradient row-major (F_xx, F_xy, F_xz, F_yx, …, F_zz); symmetric
tensors in Voigt order (A_xx, A_yy, A_zz, A_xy, A_yz, A_xz). x runs along the part, y across its width,
z up (the die moves down in −z). Stresses in MPa, lengths in mm, forces in N.

The trial b_e is diagonalised by cyclic Jacobi rotations (exact to round-off, also for equal eigenvalues).
The consistent tangent ∂τ/∂F̄ is assembled in the eigenbasis of b_e,trial: the principal block is
∂τ_i/∂ε_j / (2 b_j), the off-diagonal (shear) terms are 2G·(scale)·(ε_i − ε_j)/(b_i − b_j) (the
Daleckii–Krein divided difference of the logarithm, with its limit 1/(2b) for equal eigenvalues; exact
because the radial return scales the deviator by a factor that depends on the eigenvalues only). The
element tangent is the exact derivative of the element's internal force through F-bar, J and the spatial
gradients; the tests check it against central differences.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from forgerl.fe.kernels import GAUSS, _principal_tangent, radial_return

HEX_NODE_XI = np.array([
    [-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [1.0, 1.0, -1.0], [-1.0, 1.0, -1.0],
    [-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [1.0, 1.0, 1.0], [-1.0, 1.0, 1.0],
])
"""Natural coordinates of the 8 nodes: bottom face (ζ = −1) counter-clockwise seen from above, then the top."""
HEX_POINTS = np.vstack([GAUSS * HEX_NODE_XI, np.zeros((1, 3))])
"""The 2×2×2 Gauss points (weight 1 each) in node order and, last, the element centre used by F-bar."""
VOIGT = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))
"""Index pairs of the Voigt components of a symmetric tensor."""
_JACOBI_SWEEPS = 30


@njit(cache=True, inline="always")
def symmetric_eigen(a: np.ndarray, values: np.ndarray, vectors: np.ndarray) -> None:
    """Eigen decomposition of a symmetric 3×3 matrix (Voigt 6-vector ``a``) by cyclic Jacobi rotations.

    Writes the eigenvalues and the orthonormal eigenvectors as the columns of ``vectors`` (3, 3).
    """
    m00, m11, m22, m01, m12, m02 = a[0], a[1], a[2], a[3], a[4], a[5]
    v = vectors
    for i in range(3):
        for j in range(3):
            v[i, j] = 1.0 if i == j else 0.0
    scale = abs(m00) + abs(m11) + abs(m22) + 1e-300
    for _ in range(_JACOBI_SWEEPS):
        off = abs(m01) + abs(m12) + abs(m02)
        if off <= 1e-17 * scale:
            break
        for p, q in ((0, 1), (1, 2), (0, 2)):
            if p == 0 and q == 1:
                apq, app, aqq = m01, m00, m11
            elif p == 1:
                apq, app, aqq = m12, m11, m22
            else:
                apq, app, aqq = m02, m00, m22
            if apq == 0.0:
                continue
            theta = 0.5 * (aqq - app) / apq
            t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            # A' = R^T A R with the rotation in the (p, q) plane; r is the remaining index.
            if p == 0 and q == 1:
                m00, m11 = app - t * apq, aqq + t * apq
                m01 = 0.0
                a_rp, a_rq = m02, m12
                m02, m12 = c * a_rp - s * a_rq, s * a_rp + c * a_rq
            elif p == 1:
                m11, m22 = app - t * apq, aqq + t * apq
                m12 = 0.0
                a_rp, a_rq = m01, m02
                m01, m02 = c * a_rp - s * a_rq, s * a_rp + c * a_rq
            else:
                m00, m22 = app - t * apq, aqq + t * apq
                m02 = 0.0
                a_rp, a_rq = m01, m12
                m01, m12 = c * a_rp - s * a_rq, s * a_rp + c * a_rq
            for k in range(3):
                vkp, vkq = v[k, p], v[k, q]
                v[k, p] = c * vkp - s * vkq
                v[k, q] = s * vkp + c * vkq
    values[0], values[1], values[2] = m00, m11, m22


@njit(cache=True, inline="always")
def _log_divided_difference(b_i: float, b_j: float) -> float:
    """½ (ln b_i − ln b_j) / (b_i − b_j), with its limit 1 / (2 b) for b_i = b_j (no cancellation)."""
    x = b_i / b_j - 1.0
    if abs(x) < 1e-6:
        ratio = 1.0 - x * (0.5 - x * (1.0 / 3.0 - 0.25 * x))
    else:
        ratio = math.log1p(x) / x
    return 0.5 * ratio / b_j


@njit(cache=True, inline="always")
def _inverse(f: np.ndarray, out: np.ndarray) -> float:
    """Inverse of the row-major 3×3 ``f`` into ``out``; returns det f."""
    c00 = f[4] * f[8] - f[5] * f[7]
    c01 = f[5] * f[6] - f[3] * f[8]
    c02 = f[3] * f[7] - f[4] * f[6]
    det = f[0] * c00 + f[1] * c01 + f[2] * c02
    inv = 1.0 / det
    out[0] = c00 * inv
    out[1] = (f[2] * f[7] - f[1] * f[8]) * inv
    out[2] = (f[1] * f[5] - f[2] * f[4]) * inv
    out[3] = c01 * inv
    out[4] = (f[0] * f[8] - f[2] * f[6]) * inv
    out[5] = (f[2] * f[3] - f[0] * f[5]) * inv
    out[6] = c02 * inv
    out[7] = (f[1] * f[6] - f[0] * f[7]) * inv
    out[8] = (f[0] * f[4] - f[1] * f[3]) * inv
    return det


@njit(cache=True, inline="always")
def _product_3x3(a: np.ndarray, b: np.ndarray, out: np.ndarray, transpose_b: bool) -> None:
    """out = a b (or a bᵀ), all row-major 3×3 flat."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += a[3 * i + k] * (b[3 * j + k] if transpose_b else b[3 * k + j])
            out[3 * i + j] = acc


@njit(cache=True, inline="always")
def hencky_return_map_3d(
    f: np.ndarray, f_n: np.ndarray, be_n: np.ndarray, ep_n: float, guess: float, dt: float, moduli: tuple,
    flow: tuple, tau: np.ndarray, be: np.ndarray, with_tangent: bool, dtau: np.ndarray, work: np.ndarray,
) -> float:
    """Exponential-map J2 return at one Gauss point in 3D; writes Kirchhoff τ and b_e (Voigt), returns Δγ.

    :param f: F̄ at t_{n+1} (row-major 9); f_n the one at t_n; be_n the elastic b_e at t_n (Voigt 6).
    :param ep_n: ε̄p at t_n; guess: a first guess of Δγ (``forgerl.fe.kernels._plastic_multiplier``).
    :param dt: increment length (s), for the plastic strain rate Δγ/dt.
    :param moduli: (bulk modulus K, shear modulus G) in MPa; flow: the yield table (``yield_stress``).
    :param with_tangent: also write dtau (6, 9) = ∂τ/∂F̄, the consistent material tangent.
    :param work: (12, 9) scratch space.
    """
    bulk, shear = moduli
    finv_n = work[0]
    _inverse(f_n, finv_n)
    # ΔF = F F_n^{-1}; P = ΔF b_n; trial b = P ΔF^T; Q = F_n^{-1} b_n ΔF^T (for ∂b/∂F = e_p ⊗ Q_q + …).
    dfm = work[1]
    _product_3x3(f, finv_n, dfm, False)
    bn = work[2]
    bn[0], bn[4], bn[8] = be_n[0], be_n[1], be_n[2]
    bn[1] = bn[3] = be_n[3]
    bn[5] = bn[7] = be_n[4]
    bn[2] = bn[6] = be_n[5]
    p = work[3]
    _product_3x3(dfm, bn, p, False)
    btr = work[4, :6]
    for c in range(6):
        i, j = VOIGT[c]
        acc = 0.0
        for k in range(3):
            acc += p[3 * i + k] * dfm[3 * j + k]
        btr[c] = acc
    lam = work[5, :3]
    vec = work[6, :9].reshape((3, 3))
    symmetric_eigen(btr, lam, vec)
    eps = work[5, 3:6]
    for i in range(3):
        eps[i] = 0.5 * math.log(lam[i])
    vol = eps[0] + eps[1] + eps[2]
    dev = work[7, :3]
    for i in range(3):
        dev[i] = eps[i] - vol / 3.0
    q_trial, dgamma, scale, hardening = radial_return(dev, ep_n, guess, dt, shear, flow)
    tp = work[7, 3:6]
    bp = work[7, 6:9]
    for i in range(3):
        tp[i] = bulk * vol + 2.0 * shear * scale * dev[i]
        bp[i] = math.exp(2.0 * (scale * dev[i] + vol / 3.0))
    for c in range(6):
        i, j = VOIGT[c]
        tau[c] = vec[i, 0] * vec[j, 0] * tp[0] + vec[i, 1] * vec[j, 1] * tp[1] + vec[i, 2] * vec[j, 2] * tp[2]
        be[c] = vec[i, 0] * vec[j, 0] * bp[0] + vec[i, 1] * vec[j, 1] * bp[1] + vec[i, 2] * vec[j, 2] * bp[2]
    if with_tangent:
        _tangent_3d(lam, vec, dev, dgamma, q_trial, scale, hardening, moduli, finv_n, bn, dfm, dtau, work)
    return dgamma


@njit(cache=True, inline="always")
def _tangent_3d(
    lam: np.ndarray, vec: np.ndarray, dev: np.ndarray, dgamma: float, q_trial: float, scale: float,
    hardening: float, moduli: tuple, finv_n: np.ndarray, bn: np.ndarray, dfm: np.ndarray, dtau: np.ndarray,
    work: np.ndarray,
) -> None:
    """dtau (6, 9) = ∂τ/∂F̄ in the eigenbasis of b_e,trial (module docstring)."""
    shear = moduli[1]
    d = work[8, :9].reshape((3, 3))
    _principal_tangent(dev, dgamma, q_trial, hardening, moduli, d)
    for j in range(3):
        for i in range(3):
            d[i, j] /= 2.0 * lam[j]
    off = work[9, :3]  # (01, 12, 02) shear factors of the eigenbasis
    off[0] = 2.0 * shear * scale * _log_divided_difference(lam[0], lam[1])
    off[1] = 2.0 * shear * scale * _log_divided_difference(lam[1], lam[2])
    off[2] = 2.0 * shear * scale * _log_divided_difference(lam[0], lam[2])
    # Q = F_n^{-1} b_n ΔF^T, then R = Q N (row q: Q_q rotated into the eigenbasis).
    u = work[10]
    _product_3x3(finv_n, bn, u, False)
    q = work[11]
    _product_3x3(u, dfm, q, True)
    r = work[10]
    for i in range(3):
        for j in range(3):
            r[3 * i + j] = q[3 * i] * vec[0, j] + q[3 * i + 1] * vec[1, j] + q[3 * i + 2] * vec[2, j]
    for pp in range(3):
        for qq in range(3):
            # ∂b/∂F_pq = e_p ⊗ Q_q + Q_q ⊗ e_p; in the eigenbasis n_p ⊗ r + r ⊗ n_p with n_p = row p of N.
            n0, n1, n2 = vec[pp, 0], vec[pp, 1], vec[pp, 2]
            r0, r1, r2 = r[3 * qq], r[3 * qq + 1], r[3 * qq + 2]
            b00, b11, b22 = 2.0 * n0 * r0, 2.0 * n1 * r1, 2.0 * n2 * r2
            t00 = d[0, 0] * b00 + d[0, 1] * b11 + d[0, 2] * b22
            t11 = d[1, 0] * b00 + d[1, 1] * b11 + d[1, 2] * b22
            t22 = d[2, 0] * b00 + d[2, 1] * b11 + d[2, 2] * b22
            t01 = off[0] * (n0 * r1 + r0 * n1)
            t12 = off[1] * (n1 * r2 + r1 * n2)
            t02 = off[2] * (n0 * r2 + r0 * n2)
            col = 3 * pp + qq
            for c in range(6):
                i, j = VOIGT[c]
                vi0, vi1, vi2 = vec[i, 0], vec[i, 1], vec[i, 2]
                vj0, vj1, vj2 = vec[j, 0], vec[j, 1], vec[j, 2]
                dtau[c, col] = (vi0 * vj0 * t00 + vi1 * vj1 * t11 + vi2 * vj2 * t22
                                + (vi0 * vj1 + vi1 * vj0) * t01 + (vi1 * vj2 + vi2 * vj1) * t12
                                + (vi0 * vj2 + vi2 * vj0) * t02)


@njit(cache=True, inline="always")
def _hex_element(
    ue: np.ndarray, dndx: np.ndarray, weight: np.ndarray, committed: tuple, dt: float, moduli: tuple,
    flow: tuple, with_tangent: bool, buffers: tuple, outputs: tuple,
) -> float:
    """Internal force (24,) and, with_tangent, its exact derivative (24, 24) of one F-bar hexahedron; returns J̄.

    f_ai = Σ_q w_q (J_q/J_0) τ_ij(F̄_q) g_aj with g_a = F^{-T} ∇_X N_a (virtual work on the current
    configuration with σ = τ/J̄). Its derivative w.r.t. u_bk, with δ = g_bk − g0_bk (d ln(J/J_0)),
    dF̄ = α e_k ⊗ ∇_X N_b − (δ/3) F̄ and dg_a = −g_b g_ak:
    s [δ (τ g_a)_i + (dτ g_a)_i − (τ g_b)_i g_ak].

    :param ue: nodal displacements (8, 3) mm; dndx (9, 8, 3) reference gradients at the 8 Gauss points and
        the centre; weight (8,) Gauss weight × reference Jacobian.
    :param committed: F̄ (8, 9), b_e (8, 6), ε̄p (8,) at t_n and the last increment's ε̄̇p (8,) in 1/s (times
        dt, the return map's first guess of Δγ).
    :param buffers: f (9, 9), finv (9,), g (9, 8, 3), dtau (6, 9), work (12, 9), tg (8, 3), pvec (6,), J (9,).
    :param outputs: force (24,), tangent (24, 24), trial F̄ (8, 9), τ (8, 6), b_e (8, 6), Δγ (8,).
    """
    fbar_n, be_n, ep_n, rate_n = committed
    fq, finv, g, dtau, work, tg, pvec, jac = buffers
    force, tangent, fbar, tau, be, dgamma = outputs
    for q in range(9):
        for i in range(3):
            for j in range(3):
                acc = 1.0 if i == j else 0.0
                for a in range(8):
                    acc += ue[a, i] * dndx[q, a, j]
                fq[q, 3 * i + j] = acc
        jac[q] = _inverse(fq[q], finv)
        for a in range(8):
            for i in range(3):
                g[q, a, i] = finv[i] * dndx[q, a, 0] + finv[3 + i] * dndx[q, a, 1] + finv[6 + i] * dndx[q, a, 2]
    j0 = jac[8]
    force[:] = 0.0
    if with_tangent:
        tangent[:] = 0.0
    if not (j0 > 0.0):
        force[:] = np.nan
        return j0
    for q in range(8):
        if not (jac[q] > 0.0):
            force[:] = np.nan
            return j0
        alpha = (j0 / jac[q]) ** (1.0 / 3.0)
        for k in range(9):
            fbar[q, k] = alpha * fq[q, k]
        dgamma[q] = hencky_return_map_3d(fbar[q], fbar_n[q], be_n[q], ep_n[q], rate_n[q] * dt, dt, moduli, flow,
                                         tau[q], be[q], with_tangent, dtau, work)
        s = weight[q] * jac[q] / j0
        t = tau[q]
        for a in range(8):
            ga0, ga1, ga2 = g[q, a, 0], g[q, a, 1], g[q, a, 2]
            tg[a, 0] = t[0] * ga0 + t[3] * ga1 + t[5] * ga2
            tg[a, 1] = t[3] * ga0 + t[1] * ga1 + t[4] * ga2
            tg[a, 2] = t[5] * ga0 + t[4] * ga1 + t[2] * ga2
            force[3 * a] += s * tg[a, 0]
            force[3 * a + 1] += s * tg[a, 1]
            force[3 * a + 2] += s * tg[a, 2]
        if not with_tangent:
            continue
        fb = fbar[q]
        for c in range(6):
            acc = 0.0
            for m in range(9):
                acc += dtau[c, m] * fb[m]
            pvec[c] = acc
        for b in range(8):
            nb0, nb1, nb2 = dndx[q, b, 0], dndx[q, b, 1], dndx[q, b, 2]
            for k in range(3):
                delta = g[q, b, k] - g[8, b, k]
                dt0 = dt1 = dt2 = dt3 = dt4 = dt5 = 0.0
                c0, c1, c2 = 3 * k, 3 * k + 1, 3 * k + 2
                third = delta / 3.0
                dt0 = alpha * (dtau[0, c0] * nb0 + dtau[0, c1] * nb1 + dtau[0, c2] * nb2) - third * pvec[0]
                dt1 = alpha * (dtau[1, c0] * nb0 + dtau[1, c1] * nb1 + dtau[1, c2] * nb2) - third * pvec[1]
                dt2 = alpha * (dtau[2, c0] * nb0 + dtau[2, c1] * nb1 + dtau[2, c2] * nb2) - third * pvec[2]
                dt3 = alpha * (dtau[3, c0] * nb0 + dtau[3, c1] * nb1 + dtau[3, c2] * nb2) - third * pvec[3]
                dt4 = alpha * (dtau[4, c0] * nb0 + dtau[4, c1] * nb1 + dtau[4, c2] * nb2) - third * pvec[4]
                dt5 = alpha * (dtau[5, c0] * nb0 + dtau[5, c1] * nb1 + dtau[5, c2] * nb2) - third * pvec[5]
                col = 3 * b + k
                tb0, tb1, tb2 = tg[b, 0], tg[b, 1], tg[b, 2]
                for a in range(8):
                    ga0, ga1, ga2 = g[q, a, 0], g[q, a, 1], g[q, a, 2]
                    gak = g[q, a, k]
                    tangent[3 * a, col] += s * (delta * tg[a, 0] + dt0 * ga0 + dt3 * ga1 + dt5 * ga2 - tb0 * gak)
                    tangent[3 * a + 1, col] += s * (delta * tg[a, 1] + dt3 * ga0 + dt1 * ga1 + dt4 * ga2 - tb1 * gak)
                    tangent[3 * a + 2, col] += s * (delta * tg[a, 2] + dt5 * ga0 + dt4 * ga1 + dt2 * ga2 - tb2 * gak)
    return j0


@njit(cache=True)
def hex_forces_tangents(
    elements: np.ndarray, u: np.ndarray, reference: tuple, committed: tuple, dt: float, moduli: tuple,
    flow: tuple, with_tangent: bool, force: np.ndarray, tangent: np.ndarray, trial: tuple,
) -> bool:
    """Element internal forces (m, 24), consistent tangents (m, 24, 24) and trial Gauss-point states.

    :param reference: (dndx (m, 9, 8, 3), weight (m, 8)) from ``forgerl.fe.solver3d.hex_reference_geometry``.
    :param committed: F̄ (m, 8, 9), b_e (m, 8, 6), ε̄p (m, 8), ε̄̇p (m, 8) in 1/s at t_n.
    :param trial: outputs F̄ (m, 8, 9), τ (m, 8, 6), b_e (m, 8, 6), Δγ (m, 8), J̄ (m,).
    Returns False when some element has no finite state (inverted), so the caller can cut the step back.
    """
    dndx, weight = reference
    fbar_n, be_n, ep_n, rate_n = committed
    fbar, tau, be, dgamma, j_centre = trial
    ue = np.empty((8, 3))
    buffers = (np.empty((9, 9)), np.empty(9), np.empty((9, 8, 3)), np.empty((6, 9)), np.empty((12, 9)),
               np.empty((8, 3)), np.empty(6), np.empty(9))
    ok = True
    for e in range(elements.shape[0]):
        for a in range(8):
            n = elements[e, a]
            ue[a, 0], ue[a, 1], ue[a, 2] = u[3 * n], u[3 * n + 1], u[3 * n + 2]
        j_centre[e] = _hex_element(
            ue, dndx[e], weight[e], (fbar_n[e], be_n[e], ep_n[e], rate_n[e]), dt, moduli, flow, with_tangent,
            buffers, (force[e], tangent[e], fbar[e], tau[e], be[e], dgamma[e]),
        )
        finite = j_centre[e] > 0.0
        for k in range(24):
            finite = finite and math.isfinite(force[e, k])
        ok = ok and finite
    return ok


@njit(cache=True)
def contact_forces_3d(
    nodes: np.ndarray, u: np.ndarray, surface: np.ndarray, start: np.ndarray, die_z: float,
    normal_stiffness: float, friction: float, slip_length: float, normal: np.ndarray, tangential: np.ndarray,
    tangent: np.ndarray,
) -> None:
    """Penalty contact of surface nodes with the rigid flat die z = die_z, isotropic regularised Coulomb friction.

    Active when the node is above the die plane (g = z − die_z > 0): f_n = k_n g, released for g ≤ 0.
    Friction opposes the node's slip w = (x, y) − (x, y)_start of the increment:
    f_t = −μ f_n (2/π) arctan(|w| / ℓ) w / |w| with a slip length ℓ the caller sets from a fixed slip
    velocity, ℓ = v_s · Δt, so that arctan(|w|/ℓ) = arctan(|ẇ| / v_s) depends on the slip velocity only and
    not on the increment size. Writes per surface node: normal f_n, tangential (2,) force on the body,
    tangent (3, 3) derivative of the residual contribution (−f_tx, −f_ty, f_n) w.r.t. (u_x, u_y, u_z).
    """
    tangent[:] = 0.0
    normal[:] = 0.0
    tangential[:] = 0.0
    for s in range(surface.size):
        n = surface[s]
        gap = nodes[n, 2] + u[3 * n + 2] - die_z
        if gap > 0.0:
            _node_contact(s, gap, nodes[n, 0] + u[3 * n] - start[s, 0], nodes[n, 1] + u[3 * n + 1] - start[s, 1],
                          normal_stiffness, friction, slip_length, normal, tangential, tangent)


@njit(cache=True, inline="always")
def _node_contact(
    s: int, gap: float, wx: float, wy: float, normal_stiffness: float, friction: float, slip_length: float,
    normal: np.ndarray, tangential: np.ndarray, tangent: np.ndarray,
) -> None:
    """Contact force and tangent of surface node s at penetration gap > 0 and slip (wx, wy) (``contact_forces_3d``)."""
    two_pi = 2.0 / math.pi
    fn = normal_stiffness * gap
    r = math.sqrt(wx * wx + wy * wy)
    xi = r / slip_length
    phi = two_pi * math.atan(xi)
    dphi = two_pi / ((1.0 + xi * xi) * slip_length)
    # φ(r)/r → (2/π)/ℓ as r → 0 (a viscous stick); series below the round-off of the arctan.
    ratio = phi / r if xi > 1e-6 else two_pi / slip_length * (1.0 - xi * xi / 3.0)
    ex, ey = (wx / r, wy / r) if r > 0.0 else (0.0, 0.0)
    normal[s] = fn
    tangential[s, 0] = -friction * fn * ratio * wx
    tangential[s, 1] = -friction * fn * ratio * wy
    mu_fn = friction * fn
    tangent[s, 0, 0] = mu_fn * (dphi * ex * ex + ratio * (1.0 - ex * ex))
    tangent[s, 0, 1] = mu_fn * (dphi - ratio) * ex * ey
    tangent[s, 1, 0] = tangent[s, 0, 1]
    tangent[s, 1, 1] = mu_fn * (dphi * ey * ey + ratio * (1.0 - ey * ey))
    tangent[s, 0, 2] = friction * normal_stiffness * ratio * wx
    tangent[s, 1, 2] = friction * normal_stiffness * ratio * wy
    tangent[s, 2, 2] = normal_stiffness
