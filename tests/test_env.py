"""The gymnasium env: checkers, seeding, the shared reward and termination, the FE-failure contract."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import forgerl.rl  # noqa: F401  (registers the ids)
from forgerl.episode import FAILURE_REWARD
from forgerl.errors import InputError
from forgerl.fe.process import FEProcess
from forgerl.fe.solver import FESolverError
from forgerl.material.homogeneous import HomogeneousProcess
from forgerl.process import CYLINDER, NEGATIVE_VELOCITY_REWARD, Measurement, reward, terminated
from forgerl.rl.env import CompressionEnv

IDS = ["forgerl/CylinderCompression-v0", "forgerl/BoneCompression-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass(env_id):
    env = gym.make(env_id, backend="homogeneous")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # neither checker may even warn
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)


@pytest.mark.slow
def test_checkers_pass_on_the_fe_with_a_tiny_mesh():
    env = gym.make(IDS[0], backend="fe", backend_kwargs={"mesh": "6x10"})
    assert isinstance(env.unwrapped.process, FEProcess) and env.unwrapped.process.mesh.n_elements == 60
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize("env_id,steps", [(IDS[0], 2000), (IDS[1], 4000)])
def test_registration_carries_backend_and_step_limit(env_id, steps):
    env = gym.make(env_id, backend="homogeneous")
    assert env.spec.max_episode_steps == steps
    assert isinstance(env.unwrapped.process, HomogeneousProcess)


def test_the_env_builds_its_backend_by_name_and_arguments():
    env = gym.make(IDS[0], backend="homogeneous", backend_kwargs={"stress_factor": 1.1})
    assert env.unwrapped.process.stress_factor == 1.1
    with pytest.raises(InputError, match="unknown argument 'mesh' for backend homogeneous; allowed: stress_factor"):
        gym.make(IDS[0], backend="homogeneous", backend_kwargs={"mesh": "6x10"})


def _rollout(seed):
    env = gym.make(IDS[0], backend="homogeneous")
    obs, info = env.reset(seed=seed)
    actions = np.random.default_rng(0).uniform(-0.2, 1.0, size=(60, 1)).astype(np.float32)
    record = [(obs.copy(), info["surface_seed"], info["global_scale"])]
    for action in actions:
        obs, r, terminated, truncated, info = env.step(action)
        record.append((obs.copy(), r, info["sigma_mpa"]))
        if terminated or truncated:
            break
    return record


def test_seeded_reset_is_deterministic_and_seeds_differ():
    first, again, other = _rollout(11), _rollout(11), _rollout(12)
    assert all(np.array_equal(a[0], b[0]) and a[1:] == b[1:] for a, b in zip(first, again))
    assert first[0][1] != other[0][1]


def test_options_fix_scale_and_info_carries_raw_values():
    env = CompressionEnv("cylinder", backend="homogeneous")
    obs, info = env.reset(seed=3, options={"global_scale": 1.2})
    assert info["global_scale"] == 1.2
    obs, r, terminated, truncated, info = env.step(np.array([0.5], np.float32))
    assert obs.dtype == np.float32
    assert info["die_velocity_mm_s"] == pytest.approx(0.0052 + 0.5 * 3e-3)
    assert obs[0] == pytest.approx(info["force_n"] / CYLINDER.force_scale_n, rel=1e-6)
    assert obs[2] == pytest.approx(info["displacement_mm"] / CYLINDER.stroke_mm, rel=1e-6)
    assert r == reward(info["sigma_mpa"], info["die_velocity_mm_s"])
    assert {"time_s", "sigma_mpa", "fe_failed", "process"} <= set(info)


@pytest.mark.parametrize("env_id", IDS)
def test_reward_and_termination_are_the_process_definitions(env_id):
    """Over a whole episode of random actions, the env's reward and termination are forgerl.process's."""
    env = gym.make(env_id, backend="homogeneous")
    obs, info = env.reset(seed=5)
    rng = np.random.default_rng(1)
    rewards = set()
    for _ in range(env.spec.max_episode_steps):
        obs, r, done, truncated, info = env.step(rng.uniform(-0.3, 1.0, size=1).astype(np.float32))
        m = Measurement(
            info["time_s"],
            info["force_n"],
            info["die_velocity_mm_s"],
            info["displacement_mm"],
            info["sigma_mpa"],
            info["displacement_mm"] >= env.unwrapped.geometry.stroke_mm,
        )
        assert r == reward(m.element_stress_mpa, m.die_velocity_mm_s)
        assert done == terminated(m)
        rewards.add(r)
        if done or truncated:
            break
    assert done and not truncated and obs[2] == pytest.approx(1.0)
    assert {3.0, -30.0} <= rewards  # random actions visit both the band and the overshoot zone


def test_negative_velocity_ends_with_penalty():
    env = CompressionEnv("cylinder", backend="homogeneous")
    env.reset(seed=0)
    env.step(np.array([-1.0], np.float32))  # 0.0052 - 0.003 > 0
    obs, r, terminated, truncated, info = env.step(np.array([-1.0], np.float32))
    assert info["die_velocity_mm_s"] < 0.0
    assert r == NEGATIVE_VELOCITY_REWARD and terminated and not truncated


def test_a_non_finite_action_is_refused():
    env = CompressionEnv("cylinder", backend="homogeneous")
    env.reset(seed=0)
    with pytest.raises(InputError, match="nan mm/s is not a finite number"):
        env.step(np.array([np.nan], np.float32))


class _FailingProcess(HomogeneousProcess):
    def step(self, die_velocity_mm_s):
        raise FESolverError("no convergence", 1.0, 0.01, 0.5, [1.0])


def test_failed_fe_solve_ends_episode_with_penalty():
    env = CompressionEnv("cylinder", process=_FailingProcess(CYLINDER))
    env.reset(seed=0)
    obs, r, terminated, truncated, info = env.step(np.array([0.0], np.float32))
    assert info["fe_failed"] is True and "FESolverError" in info["fe_error"]
    assert r == FAILURE_REWARD and terminated
    assert env.observation_space.contains(obs)


def test_unknown_reset_option_is_refused():
    env = CompressionEnv("cylinder", backend="homogeneous")
    with pytest.raises(InputError, match="unknown reset options \\['scale'\\]"):
        env.reset(seed=0, options={"scale": 1.2})


def test_fe_episodes_do_not_depend_on_the_episodes_before_them():
    """One FE press serves every episode: a seed replays bit for bit after other episodes ran."""
    env = gym.make("forgerl/CylinderCompression-v0", backend="fe", backend_kwargs={"mesh": "3x4"})

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        record = [obs]
        for action in (1.0, 1.0, -0.5, 0.3):
            record.append(env.step(np.array([action], np.float32))[0])
        return np.array(record)

    first = episode(3)
    episode(8)
    assert np.array_equal(episode(3), first)
