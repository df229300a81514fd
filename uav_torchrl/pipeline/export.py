"""Export and load what a trained run leaves behind for evaluation: its policy and its critic.

``policy.pt`` holds the algorithm name, the network and env settings needed to rebuild the
actor, and the actor's weights; :func:`load_policy` returns a ready TensorDict module
(``observation -> action``) for evaluation and the world to fly it in: the evaluation world,
which is the learning world without its motion disturbances (``world="learning"`` gives the
world as learnt in, disturbances included). ``critic.pt`` (beside it) holds the agent's *target*
critic Q'(s, a), which the adversarial observation attack needs, with the same metadata;
:func:`load_critic` rebuilds it (a TensorDict module ``(observation, action) ->
state_action_value``). A checkpoint holds the critic too, but with the replay buffer it is
hundreds of MB; ``critic.pt`` is 60-120 kB.

Both are safe, digest-checked files of :mod:`uav_torchrl.pipeline.safe_files`: loading one runs
no code named by the file (a file carrying pickled objects is refused with
:class:`~uav_torchrl.pipeline.safe_files.UnsafeFileError`) and a damaged one, or one of another
kind, raises :class:`~uav_torchrl.pipeline.safe_files.CorruptFileError`, both naming it.

For runs that finished before training wrote ``critic.pt``, ``python -m
uav_torchrl.pipeline.critic RUN_DIR...`` (:mod:`uav_torchrl.pipeline.critic`) writes it from
their ``checkpoints/last.pt``.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictParams
from torchrl.data import TensorSpec

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.modules.policy_ensemble import PolicyEnsemble
from uav_torchrl.pipeline.models import ACTION_KEY, OBS_KEY, deterministic_actor, q_critic, q_network, stochastic_actor
from uav_torchrl.pipeline.safe_files import CorruptFileError, _first_line, load_raw, save_file, unwrap
from uav_torchrl.pipeline.schema import Algorithm, NetworkConf

__all__ = ["export_policy", "load_policy", "read_policy_file", "POLICY_FORMAT", "POLICY_WORLDS",
           "export_critic", "load_critic", "CRITIC_FORMAT", "CRITIC_FILE", "CriticInfo", "TargetQ", "critic_companion"]

POLICY_FORMAT = "uav_torchrl.policy/1"
POLICY_KIND = "policy"
CRITIC_FORMAT = "uav_torchrl.critic/1"
CRITIC_KIND = "critic"
#: Name of the critic file in a run directory (beside ``policy.pt``).
CRITIC_FILE = "critic.pt"
VALUE_KEY = "state_action_value"
#: The worlds :func:`load_policy` hands back: the evaluation world (no motion disturbances)
#: or the learning world as recorded in the file.
POLICY_WORLDS = ("evaluation", "learning")
#: A world's motion disturbances: (sigma_xdot [m/s], sigma_ydot [m/s], sigma_psidot [deg/s]).
_SIGMAS = ("sigma_xdot", "sigma_ydot", "sigma_psidot_deg")


def _plain(cfg: Any) -> dict:
    """A config (DictConfig or dataclass) as plain values, enums as their strings."""
    if not OmegaConf.is_config(cfg):
        cfg = OmegaConf.structured(cfg)
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def _interface(payload: dict, device) -> tuple[UAVWorldConfig, NetworkConf, Algorithm, TensorSpec]:
    """World, network, algorithm and *unbatched* action spec recorded in a policy / critic file."""
    world = UAVWorldConfig.from_overrides(None, **{k: (tuple(v) if isinstance(v, list) else v)
                                                  for k, v in payload["world"].items()})
    network = NetworkConf(**payload["network"])
    spec = UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched.to(device)
    return world, network, Algorithm(payload["algorithm"]), spec


def _payload(path: Path, kind: str, fmt: str, device) -> dict:
    raw = load_raw(path, map_location=device)
    if kind == POLICY_KIND and isinstance(raw, dict) and raw.get("format") == POLICY_FORMAT:
        return raw  # written before policies had a digest; it loaded as weights only
    payload = unwrap(raw, path, kind=kind, map_location=device)
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        raise CorruptFileError(f"{path}: not a uav_torchrl {kind} file (format {fmt})")
    return payload


def read_policy_file(path: str | os.PathLike, device: str | torch.device = "cpu") -> dict:
    """What a policy file records, unbuilt: ``format``, ``algorithm``, ``network``, ``world``,
    ``state_dict`` and, for an ensemble, ``ensemble`` (``combine``, ``members``, ``sources``).
    A damaged file or one of another kind raises
    :class:`~uav_torchrl.pipeline.safe_files.CorruptFileError` naming it."""
    return _payload(Path(path), POLICY_KIND, POLICY_FORMAT, device)


def export_policy(path: Path, actor: TensorDictModuleBase, *, algorithm: str,
                  network: Any, world: Any) -> Path:
    """Write ``actor``'s weights and how to rebuild it to ``path`` (atomic)."""
    net, wld = _plain(network), _plain(world)
    payload = {"format": POLICY_FORMAT, "algorithm": str(getattr(algorithm, "value", algorithm)),
               "network": net, "world": wld, "state_dict": actor.state_dict()}
    return save_file(path, payload, kind=POLICY_KIND)


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu", *,
                world: str = "evaluation") -> tuple[TensorDictModuleBase, UAVWorldConfig]:
    """Rebuild an exported policy. Returns ``(actor, world_config)``; the actor is greedy
    under ``ExplorationType.DETERMINISTIC`` (SAC: the tanh-Gaussian mode). A file written by
    :func:`~uav_torchrl.pipeline.ensemble.export_ensemble` gives a
    :class:`~uav_torchrl.modules.PolicyEnsemble` with the same keys.

    ``world="evaluation"`` (the default): the world the policy learnt in with its motion
    disturbances set to 0 (``sigma_xdot``, ``sigma_ydot``, ``sigma_psidot_deg``) and its
    per-world draws off (:meth:`UAVWorldConfig.without_randomisation`), so a policy
    flown as loaded flies a clean world whatever it learnt in; disturb it on purpose with
    ``fly_policy(..., disturbance=...)``. ``world="learning"``: the world as recorded in the
    file, the learning disturbances included (e.g. 15 / 15 / 7.5 under
    ``+settings=disturbed_learning``).
    """
    if world not in POLICY_WORLDS:
        raise ValueError(f"world={world!r}: expected one of {POLICY_WORLDS}")
    path = Path(path)
    payload = _payload(path, POLICY_KIND, POLICY_FORMAT, device)
    try:
        learnt, network, algo, spec = _interface(payload, device)
        builder = {Algorithm.dqn: q_network, Algorithm.sac: stochastic_actor,
                   Algorithm.tqc: stochastic_actor}.get(algo, deterministic_actor)
        ensemble = payload.get("ensemble")
        if ensemble is None:
            actor = builder(learnt.observation_size, spec, network, device)
        else:  # stacked members (uav_torchrl.pipeline.ensemble): rebuilt empty, then filled
            actor = PolicyEnsemble([builder(learnt.observation_size, spec, network, device)
                                    for _ in range(int(ensemble["members"]))], ensemble["combine"])
        actor.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CorruptFileError(f"{path}: does not describe a policy this version can rebuild "
                               f"({type(err).__name__}: {_first_line(str(err))})") from None
    actor.eval()
    if world == "learning":
        return actor, learnt
    return actor, replace(learnt.without_randomisation(), **dict.fromkeys(_SIGMAS, 0.0))


# -- the target critic -------------------------------------------------------------------------
class TargetQ(TensorDictModuleBase):
    """Q'(s, a) of a critic file: reads ``observation`` ``[*B, obs_dim]`` and ``action``
    (``[*B, act_dim]``, or the categorical index ``[*B]`` for DQN), writes
    ``state_action_value`` ``[*B, 1]``.

    ``network`` is the algorithm's critic as built for training (:func:`q_critic`, or DQN's
    :func:`q_network` whose value of the chosen action is taken); ``params`` its target weights
    (``TensorDict.from_module(network)``'s keys), with a leading member dim ``E`` for critic
    ensembles (TD3 / SAC), whose element-wise minimum is returned (TQC's distributional critics,
    ``atoms`` outputs each: the mean of every member's atoms), all members in one
    ``torch.vmap`` call, as
    :class:`~uav_torchrl.transforms.TargetCritic` does on the training loss.
    (:func:`load_critic` returns a single continuous critic, DDPG's, as its network alone.)
    """

    def __init__(self, network: torch.nn.Module, params: TensorDictBase, *, discrete: bool) -> None:
        super().__init__()
        ref = TensorDict.from_module(network)
        lead = tuple(params.batch_size)
        want = {k: (*lead, *v.shape) for k, v in ref.items(True, True)}
        got = {k: tuple(v.shape) for k, v in params.items(True, True)}
        if len(lead) > 1 or got != want or (discrete and lead):
            raise ValueError(f"the weights do not fit the network: got {sorted(got.items())}, "
                             f"the network needs {sorted(want.items())}")
        ref.data.update_(params[0] if lead else params)  # the members' template holds member 0
        self.network = network
        self.discrete = discrete
        self.members = lead[0] if lead else 1
        self.params = TensorDictParams(params.detach().clone(), no_convert=True) if lead else None
        self.in_keys = [OBS_KEY, ACTION_KEY]
        self.out_keys = [VALUE_KEY]
        self._call = None

    def _ensemble(self):
        if self._call is None:
            from uav_torchrl.modules.ensemble_call import ensemble_call

            self._call = ensemble_call(self.network)
        return self._call

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.discrete:
            values = self.network(tensordict.select(OBS_KEY).copy())["action_value"]
            action = tensordict[ACTION_KEY].long().unsqueeze(-1)
            return tensordict.set(VALUE_KEY, values.gather(-1, action))
        if self.params is None:
            return self.network(tensordict)
        out = self._ensemble()(tensordict.select(*self.in_keys, strict=False), self.params)
        from uav_torchrl.transforms.target_critic import ensemble_value

        return tensordict.set(VALUE_KEY, ensemble_value(out.get(VALUE_KEY)))


@dataclass(frozen=True)
class CriticInfo:
    """What a critic file records besides the weights.

    ``world``: the training world (it fixes the observation encoding and the action spec);
    ``observation_dim`` and ``action`` (``{"discrete": bool, "size": n actions or act_dim}``)
    as the critic reads them; ``members``: critics in the ensemble (1, or 2 for TD3 / SAC).
    """

    algorithm: Algorithm
    world: UAVWorldConfig
    network: NetworkConf
    observation_dim: int
    action: dict
    members: int


def _action_info(spec: TensorSpec) -> dict:
    discrete = not spec.dtype.is_floating_point
    return {"discrete": discrete, "size": int(spec.space.n) if discrete else int(spec.shape[-1])}


def _target_q(payload: dict, device) -> tuple[TensorDictModuleBase, CriticInfo]:
    world, network, algo, spec = _interface(payload, device)
    action = _action_info(spec)
    if payload["observation_dim"] != world.observation_size or payload["action"] != action:
        raise ValueError(f"it records observation_dim={payload['observation_dim']}, "
                         f"action={payload['action']}, its world gives "
                         f"{world.observation_size} and {action}")
    if action["discrete"]:
        net = q_network(world.observation_size, spec, network, device)
    else:  # files written before distributional critics hold scalar ones
        net = q_critic(world.observation_size, spec, network, device, atoms=payload.get("atoms", 1))
    critic = TargetQ(net, payload["params"], discrete=action["discrete"])
    info = CriticInfo(algo, world, network, world.observation_size, action, critic.members)
    if critic.members == 1 and not action["discrete"]:
        # DDPG: the critic network itself, holding the target weights; the attack evaluates
        # plain TensorDict modules like it on tensors (its fast path), as it does the run's
        critic = critic.network
    return critic.eval(), info


def _target_params(loss: torch.nn.Module) -> TensorDictBase:
    """The target critic weights of a TorchRL loss (how ``TargetCritic`` finds them)."""
    from uav_torchrl.transforms.target_critic import TargetCritic

    with warnings.catch_warnings():  # read once: no target updater is needed for that
        warnings.filterwarnings("ignore", "No target network updater", UserWarning)
        return getattr(loss, TargetCritic(loss).params_name).data.clone()


def export_critic(path: str | os.PathLike, loss: torch.nn.Module, *, algorithm: str,
                  network: Any, world: Any, atoms: int = 1) -> Path:
    """Write the target critic of ``loss`` (DDPG: ``target_value_network_params``; TD3 / SAC:
    the twin ``target_qvalue_network_params``; DQN: the target Q-network) and how to rebuild it
    to ``path`` (atomic). ``network`` and ``world`` are the run's ``cfg.network`` and
    ``cfg.env.world``; ``atoms`` the outputs of each critic (TQC's quantiles, else 1). Raises
    ``ValueError`` when the weights do not fit what they describe."""
    params = _target_params(loss)
    payload = {"format": CRITIC_FORMAT, "algorithm": str(getattr(algorithm, "value", algorithm)),
               "network": _plain(network), "world": _plain(world), "params": params.cpu()}
    world, _, _, spec = _interface(payload, "cpu")
    payload["observation_dim"] = world.observation_size
    payload["action"] = _action_info(spec)
    payload["atoms"] = int(atoms)
    _target_q(payload, "cpu")  # what cannot be rebuilt is not written
    return save_file(path, payload, kind=CRITIC_KIND)


def load_critic(path: str | os.PathLike,
                device: str | torch.device = "cpu") -> tuple[TensorDictModuleBase, CriticInfo]:
    """Rebuild an exported target critic. Returns ``(critic, info)``: ``critic`` reads
    ``observation`` and ``action`` and writes ``state_action_value`` ``[*B, 1]``, Q'(s, a) as
    the training loss computes it (a :class:`TargetQ` for twin critics and DQN; for DDPG the
    critic network with the target weights); ``info`` is what the file records
    (:class:`CriticInfo`)."""
    path = Path(path)
    payload = _payload(path, CRITIC_KIND, CRITIC_FORMAT, device)
    try:
        return _target_q(payload, device)
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as err:
        raise CorruptFileError(f"{path}: does not describe a critic this version can rebuild "
                               f"({type(err).__name__}: {_first_line(str(err))})") from None


def critic_companion(policy_path: str | os.PathLike) -> Path:
    """The critic file beside a policy file: ``<dir>/critic.pt`` for a run's ``policy.pt``,
    ``<dir>/<name>.critic.pt`` for a collected ``<dir>/<name>.pt`` (e.g. ``seed0.critic.pt``)."""
    policy_path = Path(policy_path)
    if policy_path.name == "policy.pt":
        return policy_path.with_name(CRITIC_FILE)
    return policy_path.with_name(f"{policy_path.stem}.{CRITIC_FILE}")
