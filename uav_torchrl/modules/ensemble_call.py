"""Evaluate one network with each member of stacked weights, all members in one ``torch.vmap``
call: the critic ensembles of :mod:`uav_torchrl.transforms.target_critic` and of the critic
file (:class:`~uav_torchrl.pipeline.export.TargetQ`), and policy ensembles
(:class:`~uav_torchrl.modules.PolicyEnsemble`)."""
from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase

__all__ = ["ensemble_call"]


def ensemble_call(network: torch.nn.Module, randomness: str = "different"
                  ) -> Callable[[TensorDictBase, TensorDictBase], TensorDictBase]:
    """``f(td, params)``: ``network`` evaluated on ``td`` with each member of ``params`` (weights
    with a leading member dim ``E``, e.g. twin critics), all members in one ``torch.vmap`` call;
    the outputs get the leading dim ``E``. ``randomness`` is ``torch.vmap``'s: ``"same"`` for
    members that sample in place (TorchRL's distributions), which ``"different"`` refuses."""

    def member(td: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        with params.to_module(network, preserve_module_state=False):
            return network(td)

    return torch.vmap(member, (None, 0), randomness=randomness)
