"""Verification of the implicit FE solver against physics: each test asserts a number a correct solver must
reproduce (analytic solutions, conservation laws, convergence rates). Small meshes; the file runs in well
under a minute on one core.

The values measured when the tests were written are quoted in each docstring.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from forgerl.fe.mesh import CYLINDER_HALF_HEIGHT_MM, CYLINDER_RADIUS_MM, Mesh, cylinder_mesh, structured_quads
from forgerl.fe.solver import Solver, SolverSettings
from forgerl.material.material import load_parameters
from forgerl.material.surface import FlowStressSurface, synthetic_surface
from forgerl.material.yield_table import YieldTable, load_flow_curve_csv, rate_independent_table
from forgerl.process import CYLINDER

MATERIAL = load_parameters()
E_MPA, NU = MATERIAL.youngs_modulus_mpa, MATERIAL.poisson_ratio
H0, R0 = CYLINDER_HALF_HEIGHT_MM, CYLINDER_RADIUS_MM
V0_MM3 = math.pi * R0**2 * H0
"""Volume of the upper half of the cylinder: what the axisymmetric quarter model integrates."""

PERFECTLY_PLASTIC_MPA = 60.0
PERFECTLY_PLASTIC = rate_independent_table(np.array([0.0, 2.0]), np.array([PERFECTLY_PLASTIC_MPA] * 2))
"""Non-softening, rate-independent: a well-defined flow stress for the friction and volume checks."""


def _settings(friction: float, **numerics: float) -> SolverSettings:
    return SolverSettings(youngs_modulus_mpa=E_MPA, poisson=NU, friction=friction, **numerics)


def _cylinder_solver(size: str, table: YieldTable, friction: float) -> Solver:
    return Solver(cylinder_mesh(size), table, _settings(friction), top_z=H0)


def _homogeneous_area_mm2(solver: Solver) -> float:
    """Die contact area (mm²) of homogeneous compression at the solver's die displacement (volume conservation)."""
    return math.pi * R0**2 * H0 / (H0 - solver.state.die_displacement_mm)


@pytest.fixture(scope="module")
def surface() -> FlowStressSurface:
    return synthetic_surface(0, scale=1.115)


# -- 1. frictionless homogeneous compression --------------------------------------------------------------------
def test_frictionless_compression_is_homogeneous_and_follows_the_surface(surface: FlowStressSurface) -> None:
    """No friction: every Gauss point has the same ε̄p and ε̄̇p, the die force is σ_y(ε̄p, ε̄̇p)·A(h), and the
    element stress is the surface's at its ε̄p and ε̄̇p; checked at global strains ≈ 0.2, 0.5 and 0.8 on the
    rate-dependent surface at 0.02 mm/s (ε̇ rises from 0.005 to 0.011 1/s).

    Measured (4x6): ε̄p and ε̄̇p spreads ≤ 2.1e-6 relative, force error ≤ 3.2e-7, Kirchhoff stress = table value
    to 2.8e-7 (tolerances 10× these), Cauchy element stress vs the surface +0.04 %, +0.03 %, +0.32 % (at 0.8
    the table's last plastic strain, 0.799, is passed and its edge value held).
    """
    table = surface.yield_table(E_MPA)
    solver = _cylinder_solver("4x6", table, friction=0.0)
    velocity, increments = 0.02, 40
    dt = CYLINDER.stroke_mm / velocity / increments
    for k in range(1, increments + 1):
        solver.advance(dt, velocity)
        if k not in (10, 25, 40):
            continue
        strain, rate = solver.state.plastic_strain, solver.state.plastic_rate
        assert np.ptp(strain) <= 2e-5 * strain.mean() and np.ptp(rate) <= 2e-5 * rate.mean()
        flow = table(float(strain.mean()), float(rate.mean()))
        force_error = solver.die_force() / (flow * _homogeneous_area_mm2(solver)) - 1.0
        assert abs(force_error) < 3e-6, force_error  # 10× the measured 3.2e-7
        # The return map holds the Kirchhoff von Mises stress on the yield surface; the Cauchy stress differs
        # by the elastic volume change J = 1 − p/K (≈ 3e-4 here).
        kirchhoff = solver.element_stress() * solver.state.j_centre
        np.testing.assert_allclose(kirchhoff, flow, rtol=3e-6)
        total_strain = float(strain.mean()) + flow / E_MPA
        on_surface = float(surface.flow_stress(total_strain, float(rate.mean())))
        np.testing.assert_allclose(solver.element_stress(), on_surface, rtol=5e-3)
    assert solver.state.die_displacement_mm == pytest.approx(CYLINDER.stroke_mm)
    assert CYLINDER.global_strain(solver.state.die_displacement_mm) == pytest.approx(0.8, abs=1e-4)


def test_a_flow_curve_is_followed_from_the_first_increment(tmp_path) -> None:
    """``--flow-curve``: a CSV curve with a steep initial rise (σ = 40 + 60·(1 − exp(−ε̄p/0.01)) MPa, points
    every 0.001 to 0.05, then every 0.05 to ε̄p = 3), frictionless: the die force over the homogeneous area,
    F/A(h) = τ, is the input curve linearly interpolated at the elements' ε̄p from the first increment on.
    The table's grid is as fine as the input's smallest step, so every input point is a grid point.

    Measured: force error ≤ 6.7e-7 over the first 30 increments (ε̄p 0.0007 … 0.03); the former 401-point grid
    (step 0.0075) put it 2.3 %, 4.3 %, 5.1 % low over the first three (2.0 % RMS over the 30).
    """
    strain = np.concatenate([np.arange(0.0, 0.05, 0.001), np.arange(0.05, 3.0 + 1e-9, 0.05)])
    stress = 40.0 + 60.0 * (1.0 - np.exp(-strain / 0.01))
    path = tmp_path / "steep.csv"
    path.write_text("plastic strain,stress MPa\n" + "".join(f"{e:.17g},{s:.17g}\n" for e, s in zip(strain, stress)))
    table = load_flow_curve_csv(path)
    solver = _cylinder_solver("2x3", table, friction=0.0)
    errors = []
    for _ in range(30):
        solver.advance(1.0, 0.004)
        ep = float(solver.state.plastic_strain.mean())
        errors.append(solver.die_force() / (float(np.interp(ep, strain, stress)) * _homogeneous_area_mm2(solver)) - 1)
    assert float(solver.state.plastic_strain.min()) > 0.02
    assert np.abs(errors).max() < 7e-6, errors


# -- 2. patch test and small-strain elasticity ---------------------------------------------------------------
def _block_mesh(nx: int, nz: int, width: float, height: float, axisymmetric: bool) -> Mesh:
    """Tensor-grid quarter block 0 … width × 0 … height: symmetry planes x = 0 and z = 0, the top face touches
    the die."""
    nodes, elements = structured_quads(np.linspace(0.0, width, nx + 1), np.linspace(0.0, height, nz + 1))
    i, j = np.arange(nodes.shape[0]) % (nx + 1), np.arange(nodes.shape[0]) // (nx + 1)
    return Mesh(nodes=nodes, elements=elements, symmetry_x_nodes=np.flatnonzero(i == 0),
                symmetry_z_nodes=np.flatnonzero(j == 0), surface_nodes=np.flatnonzero(j == nz),
                axisymmetric=axisymmetric)


@pytest.mark.parametrize("axisymmetric", [True, False], ids=["axisymmetric", "plane-strain"])
def test_patch_test_reproduces_a_linear_field_on_a_distorted_mesh(axisymmetric: bool) -> None:
    """A linear displacement field prescribed on the boundary of a distorted 3×4 patch (interior nodes moved by
    up to ±0.25 mm, 1/4 of an element) is reproduced exactly inside, with a constant stress, at finite
    plastic strain (ε̄p ≈ 0.2). Axisymmetric: u_r = a·r, u_z = b·z (the linear fields in equilibrium without a
    body force, σ_rr = σ_θθ); plane strain: a full displacement gradient with shear.

    Measured: displacement error 3e-14 mm, Gauss-point stress spread 1e-11 relative.
    """
    nx, nz = 3, 4
    # Plane strain: off the origin, so that no symmetry of the field hides an error.
    x0 = 0.0 if axisymmetric else 1.0
    nodes, elements = structured_quads(np.linspace(x0, x0 + 2.0, nx + 1), np.linspace(0.0, 3.0, nz + 1))
    i, j = np.arange(nodes.shape[0]) % (nx + 1), np.arange(nodes.shape[0]) // (nx + 1)
    boundary = (i == 0) | (i == nx) | (j == 0) | (j == nz)
    nodes[~boundary] += np.random.default_rng(1).uniform(-0.25, 0.25, (int((~boundary).sum()), 2))
    patch = Mesh(nodes=nodes, elements=elements, axisymmetric=axisymmetric)  # no symmetry planes, no die
    gradient = np.array([[0.1, 0.0], [0.0, -0.2]]) if axisymmetric else np.array([[-0.1, 0.07], [0.15, 0.2]])
    exact = nodes @ gradient.T
    fixed = np.flatnonzero(np.repeat(boundary, 2))
    table = rate_independent_table(np.array([0.0, 2.0]), np.array([60.0, 90.0]))
    solver = Solver(patch, table, _settings(friction=0.0), top_z=100.0, fixed_dofs=fixed)
    assert_patch_reproduced(solver, exact, fixed, min_strain=0.15)


def assert_patch_reproduced(solver: Solver, exact: np.ndarray, fixed: np.ndarray, min_strain: float) -> None:
    """One increment to the displacements ``exact`` (n, dim) prescribed on the ``fixed`` dofs: the free nodes
    reproduce them (1e-10 mm), the Kirchhoff stress is the same at every Gauss point (1e-8 relative) and the
    plastic strain is uniform (1e-10) and above ``min_strain``."""
    solver.advance(1.0, 1e-9, fixed_values=exact.ravel()[fixed])
    np.testing.assert_allclose(solver.state.u.reshape(exact.shape), exact, rtol=0.0, atol=1e-10)
    tau = solver.state.tau.reshape(-1, solver.state.tau.shape[-1])
    assert np.abs(tau - tau[0]).max() <= 1e-8 * np.abs(tau).max()
    strain = solver.state.plastic_strain
    assert strain.min() > min_strain and np.ptp(strain) <= 1e-10


@pytest.mark.parametrize("axisymmetric", [True, False], ids=["axisymmetric", "plane-strain"])
def test_small_strain_uniaxial_compression_matches_linear_elasticity(axisymmetric: bool) -> None:
    """A frictionless die compresses an elastic block by ε = 1e-4 (shortening counted positive): force and
    lateral expansion are the linear-elastic ones. Axisymmetric (uniaxial stress): F = E·ε·A, ε_r = ν·ε.
    Plane strain (ε_yy = 0, σ_xx = 0): F = E/(1 − ν²)·ε·W per mm depth, ε_x = ν/(1 − ν)·ε.

    Measured: force +0.012 % / +0.013 %, lateral strain +0.004 % / +0.007 % (geometric nonlinearity O(ε)).
    """
    width, height = R0, H0
    mesh = _block_mesh(3, 4, width, height, axisymmetric)
    elastic = rate_independent_table(np.array([0.0, 1.0]), np.array([1e6, 1e6]))
    solver = Solver(mesh, elastic, _settings(friction=0.0), top_z=height)
    solver.advance(1.0, 1e-4 * height)
    u = solver.state.u.reshape(-1, 2)
    strain = -u[mesh.nodes[:, 1] == height, 1].mean() / height
    lateral = u[mesh.nodes[:, 0] == width, 0].mean() / width
    if axisymmetric:
        force, lateral_exact = E_MPA * strain * math.pi * width**2, NU * strain
    else:
        force, lateral_exact = E_MPA / (1.0 - NU**2) * strain * width, NU / (1.0 - NU) * strain
    assert strain == pytest.approx(1e-4, rel=1e-3)
    assert solver.die_force() == pytest.approx(force, rel=5e-4)
    assert lateral == pytest.approx(lateral_exact, rel=5e-4)


# -- 3./4. compression with friction: incompressibility, die pressure, barrelling -------------------------------
@dataclasses.dataclass
class FrictionRun:
    solver: Solver
    early_force_ratio: float
    early_slab: float


@pytest.fixture(scope="module")
def friction_run() -> FrictionRun:
    """10x16 cylinder, perfectly plastic 60 MPa, μ = 0.1, to 0.8 true strain in 110 increments (0.02 mm)."""
    solver = _cylinder_solver("10x16", PERFECTLY_PLASTIC, friction=0.1)
    velocity, increments = CYLINDER.initial_velocity_mm_s, 110
    dt = CYLINDER.stroke_mm / velocity / increments
    early_force_ratio = early_slab = math.nan
    for k in range(increments):
        solver.advance(dt, velocity)
        if k == 11:  # global strain 0.06: still nearly cylindrical
            early_force_ratio, early_slab = _force_ratio(solver), _slab_estimate(solver, 0.1)
    return FrictionRun(solver, early_force_ratio, early_slab)


def _force_ratio(solver: Solver) -> float:
    """Die force over the frictionless homogeneous force σ_y·A(h)."""
    return solver.die_force() / (PERFECTLY_PLASTIC_MPA * _homogeneous_area_mm2(solver))


def _slab_estimate(solver: Solver, friction: float) -> float:
    """Slab (Siebel) mean die pressure over flow stress, 1 + 2μr/(3h), on the homogeneous radius r and the
    current full height h."""
    half_height = H0 - solver.state.die_displacement_mm
    return 1.0 + 2.0 * friction * math.sqrt(_homogeneous_area_mm2(solver) / math.pi) / (3.0 * 2.0 * half_height)


def test_plastic_flow_is_isochoric_at_large_strain(friction_run: FrictionRun) -> None:
    """Volume change at 0.8 true strain with friction and barrelling: plastic flow is isochoric, what is left is
    the elastic dilatation −p/K (p/K ≈ 2e-4 at p = σ_y/3, more under the friction hill) and discretisation.
    Measured: −0.0595 %; the bound is 2× that (10× would be looser than the 0.5 % it replaces)."""
    solver = friction_run.solver
    assert CYLINDER.global_strain(solver.state.die_displacement_mm) == pytest.approx(0.8, abs=1e-4)
    assert -1.2e-3 < solver.volume() / V0_MM3 - 1.0 < 0.0


def test_friction_raises_die_pressure_less_than_the_slab_estimate(friction_run: FrictionRun) -> None:
    """μ = 0.1 against the slab estimate 1 + 2μr/(3h) (SPEC §4: the dead zone and barrelling keep the force
    below it). Early (ε = 0.06): friction lifts the force above the frictionless σ_y·A(h), less than the slab
    estimate. At 0.8: the force stays below the slab estimate, while the mean pressure on the (smaller) real
    contact area exceeds σ_y: the bulge outside the contact constrains the material under the die.

    Measured: early F/(σ_y·A) = 1.0130 vs slab 1.0229; at 0.8 F/(σ_y·A) = 0.988 vs slab 1.069, contact
    radius 0.88 of the homogeneous one, mean contact pressure / σ_y = 1.27.
    """
    assert 1.005 < friction_run.early_force_ratio < friction_run.early_slab
    solver = friction_run.solver
    assert 0.95 < _force_ratio(solver) < _slab_estimate(solver, 0.1)
    mean_pressure = solver.die_force() / (math.pi * solver.contact_extent() ** 2)
    assert 1.1 < mean_pressure / PERFECTLY_PLASTIC_MPA < 1.5


def test_friction_barrels_the_free_surface_and_folds_the_top_edge_over(friction_run: FrictionRun) -> None:
    """The lateral surface bulges beyond the homogeneous radius at mid-height while the top edge hangs back; the
    top outer corner stays on the die and initially lateral nodes have folded onto it.

    Measured (10x16 at 0.8): equator r = 3.91 mm > homogeneous 3.73 mm > top corner 3.04 mm; lateral node rows
    14 and 15 (of 16) in contact.
    """
    solver = friction_run.solver
    mesh, nodes = solver.mesh, solver.displaced_nodes()
    nr, nz = 10, 16
    column, row = np.arange(mesh.n_nodes) % (nr + 1), np.arange(mesh.n_nodes) // (nr + 1)
    equator = int(np.flatnonzero((column == nr) & (row == 0))[0])
    corner = int(np.flatnonzero((column == nr) & (row == nz))[0])
    homogeneous_radius = math.sqrt(_homogeneous_area_mm2(solver) / math.pi)
    assert nodes[equator, 0] > 1.02 * homogeneous_radius
    assert nodes[corner, 0] < 0.9 * homogeneous_radius
    in_contact = mesh.surface_nodes[solver.state.contact_normal > 0.0]
    die_z = H0 - solver.state.die_displacement_mm
    assert corner in in_contact and nodes[corner, 1] == pytest.approx(die_z, abs=1e-5)
    folded = in_contact[(column[in_contact] == nr) & (row[in_contact] < nz)]
    assert folded.size >= 1
    np.testing.assert_allclose(nodes[folded, 1], die_z, atol=1e-5)


# -- 5. mesh convergence -------------------------------------------------------------------------------------
@pytest.mark.slow
def test_die_force_converges_under_mesh_refinement(surface: FlowStressSurface) -> None:
    """10x16 → 20x32 → 40x64 on the rate-dependent surface with μ = 0.1, the same 75 increments to
    d = 1.5 mm (true strain 0.47, past the peak into softening; 40x64 to the full stroke would take minutes):
    the change of the die force shrinks with each refinement, about halving (first order, as expected from
    the contact edge), and the chosen centre element's σ changes by less than 0.1 %.

    Measured: F = 1272.52, 1271.82, 1271.47 N (changes −0.70, −0.36 N: ratio 0.51); σ_centre 43.692,
    43.697, 43.707 MPa.
    """
    table = surface.yield_table(E_MPA)
    velocity, increments, stroke = CYLINDER.initial_velocity_mm_s, 75, 1.5
    forces, stresses = [], []
    for size in ("10x16", "20x32", "40x64"):
        solver = _cylinder_solver(size, table, friction=0.1)
        for _ in range(increments):
            solver.advance(stroke / velocity / increments, velocity)
        forces.append(solver.die_force())
        stresses.append(float(solver.element_stress()[solver.mesh.groups["chosen"]].mean()))
    coarse, fine = abs(forces[1] - forces[0]), abs(forces[2] - forces[1])
    assert fine < 0.75 * coarse
    assert fine < 1e-3 * forces[2]
    np.testing.assert_allclose(stresses, stresses[-1], rtol=1e-3)


# -- 6. quadratic convergence of Newton ------------------------------------------------------------------------
def test_newton_converges_quadratically_on_a_plastic_increment(surface: FlowStressSurface) -> None:
    """A plastic increment with contact and friction (10x16, μ = 0.1, d = 0.42 → 0.47 mm, past the peak),
    started cold (zero predictor) so that Newton starts far from the solution and has to converge:
    once |R| ≤ 2 % of the die force F, each iteration squares the relative residual, |R_k+1|/F ≤ 10·(|R_k|/F)²,
    down to the round-off floor (penalty stiffness × coordinate round-off, ~1e-9 F). A linearly converging
    iteration would need a contraction of 3e-4 per step to pass.

    Measured: |R|/F = 3.3e5, 0.87, 0.13, 4.7e-2, 1.2e-2, 1.6e-4, 4.4e-8, 1.0e-9; from 1.2e-2 on
    (|R_k+1|/F)/(|R_k|/F)² = 1.0, 1.8.
    """
    solver = _cylinder_solver("10x16", surface.yield_table(E_MPA), friction=0.1)
    velocity = CYLINDER.initial_velocity_mm_s
    for _ in range(20):
        solver.advance(4.0, velocity)
    solver.settings = dataclasses.replace(solver.settings, residual_rtol=1e-8)
    solver.state.last_du[:] = 0.0
    stats = solver.advance(10.0, velocity)
    assert stats.cutbacks == 0 and solver.state.plastic_rate.max() > 0.0
    relative = np.array(stats.residual_histories[-1]) / solver.die_force()
    assert relative[0] > 1.0 and relative[-1] <= 1e-8
    pairs = [(a, b) for a, b in zip(relative[:-1], relative[1:], strict=True) if a <= 0.02 and b >= 1e-8]
    assert len(pairs) >= 2, relative
    for a, b in pairs:
        assert b <= 10.0 * a * a, relative
