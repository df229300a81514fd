"""The env's shape: its ``batch_size`` argument and the TorchRL specs its config gives.

:func:`world_specs` builds the observation (with the world state under ``"state"``), action,
reward and done specs of :class:`~uav_torchrl.envs.UAVWorldEnv` from its config, batch size,
device and threat count.
"""

from __future__ import annotations

import math

import torch
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from uav_torchrl.envs.config import UAVWorldConfig
from uav_torchrl.envs.world_step import Outcome

__all__ = ["parse_batch_size", "world_specs"]


def parse_batch_size(batch_size) -> int:
    """The number of worlds ``B`` of a ``batch_size`` argument (``B`` or ``[B]``)."""
    if isinstance(batch_size, int):
        dims = [batch_size]
    else:
        dims = list(batch_size)
    if len(dims) != 1 or not isinstance(dims[0], int) or dims[0] < 1:
        raise ValueError(f"UAVWorldEnv batch_size={batch_size!r}: expected one integer B >= 1")
    return dims[0]


def world_specs(config: UAVWorldConfig, batch_size: torch.Size, device: torch.device,
                num_threats: int) -> tuple[Composite, Bounded | Categorical, Unbounded, Composite]:
    """``(observation_spec, action_spec, reward_spec, done_spec)`` of ``batch_size`` worlds."""
    c, b, dev = config, batch_size, device
    n_obs = c.observation_size
    m = num_threats
    f32 = torch.float32
    u = lambda *shape, dtype=f32: Unbounded(shape=(*b, *shape), dtype=dtype, device=dev)  # noqa: E731
    state = Composite(
        position=u(2), heading=u(), roll=u(), speed=u(), velocity=u(2), target=u(2),
        threat_centres=u(m, 2), threat_velocities=u(m, 2), threat_radii=u(m),
        dist_target=u(), steps=u(dtype=torch.int64), path_length=u(),
        outcome=Categorical(len(Outcome), shape=b, dtype=torch.int64, device=dev),
        shape=b, device=dev,
    )
    if c.observation_history > 1:  # the stacked frames (transition.outputs)
        state["history"] = u(c.observation_size)
    obs = dict(
        observation=u(n_obs),
        outcome=Categorical(len(Outcome), shape=(*b, 1), dtype=torch.int64, device=dev),
        path_length=u(1),
        flight_time=u(1),
        state=state,
    )
    if c.output_kinematics:
        obs.update(
            position=u(2),
            velocity=u(2),
            heading=Bounded(-math.pi, math.pi, shape=(*b, 1), dtype=f32, device=dev),
            roll=Bounded(-c.roll_limit, c.roll_limit, shape=(*b, 1), dtype=f32, device=dev),
            speed=Bounded(0.0, c.v_max, shape=(*b, 1), dtype=f32, device=dev),
            ranges=Bounded(0.0, c.sensor_range, shape=(*b, c.num_rays), dtype=f32,
                           device=dev),
            target=u(2),
        )
    if c.output_threats:
        obs.update(threat_centres=u(m, 2), threat_velocities=u(m, 2), threat_radii=u(m))
    if c.output_front_distance:
        obs["front_distance"] = Bounded(0.0, c.sensor_range, shape=(*b, 1), dtype=f32, device=dev)
    if c.output_reward_terms:
        obs["reward_terms"] = u(4)
    observation_spec = Composite(obs, shape=b, device=dev)
    if c.discrete_actions:
        action_spec = Categorical(3, shape=b, dtype=torch.int64, device=dev)
    else:
        action_spec = Bounded(
            low=torch.tensor([0.0, -1.0], device=dev).expand(*b, 2),
            high=torch.tensor([1.0, 1.0], device=dev).expand(*b, 2),
            shape=(*b, 2), dtype=f32, device=dev,
        )
    reward_spec = Unbounded(shape=(*b, 1), dtype=f32, device=dev)
    done_spec = Composite(
        done=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev),
        terminated=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev),
        truncated=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev),
        shape=b,
        device=dev,
    )
    return observation_spec, action_spec, reward_spec, done_spec
