"""Algorithm 2's search, batched: the candidates of every acceptance history at once.

:class:`AttackSearch` draws the ``N_a`` perturbations, evaluates ``Q'(s, mu(candidate))`` for
the whole search tree of ``d`` consecutive candidates in one actor and one critic call (on plain
tensors where the networks allow it) and follows the realised acceptances by indexing. It is
the search half of :class:`~uav_torchrl.transforms.AdversarialObservation` (see its docstring
for the algorithm); the transform supplies what it reads: ``in_keys``, ``actor``, ``critic``,
``action_key``, ``value_key``, ``sigma``, ``num_candidates``, ``candidates_per_pass``,
``generator`` and the ``_trees`` cache.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uav_torchrl.transforms.target_critic import TargetCritic

__all__ = ["AttackSearch"]

TDCallable = Callable[[TensorDictBase], TensorDictBase]


def _search_tree(depth: int, device: torch.device) -> torch.Tensor:
    """0/1 matrix ``[2**depth, depth]``: which of ``depth`` noises each node of the search holds.

    Row 0 is the root (the current best). Row ``2**(i-1) + h`` is candidate ``i`` (1-based)
    when the acceptances of candidates ``1..i-1`` are the bits of ``h``: it holds noise ``i``
    and every earlier noise that was accepted.
    """
    rows = [[0.0] * depth]
    for i in range(1, depth + 1):
        for h in range(2 ** (i - 1)):
            row = [float((h >> j) & 1) for j in range(depth)]
            row[i - 1] = 1.0
            rows.append(row)
    return torch.tensor(rows, device=device)


class AttackSearch:
    """The batched search of Algorithm 2 (a mixin of
    :class:`~uav_torchrl.transforms.AdversarialObservation`)."""

    #: rows per pass under which the whole search tree is evaluated at once
    MAX_ROWS_PER_PASS = 1024

    def draw_noise(self, tensordict: TensorDictBase) -> dict[NestedKey, torch.Tensor]:
        """Standard-normal draws for all candidates: ``{key: [N_a, *B, *obs_shape]}``.

        One ``randn`` call per key, in ``in_keys`` order, from the transform's generator, on
        the observations' device.
        """
        out = {}
        for key in self.in_keys:
            obs = tensordict.get(key)
            g = self.generator
            dev = g.device if g is not None else obs.device
            z = torch.randn(
                (self.num_candidates, *obs.shape), generator=g, device=dev, dtype=obs.dtype
            )
            out[key] = z if z.device == obs.device else z.to(obs.device)
        return out

    def _depth(self, batch_numel: int) -> int:
        if self.candidates_per_pass is not None:
            return min(self.candidates_per_pass, self.num_candidates)
        d = 1
        while d < self.num_candidates and batch_numel * 2 ** (d + 1) <= self.MAX_ROWS_PER_PASS:
            d += 1
        return d

    def _tree(self, depth: int, device: torch.device) -> torch.Tensor:
        key = (depth, device)
        if key not in self._trees:
            self._trees[key] = _search_tree(depth, device)
        return self._trees[key]

    @staticmethod
    def _module_keys(module: TDCallable, base: TensorDictBase) -> list[NestedKey]:
        keys = getattr(module, "in_keys", None)
        return list(base.keys(True, True)) if keys is None else list(keys)

    def _tensor_nets(self) -> tuple[Callable, Callable] | None:
        """``(mu, Q')`` on plain tensors where the actor and critic allow it (else ``None``).

        The same modules on the same tensors as the TensorDict path, so the same values bit
        for bit, without building two TensorDicts per pass. Covers a single observation key,
        a deterministic actor of ``TensorDictModule`` / ``TanhModule`` steps and a critic of
        the same kind or a :class:`TargetCritic` of one critic (DDPG); twin target critics
        (TD3, SAC) and DQN's critic take the TensorDict path.
        """
        critic = self.critic
        params = None
        if isinstance(critic, TargetCritic):
            loss = critic.__dict__["_loss"]
            params = getattr(loss, critic.params_name)
            if params.batch_dims != 0:
                return None
            first = next(iter(params.values(True, True)))
        else:
            first = None
        key = (self.actor, critic, first)  # rebuilt if a module or the parameters change
        cached = self.__dict__.get("_nets")
        if cached is not None and all(a is b for a, b in zip(cached[0], key)):
            return cached[1]
        nets = None
        if len(self.in_keys) == 1:
            from uav_torchrl.modules.tensor_net import _TensorNet, _Unsupported

            obs_key, act_key = self.in_keys[0], unravel_key(self.action_key)
            module = critic if params is None else getattr(critic.__dict__["_loss"],
                                                           critic.network_name)
            try:
                ok = (list(map(unravel_key, getattr(self.actor, "in_keys", []))) == [obs_key]
                      and list(map(unravel_key, getattr(module, "in_keys", []))) == [obs_key, act_key]
                      and isinstance(obs_key, str) and isinstance(act_key, str))
                if ok:
                    mu = _TensorNet(self.actor, None, act_key)
                    q = _TensorNet(module, params, self.value_key)
                    nets = (lambda o: mu(**{obs_key: o}),
                            lambda o, a: q(**{obs_key: o, act_key: a}))
            except _Unsupported:
                nets = None
        self.__dict__["_nets"] = (key, nets)
        return nets

    def _evaluate(
        self, base: TensorDictBase, cands: dict[NestedKey, torch.Tensor], n: int
    ) -> torch.Tensor:
        """``Q'(s, mu(cand))`` for ``n`` candidates per world: ``[*B, n]``."""
        nb = base.batch_dims
        shape = (*base.batch_size, n)
        nets = self._tensor_nets()
        if nets is not None:
            mu, q_target = nets
            (key, cand), = cands.items()
            s = base.get(key)
            q = q_target(s.unsqueeze(nb).expand(*shape, *s.shape[nb:]), mu(cand))
            return q.reshape(*shape, -1).amin(-1)

        def expanded(keys: list[NestedKey], skip: set) -> TensorDictBase:
            td = TensorDict({}, batch_size=shape, device=base.device)
            for k in keys:
                k = unravel_key(k)
                if k in skip:
                    continue
                v = base.get(k, None)
                if v is not None:
                    td.set(k, v.unsqueeze(nb).expand(*shape, *v.shape[nb:]))
            return td

        actor_td = expanded(self._module_keys(self.actor, base), set(cands))
        for k, v in cands.items():
            actor_td.set(k, v)
        action = self.actor(actor_td).get(self.action_key)
        critic_td = expanded(self._module_keys(self.critic, base), {unravel_key(self.action_key)})
        critic_td.set(self.action_key, action)
        q = self.critic(critic_td).get(self.value_key)
        return q.reshape(*shape, -1).amin(-1)

    @torch.no_grad()
    def attack(
        self,
        tensordict: TensorDictBase,
        noise: Mapping[NestedKey, torch.Tensor] | torch.Tensor | None = None,
    ) -> tuple[dict[NestedKey, torch.Tensor], torch.Tensor, torch.Tensor]:
        """Run Algorithm 2 on the clean observations in ``tensordict`` (not modified).

        Args:
            tensordict: holds the clean ``in_keys`` (batch ``[*B]``) and whatever else the
                actor and critic read.
            noise: standard-normal draws ``{key: [N_a, *B, *obs_shape]}`` (a tensor is
                accepted for a single key); drawn with :meth:`draw_noise` if ``None``.

        Returns:
            ``(perturbed, q_clean, q_attacked)``: ``{key: [*B, *obs_shape]}``, and the
            target values ``Q'(s, mu(s))`` and ``Q'(s, mu(s_best))``, both ``[*B]``.
        """
        if noise is None:
            noise = self.draw_noise(tensordict)
        elif isinstance(noise, torch.Tensor):
            if len(self.in_keys) != 1:
                raise ValueError(
                    f"a tensor noise needs a single in_key, got in_keys={self.in_keys}"
                )
            noise = {self.in_keys[0]: noise}
        base = tensordict.exclude("next") if "next" in tensordict.keys() else tensordict
        nb = base.batch_dims
        batch = base.batch_size
        best = {k: base.get(k) for k in self.in_keys}
        depth = self._depth(batch.numel())
        q_best = q_clean = None
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for first in range(0, self.num_candidates, depth):
                d = min(depth, self.num_candidates - first)
                tree = self._tree(d, best[self.in_keys[0]].device)
                start = 0 if q_best is None else 1  # later passes: the root is known
                cands = {}
                for k, s in best.items():
                    z = noise[k][first : first + d]  # [d, *B, *obs]
                    z = z.movedim(0, nb).reshape(*batch, d, -1)
                    offsets = (tree[start:] @ z).reshape(*batch, tree.shape[0] - start, *s.shape[nb:])
                    cands[k] = s.unsqueeze(nb) + self.sigma * offsets
                q = self._evaluate(base, cands, tree.shape[0] - start)
                if q_best is None:
                    q_best = q_clean = q[..., 0]
                else:
                    q = torch.cat([q_best.unsqueeze(-1), q], -1)
                    cands = {k: torch.cat([best[k].unsqueeze(nb), c], nb) for k, c in cands.items()}
                # follow the realised acceptance history through the tree
                history = torch.zeros(batch, dtype=torch.long, device=q.device)
                best_node = torch.zeros_like(history)
                for i in range(d):
                    node = history + (1 << i)
                    q_i = q.gather(-1, node.unsqueeze(-1)).squeeze(-1)
                    accept = q_i < q_best
                    q_best = torch.where(accept, q_i, q_best)
                    best_node = torch.where(accept, node, best_node)
                    history = history + (accept.long() << i)
                for k, c in cands.items():
                    idx = best_node.reshape(*batch, 1, *([1] * (c.ndim - nb - 1)))
                    best[k] = c.gather(nb, idx.expand(*batch, 1, *c.shape[nb + 1 :])).squeeze(nb)
        return best, q_clean, q_best
