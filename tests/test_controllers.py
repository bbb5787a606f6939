"""Baseline controllers on the homogeneous process, and the PID tuning procedure."""

from dataclasses import replace

import numpy as np
import pytest

from forgerl.controllers import (
    PID,
    PID_GAINS,
    PRIVILEGED_PID_GAINS,
    PIDGains,
    tune_pid,
)
from forgerl.episode import draw_surface, run_episode
from forgerl.errors import InputError
from forgerl.material.surface import base_surface
from forgerl.process import BONE, CYLINDER, GOAL_STRESS_MPA, INITIAL_STRAIN_RATE
from forgerl.registry import CONTROLLERS, make_controller, make_process
from forgerl.rl.metrics import episode_metrics, plastic_mask


def _run(geometry, name, scale=1.115, seed=3, **kwargs):
    process = make_process(geometry, "homogeneous")
    return run_episode(process, make_controller(name, kwargs), draw_surface(geometry, seed, scale))


def test_names_and_privilege_flags():
    assert CONTROLLERS.names() == (
        "constant-rate", "constant-velocity", "fixed", "pid", "privileged-pid", "mpc", "privileged-mpc", "ddpg"
    )
    for name in CONTROLLERS.names():
        c = make_controller(name)
        assert c.name == name
        assert c.privileged == name.startswith("privileged-")
    with pytest.raises(InputError, match="unknown controller 'ppo'; allowed: constant-rate, constant-velocity"):
        make_controller("ppo")


def test_arguments_reach_the_controllers():
    assert make_controller("pid", {"kp": 0.5, "ki": 2}).gains == PIDGains(0.5, 2.0, 0.0)
    assert make_controller("privileged-pid").gains == PRIVILEGED_PID_GAINS
    assert make_controller("pid", {"goal_mpa": 55.0}).goal_mpa == 55.0
    # A faster constant rate ends sooner: 0.8 strain at 0.0026 1/s in half the time.
    fast = episode_metrics(_run(CYLINDER, "constant-rate", rate_per_s=0.0026))["processing_time_s"]
    assert fast == pytest.approx(0.8 / 0.0026, abs=1.5)
    v = _run(CYLINDER, "constant-velocity", velocity_mm_s=0.01).arrays()["v"]
    # Ramped up at the press limit (0.003 mm/s per interval), then held.
    assert v[:2] == pytest.approx([0.0082, 0.01]) and v[1:] == pytest.approx(np.full(v.size - 1, 0.01), abs=1e-15)


@pytest.mark.parametrize(
    "name,kwargs,fragments",
    [
        ("pid", {"kq": 1.0}, ["'kq'", "allowed: kp, ki, kd, goal_mpa"]),
        ("pid", {"kp": "fast"}, ["kp='fast'", "float"]),
        ("pid", {"kp": True}, ["kp=True"]),
        ("pid", {"kp": -1.0}, ["≥ 0"]),
        ("constant-rate", {"rate_per_s": 0.0}, ["rate_per_s 0.0", "> 0"]),
        ("constant-velocity", {"velocity_mm_s": -0.01}, ["-0.01", "mm/s"]),
        ("fixed", {"speed": 2.0}, ["'speed'", "allowed: none"]),
    ],
)
def test_bad_controller_arguments_name_what_is_allowed(name, kwargs, fragments):
    with pytest.raises(InputError) as error:
        make_controller(name, kwargs)
    for fragment in fragments:
        assert fragment in str(error.value)


def test_privileged_flag_reaches_the_trajectory():
    assert _run(CYLINDER, "privileged-pid").privileged is True
    assert _run(CYLINDER, "pid").privileged is False


def test_constant_rate_holds_0_0013():
    t = _run(CYLINDER, "constant-rate")
    a = t.arrays()
    mid_height = CYLINDER.half_height_mm - a["d"] + 0.5 * a["v"] * a["dt"]
    assert (a["v"][:-1] / mid_height[:-1]) == pytest.approx(INITIAL_STRAIN_RATE, rel=1e-12)
    assert episode_metrics(t)["processing_time_s"] == pytest.approx(615.4, abs=1.5)  # SPEC: 615 s


@pytest.mark.parametrize("geometry,seconds", [(CYLINDER, 234.8), (BONE, 518.3)])
def test_fixed_profile_time_is_the_same_for_every_scale(geometry, seconds):
    """Open loop: ≈ 235 s (cylinder) and 518 s to the bone's stroke (520 s to strain 1.6) for any λ."""
    times = [episode_metrics(_run(geometry, "fixed", scale))["processing_time_s"] for scale in (0.95, 1.28)]
    assert times[0] == times[1] == pytest.approx(seconds, abs=1.0)


@pytest.mark.parametrize("name", ["pid", "privileged-pid"])
def test_pids_hold_61_mpa_on_the_cylinder(name):
    for scale in (0.95, 1.115, 1.28):
        t = _run(CYLINDER, name, scale)
        m = episode_metrics(t)
        assert m["status"] == "done"
        assert m["share_within_5_mpa"] == 1.0
        assert m["max_stress_mpa"] < GOAL_STRESS_MPA + 5.0  # the +1 band, never the −30 zone
        # Once in the band (the press limit on |Δv| makes a soft surface take a while), it stays there.
        sigma = t.arrays()["sigma"][plastic_mask(t)]
        settled = sigma[np.argmax(np.abs(sigma - GOAL_STRESS_MPA) <= 2.0) :]
        assert np.abs(settled - GOAL_STRESS_MPA).max() <= 2.5
    # Faster on softer surfaces: the PID adapts where the fixed profile cannot.
    times = [episode_metrics(_run(CYLINDER, name, s))["processing_time_s"] for s in (0.95, 1.28)]
    assert times[0] < 200.0 < 290.0 < times[1]


def test_pid_estimate_reads_force_not_stress():
    """σ̂ = F/A(d): the press PID must not react to the element stress it cannot measure."""
    process = make_process(CYLINDER, "homogeneous")
    m0 = process.reset(base_surface(0.8, 1.115))
    m1 = process.step(0.006)
    fooled = replace(m1, element_stress_mpa=1000.0)
    a, b = PID(PID_GAINS), PID(PID_GAINS)
    a.reset(CYLINDER)
    b.reset(CYLINDER)
    assert a.act([m0, m1]) == b.act([m0, fooled])
    p = PID(PRIVILEGED_PID_GAINS, "element")
    p.reset(CYLINDER)
    assert p.act([m0, fooled]) < 0.0


@pytest.mark.parametrize("stress,gains", [("estimate", PID_GAINS), ("element", PRIVILEGED_PID_GAINS)])
def test_tuning_procedure_picks_the_stored_gains(stress, gains):
    """A neighbourhood of the stored gains: the documented procedure ranks them first."""
    grid = {"kp": (0.5, 1.0, 2.0), "ki": (0.3, 0.5, 1.0), "kd": (0.0,)}
    assert tune_pid(CYLINDER, stress, grid)[0][0] == gains


def test_bad_pid_settings_are_refused():
    with pytest.raises(InputError, match="must be ≥ 0"):
        PIDGains(kp=-1.0, ki=0.1)
    with pytest.raises(InputError, match="unknown PID stress signal 'force'"):
        PID(PID_GAINS, "force")
