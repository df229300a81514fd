"""The evaluation's units of work: one agent on one set of paired worlds, cached on disk.

A unit is ``(kind, point, agent)``: ``fresh`` (Experiment I's fresh exploiting evaluation),
``sweep`` (one point of Experiment III), ``attacked`` (one sigma_s of the attacked evaluation)
or ``scenario`` (Experiment II's fixed world). Its result is a small JSON file in the cache
directory whose name is the SHA-256 of the unit's settings and of the digests of the agent's
policy file and, for an attacked unit, of the critic file used (``critic.pt`` or the checkpoint,
:attr:`EvalAgent.critic_path`): a finished unit is read back instead of flown again, so grid
jobs (one per agent, or per part) fill a shared cache and a last plain run only gathers it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uav_torchrl.envs import Outcome, Scenario, UAVWorldConfig, UAVWorldEnv, deploy_from_seeds
from uav_torchrl.evaluate.agents import EvalAgent, file_digest
from uav_torchrl.evaluate.world import world_from_fields
from uav_torchrl.pipeline.flights import fly_policy

__all__ = ["Unit", "run_unit", "unit_key", "fixed_scenario", "CACHE_FORMAT"]

#: Bump when a unit's result would change for the same settings (the cache is then refilled).
CACHE_FORMAT = "uav_torchrl.eval-unit/1"


@dataclass(frozen=True)
class Unit:
    """One evaluation of one agent.

    ``world``: the evaluation world's :class:`UAVWorldConfig` fields (dict); ``worlds``: the
    paired worlds are deployed from seeds ``world_seed .. world_seed + worlds - 1``;
    ``noise_seed`` seeds the disturbances; ``disturbance`` ``(sigma_xdot, sigma_ydot in m/s,
    sigma_psidot in deg/s)``; ``attack``: ``{"sigma", "num_candidates", "critic_from"}`` or
    ``None``; ``scenario``: the fixed world of Experiment II (``Scenario`` fields) or ``None``.
    """

    kind: str
    point: str
    world: dict
    worlds: int
    world_seed: int
    noise_seed: int
    disturbance: tuple[float, float, float]
    attack: dict | None = None
    scenario: dict | None = None
    snapshots_s: tuple[float, ...] = ()

    def spec(self) -> dict:
        return {**dataclasses.asdict(self), "format": CACHE_FORMAT}


def unit_key(unit: Unit, agent: EvalAgent, critic_agent: EvalAgent | None) -> str:
    """Cache key: the unit's settings and the digests of the files the result depends on."""
    payload = {"unit": unit.spec(), "agent": [agent.name, agent.seed, agent.digest]}
    critic = critic_agent.critic_path if unit.attack is not None and critic_agent else None
    if critic is not None:
        payload["critic"] = [critic_agent.name, critic_agent.seed, file_digest(critic)]
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()


@lru_cache(maxsize=8)
def _paired_worlds(world_json: str, worlds: int, world_seed: int):
    """World ``i`` deployed from seed ``world_seed + i`` alone (:func:`deploy_from_seeds`)."""
    world = world_from_fields(json.loads(world_json))
    return deploy_from_seeds(range(world_seed, world_seed + worlds), world)


def _attack_transform(agent_policy, critic, sigma: float, num_candidates: int, seed: int):
    from uav_torchrl.transforms import AdversarialObservation

    def make(env):
        return AdversarialObservation(agent_policy, critic, sigma=sigma,
                                      num_candidates=num_candidates, attack_from=0,
                                      seed=seed, device=env.device)
    return make


def run_unit(unit: Unit, agent: EvalAgent, cache_dir: Path, *, force: bool = False,
             critic_agent: EvalAgent | None = None) -> dict | None:
    """The unit's result (from the cache unless ``force``); ``None`` when it cannot be flown
    (an attack without a critic)."""
    key = unit_key(unit, agent, critic_agent)
    path = Path(cache_dir) / f"{key}.json"
    if path.is_file() and not force:
        return json.loads(path.read_text())["result"]
    world = agent.world(world_from_fields(unit.world))
    # the unit's disturbances are part of the world the agent flies (the planner sizes its
    # margin from them; a policy reads only its observation)
    world = dataclasses.replace(world, sigma_xdot=unit.disturbance[0],
                                sigma_ydot=unit.disturbance[1],
                                sigma_psidot_deg=unit.disturbance[2])
    if unit.attack is not None and critic_agent is not None and agent.policy_path is None:
        # The controller attacked through a learner's critic observes what that learner does
        # (it decodes only the current frame's eq. (3) part, so any encoding or history serves it).
        donor = critic_agent.world(world_from_fields(unit.world))
        world = dataclasses.replace(world, observation_encoding=donor.observation_encoding,
                                    observation_history=donor.observation_history)
    policy = agent.policy(world)
    if unit.kind == "scenario":
        result = _fly_scenario(unit, world, policy)
    else:
        transform = None
        if unit.attack is not None:
            source = critic_agent or agent
            critic = source.critic(source.world(world_from_fields(unit.world)))
            if critic is None:
                return None
            transform = _attack_transform(policy, critic, unit.attack["sigma"],
                                          unit.attack["num_candidates"], unit.noise_seed)
        worlds = _paired_worlds(json.dumps(unit.world, sort_keys=True), unit.worlds,
                                unit.world_seed)
        res = fly_policy(policy, world, seed=unit.noise_seed, scenarios=worlds,
                         disturbance=unit.disturbance, transform=transform)
        hit = res.outcome == int(Outcome.HIT)
        # means over the worlds hit (None when none was: JSON has no NaN)
        result = {**res.rates(), "worlds": unit.worlds,
                  "mean_flight_time_hit_s": float(res.flight_time[hit].mean()) if hit.any() else None,
                  "mean_path_length_hit_m": float(res.path_length[hit].mean()) if hit.any() else None}
    Path(cache_dir).mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps({"spec": unit.spec(), "agent": [agent.name, agent.seed],
                               "result": result}, allow_nan=False))
    os.replace(tmp, path)  # atomic: concurrent grid jobs never see half a file
    return result


def fixed_scenario(world: UAVWorldConfig, *, start, target, num_threats: int,
                   moving_fraction: float, layout_seed: int) -> Scenario:
    """Experiment II's world: ``start`` and ``target`` (m) fixed, ``num_threats`` threats drawn
    once from ``layout_seed`` (radii and speeds from the world's ranges, a share
    ``moving_fraction`` of them moving), each kept ``spawn_clearance`` off the start and the
    target. The same layout for every agent."""
    rng = np.random.default_rng(layout_seed)
    (x0, x1), (y0, y1) = world.x_range, world.y_range
    lo, hi = world.threat_radius_range
    s, t = np.asarray(start, float), np.asarray(target, float)
    centres, radii = [], []
    while len(radii) < num_threats:
        c = rng.uniform((x0, y0), (x1, y1))
        r = rng.uniform(lo, hi)
        if min(np.linalg.norm(c - s), np.linalg.norm(c - t)) > r + world.spawn_clearance:
            centres.append(c.tolist())
            radii.append(float(r))
    moving = rng.random(num_threats) < moving_fraction
    speed = rng.uniform(*world.threat_speed_range, num_threats) * moving
    angle = rng.uniform(-math.pi, math.pi, num_threats)
    vel = np.stack((speed * np.cos(angle), speed * np.sin(angle)), -1)
    return Scenario(threat_centers=centres, threat_radii=radii, threat_velocities=vel.tolist(),
                    start=list(start), target=list(target))


def _fly_scenario(unit: Unit, world: UAVWorldConfig, policy) -> dict:
    """One episode in the fixed world; the path (position, speed, heading per step) and the
    threats at the snapshot times and at the end."""
    world = dataclasses.replace(world, sigma_xdot=unit.disturbance[0],
                                sigma_ydot=unit.disturbance[1],
                                sigma_psidot_deg=unit.disturbance[2])
    env = UAVWorldEnv(world, batch_size=1, seed=unit.noise_seed,
                      scenario=Scenario(**unit.scenario))
    snap_steps = {int(round(t / world.dt)): t for t in unit.snapshots_s}
    pos, speed, heading, snaps = [], [], [], {}

    def keep(td, step):
        st = td["state"]
        pos.append(td["position"][0].tolist())
        speed.append(float(td["speed"][0]))
        heading.append(float(td["heading"][0]))
        if step in snap_steps:
            snaps[f"{snap_steps[step]:g}"] = {"step": step, **_threats(st)}

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        keep(td, 0)
        for step in range(1, world.max_steps + 1):
            td = env.step(policy(td))["next"]
            keep(td, step)
            if bool(td["done"].any()):
                break
    snaps["end"] = {"step": step, **_threats(td["state"])}
    return {"outcome": Outcome(int(td["outcome"][0])).name.lower(),
            "flight_time_s": float(td["flight_time"][0]),
            "path_length_m": float(td["path_length"][0]),
            "position": pos, "speed": speed, "heading": heading, "snapshots": snaps,
            "target": td["target"][0].tolist()}


def _threats(state) -> dict[str, Any]:
    return {"centres": state["threat_centres"][0].tolist(),
            "radii": state["threat_radii"][0].tolist()}
