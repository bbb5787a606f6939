"""The shared episode loop: press limit, the four ways an episode ends, the interval the press cannot run, what a
controller may see, and branching."""

from dataclasses import replace

import pytest

from forgerl.controllers import ConstantStrainRate
from forgerl.episode import FAILURE_REWARD, draw_surface, run_episode, transition
from forgerl.errors import InputError
from forgerl.material.homogeneous import HomogeneousProcess
from forgerl.process import (
    BONE,
    CYLINDER,
    NEGATIVE_VELOCITY_REWARD,
    BranchableProcess,
    Measurement,
    PressMeasurement,
    ProcessFailure,
    reward,
)
from forgerl.registry import make_process


class _Constant:
    """Asks for the same Δv (mm/s) every interval."""

    privileged = False

    def __init__(self, change_mm_s):
        self.name = "constant-change"
        self.change_mm_s = change_mm_s

    def reset(self, geometry):
        pass

    def act(self, history):
        return self.change_mm_s


def _surface():
    return draw_surface(CYLINDER, 4, 1.115)


def test_press_limit_clips_every_request():
    t = run_episode(make_process(CYLINDER, "homogeneous"), _Constant(1.0), _surface())
    assert t.status == "done"
    assert t.velocity_changes == [CYLINDER.max_velocity_change_mm_s] * len(t.velocity_changes)


def test_negative_velocity_ends_the_episode_with_the_penalty():
    t = run_episode(make_process(CYLINDER, "homogeneous"), _Constant(-1.0), _surface())
    assert t.status == "negative_velocity" and len(t.rewards) == 2  # 0.0052 → 0.0022 → −0.0008 mm/s
    assert t.rewards[-1] == NEGATIVE_VELOCITY_REWARD
    assert t.measurements[-1].displacement_mm == t.measurements[-2].displacement_mm  # the press did not move


@pytest.mark.parametrize("change", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_velocity_change_is_refused_not_idled_through(change):
    # NaN compares False with everything: unchecked, the die would idle at v = NaN to the step limit.
    with pytest.raises(InputError, match=f"die-velocity change {change!r} mm/s is not a finite number"):
        run_episode(make_process(CYLINDER, "homogeneous"), _Constant(change), _surface())


def test_step_limit_truncates():
    t = run_episode(make_process(CYLINDER, "homogeneous"), ConstantStrainRate(), _surface(), max_steps=10)
    assert t.status == "truncated" and len(t.rewards) == 10 and len(t.measurements) == 11


def test_zero_velocity_is_an_idle_interval_not_an_fe_step():
    process = make_process(CYLINDER, "homogeneous")
    start = process.reset(_surface())
    moving = replace(transition(process, start, 0.0).measurement, die_velocity_mm_s=0.003)
    idle = transition(process, moving, -CYLINDER.max_velocity_change_mm_s)
    assert idle.measurement.die_velocity_mm_s == 0.0 and idle.status is None
    assert idle.measurement.time_s == moving.time_s + 1.0
    assert idle.measurement.displacement_mm == moving.displacement_mm
    assert idle.reward == reward(moving.element_stress_mpa, 0.0)


class _Crashing(HomogeneousProcess):
    def step(self, die_velocity_mm_s):
        raise RuntimeError("a bug, not a solver failure")


def test_only_process_failures_are_part_of_the_contract():
    class _Diverging(HomogeneousProcess):
        def step(self, die_velocity_mm_s):
            raise ProcessFailure("left the model's domain")

    t = run_episode(_Diverging(CYLINDER), ConstantStrainRate(), _surface())
    assert t.status == "fe_failed" and t.reason == "ProcessFailure: left the model's domain"
    assert t.rewards == [FAILURE_REWARD] and len(t.measurements) == 1 and len(t.velocity_changes) == 1
    with pytest.raises(RuntimeError, match="a bug"):
        run_episode(_Crashing(CYLINDER), ConstantStrainRate(), _surface())


def test_the_fe_solver_error_is_a_process_failure():
    from forgerl.fe.solver import FESolverError

    assert issubclass(FESolverError, ProcessFailure)


class _Spy:
    """Records what the episode loop hands it; holds the velocity."""

    def __init__(self, privileged):
        self.name = "spy"
        self.privileged = privileged
        self.seen = []

    def reset(self, geometry):
        self.seen = []

    def act(self, history):
        self.seen.append(history[-1])
        return 0.0


def test_a_controller_that_is_not_privileged_cannot_read_the_stress():
    spy = _Spy(privileged=False)
    t = run_episode(make_process(CYLINDER, "homogeneous"), spy, _surface(), max_steps=60)
    assert all(type(m) is PressMeasurement for m in spy.seen) and len(spy.seen) == 60
    last = spy.seen[-1]
    with pytest.raises(AttributeError):
        last.element_stress_mpa  # noqa: B018 - the access itself is what must fail
    with pytest.raises(AttributeError):
        last.info  # noqa: B018
    # What it does see is the press's view of the same intervals.
    assert [m.force_n for m in spy.seen] == [m.force_n for m in t.measurements[:60]]
    assert t.measurements[59].element_stress_mpa > 0.0


def test_a_privileged_controller_reads_the_stress():
    spy = _Spy(privileged=True)
    t = run_episode(make_process(CYLINDER, "homogeneous"), spy, _surface(), max_steps=60)
    assert all(type(m) is Measurement for m in spy.seen)
    assert [m.element_stress_mpa for m in spy.seen] == [m.element_stress_mpa for m in t.measurements[:60]]


def test_programs_that_set_the_velocity_may_bypass_the_press_limit():
    jump = _Constant(0.02)
    limited = run_episode(make_process(CYLINDER, "homogeneous"), jump, _surface(), max_steps=3)
    free = run_episode(make_process(CYLINDER, "homogeneous"), jump, _surface(), max_steps=3, press_limit=False)
    assert limited.velocity_changes == [CYLINDER.max_velocity_change_mm_s] * 3
    assert free.velocity_changes == [0.02] * 3
    assert free.measurements[1].die_velocity_mm_s == pytest.approx(CYLINDER.initial_velocity_mm_s + 0.02)


@pytest.mark.parametrize("geometry", [CYLINDER, BONE])
def test_the_homogeneous_process_branches(geometry):
    process = make_process(geometry, "homogeneous")
    assert isinstance(process, BranchableProcess)
    process.reset(draw_surface(geometry, 4, 1.115))
    for _ in range(20):
        process.step(geometry.initial_velocity_mm_s * 3)
    branch = process.get_state()
    first = [process.step(geometry.initial_velocity_mm_s * 5) for _ in range(10)]
    process.set_state(branch)
    again = [process.step(geometry.initial_velocity_mm_s * 5) for _ in range(10)]
    assert again == first
    process.set_state(branch)
    slower = process.step(geometry.initial_velocity_mm_s)
    assert slower.displacement_mm < first[0].displacement_mm
