"""Gymnasium interface to one UAV world: :class:`UAVWorldGymEnv`, id ``uav_torchrl/UAVWorld-v0``.

``import uav_torchrl`` registers the id, so::

    import gymnasium as gym
    import uav_torchrl  # noqa: F401  (registers uav_torchrl/UAVWorld-v0)

    env = gym.make("uav_torchrl/UAVWorld-v0", num_threats=5, render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    vec = gym.make_vec("uav_torchrl/UAVWorld-v0", num_envs=4, vectorization_mode="sync")

The episode limit is the world's own ``max_steps`` (reported as ``truncated``, outcome "LOST");
the id is registered with ``max_episode_steps=None`` so Gymnasium adds no second ``TimeLimit``.
For many worlds at once prefer the batched TorchRL env :class:`~uav_torchrl.envs.UAVWorldEnv`
itself: this wrapper steps one world per call (about 0.3 ms of framework overhead per step).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from uav_torchrl import GYM_ENV_ID, register_gym_env
from uav_torchrl.envs.uav_world import UAVWorldEnv
from uav_torchrl.envs.world_step import Outcome

__all__ = ["UAVWorldGymEnv", "GYM_ENV_ID", "register_gym_env"]


class UAVWorldGymEnv(gymnasium.Env):
    """A single UAV world as a ``gymnasium.Env`` with NumPy float32 observations.

    Args:
        render_mode: None or ``"rgb_array"`` (``render()`` returns ``uint8 [600, 450, 3]``).
        **kwargs: passed to ``UAVWorldEnv(batch_size=1, **kwargs)``: ``config=`` (a
            :class:`~uav_torchrl.envs.UAVWorldConfig` or mapping), ``scenario=``,
            ``device=``, ``seed=``, or any config field (``num_threats=5``,
            ``discrete_actions=True``, ``sigma_xdot=10``, ...).

    Spaces:
        observation: ``Box(low, high, (6 + R + 2,), float32)``: the normalised eq. (3) vector
            (``observation`` of the TorchRL env; 38 values for 30 rays), bounds from
            :func:`_observation_bounds`.
        action: ``Box([0, -1], [1, 1], float32)`` = (a_v, a_phi); with
            ``discrete_actions=True``: ``Discrete(3)`` -> a_phi in {-1, 0, 1}.

    ``step`` returns ``(obs, reward: float, terminated, truncated, info)``: terminated on hit or
    crash, truncated when lost (``max_steps`` reached). ``info`` (also from ``reset``) holds the
    raw physical quantities of the world: ``position`` [2] m, ``velocity`` [2] m/s, ``heading``
    rad, ``roll`` rad, ``speed`` m/s, ``ranges`` [R] m, ``target`` [2] m, ``outcome``
    ("RUNNING", "HIT", "CRASH" or "LOST"), ``is_success`` (hit), ``path_length`` m,
    ``flight_time`` s.

    Seeding: ``reset(seed=s)`` reseeds the world's ``torch.Generator`` (``env.set_seed(s)``),
    so the same seed deploys the same world; ``reset()`` draws the next world. The wrapped
    TorchRL env is :attr:`torchrl_env`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if "batch_size" in kwargs:
            raise TypeError("UAVWorldGymEnv wraps exactly one world: do not pass batch_size "
                            "(use gymnasium.make_vec or UAVWorldEnv for many worlds)")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r}: expected None or one of "
                             f"{self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.torchrl_env = UAVWorldEnv(batch_size=1, **kwargs)
        c = self.torchrl_env.config
        self.config = c
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / c.dt))}
        n_obs = c.observation_size
        self.observation_space = spaces.Box(*_observation_bounds(c), dtype=np.float32)
        assert self.observation_space.shape == (n_obs,)
        if c.discrete_actions:
            self.action_space = spaces.Discrete(3)
        else:
            self.action_space = spaces.Box(low=np.array([0.0, -1.0], dtype=np.float32),
                                           high=np.array([1.0, 1.0], dtype=np.float32),
                                           dtype=np.float32)
        self._td = None

    # -- gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Deploy a new world; ``seed`` reseeds the world generator. ``options`` is unused."""
        super().reset(seed=seed)
        if seed is not None:
            self.torchrl_env.set_seed(int(seed))
        with torch.no_grad():
            self._td = self.torchrl_env.reset()
        return self._obs(self._td), self._info(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("UAVWorldGymEnv.step() called before reset()")
        env = self.torchrl_env
        if self.config.discrete_actions:
            a = torch.as_tensor(np.asarray(action).reshape(()).astype(np.int64)).reshape(1)
        else:
            a = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, 2))
        with torch.no_grad():
            td = self._td.set("action", a.to(env.device))
            nxt = env.step(td)["next"]
        self._td = nxt.exclude("reward", "done", "terminated", "truncated")
        reward = float(nxt["reward"].reshape(()))
        terminated = bool(nxt["terminated"].reshape(()))
        truncated = bool(nxt["truncated"].reshape(()))
        return self._obs(nxt), reward, terminated, truncated, self._info(nxt)

    def render(self):
        """``uint8 [H, W, 3]`` frame of the world (render_mode "rgb_array"); None otherwise."""
        if self.render_mode != "rgb_array":
            return None
        if self._td is None:
            raise RuntimeError("UAVWorldGymEnv.render() called before reset()")
        return self.torchrl_env.render(self._td, 0)

    @property
    def state(self):
        """The world's state (TensorDict ``[1]``, see ``UAVWorldEnv``); None before reset."""
        return None if self._td is None else self._td["state"]

    def close(self) -> None:
        self._td = None

    # -- helpers -------------------------------------------------------------------------------
    @staticmethod
    def _obs(td) -> np.ndarray:
        return td["observation"][0].detach().cpu().numpy().astype(np.float32, copy=True)

    @staticmethod
    def _info(td) -> dict[str, Any]:
        row = td[0]

        state = row["state"]  # the kinematics are read from the world state: they are there
        # whether or not the env writes its copies (``output_kinematics``)

        def arr(key, td=row):
            return td[key].detach().cpu().numpy().astype(np.float64)

        def num(key, td=row):
            return float(td[key].reshape(()))

        outcome = Outcome(int(row["outcome"].reshape(())))
        info = {
            "position": arr("position", state),
            "velocity": arr("velocity", state),
            "heading": num("heading", state),
            "roll": num("roll", state),
            "speed": num("speed", state),
            "target": arr("target", state),
            "outcome": outcome.name,
            "is_success": outcome == Outcome.HIT,
            "path_length": num("path_length"),
            "flight_time": num("flight_time"),
        }
        if "ranges" in row.keys():
            info["ranges"] = arr("ranges")
        return info


def _observation_bounds(c) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``[k (6 + R + 2)]`` of the normalised observation for config ``c`` (``k``
    frames of ``observation_history``, each with the same bounds).

    Positions and targets lie in [-1, 1] inside the world; a crashing UAV ends at most one
    control period outside it, hence +-2. Velocities are ``(v + eta) / v_max``: +-4 leaves room
    for disturbances up to 3 v_max (13 sigma of the paper's sigma = 10 m/s). Heading / pi and
    roll / phi_max lie in [-1, 1], ranges / D_s in [0, 1].
    """
    roll = c.roll_limit / c.phi_max
    eps = 1e-5  # float32 rounding of heading / pi and roll / phi_max
    low = [-2.0, -2.0, -4.0, -4.0, -1.0 - eps, -roll - eps] + [0.0] * c.num_rays + [-2.0, -2.0]
    high = [2.0, 2.0, 4.0, 4.0, 1.0 + eps, roll + eps] + [1.0] * c.num_rays + [2.0, 2.0]
    if c.observation_encoding == "relative":  # cos/sin in [-1, 1], distance / diagonal in [0, 1]
        low += [-1.0 - eps] * 4 + [0.0]
        high += [1.0 + eps] * 4 + [1.0 + eps]
    k = c.observation_history
    return np.array(low * k, dtype=np.float32), np.array(high * k, dtype=np.float32)


register_gym_env()
