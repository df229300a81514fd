"""A TorchRL loss's target critic ``Q'(s, a)`` as a TensorDict module (what the attack prices
its candidates with); the one-``vmap`` evaluation of a critic ensemble (``ensemble_call``, from
:mod:`uav_torchrl.modules.ensemble_call`) and the value it stands for (``ensemble_value``)."""
from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from uav_torchrl.modules.ensemble_call import ensemble_call

__all__ = ["ensemble_call", "ensemble_value", "TargetCritic", "target_critic_from_loss"]


def ensemble_value(values: torch.Tensor) -> torch.Tensor:
    """One value ``[*B, 1]`` from an ensemble's outputs ``[E, *B, A]``: the element-wise minimum
    over the members for scalar critics (``A = 1``: TD3's and SAC's pessimistic estimate), the
    mean over every member's atoms for distributional ones (``A > 1``: TQC's actor objective)."""
    if values.shape[-1] == 1:
        return values.amin(0)
    return values.mean((0, -1)).unsqueeze(-1)


class TargetCritic(TensorDictModuleBase):
    """Evaluate a loss module's critic with its *target* parameters ``theta^{Q'}``.

    TorchRL losses hold one critic module and separate parameter sets; this wrapper
    swaps the target set in for the call (``params.to_module(network)``) and restores the
    online parameters afterwards, so it always sees the latest soft-updated target.  For
    critic ensembles (TD3's / SAC's ``num_qvalue_nets``, parameters stacked along a
    leading dim ``E``) all members are evaluated in one ``torch.vmap`` call over the
    stacked parameters, as the losses themselves do, and the element-wise minimum over
    the ensemble is returned (the pessimistic estimate those losses use; for TQC's
    distributional critics the mean of every member's atoms, :func:`ensemble_value`).

    The loss is stored without registering it as a submodule, so an env transform that
    holds this wrapper does not put the loss' weights in the env ``state_dict``.

    Args:
        loss: a TorchRL loss module (e.g. ``DDPGLoss``, ``TD3Loss``, ``SACLoss``).
        network_name: attribute of the critic module on the loss. Default: auto
            (``"value_network"`` if the loss has target value params, else
            ``"qvalue_network"``).
    """

    def __init__(self, loss: torch.nn.Module, network_name: str | None = None) -> None:
        super().__init__()
        if network_name is None:
            if hasattr(loss, "target_value_network_params") and hasattr(loss, "value_network"):
                network_name = "value_network"
            elif hasattr(loss, "target_qvalue_network_params"):
                network_name = "qvalue_network"
            else:
                raise ValueError(
                    f"cannot find target critic params on {type(loss).__name__}; "
                    "pass network_name (the loss needs delay_value/delay_qvalue=True)"
                )
        params_name = f"target_{network_name}_params"
        if not hasattr(loss, params_name):
            raise ValueError(
                f"{type(loss).__name__} has no {params_name!r}; enable the loss' target "
                f"network (e.g. delay_value=True), got network_name={network_name!r}"
            )
        self.__dict__["_loss"] = loss
        self.network_name = network_name
        self.params_name = params_name
        network = getattr(loss, network_name)
        self.in_keys = list(network.in_keys)
        self.out_keys = list(network.out_keys)
        self._ensemble_call: Callable | None = None

    def _ensemble(self) -> Callable:
        if self._ensemble_call is None:
            self._ensemble_call = ensemble_call(getattr(self.__dict__["_loss"], self.network_name))
        return self._ensemble_call

    def _single(self, network: torch.nn.Module, params: TensorDictBase) -> torch.nn.Module:
        # A copy of the critic bound once to the target tensors themselves: the soft updates
        # (in place) show through it without swapping parameters in and out at every call.
        leaves = tuple(params.values(True, True))
        bound = self.__dict__.get("_bound")
        if bound is None or len(bound[1]) != len(leaves) or any(
            a is not b for a, b in zip(bound[1], leaves)
        ):
            copy_ = copy.deepcopy(network)
            params.to_module(copy_)
            self.__dict__["_bound"] = bound = (copy_, leaves)
        return bound[0]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss = self.__dict__["_loss"]
        network = getattr(loss, self.network_name)
        params = getattr(loss, self.params_name)
        if params.batch_dims == 0:
            return self._single(network, params)(tensordict)
        out = self._ensemble()(tensordict.select(*self.in_keys, strict=False), params)
        for key in self.out_keys:
            tensordict.set(key, ensemble_value(out.get(key)))
        return tensordict


def target_critic_from_loss(loss: torch.nn.Module, network_name: str | None = None) -> TargetCritic:
    """Return a module computing ``Q'(s, a)`` with ``loss``'s target critic parameters."""
    return TargetCritic(loss, network_name)
