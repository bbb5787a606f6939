"""The plane-strain bone FE model over its whole stroke (SPEC §4): shaft contact, area, group stresses.

All on the small mesh (36 × 6): one constant-velocity episode to the full stroke shared by the tests (~4 s),
and one fixed-profile episode, the case that failed to converge at the free-end fold-over before the solver
got its line search and die-travel predictor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from forgerl.episode import draw_surface
from forgerl.fe.bone_mesh import BoneGeometry
from forgerl.fe.process import FEProcess, FESettings
from forgerl.material.profiles import fixed_profile
from forgerl.process import BONE

MESH = "36x6"
SEED = 0
SCALE = 1.115
GEOMETRY = BoneGeometry()
TRANSIENT_MM = 1.0
"""Stroke (mm) of the initial elastic–plastic loading, left out of the slope and stress comparisons."""
JUMP_WINDOW_MM = 0.25
"""Stroke window (mm) over which the force rise is measured: about nine FE increments at v0."""


@dataclass(frozen=True)
class Stroke:
    """Per control interval of one episode (arrays of equal length)."""

    displacement_mm: np.ndarray
    force_n: np.ndarray
    base_stress_mpa: np.ndarray
    shaft_stress_mpa: np.ndarray
    stress_mpa: np.ndarray
    area_change: np.ndarray
    """(A − A0) / A0 of the quarter section."""
    elastic_compression: np.ndarray
    """Mean die pressure / bulk modulus: the area loss elastic compression alone accounts for."""
    shaft_touching: np.ndarray
    """True once a node of the flat shaft top is in contact with the die."""


@pytest.fixture(scope="module")
def constant_velocity() -> Stroke:
    process = FEProcess(BONE, FESettings(mesh=MESH, model="plane-strain"))
    solver, mesh = process.solver, process.mesh
    m = process.reset(draw_surface(BONE, SEED, SCALE))
    area0 = solver.volume()
    shaft_top = mesh.nodes[mesh.surface_nodes, 0] <= GEOMETRY.transition_start
    rows = []
    while not m.done:
        m = process.step(BONE.initial_velocity_mm_s)
        touching = solver.state.contact_normal > 0.0
        x = solver.displaced_nodes()[mesh.surface_nodes[touching], 0]
        pressure = solver.die_force() / (x.max() - x.min())  # N per mm depth over the contact length: MPa
        stress = m.info["group_stress_mpa"]
        rows.append((m.displacement_mm, m.force_n, stress["base"], stress["shaft"], m.element_stress_mpa,
                     solver.volume() / area0 - 1.0, pressure / solver.settings.bulk_mpa,
                     bool(np.any(touching & shaft_top))))
    columns = [np.array(c) for c in zip(*rows)]
    columns[-1] = columns[-1].astype(bool)
    return Stroke(*columns)


def _shaft_contact_stroke(run: Stroke) -> float:
    """Die stroke (mm) of the first interval that ends with the flat shaft top touching the die."""
    assert run.shaft_touching.any(), "the dies never reached the shaft"
    return float(run.displacement_mm[np.argmax(run.shaft_touching)])


def _steepest_rise(run: Stroke) -> tuple[float, float]:
    """Midpoint stroke (mm) and size of the largest rise of ln F over JUMP_WINDOW_MM, after the transient."""
    d, log_force = run.displacement_mm, np.log(run.force_n)
    ends = np.searchsorted(d, d + JUMP_WINDOW_MM)
    usable = (d >= TRANSIENT_MM) & (ends < d.size)
    rise = np.where(usable, log_force[np.minimum(ends, d.size - 1)] - log_force, -np.inf)
    i = int(np.argmax(rise))
    return 0.5 * (d[i] + d[ends[i]]), float(rise[i])


def test_episode_reaches_the_full_stroke(constant_velocity: Stroke) -> None:
    assert constant_velocity.displacement_mm[-1] == pytest.approx(BONE.stroke_mm, abs=1e-12)
    assert np.all(np.isfinite(constant_velocity.force_n)) and np.all(constant_velocity.force_n > 0.0)


def test_force_slope_jumps_when_the_dies_reach_the_shaft(constant_velocity: Stroke) -> None:
    jump_mm, rise = _steepest_rise(constant_velocity)
    # The jump is sharp: the force more than doubles within 0.25 mm (observed: × 2.0), where the fold-over
    # steps of the free end add ≈ 10 % each and the friction hill at the end of the stroke ≈ 40 % per 0.25 mm.
    assert rise > np.log(1.5)
    # It is the shaft contact: the first shaft-top node touches the die within that same window.
    assert abs(jump_mm - _shaft_contact_stroke(constant_velocity)) <= JUMP_WINDOW_MM
    # Against the geometry (12 mm, global strain 0.79): earlier by the rise of the shaft top, which the bases
    # upset lengthwise as they flow inwards (observed 0.9 mm, both meshes). The shaft can only thicken before
    # contact, so the tolerance is one-sided: up to 10 % of the stroke to the shaft.
    expected = GEOMETRY.shaft_contact_stroke
    assert expected - 0.1 * expected <= jump_mm <= expected
    assert BONE.global_strain(jump_mm) == pytest.approx(GEOMETRY.shaft_contact_strain, abs=0.1)


def test_plane_strain_area_is_conserved(constant_velocity: Stroke) -> None:
    run = constant_velocity
    # Plastic flow is isochoric: up to 14 mm (global strain 1.0, well past shaft contact) the section keeps its
    # area within 0.5 % (observed ≤ 0.15 %).
    assert np.all(np.abs(run.area_change[run.displacement_mm <= 14.0]) <= 5e-3)
    # Over the whole stroke the only loss is elastic: the friction hill of the thin final section drives the
    # mean die pressure to ≈ 2 GPa and the area down by ≈ 2 %, matched by pressure / K within 0.5 %
    # (observed ≤ 0.16 %).
    assert np.all(np.abs(run.area_change + run.elastic_compression) <= 5e-3)


def test_shaft_stress_is_low_before_contact_and_governs_after(constant_velocity: Stroke) -> None:
    run = constant_velocity
    d, contact = run.displacement_mm, _shaft_contact_stroke(run)
    before = (d >= TRANSIENT_MM) & (d <= contact - 0.5)
    after = d >= contact + 0.5
    # Before contact the shaft carries no die load, only the lengthwise push of the bases (observed ≤ 0.70 of
    # the base stress), so σ is the base group's.
    assert np.all(run.shaft_stress_mpa[before] < 0.8 * run.base_stress_mpa[before])
    np.testing.assert_array_equal(run.stress_mpa[before], run.base_stress_mpa[before])
    # Once pressed, the shaft's stress jumps (observed 29 → 79 MPa over ± 0.5 mm) and stays above the base's.
    shaft_before, shaft_after = np.interp([contact - 0.5, contact + 0.5], d, run.shaft_stress_mpa)
    assert shaft_after > 1.5 * shaft_before
    assert np.all(run.shaft_stress_mpa[after] > run.base_stress_mpa[after])
    np.testing.assert_array_equal(run.stress_mpa[after], run.shaft_stress_mpa[after])


def test_fixed_profile_runs_through_the_free_end_fold_over() -> None:
    process = FEProcess(BONE, FESettings(mesh=MESH, model="plane-strain"))
    profile = fixed_profile(BONE)
    m = process.reset(draw_surface(BONE, SEED, 1.28))
    cutbacks = 0
    while not m.done:
        m = process.step(float(profile.die_velocity_at_displacement(m.displacement_mm)))
        cutbacks += m.info["cutbacks"]
    assert m.displacement_mm == pytest.approx(BONE.stroke_mm, abs=1e-12)
    # The velocity changes every interval; the die-travel predictor keeps the contact through each change, so
    # cut-backs stay rare (observed 0–1 over ≈ 900 increments).
    assert cutbacks <= 10
