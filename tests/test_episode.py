"""The shared episode loop: press limit, the four ways an episode ends, and the interval the press cannot run."""

from dataclasses import replace

import pytest

from forgerl.controllers import ConstantStrainRate
from forgerl.episode import FE_FAILURE_REWARD, draw_surface, make_process, run_episode, transition
from forgerl.errors import InputError
from forgerl.fe.homogeneous import HomogeneousProcess
from forgerl.process import CYLINDER, NEGATIVE_VELOCITY_REWARD, reward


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


def test_only_solver_failures_are_part_of_the_contract():
    from forgerl.fe.solver import FESolverError

    class _Diverging(HomogeneousProcess):
        def step(self, die_velocity_mm_s):
            raise FESolverError("no convergence", 0.0, 0.0, 0.5, [1.0])

    t = run_episode(_Diverging(CYLINDER), ConstantStrainRate(), _surface())
    assert t.status == "fe_failed" and t.reason.startswith("FESolverError: no convergence")
    assert t.rewards == [FE_FAILURE_REWARD] and len(t.measurements) == 1 and len(t.velocity_changes) == 1
    with pytest.raises(RuntimeError, match="a bug"):
        run_episode(_Crashing(CYLINDER), ConstantStrainRate(), _surface())


def test_backend_names_and_mesh():
    assert make_process(CYLINDER, "fe", "6x10").mesh.n_elements == 60
    with pytest.raises(InputError, match="unknown backend 'abaqus'; allowed: fe, homogeneous"):
        make_process(CYLINDER, "abaqus")
    with pytest.raises(InputError, match="applies to the fe backend only"):
        make_process(CYLINDER, "homogeneous", "6x10")
