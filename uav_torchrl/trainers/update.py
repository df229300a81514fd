"""One off-policy update shared by every algorithm and mode: sample, loss, backward, step, target.

:class:`Update` is the learner's inner loop. One call of :meth:`Update.step` makes one gradient
update:

1. a mini-batch (``{key: tensor}`` rows of a :class:`~uav_torchrl.trainers.TransitionReplay`,
   whose indices were drawn on the device for the whole burst at once);
2. the *objective*: the loss terms of the algorithm, summed once (the keys are known once;
   :mod:`uav_torchrl.trainers.objectives`);
3. one ``backward`` of that sum;
4. the optimiser steps (fused Adam where the optimiser is fused,
   :mod:`uav_torchrl.trainers.fused_adam`); TD3's delayed policy update steps the actor
   optimiser every ``policy_delay`` updates, and on the other updates the actor loss is not
   even computed;
5. one ``zero_grad`` (gradients set to ``None``);
6. every ``target_update_interval`` updates, the target networks' update: TorchRL's
   ``SoftUpdate(loss, tau=tau)`` (``theta' <- theta' + tau (theta - theta')``, one foreach
   ``lerp_`` per network) or any other ``TargetNetUpdater`` passed in (``HardUpdate``).

Loss values accumulate on the device; :meth:`Update.run` returns them for the whole burst and
the caller reads them once. Nothing in a step synchronises with the host.
"""
from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule, SoftUpdate
from torchrl.objectives.utils import TargetNetUpdater

from uav_torchrl.compiler import compiler_available
from uav_torchrl.trainers.fused_adam import _FusedAdamStep
from uav_torchrl.trainers.nstep import n_step_batch
from uav_torchrl.trainers.objectives import make_objective
from uav_torchrl.trainers.replay import TransitionReplay

__all__ = ["Update", "soft_update"]


# ----------------------------------------------------------------- target networks
def soft_update(loss: LossModule, tau: float) -> SoftUpdate:
    """TorchRL's ``SoftUpdate`` of ``loss``'s target networks, built before anything reads them.

    Building it tells the loss that its targets have an updater (no "target network updater"
    warning when the objective reads ``loss.target_*_params``) and copies the online parameters
    into the targets (``init_``), which equal them on a freshly built loss. A checkpoint loaded
    after this restores the targets it holds.
    """
    _check_tau(tau)
    with warnings.catch_warnings():
        # TorchRL notes eps = 1 - tau < 0.5 in case eps was meant; tau is what is given here
        warnings.filterwarnings("ignore", message="Found an eps value < 0.5", category=UserWarning)
        return SoftUpdate(loss, tau=tau)


def _check_tau(tau: float | None) -> None:
    if tau is not None and not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must be in (0, 1], got {tau}")


def _compiler_works(device) -> bool:
    return compiler_available(device if device is not None else "cpu")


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
        tau: soft-update factor: the update steps ``SoftUpdate(loss, tau=tau)``; ``None`` with
            no ``target_updater``: no target update.
        loss: the TorchRL loss whose targets are soft-updated (needed with ``tau``).
        target_updater: a TorchRL ``TargetNetUpdater`` (``SoftUpdate``, ``HardUpdate``)
            stepped instead of the one ``tau`` builds.
        target_update_interval: ``K``: the target update follows every ``K``-th update.
        policy_delay: TD3's delayed policy update: the optimizers named in
            ``policy_optimizers`` step on updates ``d, 2d, ...`` only.
        policy_optimizers: names of the optimizers stepped on policy updates only.
        clip_grad_norm: max global gradient norm (``None``: off).
        n_steps: the TD target's steps: ``n > 1`` draws each mini-batch's n-step windows from
            a :class:`TransitionReplay` of collector batches (:mod:`~uav_torchrl.trainers.nstep`;
            the objective discounts by ``gamma ** steps_to_next_obs``); 1: the stored rows.
        gamma: the discount of the rewards summed over a window (needed with ``n_steps > 1``;
            the loss's own).
        device: where mini-batches from a TorchRL buffer are moved.
        compile: evaluate the objective through ``torch.compile`` (its forward and backward
            graphs; the optimiser steps are single fused kernels already, and the target
            update runs after the compiled region). Only the tensor-level DDPG / TD3 / SAC
            objectives compile (they have a ``compile()`` method); any other objective runs
            eagerly. :attr:`compiled` tells which ran. Where no compiler works, or
            ``UAV_TORCHRL_COMPILE=0``, it stays eager.
    """

    def __init__(
        self,
        objective: Callable[[Any, bool], tuple[torch.Tensor, dict[str, torch.Tensor]]],
        optimizers,
        *,
        source: Any,
        batch_size: int | None = 256,
        tau: float | None = None,
        loss: LossModule | None = None,
        target_updater: TargetNetUpdater | None = None,
        target_update_interval: int = 1,
        policy_delay: int = 1,
        policy_optimizers: Iterable[str] = ("actor",),
        clip_grad_norm: float | None = None,
        n_steps: int = 1,
        gamma: float | None = None,
        device: torch.device | str | None = None,
        compile: bool = False,
    ) -> None:
        if batch_size is not None and (isinstance(batch_size, bool) or batch_size < 1):
            raise ValueError(f"batch_size must be >= 1 or None, got {batch_size}")
        if isinstance(target_update_interval, bool) or target_update_interval < 1:
            raise ValueError(f"target_update_interval must be >= 1, got {target_update_interval}")
        _check_tau(tau)
        if isinstance(policy_delay, bool) or int(policy_delay) != policy_delay or policy_delay < 1:
            raise ValueError(f"policy_delay must be an integer >= 1, got {policy_delay!r}")
        if clip_grad_norm is not None and not clip_grad_norm > 0:
            raise ValueError(f"clip_grad_norm must be > 0 or None, got {clip_grad_norm}")
        if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"n_steps={n_steps!r}: expected an integer >= 1")
        if n_steps > 1 and not isinstance(source, TransitionReplay):
            raise ValueError(f"n_steps={n_steps!r} needs a TransitionReplay source, got "
                             f"{type(source).__name__} (a TorchRL ReplayBuffer takes "
                             f"torchrl.envs.MultiStepTransform instead)")
        if n_steps > 1 and gamma is None:
            raise ValueError(f"n_steps={n_steps!r} needs the discount gamma")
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
        if target_updater is None and tau is not None:
            if loss is None:
                raise ValueError("a soft update (tau) needs the loss module")
            target_updater = soft_update(loss, tau)
        self.target_updater = target_updater
        self.target_update_interval = int(target_update_interval)
        self.policy_delay = int(policy_delay)
        self.clip_grad_norm = clip_grad_norm
        self.n_steps = int(n_steps)
        self.gamma = gamma
        self.updates_done = 0
        self.target_updates = 0

    @property
    def compiled(self) -> bool:
        """Whether the objective runs through ``torch.compile`` (see ``compile``)."""
        return bool(getattr(self.objective, "compiled", False))

    @classmethod
    def for_loss(cls, loss: LossModule, optimizers, *, fast: bool = True,
                 actor_logit_penalty: float = 0.0, bc_weight: float = 0.0, **kwargs) -> Update:
        """The update of a TorchRL ``loss`` (objective from :func:`make_objective`)."""
        kwargs.setdefault("loss", loss)
        if kwargs.get("tau") is not None and kwargs.get("target_updater") is None:
            # built before the objective reads the loss's target parameters (no warning)
            kwargs["target_updater"] = soft_update(loss, kwargs["tau"])
        return cls(make_objective(loss, fast=fast, actor_logit_penalty=actor_logit_penalty,
                                  bc_weight=bc_weight),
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
                batch = (self.source.gather(index[i], keys) if self.n_steps == 1 else
                         n_step_batch(self.source, index[i], self.n_steps, self.gamma, keys))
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
        if self.target_updater is not None and u % self.target_update_interval == 0:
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
