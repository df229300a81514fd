"""Fly a fixed policy on a batch of fresh worlds and count outcomes.

``fly_policy(policy, world, num_worlds=N, seed=s)`` deploys ``N`` worlds at once from ``seed``
(one ``UAVWorldEnv`` of batch ``N``), flies each world's *first* episode with ``policy`` under
``ExplorationType.DETERMINISTIC`` and returns per-world outcomes, returns, lengths, path lengths
and flight times. The same ``(world, N, seed)`` always gives the same worlds, whatever the
policy, so two policies flown with the same arguments are compared on identical worlds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from uav_torchrl.envs import Outcome, UAVWorldConfig, UAVWorldEnv

__all__ = ["FlightResults", "fly_policy", "EXPLOITING_DISTURBANCE"]

#: Section 4.1's motion disturbances (sigma_xdot, sigma_ydot in m/s, sigma_psidot in deg/s).
EXPLOITING_DISTURBANCE = (10.0, 10.0, 5.0)
#: The report's three headline conditions, name -> (disturbance sigmas, world overrides):
#: Table 1's clean and disturbed worlds and the density sweep's densest point.
HEADLINE_CONDITIONS: dict[str, tuple[tuple[float, float, float], dict]] = {
    "clean": ((0.0, 0.0, 0.0), {}),
    "disturbed": (EXPLOITING_DISTURBANCE, {}),
    "density_0.5": ((0.0, 0.0, 0.0), {"threat_density": 0.5}),
}


@dataclass
class FlightResults:
    """Per-world results of :func:`fly_policy` (tensors of shape ``[N]``)."""

    outcome: torch.Tensor  #: :class:`~uav_torchrl.envs.Outcome` codes (int64)
    ret: torch.Tensor  #: undiscounted episode return
    length: torch.Tensor  #: control steps
    path_length: torch.Tensor  #: m
    flight_time: torch.Tensor  #: s

    def rate(self, outcome: Outcome | str) -> float:
        """Fraction of worlds that ended with ``outcome`` (``"hit"``, ``"crash"``, ``"lost"``)."""
        code = Outcome[outcome.upper()] if isinstance(outcome, str) else outcome
        return float((self.outcome == int(code)).float().mean())

    def rates(self) -> dict[str, float]:
        return {k: self.rate(k) for k in ("hit", "crash", "lost")}


def fly_policy(
    policy: Callable[[TensorDictBase], TensorDictBase],
    world: UAVWorldConfig,
    *,
    num_worlds: int | None = None,
    seed: int,
    disturbance: tuple[float, float, float] | None = None,
    device: torch.device | str = "cpu",
    exploration: ExplorationType = ExplorationType.DETERMINISTIC,
    scenarios: TensorDictBase | None = None,
    transform: Callable[[UAVWorldEnv], Transform] | None = None,
) -> FlightResults:
    """Fly one episode in each of ``num_worlds`` fresh worlds; return :class:`FlightResults`.

    Args:
        policy: ``td -> td`` writing ``"action"`` (an exported actor, or a hand-written
            controller); run under ``ExplorationType.DETERMINISTIC`` and ``torch.no_grad``.
        world: the world's config (e.g. the clean evaluation world
            :func:`~uav_torchrl.pipeline.load_policy` returns). Its own disturbance fields
            are replaced by ``disturbance`` when given.
        num_worlds: ``N >= 1`` worlds, flown as one batch.
        seed: seed of the env's generator (deployments and disturbances).
        disturbance: ``(sigma_xdot, sigma_ydot, sigma_psidot_deg)``, e.g.
            :data:`EXPLOITING_DISTURBANCE`; ``None`` keeps ``world``'s.
        exploration: the exploration type the policy runs under (``RANDOM`` to fly a policy
            with its exploration module, e.g. to measure what exploration noise costs).
        scenarios: fixed per-world states ``[N]`` (e.g. ``deploy_from_seeds(seeds, world)``):
            world ``i`` is the ``i``-th, whatever the policy (paired comparisons); ``seed`` then
            seeds the disturbances only. ``num_worlds`` defaults to ``N`` and must equal it.
        transform: ``env -> Transform`` appended to the env before flying (e.g. the
            adversarial observation attack, which needs the env's device).
    """
    if scenarios is not None:
        n_scen = int(scenarios.batch_size[0]) if scenarios.batch_dims else 0
        if num_worlds is None:
            num_worlds = n_scen
        if num_worlds != n_scen:
            raise ValueError(f"num_worlds={num_worlds!r} but {n_scen} scenarios were given")
    if not isinstance(num_worlds, int) or num_worlds < 1:
        raise ValueError(f"num_worlds={num_worlds!r}: expected an integer >= 1")
    if disturbance is not None:
        if len(disturbance) != 3 or not all(math.isfinite(v) and v >= 0 for v in disturbance):
            raise ValueError(f"disturbance={disturbance!r}: expected three finite numbers >= 0 "
                             "(sigma_xdot, sigma_ydot in m/s, sigma_psidot in deg/s)")
        world = dataclasses.replace(world, sigma_xdot=float(disturbance[0]),
                                    sigma_ydot=float(disturbance[1]),
                                    sigma_psidot_deg=float(disturbance[2]))
    env = UAVWorldEnv(world, batch_size=num_worlds, seed=seed, device=device, scenarios=scenarios)
    if transform is not None:
        env = TransformedEnv(env, transform(env))
    n, dev = num_worlds, env.device
    running = torch.ones(n, dtype=torch.bool, device=dev)
    outcome = torch.zeros(n, dtype=torch.int64, device=dev)
    ret = torch.zeros(n, dtype=torch.float64, device=dev)
    length = torch.zeros(n, dtype=torch.int64, device=dev)
    path = torch.zeros(n, dtype=torch.float32, device=dev)
    flight = torch.zeros(n, dtype=torch.float32, device=dev)
    with torch.no_grad(), set_exploration_type(exploration):
        td = env.reset()
        for _ in range(world.max_steps):
            td = env.step(policy(td))
            nxt = td["next"]
            ret += torch.where(running, nxt["reward"].squeeze(-1).double(), 0.0)
            length += running.long()
            ended = running & nxt["done"].squeeze(-1)
            outcome = torch.where(ended, nxt["outcome"].squeeze(-1), outcome)
            path = torch.where(ended, nxt["path_length"].squeeze(-1), path)
            flight = torch.where(ended, nxt["flight_time"].squeeze(-1), flight)
            running &= ~ended
            if not bool(running.any()):
                break
            td = step_mdp(td)
    return FlightResults(outcome.cpu(), ret.cpu(), length.cpu(), path.cpu(), flight.cpu())
