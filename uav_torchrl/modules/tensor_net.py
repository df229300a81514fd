"""TorchRL actor / critic modules evaluated on plain tensors (no TensorDict per call).

Used where a small network is called many times per frame: the update's objectives
(:mod:`uav_torchrl.trainers.objectives`) and the adversarial attack's candidate evaluation.
Supported: ``TensorDictModule`` (and plain subclasses such as ``Actor``, ``ValueOperator``),
``TensorDictSequential`` chains of them and ``TanhModule``; anything else raises
:class:`_Unsupported` so that the caller can use the TensorDict path instead.
"""
from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.modules import TanhModule


class _Unsupported(TypeError):
    """The fast objective cannot evaluate this network on plain tensors."""


def _tensor_steps(module: torch.nn.Module) -> list[tuple[Callable, list, list]]:
    """``(fn, in_keys, out_keys)`` steps that evaluate ``module`` on a ``{key: tensor}`` dict."""
    if type(module) is TensorDictSequential:
        steps = []
        for child in module.module:
            steps.extend(_tensor_steps(child))
        return steps
    if isinstance(module, TanhModule):
        def squash(x, low, high, clamp=module.clamp, affine=bool(module.non_trivial)):
            x = x.tanh()
            if clamp:
                eps = torch.finfo(x.dtype).resolution
                x = x.clamp(-1 + eps, 1 - eps)
            return low + (high - low) * (x + 1) / 2 if affine else x

        steps = []
        for in_key, out_key in zip(module.in_keys, module.out_keys):
            name = out_key if isinstance(out_key, str) else "_".join(out_key)
            low, high = getattr(module, f"{name}_low"), getattr(module, f"{name}_high")
            steps.append((lambda x, lo=low, hi=high, f=squash: f(x, lo, hi), [in_key], [out_key]))
        return steps
    # TensorDictModule and its plain subclasses (Actor, ValueOperator, SafeModule without
    # projection) only route keys to an nn.Module; anything with its own forward is refused.
    plain = type(module).forward is TensorDictModule.forward and not getattr(module, "safe", False)
    if isinstance(module, TensorDictModule) and plain and not isinstance(module.module, TensorDictModule):
        return [(module.module, list(module.in_keys), list(module.out_keys))]
    raise _Unsupported(f"cannot evaluate {type(module).__name__} on plain tensors")


class _TensorNet:
    """A TorchRL module evaluated on tensors, with its parameters aliased to ``params``.

    The module is deep-copied once and ``params`` (a TensorDict of the loss: online,
    ``.detach()``-ed or target parameters, or one slice of stacked twin critics) are put in
    the copy. They share storage with the loss's tensors, so in-place optimiser steps, soft
    updates and ``load_state_dict`` are seen at once. (Moving or re-creating the loss's
    parameters, e.g. ``loss.to(device)`` after building the update, breaks that link.)
    """

    def __init__(self, module: torch.nn.Module, params: TensorDictBase | None,
                 out_key: NestedKey) -> None:
        self.steps = _tensor_steps(module)  # refuses unsupported modules before any copy
        if params is not None:
            module = copy.deepcopy(module)
            params.to_module(module)
            self.steps = _tensor_steps(module)
        self.module = module
        self.out_key = out_key

    def all_outputs(self, **inputs: torch.Tensor) -> dict[NestedKey, torch.Tensor]:
        """Every entry the module writes (e.g. the actor's pre-tanh ``action_logits``)."""
        env: dict[NestedKey, torch.Tensor] = dict(inputs)
        for fn, in_keys, out_keys in self.steps:
            out = fn(*(env[k] for k in in_keys))
            if len(out_keys) == 1:
                env[out_keys[0]] = out
            else:
                env.update(zip(out_keys, out))
        return env

    def __call__(self, **inputs: torch.Tensor) -> torch.Tensor:
        return self.all_outputs(**inputs)[self.out_key]
