"""One off-policy update shared by every algorithm and mode: sample, loss, backward, step, target.

:class:`Update` is the learner's inner loop. One call of :meth:`Update.step` makes one gradient
update:

1. a mini-batch (``{key: tensor}`` rows of a :class:`~uav_torchrl.trainers.TransitionReplay`,
   whose indices were drawn on the device for the whole burst at once);
2. the *objective*: the loss terms of the algorithm, summed once (the keys are known once);
3. one ``backward`` of that sum;
4. the optimiser steps (fused Adam where the optimiser is fused); TD3's delayed policy update
   steps the actor optimiser every ``policy_delay`` updates, and on the other updates the
   actor loss is not even computed;
5. one ``zero_grad`` (gradients set to ``None``);
6. every ``target_update_interval`` updates, the soft target update
   ``theta' <- theta' + tau (theta - theta')`` as one ``torch._foreach_lerp_`` over all the
   target tensors.

Loss values accumulate on the device; :meth:`Update.run` returns them for the whole burst and
the caller reads them once. Nothing in a step synchronises with the host.

Objectives take the parameters *of the TorchRL loss module* (``loss.actor_network_params``,
``loss.target_value_network_params``, ...), so checkpoints, ``SoftUpdate`` and anything else
that reads the loss keep working. :func:`make_objective` picks:

- :class:`DDPGObjective` / :class:`TD3Objective` for ``DDPGLoss`` / ``TD3Loss`` over plain
  networks (``TensorDictModule`` / ``TensorDictSequential`` / ``TanhModule`` chains), and
  :class:`SACObjective` for ``SACLoss`` (v2) with a ``TanhNormal`` ``ProbabilisticActor``: the
  same mathematics as TorchRL's loss, evaluated on tensors without TensorDict traffic (the
  equality with the stock path is a test, ``tests/test_update.py``, and the compiled one
  ``tests/test_update_compile.py``);
- :class:`LossModuleObjective` for every other loss (``DQNLoss``, custom ones):
  the TorchRL loss module itself on a TensorDict built from the mini-batch.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.modules import TanhModule, TanhNormal
from torchrl.objectives import DDPGLoss, SACLoss, TD3Loss
from torchrl.objectives.utils import TargetNetUpdater

from uav_torchrl.compiler import compiler_available
from uav_torchrl.errors import first_line
from uav_torchrl.modules.tensor_net import _TensorNet, _Unsupported
from uav_torchrl.trainers.replay import TransitionReplay

__all__ = [
    "Update",
    "make_objective",
    "DDPGObjective",
    "TD3Objective",
    "SACObjective",
    "LossModuleObjective",
    "target_pairs",
]

Batch = Mapping[NestedKey, torch.Tensor]
log = logging.getLogger(__name__)


# --------------------------------------------------------------- networks on tensors
# (uav_torchrl.modules.tensor_net: shared with the adversarial attack)


def _arg(key: NestedKey) -> str:
    """The keyword a network input ``key`` (unravelled: ``("obs",)`` is ``"obs"``) is passed as."""
    if not isinstance(key, str):
        raise _Unsupported(f"nested network input key {key!r}")
    return key


def _td0(loss) -> torch.Tensor:
    """gamma of the loss's TD(0) estimator; other estimators use the generic objective."""
    from torchrl.objectives.value import TD0Estimator

    est = loss.value_estimator
    if type(est) is not TD0Estimator or getattr(est, "average_rewards", False):
        raise _Unsupported(f"value estimator {type(est).__name__} (only plain TD(0) is fused)")
    return est.gamma


def _distance(loss_function: str) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    fns = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}
    if loss_function not in fns:
        raise _Unsupported(f"loss_function {loss_function!r}")
    fn = fns[loss_function]
    return lambda a, b: fn(a, b, reduction="none")


def _stacked(nets: Sequence[_TensorNet], **inputs: torch.Tensor) -> torch.Tensor:
    """``[n, N, 1]``: each of the ``n`` (twin) critics on the same inputs."""
    return torch.stack([net(**inputs) for net in nets])


class _FastObjective:
    """Shared key handling of the tensor-level DDPG and TD3 objectives."""

    wants_tensordict = False
    #: ``lambda`` of the actor's pre-activation penalty (see :func:`make_objective`).
    logit_penalty = 0.0
    #: whether :meth:`compile` put the loss under ``torch.compile``
    compiled = False

    @property
    def _core(self) -> Callable:
        return self.__dict__.get("_compiled_loss") or self._loss

    def compile(self) -> None:
        """Evaluate the loss (forward and backward graphs) through ``torch.compile``.

        Inductor reorders float32 arithmetic, so losses and gradients agree with the eager
        ones to rounding, not bit for bit (``tests/test_update_compile.py`` holds the
        parameters after 30 updates within 1e-5 absolute). If compiling fails on the first
        call, a warning is logged and the loss runs eagerly from then on.
        """
        compiled = torch.compile(self._loss, fullgraph=True, dynamic=False)

        def guarded(*args):
            try:
                return compiled(*args)
            except Exception as err:  # noqa: BLE001 - any compiler failure: warn, go eager
                log.warning("Update: torch.compile of the %s failed (%s); running eagerly",
                            type(self).__name__, first_line(err))
                self.__dict__.pop("_compiled_loss", None)
                self.compiled = False
                return self._loss(*args)

        self.__dict__["_compiled_loss"] = guarded
        self.compiled = True

    def _set_logit_penalty(self, actor: torch.nn.Module, coef: float) -> None:
        if not coef:
            return
        squash = [m for m in getattr(actor, "module", []) if isinstance(m, TanhModule)]
        if len(squash) != 1:
            raise ValueError(f"actor_logit_penalty={coef!r} needs an actor squashed by one "
                             f"TanhModule, got {type(actor).__name__}")
        self.logit_key = squash[0].in_keys[0]
        self.logit_penalty = float(coef)

    def _actor_loss(self, q_of, o: torch.Tensor) -> torch.Tensor:
        """``-Q(s, mu(s))`` (+ ``lambda * mean(u^2)`` over the pre-tanh outputs ``u``)."""
        if not self.logit_penalty:
            return (-q_of(self.actor(**{self._obs: o})).squeeze(-1)).mean()
        out = self.actor.all_outputs(**{self._obs: o})
        loss = (-q_of(out[self.action_key]).squeeze(-1)).mean()
        return loss + self.logit_penalty * out[self.logit_key].pow(2).mean()

    def _keys(self, loss, actor: torch.nn.Module, critic: torch.nn.Module, *,
              actor_writes_action: bool = True) -> None:
        if getattr(loss, "reduction", "mean") != "mean":
            raise _Unsupported(f"reduction={loss.reduction!r}")
        if len(actor.in_keys) != 1:
            raise _Unsupported(f"actor in_keys {actor.in_keys}")
        self.obs_key = actor.in_keys[0]
        self.action_key = unravel_key(getattr(loss.tensor_keys, "action", "action"))
        self._obs, self._act = _arg(self.obs_key), _arg(self.action_key)
        if list(critic.in_keys) != [self.obs_key, self.action_key]:
            raise _Unsupported(f"critic in_keys {critic.in_keys}")
        keys = loss.tensor_keys
        self.reward_key = ("next", keys.reward)
        self.terminated_key = ("next", keys.terminated)
        self.done_key = ("next", keys.done)
        self.next_obs_key = ("next", self.obs_key)
        self.value_key = keys.state_action_value
        if actor_writes_action and self.action_key not in actor.out_keys:
            raise _Unsupported(f"actor out_keys {actor.out_keys} lack {self.action_key!r}")
        self.distance = _distance(loss.loss_function)
        self.gamma = _td0(loss)

    def select_keys(self, available: Sequence[NestedKey]) -> list[NestedKey]:
        """The entries this objective reads, of those stored (``done`` only without ``terminated``)."""
        keys = [self.obs_key, self.action_key, self.next_obs_key, self.reward_key]
        keys.append(self.terminated_key if self.terminated_key in available else self.done_key)
        missing = [k for k in keys if k not in available]
        if missing:
            raise KeyError(f"the replay stores {list(available)}, the objective needs {missing}")
        return keys

    def _target(self, batch: Batch, next_value: torch.Tensor) -> torch.Tensor:
        """TD(0) target ``r + gamma (1 - terminated) V'(s')``, as ``td0_return_estimate``."""
        terminated = batch.get(self.terminated_key)
        if terminated is None:
            terminated = batch[self.done_key]
        not_terminated = (~terminated).int()
        return batch[self.reward_key] + self.gamma * not_terminated * next_value


class DDPGObjective(_FastObjective):
    """``DDPGLoss`` on tensors: ``loss_value`` = l(Q(s, a), r + gamma (1 - term) Q'(s', mu'(s'))),
    ``loss_actor`` = -Q(s, mu(s)) with the critic detached; both means over the batch ``[N]``.
    """

    metric_names = ("loss_actor", "loss_value")

    def __init__(self, loss: DDPGLoss) -> None:
        self._keys(loss, loss.actor_network, loss.value_network)
        v = self.value_key
        self.actor = _TensorNet(loss.actor_network, None, self.action_key)
        self.critic = _TensorNet(loss.value_network, None, v)
        self.critic_detached = _TensorNet(loss.value_network, loss.value_network_params.detach(), v)
        self.target_actor = _TensorNet(loss.actor_network, loss.target_actor_network_params,
                                       self.action_key)
        self.target_critic = _TensorNet(loss.value_network, loss.target_value_network_params, v)

    def __call__(self, batch: Batch, policy: bool = True) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return self._core(batch, policy)

    def _loss(self, batch: Batch, policy: bool = True) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        o, a, o2 = batch[self.obs_key], batch[self.action_key], batch[self.next_obs_key]
        ko, ka = self._obs, self._act
        with torch.no_grad():
            a2 = self.target_actor(**{ko: o2})
            target = self._target(batch, self.target_critic(**{ko: o2, ka: a2})).squeeze(-1)
        pred = self.critic(**{ko: o, ka: a}).squeeze(-1)
        loss_value = self.distance(pred, target).mean()
        out = {"loss_value": loss_value.detach()}
        if not policy:
            return loss_value, out
        loss_actor = self._actor_loss(lambda act: self.critic_detached(**{ko: o, ka: act}), o)
        out["loss_actor"] = loss_actor.detach()
        return loss_actor + loss_value, out


class TD3Objective(_FastObjective):
    """``TD3Loss`` on tensors: twin critics, target policy smoothing, clipped double Q.

    ``loss_qvalue`` = sum_i l(Q_i(s, a), r + gamma (1 - term) min_i Q'_i(s', clip(mu'(s') + eps)))
    with eps = clip(N(0, policy_noise^2), +-noise_clip) drawn from the global RNG as TorchRL
    does; ``loss_actor`` = -Q_1(s, mu(s)), critic detached, computed on policy updates only.
    """

    metric_names = ("loss_actor", "loss_qvalue")

    def __init__(self, loss: TD3Loss) -> None:
        self._keys(loss, loss.actor_network, loss.qvalue_network)
        v, act = self.value_key, self.action_key
        n = loss.num_qvalue_nets
        q, qt = loss.qvalue_network_params, loss.target_qvalue_network_params
        self.actor = _TensorNet(loss.actor_network, None, act)
        self.target_actor = _TensorNet(loss.actor_network, loss.target_actor_network_params, act)
        self.critics = [_TensorNet(loss.qvalue_network, q[i], v) for i in range(n)]
        self.target_critics = [_TensorNet(loss.qvalue_network, qt[i], v) for i in range(n)]
        self.critic_detached = _TensorNet(loss.qvalue_network, q[0].detach(), v)
        self.policy_noise, self.noise_clip = loss.policy_noise, loss.noise_clip
        self.min_action, self.max_action = loss.min_action, loss.max_action

    def __call__(self, batch: Batch, policy: bool = True) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        # drawn outside the (possibly compiled) loss: Inductor's own RNG would change the stream
        noise = torch.randn_like(batch[self.action_key])
        return self._core(batch, noise, policy)

    def _loss(self, batch: Batch, noise: torch.Tensor, policy: bool = True
              ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        o, a, o2 = batch[self.obs_key], batch[self.action_key], batch[self.next_obs_key]
        ko, ka = self._obs, self._act
        noise = (noise * self.policy_noise).clamp(-self.noise_clip, self.noise_clip)
        with torch.no_grad():
            a2 = (self.target_actor(**{ko: o2}) + noise).clamp(self.min_action, self.max_action)
            q2 = _stacked(self.target_critics, **{ko: o2, ka: a2}).squeeze(-1)
            target = self._target(batch, q2.min(0)[0].unsqueeze(-1)).squeeze(-1)
        pred = _stacked(self.critics, **{ko: o, ka: a}).squeeze(-1)
        loss_q = self.distance(pred, target.expand_as(pred)).sum(0).mean()
        out = {"loss_qvalue": loss_q.detach()}
        if not policy:
            return loss_q, out
        loss_actor = self._actor_loss(lambda act: self.critic_detached(**{ko: o, ka: act}), o)
        out["loss_actor"] = loss_actor.detach()
        return loss_actor + loss_q, out


class SACObjective(_FastObjective):
    """``SACLoss`` (version 2: twin Q-networks, no V-network) on tensors.

    With ``pi`` the tanh-Gaussian actor (``TanhNormal`` over the action bounds), ``alpha =
    exp(log_alpha)`` (no gradient) and ``a' ~ pi(s')`` drawn with the *online* actor, as
    TorchRL does:

    - ``loss_qvalue`` = sum_i l(Q_i(s, a), r + gamma (1 - term) min_i [Q'_i(s', a') - alpha log pi(a'|s')]);
    - ``loss_actor`` = alpha log pi(a~|s) - min_i Q_i(s, a~), ``a~ ~ pi(s)`` reparameterised, the
      critics detached;
    - ``loss_alpha`` = -log_alpha (log pi(a~|s) + target_entropy), the log-prob detached.

    Means over the batch ``[N]``. The two standard-normal draws ``[N, act_dim]`` come from the
    global generator in TorchRL's order (next state first, then the current state) and outside
    the (possibly compiled) loss; the squashing and the log-density are TorchRL's own
    ``TanhNormal`` transforms, so with the same seed the losses equal ``SACLoss``'s.
    """

    metric_names = ("loss_actor", "loss_qvalue", "loss_alpha")

    def __init__(self, loss: SACLoss) -> None:
        if loss._version != 2:
            raise _Unsupported("SACLoss with a value network (version 1)")
        if loss.skip_done_states:
            raise _Unsupported("SACLoss(skip_done_states=True)")
        steps = list(loss.actor_network.module)
        net, head = steps[0], steps[-1]
        if (len(steps) != 2 or head.distribution_class is not TanhNormal
                or list(head.in_keys) != ["loc", "scale"] or list(net.out_keys) != ["loc", "scale"]):
            raise _Unsupported("SAC actor: only a TanhNormal ProbabilisticActor over one "
                               "(loc, scale) network is fused")
        # the actor network (loc, scale) reads the observation; the head writes the action
        self._keys(loss, net, loss.qvalue_network, actor_writes_action=False)
        v = self.value_key
        n = loss.num_qvalue_nets
        q, qt = loss.qvalue_network_params, loss.target_qvalue_network_params
        # loss.actor_network_params holds the actor module's own parameters
        self.dist_net = _TensorNet(net, None, "loc")
        self.dist_kwargs = dict(head.distribution_kwargs)  # low / high: the action bounds
        self.critics = [_TensorNet(loss.qvalue_network, q[i], v) for i in range(n)]
        self.critics_detached = [_TensorNet(loss.qvalue_network, q[i].detach(), v) for i in range(n)]
        self.target_critics = [_TensorNet(loss.qvalue_network, qt[i], v) for i in range(n)]
        self.log_alpha = loss.log_alpha
        self.min_log_alpha, self.max_log_alpha = loss.min_log_alpha, loss.max_log_alpha  # or None
        self.target_entropy = loss.target_entropy

    def _alpha(self) -> torch.Tensor:
        if self.min_log_alpha is not None or self.max_log_alpha is not None:
            self.log_alpha.data.clamp_(self.min_log_alpha, self.max_log_alpha)
        return self.log_alpha.detach().exp()

    def _sample(self, o: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(a, log pi(a|s))``, ``[N, act_dim]`` and ``[N]``, for the preimage ``loc + scale eps``.

        As ``TanhNormal.rsample_and_log_prob``: the log-density is scored on the pre-tanh
        value itself, not recovered from the squashed action.
        """
        out = self.dist_net.all_outputs(**{self._obs: o})
        dist = TanhNormal(out["loc"], out["scale"], **self.dist_kwargs)
        normal = dist.base_dist.base_dist  # Independent(Normal(loc, scale), 1)
        preimage = normal.loc + eps * normal.scale
        transform = dist.transforms[0]
        action = transform(preimage)
        log_prob = dist.base_dist.log_prob(preimage) - transform.log_abs_det_jacobian(
            preimage, action).sum(-1)
        return action, log_prob

    def __call__(self, batch: Batch, policy: bool = True) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        # drawn outside the (possibly compiled) loss, in SACLoss's order: a' ~ pi(s'), then a~ ~ pi(s)
        shape = batch[self.action_key].shape
        eps_next = torch.randn(shape, dtype=batch[self.obs_key].dtype, device=batch[self.obs_key].device)
        eps = torch.randn_like(eps_next) if policy else None
        return self._core(batch, eps_next, eps, policy)

    def _loss(self, batch: Batch, eps_next: torch.Tensor, eps: torch.Tensor | None,
              policy: bool = True) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        o, a, o2 = batch[self.obs_key], batch[self.action_key], batch[self.next_obs_key]
        ko, ka = self._obs, self._act
        alpha = self._alpha()
        with torch.no_grad():
            a2, logp2 = self._sample(o2, eps_next)
            q2 = _stacked(self.target_critics, **{ko: o2, ka: a2})
            v2 = (q2 - alpha * logp2.unsqueeze(-1)).min(0)[0]
            target = self._target(batch, v2).squeeze(-1)
        pred = _stacked(self.critics, **{ko: o, ka: a}).squeeze(-1)
        loss_q = self.distance(pred, target.expand_as(pred)).sum(0).mean()
        out = {"loss_qvalue": loss_q.detach()}
        if not policy:
            return loss_q, out
        a_new, logp = self._sample(o, eps)
        q_new = _stacked(self.critics_detached, **{ko: o, ka: a_new})
        loss_actor = (alpha * logp - q_new.min(0)[0].squeeze(-1)).mean()
        loss_alpha = (-self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        out["loss_actor"] = loss_actor.detach()
        out["loss_alpha"] = loss_alpha.detach()
        return loss_actor + loss_q + loss_alpha, out


class LossModuleObjective:
    """Any TorchRL loss module (``SACLoss``, ``DQNLoss``, ...) on a TensorDict mini-batch.

    The sum of the ``"loss*"`` entries is back-propagated; the keys are found once, at the
    first call. On updates that are not policy updates (``policy_delay > 1``) the entries of
    ``policy_loss_keys`` are left out of the sum (no gradient is computed for them), and for
    ``TD3Loss`` / ``DDPGLoss`` only the critic's loss is computed.
    """

    wants_tensordict = True

    def __init__(self, loss: torch.nn.Module, policy_loss_keys: Sequence[str] = ("loss_actor",)) -> None:
        self.loss = loss
        self.policy_loss_keys = tuple(policy_loss_keys)
        self.loss_keys: tuple[str, ...] | None = None
        self._critic_only = None
        if isinstance(loss, TD3Loss):
            self._critic_only = ("loss_qvalue", loss.value_loss)
        elif isinstance(loss, DDPGLoss):
            self._critic_only = ("loss_value", loss.loss_value)

    @property
    def metric_names(self) -> tuple[str, ...]:
        return self.loss_keys or ()

    def __call__(self, batch: TensorDictBase, policy: bool = True) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if not policy and self._critic_only is not None:
            key, fn = self._critic_only
            value = fn(batch)[0]
            return value, {key: value.detach()}
        out = self.loss(batch)
        if self.loss_keys is None:
            keys = tuple(k for k in out.keys() if isinstance(k, str) and k.startswith("loss"))
            if not keys:
                raise RuntimeError(f"the loss module returned no 'loss*' entry: {list(out.keys())}")
            self.loss_keys = keys
        keys = self.loss_keys if policy else tuple(
            k for k in self.loss_keys if k not in self.policy_loss_keys)
        values = [out.get(k) for k in keys]
        total = values[0]
        for v in values[1:]:
            total = total + v
        return total, {k: v.detach() for k, v in zip(keys, values)}


def make_objective(loss: torch.nn.Module, *, fast: bool = True, actor_logit_penalty: float = 0.0):
    """The objective of ``loss``: the tensor-level one for DDPG / TD3 where possible, else generic.

    ``actor_logit_penalty`` (``lambda >= 0``, DDPG / TD3 only) adds ``lambda * mean(u^2)`` to
    the actor loss, ``u`` the actor's pre-tanh outputs: it keeps the tanh squashing out of
    saturation, where the actor's gradient vanishes and a deterministic policy cannot leave
    the action bound it sits on (docs/modelling-choices.md).
    """
    if not (actor_logit_penalty >= 0.0 and math.isfinite(actor_logit_penalty)):
        raise ValueError(f"actor_logit_penalty={actor_logit_penalty!r}: expected a finite number >= 0")
    objective = None
    if fast:
        try:
            if type(loss) is DDPGLoss:
                objective = DDPGObjective(loss)
            elif type(loss) is TD3Loss:
                objective = TD3Objective(loss)
            elif type(loss) is SACLoss and not actor_logit_penalty:
                objective = SACObjective(loss)
        except _Unsupported:
            objective = None
    if objective is None:
        if actor_logit_penalty:
            raise ValueError(f"actor_logit_penalty={actor_logit_penalty!r} is supported by the "
                             f"DDPG / TD3 objectives only, not {type(loss).__name__}")
        return LossModuleObjective(loss)
    objective._set_logit_penalty(loss.actor_network, actor_logit_penalty)
    return objective


# ----------------------------------------------------------------- target networks
def target_pairs(loss: torch.nn.Module) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``(targets, sources)``: the loss's target tensors and their online parameters.

    Pairs ``target_<name>_params`` with ``<name>_params`` as TorchRL's ``TargetNetUpdater``
    does, keeping the trainable leaves that have a distinct target (buffers such as action
    bounds are skipped).
    """
    targets, sources = [], []
    for name, child in loss.named_children():
        if not (name.startswith("target_") and name.endswith("_params")):
            continue
        source = getattr(loss, name[len("target_"):])
        for key, p in source.items(True, True):
            t = child.get(key)
            if p.requires_grad and not t.is_set_to(p.data):
                targets.append(t.data)
                sources.append(p.data)
    return targets, sources


def _own_targets(loss: torch.nn.Module) -> None:
    """Tell the loss its targets are updated (as TorchRL's ``TargetNetUpdater`` does), which
    silences its "no target network updater" warning."""
    for k in getattr(loss, "_has_update_associated", {}):
        loss._has_update_associated[k] = True


def _compiler_works(device) -> bool:
    return compiler_available(device if device is not None else "cpu")


# ------------------------------------------------------------------------ optimisers
def _step_hooks(opt: torch.optim.Optimizer) -> bool:
    from torch.optim import optimizer as _optimizer

    return bool(opt._optimizer_step_pre_hooks or opt._optimizer_step_post_hooks
                or _optimizer._global_optimizer_pre_hooks or _optimizer._global_optimizer_post_hooks)


class _FusedAdamStep:
    """``opt.step()`` of a fused ``torch.optim.Adam``, minus its per-call Python bookkeeping.

    ``Adam.step`` spends ~0.25 ms per call re-collecting its state lists before the one
    ``torch._fused_adam_`` kernel does the arithmetic; for the paper's small networks that is
    as long as the arithmetic. The lists are collected once per burst (:meth:`refresh`) and
    the same kernel is called with the group's current hyper-parameters. ``opt.step()`` is
    used instead whenever it would do more: before the state exists, when step hooks are
    registered, when a gradient is missing.
    """

    def __init__(self, opt: torch.optim.Optimizer) -> None:
        self.opt = opt
        self.groups: list | None = None

    @staticmethod
    def supports(opt: torch.optim.Optimizer) -> bool:
        return type(opt) is torch.optim.Adam and all(
            g.get("fused") and not g.get("differentiable") and not g.get("decoupled_weight_decay")
            for g in opt.param_groups)

    def refresh(self) -> None:
        groups = []
        for g in self.opt.param_groups:
            # tensors that never get a gradient (e.g. action bounds listed with the actor's
            # parameters) are skipped by Adam.step and here alike
            params = [p for p in g["params"] if p.requires_grad]
            states = [self.opt.state.get(p) for p in params]
            if not all(states) or _step_hooks(self.opt):
                self.groups = None
                return
            devices = {(p.device, p.dtype) for p in params}
            if len(devices) != 1:
                self.groups = None
                return
            groups.append((g, params, [s["exp_avg"] for s in states],
                           [s["exp_avg_sq"] for s in states],
                           [s["max_exp_avg_sq"] for s in states] if g["amsgrad"] else [],
                           [s["step"] for s in states]))
        self.groups = groups

    def step(self) -> None:
        if self.groups is None:
            self.opt.step()
            return
        for g, params, exp_avgs, exp_avg_sqs, max_sqs, steps in self.groups:
            grads = [p.grad for p in params]
            if any(x is None for x in grads):
                self.opt.step()
                return
        for g, params, exp_avgs, exp_avg_sqs, max_sqs, steps in self.groups:
            beta1, beta2 = g["betas"]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(params, [p.grad for p in params], exp_avgs, exp_avg_sqs, max_sqs,
                               steps, amsgrad=g["amsgrad"], lr=g["lr"], beta1=beta1, beta2=beta2,
                               weight_decay=g["weight_decay"], eps=g["eps"], maximize=g["maximize"])


# --------------------------------------------------------------------------- update
def _as_named(optimizers) -> dict[str, torch.optim.Optimizer]:
    if isinstance(optimizers, torch.optim.Optimizer):
        return {"0": optimizers}
    named = dict(optimizers) if isinstance(optimizers, Mapping) else {
        str(i): o for i, o in enumerate(optimizers)}
    if not named or not all(isinstance(o, torch.optim.Optimizer) for o in named.values()):
        raise ValueError(f"optimizers must be one or more torch optimizers, got {optimizers!r}")
    return named


class Update:
    """The update every mode and algorithm shares (see the module docstring for its steps).

    Args:
        objective: ``objective(batch, policy) -> (total_loss, {name: detached value})``, e.g.
            from :func:`make_objective`; ``policy`` is ``False`` on TD3's critic-only updates.
        optimizers: one optimizer, a sequence, or a mapping name -> optimizer.

    Keyword Args:
        source: where mini-batches come from: a :class:`TransitionReplay` (fast path: indices
            for a whole burst drawn at once on its device and generator) or any TorchRL
            replay buffer with ``sample(batch_size)`` and ``len()``.
        batch_size: mini-batch size ``N``.
        tau: soft-update factor; ``None`` with no ``target_updater``: no target update.
        targets: ``(target_tensors, source_tensors)`` for the soft update (default: from
            ``loss`` with :func:`target_pairs`).
        loss: the TorchRL loss whose targets are soft-updated (when ``targets`` is not given).
        target_updater: a TorchRL ``TargetNetUpdater`` (e.g. ``HardUpdate``) stepped instead.
        target_update_interval: ``K``: the target update follows every ``K``-th update.
        policy_delay: TD3's delayed policy update: the optimizers named in
            ``policy_optimizers`` step on updates ``d, 2d, ...`` only.
        policy_optimizers: names of the optimizers stepped on policy updates only.
        clip_grad_norm: max global gradient norm (``None``: off).
        device: where mini-batches from a TorchRL buffer are moved.
        compile: evaluate the objective through ``torch.compile`` (its forward and backward
            graphs; the optimiser steps and the soft update are single fused / foreach kernels
            already). Only the tensor-level DDPG / TD3 / SAC objectives compile (they have a
            ``compile()`` method); any other objective runs eagerly. :attr:`compiled` tells
            which ran. Where no compiler works, or ``UAV_TORCHRL_COMPILE=0``, it stays eager.
    """

    def __init__(
        self,
        objective: Callable[[Any, bool], tuple[torch.Tensor, dict[str, torch.Tensor]]],
        optimizers,
        *,
        source: Any,
        batch_size: int | None = 256,
        tau: float | None = None,
        targets: tuple[Sequence[torch.Tensor], Sequence[torch.Tensor]] | None = None,
        loss: torch.nn.Module | None = None,
        target_updater: TargetNetUpdater | None = None,
        target_update_interval: int = 1,
        policy_delay: int = 1,
        policy_optimizers: Iterable[str] = ("actor",),
        clip_grad_norm: float | None = None,
        device: torch.device | str | None = None,
        compile: bool = False,
    ) -> None:
        if batch_size is not None and (isinstance(batch_size, bool) or batch_size < 1):
            raise ValueError(f"batch_size must be >= 1 or None, got {batch_size}")
        if isinstance(target_update_interval, bool) or target_update_interval < 1:
            raise ValueError(f"target_update_interval must be >= 1, got {target_update_interval}")
        if tau is not None and not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {tau}")
        if isinstance(policy_delay, bool) or int(policy_delay) != policy_delay or policy_delay < 1:
            raise ValueError(f"policy_delay must be an integer >= 1, got {policy_delay!r}")
        if clip_grad_norm is not None and not clip_grad_norm > 0:
            raise ValueError(f"clip_grad_norm must be > 0 or None, got {clip_grad_norm}")
        self.objective = objective
        self.optimizers = _as_named(optimizers)
        self.params = [p for o in self.optimizers.values() for g in o.param_groups for p in g["params"]]
        if compile and hasattr(objective, "compile") and _compiler_works(
                self.params[0].device if self.params else device):
            objective.compile()
        self._objective_fn = objective
        policy_names = set(policy_optimizers) & set(self.optimizers) if policy_delay > 1 else set()
        steppers = {k: _FusedAdamStep(o) if _FusedAdamStep.supports(o) else o
                    for k, o in self.optimizers.items()}
        self._every = [s for k, s in steppers.items() if k not in policy_names]
        self._all = list(steppers.values())
        self.source = source
        self.batch_size = batch_size
        self.device = device
        self.tau = tau
        self.target_updater = target_updater
        if target_updater is None and tau is not None:
            if targets is None:
                if loss is None:
                    raise ValueError("a soft update (tau) needs the loss module or the targets")
                _own_targets(loss)
                targets = target_pairs(loss)
            self._targets, self._sources = list(targets[0]), list(targets[1])
            if not self._targets:
                raise ValueError("tau is set but the loss has no distinct target parameters")
        else:
            self._targets, self._sources = [], []
        self.target_update_interval = int(target_update_interval)
        self.policy_delay = int(policy_delay)
        self.clip_grad_norm = clip_grad_norm
        self.updates_done = 0
        self.target_updates = 0

    @property
    def compiled(self) -> bool:
        """Whether the objective runs through ``torch.compile`` (see ``compile``)."""
        return bool(getattr(self.objective, "compiled", False))

    @classmethod
    def for_loss(cls, loss: torch.nn.Module, optimizers, *, fast: bool = True,
                 actor_logit_penalty: float = 0.0, **kwargs) -> Update:
        """The update of a TorchRL ``loss`` (objective from :func:`make_objective`)."""
        kwargs.setdefault("loss", loss)
        if kwargs.get("tau") is not None and kwargs.get("target_updater") is None:
            _own_targets(loss)  # before the objective reads the targets
        return cls(make_objective(loss, fast=fast, actor_logit_penalty=actor_logit_penalty),
                   optimizers, **kwargs)

    # ---------------------------------------------------------------- batches
    def _batches(self, n: int) -> Iterable[Any]:
        """``n`` mini-batches; from a :class:`TransitionReplay` all indices are drawn at once."""
        wants_td = getattr(self.objective, "wants_tensordict", True)
        if isinstance(self.source, TransitionReplay):
            select = getattr(self.objective, "select_keys", None)
            keys = select(self.source.keys) if select is not None else None
            index = self.source.sample_indices(self.batch_size, n)
            for i in range(n):
                batch = self.source.gather(index[i], keys)
                yield TensorDict(batch, batch_size=[self.batch_size]) if wants_td else batch
            return
        for _ in range(n):
            batch = (self.source.sample(self.batch_size) if self.batch_size is not None
                     else self.source.sample())
            if self.device is not None:
                batch = batch.to(self.device)
            yield batch

    # ----------------------------------------------------------------- update
    def step(self, batch: Any) -> dict[str, torch.Tensor]:
        """One update on ``batch``; returns the detached loss values (on the device)."""
        u = self.updates_done + 1
        policy = u % self.policy_delay == 0
        total, values = self._objective_fn(batch, policy)
        total.backward()
        if self.clip_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.params, self.clip_grad_norm)
        for opt in self._all if policy else self._every:
            opt.step()
        for p in self.params:
            p.grad = None
        self.updates_done = u
        if u % self.target_update_interval == 0:
            if self._targets:
                torch._foreach_lerp_(self._targets, self._sources, self.tau)
                self.target_updates += 1
            elif self.target_updater is not None:
                self.target_updater.step()
                self.target_updates += 1
        return values

    def run(self, n: int) -> dict[str, torch.Tensor]:
        """``n`` updates on fresh mini-batches; the mean of each loss value over them (on device)."""
        for p in self.params:  # nothing left over from elsewhere leaks into the first update
            p.grad = None
        for stepper in self._all:  # optimiser states may have been created or reloaded
            if isinstance(stepper, _FusedAdamStep):
                stepper.refresh()
        sums: dict[str, torch.Tensor] = {}
        counts: dict[str, int] = {}
        for batch in self._batches(n):
            for k, v in self.step(batch).items():
                if k in sums:
                    sums[k] += v
                else:
                    sums[k] = v.clone()
                counts[k] = counts.get(k, 0) + 1
        return {k: sums[k] / counts[k] for k in sums}

    __call__ = run

    # ------------------------------------------------------------------ state
    def state_dict(self, *, optimizers: bool = True) -> dict[str, Any]:
        state: dict[str, Any] = {"updates_done": self.updates_done,
                                 "target_updates": self.target_updates}
        if optimizers:
            state["optimizers"] = {k: o.state_dict() for k, o in self.optimizers.items()}
            if self.target_updater is not None and hasattr(self.target_updater, "state_dict"):
                state["target_updater"] = self.target_updater.state_dict()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.updates_done = int(state["updates_done"])
        self.target_updates = int(state["target_updates"])
        if "optimizers" in state:
            saved = state["optimizers"]
            if isinstance(saved, Sequence):  # legacy: a list in optimizer order
                saved = dict(zip(self.optimizers, saved))
            if set(saved) != set(self.optimizers):
                raise ValueError(f"the state holds optimizers {sorted(saved)}, this update has "
                                 f"{sorted(self.optimizers)}")
            for k, o in self.optimizers.items():
                o.load_state_dict(saved[k])
        if "target_updater" in state and self.target_updater is not None:
            self.target_updater.load_state_dict(state["target_updater"])
