"""The analytic stand-in Process: volume conservation, the interval rule and the stroke."""

import math

import numpy as np
import pytest

from forgerl.episode import draw_surface
from forgerl.fe.homogeneous import HomogeneousProcess, nominal_contact_area_mm2
from forgerl.fe.surface import base_surface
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
    assert area == pytest.approx(nominal_contact_area_mm2(CYLINDER, m.displacement_mm))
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
    h = BONE.half_height_mm - 12.1
    bases, shaft = 2 * 25.0 * 40.0, (151.0 - 50.0) * 40.0  # documented equivalent footprints (mm²)
    assert nominal_contact_area_mm2(BONE, 11.9) == pytest.approx(bases * 22.0 / (h + 0.2))
    assert nominal_contact_area_mm2(BONE, 12.1) == pytest.approx((bases * 22.0 + shaft * 10.0) / h)
    assert np.isfinite([g["base"] for _, g in groups]).all()
