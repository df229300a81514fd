"""Mixed exploration (paper Algorithm 3): annealed eps-greedy uniform actions + OU noise.

With probability ``eps_t`` (one Bernoulli draw per world) the action is replaced by a
uniform sample from the action spec; otherwise it is ``clip(mu(s) + N_t)`` with ``N_t``
an Ornstein-Uhlenbeck process per world.  ``eps`` anneals linearly per frame
(Algorithm 4, line 15) and is computed in closed form from a frame counter.
"""
from __future__ import annotations

import math
import warnings
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, OneHot, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type

__all__ = ["MixedExploration"]


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


class MixedExploration(TensorDictModuleBase):
    r"""Paper Algorithm 3 as a TorchRL exploration module, placed after the actor.

    For every world ``b`` in the batch (all worlds at once, no loop)::

        if U_b < eps_t:   a_b = Uniform(a_low, a_high)                  # from the spec
        else:             N_b <- N_b + theta (mu - N_b) dt + sigma sqrt(dt) W_b
                          a_b = clip(mu(s_b) + N_b, a_low, a_high)        # spec.project

    and ``eps_t = max(eps_0 - t * eps_lr * eps_grad, eps_min)`` where ``t`` counts the
    frames passed to :meth:`step` (paper: ``eps_0=0.5, eps_lr=1e-4, eps_grad=0.4,
    eps_min=1e-4``, so ``eps`` falls by ``4e-5`` per frame and reaches ``eps_min`` after
    12,498 frames).  If ``eps_init < eps_min`` then ``eps`` stays at ``eps_init``: with
    ``eps_init=0.0`` the module is plain OU-DDPG exploration (paper Eq. 15); with
    ``ou_enabled=False`` it is plain annealed eps-greedy around the actor's action.

    OU process: the paper gives no time step, so ``ou_dt=1.0`` (one increment per env
    step, the usual DDPG implementation: ``N += theta*(mu-N) + sigma*W``); note TorchRL's
    :class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule` defaults to ``dt=0.01``.
    ``N`` starts at 0 for each episode: rows whose ``is_init`` flag is set (add
    :class:`~torchrl.envs.InitTracker` to the env) are zeroed before the increment, so a
    world's first action of an episode carries noise ``sigma*sqrt(dt)*W``.  The process
    advances for every world at every call, whichever branch is taken, so its
    autocorrelation is that of the env's clock.  OU noise is applied only to
    floating-point action specs; discrete specs get the eps-greedy branch only.

    State: like TorchRL's OU module, the per-world noise travels in the tensordict
    (``noise_key``, shape ``[*B, *action_shape]``), which is what collectors and
    ``env.rollout`` carry from step to step.  The last noise written is also kept in the
    module and used when the input tensordict has no ``noise_key`` (e.g. a hand-written
    loop that builds a fresh tensordict each step, or a resumed run).  ``eps`` and the
    frame counter are registered buffers; the last noise and the generator state are the
    module's extra state.  All of it is in :meth:`state_dict`, so a module restored from
    it produces the same actions as the original given the same inputs.

    Acts only under ``ExplorationType.RANDOM`` (or when no exploration type is set, as
    TorchRL's exploration modules do); any other mode returns the input unchanged.

    Args:
        spec (TensorSpec): the *unbatched* action spec (``env.action_spec_unbatched``), or a
            :class:`~torchrl.data.Composite` holding it under ``action_key``.  Must be
            :class:`~torchrl.data.Bounded`, :class:`~torchrl.data.Categorical` or
            :class:`~torchrl.data.OneHot` so that a uniform action is defined.

    Keyword Args:
        eps_init (float): ``eps_0``, probability of a uniform action at frame 0. Default 0.5.
        eps_min (float): lower bound of ``eps``. Default 1e-4.
        eps_lr (float): ``alpha_eps``. Default 1e-4.
        eps_grad (float): ``nabla eps``; ``eps`` decreases by ``eps_lr * eps_grad`` per frame.
            Default 0.4.
        ou_mu (float): OU long-run mean ``u``, action units. Default 0.0.
        ou_theta (float): OU mean-reversion rate per unit time. Default 0.15.
        ou_sigma (float): OU diffusion, action units per sqrt(unit time). Default 0.4.
        ou_dt (float): OU time step per env step. Default 1.0.
        ou_enabled (bool): if ``False`` the greedy branch uses the actor's action without
            noise (pure eps-greedy). Default ``True``.
        action_key (NestedKey): action entry to modify. Default ``"action"``.
        is_init_key (NestedKey): episode-start flag written by ``InitTracker``. Default
            ``"is_init"``.
        noise_key (NestedKey): where the per-world OU noise is carried. Default
            ``"_mixed_ou_noise"``.
        uniform_key (NestedKey, optional): if given, a bool ``[*B]`` entry telling which
            worlds took the uniform branch is written there (for logging). Default ``None``.
        generator (torch.Generator, optional): source of all random draws. Default: a
            fresh generator seeded with ``seed``, or the global RNG if ``seed`` is ``None``.
        seed (int, optional): seed for a private generator (exclusive with ``generator``).
        device (torch.device, optional): device of the buffers.
    """

    def __init__(
        self,
        spec: TensorSpec | None,
        *,
        eps_init: float = 0.5,
        eps_min: float = 1e-4,
        eps_lr: float = 1e-4,
        eps_grad: float = 0.4,
        ou_mu: float = 0.0,
        ou_theta: float = 0.15,
        ou_sigma: float = 0.4,
        ou_dt: float = 1.0,
        ou_enabled: bool = True,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        noise_key: NestedKey = "_mixed_ou_noise",
        uniform_key: NestedKey | None = None,
        generator: torch.Generator | None = None,
        seed: int | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        _check(0.0 <= eps_init <= 1.0, f"eps_init must be in [0, 1], got {eps_init}")
        _check(0.0 <= eps_min <= 1.0, f"eps_min must be in [0, 1], got {eps_min}")
        _check(eps_lr >= 0.0, f"eps_lr must be >= 0, got {eps_lr}")
        _check(eps_grad >= 0.0, f"eps_grad must be >= 0, got {eps_grad}")
        _check(ou_theta >= 0.0, f"ou_theta must be >= 0, got {ou_theta}")
        _check(ou_sigma >= 0.0, f"ou_sigma must be >= 0, got {ou_sigma}")
        _check(ou_dt > 0.0, f"ou_dt must be > 0, got {ou_dt}")
        if generator is not None and seed is not None:
            raise ValueError(
                f"pass either generator or seed, not both (got seed={seed})"
            )
        super().__init__()
        self.action_key = action_key
        self.is_init_key = is_init_key
        self.noise_key = noise_key
        self.uniform_key = uniform_key
        self.in_keys = [action_key]
        self.out_keys = [action_key, noise_key] + (
            [uniform_key] if uniform_key is not None else []
        )

        self.eps_init = float(eps_init)
        self.eps_min = float(eps_min)
        self.eps_lr = float(eps_lr)
        self.eps_grad = float(eps_grad)
        self.ou_mu = float(ou_mu)
        self.ou_theta = float(ou_theta)
        self.ou_sigma = float(ou_sigma)
        self.ou_dt = float(ou_dt)
        self.ou_enabled = bool(ou_enabled)

        self.register_buffer(
            "eps", torch.tensor(self.eps_init, dtype=torch.float32, device=device)
        )
        self.register_buffer("frames", torch.zeros((), dtype=torch.int64, device=device))

        if generator is None and seed is not None:
            generator = torch.Generator(device=device or "cpu").manual_seed(int(seed))
        self.generator = generator
        self._last_noise: torch.Tensor | None = None
        self._warned_is_init = False
        self._spec: TensorSpec | None = None
        if spec is not None:
            self.spec = spec

    # ------------------------------------------------------------------ spec
    @property
    def spec(self) -> TensorSpec | None:
        """The (unbatched) action spec leaf."""
        return self._spec

    @spec.setter
    def spec(self, value: TensorSpec) -> None:
        if isinstance(value, Composite):
            value = value[self.action_key]
        if not isinstance(value, (Bounded, Categorical, OneHot)):
            raise ValueError(
                "MixedExploration needs a Bounded, Categorical or OneHot action spec to "
                f"draw uniform actions, got {type(value).__name__}"
            )
        self._spec = value

    # ------------------------------------------------------------- annealing
    @property
    def eps_decay(self) -> float:
        """Decrease of eps per frame, ``eps_lr * eps_grad``."""
        return self.eps_lr * self.eps_grad

    def eps_at(self, frames: int | torch.Tensor) -> torch.Tensor:
        """Closed form ``max(eps_0 - frames * eps_lr * eps_grad, min(eps_min, eps_0))``."""
        frames = torch.as_tensor(frames, dtype=torch.float64, device=self.eps.device)
        floor = min(self.eps_min, self.eps_init)
        return (self.eps_init - frames * self.eps_decay).clamp_min(floor).to(torch.float32)

    def step(self, frames: int = 1) -> None:
        """Anneal eps by ``frames`` env frames at once (closed form, no loop)."""
        if isinstance(frames, bool) or int(frames) != frames or frames < 0:
            raise ValueError(f"frames must be a non-negative integer, got {frames}")
        self.frames.add_(int(frames))
        self.eps.copy_(self.eps_at(self.frames))

    # ---------------------------------------------------------------- random
    def _rand(self, shape: torch.Size, device: torch.device) -> torch.Tensor:
        g = self.generator
        dev = g.device if g is not None else device
        return torch.rand(shape, generator=g, device=dev).to(device)

    def _randn(self, shape: torch.Size, device: torch.device) -> torch.Tensor:
        g = self.generator
        dev = g.device if g is not None else device
        return torch.randn(shape, generator=g, device=dev).to(device)

    def _uniform_action(
        self, batch_shape: torch.Size, like: torch.Tensor
    ) -> torch.Tensor:
        spec = self._spec
        shape = (*batch_shape, *spec.shape)
        if isinstance(spec, Bounded):
            low = spec.space.low.to(like.device)
            high = spec.space.high.to(like.device)
            u = self._rand(shape, like.device)
            if spec.dtype.is_floating_point:
                return (low + (high - low) * u).to(like.dtype)
            # integer box: uniform over {low, ..., high}
            n = (high - low + 1).to(torch.float64)
            return (low + torch.floor(u.double() * n).clamp_max(n - 1)).to(spec.dtype)
        if isinstance(spec, Categorical):
            n = spec.space.n
            u = self._rand(shape, like.device)
            return torch.floor(u * n).clamp_max(n - 1).to(spec.dtype)
        # OneHot: last dim of the spec is the one-hot dim
        n = spec.space.n
        u = self._rand(shape[:-1], like.device)
        idx = torch.floor(u * n).clamp_max(n - 1).long()
        return torch.nn.functional.one_hot(idx, n).to(spec.dtype)

    # --------------------------------------------------------------- forward
    def _prev_noise(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        prev = tensordict.get(self.noise_key, None)
        if prev is None:
            last = self._last_noise
            if last is not None and last.shape == action.shape:
                prev = last.to(action.device)
            else:
                prev = torch.zeros_like(action)
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is None:
            if not self._warned_is_init:
                warnings.warn(
                    f"{type(self).__name__}: no '{self.is_init_key}' entry in the input; "
                    "OU noise is never reset. Append torchrl.envs.InitTracker() to the env.",
                    stacklevel=3,
                )
                self._warned_is_init = True
            return prev
        batch_ndim = action.ndim - self._spec.ndim
        is_init = is_init.reshape((*action.shape[:batch_ndim], -1)).any(-1)
        is_init = is_init.reshape((*is_init.shape, *([1] * self._spec.ndim)))
        return torch.where(is_init, torch.zeros_like(prev), prev)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Replace ``action_key`` by the explored action; see the class docstring."""
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        if self._spec is None:
            raise RuntimeError(f"{type(self).__name__}.spec must be set before forward()")
        action = tensordict.get(self.action_key)
        spec = self._spec
        batch_shape = action.shape[: action.ndim - spec.ndim]
        if tuple(action.shape[action.ndim - spec.ndim :]) != tuple(spec.shape):
            raise ValueError(
                f"action shape {tuple(action.shape)} does not end with the spec shape "
                f"{tuple(spec.shape)}; pass the unbatched action spec"
            )
        take_uniform = self._rand(batch_shape, action.device) < self.eps.to(action.device)
        uniform = self._uniform_action(batch_shape, action)

        greedy = action
        if self.ou_enabled and spec.dtype.is_floating_point:
            prev = self._prev_noise(tensordict, action)
            w = self._randn(action.shape, action.device)
            noise = (
                prev
                + self.ou_theta * (self.ou_mu - prev) * self.ou_dt
                + self.ou_sigma * math.sqrt(self.ou_dt) * w
            )
            tensordict.set(self.noise_key, noise)
            self._last_noise = noise.detach()
            greedy = spec.project(action + noise)
        elif spec.dtype.is_floating_point:
            greedy = spec.project(action)

        mask = take_uniform.reshape((*batch_shape, *([1] * spec.ndim)))
        tensordict.set(self.action_key, torch.where(mask, uniform.to(greedy.dtype), greedy))
        if self.uniform_key is not None:
            tensordict.set(self.uniform_key, take_uniform)
        return tensordict

    # ----------------------------------------------------------------- state
    def get_extra_state(self) -> dict[str, Any]:
        return {
            "last_noise": None if self._last_noise is None else self._last_noise.clone(),
            "generator": None if self.generator is None else self.generator.get_state(),
            "generator_device": None if self.generator is None else str(self.generator.device),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        noise = state.get("last_noise")
        self._last_noise = None if noise is None else noise.to(self.eps.device).clone()
        gen_state = state.get("generator")
        if gen_state is not None:
            if self.generator is None:
                self.generator = torch.Generator(
                    device=state.get("generator_device") or "cpu"
                )
            self.generator.set_state(gen_state)

    def extra_repr(self) -> str:
        return (
            f"eps_init={self.eps_init}, eps_min={self.eps_min}, eps_decay={self.eps_decay:g}, "
            f"ou(mu={self.ou_mu}, theta={self.ou_theta}, sigma={self.ou_sigma}, "
            f"dt={self.ou_dt}, enabled={self.ou_enabled})"
        )
