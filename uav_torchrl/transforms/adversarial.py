"""Adversarial observation attack (paper Algorithm 2) as a TorchRL transform.

For each observation ``s`` the transform searches ``N_a`` Gaussian perturbations one
after another, keeps the one whose action ``mu(s_noise)`` has the lowest target value
``Q'(s, mu(s_noise))`` (critic evaluated at the *clean* state), and writes it where the
policy reads its observation.  The clean observation stays under its own key so that the
replay buffer can store the clean ``s_t`` (Algorithm 4, lines 7-14); see
:func:`restore_clean_observation`.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = [
    "AdversarialObservation",
    "TargetCritic",
    "default_clean_key",
    "restore_clean_observation",
    "target_critic_from_loss",
]

TDCallable = Callable[[TensorDictBase], TensorDictBase]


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
        A shallow copy of ``tensordict`` (the input is not modified).
    """
    in_keys = _as_key_list(in_keys)
    clean_keys = (
        [default_clean_key(k) for k in in_keys]
        if clean_keys is None
        else _as_key_list(clean_keys)
    )
    if len(clean_keys) != len(in_keys):
        raise ValueError(
            f"clean_keys must match in_keys one to one, got {clean_keys} for {in_keys}"
        )
    if perturbed_keys is not None:
        perturbed_keys = _as_key_list(perturbed_keys)
        if len(perturbed_keys) != len(in_keys):
            raise ValueError(
                f"perturbed_keys must match in_keys, got {perturbed_keys} for {in_keys}"
            )
    out = tensordict.copy()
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
            if drop_clean:
                out = out.exclude(full_ckey)
    return out


class TargetCritic(TensorDictModuleBase):
    """Evaluate a loss module's critic with its *target* parameters ``theta^{Q'}``.

    TorchRL losses hold one critic module and separate parameter sets; this wrapper
    swaps the target set in for the call (``params.to_module(network)``) and restores the
    online parameters afterwards, so it always sees the latest soft-updated target.  For
    critic ensembles (TD3's / SAC's ``num_qvalue_nets``) the element-wise minimum over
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

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss = self.__dict__["_loss"]
        network = getattr(loss, self.network_name)
        params = getattr(loss, self.params_name)
        if params.batch_dims == 0:
            with params.to_module(network):
                return network(tensordict)
        # ensemble: evaluate each member, keep the minimum of every output entry
        outs = []
        for i in range(params.batch_size[0]):
            with params[i].to_module(network):
                outs.append(network(tensordict.copy()).select(*self.out_keys))
        result = outs[0]
        for other in outs[1:]:
            result = result.apply(torch.minimum, other)
        return tensordict.update(result)


def target_critic_from_loss(loss: torch.nn.Module, network_name: str | None = None) -> TargetCritic:
    """Return a module computing ``Q'(s, a)`` with ``loss``'s target critic parameters."""
    return TargetCritic(loss, network_name)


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
    the clean state, as the issue specifies (line 5 read with the original ``s``).  Line
    10 returns ``s_noise``; we return the best candidate found (the clean ``s`` if none
    lowers ``Q'``), which is what the text describes ("until the state that makes the agent
    select the worst action is finally found").  Hence ``Q'(s, mu(s_best)) <= Q'(s, mu(s))``.

    Keys.  The attacked observation replaces ``in_keys`` (what the policy reads); the
    clean one goes to ``clean_keys``, at reset and at every step.  Before the wrapped env
    steps, the clean values are put back into ``in_keys`` of the input (``_inv_call``), so
    stateless envs (whose state *is* the observation, e.g. TorchRL's ``PendulumEnv``) keep
    their true state.  Put this transform last, after any observation normalisation, so
    that ``sigma`` is in the units the actor sees (the paper: normalised observations).
    The attacked keys' specs become ``Unbounded`` (Gaussian noise leaves any box); the
    clean keys get the original specs.

    Activation.  Inactive transforms still copy the clean observation to ``clean_keys``
    and leave ``in_keys`` untouched.  The attack is on when ``enabled`` (see
    :meth:`enable` / :meth:`disable`) and the current episode index
    ``episodes_done + 1 >= attack_from`` (the paper's ``e >= A``, ``A = 4000``, with
    episodes numbered from 1).  The training loop reports finished episodes with
    :meth:`step_episodes` (with ``B`` worlds: every finished episode of every world
    counts).  For a robustness evaluation of a trained policy use ``attack_from=0``.

    Actor and critic are held without registering them as submodules, so the env's
    ``state_dict`` holds only this transform's own state (episode counter, generator).
    Pass the *deterministic* actor (not the exploration policy) and the *target* critic,
    e.g. :func:`target_critic_from_loss` ``(loss)``.  They are called under
    ``ExplorationType.DETERMINISTIC``.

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
        sigma: ``sigma_s``, std of each perturbation, in observation units. Default 0.5.
        num_candidates: ``N_a``, the adversarial depth. Default 5.
        attack_from: ``A``, first (1-based) episode attacked. Default 4000.
        enabled: master switch. Default ``True``.
        generator: ``torch.Generator`` for the perturbations (default: private one seeded
            with ``seed``, or the global RNG if ``seed`` is ``None``).
        seed: seed of the private generator (exclusive with ``generator``).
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
        sigma: float = 0.5,
        num_candidates: int = 5,
        attack_from: int = 4000,
        enabled: bool = True,
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        if not sigma > 0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        if isinstance(num_candidates, bool) or int(num_candidates) != num_candidates or num_candidates < 1:
            raise ValueError(f"num_candidates must be an integer >= 1, got {num_candidates}")
        if isinstance(attack_from, bool) or int(attack_from) != attack_from or attack_from < 0:
            raise ValueError(f"attack_from must be an integer >= 0, got {attack_from}")
        if generator is not None and seed is not None:
            raise ValueError(f"pass either generator or seed, not both (got seed={seed})")
        in_keys = _as_key_list(in_keys)
        if not in_keys:
            raise ValueError(f"in_keys must name at least one observation key, got {in_keys}")
        clean_keys = (
            [default_clean_key(k) for k in in_keys]
            if clean_keys is None
            else _as_key_list(clean_keys)
        )
        if len(clean_keys) != len(in_keys):
            raise ValueError(
                f"clean_keys must match in_keys one to one, got {clean_keys} for {in_keys}"
            )
        super().__init__(in_keys=in_keys, out_keys=clean_keys)
        self.__dict__["_actor"] = actor
        self.__dict__["_critic"] = critic
        self.clean_keys = clean_keys
        self.action_key = action_key
        self.value_key = value_key
        self.sigma = float(sigma)
        self.num_candidates = int(num_candidates)
        self.attack_from = int(attack_from)
        self.enabled = bool(enabled)
        self.episodes_done = 0
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        self.generator = generator

    # -------------------------------------------------------------- modules
    @property
    def actor(self) -> TDCallable:
        return self.__dict__["_actor"]

    @actor.setter
    def actor(self, value: TDCallable) -> None:
        self.__dict__["_actor"] = value

    @property
    def critic(self) -> TDCallable:
        return self.__dict__["_critic"]

    @critic.setter
    def critic(self, value: TDCallable) -> None:
        self.__dict__["_critic"] = value

    # ----------------------------------------------------------- activation
    @property
    def active(self) -> bool:
        """Whether observations are attacked now (``enabled and e >= attack_from``)."""
        return self.enabled and self.episodes_done + 1 >= self.attack_from

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def step_episodes(self, n: int | torch.Tensor = 1) -> None:
        """Report ``n`` finished episodes (all worlds together)."""
        n = int(n)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        self.episodes_done += n

    # --------------------------------------------------------------- attack
    def draw_noise(self, tensordict: TensorDictBase) -> dict[NestedKey, torch.Tensor]:
        """Standard-normal draws for all candidates: ``{key: [N_a, *B, *obs_shape]}``.

        One ``randn`` call per key, in ``in_keys`` order, from the transform's generator.
        """
        out = {}
        g = self.generator
        for key in self.in_keys:
            obs = tensordict.get(key)
            dev = g.device if g is not None else obs.device
            z = torch.randn(
                (self.num_candidates, *obs.shape), generator=g, device=dev, dtype=obs.dtype
            )
            out[key] = z.to(obs.device)
        return out

    def _q(self, td: TensorDictBase, batch_shape: torch.Size) -> torch.Tensor:
        q = self.critic(td).get(self.value_key)
        return q.reshape((*batch_shape, -1)).amin(-1)

    def _action(self, td: TensorDictBase) -> torch.Tensor:
        return self.actor(td).get(self.action_key)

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
        batch_shape = tensordict.batch_size
        base = tensordict.exclude("next") if "next" in tensordict.keys() else tensordict.copy()
        clean = {k: base.get(k) for k in self.in_keys}
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            q_best = self._q(base.copy().set(self.action_key, self._action(base.copy())), batch_shape)
            q_clean = q_best
            best = dict(clean)
            for i in range(self.num_candidates):
                cand_td = base.copy()
                cand = {}
                for k in self.in_keys:
                    cand[k] = best[k] + self.sigma * noise[k][i]
                    cand_td.set(k, cand[k])
                a = self._action(cand_td)
                q = self._q(base.copy().set(self.action_key, a), batch_shape)
                accept = q < q_best
                q_best = torch.where(accept, q, q_best)
                for k in self.in_keys:
                    mask = accept.reshape((*batch_shape, *([1] * (cand[k].ndim - len(batch_shape)))))
                    best[k] = torch.where(mask, cand[k], best[k])
        return best, q_clean, q_best

    # ---------------------------------------------------------- env hooks
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for key, ckey in zip(self.in_keys, self.clean_keys):
            next_tensordict.set(ckey, next_tensordict.get(key))
        if self.active:
            perturbed, _, _ = self.attack(next_tensordict)
            for key, value in perturbed.items():
                next_tensordict.set(key, value)
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # give the wrapped env its true state back (matters for stateless envs)
        for key, ckey in zip(self.in_keys, self.clean_keys):
            clean = tensordict.get(ckey, None)
            if clean is not None:
                tensordict.set(key, clean)
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Attack a tensordict outside an env (same as a step's output processing)."""
        return self._call(tensordict)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        for key, ckey in zip(self.in_keys, self.clean_keys):
            spec = observation_spec[key]
            observation_spec[ckey] = spec.clone()
            if isinstance(spec, Bounded):
                observation_spec[key] = Unbounded(
                    shape=spec.shape, device=spec.device, dtype=spec.dtype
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
            "episodes_done": self.episodes_done,
            "enabled": self.enabled,
            "generator": None if g is None else g.get_state(),
            "generator_device": None if g is None else str(g.device),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.episodes_done = int(state.get("episodes_done", 0))
        self.enabled = bool(state.get("enabled", self.enabled))
        gen_state = state.get("generator")
        if gen_state is not None:
            if self.generator is None:
                self.generator = torch.Generator(device=state.get("generator_device") or "cpu")
            self.generator.set_state(gen_state)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(in_keys={self.in_keys}, clean_keys={self.clean_keys}, "
            f"sigma={self.sigma}, num_candidates={self.num_candidates}, "
            f"attack_from={self.attack_from}, active={self.active})"
        )
