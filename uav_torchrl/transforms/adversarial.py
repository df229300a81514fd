"""Adversarial observation attack (paper Algorithm 2) as a TorchRL transform.

For each observation ``s`` the transform searches ``N_a`` Gaussian perturbations, each
perturbing the best one so far (all of them evaluated in one batched pass), keeps the one whose
action ``mu(s_noise)`` has the lowest target value
``Q'(s, mu(s_noise))`` (critic evaluated at the *clean* state), and writes it where the
policy reads its observation.  The clean observation stays under its own key so that the
replay buffer can store the clean ``s_t`` (Algorithm 4, lines 7-14); see
:func:`~uav_torchrl.transforms.restore_clean_observation`.

The batched search lives in :mod:`uav_torchrl.transforms.attack_search`, the target critic it
prices candidates with in :mod:`uav_torchrl.transforms.target_critic`, the clean keys in
:mod:`uav_torchrl.transforms.clean_observation`.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

from uav_torchrl.transforms.attack_search import AttackSearch, TDCallable
from uav_torchrl.transforms.clean_observation import (
    _as_key_list,
    _clean_keys_for,
    restore_clean_observation,
)

__all__ = ["AdversarialObservation"]


class AdversarialObservation(AttackSearch, Transform):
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
