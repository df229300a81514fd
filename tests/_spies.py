"""Spies for behavioural tests of the training pipeline.

They watch what crosses the stable boundaries of a run -- the world's ``_step``/``_reset``,
the forward passes of the actor and critic networks, the optimisers' steps and the TorchRL
loss modules the run builds -- so that tests check *what happens* (which observations the
critic sees, when the attack is on, how often the actor moves) without depending on how
the pipeline is wired inside.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn
from torchrl.envs import TransformedEnv

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline.schema import EnvConf

#: Width of the policy's observation in the pipeline's default world (eq. (3) + relative: 43).
OBS_DIM = EnvConf().world.observation_size


def row_keys(x: torch.Tensor) -> set[bytes]:
    """Exact identities of the rows of ``x`` (``[..., D]``), for set membership tests."""
    x = x.detach().reshape(-1, x.shape[-1]).to(torch.float32).contiguous()
    return {bytes(r.numpy().tobytes()) for r in x}


@dataclass
class Step:
    """One ``UAVWorldEnv`` step: the episode it belongs to (1-based, ``B = 1`` runs), the
    observation the world showed before it (clean), the action it received, its outputs."""

    episode: int
    obs: torch.Tensor
    action: torch.Tensor
    out: object


@dataclass
class EnvTrace:
    """Every step and reset of every ``UAVWorldEnv`` while installed (single-world runs)."""

    steps: list[Step] = field(default_factory=list)
    clean: set[bytes] = field(default_factory=set)  # every observation any world showed
    episode: int = 1
    _last_obs: torch.Tensor | None = None

    def install(self, monkeypatch) -> "EnvTrace":
        step, reset = UAVWorldEnv._step, UAVWorldEnv._reset
        trace = self

        def _reset(env, tensordict=None, **kwargs):
            out = reset(env, tensordict, **kwargs)
            trace._last_obs = out["observation"].clone()
            trace.clean |= row_keys(out["observation"])
            return out

        def _step(env, tensordict):
            out = step(env, tensordict)
            trace.steps.append(Step(trace.episode, trace._last_obs, tensordict["action"].clone(),
                                    out.clone()))
            trace._last_obs = out["observation"].clone()
            trace.clean |= row_keys(out["observation"])
            trace.episode += int(out["done"].sum())
            return out

        monkeypatch.setattr(UAVWorldEnv, "_reset", _reset)
        monkeypatch.setattr(UAVWorldEnv, "_step", _step)
        return self


@dataclass
class InEnv:
    """Which ``TransformedEnv`` method runs now: ``"_step"``, ``"_reset"`` or ``None``.

    The env's transforms (e.g. the adversarial attack) run inside them, the policy and the
    learner outside. During ``"_step"`` the transforms process the observation of the step
    just taken (``EnvTrace.steps[-1]``); during ``"_reset"`` that of the next step.
    """

    kind: str | None = None

    def install(self, monkeypatch) -> "InEnv":
        for name in ("_step", "_reset"):
            method = getattr(TransformedEnv, name)

            def wrapped(env, *args, __method=method, __name=name, **kwargs):
                outer, self.kind = self.kind, __name
                try:
                    return __method(env, *args, **kwargs)
                finally:
                    self.kind = outer

            monkeypatch.setattr(TransformedEnv, name, wrapped)
        return self


@dataclass
class Call:
    """One forward pass of a watched ``nn.Linear``: env steps taken before it, where it ran
    (``InEnv.kind``), its ``in_features``, its input ``[N, in_features]`` and weight."""

    steps: int
    kind: str | None
    width: int
    x: torch.Tensor
    weight: torch.Tensor


@dataclass
class LinearInputs:
    """Inputs of every ``nn.Linear`` with ``in_features`` in ``widths``, in call order.

    The first layer of the actor (or of DQN's Q-network) reads the observation (``OBS_DIM``
    values), the first layer of a critic reads (observation, action) (``OBS_DIM + 2``): what a network was
    evaluated on is what its first layer saw. Use as a context manager (the hook is global
    to torch while installed).
    """

    widths: tuple[int, ...]
    env: EnvTrace
    in_env: InEnv
    calls: list[Call] = field(default_factory=list)

    def _hook(self, module, args):
        if isinstance(module, nn.Linear) and module.in_features in self.widths:
            x = args[0].detach()
            self.calls.append(Call(len(self.env.steps), self.in_env.kind, module.in_features,
                                   x.reshape(-1, x.shape[-1]).clone(),
                                   module.weight.detach().clone()))

    def policy_inputs(self) -> dict[int, torch.Tensor]:
        """``{n: what the policy read before step n}``: the last actor call outside the env
        before env step n (the learner, if any, runs before the policy)."""
        out = {}
        for c in self.calls:
            if c.width == OBS_DIM and c.kind is None:
                out[c.steps] = c.x
        return out

    def __enter__(self) -> "LinearInputs":
        self._handle = nn.modules.module.register_module_forward_pre_hook(self._hook)
        return self

    def __exit__(self, *exc) -> None:
        self._handle.remove()


def capture_losses(monkeypatch, *classes) -> list:
    """Record every instance of the given TorchRL loss classes built while installed."""
    built: list = []
    for cls in classes:
        init = cls.__init__

        def __init__(self, *args, __init=init, **kwargs):
            __init(self, *args, **kwargs)
            built.append(self)

        monkeypatch.setattr(cls, "__init__", __init__)
    return built


@dataclass
class ParamMoves:
    """Counts, per named group of parameters, the optimiser steps that changed it.

    ``groups()`` returns ``{name: [tensors]}``; it is called at every optimiser step (so it
    may read losses built after installation). Whatever the grouping of parameters into
    optimisers, ``moves[name]`` is the number of ``optimizer.step()`` calls during which a
    tensor of the group changed value. Use as a context manager.
    """

    groups: object
    moves: dict[str, int] = field(default_factory=dict)

    def _pre(self, optimizer, args, kwargs):
        self._before = {k: [t.detach().clone() for t in ts] for k, ts in self.groups().items()}

    def _post(self, optimizer, args, kwargs):
        for name, tensors in self.groups().items():
            changed = any(not torch.equal(a, t.detach()) for a, t in zip(self._before[name], tensors))
            self.moves[name] = self.moves.get(name, 0) + int(changed)

    def __enter__(self) -> "ParamMoves":
        from torch.optim.optimizer import register_optimizer_step_post_hook, register_optimizer_step_pre_hook

        self._handles = [register_optimizer_step_pre_hook(self._pre),
                         register_optimizer_step_post_hook(self._post)]
        return self

    def __exit__(self, *exc) -> None:
        for h in self._handles:
            h.remove()
