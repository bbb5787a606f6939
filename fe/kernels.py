"""Numba leaf kernels: the Hencky return map at a Gauss point, F-bar quad4 forces, die contact and the
banded LU of the global tangent.

Formulation (why): multiplicative hyperelasto-plasticity with logarithmic (Hencky) elastic strain and the
exponential-map return in principal log-strain space (Simo 1992; de Souza Neto, Perić & Owen, *Computational
Methods for Plasticity*, box 14.3). The return map is the small-strain radial return acting on Hencky strains,
so plastic flow is exactly isochoric at any strain and rotations are handled exactly — what a 0.8/1.6 true
strain compression needs. Volumetric locking of the bilinear quad is removed with F-bar (de Souza Neto et al.
1996): the volumetric part of F at each Gauss point is replaced by the one at the element centre.

Tensors of the 2D models are stored flat: deformation gradient (F_xx, F_xz, F_zx, F_zz, F_yy) with y the
out-of-plane (hoop) direction; symmetric tensors (A_xx, A_xz, A_zz, A_yy). Stresses in MPa, lengths in mm,
forces in N (axisymmetric: the full 2π ring; plane strain: per mm of depth).

The element tangent is the exact derivative of the element's algorithmic internal force: the consistent
tangent of the return map (rate term included) in principal log-strain space, pushed through the isotropic
tensor function of b_e, the F-bar scaling and the spatial gradients by the chain rule (``_element_state``);
tests check it against finite differences of the force.

The helpers are inlined into the element loop (``inline="always"``): Numba then drops most of the reference
counting of the array views handed down per element and Gauss point, a fifth of the loop's time otherwise.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from forgerl.material.yield_table import yield_stress

LN10 = math.log(10.0)
GAUSS = 1.0 / math.sqrt(3.0)
QUAD_POINTS = np.array([[-GAUSS, -GAUSS], [GAUSS, -GAUSS], [GAUSS, GAUSS], [-GAUSS, GAUSS], [0.0, 0.0]])
"""The 2×2 Gauss points (weight 1 each) and, last, the element centre used by F-bar."""
NODE_XI = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
RETURN_MAP_RTOL = 1e-13
"""Relative tolerance on the yield function of the local return-map solve (tight: the FD tangent needs it)."""


@njit(cache=True, inline="always")
def _plastic_multiplier(
    q_trial: float, sig0: float, ep_n: float, guess: float, dt: float, shear: float, flow: tuple
) -> tuple[float, float]:
    """Δγ solving q_trial − 3GΔγ − σ_y(ε̄p_n + Δγ, log10(Δγ/dt)) = 0 by bracketed Newton, where
    Φ(0) = q_trial − sig0 > 0, and the hardening modulus H (MPa) of ``_principal_tangent`` at that Δγ.

    It starts from ``guess`` when that lies in the bracket: the last increment's Δγ rescaled to this dt is
    within ~0.1 % of the root and needs 3 yield-table evaluations, against 4–5 from the rate-independent
    estimate (q_trial − sig0) / 3G, which the first increment and a guess outside the bracket start from.
    """
    r0 = flow[2]
    log10_dt = math.log10(dt)
    lo, hi = 0.0, q_trial / (3.0 * shear)
    x = guess if 0.0 < guess < hi else (q_trial - sig0) / (3.0 * shear)
    for _ in range(100):
        # log10 through log (the constant folds): a third cheaper, the same to round-off.
        log_rate = math.log(x) * (1.0 / LN10) - log10_dt if x > 0.0 else r0 - 1.0
        sig, h_e, h_r = yield_stress(ep_n + x, log_rate, flow)
        phi = q_trial - 3.0 * shear * x - sig
        if abs(phi) <= RETURN_MAP_RTOL * q_trial:
            break
        if phi > 0.0:
            lo = x
        else:
            hi = x
        slope = -3.0 * shear - h_e - (h_r / (LN10 * x) if x > 0.0 else 0.0)
        step = x - phi / slope
        x = step if lo < step < hi else 0.5 * (lo + hi)
        if hi - lo <= 1e-17 * (1.0 + hi):
            # The bracket has closed on a kink of the table: the derivatives at the x returned.
            _, h_e, h_r = yield_stress(ep_n + x, math.log(x) * (1.0 / LN10) - log10_dt if x > 0.0 else r0 - 1.0, flow)
            break
    return x, (h_e + h_r / (LN10 * x) if x > 0.0 else h_e)


@njit(cache=True, inline="always")
def radial_return(
    dev: np.ndarray, ep_n: float, guess: float, dt: float, shear: float, flow: tuple
) -> tuple[float, float, float, float]:
    """The radial return on the trial deviatoric principal log strains dev (3,): the trial von Mises stress
    q = 2G·√(3/2)|dev| (MPa), Δγ (0 when elastic), the factor 1 − 3GΔγ/q on the deviator and the hardening
    modulus H = ∂σ_y/∂ε̄p + ∂σ_y/∂log10(ε̄̇p) / (ln10 Δγ) at the returned state (MPa; 0 when elastic), since
    ε̄̇p = Δγ/dt. ``guess``: a first guess of Δγ (see ``_plastic_multiplier``)."""
    q_trial = 2.0 * shear * math.sqrt(1.5 * (dev[0] * dev[0] + dev[1] * dev[1] + dev[2] * dev[2]))
    sig0, _, _ = yield_stress(ep_n, flow[2], flow)
    dgamma = 0.0
    scale = 1.0
    hardening = 0.0
    if q_trial > sig0:
        dgamma, hardening = _plastic_multiplier(q_trial, sig0, ep_n, guess, dt, shear, flow)
        scale = 1.0 - 3.0 * shear * dgamma / q_trial
    return q_trial, dgamma, scale, hardening


@njit(cache=True, inline="always")
def _product_2x2(
    a00: float, a01: float, a10: float, a11: float, b00: float, b01: float, b10: float, b11: float
) -> tuple[float, float, float, float]:
    """The 2×2 matrix product A B, row-major."""
    return a00 * b00 + a01 * b10, a00 * b01 + a01 * b11, a10 * b00 + a11 * b10, a10 * b01 + a11 * b11


@njit(cache=True, inline="always")
def _principal_tangent(
    dev: np.ndarray, dgamma: float, q_trial: float, hardening: float, moduli: tuple, out: np.ndarray
) -> None:
    """∂τ_i/∂ε_j (3, 3) of the principal Kirchhoff stresses w.r.t. the principal trial log strains (MPa).

    The small-strain consistent tangent of the radial return (de Souza Neto et al., eq. 7.120) with the
    rate-dependent hardening modulus of ``radial_return``.
    :param dev: trial deviatoric principal log strains (3,).
    """
    bulk, shear = moduli
    factor = 1.0
    plastic = 0.0
    norm = math.sqrt(dev[0] * dev[0] + dev[1] * dev[1] + dev[2] * dev[2])
    if dgamma > 0.0 and norm > 0.0:
        factor = 1.0 - 3.0 * shear * dgamma / q_trial
        plastic = 6.0 * shear * shear * (1.0 / (3.0 * shear + hardening) - dgamma / q_trial) / (norm * norm)
    for i in range(3):
        for j in range(3):
            delta = 1.0 if i == j else 0.0
            out[i, j] = bulk + 2.0 * shear * factor * (delta - 1.0 / 3.0) - plastic * dev[i] * dev[j]


TrialKinematics = namedtuple(
    "TrialKinematics",
    ["i00", "i01", "i10", "i11", "d00", "d01", "d10", "d11", "d33", "b1", "b2", "byy", "cc", "cs", "ss",
     "eps1", "eps2", "eps3"],
)
"""The kinematics of one Gauss point's increment: F_n^{-1} (i..), the incremental gradient ΔF = F F_n^{-1}
(d.., d33 out of plane), the principal values of the trial elastic b_e (b1 ≥ b2 in plane, byy), the
eigenprojection n1 ⊗ n1 of b1 as (cos², cos·sin, sin²) of the in-plane principal angle and the principal
trial log strains ε_i = ½ ln b_i."""

ReturnMapResult = namedtuple(
    "ReturnMapResult", ["dgamma", "q_trial", "scale", "hardening", "vol", "tau1", "tau2", "tau3"]
)
"""The radial return of one Gauss point: Δγ (= Δε̄p), the trial von Mises stress q (MPa), the factor on the
trial deviatoric strains (1 when elastic), the hardening modulus of ``radial_return`` (MPa), the volumetric log
strain and the principal Kirchhoff stresses (MPa)."""


@njit(cache=True, inline="always")
def _consistent_tangent(
    kin: TrialKinematics, ret: ReturnMapResult, dev: np.ndarray, f_n: np.ndarray, be_n: np.ndarray,
    moduli: tuple, dtau: np.ndarray, work: np.ndarray,
) -> None:
    """dtau (4, 5) = ∂τ/∂F, the algorithmic (consistent) material tangent of the return map.

    ∂τ/∂b_trial: isotropic tensor function of the in-plane block (eigenprojections E1, E2) plus the
    out-of-plane principal value (de Souza Neto et al., appendix A); ∂τ_i/∂b_j = D_ij / (2 b_j); then the
    chain rule through b_trial(F).
    """
    d = work[:3, :3]
    _principal_tangent(dev, ret.dgamma, ret.q_trial, ret.hardening, moduli, d)
    bp = work[3, :3]
    bp[0], bp[1], bp[2] = kin.b1, kin.b2, kin.byy
    for j in range(3):
        for i in range(3):
            d[i, j] /= 2.0 * bp[j]
    if kin.b1 - kin.b2 > 1e-8 * kin.b1:
        spin = (ret.tau1 - ret.tau2) / (kin.b1 - kin.b2)
    else:
        spin = d[0, 0] - d[0, 1]
    # Eigenprojections flat (xx, xz, zz); the xz column of a map on symmetric tensors counts xz and zx.
    rows1, rows2 = work[13, :3], work[14, :3]
    rows1[0], rows1[1], rows1[2] = kin.cc, kin.cs, kin.ss
    rows2[0], rows2[1], rows2[2] = kin.ss, -kin.cs, kin.cc
    db = work[5:9, :4]
    for r in range(3):
        for k in range(3):
            weight = 2.0 if k == 1 else 1.0
            value = weight * (
                d[0, 0] * rows1[r] * rows1[k] + d[0, 1] * rows1[r] * rows2[k]
                + d[1, 0] * rows2[r] * rows1[k] + d[1, 1] * rows2[r] * rows2[k]
            )
            iso = (1.0 if r == k else 0.0) - weight * (rows1[r] * rows1[k] + rows2[r] * rows2[k])
            db[r, k] = value + spin * iso
        db[r, 3] = d[0, 2] * rows1[r] + d[1, 2] * rows2[r]
    for k in range(3):
        weight = 2.0 if k == 1 else 1.0
        db[3, k] = weight * (d[2, 0] * rows1[k] + d[2, 1] * rows2[k])
    db[3, 3] = d[2, 2]
    # ∂b_trial/∂F: b = F M F^T with M = F_n^{-1} b_n F_n^{-T}, so ∂b_ij/∂F_kl = δ_ik Q_lj + δ_jk Q_li,
    # Q = F_n^{-1} b_n ΔF^T; out of plane b_yy = (F_yy / F_n,yy)² b_n,yy.
    a00, a01, a11 = be_n[0], be_n[1], be_n[2]
    u00, u01, u10, u11 = _product_2x2(kin.i00, kin.i01, kin.i10, kin.i11, a00, a01, a01, a11)
    q00, q01, q10, q11 = _product_2x2(u00, u01, u10, u11, kin.d00, kin.d10, kin.d01, kin.d11)
    dbdf = work[9:13]
    dbdf[:] = 0.0
    dbdf[0, 0], dbdf[0, 1] = 2.0 * q00, 2.0 * q10
    dbdf[1, 0], dbdf[1, 1], dbdf[1, 2], dbdf[1, 3] = q01, q11, q00, q10
    dbdf[2, 2], dbdf[2, 3] = 2.0 * q01, 2.0 * q11
    dbdf[3, 4] = 2.0 * kin.d33 * be_n[3] / f_n[4]
    for r in range(4):
        for k in range(5):
            acc = 0.0
            for m in range(4):
                acc += db[r, m] * dbdf[m, k]
            dtau[r, k] = acc


@njit(cache=True, inline="always")
def hencky_return_map(
    q: int,
    f: np.ndarray,
    f_n: np.ndarray,
    be_n: np.ndarray,
    ep_n: float,
    guess: float,
    dt: float,
    moduli: tuple,
    flow: tuple,
    tau: np.ndarray,
    be: np.ndarray,
    with_tangent: bool,
    dtau: np.ndarray,
    work: np.ndarray,
) -> float:
    """Exponential-map J2 return at Gauss point q; writes its Kirchhoff τ and elastic b_e, returns Δγ (= Δε̄p).

    :param f: deformation gradients at t_{n+1} (per point, flat, see module docstring); f_n those at t_n.
    :param be_n: elastic left Cauchy–Green tensors at t_n (per point, flat symmetric); tau, be: the outputs.
    :param ep_n: ε̄p at t_n; guess: a first guess of Δγ (``_plastic_multiplier``).
    :param dt: increment length (s), for the plastic strain rate Δγ/dt.
    :param moduli: (bulk modulus K, shear modulus G) in MPa; flow: the yield table (see ``yield_stress``).
    :param with_tangent: also write dtau[q] (4, 5) = ∂τ/∂F, the algorithmic (consistent) material tangent.
    :param work: (15, 5) scratch space.
    """
    bulk, shear = moduli
    # Incremental gradient ΔF = F F_n^{-1} (in-plane block and out-of-plane scalar).
    det_n = f_n[q, 0] * f_n[q, 3] - f_n[q, 1] * f_n[q, 2]
    i00, i01, i10, i11 = f_n[q, 3] / det_n, -f_n[q, 1] / det_n, -f_n[q, 2] / det_n, f_n[q, 0] / det_n
    d00, d01, d10, d11 = _product_2x2(f[q, 0], f[q, 1], f[q, 2], f[q, 3], i00, i01, i10, i11)
    d33 = f[q, 4] / f_n[q, 4]
    # Trial elastic b_e = ΔF b_e,n ΔF^T.
    a00, a01, a11 = be_n[q, 0], be_n[q, 1], be_n[q, 2]
    t00, t01, t10, t11 = _product_2x2(d00, d01, d10, d11, a00, a01, a01, a11)
    bxx, bxz, _, bzz = _product_2x2(t00, t01, t10, t11, d00, d10, d01, d11)
    byy = d33 * d33 * be_n[q, 3]
    # Principal values and eigenprojections of the in-plane block in closed form: with 2θ the angle of
    # (bxx − bzz, 2 bxz), cos² θ = (1 + cos 2θ) / 2 and cos θ sin θ = sin 2θ / 2, so no trigonometric function
    # is needed; equal eigenvalues (radius 0) take θ = 0.
    mean = 0.5 * (bxx + bzz)
    half_difference = 0.5 * (bxx - bzz)
    radius = math.sqrt(half_difference * half_difference + bxz * bxz)
    cos_2 = half_difference / radius if radius > 0.0 else 1.0
    cs = 0.5 * bxz / radius if radius > 0.0 else 0.0
    cc, ss = 0.5 + 0.5 * cos_2, 0.5 - 0.5 * cos_2
    b1, b2 = mean + radius, mean - radius
    eps1 = 0.5 * math.log(b1)
    eps2 = 0.5 * math.log(b2)
    eps3 = 0.5 * math.log(byy)
    vol = eps1 + eps2 + eps3
    dev = work[4, :3]
    dev[0], dev[1], dev[2] = eps1 - vol / 3.0, eps2 - vol / 3.0, eps3 - vol / 3.0
    q_trial, dgamma, scale, hardening = radial_return(dev, ep_n, guess, dt, shear, flow)
    pressure = bulk * vol
    tau1 = pressure + 2.0 * shear * scale * dev[0]
    tau2 = pressure + 2.0 * shear * scale * dev[1]
    tau3 = pressure + 2.0 * shear * scale * dev[2]
    # b_e,i = exp(2 (scale·dev_i + vol/3)) = b_i exp(2 (scale − 1) dev_i); the three factors multiply to 1
    # (the deviator has no trace), so two exponentials do.
    shrink1 = math.exp(2.0 * (scale - 1.0) * dev[0])
    shrink2 = math.exp(2.0 * (scale - 1.0) * dev[1])
    be1, be2 = b1 * shrink1, b2 * shrink2
    tau[q, 0] = cc * tau1 + ss * tau2
    tau[q, 1] = cs * (tau1 - tau2)
    tau[q, 2] = ss * tau1 + cc * tau2
    tau[q, 3] = tau3
    be[q, 0] = cc * be1 + ss * be2
    be[q, 1] = cs * (be1 - be2)
    be[q, 2] = ss * be1 + cc * be2
    be[q, 3] = byy / (shrink1 * shrink2)
    if with_tangent:
        kin = TrialKinematics(i00, i01, i10, i11, d00, d01, d10, d11, d33, b1, b2, byy, cc, cs, ss, eps1, eps2,
                              eps3)
        ret = ReturnMapResult(dgamma, q_trial, scale, hardening, vol, tau1, tau2, tau3)
        _consistent_tangent(kin, ret, dev, f_n[q], be_n[q], moduli, dtau[q], work)
    return dgamma


@njit(cache=True, inline="always")
def _deformation_gradient(
    ue: np.ndarray, dndx: np.ndarray, shape: np.ndarray, radius: np.ndarray, q: int, axisymmetric: bool,
    out: np.ndarray,
) -> None:
    """Flat F at point q into out[q] from nodal displacements ue (4, 2); hoop stretch 1 + u_x/R when
    axisymmetric. (Points are indices, not views, here and below: see the module docstring.)"""
    f00, f01, f10, f11 = 1.0, 0.0, 0.0, 1.0
    ux = 0.0
    for a in range(4):
        f00 += ue[a, 0] * dndx[q, a, 0]
        f01 += ue[a, 0] * dndx[q, a, 1]
        f10 += ue[a, 1] * dndx[q, a, 0]
        f11 += ue[a, 1] * dndx[q, a, 1]
        ux += shape[q, a] * ue[a, 0]
    out[q, 0], out[q, 1], out[q, 2], out[q, 3] = f00, f01, f10, f11
    out[q, 4] = 1.0 + ux / radius[q] if axisymmetric else 1.0


@njit(cache=True, inline="always")
def _determinant(f: np.ndarray, q: int) -> float:
    """J = det F of the flat F at point q."""
    return (f[q, 0] * f[q, 3] - f[q, 1] * f[q, 2]) * f[q, 4]


GaussPoint = namedtuple("GaussPoint", ["jac", "alpha", "scale", "hoop"])
"""Kinematics of one Gauss point of an F-bar quad: J = det F, the F-bar factor α = (J̄/J)^power, the weight of
the virtual-work integral on the current configuration (weight·J/J̄) and the hoop term 1/(R·F_yy) (0 in plane
strain)."""


@njit(cache=True, inline="always")
def _add_gauss_point_tangent(
    gp: GaussPoint, q: int, f: np.ndarray, t: np.ndarray, dtau: np.ndarray, dndx: np.ndarray, shape: np.ndarray,
    radius: np.ndarray, gradients: np.ndarray, hoop_centre: float, terms: np.ndarray, axisymmetric: bool,
    tangent: np.ndarray,
) -> None:
    """The exact derivative of Gauss point q's virtual-work force (``_element_state``) w.r.t. the nodal
    displacements, added to the element tangent (8, 8).

    With g_a = F^{-T} ∇_X N_a (gradients[q, a]; the centre's at index 4), a displacement u_bi of node b along
    i changes F by e_i ⊗ ∇_X N_b (and F_yy by N_b/R), so that d ln J = g_bi (+ N_b·hoop for i = x), dg_a =
    −g_b (g_a)_i and dF̄ = α dF + dα F with dα = −power·α·δ, δ = d ln J − d ln J̄: the chain rule through J
    (scale), F-bar (α), the material tangent dtau[q] = ∂τ/∂F̄ and the spatial gradients, in closed form per
    column. terms[a] holds τ g_a (in plane) and node a's force per unit scale, from ``_element_state``.
    """
    power = 1.0 / 3.0 if axisymmetric else 0.5
    scaled = 5 if axisymmetric else 4
    hoop = gp.hoop
    # ∂τ/∂F̄ : F, the part of dτ along the F-bar rescaling.
    tf0 = tf1 = tf2 = tf3 = 0.0
    for m in range(scaled):
        tf0 += dtau[q, 0, m] * f[q, m]
        tf1 += dtau[q, 1, m] * f[q, m]
        tf2 += dtau[q, 2, m] * f[q, m]
        tf3 += dtau[q, 3, m] * f[q, m]
    for b in range(4):
        for i in range(2):
            k = 2 * b + i
            delta = gradients[q, b, i] - gradients[4, b, i]
            hoop_stretch = axisymmetric and i == 0
            if hoop_stretch:
                delta += shape[q, b] * hoop - shape[4, b] * hoop_centre
            d_scale = gp.scale * delta
            d_alpha = -power * gp.alpha * delta
            nx, nz = gp.alpha * dndx[q, b, 0], gp.alpha * dndx[q, b, 1]
            dt0 = d_alpha * tf0 + dtau[q, 0, 2 * i] * nx + dtau[q, 0, 2 * i + 1] * nz
            dt1 = d_alpha * tf1 + dtau[q, 1, 2 * i] * nx + dtau[q, 1, 2 * i + 1] * nz
            dt2 = d_alpha * tf2 + dtau[q, 2, 2 * i] * nx + dtau[q, 2, 2 * i + 1] * nz
            dt3 = d_alpha * tf3 + dtau[q, 3, 2 * i] * nx + dtau[q, 3, 2 * i + 1] * nz
            d_hoop = 0.0
            if hoop_stretch:
                dfyy = gp.alpha * shape[q, b] / radius[q]
                dt0 += dtau[q, 0, 4] * dfyy
                dt1 += dtau[q, 1, 4] * dfyy
                dt2 += dtau[q, 2, 4] * dfyy
                dt3 += dtau[q, 3, 4] * dfyy
                d_hoop = -shape[q, b] * hoop * hoop
            tgx, tgz = terms[b, 0], terms[b, 1]
            for a in range(4):
                gx, gz = gradients[q, a, 0], gradients[q, a, 1]
                ga = gradients[q, a, i]
                dfx = dt0 * gx + dt1 * gz - tgx * ga + shape[q, a] * (dt3 * hoop + t[q, 3] * d_hoop)
                dfz = dt1 * gx + dt2 * gz - tgz * ga
                tangent[2 * a, k] += gp.scale * dfx + d_scale * terms[a, 2]
                tangent[2 * a + 1, k] += gp.scale * dfz + d_scale * terms[a, 1]


@njit(cache=True, inline="always")
def _spatial_gradients(f: np.ndarray, dndx: np.ndarray, q: int, gradients: np.ndarray) -> None:
    """g_a = F^{-T} ∇_X N_a (in plane) of the 4 nodes at point q into gradients[q] (4, 2)."""
    det_plane = f[q, 0] * f[q, 3] - f[q, 1] * f[q, 2]
    g00, g01, g10, g11 = f[q, 3] / det_plane, -f[q, 1] / det_plane, -f[q, 2] / det_plane, f[q, 0] / det_plane
    for a in range(4):
        gradients[q, a, 0] = dndx[q, a, 0] * g00 + dndx[q, a, 1] * g10
        gradients[q, a, 1] = dndx[q, a, 0] * g01 + dndx[q, a, 1] * g11


@njit(cache=True, inline="always")
def _element_state(
    ue: np.ndarray,
    dndx: np.ndarray,
    shape: np.ndarray,
    radius: np.ndarray,
    weight: np.ndarray,
    committed: tuple,
    dt: float,
    moduli: tuple,
    axisymmetric: bool,
    flow: tuple,
    with_tangent: bool,
    buffers: tuple,
    outputs: tuple,
) -> float:
    """Internal force (8,) and, with_tangent, its exact derivative (8, 8) of one F-bar quad; returns J̄:
    kinematics and F-bar at the 4 Gauss points and the centre, the return map per Gauss point
    (``hencky_return_map``), the force here and the tangent in ``_add_gauss_point_tangent`` (from each
    point's ``GaussPoint`` record).

    :param ue: nodal displacements (4, 2) in mm.
    :param dndx: (5, 4, 2) reference shape-function gradients at the 4 Gauss points and the centre.
    :param shape: (5, 4) shape-function values there; radius: (5,) reference x there.
    :param weight: (4,) Gauss weight × reference Jacobian (× 2π R when axisymmetric).
    :param committed: the element's state at t_n: F̄ (4, 5), b_e (4, 4), ε̄p (4,) and the last increment's
        ε̄̇p (4,) in 1/s, which times dt is the return map's first guess of Δγ.
    :param buffers: scratch (5, 5) F at the 4 Gauss points and the centre; dtau (4, 4, 5) ∂τ/∂F̄ per Gauss
        point; gradients (5, 4, 2) the spatial shape-function gradients per point; terms (4, 3) per node of
        the current Gauss point; work (15, 5).
    :param outputs: force (8,), tangent (8, 8), and the trial F̄ (4, 5), τ (4, 4), b_e (4, 4), Δγ (4,).
    """
    fbar_n, be_n, ep_n, rate_n = committed
    scratch, dtau, gradients, terms, work = buffers
    force, tangent, fbar, tau, be, dgamma = outputs
    for q in range(5):
        _deformation_gradient(ue, dndx, shape, radius, q, axisymmetric, scratch)
    j_centre = _determinant(scratch, 4)
    # F-bar: rescale F (axisymmetric: all of it, cube root; plane strain: in-plane, square root) to det = J̄.
    power = 1.0 / 3.0 if axisymmetric else 0.5
    scaled = 5 if axisymmetric else 4
    force[:] = 0.0
    hoop_centre = 0.0
    if with_tangent:
        tangent[:] = 0.0
        _spatial_gradients(scratch, dndx, 4, gradients)
        hoop_centre = 1.0 / (radius[4] * scratch[4, 4]) if axisymmetric else 0.0
    for q in range(4):
        jac = _determinant(scratch, q)
        alpha = (j_centre / jac) ** power
        for k in range(5):
            fbar[q, k] = alpha * scratch[q, k] if k < scaled else scratch[q, k]
        dgamma[q] = hencky_return_map(
            q, fbar, fbar_n, be_n, ep_n[q], rate_n[q] * dt, dt, moduli, flow, tau, be, with_tangent, dtau, work,
        )
        # Virtual work ∫ σ(F̄) : ∇_x δu dv on the current configuration, dv = J dV, σ(F̄) = τ̄ / J̄.
        scale = weight[q] * jac / j_centre
        _spatial_gradients(scratch, dndx, q, gradients)
        t0, t1, t2, t3 = tau[q, 0], tau[q, 1], tau[q, 2], tau[q, 3]
        hoop = 1.0 / (radius[q] * scratch[q, 4]) if axisymmetric else 0.0
        for a in range(4):
            gx, gz = gradients[q, a, 0], gradients[q, a, 1]
            terms[a, 0] = t0 * gx + t1 * gz
            terms[a, 1] = t1 * gx + t2 * gz
            terms[a, 2] = terms[a, 0] + t3 * shape[q, a] * hoop
            force[2 * a] += scale * terms[a, 2]
            force[2 * a + 1] += scale * terms[a, 1]
        if with_tangent:
            _add_gauss_point_tangent(GaussPoint(jac, alpha, scale, hoop), q, scratch, tau, dtau, dndx, shape, radius,
                                     gradients, hoop_centre, terms, axisymmetric, tangent)
    return j_centre


@njit(cache=True)
def element_forces_tangents(
    elements: np.ndarray,
    u: np.ndarray,
    reference: tuple,
    committed: tuple,
    dt: float,
    moduli: tuple,
    axisymmetric: bool,
    flow: tuple,
    with_tangent: bool,
    force: np.ndarray,
    tangent: np.ndarray,
    trial: tuple,
) -> bool:
    """Element internal forces (m, 8), consistent tangents (m, 8, 8) and trial Gauss-point states.

    :param reference: per-element reference geometry (dndx (m, 5, 4, 2), shape (5, 4), radius (m, 5),
        weight (m, 4)) from ``forgerl.fe.solver.reference_geometry``.
    :param committed: Gauss-point state at t_n: F̄ (m, 4, 5), b_e (m, 4, 4), ε̄p (m, 4), ε̄̇p (m, 4) in 1/s.
    :param trial: outputs at t_{n+1}: F̄ (m, 4, 5), τ (m, 4, 4), b_e (m, 4, 4), Δγ (m, 4), J̄ (m,).
    Returns False when some element has no finite state (inverted element or a non-positive stretch), so
    the caller can cut the step back.
    """
    dndx, shape, radius, weight = reference
    fbar_n, be_n, ep_n, rate_n = committed
    fbar, tau, be, dgamma, j_centre = trial
    m = elements.shape[0]
    ue = np.empty((4, 2))
    scratch = np.empty((5, 5))
    buffers = (scratch, np.empty((4, 4, 5)), np.empty((5, 4, 2)), np.empty((4, 3)), np.empty((15, 5)))
    ok = True
    for e in range(m):
        for a in range(4):
            ue[a, 0] = u[2 * elements[e, a]]
            ue[a, 1] = u[2 * elements[e, a] + 1]
        j_centre[e] = _element_state(
            ue, dndx[e], shape, radius[e], weight[e], (fbar_n[e], be_n[e], ep_n[e], rate_n[e]), dt, moduli,
            axisymmetric, flow, with_tangent, buffers, (force[e], tangent[e], fbar[e], tau[e], be[e], dgamma[e]),
        )
        finite = j_centre[e] > 0.0
        for i in range(8):
            finite = finite and math.isfinite(force[e, i])
        ok = ok and finite
    return ok


@njit(cache=True)
def assemble_triplets(
    out: np.ndarray, slots: np.ndarray, zero: np.ndarray, unit: np.ndarray, element_values: np.ndarray,
    contact_values: np.ndarray,
) -> None:
    """Sum the triplets' values (the element blocks', then the contact blocks', flat) into out[slots[i]], then
    zero the entries at ``zero`` and set those at ``unit`` to 1 (the fixed dofs' rows and columns); out is
    cleared first."""
    out[:] = 0.0
    k = element_values.size
    for i in range(k):
        out[slots[i]] += element_values[i]
    for i in range(contact_values.size):
        out[slots[k + i]] += contact_values[i]
    for i in range(zero.size):
        out[zero[i]] = 0.0
    for i in range(unit.size):
        out[unit[i]] = 1.0


BAND_PIVOT_RTOL = 1e-6
"""Smallest ratio of a pivot of ``band_lu_solve`` to its matrix diagonal entry: below it the elimination has
cancelled most of the diagonal, and the caller solves again with row pivoting. The tangents of this project's
2D meshes stay above 0.09 (an element-dominated, nearly symmetric positive-definite matrix), where LU without
pivoting has no growth (max |U| / max |A| ≤ 1.04 over a cylinder and a bone episode)."""


@njit(cache=True, inline="always")
def _pivot_accepted(pivot: float, diagonal: float) -> bool:
    """Whether LU without pivoting may divide by this pivot (``BAND_PIVOT_RTOL``)."""
    return math.isfinite(pivot) and pivot != 0.0 and abs(pivot) >= BAND_PIVOT_RTOL * abs(diagonal)


@njit(cache=True)
def band_lu_solve(band: np.ndarray, bandwidth: int, x: np.ndarray) -> bool:
    """Solve A x = b in place by LU without row pivoting; False (x then undefined) at a pivot that is not
    finite or is below ``BAND_PIVOT_RTOL`` of its diagonal entry.

    :param band: A (n × n, half-bandwidth k) as LAPACK's band storage without the pivoting rows, (2k + 1, n)
        Fortran-ordered, A[i, j] at band[k + i − j, j]; overwritten by the factors.
    :param x: b (n,) on entry, the solution on return.
    Why not LAPACK's dgbtrf: partial pivoting swaps rows in most of this project's tangents (up to 135 of
    1,386 on the cylinder), which doubles the upper band of U and the work, and its blocked code has much
    overhead at k ≈ 45; this elimination is 2–3× faster on the cylinder's matrix. It eliminates two columns
    per pass over the trailing columns (each entry gets the same two updates in the same order as one column
    at a time, so the factors are the same), which saves a third of the loads and stores; its inner loops
    index with unsigned integers, since Numba's wrap-around test of negative indices otherwise keeps LLVM
    from vectorising them.
    """
    k = bandwidth
    n = band.shape[1]
    ld = 2 * k + 1
    flat = band.T.ravel()  # a view: band is Fortran-ordered, so a column of the band is contiguous
    diagonal = np.empty(n)
    for c in range(n):
        diagonal[c] = flat[c * ld + k]
    first, second = np.empty(k), np.empty(k)  # the multipliers of columns c and c + 1
    for c in range(0, n, 2):
        pivot_at = c * ld + k
        if not _pivot_accepted(flat[pivot_at], diagonal[c]):
            return False
        if c == n - 1:
            break
        rows = min(k, n - 1 - c)
        for i in range(rows):
            flat[pivot_at + 1 + i] /= flat[pivot_at]
            first[i] = flat[pivot_at + 1 + i]
        # Column c + 1 (rows c + 1 … c + rows) by column c, then its own pivot and multipliers.
        next_at = (c + 1) * ld + k
        factor = flat[next_at - 1]
        if factor != 0.0:
            for i in range(np.uint64(rows)):
                flat[np.uint64(next_at) + i] -= first[i] * factor
        if not _pivot_accepted(flat[next_at], diagonal[c + 1]):
            return False
        rows_next = min(k, n - 2 - c)
        for i in range(rows_next):
            flat[next_at + 1 + i] /= flat[next_at]
            second[i] = flat[next_at + 1 + i]
        # Columns c + 2 … c + 1 + rows_next: rows c and c + 1 of U, then the rows below by both columns.
        both = np.uint64(rows - 1)
        for j in range(2, rows_next + 2):
            top = (c + j) * ld + k - j  # row c of column c + j
            u0 = flat[top] if j <= rows else 0.0
            u1 = flat[top + 1] - first[0] * u0 if j <= rows else flat[top + 1]
            flat[top + 1] = u1
            if u0 != 0.0 or u1 != 0.0:
                below = np.uint64(top + 2)
                for i in range(both):
                    flat[below + i] = (flat[below + i] - first[i + np.uint64(1)] * u0) - second[i] * u1
                for i in range(both, np.uint64(rows_next)):
                    flat[below + i] -= second[i] * u1
    for c in range(n):
        value = x[c]
        if value != 0.0:
            start = np.uint64(c * ld + k + 1)
            below = np.uint64(c + 1)
            for i in range(np.uint64(min(k, n - 1 - c))):
                x[below + i] -= flat[start + i] * value
    for c in range(n - 1, -1, -1):
        x[c] /= flat[c * ld + k]
        value = x[c]
        rows = min(k, c)
        start = np.uint64(c * ld + k - rows)
        above = np.uint64(c - rows)
        for i in range(np.uint64(rows)):
            x[above + i] -= flat[start + i] * value
    return True


@njit(cache=True)
def contact_forces(
    nodes: np.ndarray,
    u: np.ndarray,
    surface: np.ndarray,
    x_start: np.ndarray,
    die_z: float,
    normal_stiffness: float,
    friction: float,
    slip_scale: float,
    normal: np.ndarray,
    tangential: np.ndarray,
    tangent: np.ndarray,
    residual: np.ndarray,
) -> None:
    """Penalty contact of surface nodes with the rigid flat die z = die_z, regularised Coulomb friction.

    A node is active when it is above the die plane (penetration g = z − die_z > 0): the normal force
    f_n = k_n g pushes it down, and it is released as soon as g ≤ 0 (no tensile contact force).
    Friction opposes the slip s = x − x_start of the increment: f_t = −μ f_n (2/π) arctan(s / slip_scale),
    the arctan law of rigid-plastic forging codes (Chen & Kobayashi 1978): full Coulomb sliding once the
    slip exceeds a few slip_scale, a stiff viscous stick below — smooth, so Newton stays quadratic where a
    stick/slip switch would chatter. Writes per surface node: normal (f_n ≥ 0), tangential (signed force on
    the body along x), tangent (2×2 derivative of the residual contribution (−f_t, f_n) w.r.t. (u_x, u_z)),
    and adds (−f_t, f_n) to the residual (2 per node, N).
    """
    for s in range(surface.size):
        n = surface[s]
        gap = nodes[n, 1] + u[2 * n + 1] - die_z
        tangent[s, :, :] = 0.0
        if gap <= 0.0:
            normal[s] = 0.0
            tangential[s] = 0.0
            continue
        fn = normal_stiffness * gap
        xi = (nodes[n, 0] + u[2 * n] - x_start[s]) / slip_scale
        shape = (2.0 / math.pi) * math.atan(xi)
        normal[s] = fn
        tangential[s] = -friction * fn * shape
        tangent[s, 0, 0] = friction * fn * (2.0 / math.pi) / ((1.0 + xi * xi) * slip_scale)
        tangent[s, 0, 1] = friction * normal_stiffness * shape
        tangent[s, 1, 1] = normal_stiffness
        residual[2 * n] -= tangential[s]
        residual[2 * n + 1] += fn
