"""``UAVWorldEnv``: the paper's fixed-wing UAV among moving threats, batched over worlds."""

from __future__ import annotations

import math
from typing import Any, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from uav_torchrl.envs.config import Scenario, UAVWorldConfig
from uav_torchrl.envs.deploy import deploy_random, deploy_scenario
from uav_torchrl.envs.world_step import Outcome, observe, sense, world_step

__all__ = ["UAVWorldEnv"]


class UAVWorldEnv(EnvBase):
    """A batch of ``B`` independent UAV worlds (paper Sections 2 and 4.1).

    Args:
        config: a :class:`UAVWorldConfig` or a mapping of its fields (default: the paper's).
        batch_size: number of worlds ``B >= 1`` (int or ``[B]``).
        device: torch device of all tensors.
        seed: seed of the env's own ``torch.Generator`` (random if None).
        scenario: a fixed :class:`Scenario` (or a mapping of its fields) replayed at every
            reset instead of random deployment.
        **overrides: config fields overriding ``config`` (e.g. ``num_threats=0``).

    Action (``"action"``): ``[B, 2]`` = (a_v in [0, 1], a_phi in [-1, 1]); finite values
    outside the bounds are clipped. With ``discrete_actions=True``: ``[B]`` int in {0, 1, 2}
    meaning a_phi in {-1, 0, 1} at ``discrete_speed``.

    Output keys (all ``[B, ...]``): ``observation`` (38 normalised values of eq. (3)),
    ``position`` [2] m, ``velocity`` [2] m/s, ``heading`` [1] rad, ``roll`` [1] rad,
    ``speed`` [1] m/s, ``ranges`` [30] m, ``target`` [2] m, ``outcome`` [1]
    (:class:`Outcome`), ``path_length`` [1] m and ``flight_time`` [1] s since reset; after a
    step ``reward`` [1], ``terminated`` (hit or crash), ``truncated`` (lost) and ``done``.

    State of the worlds (UAVs, targets, threats) is kept on the env in :attr:`state`; physics
    and reward constants in :attr:`params`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    batch_locked = True

    def __init__(
        self,
        config: UAVWorldConfig | Mapping[str, Any] | None = None,
        *,
        batch_size: int | torch.Size | tuple | list = 1,
        device: torch.device | str | None = None,
        seed: int | None = None,
        scenario: Scenario | Mapping[str, Any] | None = None,
        **overrides: Any,
    ) -> None:
        self.config = UAVWorldConfig.from_overrides(config, **overrides)
        b = _batch_size(batch_size)
        super().__init__(device=torch.device(device) if device is not None else torch.device("cpu"),
                         batch_size=torch.Size([b]))
        if scenario is not None and not isinstance(scenario, Scenario):
            scenario = Scenario(**dict(scenario))
        if scenario is not None:
            scenario.validate(self.config)
        self.scenario = scenario
        self.params = self._make_params()
        self._make_specs()
        self.state: TensorDict | None = None
        self._last_ranges: torch.Tensor | None = None
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # -- construction -----------------------------------------------------------------------
    @property
    def num_worlds(self) -> int:
        return self.batch_size[0]

    @property
    def num_threats(self) -> int:
        return (len(self.scenario.threat_radii) if self.scenario is not None
                else self.config.threat_count)

    def _make_params(self) -> TensorDict:
        c = self.config
        kw = dict(device=self.device, dtype=torch.float32)
        half = math.radians(c.sensor_half_angle_deg)
        offsets = torch.linspace(-half, half, c.num_rays, **kw) if c.num_rays > 1 else torch.zeros(1, **kw)
        x_mid, y_mid = sum(c.x_range) / 2, sum(c.y_range) / 2
        x_half, y_half = (c.x_range[1] - c.x_range[0]) / 2, (c.y_range[1] - c.y_range[0]) / 2
        offset = [x_mid, y_mid, 0, 0, 0, 0] + [0] * c.num_rays + [x_mid, y_mid]
        scale = [x_half, y_half, c.v_max, c.v_max, math.pi, c.phi_max] + [c.sensor_range] * c.num_rays + [x_half, y_half]
        t = lambda v: torch.as_tensor(v, **kw)  # noqa: E731
        return TensorDict(
            {
                "g": t(c.g), "v_max": t(c.v_max), "phi_max": t(c.phi_max),
                "lambda_v": t(c.lambda_v), "lambda_phi": t(c.lambda_phi),
                "roll_limit": t(c.roll_limit), "min_turn_speed": t(c.min_turn_speed),
                "min_speed": t(c.min_speed),
                "fixed_speed": t(c.discrete_speed),
                "sigma_xy": t([c.sigma_xdot, c.sigma_ydot]),
                "sigma_psi": t(math.radians(c.sigma_psidot_deg)),
                "sensor_range": t(c.sensor_range), "ray_offsets": offsets,
                "front_rays": offsets.abs() <= math.radians(c.front_half_angle_deg) + 1e-6,
                "bounds": t([c.x_range[0], c.x_range[1], c.y_range[0], c.y_range[1]]),
                "reward_weights": t(c.reward_weights), "reward_hit": t(c.reward_hit),
                "reward_crash": t(c.reward_crash), "reward_lost": t(c.reward_lost),
                "target_radius": t(c.target_radius),
                "max_steps": torch.as_tensor(c.max_steps, device=self.device),
                "obs_offset": t(offset), "obs_scale": t(scale),
            },
            batch_size=[],
            device=self.device,
        )

    def _make_specs(self) -> None:
        c, b, dev = self.config, self.batch_size, self.device
        n_obs = 6 + c.num_rays + 2
        f32 = torch.float32
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*b, n_obs), dtype=f32, device=dev),
            position=Unbounded(shape=(*b, 2), dtype=f32, device=dev),
            velocity=Unbounded(shape=(*b, 2), dtype=f32, device=dev),
            heading=Bounded(-math.pi, math.pi, shape=(*b, 1), dtype=f32, device=dev),
            roll=Bounded(-c.roll_limit, c.roll_limit, shape=(*b, 1), dtype=f32, device=dev),
            speed=Bounded(0.0, c.v_max, shape=(*b, 1), dtype=f32, device=dev),
            ranges=Bounded(0.0, c.sensor_range, shape=(*b, c.num_rays), dtype=f32, device=dev),
            target=Unbounded(shape=(*b, 2), dtype=f32, device=dev),
            outcome=Categorical(len(Outcome), shape=(*b, 1), dtype=torch.int64, device=dev),
            path_length=Unbounded(shape=(*b, 1), dtype=f32, device=dev),
            flight_time=Unbounded(shape=(*b, 1), dtype=f32, device=dev),
            shape=b,
            device=dev,
        )
        if c.discrete_actions:
            self.action_spec = Categorical(3, shape=b, dtype=torch.int64, device=dev)
        else:
            self.action_spec = Bounded(
                low=torch.tensor([0.0, -1.0], device=dev).expand(*b, 2),
                high=torch.tensor([1.0, 1.0], device=dev).expand(*b, 2),
                shape=(*b, 2), dtype=f32, device=dev,
            )
        self.reward_spec = Unbounded(shape=(*b, 1), dtype=f32, device=dev)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev),
            shape=b,
            device=dev,
        )

    def _set_seed(self, seed: int | None) -> None:
        rng = torch.Generator(device=self.device)
        rng.manual_seed(int(seed) if seed is not None else 0)
        self.rng = rng

    # -- disturbances -------------------------------------------------------------------------
    def set_disturbance(self, sigma_xdot: float, sigma_ydot: float, sigma_psidot_deg: float) -> None:
        """Switch the motion disturbances of eq. (1) (m/s, m/s, deg/s), e.g. for exploiting."""
        for name, v in (("sigma_xdot", sigma_xdot), ("sigma_ydot", sigma_ydot),
                        ("sigma_psidot_deg", sigma_psidot_deg)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r}: expected a finite number >= 0")
        self.config.sigma_xdot, self.config.sigma_ydot = float(sigma_xdot), float(sigma_ydot)
        self.config.sigma_psidot_deg = float(sigma_psidot_deg)
        self.params["sigma_xy"] = torch.tensor([sigma_xdot, sigma_ydot], device=self.device)
        self.params["sigma_psi"] = torch.tensor(math.radians(sigma_psidot_deg), device=self.device)

    @property
    def disturbed(self) -> bool:
        c = self.config
        return c.sigma_xdot > 0 or c.sigma_ydot > 0 or c.sigma_psidot_deg > 0

    # -- reset / step -------------------------------------------------------------------------
    def _deploy(self) -> TensorDict:
        if self.scenario is not None:
            return deploy_scenario(self.num_worlds, self.scenario, self.config, self.device)
        return deploy_random(self.num_worlds, self.config, self.rng, self.device)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        fresh = self._deploy()
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if self.state is None or reset is None:
            state = fresh
            ranges = sense(state, self.params, self.config.sense_border)
        else:
            mask = reset.reshape(self.num_worlds)
            state = fresh.apply(lambda new, old: torch.where(_expand(mask, new), new, old), self.state)
            # untouched worlds keep their last ranges bit for bit
            ranges = torch.where(_expand(mask, self._last_ranges),
                                 sense(state, self.params, self.config.sense_border),
                                 self._last_ranges)
        self.state, self._last_ranges = state, ranges
        out = self._output(state, ranges)
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.state is None:
            raise RuntimeError("UAVWorldEnv.step() called before reset()")
        a_v, a_phi = self._read_action(tensordict.get("action"))
        c = self.config
        if self.disturbed:
            noise = torch.randn((self.num_worlds, 3), generator=self.rng, device=self.device)
            eta_xy = noise[:, :2] * self.params["sigma_xy"]
            eta_psi = noise[:, 2] * self.params["sigma_psi"]
        else:
            eta_xy = torch.zeros((self.num_worlds, 2), device=self.device)
            eta_psi = torch.zeros((self.num_worlds,), device=self.device)
        state, ranges, reward, _ = world_step(
            self.state, a_v, a_phi, eta_xy, eta_psi, self.params, dt=c.dt, substeps=c.substeps,
            fixed_speed=c.discrete_actions, sense_border=c.sense_border,
        )
        self.state, self._last_ranges = state, ranges
        out = self._output(state, ranges)
        outcome = state["outcome"].unsqueeze(-1)
        terminated = (outcome == Outcome.HIT) | (outcome == Outcome.CRASH)
        truncated = outcome == Outcome.LOST
        out.update({"reward": reward.unsqueeze(-1), "terminated": terminated,
                    "truncated": truncated, "done": terminated | truncated})
        return out

    def _read_action(self, action: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Validate and clip the action; return (a_v [B], a_phi [B])."""
        b = self.num_worlds
        if action is None:
            raise KeyError("UAVWorldEnv.step(): the input tensordict has no 'action' entry")
        if self.config.discrete_actions:
            expected = (b,)
            if action.shape == (b, 1):
                action = action.squeeze(-1)
        else:
            expected = (b, 2)
        if tuple(action.shape) != expected:
            raise ValueError(f"UAVWorldEnv.step(): action of shape {tuple(action.shape)}, "
                             f"expected {expected}")
        if self.config.check_actions and action.is_floating_point() and not bool(torch.isfinite(action).all()):
            bad = action[~torch.isfinite(action)]
            raise ValueError(f"UAVWorldEnv.step(): action contains non-finite values {bad.tolist()}")
        if self.config.discrete_actions:
            if action.is_floating_point():
                raise TypeError(f"UAVWorldEnv.step(): discrete action must be an integer tensor, got {action.dtype}")
            a_phi = (torch.clamp(action, 0, 2) - 1).to(torch.float32)
            return torch.zeros_like(a_phi), a_phi
        action = action.to(torch.float32)
        a_v = torch.clamp(action[:, 0], 0.0, 1.0)
        a_phi = torch.clamp(action[:, 1], -1.0, 1.0)
        return a_v, a_phi

    def _output(self, state: TensorDict, ranges: torch.Tensor) -> TensorDict:
        col = lambda v: v.unsqueeze(-1)  # noqa: E731
        return TensorDict(
            {
                "observation": observe(state, ranges, self.params),
                "position": state["position"],
                "velocity": state["velocity"],
                "heading": col(state["heading"]),
                "roll": col(state["roll"]),
                "speed": col(state["speed"]),
                "ranges": ranges,
                "target": state["target"],
                "outcome": col(state["outcome"]),
                "path_length": col(state["path_length"]),
                "flight_time": col(state["steps"].to(torch.float32) * self.config.dt),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # -- checkpointing ------------------------------------------------------------------------
    def runtime_state(self) -> dict:
        """Everything needed to continue the worlds exactly: world state, last LiDAR ranges,
        generator state and disturbances (for checkpoints; see :meth:`load_runtime_state`)."""
        if self.state is None:
            raise RuntimeError("UAVWorldEnv.runtime_state() called before reset()")
        c = self.config
        return {"state": self.state.clone(), "ranges": self._last_ranges.clone(),
                "rng": self.rng.get_state(),
                "disturbance": (c.sigma_xdot, c.sigma_ydot, c.sigma_psidot_deg)}

    def load_runtime_state(self, runtime: dict) -> None:
        """Restore what :meth:`runtime_state` returned (same batch size and config)."""
        state = runtime["state"]
        if tuple(state.batch_size) != tuple(self.batch_size):
            raise ValueError(f"runtime state of batch size {tuple(state.batch_size)} does not fit "
                             f"an env of batch size {tuple(self.batch_size)}")
        self.state = state.clone().to(self.device)
        self._last_ranges = runtime["ranges"].clone().to(self.device)
        self.rng.set_state(runtime["rng"])
        self.set_disturbance(*runtime["disturbance"])

    # -- pictures -----------------------------------------------------------------------------
    def render(self, index: int = 0, **kwargs):
        """RGB frame ``[H, W, 3]`` uint8 of world ``index`` (see :mod:`uav_torchrl.envs.render`)."""
        from uav_torchrl.envs.render import render_frame

        if self.state is None:
            raise RuntimeError("UAVWorldEnv.render() called before reset()")
        return render_frame(self.state[index], self._last_ranges[index], self.config, **kwargs)


def _batch_size(batch_size) -> int:
    if isinstance(batch_size, int):
        dims = [batch_size]
    else:
        dims = list(batch_size)
    if len(dims) != 1 or not isinstance(dims[0], int) or dims[0] < 1:
        raise ValueError(f"UAVWorldEnv batch_size={batch_size!r}: expected one integer B >= 1")
    return dims[0]


def _expand(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return mask.view(mask.shape[0], *([1] * (like.ndim - 1)))
