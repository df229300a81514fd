"""The physics and reward constants of a world config as tensors (``UAVWorldEnv.params``).

:func:`world_params` is what the pure step functions of :mod:`uav_torchrl.envs.transition`
take as ``params``; an env and a planner built from the same config get the same tensors.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from uav_torchrl.envs.config import UAVWorldConfig

__all__ = ["world_params"]


def world_params(config: UAVWorldConfig, device: torch.device | str = "cpu") -> TensorDict:
    """The constants of ``config`` (float32 scalars and vectors, ``max_steps`` int64)."""
    c = config
    kw = dict(device=device, dtype=torch.float32)
    half = math.radians(c.sensor_half_angle_deg)
    offsets = torch.linspace(-half, half, c.num_rays, **kw) if c.num_rays > 1 else torch.zeros(1, **kw)
    x_mid, y_mid = sum(c.x_range) / 2, sum(c.y_range) / 2
    x_half, y_half = (c.x_range[1] - c.x_range[0]) / 2, (c.y_range[1] - c.y_range[0]) / 2
    offset = [x_mid, y_mid, 0, 0, 0, 0] + [0] * c.num_rays + [x_mid, y_mid]
    scale = ([x_half, y_half, c.v_max, c.v_max, math.pi, c.phi_max] + [c.sensor_range] * c.num_rays
             + [x_half, y_half])
    t = lambda v: torch.as_tensor(v, **kw)  # noqa: E731
    return TensorDict(
        {
            "g": t(c.g), "v_max": t(c.v_max), "phi_max": t(c.phi_max),
            "lambda_v": t(c.lambda_v), "lambda_phi": t(c.lambda_phi),
            "roll_limit": t(c.roll_limit), "min_turn_speed": t(c.min_turn_speed),
            "min_speed": t(c.min_speed),
            "fixed_speed": t(c.discrete_speed),
            "sensor_range": t(c.sensor_range), "ray_offsets": offsets,
            "front_rays": offsets.abs() <= math.radians(c.front_half_angle_deg) + 1e-6,
            "bounds": t([c.x_range[0], c.x_range[1], c.y_range[0], c.y_range[1]]),
            "reward_weights": t(c.reward_weights), "reward_hit": t(c.reward_hit),
            "reward_crash": t(c.reward_crash), "reward_lost": t(c.reward_lost),
            "target_radius": t(c.target_radius),
            "max_steps": torch.as_tensor(c.max_steps, device=device),
            "obs_offset": t(offset), "obs_scale": t(scale),
        },
        batch_size=[],
        device=device,
    )
