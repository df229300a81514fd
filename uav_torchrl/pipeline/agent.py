"""One builder for every algorithm: networks, loss, optimisers and exploration from config.

Algorithms differ only by the loss and the exploration module chosen here; the collector,
buffer, learner and bookkeeping downstream are shared (see :mod:`uav_torchrl.pipeline.run`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import TensorSpec
from torchrl.objectives import DDPGLoss, DQNLoss, LossModule, SACLoss, TD3Loss, TQCLoss, ValueEstimators

from uav_torchrl.modules import MixedExploration
from uav_torchrl.pipeline.models import deterministic_actor, q_critic, q_network, stochastic_actor
from uav_torchrl.pipeline.schema import Algorithm, Noise, TrainConfig
from uav_torchrl.transforms.target_critic import TargetCritic

__all__ = ["Agent", "build_agent", "make_exploration", "critic_atoms"]


@dataclass
class Agent:
    """What a training run needs from an algorithm.

    ``actor``: the greedy/deterministic policy (exported after training); ``policy``: actor
    followed by ``exploration`` (what the collector runs); ``loss`` with its target networks;
    ``optimizers`` keyed by parameter group; ``target_critic``: Q'(s, a) for the attack.
    """

    name: Algorithm
    actor: TensorDictModuleBase
    policy: TensorDictModuleBase
    exploration: MixedExploration | None
    loss: LossModule
    optimizers: dict[str, torch.optim.Optimizer]
    target_critic: TensorDictModuleBase


class _DQNTargetCritic(TensorDictModuleBase):
    """Q'(s, a) of a DQN loss: the target Q-network's value of the (categorical) action."""

    def __init__(self, loss: DQNLoss) -> None:
        super().__init__()
        self.__dict__["_loss"] = loss
        self.in_keys = ["observation", "action"]
        self.out_keys = ["state_action_value"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss = self.__dict__["_loss"]
        with loss.target_value_network_params.to_module(loss.value_network):
            values = loss.value_network(tensordict.select("observation").copy())["action_value"]
        action = tensordict["action"].long().unsqueeze(-1)
        return tensordict.set("state_action_value", values.gather(-1, action))


def _adam(params, lr: float, cfg: TrainConfig) -> torch.optim.Adam:
    return torch.optim.Adam(list(params), lr=lr, eps=cfg.algo.adam_eps, fused=True)


def build_agent(cfg: TrainConfig, obs_dim: int, action_spec: TensorSpec, *, seed: int,
                device: torch.device | str = "cpu") -> Agent:
    """Build the agent of ``cfg.algo.name`` for an env with the *unbatched* ``action_spec``.

    Network weights are initialised from ``torch.manual_seed(seed)``; exploration, like every
    TorchRL exploration module, draws from torch's global generator (seeded here, and saved in
    the run's checkpoints).
    """
    algo, net = cfg.algo, cfg.network
    name = Algorithm(getattr(algo.name, "value", algo.name))
    discrete = not action_spec.dtype.is_floating_point
    if discrete != (name is Algorithm.dqn):
        raise ValueError(
            f"algo.name={name.value} needs {'discrete' if name is Algorithm.dqn else 'continuous'} "
            f"actions: set env.world.discrete_actions={name is Algorithm.dqn}"
        )
    torch.manual_seed(seed)
    if name is Algorithm.dqn:
        actor = q_network(obs_dim, action_spec, net, device)
        loss = DQNLoss(actor, delay_value=True, double_dqn=algo.double_dqn,
                       loss_function=algo.loss_function, action_space=action_spec)
        optimizers = {"critic": _adam(loss.value_network_params.values(True, True), algo.critic_lr, cfg)}
        target_critic: TensorDictModuleBase = _DQNTargetCritic(loss)
    elif name in (Algorithm.sac, Algorithm.tqc):
        actor = stochastic_actor(obs_dim, action_spec, net, device)
        if name is Algorithm.sac:
            critic = q_critic(obs_dim, action_spec, net, device)
            loss = SACLoss(actor, critic, num_qvalue_nets=2, loss_function=algo.loss_function,
                           alpha_init=algo.alpha_init, action_spec=action_spec, delay_qvalue=True)
        else:  # SAC's actor and temperature with distributional critics (quantile Huber loss)
            critic = q_critic(obs_dim, action_spec, net, device, atoms=algo.tqc_atoms)
            loss = TQCLoss(actor, critic, num_qvalue_nets=algo.tqc_critics,
                           top_quantiles_to_drop_per_net=algo.tqc_drop, alpha_init=algo.alpha_init,
                           action_spec=action_spec, delay_qvalue=True)
        optimizers = {
            "actor": _adam(loss.actor_network_params.values(True, True), algo.actor_lr, cfg),
            "critic": _adam(loss.qvalue_network_params.values(True, True), algo.critic_lr, cfg),
            "alpha": _adam([loss.log_alpha], algo.alpha_lr, cfg),
        }
        target_critic = TargetCritic(loss)
    else:
        actor = deterministic_actor(obs_dim, action_spec, net, device)
        critic = q_critic(obs_dim, action_spec, net, device)
        if name is Algorithm.ddpg:
            loss = DDPGLoss(actor, critic, loss_function=algo.loss_function, delay_actor=True,
                            delay_value=True)
            critic_params = loss.value_network_params
        else:
            loss = TD3Loss(actor, critic, action_spec=action_spec, num_qvalue_nets=2,
                           policy_noise=algo.policy_noise, noise_clip=algo.noise_clip,
                           loss_function=algo.loss_function)
            critic_params = loss.qvalue_network_params
        optimizers = {
            "actor": _adam(loss.actor_network_params.values(True, True), algo.actor_lr, cfg),
            "critic": _adam(critic_params.values(True, True), algo.critic_lr, cfg),
        }
        target_critic = TargetCritic(loss)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=algo.gamma)

    exploration = make_exploration(cfg, name, action_spec, device=device)
    policy = actor if exploration is None else TensorDictSequential(actor, exploration)
    return Agent(name, actor, policy, exploration, loss, optimizers, target_critic)


def critic_atoms(algo) -> int:
    """The outputs of each of the algorithm's critics: TQC's return atoms, else 1."""
    return int(algo.tqc_atoms) if Algorithm(getattr(algo.name, "value", algo.name)) is Algorithm.tqc else 1


def make_exploration(cfg: TrainConfig, name: Algorithm, action_spec: TensorSpec, *,
                 device) -> MixedExploration | None:
    """The exploration module: mixed (paper) if the trick is on, else the algorithm's own.

    eps-greedy branch: on with ``tricks.mixed_exploration`` or ``algo.epsilon_greedy`` (DQN).
    Noise branch: ``algo.exploration_noise=ou`` (the paper's OU) or ``gaussian`` (white,
    ``exploration.gaussian_sigma``) for DDPG and TD3. SAC explores by sampling.
    """
    e = cfg.exploration
    use_eps = cfg.tricks.mixed_exploration or cfg.algo.epsilon_greedy
    noise = Noise(getattr(cfg.algo.exploration_noise, "value", cfg.algo.exploration_noise))
    use_ou = noise in (Noise.ou, Noise.gaussian) and action_spec.dtype.is_floating_point
    if not use_eps and not use_ou:
        return None
    return MixedExploration(
        action_spec,
        eps_init=e.eps_init if use_eps else 0.0,
        eps_min=e.eps_min if use_eps else 0.0,
        eps_lr=e.eps_lr, eps_grad=e.eps_grad,
        ou_mu=e.ou_mu, ou_theta=e.ou_theta, ou_sigma=e.ou_sigma, ou_dt=e.ou_dt,
        ou_enabled=use_ou, noise="gaussian" if noise is Noise.gaussian else "ou",
        gaussian_sigma=e.gaussian_sigma, device=device,
    )
