"""Actor, critic and Q-network builders (paper Section 4.1 network shapes).

Every builder takes the env's *unbatched* specs (see the TorchRL notes: batched specs break
TD3Loss and SACLoss) and the :class:`~uav_torchrl.pipeline.schema.NetworkConf`.
"""

from __future__ import annotations

from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import (
    MLP,
    NormalParamExtractor,
    ProbabilisticActor,
    QValueActor,
    TanhModule,
    TanhNormal,
    ValueOperator,
)

__all__ = ["ACTIVATIONS", "deterministic_actor", "q_critic", "stochastic_actor", "q_network"]

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}

OBS_KEY = "observation"
ACTION_KEY = "action"


def _mlp(in_features: int, out_features: int, network, device, layer_norm: bool = False) -> MLP:
    name = getattr(network.activation, "value", network.activation)
    # LayerNorm after each hidden Linear, before its activation (TorchRL MLP's order)
    norm = ({"norm_class": nn.LayerNorm, "norm_kwargs": [{"normalized_shape": w} for w in network.hidden]}
            if layer_norm else {})
    return MLP(in_features=in_features, out_features=out_features, num_cells=list(network.hidden),
               activation_class=ACTIVATIONS[name], device=device, **norm)


def deterministic_actor(obs_dim: int, action_spec: TensorSpec, network, device=None) -> TensorDictSequential:
    """mu(s): ``[*, obs_dim] -> [*, act_dim]`` inside the action bounds (tanh squashing).

    Shape ``obs_dim x hidden x act_dim`` (paper: 38 x 100 x 100 x 2). Keys:
    ``observation -> action``. With ``network.actor_layer_norm`` each hidden layer is
    normalised (LayerNorm) before its activation.
    """
    act_dim = action_spec.shape[-1]
    net = TensorDictModule(_mlp(obs_dim, act_dim, network, device, network.actor_layer_norm),
                           in_keys=[OBS_KEY], out_keys=["action_logits"])
    squash = TanhModule(in_keys=["action_logits"], out_keys=[ACTION_KEY], spec=action_spec)
    return TensorDictSequential(net, squash)


def q_critic(obs_dim: int, action_spec: TensorSpec, network, device=None, atoms: int = 1) -> ValueOperator:
    """Q(s, a): ``[*, obs_dim + act_dim] -> [*, atoms]`` (paper: 40 x 100 x 100 x 1; TQC's
    distributional critic: ``atoms`` return quantiles).

    Keys: ``(observation, action) -> state_action_value``. With ``network.critic_layer_norm``
    each hidden layer is normalised (LayerNorm) before its activation.
    """
    act_dim = action_spec.shape[-1]
    return ValueOperator(_mlp(obs_dim + act_dim, atoms, network, device, network.critic_layer_norm),
                         in_keys=[OBS_KEY, ACTION_KEY])


def stochastic_actor(obs_dim: int, action_spec: TensorSpec, network, device=None) -> ProbabilisticActor:
    """SAC's tanh-Gaussian policy over the action bounds. Keys: ``observation -> action``
    (``network.actor_layer_norm`` as for :func:`deterministic_actor`)."""
    act_dim = action_spec.shape[-1]
    net = nn.Sequential(_mlp(obs_dim, 2 * act_dim, network, device, network.actor_layer_norm),
                        NormalParamExtractor())
    module = TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=False,
        default_interaction_type="random",
    )


def q_network(obs_dim: int, action_spec: TensorSpec, network, device=None) -> QValueActor:
    """DQN's Q(s, .): ``[*, obs_dim] -> [*, n]`` with greedy action selection (categorical)."""
    n = int(action_spec.space.n)
    return QValueActor(_mlp(obs_dim, n, network, device), in_keys=[OBS_KEY], spec=action_spec,
                       action_space="categorical")


