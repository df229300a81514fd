"""Deployment of UAV, target and threats at reset: random worlds or a fixed scenario.

All sampling is batched over worlds and draws from the caller's ``torch.Generator``; rejection
sampling uses a fixed number of candidates per world (no data-dependent loop, no host sync).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from tensordict import TensorDict

from uav_torchrl.envs.config import Scenario, UAVWorldConfig
from uav_torchrl.envs.dynamics import wrap_angle

__all__ = ["deploy_random", "deploy_scenario", "deploy_from_seeds", "stack_scenarios", "STATE_KEYS"]

#: Keys of the per-world state TensorDict (all shapes after the batch dim ``[B]``).
STATE_KEYS = (
    "position",  # [2] m
    "heading",  # [] rad
    "roll",  # [] rad
    "speed",  # [] m/s
    "velocity",  # [2] m/s
    "target",  # [2] m
    "threat_centres",  # [M, 2] m
    "threat_velocities",  # [M, 2] m/s
    "threat_radii",  # [M] m
    "dist_target",  # [] m
    "steps",  # [] int64
    "path_length",  # [] m
    "outcome",  # [] int64, see uav_world.Outcome
)

_START_CANDIDATES = 64
_THREAT_CANDIDATES = 16


def _uniform(shape, low, high, generator, device) -> torch.Tensor:
    return low + (high - low) * torch.rand(shape, generator=generator, device=device)


def _first_true(valid: torch.Tensor, fallback_score: torch.Tensor) -> torch.Tensor:
    """Index of the first True along the last dim; where none, the argmax of ``fallback_score``."""
    k = valid.shape[-1]
    order = torch.arange(k, 0, -1, device=valid.device, dtype=fallback_score.dtype)
    if fallback_score.numel() == 0:  # e.g. no threats: nothing to pick (amax needs elements)
        return torch.zeros(valid.shape[:-1], dtype=torch.int64, device=valid.device)
    big = fallback_score.abs().amax() + 1.0 + k
    return torch.argmax(torch.where(valid, big + order, fallback_score), dim=-1)


def _state(position, heading, speed, target, centres, velocities, radii) -> TensorDict:
    n = position.shape[0]
    zeros = torch.zeros(n, dtype=position.dtype, device=position.device)
    velocity = torch.stack((speed * torch.cos(heading), speed * torch.sin(heading)), -1)
    return TensorDict(
        {
            "position": position,
            "heading": heading,
            "roll": zeros.clone(),
            "speed": speed,
            "velocity": velocity,
            "target": target,
            "threat_centres": centres,
            "threat_velocities": velocities,
            "threat_radii": radii,
            "dist_target": torch.linalg.vector_norm(target - position, dim=-1),
            "steps": torch.zeros(n, dtype=torch.int64, device=position.device),
            "path_length": zeros.clone(),
            "outcome": torch.zeros(n, dtype=torch.int64, device=position.device),
        },
        batch_size=[n],
        device=position.device,
    )


def deploy_random(
    n: int, config: UAVWorldConfig, generator: torch.Generator, device, dtype=torch.float32
) -> TensorDict:
    """Sample ``n`` fresh worlds.

    The start is uniform in the world shrunk by ``border_margin``; the target is the first of
    64 candidates at least ``min_start_target_distance`` away (the farthest candidate if none
    is, which for the defaults has probability < 1e-10). Threat centres are uniform in the
    world, each the first of 16 candidates whose disc, grown by ``spawn_clearance``, leaves the
    start and the target free; a threat with no free candidate (probability < 1e-20 for the
    defaults) is given radius 0. Each threat moves with probability ``moving_fraction``, at a
    speed ~ U(threat_speed_range) and a heading ~ U(-pi, pi).
    """
    g, dev = generator, device
    (x0, x1), (y0, y1) = config.x_range, config.y_range
    m = config.border_margin
    lo = torch.tensor([x0 + m, y0 + m], device=dev, dtype=dtype)
    hi = torch.tensor([x1 - m, y1 - m], device=dev, dtype=dtype)

    start = _uniform((n, 2), lo, hi, g, dev)
    cand = _uniform((n, _START_CANDIDATES, 2), lo, hi, g, dev)
    dist = torch.linalg.vector_norm(cand - start.unsqueeze(1), dim=-1)
    pick = _first_true(dist >= config.min_start_target_distance, dist)
    target = torch.gather(cand, 1, pick.view(n, 1, 1).expand(n, 1, 2)).squeeze(1)
    heading = _uniform((n,), -math.pi, math.pi, g, dev)
    speed = torch.full((n,), config.initial_speed, device=dev, dtype=dtype)

    k = config.threat_count
    r_lo, r_hi = config.threat_radius_range
    radii = _uniform((n, k), r_lo, r_hi, g, dev)
    wlo = torch.tensor([x0, y0], device=dev, dtype=dtype)
    whi = torch.tensor([x1, y1], device=dev, dtype=dtype)
    cand = _uniform((n, k, _THREAT_CANDIDATES, 2), wlo, whi, g, dev)
    keep_out = (radii + config.spawn_clearance).unsqueeze(-1)  # [n, k, 1]
    d_start = torch.linalg.vector_norm(cand - start.view(n, 1, 1, 2), dim=-1)
    d_target = torch.linalg.vector_norm(cand - target.view(n, 1, 1, 2), dim=-1)
    valid = (d_start > keep_out) & (d_target > keep_out)
    pick = _first_true(valid, torch.zeros_like(d_start))
    centres = torch.gather(cand, 2, pick.view(n, k, 1, 1).expand(n, k, 1, 2)).squeeze(2)
    radii = torch.where(valid.any(-1), radii, torch.zeros_like(radii))

    s_lo, s_hi = config.threat_speed_range
    moving = torch.rand((n, k), generator=g, device=dev) < config.moving_fraction
    t_speed = _uniform((n, k), s_lo, s_hi, g, dev) * moving
    t_heading = _uniform((n, k), -math.pi, math.pi, g, dev)
    velocities = torch.stack((t_speed * torch.cos(t_heading), t_speed * torch.sin(t_heading)), -1)
    return _state(start, heading, speed, target, centres, velocities, radii)


def deploy_scenario(n: int, scenario: Scenario, config: UAVWorldConfig, device,
                    dtype=torch.float32) -> TensorDict:
    """The fixed ``scenario`` replicated in ``n`` worlds (validated against ``config``)."""
    scenario.validate(config)
    kw = dict(device=device, dtype=dtype)
    m = len(scenario.threat_radii)
    centres = torch.tensor(scenario.threat_centers, **kw).reshape(m, 2)
    radii = torch.tensor(scenario.threat_radii, **kw).reshape(m)
    velocities = (torch.zeros(m, 2, **kw) if scenario.threat_velocities is None
                  else torch.tensor(scenario.threat_velocities, **kw).reshape(m, 2))
    start = torch.tensor(scenario.start, **kw)
    target = torch.tensor(scenario.target, **kw)
    if scenario.start_heading is None:
        heading = torch.atan2(target[1] - start[1], target[0] - start[0])
    else:
        # wrapped in float64 first: a finite heading beyond float32's range would become inf
        heading = wrap_angle(torch.tensor(math.remainder(float(scenario.start_heading),
                                                         2 * math.pi), **kw))
    speed = config.initial_speed if scenario.start_speed is None else scenario.start_speed
    return _state(
        start.expand(n, 2).clone(),
        heading.expand(n).clone(),
        torch.full((n,), float(speed), **kw),
        target.expand(n, 2).clone(),
        centres.expand(n, m, 2).clone(),
        velocities.expand(n, m, 2).clone(),
        radii.expand(n, m).clone(),
    )


def deploy_from_seeds(seeds: Sequence[int] | torch.Tensor, config: UAVWorldConfig,
                      device="cpu", dtype=torch.float32) -> TensorDict:
    """One random world per seed, as a state ``[N]`` for ``UAVWorldEnv(scenarios=...)``.

    World ``i`` is ``deploy_random(1, config, torch.Generator().manual_seed(seeds[i]))``: it
    depends on its own seed and the config only, not on ``N`` nor on the other seeds, so an
    evaluation set (e.g. seeds ``range(1000)``) is the same worlds whatever the batch size it
    is flown with, and any sub-range of it is the same worlds too.
    """
    seeds = [int(s) for s in (seeds.tolist() if isinstance(seeds, torch.Tensor) else seeds)]
    if not seeds:
        raise ValueError("deploy_from_seeds: expected at least one seed")
    worlds = [deploy_random(1, config, torch.Generator(device=device).manual_seed(s), device, dtype)
              for s in seeds]
    return torch.cat(worlds, 0)


def stack_scenarios(scenarios: Sequence[Scenario], config: UAVWorldConfig, device="cpu",
                    dtype=torch.float32) -> TensorDict:
    """World state ``[N]`` of ``N`` fixed :class:`Scenario` s (all with the same threat count)."""
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("stack_scenarios: expected at least one Scenario")
    counts = [len(s.threat_radii) for s in scenarios]
    if len(set(counts)) != 1:
        raise ValueError(f"stack_scenarios: every Scenario needs the same number of threats "
                         f"to share a batch, got threat counts {counts}")
    return torch.cat([deploy_scenario(1, s, config, device, dtype) for s in scenarios], 0)
