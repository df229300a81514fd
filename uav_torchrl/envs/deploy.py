"""Deployment of UAV, target and threats at reset: random worlds or a fixed scenario, and
the pool rows of the fixed per-world scenarios an env restarts from (:func:`fixed_worlds`).

All sampling is batched over worlds and draws from the caller's ``torch.Generator``; rejection
sampling uses a fixed number of candidates per world (no data-dependent loop, no host sync).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from uav_torchrl.envs.config import Scenario, UAVWorldConfig, threats_per_nat
from uav_torchrl.envs.dynamics import wrap_angle
from uav_torchrl.envs.world_step import sense

__all__ = ["deploy_random", "pad_threats", "deployment_draws", "place_worlds", "placement_constants", "deploy_scenario",
           "deploy_from_seeds", "stack_scenarios", "fixed_worlds", "STATE_KEYS"]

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
    "outcome",  # [] int64, see world_step.Outcome
)

_START_CANDIDATES = 64
_THREAT_CANDIDATES = 16


def _first_true(valid: torch.Tensor, fallback_score: torch.Tensor) -> torch.Tensor:
    """Index of the first True along the last dim; where none, the argmax of ``fallback_score``."""
    k = valid.shape[-1]
    order = torch.arange(k, 0, -1, device=valid.device, dtype=fallback_score.dtype)
    if fallback_score.numel() == 0:  # e.g. no threats: nothing to pick (amax needs elements)
        return torch.zeros(valid.shape[:-1], dtype=torch.int64, device=valid.device)
    big = fallback_score.abs().amax() + 1.0 + k
    return torch.argmax(torch.where(valid, big + order, fallback_score), dim=-1)


def _squared_distance(points: torch.Tensor, origin: torch.Tensor) -> torch.Tensor:
    """``|points - origin|^2`` ``[n, k, c]`` (m^2) for points ``[n, k, c, 2]``, origin ``[n, 2]``."""
    dx = points[..., 0] - origin[:, 0].view(-1, 1, 1)
    dy = points[..., 1] - origin[:, 1].view(-1, 1, 1)
    return dx * dx + dy * dy


def _state(position, heading, speed, target, centres, velocities, radii) -> dict:
    n = position.shape[0]
    zeros = torch.zeros(n, dtype=position.dtype, device=position.device)
    velocity = torch.stack((speed * torch.cos(heading), speed * torch.sin(heading)), -1)
    return {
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
    }


def deploy_random(
    n: int, config: UAVWorldConfig, generator: torch.Generator, device, dtype=torch.float32,
    *, place: Callable | None = None,
) -> TensorDict:
    """Sample ``n`` fresh worlds.

    The start is uniform in the world shrunk by ``border_margin``; the target is the first of
    64 candidates at least ``min_start_target_distance`` away (the farthest candidate if none
    is, which for the defaults has probability < 1e-10). Threat centres are uniform in the
    world, each the first of 16 candidates whose disc, grown by ``spawn_clearance``, leaves the
    start and the target free; a threat with no free candidate (probability < 1e-20 for the
    defaults) is given radius 0. Each threat moves with probability ``moving_fraction``, at a
    speed ~ U(threat_speed_range) and a heading ~ U(-pi, pi). With ``threat_density_range``
    or ``moving_fraction_range`` each world first draws its own density or moving share (two
    more draws, after the others, so the fixed world's stream is unchanged).

    The random numbers are drawn first (:func:`deployment_draws`), then turned into worlds by
    the pure :func:`place_worlds`. ``place(draws)``, if given, replaces that step: it must be
    ``place_worlds`` with this config's :func:`placement_constants` (``UAVWorldEnv`` passes it
    compiled). Every float entry is in ``dtype``.
    """
    # float32 draws whatever the dtype, so a float64 world is the float32 one, upcast
    draws = {k: v.to(dtype) for k, v in deployment_draws(n, config, generator, device).items()}
    worlds = (place_worlds(draws, **placement_constants(config, device, dtype)) if place is None
              else place(draws))
    return TensorDict(worlds, batch_size=[n], device=device)


def deployment_draws(n: int, config: UAVWorldConfig, generator: torch.Generator,
                     device) -> dict[str, torch.Tensor]:
    """The U(0, 1) draws of ``n`` worlds, in the generator's order (float32)."""
    g, k = generator, config.threat_count
    rand = lambda *shape: torch.rand(shape, generator=g, device=device)  # noqa: E731
    draws = {"start": rand(n, 2), "target_candidates": rand(n, _START_CANDIDATES, 2),
             "heading": rand(n), "radii": rand(n, k),
             "threat_candidates": rand(n, k, _THREAT_CANDIDATES, 2), "moving": rand(n, k),
             "threat_speed": rand(n, k), "threat_heading": rand(n, k)}
    if config.threat_density_range is not None:
        draws["density"] = rand(n)
    if config.moving_fraction_range is not None:
        draws["moving_share"] = rand(n)
    return draws


def placement_constants(config: UAVWorldConfig, device, dtype=torch.float32) -> dict:
    """The config values :func:`place_worlds` needs (tensors for the ranges)."""
    (x0, x1), (y0, y1) = config.x_range, config.y_range
    m = config.border_margin
    t = lambda *v: torch.tensor(v, device=device, dtype=dtype)  # noqa: E731
    return dict(start_low=t(x0 + m, y0 + m), start_high=t(x1 - m, y1 - m),
                world_low=t(x0, y0), world_high=t(x1, y1),
                min_start_target_distance=float(config.min_start_target_distance),
                initial_speed=float(config.initial_speed),
                radius_range=tuple(float(r) for r in config.threat_radius_range),
                spawn_clearance=float(config.spawn_clearance),
                moving_fraction=float(config.moving_fraction),
                speed_range=tuple(float(v) for v in config.threat_speed_range),
                density_range=config.threat_density_range,
                threats_per_nat=(None if config.threat_density_range is None else
                                 threats_per_nat(config.world_area, config.threat_radius_range)),
                moving_range=config.moving_fraction_range)


def place_worlds(draws: dict[str, torch.Tensor], *, start_low, start_high, world_low,
                 world_high, min_start_target_distance: float, initial_speed: float,
                 radius_range: tuple[float, float], spawn_clearance: float,
                 moving_fraction: float, speed_range: tuple[float, float],
                 density_range: tuple[float, float] | None = None,
                 threats_per_nat: float | None = None,
                 moving_range: tuple[float, float] | None = None) -> dict[str, torch.Tensor]:
    """World states (:data:`STATE_KEYS`, ``[n, ...]``) from :func:`deployment_draws` (pure:
    no generator, no host sync, no in-place write on an input).

    With ``density_range`` world ``i`` holds ``max(1, round(-ln(1 - d_i) threats_per_nat))``
    threats, ``d_i ~ U(density_range)``; its other slots repeat its first threat. With
    ``moving_range`` a threat of world ``i`` moves with probability ``f_i ~ U(moving_range)``.
    """
    scale = lambda u, low, high: low + (high - low) * u  # noqa: E731
    start = scale(draws["start"], start_low, start_high)
    n = start.shape[0]
    cand = scale(draws["target_candidates"], start_low, start_high)
    dist = torch.linalg.vector_norm(cand - start.unsqueeze(1), dim=-1)
    pick = _first_true(dist >= min_start_target_distance, dist)
    target = torch.gather(cand, 1, pick.view(n, 1, 1).expand(n, 1, 2)).squeeze(1)
    heading = scale(draws["heading"], -math.pi, math.pi)
    speed = torch.full_like(heading, initial_speed)

    radii = scale(draws["radii"], *radius_range)
    k = radii.shape[1]
    cand = scale(draws["threat_candidates"], world_low, world_high)
    keep_out = (radii + spawn_clearance).unsqueeze(-1)  # [n, k, 1]
    valid = (_squared_distance(cand, start) > keep_out * keep_out) & (
        _squared_distance(cand, target) > keep_out * keep_out)  # [n, k, c]
    # argmax returns the first maximum: the first free candidate, candidate 0 if none is
    pick = torch.argmax(valid.to(torch.uint8), dim=-1)
    centres = torch.gather(cand, 2, pick.view(n, k, 1, 1).expand(n, k, 1, 2)).squeeze(2)
    radii = torch.where(valid.any(-1), radii, torch.zeros_like(radii))

    if moving_range is not None:
        moving_fraction = scale(draws["moving_share"], *moving_range).unsqueeze(-1)  # [n, 1]
    moving = draws["moving"] < moving_fraction
    t_speed = scale(draws["threat_speed"], *speed_range) * moving
    t_heading = scale(draws["threat_heading"], -math.pi, math.pi)
    velocities = torch.stack((t_speed * torch.cos(t_heading), t_speed * torch.sin(t_heading)), -1)
    if density_range is not None:
        density = scale(draws["density"], *density_range)
        count = torch.clamp(torch.round(-torch.log1p(-density) * threats_per_nat), min=1.0)
        # the slots beyond a world's count repeat its first threat: the same disc moving the
        # same way adds nothing to the LiDAR, the crash test or the motion, and keeps [n, k]
        used = torch.arange(k, device=radii.device, dtype=count.dtype) < count.unsqueeze(-1)
        centres = torch.where(used.unsqueeze(-1), centres, centres[:, :1])
        velocities = torch.where(used.unsqueeze(-1), velocities, velocities[:, :1])
        radii = torch.where(used, radii, radii[:, :1])
    return _state(start, heading, speed, target, centres, velocities, radii)


def pad_threats(state: TensorDict, slots: int) -> TensorDict:
    """``state`` with its ``M`` threats in ``slots >= M`` slots, the extra slots repeating each
    world's first threat (the randomised worlds' convention: a repeated disc changes nothing)."""
    m = state["threat_radii"].shape[-1]
    if m == slots:
        return state
    if m == 0 or m > slots:
        raise ValueError(f"pad_threats: {m} threats do not fit {slots} slots by repetition")
    idx = torch.cat((torch.arange(m), torch.zeros(slots - m, dtype=torch.int64))).to(
        state["threat_radii"].device)
    for key in ("threat_centres", "threat_velocities", "threat_radii"):
        state[key] = state[key].index_select(1, idx)
    return state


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
    return TensorDict(_state(
        start.expand(n, 2).clone(),
        heading.expand(n).clone(),
        torch.full((n,), float(speed), **kw),
        target.expand(n, 2).clone(),
        centres.expand(n, m, 2).clone(),
        velocities.expand(n, m, 2).clone(),
        radii.expand(n, m).clone(),
    ), batch_size=[n], device=device)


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


def fixed_worlds(scenarios: TensorDictBase | Sequence[Scenario | Mapping[str, Any]], num_worlds: int,
                 config: UAVWorldConfig, params: TensorDict, device: torch.device) -> dict[str, torch.Tensor]:
    """The per-world scenarios of ``UAVWorldEnv(scenarios=...)`` as a pool of ``B = num_worlds``
    rows (state keys + their LiDAR ranges), on ``device``."""
    b = num_worlds
    if isinstance(scenarios, TensorDictBase):
        state = scenarios
    else:
        scenarios = [s if isinstance(s, Scenario) else Scenario(**dict(s)) for s in scenarios]
        for s in scenarios:
            s.validate(config)
        state = stack_scenarios(scenarios, config, device)
    missing = sorted(set(STATE_KEYS) - set(state.keys()))
    if missing:
        raise ValueError(f"UAVWorldEnv(scenarios=...): the world states lack the keys {missing}")
    if tuple(state.batch_size) != (b,):
        got = (f"{state.batch_size[0]} scenarios" if state.batch_dims == 1
               else f"world states of batch size {tuple(state.batch_size)}")
        raise ValueError(f"UAVWorldEnv(scenarios=...): {got} for batch_size={b}: give "
                         "exactly one per world")
    state = state.select(*STATE_KEYS).to(device).clone()
    pool = dict(state.items())
    pool["ranges"] = sense(state, params, config.sense_border)
    return pool
