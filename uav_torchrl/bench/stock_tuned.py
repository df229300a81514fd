"""The stock TorchRL update as TorchRL's own training scripts tune it (``bench learner``'s ``stock_tuned``).

TorchRL's ``sota-implementations`` (``ddpg/ddpg.py``, ``td3/td3.py``, ``sac/sac.py``) run
their update with the library's pieces only, and so does :class:`StockTunedUpdate`:

- ``TensorDictReplayBuffer(storage=LazyTensorStorage(N, compilable=True), compilable=True)``
  sampling the mini-batch (``batch_size`` set on the buffer, the global RNG drawing indices);
- the stock ``DDPGLoss`` / ``TD3Loss`` / ``SACLoss``;
- ``torch.optim.Adam(..., fused=True)`` per optimiser (``foreach=True`` where the device has
  no fused Adam; :attr:`StockTunedUpdate.adam` says which);
- ``torchrl.objectives.SoftUpdate`` for the targets;
- one function for the whole step (sample, loss, backward, optimiser steps, target update)
  through ``torchrl._utils.compile_with_warmup(update, mode="reduce-overhead", warmup=1)``,
  the sota scripts' mode when ``CudaGraphModule`` is off. ``CudaGraphModule`` (their opt-in,
  marked experimental there) is not applied; on CUDA ``torch.compiler.cudagraph_mark_step_begin()``
  precedes each call, as there.

DDPG and SAC sum the loss terms, make one backward and step every optimiser (``ddpg.py``,
``sac.py``). TD3 follows ``td3.py``: the critic loss, its backward and the critic step on
every update; on every ``policy_delay``-th update also the actor loss, its backward, the actor
step and the soft update. The step's flags (actor update, target update) are Python booleans
passed to the compiled function, as ``td3.py`` passes ``update_actor``: one graph per
combination, no recompilation per count.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict

from uav_torchrl.compiler import compiler_available

__all__ = ["StockTunedUpdate", "tuned_adam"]


def tuned_adam(params: list[torch.Tensor], lr: float, eps: float) -> tuple[torch.optim.Adam, str]:
    """``torch.optim.Adam(fused=True)``, or ``foreach=True`` where fused Adam is unavailable.

    Returns the optimiser and which implementation it runs (``"fused"`` or ``"foreach"``).
    """
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True), "fused"
    except RuntimeError:  # a device (or an older torch on CPU) without a fused Adam kernel
        return torch.optim.Adam(params, lr=lr, eps=eps, foreach=True), "foreach"


class StockTunedUpdate:
    """One stock TorchRL update per :meth:`step`, set up as TorchRL's sota scripts set it up.

    Args:
        algo: ``"ddpg"``, ``"td3"`` or ``"sac"`` (the kind of ``loss``).
        loss: the stock TorchRL loss (its value estimator already made).
        optimizers: name -> optimiser whose parameter groups (and first group's ``lr``) are
            copied into a tuned Adam; ``"actor"`` is the one TD3 steps on policy updates only.
        data: the transitions the buffer holds (written once).

    Keyword Args:
        batch_size, buffer_size: the mini-batch and the buffer's capacity.
        tau: ``SoftUpdate``'s factor.
        adam_eps: every Adam's epsilon.
        policy_delay: TD3's updates per actor update (1 for DDPG and SAC).
        target_update_interval: ``K``: a soft update on every ``K``-th step (TD3: on the
            actor updates among them).
        device: where the buffer, the loss and the batches live.
        compile: run the step through ``compile_with_warmup``; where no compiler works (or
            ``UAV_TORCHRL_COMPILE=0``) it stays eager: :attr:`compiled` is False and
            :attr:`eager_reason` says why.
    """

    def __init__(self, algo: str, loss: torch.nn.Module, optimizers: dict[str, torch.optim.Optimizer],
                 data: TensorDict, *, batch_size: int, buffer_size: int, tau: float,
                 adam_eps: float, policy_delay: int = 1, target_update_interval: int = 1,
                 device: torch.device | str = "cpu", compile: bool = True) -> None:
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.objectives import SoftUpdate

        if algo not in ("ddpg", "td3", "sac"):
            raise ValueError(f"stock_tuned: algo must be ddpg, td3 or sac, got {algo!r}")
        self.algo, self.loss, self.device = algo, loss, torch.device(device)
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(buffer_size, device=self.device, compilable=True),
            batch_size=batch_size, compilable=True)
        self.buffer.extend(data)
        self.optimizers, kinds = {}, set()
        for name, opt in optimizers.items():
            params = [p for g in opt.param_groups for p in g["params"]]
            self.optimizers[name], kind = tuned_adam(params, opt.param_groups[0]["lr"], adam_eps)
            kinds.add(kind)
        self.adam = "fused" if kinds == {"fused"} else "foreach"
        self.updater = SoftUpdate(loss, tau=tau)
        self.policy_delay = int(policy_delay) if algo == "td3" else 1
        self.target_update_interval = int(target_update_interval)
        self.updates_done = 0
        self.eager_reason = None
        if not compile:
            self.eager_reason = "compilation not asked for (--no-compile)"
        elif not compiler_available(self.device):
            self.eager_reason = "no working torch.compile here, or UAV_TORCHRL_COMPILE=0"
        self.compiled = self.eager_reason is None
        update = self._update_td3 if algo == "td3" else self._update_summed
        if self.compiled:
            from torchrl._utils import compile_with_warmup

            update = compile_with_warmup(update, mode="reduce-overhead", warmup=1)
        self._update = update

    # ------------------------------------------------------------- the update
    def _update_summed(self, update_actor: bool, update_target: bool) -> torch.Tensor:
        """``ddpg.py`` / ``sac.py``: every loss term in one backward, every optimiser."""
        out = self.loss(self.buffer.sample())
        total = sum(out[k] for k in out.keys() if k.startswith("loss"))
        _descend(total, *self.optimizers.values())
        if update_target:
            self.updater.step()
        return total.detach()

    def _update_td3(self, update_actor: bool, update_target: bool) -> torch.Tensor:
        """``td3.py``: the critic on every update; actor and targets on policy updates."""
        batch = self.buffer.sample()
        q_loss, _ = self.loss.value_loss(batch)
        _descend(q_loss, self.optimizers["critic"])
        if update_actor:
            actor_loss, _ = self.loss.actor_loss(batch)
            _descend(actor_loss, self.optimizers["actor"])
            if update_target:
                self.updater.step()
        return q_loss.detach()

    def step(self) -> torch.Tensor:
        """One update; returns its (critic or summed) loss, detached, on the device."""
        self.updates_done += 1
        update_actor = self.updates_done % self.policy_delay == 0
        update_target = self.updates_done % self.target_update_interval == 0
        if self.device.type == "cuda":
            torch.compiler.cudagraph_mark_step_begin()
        return self._update(update_actor, update_target)


def _descend(loss: torch.Tensor, *optimizers: torch.optim.Optimizer) -> None:
    """One gradient step of ``optimizers`` on ``loss`` (TorchRL's scripts: backward, step, zero)."""
    loss.backward()
    for opt in optimizers:
        opt.step()
        opt.zero_grad(set_to_none=True)
