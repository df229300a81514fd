"""The generic objective: any TorchRL loss module on a TensorDict mini-batch.

:func:`~uav_torchrl.trainers.objectives.make_objective` falls back to it where no tensor-level
objective of :mod:`uav_torchrl.trainers.objectives` serves the loss (SAC with an actor penalty,
DQN, a loss configured beyond what the tensor-level ones support).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.objectives import DDPGLoss, TD3Loss

__all__ = ["LossModuleObjective"]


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
