"""Export and load trained policies independently of the training run's state.

``policy.pt`` holds the algorithm name, the network and env settings needed to rebuild the
actor, and the actor's weights; :func:`load_policy` returns a ready TensorDict module
(``observation -> action``) for evaluation. The file is a safe, digest-checked file of
:mod:`uav_torchrl.pipeline.checkpoint`: loading it runs no code named by the file (a file
carrying pickled objects is refused with :class:`~uav_torchrl.pipeline.checkpoint.UnsafeFileError`)
and a damaged one raises :class:`~uav_torchrl.pipeline.checkpoint.CorruptFileError`, both naming it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModuleBase

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.pipeline.checkpoint import CorruptFileError, _first_line, load_raw, save_file, unwrap
from uav_torchrl.pipeline.models import deterministic_actor, q_network, stochastic_actor
from uav_torchrl.pipeline.schema import Algorithm, NetworkConf

__all__ = ["export_policy", "load_policy", "POLICY_FORMAT"]

POLICY_FORMAT = "uav_torchrl.policy/1"
POLICY_KIND = "policy"


def _plain(cfg: Any) -> dict:
    """A config (DictConfig or dataclass) as plain values, enums as their strings."""
    if not OmegaConf.is_config(cfg):
        cfg = OmegaConf.structured(cfg)
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def export_policy(path: Path, actor: TensorDictModuleBase, *, algorithm: str,
                  network: Any, world: Any) -> Path:
    """Write ``actor``'s weights and how to rebuild it to ``path`` (atomic)."""
    net, wld = _plain(network), _plain(world)
    payload = {"format": POLICY_FORMAT, "algorithm": str(getattr(algorithm, "value", algorithm)),
               "network": net, "world": wld, "state_dict": actor.state_dict()}
    return save_file(path, payload, kind=POLICY_KIND)


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[TensorDictModuleBase, UAVWorldConfig]:
    """Rebuild an exported policy. Returns ``(actor, world_config)``; the actor is greedy
    under ``ExplorationType.DETERMINISTIC`` (SAC: the tanh-Gaussian mode)."""
    path = Path(path)
    raw = load_raw(path, map_location=device)
    if isinstance(raw, dict) and raw.get("format") == POLICY_FORMAT:
        payload = raw  # written before policies had a digest; it loaded as weights only
    else:
        payload = unwrap(raw, path, kind=POLICY_KIND, map_location=device)
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise CorruptFileError(f"{path}: not a uav_torchrl policy file (format {POLICY_FORMAT})")
    try:
        world = UAVWorldConfig.from_overrides(None, **{k: (tuple(v) if isinstance(v, list) else v)
                                                      for k, v in payload["world"].items()})
        network = NetworkConf(**payload["network"])
        spec = UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched.to(device)
        obs_dim = world.observation_size
        algo = Algorithm(payload["algorithm"])
        builder = {Algorithm.dqn: q_network, Algorithm.sac: stochastic_actor}.get(algo, deterministic_actor)
        actor = builder(obs_dim, spec, network, device)
        actor.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CorruptFileError(f"{path}: does not describe a policy this version can rebuild "
                               f"({type(err).__name__}: {_first_line(str(err))})") from None
    actor.eval()
    return actor, world
