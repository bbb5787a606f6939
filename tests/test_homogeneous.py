"""The analytic stand-in Process: volume conservation, the interval rule and the stroke."""

import math

import numpy as np
import pytest

from forgerl.episode import draw_surface
from forgerl.fe.bone_mesh import BoneGeometry, bone_mesh
from forgerl.material.homogeneous import HomogeneousProcess
from forgerl.material.surface import base_surface
from forgerl.process import BONE, CYLINDER, INITIAL_STRAIN_RATE


def _constant_rate_episode(geometry, surface):
    process = HomogeneousProcess(geometry)
    m = process.reset(surface)
    steps = [m]
    while not m.done:
        h = geometry.half_height_mm - m.displacement_mm
        m = process.step(INITIAL_STRAIN_RATE * (h - 0.5 * m.die_velocity_mm_s))
        steps.append(m)
    return steps


@pytest.mark.parametrize("geometry", [CYLINDER, BONE])
def test_constant_rate_reaches_stroke_at_analytic_time(geometry):
    steps = _constant_rate_episode(geometry, base_surface(1.6, 1.115))
    assert steps[-1].displacement_mm == pytest.approx(geometry.stroke_mm, abs=1e-12)
    assert steps[-1].time_s == pytest.approx(geometry.final_strain / INITIAL_STRAIN_RATE, rel=2e-3)


def test_cylinder_stress_and_force_follow_surface_and_volume_conservation():
    surface = draw_surface(CYLINDER, 5, 1.2)
    process = HomogeneousProcess(CYLINDER)
    process.reset(surface)
    m = process.step(CYLINDER.initial_velocity_mm_s)  # one substep: v = v0
    h = CYLINDER.half_height_mm - m.displacement_mm
    expected = float(surface.flow_stress(math.log(CYLINDER.half_height_mm / h), m.die_velocity_mm_s / h))
    assert m.element_stress_mpa == pytest.approx(expected, rel=1e-12)
    area = math.pi * 2.5**2 * CYLINDER.half_height_mm / h
    assert area == pytest.approx(CYLINDER.nominal_area_mm2(m.displacement_mm), rel=1e-12)
    assert m.force_n == pytest.approx(expected * area, rel=1e-12)
    assert m.info["fe_increments"] == 1 and m.info["newton_iterations"] == 0


def test_substeps_follow_fe_step_rule_and_average():
    process = HomogeneousProcess(CYLINDER)
    process.reset(draw_surface(CYLINDER, 1, 1.0))
    m = process.step(3.0 * CYLINDER.initial_velocity_mm_s)
    assert m.info["fe_increments"] == 3
    assert m.time_s == pytest.approx(1.0)
    m = process.step(0.5 * CYLINDER.initial_velocity_mm_s)
    assert m.info["fe_increments"] == 1


def test_interval_is_cut_at_the_stroke():
    process = HomogeneousProcess(CYLINDER)
    process.reset(draw_surface(CYLINDER, 1, 1.0))
    m = process.step(0.05)
    while not m.done:
        before = m
        m = process.step(0.05)
    assert m.displacement_mm == pytest.approx(CYLINDER.stroke_mm, abs=1e-12)
    assert 0.0 < m.time_s - before.time_s < 1.0


def test_bone_shaft_joins_at_its_height():
    process = HomogeneousProcess(BONE)
    m = process.reset(base_surface(1.6, 1.115))
    groups = []
    while not m.done:
        m = process.step(0.05)
        groups.append((m.displacement_mm, m.info["group_stress_mpa"]))
    before = [g["shaft"] for d, g in groups if d < 12.0]
    after = [g["shaft"] for d, g in groups if d > 12.1]
    assert max(before) == 0.0 and min(after) > 0.0
    assert np.isfinite([g["base"] for _, g in groups]).all()


@pytest.mark.parametrize("displacement_mm", [0.0, 3.0, 6.0, 9.0, 11.9, 12.1, 15.0, BONE.stroke_mm])
def test_bone_area_is_the_fe_parts_section(displacement_mm):
    """A(d) = (volume of the part the die has reached) / h, with the FE mesh's section: the bases, the
    cosine transitions (the share of them under the die) and the shaft, at the FE's depth."""
    section = BoneGeometry()
    x = np.linspace(0.0, section.half_length, 200_001)
    top = section.height(x)
    h = BONE.half_height_mm - displacement_mm
    reached = top >= h - 1e-12
    quarter_volume = np.trapezoid(np.where(reached, top, 0.0), x)  # mm² of the quarter section
    expected = 2.0 * section.depth * quarter_volume / h
    # Exact but for the transition slice the die is crossing (it counts whole once its midpoint is reached).
    assert BONE.nominal_area_mm2(displacement_mm) == pytest.approx(expected, rel=4e-3)


def test_bone_area_at_the_stroke_holds_the_whole_fe_section():
    mesh = bone_mesh(36, 6)
    xz = mesh.nodes[mesh.elements]  # (elements, 4, 2)
    x, z = xz[..., 0], xz[..., 1]
    # Shoelace area of each quad; the mesh's total is the quarter section (mm²).
    quarter = 0.5 * np.abs((x * np.roll(z, -1, axis=1) - np.roll(x, -1, axis=1) * z).sum(axis=1)).sum()
    h = BONE.half_height_mm - BONE.stroke_mm
    assert BONE.nominal_area_mm2(BONE.stroke_mm) * h == pytest.approx(2.0 * 40.0 * quarter, rel=2e-3)


def test_stress_factor_scales_stress_and_force():
    surface = draw_surface(CYLINDER, 5, 1.2)
    plain, biased = HomogeneousProcess(CYLINDER), HomogeneousProcess(CYLINDER, stress_factor=1.1)
    plain.reset(surface)
    biased.reset(surface)
    for _ in range(50):
        a, b = plain.step(0.008), biased.step(0.008)
    assert b.element_stress_mpa == pytest.approx(1.1 * a.element_stress_mpa, rel=1e-12)
    assert b.force_n == pytest.approx(1.1 * a.force_n, rel=1e-12)
