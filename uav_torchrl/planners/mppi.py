"""A sampling-based model-predictive controller that knows the world: MPPI over (a_v, a_phi).

At every decision the planner copies the true world state (UAV, target, threats with their
velocities) of each running world, rolls ``samples`` action sequences of ``horizon`` steps
forward with the env's own pure transition
(:func:`~uav_torchrl.envs.world_step.advance_worlds`), scores them and executes the first
action of the exponentially weighted mean sequence (MPPI, Williams et al. 2017); the rest of
the mean, shifted by one step, warm-starts the next decision. All worlds and all samples are
one batch ``[B * K]``.

What it knows and what it does not: the dynamics, the threats' positions and velocities (and
so their future, bounces included), the target. Not the future disturbance draws: rollouts are
nominal (no disturbance) and, to stay robust to what it cannot foresee, every threat and the
border are inflated by a margin that grows as the disturbances' spread over the look-ahead
(``margin + margin_sigmas * sqrt(t) * dt * sigma_xy`` metres at step ``t``, ``t`` at most
``margin_steps`` when set). With ``disturbance_draws = M > 0`` each sequence is also rolled out
under ``M`` disturbance sequences it samples from the world's own distribution (eq. (1)'s eta,
the world's sigmas) and scores the mean over them, the chance of a crash priced in.

Score of a rollout (metres, higher is better): the progress towards the target, ``d_0 - d_t``;
a hit at step ``t`` scores as if the remaining ``horizon - t`` steps were flown at ``v_max``
towards it (sooner is better); a crash (or entering a margin) scores ``-crash_cost``, earlier
crashes lower. With ``cost_to_go="grid"`` (the default) the distance is the length of the
shortest path around the threats (at their current positions) on a grid, so the planner is not
trapped behind a threat between it and the target (with ``"euclidean"``, the straight-line
distance, it stops in front of one: 2 of 200 validation worlds lost or crashed that way).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from uav_torchrl.compiler import compiler_available
from uav_torchrl.envs.config import UAVWorldConfig
from uav_torchrl.envs.deploy import STATE_KEYS
from uav_torchrl.envs.maybe_compiled import MaybeCompiled
from uav_torchrl.envs.params import world_params
from uav_torchrl.envs.world_step import Outcome, advance_worlds
from uav_torchrl.planners.cost_to_go import GridCostToGo

__all__ = ["PlannerConfig", "MPPIPlanner", "PlannerConfigError", "rollout_step"]


class PlannerConfigError(ValueError):
    """A planner setting out of range (the message names the key)."""


@dataclass(frozen=True)
class PlannerConfig:
    """The planner's settings (its compute is ``samples * horizon`` world steps per decision)."""

    #: action sequences sampled per world and decision (K)
    samples: int = 64
    #: control steps each sequence looks ahead (H, dt each)
    horizon: int = 40
    #: MPPI refinements per decision (each resamples around the last weighted mean)
    iterations: int = 1
    #: MPPI temperature (m of score): lower follows the best sequence, higher averages more
    temperature: float = 5.0
    #: standard deviation of the sampled perturbations of a_v (in [0, 1]) and a_phi (in [-1, 1])
    noise_std: tuple[float, float] = (0.2, 0.5)
    #: clearance (m) kept from every threat and the border at every look-ahead step
    margin: float = 1.0
    #: extra clearance per standard deviation of the disturbances' displacement after t steps
    margin_sigmas: float = 2.0
    #: the margin stops growing after this many look-ahead steps (0: it grows over the whole
    #: horizon); replanning every step corrects the drift further out
    margin_steps: int = 0
    #: disturbance sequences each action sequence is rolled out under, sampled from the
    #: world's sigmas, its score their mean (0: one nominal rollout; compute x max(1, M))
    disturbance_draws: int = 0
    #: score (m) of a crash at the first look-ahead step (a crash at the last scores half of it)
    crash_cost: float = 1000.0
    #: cost-to-go of the distance: "euclidean" (straight line) or "grid" (around the threats)
    cost_to_go: str = "grid"
    #: cell size (m) of the grid cost-to-go
    grid_cell: float = 5.0
    #: decisions between recomputations of the grid cost-to-go (the threats move)
    grid_every: int = 10
    #: seed of the sampling generator
    seed: int = 0
    #: run the rollout step through torch.compile where a compiler works (one graph for all
    #: batch sizes); eager otherwise, with the same results
    compile: bool = True

    @classmethod
    def from_mapping(cls, settings) -> "PlannerConfig":
        """A config from a mapping of its fields (lists become tuples); an unknown key is
        refused by name."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(settings) - fields)
        if unknown:
            raise PlannerConfigError(f"planner: unknown key {unknown[0]!r} (known: "
                                     f"{sorted(fields)})")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()})

    def __post_init__(self) -> None:
        def bad(key, why):
            raise PlannerConfigError(f"planner.{key}={getattr(self, key)!r}: {why}")

        for key in ("samples", "horizon", "iterations", "grid_every"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                bad(key, "expected an integer >= 1")
        for key in ("margin_steps", "disturbance_draws"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                bad(key, "expected an integer >= 0")
        for key in ("temperature", "crash_cost", "grid_cell"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(key, "expected a finite number > 0")
        for key in ("margin", "margin_sigmas"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                bad(key, "expected a finite number >= 0")
        std = tuple(self.noise_std)
        if len(std) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0
                                    for v in std):
            bad("noise_std", "expected two finite numbers >= 0 (a_v, a_phi)")
        object.__setattr__(self, "noise_std", tuple(float(v) for v in std))
        if self.cost_to_go not in ("euclidean", "grid"):
            bad("cost_to_go", "expected 'euclidean' or 'grid'")


class MPPIPlanner:
    """``td -> td``: writes ``"action"`` [B, 2] from the true world state ``td["state"]``.

    Args:
        world: the world it flies in (physics, bounds, disturbances for its margin). Continuous
            actions only.
        config: :class:`PlannerConfig` (or a mapping of its fields).
        device: where it plans (default: the device of the first state it sees).

    The plan of each world is kept between calls and restarts when the world's episode does
    (``state["steps"] == 0``); worlds that ended are not planned. Deterministic under
    ``config.seed`` for the same sequence of states.
    """

    def __init__(self, world: UAVWorldConfig, config: PlannerConfig | dict | None = None,
                 device: torch.device | str | None = None) -> None:
        if not isinstance(config, PlannerConfig):
            config = PlannerConfig.from_mapping(config or {})
        if world.discrete_actions:
            raise PlannerConfigError("planner: world.discrete_actions=True, but the planner "
                                     "commands continuous (a_v, a_phi)")
        self.world, self.config = world, config
        self.device = torch.device(device) if device is not None else None
        self._params = None
        self._mean: torch.Tensor | None = None
        self._rng: torch.Generator | None = None
        self._decisions = 0
        sigma_xy = math.hypot(world.sigma_xdot, world.sigma_ydot) / math.sqrt(2)
        self._step_spread = world.dt * sigma_xy  # m: std of one step's displacement by eta
        # eta's sigmas, as the env scales its standard normal draws (m/s, m/s, rad/s)
        self._sigmas = (world.sigma_xdot, world.sigma_ydot, math.radians(world.sigma_psidot_deg))
        compile_ok = config.compile and compiler_available(
            torch.device("cpu") if device is None else torch.device(device), warn=True)
        self._grid = (GridCostToGo(world, config.grid_cell, config.margin, compile=compile_ok)
                      if config.cost_to_go == "grid" else None)
        self._step = MaybeCompiled(rollout_step, dict(dt=world.dt, substeps=world.substeps),
                                   compile_ok, "rollout step", dynamic=True, owner="MPPIPlanner")

    # -- public ---------------------------------------------------------------------------
    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get("state")
        tensordict.set("action", self.act({k: state.get(k) for k in state.keys()}))
        return tensordict

    def reset(self) -> None:
        """Forget every plan (and restart the sampling stream from the seed)."""
        self._mean, self._rng, self._decisions = None, None, 0

    def state_dict(self) -> dict:
        """What the next decisions depend on: the plans, the sampling stream, the decision
        count and the grid cost-to-go (a planner loaded with it plans as this one would)."""
        grid = None if self._grid is None else self._grid.field
        return {"mean": self._mean, "rng": None if self._rng is None else self._rng.get_state(),
                "rng_device": None if self._rng is None else str(self._rng.device),
                "decisions": self._decisions, "grid": grid}

    def load_state_dict(self, state: dict) -> None:
        """Continue from :meth:`state_dict`'s state."""
        self._mean, self._decisions = state["mean"], int(state["decisions"])
        self._rng = None
        if state["rng"] is not None:
            self._rng = torch.Generator(device=state["rng_device"])
            self._rng.set_state(state["rng"])
        if self._grid is not None:
            self._grid.field = state["grid"]

    @torch.no_grad()
    def act(self, state: dict[str, torch.Tensor]) -> torch.Tensor:
        """The action ``[B, 2]`` for world states ``state`` (dict of ``[B, ...]`` tensors)."""
        missing = [k for k in STATE_KEYS if k not in state]
        if missing:
            raise KeyError(f"MPPIPlanner: the world state lacks {missing[0]!r} (it plans on a "
                           f"copy of the env's 'state' entry, keys {list(STATE_KEYS)})")
        dev = self.device or state["position"].device
        b = state["position"].shape[0]
        if self._params is None or self._params["g"].device != dev:
            self._params = dict(world_params(self.world, dev).items())
        if self._mean is None or self._mean.shape[0] != b:
            self._mean = self._default_plan(b, dev)
            self._rng = torch.Generator(device=dev).manual_seed(self.config.seed)
        state = {k: v.to(dev) for k, v in state.items()}
        fresh = state["steps"] == 0
        self._mean = torch.where(fresh.view(-1, 1, 1), self._default_plan(b, dev), self._mean)
        running = (state["outcome"] == int(Outcome.RUNNING)).nonzero().squeeze(-1)
        if self._grid is not None and (self._decisions % self.config.grid_every == 0
                                       or bool(fresh.any())):
            self._grid.update(state, running)  # a world that ended needs no field
        self._decisions += 1
        action = self._mean[:, 0].clone()
        if running.numel():
            sub = {k: v.index_select(0, running) for k, v in state.items()}
            mean = self.plan(sub, self._mean.index_select(0, running), running)
            action[running] = mean[:, 0]
            shifted = torch.cat((mean[:, 1:], mean[:, -1:]), 1)
            self._mean = self._mean.index_copy(0, running, shifted)
        return action

    def plan(self, state: dict[str, torch.Tensor], mean: torch.Tensor,
             worlds: torch.Tensor | None = None) -> torch.Tensor:
        """The refined mean action sequence ``[n, H, 2]`` of ``n`` worlds from ``mean``.

        ``worlds``: the rows of these worlds in the grid cost-to-go (default ``0..n-1``).
        """
        c = self.config
        n, k, h = mean.shape[0], c.samples, c.horizon
        std = torch.tensor(c.noise_std, device=mean.device)
        low = torch.tensor([0.0, -1.0], device=mean.device)
        high = torch.tensor([1.0, 1.0], device=mean.device)
        rollouts = {key: v.unsqueeze(1) for key, v in state.items()}  # [n, 1, ...]: shared
        rows = torch.arange(n, device=mean.device) if worlds is None else worlds
        for _ in range(c.iterations):
            noise = torch.randn((n, k, h, 2), generator=self._rng, device=mean.device) * std
            noise[:, 0] = 0.0  # the mean itself is always among the candidates
            seqs = torch.clamp(mean.unsqueeze(1) + noise, low, high)
            prims = self._primitives(h, mean.device)
            fixed = min(prims.shape[0], k - 1)
            seqs[:, 1:1 + fixed] = prims[:fixed]
            score = self.score(rollouts, seqs, rows)
            weights = torch.softmax((score - score.amax(1, keepdim=True)) / c.temperature, 1)
            mean = (weights.view(n, k, 1, 1) * seqs).sum(1)
        return mean

    def score(self, state: dict[str, torch.Tensor], actions: torch.Tensor,
              rows: torch.Tensor) -> torch.Tensor:
        """Scores ``[n, K]`` (m) of rolling ``actions`` ``[n, K, H, 2]`` from ``state``, whose
        entries have dims ``[n, 1]`` (each world's state, shared by its ``K`` rollouts: the
        threats move once per world, the UAV once per rollout). With ``disturbance_draws = M``
        every sequence is rolled out ``M`` times under sampled disturbances (rollouts
        ``[n, K * M]``) and scores their mean."""
        c, w = self.config, self.world
        n, k0, h = actions.shape[:3]
        draws = c.disturbance_draws
        dev = actions.device
        eta = None
        if draws:
            actions = actions.repeat_interleave(draws, 1)  # rollout k * M + m: sequence k, draw m
            sigmas = torch.tensor(self._sigmas, device=dev)
            eta = torch.randn((n, k0 * draws, h, 3), generator=self._rng, device=dev) * sigmas
        k = actions.shape[1]
        d0 = self._distance(state["position"], state, rows)  # [n, 1]
        score = torch.zeros((n, k), device=dev)
        alive = torch.ones((n, k), dtype=torch.bool, device=dev)
        s = state
        for t in range(h):
            # per-step constants as tensors: one compiled graph serves every step
            grown = min(t + 1, c.margin_steps) if c.margin_steps else t + 1
            margin = torch.tensor(c.margin + c.margin_sigmas * math.sqrt(grown) * self._step_spread,
                                  device=dev)
            crash_score = torch.tensor(-c.crash_cost * (1 - 0.5 * t / h), device=dev)
            hit_score = d0 + (h - t - 1) * w.v_max * w.dt
            # eta's step as its own contiguous tensor: a view's storage offset changes with t,
            # and the compiled step would be traced again for each offset; None: nominal
            eta_t = None if eta is None else eta[:, :, t].contiguous()
            s, score, alive = self._step(s, actions[:, :, t], eta_t, score, alive, margin,
                                         crash_score, hit_score, self._params)
        score = torch.where(alive, d0 - self._distance(s["position"], s, rows), score)
        return score.view(n, k0, draws).mean(-1) if draws else score

    # -- helpers --------------------------------------------------------------------------
    def _distance(self, position: torch.Tensor, state: dict, rows: torch.Tensor) -> torch.Tensor:
        """Distance (m) still to fly from ``position`` ``[n, j, 2]`` in worlds ``rows`` ``[n]``."""
        if self._grid is not None:
            j = position.shape[1]
            return self._grid.distance(position.reshape(-1, 2),
                                       rows.repeat_interleave(j)).view(-1, j)
        return torch.linalg.vector_norm(state["target"] - position, dim=-1)

    def _default_plan(self, b: int, dev) -> torch.Tensor:
        """Full speed, wings level: a_v = 0 commands v_max (eq. (2)), a_phi = 0."""
        return torch.zeros((b, self.config.horizon, 2), device=dev)

    def _primitives(self, h: int, dev) -> torch.Tensor:
        """Six fixed sequences ``[6, H, 2]``: full speed or braking, each with the wings level
        or a hard turn either way (what an escape from a threat ahead needs)."""
        a_v = torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0, 1.0], device=dev)
        a_phi = torch.tensor([0.0, 1.0, -1.0, 0.0, 1.0, -1.0], device=dev)
        return torch.stack((a_v, a_phi), -1).view(6, 1, 2).expand(6, h, 2)


def rollout_step(state: dict[str, torch.Tensor], action: torch.Tensor, eta: torch.Tensor | None,
                 score: torch.Tensor, alive: torch.Tensor, margin: torch.Tensor,
                 crash_score: torch.Tensor, hit_score: torch.Tensor, params: dict[str, torch.Tensor],
                 *, dt: float, substeps: int) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """One look-ahead step of ``K`` rollouts per world (pure, compiled by the planner).

    ``state``: UAV entries ``[n, K]`` (``[n, 1]`` at the first step), threats and target
    ``[n, 1]``; ``action`` ``[n, K, 2]``; ``eta`` the disturbances of eq. (1), ``[n, K, 3]`` or
    ``[n, 1, 3]`` (m/s, m/s, rad/s), ``None`` for a nominal rollout. A rollout still ``alive`` that
    crashes or comes closer than ``margin`` (m) to a threat or the border scores
    ``crash_score``; one that hits scores ``hit_score`` ``[n, 1]``. Returns the next state, the
    scores and who is still alive.
    """
    if eta is None:
        # zeros made here, not sliced from a zero eta: the compiled nominal step stays the graph
        # (and so the rounding) of the planner's committed flights
        n = action.shape[0]
        eta_xy, eta_psi = action.new_zeros((n, 1, 2)), action.new_zeros((n, 1))
    else:
        eta_xy, eta_psi = eta[..., :2], eta[..., 2]
    nxt, clearance = advance_worlds(state, action[..., 0], action[..., 1], eta_xy, eta_psi,
                                    params, dt=dt, substeps=substeps, fixed_speed=False)
    outcome = nxt["outcome"]
    crash = alive & ((outcome == int(Outcome.CRASH)) | (clearance < margin))
    hit = alive & ~crash & (outcome == int(Outcome.HIT))
    score = torch.where(crash, crash_score, torch.where(hit, hit_score, score))
    return nxt, score, alive & ~crash & ~hit
