"""S independent DDPG learners as one update on stacked parameters (a seed sweep in one process).

The ``S`` learners share nothing but their network shapes. Their parameters are stacked along
a leading seed dim (``[S, out, in]`` per weight, as TorchRL stacks twin critics), every
``nn.Linear`` runs as one batched matmul over the seeds, and the sum over seeds of each
seed's loss is back-propagated once: the seeds' gradients stay separate because their
parameters do not interact. Adam and the soft update are elementwise, so one optimiser over
the stacked tensors makes exactly the per-seed updates. Each seed samples its own mini-batch
from its own :class:`~uav_torchrl.trainers.TransitionReplay` (own generator).

Scope: ``DDPGLoss`` over ``TensorDictModule(MLP)`` / ``TanhModule`` chains (the paper's
networks). :meth:`SeedStack.write_back` copies the trained seeds into their loss modules
(checkpointing, export, evaluation as usual).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import DDPGLoss

from uav_torchrl.modules.tensor_net import _tensor_steps, _Unsupported
from uav_torchrl.trainers.objectives import DDPGObjective
from uav_torchrl.trainers.replay import TransitionReplay

__all__ = ["SeedStack"]


def _key(name: str) -> tuple[str, ...]:
    return tuple(name.split("."))


class _StackedNet:
    """A TorchRL MLP chain evaluated for all seeds at once on ``[S, N, features]`` inputs."""

    def __init__(self, module: nn.Module, params: TensorDictBase, out_key) -> None:
        names = {id(m): n for n, m in module.named_modules()}
        self.steps = []
        for fn, in_keys, out_keys in _tensor_steps(module):
            if isinstance(fn, nn.Sequential):
                prefix = names[id(fn)]
                layers = []
                for child_name, child in fn.named_children():
                    path = f"{prefix}.{child_name}" if prefix else child_name
                    if isinstance(child, nn.Linear):
                        layers.append((params.get(_key(path + ".weight")).transpose(-1, -2),
                                       params.get(_key(path + ".bias")).unsqueeze(-2)))
                    elif len(list(child.parameters())) == 0:
                        layers.append(child)
                    else:
                        raise _Unsupported(f"stacked seeds: layer {type(child).__name__}")
                self.steps.append((self._mlp(layers), in_keys, out_keys))
            elif isinstance(fn, nn.Module):
                raise _Unsupported(f"stacked seeds: module {type(fn).__name__}")
            else:  # parameter-free tensor step (TanhModule's squashing)
                self.steps.append((fn, in_keys, out_keys))
        self.out_key = out_key

    @staticmethod
    def _mlp(layers):
        def forward(*inputs):
            x = inputs[0] if len(inputs) == 1 else torch.cat(inputs, -1)
            for layer in layers:
                x = torch.baddbmm(layer[1], x, layer[0]) if isinstance(layer, tuple) else layer(x)
            return x

        return forward

    def __call__(self, **inputs: torch.Tensor) -> torch.Tensor:
        env = dict(inputs)
        for fn, in_keys, out_keys in self.steps:
            env[out_keys[0]] = fn(*(env[k] for k in in_keys))
        return env[self.out_key]


class SeedStack:
    """``S`` DDPG learners (one ``DDPGLoss`` and one replay each) updated as one.

    Args:
        losses: ``S`` DDPG losses with identical network shapes (e.g. built with seeds
            ``0..S-1``); their current online and target parameters are the starting point.
        sources: ``S`` replays, one per seed.

    Keyword Args:
        actor_lr, critic_lr, adam_eps: Adam settings (one optimiser per network over the
            stacked tensors; ``fused=True`` by default).
        batch_size, tau, target_update_interval: as :class:`~uav_torchrl.trainers.Update`.
    """

    def __init__(self, losses: Sequence[DDPGLoss], sources: Sequence[TransitionReplay], *,
                 actor_lr: float = 1e-4, critic_lr: float = 1e-4, adam_eps: float = 1e-8,
                 batch_size: int = 256, tau: float = 0.01, target_update_interval: int = 1,
                 fused: bool = True) -> None:
        if len(losses) != len(sources) or not losses:
            raise ValueError(f"SeedStack needs one replay per loss, got {len(losses)} losses and "
                             f"{len(sources)} replays")
        if not all(type(l) is DDPGLoss for l in losses):
            raise TypeError("SeedStack stacks DDPGLoss learners only")
        self.losses = list(losses)
        self.sources = list(sources)
        self.batch_size, self.tau = batch_size, tau
        self.target_update_interval = int(target_update_interval)
        ref = DDPGObjective(losses[0])  # keys, distance, gamma (shared) and the TD(0) target

        def stack(name: str, grad: bool) -> TensorDictBase:
            td = torch.stack([getattr(l, name).data.clone() for l in losses]).contiguous()
            if not grad:
                return td
            # trainable where the loss trains it: the actor's action bounds stay buffers
            trainable = {k for k, v in getattr(losses[0], name).items(True, True) if v.requires_grad}
            return td.named_apply(lambda k, t: nn.Parameter(t) if k in trainable else t,
                                  nested_keys=True)

        self.actor_params = stack("actor_network_params", True)
        self.critic_params = stack("value_network_params", True)
        self.target_actor_params = stack("target_actor_network_params", False)
        self.target_critic_params = stack("target_value_network_params", False)
        v, act = ref.value_key, ref.action_key
        l0 = losses[0]
        self.actor = _StackedNet(l0.actor_network, self.actor_params, act)
        self.critic = _StackedNet(l0.value_network, self.critic_params, v)
        self.critic_detached = _StackedNet(l0.value_network, self.critic_params.detach(), v)
        self.target_actor = _StackedNet(l0.actor_network, self.target_actor_params, act)
        self.target_critic = _StackedNet(l0.value_network, self.target_critic_params, v)
        self.ref = ref
        self._online = [p for p in self.actor_params.values(True, True) if p.requires_grad] + [
            p for p in self.critic_params.values(True, True) if p.requires_grad]
        self._targets = [t for p, t in zip(self.actor_params.values(True, True),
                                           self.target_actor_params.values(True, True))
                         if p.requires_grad] + [
            t for p, t in zip(self.critic_params.values(True, True),
                              self.target_critic_params.values(True, True)) if p.requires_grad]
        self._sources = [p.data for p in self._online]
        n_actor = sum(p.requires_grad for p in self.actor_params.values(True, True))
        self.optimizers = {
            "actor": torch.optim.Adam(self._online[:n_actor], lr=actor_lr, eps=adam_eps, fused=fused),
            "critic": torch.optim.Adam(self._online[n_actor:], lr=critic_lr, eps=adam_eps, fused=fused),
        }
        self.updates_done = 0
        self.target_updates = 0

    @property
    def num_seeds(self) -> int:
        return len(self.losses)

    def _batch(self, index: Sequence[torch.Tensor]) -> dict:
        keys = self.ref.select_keys(self.sources[0].keys)
        rows = [s.gather(i, keys) for s, i in zip(self.sources, index)]
        return {k: torch.stack([r[k] for r in rows]) for k in keys}

    def step(self, batch) -> dict[str, torch.Tensor]:
        """One update of every seed; returns each loss per seed (``[S]``, on the device)."""
        r = self.ref
        o, a, o2 = batch[r.obs_key], batch[r.action_key], batch[r.next_obs_key]
        ko, ka = r._obs, r._act
        with torch.no_grad():
            a2 = self.target_actor(**{ko: o2})
            target = r._target(batch, self.target_critic(**{ko: o2, ka: a2})).squeeze(-1)
        loss_value = r.distance(self.critic(**{ko: o, ka: a}).squeeze(-1), target).mean(-1)
        q = self.critic_detached(**{ko: o, ka: self.actor(**{ko: o})})
        loss_actor = (-q.squeeze(-1)).mean(-1)
        (loss_actor.sum() + loss_value.sum()).backward()
        for opt in self.optimizers.values():
            opt.step()
        for p in self._online:
            p.grad = None
        self.updates_done += 1
        if self.updates_done % self.target_update_interval == 0:
            torch._foreach_lerp_(self._targets, self._sources, self.tau)
            self.target_updates += 1
        return {"loss_actor": loss_actor.detach(), "loss_value": loss_value.detach()}

    def run(self, n: int) -> dict[str, torch.Tensor]:
        """``n`` updates of every seed; the per-seed mean of each loss over them (``[S]``)."""
        index = [s.sample_indices(self.batch_size, n) for s in self.sources]
        sums: dict[str, torch.Tensor] = {}
        for i in range(n):
            for k, v in self.step(self._batch([ix[i] for ix in index])).items():
                sums[k] = sums[k] + v if k in sums else v.clone()
        return {k: v / n for k, v in sums.items()}

    __call__ = run

    @torch.no_grad()
    def write_back(self) -> None:
        """Copy each seed's online and target parameters into its own loss module."""
        for i, loss in enumerate(self.losses):
            for name, stacked in (("actor_network_params", self.actor_params),
                                  ("value_network_params", self.critic_params),
                                  ("target_actor_network_params", self.target_actor_params),
                                  ("target_value_network_params", self.target_critic_params)):
                getattr(loss, name).data.update_(stacked[i].data)
