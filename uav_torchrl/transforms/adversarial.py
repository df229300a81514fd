"""Adversarial observation attack (paper Algorithm 2) as a TorchRL transform.

For each observation ``s`` the transform searches ``N_a`` Gaussian perturbations, each
perturbing the best one so far (all of them evaluated in one batched pass), keeps the one whose
action ``mu(s_noise)`` has the lowest target value
``Q'(s, mu(s_noise))`` (critic evaluated at the *clean* state), and writes it where the
policy reads its observation.  The clean observation stays under its own key so that the
replay buffer can store the clean ``s_t`` (Algorithm 4, lines 7-14); see
:func:`restore_clean_observation`.
"""
from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = [
    "ensemble_call",
    "AdversarialObservation",
    "TargetCritic",
    "default_clean_key",
    "restore_clean_observation",
    "target_critic_from_loss",
]

TDCallable = Callable[[TensorDictBase], TensorDictBase]


def _clean_keys_for(in_keys: list, clean_keys) -> list:
    """``clean_keys`` as a key list (default: :func:`default_clean_key` of each in key)."""
    clean_keys = ([default_clean_key(k) for k in in_keys] if clean_keys is None
                  else _as_key_list(clean_keys))
    if len(clean_keys) != len(in_keys):
        raise ValueError(
            f"clean_keys must match in_keys one to one, got {clean_keys} for {in_keys}")
    return clean_keys


def default_clean_key(key: NestedKey) -> NestedKey:
    """``"observation" -> "observation_clean"``; ``("a", "b") -> ("a", "b_clean")``."""
    if isinstance(key, str):
        return f"{key}_clean"
    key = tuple(key)
    return (*key[:-1], f"{key[-1]}_clean")


def _as_key_list(keys: NestedKey | Sequence[NestedKey]) -> list[NestedKey]:
    # TorchRL convention: a str or a tuple is ONE (possibly nested) key; a list holds keys
    if isinstance(keys, (str, tuple)):
        return [unravel_key(keys)]
    return [unravel_key(k) for k in keys]


def _join(prefix: tuple[str, ...], key: NestedKey) -> NestedKey:
    return unravel_key((*prefix, key)) if prefix else key


def restore_clean_observation(
    tensordict: TensorDictBase,
    in_keys: Sequence[NestedKey] = ("observation",),
    clean_keys: Sequence[NestedKey] | None = None,
    *,
    perturbed_keys: Sequence[NestedKey] | None = None,
    drop_clean: bool = True,
) -> TensorDictBase:
    """Put the clean observations back in place before the data goes to a replay buffer.

    Algorithm 4 acts on the attacked state ``s'_t`` but stores the clean transition
    ``(s_t, a_t, r_t, s_{t+1})``.  This swaps ``clean_keys`` into ``in_keys`` both at the
    root (``s_t``) and under ``"next"`` (``s_{t+1}``); the action is left as it is (it was
    computed from ``s'_t``).  Works on any batch shape (``[B]``, ``[B, T]``, ...).

    Args:
        tensordict: collected data holding the attacked observations under ``in_keys``.
        in_keys: observation keys the attack wrote to.
        clean_keys: where the clean copies are (default: ``default_clean_key`` of each).
        perturbed_keys: if given, the attacked observations are kept under these keys.
        drop_clean: remove ``clean_keys`` from the result (they would duplicate ``in_keys``).

    Returns:
        A shallow copy of ``tensordict`` (the input is not modified: a collector may hand out
        the same preallocated tensordict at every batch).
    """
    in_keys = _as_key_list(in_keys)
    clean_keys = _clean_keys_for(in_keys, clean_keys)
    if perturbed_keys is not None:
        perturbed_keys = _as_key_list(perturbed_keys)
        if len(perturbed_keys) != len(in_keys):
            raise ValueError(
                f"perturbed_keys must match in_keys, got {perturbed_keys} for {in_keys}"
            )
    out = tensordict.copy()
    dropped = []
    prefixes: list[tuple[str, ...]] = [()]
    if "next" in out.keys():
        prefixes.append(("next",))
    for prefix in prefixes:
        for i, (key, ckey) in enumerate(zip(in_keys, clean_keys)):
            full_key = _join(prefix, key)
            full_ckey = _join(prefix, ckey)
            clean = out.get(full_ckey, None)
            if clean is None:
                raise KeyError(
                    f"clean observation {full_ckey} not found; was the data collected "
                    "with AdversarialObservation on the env?"
                )
            if perturbed_keys is not None:
                out.set(_join(prefix, perturbed_keys[i]), out.get(full_key))
            out.set(full_key, clean)
            dropped.append(full_ckey)
    if drop_clean:
        for key in dropped:  # from the copy: one shallow copy in all, not one per key
            del out[key]
    return out


def ensemble_call(network: torch.nn.Module) -> Callable[[TensorDictBase, TensorDictBase], TensorDictBase]:
    """``f(td, params)``: ``network`` evaluated on ``td`` with each member of ``params`` (weights
    with a leading member dim ``E``, e.g. twin critics), all members in one ``torch.vmap`` call;
    the outputs get the leading dim ``E``."""

    def member(td: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        with params.to_module(network, preserve_module_state=False):
            return network(td)

    return torch.vmap(member, (None, 0), randomness="different")


class TargetCritic(TensorDictModuleBase):
    """Evaluate a loss module's critic with its *target* parameters ``theta^{Q'}``.

    TorchRL losses hold one critic module and separate parameter sets; this wrapper
    swaps the target set in for the call (``params.to_module(network)``) and restores the
    online parameters afterwards, so it always sees the latest soft-updated target.  For
    critic ensembles (TD3's / SAC's ``num_qvalue_nets``, parameters stacked along a
    leading dim ``E``) all members are evaluated in one ``torch.vmap`` call over the
    stacked parameters, as the losses themselves do, and the element-wise minimum over
    the ensemble is returned (the pessimistic estimate those losses use).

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
            tensordict.set(key, out.get(key).amin(0))
        return tensordict


def target_critic_from_loss(loss: torch.nn.Module, network_name: str | None = None) -> TargetCritic:
    """Return a module computing ``Q'(s, a)`` with ``loss``'s target critic parameters."""
    return TargetCritic(loss, network_name)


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


class AdversarialObservation(Transform):
    r"""Paper Algorithm 2 (adversarial attack trick) as an env transform.

    For every world (all at once, under ``torch.no_grad()``), with ``s`` the clean
    observation::

        a* = mu(s);  Q* = Q'(s, a*);  s_best = s
        for i in 1..N_a:
            s_i = s_best + sigma * z_i,            z_i ~ N(0, I)
            Q_i = Q'(s, mu(s_i))                   # critic at the CLEAN state (line 5)
            if Q_i < Q*:  Q* = Q_i;  s_best = s_i  # line 7
        return s_best

    Faithfulness notes.  Line 4 of Algorithm 2 perturbs ``s``, and line 7 overwrites ``s``
    with the accepted candidate, so each candidate perturbs the current best (a random
    search walk, not ``N_a`` independent draws around ``s``).  The critic is evaluated at
    the clean state (line 5 read with the original ``s``: Q' prices the action at the true state).  Line
    10 returns ``s_noise``; we return the best candidate found (the clean ``s`` if none
    lowers ``Q'``), which is what the text describes ("until the state that makes the agent
    select the worst action is finally found").  Hence ``Q'(s, mu(s_best)) <= Q'(s, mu(s))``.

    Batched evaluation, same algorithm.  The walk is sequential, but candidate ``i`` can
    only be ``s + sigma * (z_i + sum of the accepted z_j, j < i)``: with all ``N_a`` noises
    drawn at once, the ``2**d - 1`` candidates of every possible acceptance history of ``d``
    consecutive steps are known in advance.  They are evaluated in one actor call and one
    critic call (batch ``[*B, 2**d]``), then the realised history is followed by cheap
    indexing.  The result is the sequential algorithm's, up to float rounding of the
    summed noises.  ``d = candidates_per_pass`` (default: all ``N_a`` while
    ``B * 2**N_a <= 1024`` rows, fewer for large ``B``, down to 1 = one pass per candidate).

    Keys.  The attacked observation replaces ``in_keys`` (what the policy reads); the
    clean one goes to ``clean_keys``, at reset and at every step.  Before the wrapped env
    steps, the clean values are put back into ``in_keys`` of the input (``_inv_call``), so
    stateless envs (whose state *is* the observation, e.g. TorchRL's ``PendulumEnv``) keep
    their true state.  Put this transform last, after any observation normalisation, so
    that ``sigma`` is in the units the actor sees (the paper: normalised observations).
    The attacked keys' specs become ``Unbounded`` (Gaussian noise leaves any box); the
    clean keys get the original specs.

    Activation, per episode.  The transform numbers episodes itself, in the order they
    start over all worlds (1-based, the paper's ``e``), and writes each world's current
    number to ``episode_key`` (``[*B, 1]`` int64; carried from step to step like
    ``StepCounter``'s ``step_count``).  Every (partial) reset gives the reset worlds the
    next numbers, so an episode is attacked from its first state to its last when its
    number is ``>= attack_from`` (paper ``A = 4000``) and ``<= attack_until`` (if set)
    and the transform is :meth:`enable`\ d; an episode never switches mid-way, unless
    :meth:`disable` is called.  With one world this is the paper's ``e >= A``.  Until every
    world is past ``A`` each step reads one boolean on the host to skip the search;
    afterwards none (with ``attack_until`` set: one per step).  For a robustness evaluation of a
    trained policy use ``attack_from=0``; :meth:`forward` (outside an env) attacks every
    row.

    Actor and critic are held without registering them as submodules, so the env's
    ``state_dict`` holds only this transform's own state (episode count, generator).
    Pass the *deterministic* actor (not the exploration policy) and the *target* critic,
    e.g. :func:`target_critic_from_loss` ``(loss)``.  They are called under
    ``ExplorationType.DETERMINISTIC`` on tensordicts of batch ``[*B, n]`` holding their
    ``in_keys``.

    Args:
        actor: TensorDict module reading the observation keys (and possibly others from
            the env output) and writing ``action_key``.
        critic: TensorDict module reading observations and ``action_key`` and writing
            ``value_key`` of shape ``[*B, 1]`` (or ``[*B]``).

    Keyword Args:
        in_keys: observation keys to attack (all jointly). Default ``("observation",)``.
        clean_keys: where to keep the clean observations. Default ``"<key>_clean"``.
        action_key: actor output / critic input key. Default ``"action"``.
        value_key: critic output key. Default ``"state_action_value"``.
        episode_key: where each world's episode number is written. Default
            ``"episode_index"``.
        sigma: ``sigma_s``, std of each perturbation, in observation units. Default 0.5.
        num_candidates: ``N_a``, the adversarial depth. Default 5.
        attack_from: ``A``, first (1-based) episode attacked. Default 4000.
        attack_until: last (1-based) episode attacked, e.g. the last learning episode so
            that the first state of the next stage is clean. Default ``None`` (no end).
        enabled: master switch. Default ``True``.
        candidates_per_pass: ``d`` above; ``None`` chooses from the batch size.
        generator: ``torch.Generator`` for the perturbations (default: a private one
            seeded with ``seed`` on ``device``, or the global RNG if ``seed`` is ``None``).
        seed: seed of the private generator (exclusive with ``generator``).
        device: device of the private generator: the env's device, so that the noise is
            drawn where the observations are. Default ``"cpu"``.
    """

    #: rows per pass under which the whole search tree is evaluated at once
    MAX_ROWS_PER_PASS = 1024

    def __init__(
        self,
        actor: TDCallable,
        critic: TDCallable,
        *,
        in_keys: NestedKey | Sequence[NestedKey] = ("observation",),
        clean_keys: NestedKey | Sequence[NestedKey] | None = None,
        action_key: NestedKey = "action",
        value_key: NestedKey = "state_action_value",
        episode_key: NestedKey = "episode_index",
        sigma: float = 0.5,
        num_candidates: int = 5,
        attack_from: int = 4000,
        attack_until: int | None = None,
        enabled: bool = True,
        candidates_per_pass: int | None = None,
        generator: torch.Generator | None = None,
        seed: int | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if not sigma > 0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        if isinstance(num_candidates, bool) or int(num_candidates) != num_candidates or num_candidates < 1:
            raise ValueError(f"num_candidates must be an integer >= 1, got {num_candidates}")
        if isinstance(attack_from, bool) or int(attack_from) != attack_from or attack_from < 0:
            raise ValueError(f"attack_from must be an integer >= 0, got {attack_from}")
        if attack_until is not None and (
            isinstance(attack_until, bool) or int(attack_until) != attack_until or attack_until < 0
        ):
            raise ValueError(f"attack_until must be an integer >= 0 or None, got {attack_until}")
        if candidates_per_pass is not None and (
            isinstance(candidates_per_pass, bool) or int(candidates_per_pass) != candidates_per_pass
            or candidates_per_pass < 1
        ):
            raise ValueError(
                f"candidates_per_pass must be an integer >= 1 or None, got {candidates_per_pass}"
            )
        if generator is not None and seed is not None:
            raise ValueError(f"pass either generator or seed, not both (got seed={seed})")
        in_keys = _as_key_list(in_keys)
        if not in_keys:
            raise ValueError(f"in_keys must name at least one observation key, got {in_keys}")
        clean_keys = _clean_keys_for(in_keys, clean_keys)
        super().__init__(in_keys=in_keys, out_keys=clean_keys)
        self.__dict__["_actor"] = actor
        self.__dict__["_critic"] = critic
        self.clean_keys = clean_keys
        self.action_key = action_key
        self.value_key = value_key
        self.episode_key = unravel_key(episode_key)
        self.sigma = float(sigma)
        self.num_candidates = int(num_candidates)
        self.attack_from = int(attack_from)
        self.attack_until = None if attack_until is None else int(attack_until)
        self.enabled = bool(enabled)
        self.candidates_per_pass = None if candidates_per_pass is None else int(candidates_per_pass)
        self.register_buffer("episodes_started", torch.zeros((), dtype=torch.int64))
        if generator is None and seed is not None:
            generator = torch.Generator(device=device or "cpu").manual_seed(int(seed))
        self.generator = generator
        self._trees: dict[tuple[int, torch.device], torch.Tensor] = {}
        self._all_attacked = False  # every running episode is >= attack_from: no host check

    # -------------------------------------------------------------- modules
    @property
    def actor(self) -> TDCallable:
        return self.__dict__["_actor"]

    @property
    def critic(self) -> TDCallable:
        return self.__dict__["_critic"]

    def __setattr__(self, name: str, value: Any) -> None:
        # ``attack.actor = module`` swaps the module the attack queries. It is kept out of
        # ``nn.Module``'s registry (which would bypass a property setter for a Module value):
        # the env's state_dict must not hold the agent's weights.
        if name in ("actor", "critic"):
            self.__dict__[f"_{name}"] = value
            return
        super().__setattr__(name, value)

    # ----------------------------------------------------------- activation
    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def _attacked_rows(self, episode: torch.Tensor) -> torch.Tensor | None:
        """Mask ``[*B, 1]`` of the worlds to attack, or ``None`` when there are none."""
        if not self.enabled:
            return None
        mask = episode >= self.attack_from
        if self.attack_until is not None:
            mask = mask & (episode <= self.attack_until)
        elif self._all_attacked:
            return mask
        if not bool(mask.any()):  # host read, only until every world is past attack_from
            return None
        self._all_attacked = self.attack_until is None and bool(mask.all())
        return mask

    # --------------------------------------------------------------- attack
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

    def _attack_rows(self, next_tensordict: TensorDictBase, mask: torch.Tensor | None) -> None:
        # Never the same tensor under two keys: an in-place update of the output (a collector's
        # reset(tensordict=...) writes into its carrier) would write the clean values over the
        # attacked ones. An attack replaces ``in_keys`` with new tensors; without one, copy.
        for key, ckey in zip(self.in_keys, self.clean_keys):
            obs = next_tensordict.get(key)
            next_tensordict.set(ckey, obs.clone() if mask is None else obs)
        if mask is None:
            return
        perturbed, _, _ = self.attack(next_tensordict)
        nb = next_tensordict.batch_dims
        for key, value in perturbed.items():
            m = mask.reshape((*mask.shape[:nb], *([1] * (value.ndim - nb))))
            next_tensordict.set(key, torch.where(m, value, next_tensordict.get(key)))

    # ---------------------------------------------------------- env hooks
    def _step(
        self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
    ) -> TensorDictBase:
        episode = tensordict.get(self.episode_key, None)
        if episode is None:
            raise KeyError(
                f"{type(self).__name__}: no {self.episode_key!r} entry in the step input; "
                "step the env from the output of its reset() (or a collector)"
            )
        next_tensordict.set(self.episode_key, episode)
        self._attack_rows(next_tensordict, self._attacked_rows(episode))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        shape = (*tensordict_reset.batch_size, 1)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:  # first or full reset: every world starts an episode
            reset = torch.ones(shape, dtype=torch.bool, device=tensordict_reset.device)
        else:
            reset = reset.reshape(shape)
        counter = self.episodes_started.to(reset.device)
        # new numbers in world order, after every episode started so far; the rows that
        # are not reset are dropped by the env's masked update (as for StepCounter)
        numbers = counter + reset.reshape(-1).cumsum(0).reshape(shape)
        episode = torch.where(reset, numbers, 0)
        self.episodes_started.copy_(counter + reset.sum())
        tensordict_reset.set(self.episode_key, episode)
        self._attack_rows(tensordict_reset, self._attacked_rows(episode))
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # give the wrapped env its true state back (matters for stateless envs)
        for key, ckey in zip(self.in_keys, self.clean_keys):
            clean = tensordict.get(ckey, None)
            if clean is not None:
                tensordict.set(key, clean)
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Attack every row of a tensordict outside an env (if :attr:`enabled`)."""
        self._attack_rows(tensordict, torch.ones((), dtype=torch.bool) if self.enabled else None)
        return tensordict

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        for key, ckey in zip(self.in_keys, self.clean_keys):
            spec = observation_spec[key]
            observation_spec[ckey] = spec.clone()
            if isinstance(spec, Bounded):
                observation_spec[key] = Unbounded(
                    shape=spec.shape, device=spec.device, dtype=spec.dtype
                )
        observation_spec[self.episode_key] = Unbounded(
            shape=(*observation_spec.shape, 1), dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec

    def restore_clean(self, tensordict: TensorDictBase, **kwargs: Any) -> TensorDictBase:
        """:func:`restore_clean_observation` with this transform's keys.

        Usable as a ``Trainer`` ``batch_process`` hook (register it before the replay
        buffer's ``extend``).
        """
        return restore_clean_observation(tensordict, self.in_keys, self.clean_keys, **kwargs)

    # ---------------------------------------------------------------- state
    def get_extra_state(self) -> dict[str, Any]:
        g = self.generator
        return {
            "enabled": self.enabled,
            "generator": None if g is None else g.get_state(),
            "generator_device": None if g is None else str(g.device),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.enabled = bool(state.get("enabled", self.enabled))
        self._all_attacked = False
        gen_state = state.get("generator")
        if gen_state is not None:
            if self.generator is None:
                self.generator = torch.Generator(device=state.get("generator_device") or "cpu")
            self.generator.set_state(gen_state)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(in_keys={self.in_keys}, clean_keys={self.clean_keys}, "
            f"sigma={self.sigma}, num_candidates={self.num_candidates}, "
            f"attack_from={self.attack_from}, attack_until={self.attack_until}, enabled={self.enabled})"
        )
