"""The FE Process seam: the interval rule and branching an episode from a saved state."""

import dataclasses

import pytest

from forgerl.episode import draw_surface
from forgerl.fe.process import FEProcess, FESettings
from forgerl.process import CYLINDER, BranchableProcess, fe_step_length


def _process() -> FEProcess:
    return FEProcess(CYLINDER, FESettings(mesh="3x4"))


def _measurements(process: FEProcess, velocities: list[float]) -> list[tuple]:
    return [dataclasses.astuple(process.step(v))[:6] for v in velocities]


def test_a_restored_state_replays_the_same_intervals_and_can_branch_again():
    process = _process()
    assert isinstance(process, BranchableProcess)
    process.reset(draw_surface(CYLINDER, 4, 1.115))
    _measurements(process, [0.0052, 0.006, 0.008])
    branch_point = process.get_state()
    fast = _measurements(process, [0.012, 0.015])
    process.set_state(branch_point)
    slow = _measurements(process, [0.006, 0.006])
    process.set_state(branch_point)
    assert _measurements(process, [0.012, 0.015]) == fast
    assert slow[-1][3] < fast[-1][3], "the slower branch must have travelled less"


def test_interval_takes_the_fe_steps_of_eq_19_and_reports_the_end_state():
    process = _process()
    process.reset(draw_surface(CYLINDER, 4, 1.115))
    v = 4 * CYLINDER.initial_velocity_mm_s
    m = process.step(v)
    assert m.info["fe_increments"] == round(1.0 / fe_step_length(v, CYLINDER.initial_velocity_mm_s)) == 4
    assert m.time_s == pytest.approx(1.0)
    assert m.displacement_mm == pytest.approx(v * 1.0)
    assert m.die_velocity_mm_s == v


def test_the_last_interval_lands_on_the_stroke_and_ends_the_episode():
    process = _process()
    process.reset(draw_surface(CYLINDER, 4, 1.115))
    m = process.step(0.05)
    while not m.done:
        m = process.step(0.05)
    assert m.displacement_mm == CYLINDER.stroke_mm
    with pytest.raises(RuntimeError, match="stroke"):
        process.step(0.05)


def test_a_reset_to_the_same_surface_reuses_its_yield_table_and_replays_the_episode():
    process = _process()
    surface = draw_surface(CYLINDER, 4, 1.115)
    process.reset(surface)
    table = process.solver.table_args[4]
    first = _measurements(process, [0.0052, 0.006])
    process.reset(surface)
    assert process.solver.table_args[4] is table
    assert _measurements(process, [0.0052, 0.006]) == first
    process.reset(draw_surface(CYLINDER, 5, 1.115))
    assert process.solver.table_args[4] is not table
