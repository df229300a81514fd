"""Export and load trained policies independently of the training run's state.

``policy.pt`` holds the algorithm name, the network and env settings needed to rebuild the
actor, and the actor's weights; :func:`load_policy` returns a ready TensorDict module
(``observation -> action``) for evaluation.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModuleBase

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.pipeline.models import deterministic_actor, q_network, stochastic_actor
from uav_torchrl.pipeline.schema import Algorithm, NetworkConf

__all__ = ["export_policy", "load_policy", "POLICY_FORMAT"]

POLICY_FORMAT = "uav_torchrl.policy/1"


def export_policy(path: Path, actor: TensorDictModuleBase, *, algorithm: str,
                  network: Any, world: Any) -> Path:
    """Write ``actor``'s weights and how to rebuild it to ``path`` (atomic)."""
    net = OmegaConf.to_container(network, resolve=True, enum_to_str=True) if OmegaConf.is_config(network) \
        else dataclasses.asdict(network)
    wld = OmegaConf.to_container(world, resolve=True, enum_to_str=True) if OmegaConf.is_config(world) \
        else dataclasses.asdict(world)
    payload = {"format": POLICY_FORMAT, "algorithm": str(getattr(algorithm, "value", algorithm)),
               "network": net, "world": wld, "state_dict": actor.state_dict()}
    tmp = Path(str(path) + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return Path(path)


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[TensorDictModuleBase, UAVWorldConfig]:
    """Rebuild an exported policy. Returns ``(actor, world_config)``; the actor is greedy
    under ``ExplorationType.DETERMINISTIC`` (SAC: the tanh-Gaussian mode)."""
    payload = torch.load(path, map_location=device, weights_only=False)
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path}: not a uav_torchrl policy file (format {POLICY_FORMAT})")
    world = UAVWorldConfig.from_overrides(None, **{k: (tuple(v) if isinstance(v, list) else v)
                                                  for k, v in payload["world"].items()})
    network = NetworkConf(**payload["network"])
    spec = UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched.to(device)
    obs_dim = 6 + world.num_rays + 2
    algo = Algorithm(payload["algorithm"])
    builder = {Algorithm.dqn: q_network, Algorithm.sac: stochastic_actor}.get(algo, deterministic_actor)
    actor = builder(obs_dim, spec, network, device)
    actor.load_state_dict(payload["state_dict"])
    actor.eval()
    return actor, world
