"""The loss of each algorithm as one call on a mini-batch: ``objective(batch, policy)``.

An objective returns ``(total_loss, {name: detached value})``; :class:`~uav_torchrl.trainers.Update`
back-propagates the total once. Objectives take the parameters *of the TorchRL loss module*
(``loss.actor_network_params``, ``loss.target_value_network_params``, ...), so checkpoints,
``SoftUpdate`` and anything else that reads the loss keep working. :func:`make_objective` picks:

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
from collections.abc import Callable, Mapping, Sequence

import torch
import torch.nn.functional as F
from tensordict.utils import NestedKey, unravel_key
from torchrl.modules import TanhModule, TanhNormal
from torchrl.objectives import DDPGLoss, SACLoss, TD3Loss

from uav_torchrl.errors import first_line
from uav_torchrl.modules.teacher_mix import TEACHER_KEY
from uav_torchrl.modules.tensor_net import _TensorNet, _Unsupported
from uav_torchrl.trainers.loss_module_objective import LossModuleObjective
from uav_torchrl.trainers.nstep import STEPS_KEY

__all__ = [
    "make_objective",
    "DDPGObjective",
    "TD3Objective",
    "SACObjective",
    "LossModuleObjective",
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
    #: weight of the Q-filtered behaviour cloning of the teacher's rows (see :func:`make_objective`)
    bc_weight = 0.0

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

    def _with_cloning(self, loss_actor: torch.Tensor, q_of, batch: Batch, o: torch.Tensor,
                      a: torch.Tensor) -> torch.Tensor:
        """``loss_actor`` + ``bc_weight`` x the Q-filtered behaviour cloning of the teacher's
        rows: the mean of ``||mu(s) - a||^2`` over the rows a teacher flew (``TEACHER_KEY``)
        where the critic values the teacher's action above the actor's, ``Q(s, a) > Q(s, mu(s))``
        (Nair et al. 2018), so a teacher the critic finds worse is not copied."""
        if not self.bc_weight:
            return loss_actor
        mine = self.actor(**{self._obs: o})
        with torch.no_grad():
            keep = batch[TEACHER_KEY].view(-1).float()
            keep = keep * (q_of(a) > q_of(mine)).view(-1).float()
        cloning = ((mine - a).pow(2).sum(-1) * keep).sum() / keep.sum().clamp_min(1.0)
        return loss_actor + self.bc_weight * cloning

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
        if self.bc_weight:
            keys.append(TEACHER_KEY)
        missing = [k for k in keys if k not in available]
        if missing:
            raise KeyError(f"the replay stores {list(available)}, the objective needs {missing}")
        return keys

    def _target(self, batch: Batch, next_value: torch.Tensor) -> torch.Tensor:
        """TD(0) target ``r + gamma (1 - terminated) V'(s')``, as ``td0_return_estimate``; with
        ``steps_to_next_obs`` (an n-step batch, :mod:`~uav_torchrl.trainers.nstep`) the discount
        is ``gamma ** steps_to_next_obs``, as TorchRL's TD(0) estimator makes it."""
        terminated = batch.get(self.terminated_key)
        if terminated is None:
            terminated = batch[self.done_key]
        not_terminated = (~terminated).int()
        steps = batch.get(STEPS_KEY)
        gamma = self.gamma if steps is None else self.gamma ** steps.view_as(not_terminated)
        return batch[self.reward_key] + gamma * not_terminated * next_value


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
        q_of = lambda act: self.critic_detached(**{ko: o, ka: act})  # noqa: E731
        loss_actor = self._actor_loss(q_of, o)
        out["loss_actor"] = loss_actor.detach()
        return self._with_cloning(loss_actor, q_of, batch, o, a) + loss_value, out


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
        q_of = lambda act: self.critic_detached(**{ko: o, ka: act})  # noqa: E731
        loss_actor = self._actor_loss(q_of, o)
        out["loss_actor"] = loss_actor.detach()
        return self._with_cloning(loss_actor, q_of, batch, o, a) + loss_q, out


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
        if getattr(loss, "value_network_params", None) is not None:  # None without a V network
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


def make_objective(loss: torch.nn.Module, *, fast: bool = True, actor_logit_penalty: float = 0.0,
                   bc_weight: float = 0.0):
    """The objective of ``loss``: the tensor-level one for DDPG / TD3 where possible, else generic.

    ``actor_logit_penalty`` (``lambda >= 0``, DDPG / TD3 only) adds ``lambda * mean(u^2)`` to
    the actor loss, ``u`` the actor's pre-tanh outputs: it keeps the tanh squashing out of
    saturation, where the actor's gradient vanishes and a deterministic policy cannot leave
    the action bound it sits on (docs/modelling-choices.md).

    ``bc_weight`` (``>= 0``, DDPG / TD3 only) adds ``bc_weight`` x the Q-filtered behaviour
    cloning of the rows a teacher flew (a boolean ``TEACHER_KEY`` entry of the batch, as
    :class:`~uav_torchrl.modules.TeacherMix` writes it) to the actor loss.
    """
    if not (actor_logit_penalty >= 0.0 and math.isfinite(actor_logit_penalty)):
        raise ValueError(f"actor_logit_penalty={actor_logit_penalty!r}: expected a finite number >= 0")
    if not (bc_weight >= 0.0 and math.isfinite(bc_weight)):
        raise ValueError(f"bc_weight={bc_weight!r}: expected a finite number >= 0")
    objective = None
    if fast:
        try:
            if type(loss) is DDPGLoss:
                objective = DDPGObjective(loss)
            elif type(loss) is TD3Loss:
                objective = TD3Objective(loss)
            elif type(loss) is SACLoss and not actor_logit_penalty and not bc_weight:
                objective = SACObjective(loss)
        except _Unsupported:
            objective = None
    if objective is None:
        if actor_logit_penalty:
            raise ValueError(f"actor_logit_penalty={actor_logit_penalty!r} is supported by the "
                             f"DDPG / TD3 objectives only, not {type(loss).__name__}")
        if bc_weight:
            raise ValueError(f"bc_weight={bc_weight!r} is supported by the DDPG / TD3 objectives "
                             f"only, not {type(loss).__name__}")
        return LossModuleObjective(loss)
    objective._set_logit_penalty(loss.actor_network, actor_logit_penalty)
    objective.bc_weight = float(bc_weight)
    return objective
