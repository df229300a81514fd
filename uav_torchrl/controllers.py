"""Hand-written controllers for the UAV world: the baseline a learner must beat, and random flight.

:func:`heuristic_policy` needs no training: it steers towards the target and, when the LiDAR
sees something near, slows down and turns to the clearer side. It reads the world's state
(position, heading, ranges, target); :func:`observation_heuristic` wraps it to read only the
normalised observation, as the learners do (the evaluation's row ``heuristic``). All are
vectorised over the env's batch of worlds.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.envs.dynamics import wrap_angle

__all__ = ["heuristic_policy", "random_policy", "observation_heuristic"]


def heuristic_policy(env: UAVWorldEnv, *, goal_gain: float = 1.5, cruise: float = 0.35,
                     caution: float = 0.4, look_deg: float = 25.0) -> Callable:
    """A reactive controller for ``env`` as a callable ``td -> td`` writing ``"action"`` [B, 2].

    Per world (units m, rad): ``err`` = target bearing - heading (wrapped, > 0: target on the
    left). Free flight: a_phi = -goal_gain * err / (pi / 2) clipped to [-1, 1] (a positive roll
    turns clockwise, eq. (1)), a_v = ``cruise`` (speed command (1 - a_v) v_max). Danger
    ``w`` in [0, 1] = 1 - min range / D_s over the rays within ``look_deg`` of the heading; the
    roll command is blended towards a hard turn to the side whose rays see farther
    (``(1 - w) * goal + w * avoid``), and a_v rises by ``caution * w`` (slow down near threats,
    which also tightens the turn radius). Discrete envs get the sign of the roll command + 1.
    """
    p = env.params
    offsets = p["ray_offsets"]  # [R] rad, negative = right of the heading
    sensor_range = p["sensor_range"]
    look = offsets.abs() <= math.radians(look_deg)
    right = (offsets < 0).to(torch.float32)
    left = (offsets > 0).to(torch.float32)
    discrete = env.config.discrete_actions

    def policy(td):
        pos, target = td["position"], td["target"]  # [B, 2] m
        heading = td["heading"].squeeze(-1)  # [B] rad
        ranges = td["ranges"]  # [B, R] m
        rel = target - pos
        err = wrap_angle(torch.atan2(rel[:, 1], rel[:, 0]) - heading)
        goal = torch.clamp(-goal_gain * err / (math.pi / 2), -1.0, 1.0)
        near = torch.where(look, ranges, sensor_range).amin(-1)  # [B] m
        danger = torch.clamp(1.0 - near / sensor_range, 0.0, 1.0)
        clear_right = (ranges * right).sum(-1) / right.sum().clamp(min=1)
        clear_left = (ranges * left).sum(-1) / left.sum().clamp(min=1)
        # turn right (positive roll, clockwise) when the right side is clearer; ties: keep
        # the side the goal asks for
        avoid = torch.where(clear_right > clear_left, 1.0,
                            torch.where(clear_right < clear_left, -1.0, torch.sign(goal)))
        w = danger.sqrt()
        a_phi = torch.clamp((1 - w) * goal + w * avoid, -1.0, 1.0)
        if discrete:
            action = (torch.sign(torch.where(a_phi.abs() < 0.2, 0.0, a_phi)) + 1).to(torch.int64)
        else:
            a_v = torch.clamp(cruise + caution * danger, 0.0, 1.0)
            action = torch.stack((a_v, a_phi), -1)
        td.set("action", action)
        return td

    return policy


def random_policy(env: UAVWorldEnv) -> Callable:
    """Uniform random actions from ``env.action_spec``."""

    def policy(td):
        td.set("action", env.action_spec.rand())
        return td

    return policy


def observation_heuristic(world: UAVWorldConfig) -> Callable[[TensorDictBase], TensorDictBase]:
    """:func:`heuristic_policy` reading only the ``observation`` (eq. (3)).

    Position, heading, ranges and target are decoded from the normalised observation
    (``raw = obs * obs_scale + obs_offset``), so the controller sees what the learners see and
    an attack on the observation reaches it too. Works on any batch shape ``[*B]``.
    """
    env = UAVWorldEnv(dataclasses.replace(world, discrete_actions=False), batch_size=1, seed=0)
    inner = heuristic_policy(env)
    scale, offset = env.params["obs_scale"], env.params["obs_offset"]
    n, r = scale.shape[-1], world.num_rays

    def policy(td: TensorDictBase) -> TensorDictBase:
        obs = td["observation"]
        batch = obs.shape[:-1]
        raw = obs[..., :n].reshape(-1, n) * scale + offset
        flat = TensorDict({"position": raw[:, 0:2], "heading": raw[:, 4:5],
                           "ranges": raw[:, 6:6 + r], "target": raw[:, -2:]}, [raw.shape[0]])
        action = inner(flat)["action"]
        td.set("action", action.reshape(*batch, action.shape[-1]))
        return td

    return policy
