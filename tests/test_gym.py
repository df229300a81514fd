"""Gymnasium wrapper: API compliance, seeding, kwargs, vector envs, info, rendering."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uav_torchrl
from uav_torchrl import GYM_ENV_ID
from uav_torchrl.envs.gym import UAVWorldGymEnv

_INFO_KEYS = {"position", "velocity", "heading", "roll", "speed", "ranges", "target", "outcome",
              "is_success", "path_length", "flight_time"}


def test_registered_on_import_and_idempotent() -> None:
    assert GYM_ENV_ID == "uav_torchrl/UAVWorld-v0"
    assert GYM_ENV_ID in gym.registry
    spec = gym.spec(GYM_ENV_ID)
    assert spec.max_episode_steps is None  # the world truncates itself: no TimeLimit
    uav_torchrl.register_gym_env()  # a second registration is a no-op (no warning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        uav_torchrl.register_gym_env()


@pytest.mark.parametrize("kwargs", [{}, {"discrete_actions": True},
                                    {"render_mode": "rgb_array", "num_threats": 3},
                                    {"observation_history": 3}])
def test_check_env_passes_without_warnings(kwargs) -> None:
    env = gym.make(GYM_ENV_ID, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not [str(w.message) for w in caught if "gymnasium" in (w.filename or "")
                or "WARN" in str(w.message)]
    env.close()


def test_spaces_and_step_types() -> None:
    env = gym.make(GYM_ENV_ID)
    assert env.action_space == gym.spaces.Box(np.array([0, -1], np.float32),
                                              np.array([1, 1], np.float32), dtype=np.float32)
    assert env.observation_space.shape == (38,)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (38,) and env.observation_space.contains(obs)
    assert set(info) == _INFO_KEYS and info["outcome"] == "RUNNING"
    obs, reward, terminated, truncated, info = env.step(np.array([0.2, 0.1], np.float32))
    assert isinstance(reward, float) and isinstance(terminated, bool)
    assert isinstance(truncated, bool)
    assert info["ranges"].shape == (30,) and info["position"].shape == (2,)
    assert info["flight_time"] == pytest.approx(0.1)
    assert info["path_length"] > 0
    # observation = normalised raw quantities
    np.testing.assert_allclose(obs[6:36] * 40.0, info["ranges"], rtol=1e-5)
    assert gym.make(GYM_ENV_ID, discrete_actions=True).action_space == gym.spaces.Discrete(3)


def test_info_without_the_env_kinematic_copies() -> None:
    """``output_kinematics=False`` drops the env's copies; the info reads the world state."""
    on, off = gym.make(GYM_ENV_ID), gym.make(GYM_ENV_ID, output_kinematics=False)
    _, i_on = on.reset(seed=3)
    _, i_off = off.reset(seed=3)
    for _ in range(5):
        _, _, _, _, i_on = on.step(np.array([0.6, 0.4], np.float32))
        _, _, _, _, i_off = off.step(np.array([0.6, 0.4], np.float32))
    assert set(i_off) == _INFO_KEYS - {"ranges"}
    for key in i_off:
        np.testing.assert_array_equal(i_off[key], i_on[key], err_msg=key)


def test_seeding_reproduces_worlds() -> None:
    a, b = gym.make(GYM_ENV_ID), gym.make(GYM_ENV_ID)
    oa, ia = a.reset(seed=123)
    ob, ib = b.reset(seed=123)
    np.testing.assert_array_equal(oa, ob)
    oc, _ = a.reset()  # next world differs
    assert not np.array_equal(oa, oc)
    od, _ = a.reset(seed=123)
    np.testing.assert_array_equal(oa, od)
    assert not np.array_equal(oa, b.reset(seed=124)[0])


def test_kwargs_reach_config_and_batch_size_refused() -> None:
    env = gym.make(GYM_ENV_ID, num_threats=5, sensor_range=30.0, max_steps=7)
    inner = env.unwrapped
    assert isinstance(inner, UAVWorldGymEnv)
    assert inner.config.num_threats == 5 and inner.torchrl_env.num_threats == 5
    _, info = env.reset(seed=0)
    assert inner.state["threat_radii"].shape == (1, 5)
    # the world's own max_steps truncates (outcome LOST), exactly once
    for t in range(7):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    if not terminated:
        assert truncated and info["outcome"] == "LOST" and t == 6
    with pytest.raises(TypeError):
        UAVWorldGymEnv(batch_size=4)
    with pytest.raises(ValueError):
        UAVWorldGymEnv(render_mode="human")


def test_hit_and_crash_terminate() -> None:
    scenario = {"threat_centers": [[0.0, 40.0]], "threat_radii": [10.0], "start": [0.0, 0.0],
                "target": [0.0, -60.0], "start_heading": 1.5707963}
    env = UAVWorldGymEnv(scenario=scenario)
    env.reset(seed=0)
    for _ in range(30):
        _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and not truncated and info["outcome"] == "CRASH"
    assert reward < -5 and not info["is_success"]
    scenario["start_heading"] = -1.5707963
    env = UAVWorldGymEnv(scenario=scenario)
    env.reset(seed=0)
    for _ in range(30):
        _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and info["outcome"] == "HIT" and info["is_success"] and reward > 5


def test_sync_vector_envs() -> None:
    vec = gym.vector.SyncVectorEnv([lambda: gym.make(GYM_ENV_ID, num_threats=4)] * 3)
    obs, info = vec.reset(seed=5)
    assert obs.shape == (3, 38) and obs.dtype == np.float32
    assert not np.array_equal(obs[0], obs[1])  # seeds 5, 6, 7
    for _ in range(5):
        obs, reward, terminated, truncated, info = vec.step(vec.action_space.sample())
    assert reward.shape == (3,) and info["position"].shape == (3, 2)
    vec.close()

    vec = gym.make_vec(GYM_ENV_ID, num_envs=2, vectorization_mode="sync", num_threats=2)
    obs, info = vec.reset(seed=0)
    assert obs.shape == (2, 38)
    assert vec.unwrapped.envs[0].unwrapped.config.num_threats == 2
    obs, *_ = vec.step(vec.action_space.sample())
    assert obs.shape == (2, 38)
    vec.close()


def test_render_rgb_array() -> None:
    env = gym.make(GYM_ENV_ID, render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (600, 450, 3) and frame.dtype == np.uint8
    assert gym.make(GYM_ENV_ID).unwrapped.render() is None
