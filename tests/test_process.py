"""The Process seam's own definitions: the reward bands of paper Eq. 20 and the geometry records."""

import math

import pytest

from forgerl.process import (
    BONE,
    BONE_SECTION,
    CYLINDER,
    GEOMETRIES,
    GOAL_STRESS_MPA,
    NEGATIVE_VELOCITY_REWARD,
    Measurement,
    reward,
    terminated,
)

V = 0.01  # a die velocity (mm/s) > 0


@pytest.mark.parametrize(
    "delta_mpa,expected",
    [
        (0.0, 3.0),
        (2.0, 3.0),  # |Δσ| ≤ 2 includes its boundary
        (-2.0, 3.0),
        (2.000001, 1.0),
        (-2.000001, 1.0),
        (5.0, 1.0),  # 2 < |Δσ| ≤ 5 includes its boundary
        (-5.0, 1.0),
        (5.000001, -30.0),  # above the goal: too fast, the −30 zone
        (40.0, -30.0),
        (-5.000001, 0.0),  # below the goal: too slow, no reward
        (-40.0, 0.0),
    ],
)
def test_reward_bands_of_eq_20(delta_mpa, expected):
    assert reward(GOAL_STRESS_MPA + delta_mpa, V) == expected


@pytest.mark.parametrize("stress_mpa", [GOAL_STRESS_MPA, GOAL_STRESS_MPA + 10.0, 0.0])
def test_negative_velocity_costs_1000_whatever_the_stress(stress_mpa):
    assert NEGATIVE_VELOCITY_REWARD == -1000.0
    assert reward(stress_mpa, -1e-9) == -1000.0
    assert reward(stress_mpa, 0.0) == reward(stress_mpa, V)  # standing still is no reversal
    m = Measurement(1.0, 0.0, -1e-9, 0.1, stress_mpa, done=False)
    assert terminated(m) and not terminated(Measurement(1.0, 0.0, 0.0, 0.1, stress_mpa, done=False))


@pytest.mark.parametrize("geometry", GEOMETRIES.values())
def test_each_geometry_record_is_consistent(geometry):
    """Stroke and final strain, initial velocity and 0.0013 1/s, the tallest block at the geometry's height."""
    assert geometry.global_strain(geometry.stroke_mm) == pytest.approx(geometry.final_strain, abs=1e-3)
    assert geometry.initial_velocity_mm_s / geometry.half_height_mm == pytest.approx(0.0013, rel=1e-3)
    heights = [b.half_height_mm for b in geometry.blocks]
    assert heights == sorted(heights, reverse=True) and heights[0] == geometry.half_height_mm
    assert {b.group for b in geometry.blocks} - {None} == set(geometry.stress_groups)
    # ≈ 3× the constant-rate time to the stroke: only a stalled press is cut off.
    assert 2.5 < geometry.max_episode_steps / (geometry.final_strain / 0.0013) < 3.5


def test_the_bone_blocks_hold_the_section_volume():
    depth, quarter = BONE_SECTION.depth, (
        BONE_SECTION.shaft_half_height * BONE_SECTION.shaft_flat_length
        + 0.5 * (BONE_SECTION.shaft_half_height + BONE_SECTION.base_half_height) * BONE_SECTION.transition_length
        + BONE_SECTION.base_half_height * BONE_SECTION.base_length
    )
    volume = sum(b.area_mm2 * b.half_height_mm for b in BONE.blocks)
    assert volume == pytest.approx(2.0 * depth * quarter, rel=1e-3)
    assert sum(b.length_mm for b in BONE.blocks) == pytest.approx(2.0 * BONE_SECTION.half_length)
    assert CYLINDER.blocks[0].area_mm2 == pytest.approx(math.pi * 2.5**2)
