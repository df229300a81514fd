"""Mixed exploration (paper Algorithm 3): annealed eps-uniform actions, else actor + OU noise.

Algorithm 3 is exactly TorchRL's :class:`~torchrl.modules.EGreedyModule` placed after an
:class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule`: the OU module adds its noise to
the actor's action and projects it onto the spec, then the eps-greedy module replaces the
action by a uniform one with probability ``eps``.  :class:`MixedExploration` is that pair.
The one part written here is the paper's schedule: :class:`PaperEGreedyModule` anneals
``eps_t = max(eps_0 - t * eps_lr * eps_grad, eps_min)`` in closed form from a frame
counter, where ``EGreedyModule.step(frames)`` runs a Python loop of ``frames`` float32
decrements (``O(frames)`` per call, and it drifts: 4.8e-5 above the paper's value after
10,000 frames, see ``tests/test_mixed_exploration.py``).
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, OneHot, TensorSpec
from torchrl.modules import AdditiveGaussianModule, EGreedyModule, OrnsteinUhlenbeckProcessModule

__all__ = ["MixedExploration", "PaperEGreedyModule"]


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def _frames(frames: Any) -> int:
    if isinstance(frames, bool) or int(frames) != frames or frames < 0:
        raise ValueError(f"frames must be a non-negative integer, got {frames}")
    return int(frames)


class PaperEGreedyModule(EGreedyModule):
    r"""``EGreedyModule`` with the paper's linear schedule, in closed form.

    ``eps_t = max(eps_init - t * eps_decay, eps_end)`` after :meth:`step` was told ``t``
    frames in total (Algorithm 4, line 15: ``eps_t = max(eps_{t-1} - alpha_eps * grad_eps,
    eps_min)`` once per frame).  ``eps`` and the frame counter ``frames`` are buffers, so
    the schedule is in ``state_dict``.  Sampling is ``EGreedyModule``'s: one uniform draw
    per batch entry against ``eps``, a uniform action from the spec where it is lower.

    Args:
        spec: the (unbatched) action spec of the uniform branch.
        eps_init: ``eps_0``.
        eps_end: the floor ``eps_min`` (must be ``<= eps_init``).
        eps_decay: decrease per frame, ``alpha_eps * grad_eps`` (>= 0).

    Keyword Args:
        action_key, device: as for ``EGreedyModule``.
    """

    def __init__(
        self,
        spec: TensorSpec,
        eps_init: float,
        eps_end: float,
        eps_decay: float,
        *,
        action_key: NestedKey = "action",
        device: torch.device | str | None = None,
    ) -> None:
        _check(eps_decay >= 0.0, f"eps_decay must be >= 0, got {eps_decay}")
        super().__init__(spec, eps_init=float(eps_init), eps_end=float(eps_end),
                         action_key=action_key, device=device)
        self.eps_decay = float(eps_decay)
        self._bounds = (float(eps_init), float(eps_end))  # host copies: no device read per step
        self.register_buffer("frames", torch.zeros((), dtype=torch.int64, device=device))

    def eps_at(self, frames: int | torch.Tensor) -> torch.Tensor:
        """``max(eps_init - frames * eps_decay, eps_end)`` (float32 scalar, computed in float64)."""
        frames = torch.as_tensor(frames, device=self.eps.device).double()
        eps_init, eps_end = self._bounds
        eps = frames.mul(-self.eps_decay).add_(eps_init).clamp_min_(eps_end)
        return eps.float()

    def step(self, frames: int = 1) -> None:
        """Advance the schedule by ``frames`` collected frames (no loop, no host sync)."""
        self.frames.add_(_frames(frames))
        self.eps.copy_(self.eps_at(self.frames))


class MixedExploration(TensorDictModuleBase):
    r"""Paper Algorithm 3 as a TorchRL exploration module, placed after the actor.

    For every batch entry ``b`` (all at once, no loop)::

        N_b <- N_b + theta (mu - N_b) dt + sigma sqrt(dt) W_b      # every call, N_b = 0 at is_init
        if U_b < eps_t:   a_b = Uniform(spec)
        else:             a_b = clip(mu(s_b) + N_b, spec)

    which is ``ou`` (:class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule`) followed by
    ``egreedy`` (:class:`PaperEGreedyModule`), both TorchRL modules.  The OU process
    advances for every world at every call, whichever branch is taken, so its
    autocorrelation is that of the env's clock; it restarts from 0 where ``is_init`` is set
    (add :class:`~torchrl.envs.InitTracker` to the env) and its state travels in the
    tensordict (``"_ou_prev_noise"``, ``"_ou_steps"``), as collectors and ``env.rollout``
    carry it.  ``eps_t = max(eps_0 - t * eps_lr * eps_grad, eps_min)`` with ``t`` the
    frames passed to :meth:`step` (paper: ``eps_0=0.5, eps_lr=1e-4, eps_grad=0.4,
    eps_min=1e-4``: ``eps`` falls by ``4e-5`` per frame and reaches ``eps_min`` after
    12,498 frames).

    ``noise="gaussian"`` replaces the OU process by TorchRL's
    :class:`~torchrl.modules.AdditiveGaussianModule`: ``a_b = clip(mu(s_b) + gaussian_sigma W_b)``
    with ``W_b`` drawn afresh at every call (white noise; docs/modelling-choices.md says why the
    training pipeline uses it).

    Variants: ``eps_init=0`` (or ``eps_init < eps_min``: ``eps`` then stays at
    ``eps_init``; at 0 the eps-greedy module never runs nor draws) is plain OU exploration (paper Eq.
    15); ``ou_enabled=False`` (and any discrete spec) is plain annealed eps-greedy.

    OU time step: the paper gives none, so ``ou_dt=1.0`` (one increment per env step, the
    usual DDPG implementation ``N += theta*(mu-N) + sigma*W``); TorchRL's module defaults to
    ``dt=0.01``.

    Randomness comes from torch's global generator, as in every TorchRL exploration module:
    seed it (``torch.manual_seed``) and checkpoint it (``torch.get_rng_state``) with the run.
    Draw order per call: OU ``randn [*B, *action]``, then ``rand [*B]`` for the branch and the
    spec's uniform sample.  Acts only under ``ExplorationType.RANDOM`` (or when no
    exploration type is set); any other mode returns the input unchanged and draws nothing.
    ``state_dict`` holds ``eps`` and the frame counter.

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
        ou_enabled (bool): if ``False`` the greedy branch is the actor's action without
            noise. Default ``True``.
        noise (str): ``"ou"`` (Algorithm 3) or ``"gaussian"`` (white noise). Default ``"ou"``.
        gaussian_sigma (float): std of the white noise, action units. Default 0.1.
        action_key (NestedKey): action entry to modify. Default ``"action"``.
        is_init_key (NestedKey): episode-start flag written by ``InitTracker``. Default
            ``"is_init"``.
        device (torch.device, optional): device of the buffers (the policy's device).
    """

    def __init__(
        self,
        spec: TensorSpec,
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
        noise: str = "ou",
        gaussian_sigma: float = 0.1,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        device: torch.device | str | None = None,
    ) -> None:
        _check(0.0 <= eps_init <= 1.0, f"eps_init must be in [0, 1], got {eps_init}")
        _check(0.0 <= eps_min <= 1.0, f"eps_min must be in [0, 1], got {eps_min}")
        _check(eps_lr >= 0.0, f"eps_lr must be >= 0, got {eps_lr}")
        _check(eps_grad >= 0.0, f"eps_grad must be >= 0, got {eps_grad}")
        _check(ou_theta >= 0.0, f"ou_theta must be >= 0, got {ou_theta}")
        _check(ou_sigma >= 0.0, f"ou_sigma must be >= 0, got {ou_sigma}")
        _check(ou_dt > 0.0, f"ou_dt must be > 0, got {ou_dt}")
        _check(noise in ("ou", "gaussian"), f"noise must be 'ou' or 'gaussian', got {noise!r}")
        _check(gaussian_sigma >= 0.0, f"gaussian_sigma must be >= 0, got {gaussian_sigma}")
        if isinstance(spec, Composite):
            spec = spec[action_key]
        if not isinstance(spec, (Bounded, Categorical, OneHot)):
            raise ValueError(
                "MixedExploration needs a Bounded, Categorical or OneHot action spec to "
                f"draw uniform actions, got {type(spec).__name__}"
            )
        super().__init__()
        self.action_spec = spec
        self.action_key = action_key
        if spec.dtype.is_floating_point:
            self.register_buffer("_low", spec.space.low.to(device=device, dtype=spec.dtype).clone())
            self.register_buffer("_high", spec.space.high.to(device=device, dtype=spec.dtype).clone())
        self.eps_init = float(eps_init)
        self.eps_min = float(eps_min)
        self.eps_lr = float(eps_lr)
        self.eps_grad = float(eps_grad)
        self.ou_enabled = bool(ou_enabled) and spec.dtype.is_floating_point
        self.noise = noise
        if not self.ou_enabled:
            self.ou = None
        elif noise == "gaussian":
            self.ou = AdditiveGaussianModule(
                spec, sigma_init=float(gaussian_sigma), sigma_end=float(gaussian_sigma),
                annealing_num_steps=1, action_key=action_key, device=device,
            )
        else:
            self.ou = OrnsteinUhlenbeckProcessModule(
                spec, eps_init=1.0, eps_end=1.0, theta=ou_theta, mu=ou_mu, sigma=ou_sigma,
                dt=ou_dt, action_key=action_key, is_init_key=is_init_key, device=device,
                safe=False,  # clipped below: one clamp instead of the spec's checked projection
            )
        # eps_init < eps_min: eps stays at eps_init (0: the eps-greedy branch never runs)
        self.egreedy = PaperEGreedyModule(spec, eps_init, min(eps_min, eps_init), self.eps_decay,
                                          action_key=action_key, device=device)
        self._uniform_branch = self.eps_init > 0.0
        parts = [m for m in (self.ou, self.egreedy) if m is not None]
        self.in_keys = sorted({k for m in parts for k in m.in_keys}, key=str)
        self.out_keys = sorted({k for m in parts for k in m.out_keys}, key=str)
        if self.ou is not None and noise == "ou":
            self.in_keys = sorted(set(self.in_keys) | {is_init_key, *self.ou.ou.out_keys}, key=str)

    # ------------------------------------------------------------- annealing
    @property
    def eps_decay(self) -> float:
        """Decrease of eps per frame, ``eps_lr * eps_grad``."""
        return self.eps_lr * self.eps_grad

    @property
    def eps(self) -> torch.Tensor:
        """Current probability of a uniform action (float32 scalar tensor)."""
        return self.egreedy.eps

    @property
    def frames(self) -> torch.Tensor:
        """Frames told to :meth:`step` so far (int64 scalar tensor)."""
        return self.egreedy.frames

    def eps_at(self, frames: int | torch.Tensor) -> torch.Tensor:
        """The schedule's value after ``frames`` frames (does not change the module)."""
        return self.egreedy.eps_at(frames)

    def step(self, frames: int = 1) -> None:
        """Anneal eps by ``frames`` env frames at once (closed form, no loop)."""
        self.egreedy.step(frames)

    # --------------------------------------------------------------- forward
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Replace ``action_key`` by the explored action; see the class docstring."""
        if self.ou is not None:
            tensordict = self.ou(tensordict)
            action = tensordict.get(self.action_key)
            tensordict.set(self.action_key, torch.minimum(torch.maximum(action, self._low), self._high))
        if self._uniform_branch:
            tensordict = self.egreedy(tensordict)
        return tensordict

    # TensorDictModuleBase.__repr__ lists keys only; nn.Module's shows the schedule
    # (extra_repr) and the two TorchRL modules it is built on
    __repr__ = torch.nn.Module.__repr__

    def extra_repr(self) -> str:
        return (f"eps_init={self.eps_init}, eps_min={self.eps_min}, "
                f"eps_decay={self.eps_decay:g}, ou_enabled={self.ou_enabled}, noise={self.noise!r}")
