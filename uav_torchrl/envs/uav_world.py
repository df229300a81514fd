"""``UAVWorldEnv``: the paper's fixed-wing UAV among moving threats, batched over worlds."""

from __future__ import annotations

import functools
import math
import warnings
from typing import Any, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from uav_torchrl.compiler import compiler_available
from uav_torchrl.envs.config import Scenario, UAVWorldConfig
from uav_torchrl.envs.deploy import (
    STATE_KEYS,
    deploy_random,
    fixed_worlds,
    pad_threats,
    place_worlds,
    placement_constants,
)
from uav_torchrl.envs.maybe_compiled import MaybeCompiled
from uav_torchrl.envs.params import world_params
from uav_torchrl.envs.specs import parse_batch_size, world_specs
from uav_torchrl.envs.transition import (
    Outputs,
    keep_unstepped,
    outputs,
    past_frames,
    reset_worlds,
    step_and_reset_worlds,
    step_worlds,
)
from uav_torchrl.envs.world_step import sense

__all__ = ["UAVWorldEnv"]

#: The pool of random deployments holds ``_POOL_CHUNKS`` chunks of ``max(B, _MIN_CHUNK)``.
_POOL_CHUNKS = 4
_MIN_CHUNK = 256


class UAVWorldEnv(EnvBase):
    """A batch of ``B`` independent UAV worlds (paper Sections 2 and 4.1).

    Args:
        config: a :class:`UAVWorldConfig` or a mapping of its fields (default: the paper's).
        batch_size: number of worlds ``B >= 1`` (int or ``[B]``).
        device: torch device of all tensors.
        seed: seed of the env's generators (random if None), see *Randomness*.
        scenario: a fixed :class:`Scenario` (or a mapping of its fields) replayed in every
            world at every reset instead of random deployment.
        scenarios: ``B`` fixed per-world scenarios: world ``i`` restarts from the ``i``-th at
            every reset. A world state TensorDict ``[B]`` (from
            :func:`~uav_torchrl.envs.deploy.deploy_from_seeds`, e.g. the same 1000 evaluation
            worlds for every agent) or a sequence of ``B`` :class:`Scenario` s.
        **overrides: config fields overriding ``config`` (e.g. ``num_threats=0``).

    Action (``"action"``): ``[B, 2]`` = (a_v in [0, 1], a_phi in [-1, 1]), finite values outside
    clipped; with ``discrete_actions=True``: ``[B]`` in {0, 1, 2}: a_phi in {-1, 0, 1} at ``discrete_speed``.

    Output keys (all ``[B, ...]``): ``observation`` (``observation_history`` frames of eq. (3)'s
    38 normalised values), ``position`` [2] m, ``velocity`` [2] m/s, ``heading`` [1] rad,
    ``roll`` [1] rad, ``speed`` [1] m/s, ``ranges`` [30] m, ``target`` [2] m, ``outcome`` [1]
    (:class:`Outcome`), ``path_length`` [1] m, ``flight_time`` [1] s since reset; after a step
    ``reward`` [1], ``terminated`` (hit, crash), ``truncated`` (lost), ``done``. Opt-in: threats,
    ``front_distance``, ``reward_terms``; opt-out: kinematics (``UAVWorldConfig``).

    State: the whole world state (UAV, target, threats, counters, the observation stack
    ``history`` of ``observation_history > 1``) travels in the tensordict under ``"state"``
    (keys :data:`~uav_torchrl.envs.deploy.STATE_KEYS`, in the observation spec), as in TorchRL's
    ``PendulumEnv``: ``_step`` reads it and is one call of the pure
    :func:`~uav_torchrl.envs.transition.step_worlds`; nothing on the env changes while stepping
    but its noise generator. ``env.reset(td, set_state=True)`` restarts from ``td["state"]``.

    Randomness: two ``torch.Generator`` s seeded from ``seed``: ``deploy_rng`` draws
    deployments, ``noise_rng`` the disturbances (one ``[B, 3]`` normal draw per step, also when
    the disturbances are 0), so the worlds deployed do not depend on the disturbances. Random
    deployments are drawn in chunks of ``C = max(B, 256)`` into a ring pool of ``4 C`` worlds
    (with their LiDAR ranges) when the env is seeded and refilled in whole chunks off the
    step path; the ``k``-th world reset since seeding gets the ``k``-th deployment drawn. Same
    seed, B and actions: same worlds, bit for bit. The pool, its cursor and both generator
    states are in ``env.state_dict()`` (extra state), with the disturbances (buffer
    ``disturbance``): a checkpoint of the env is its ``state_dict()`` plus the last tensordict.

    Execution: with ``config.compile_step`` (default) the step and the reset run through
    ``torch.compile`` where a compiler works (:func:`compiler_available`), else eagerly with a
    logged warning. ``check_actions`` (default) raises on NaN/inf actions (a host sync a step).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    batch_locked = True
    _supports_set_state = True

    def __init__(
        self,
        config: UAVWorldConfig | Mapping[str, Any] | None = None,
        *,
        batch_size: int | torch.Size | tuple | list = 1,
        device: torch.device | str | None = None,
        seed: int | None = None,
        scenario: Scenario | Mapping[str, Any] | None = None,
        scenarios: TensorDictBase | Sequence[Scenario] | None = None,
        **overrides: Any,
    ) -> None:
        self.config = UAVWorldConfig.from_overrides(config, **overrides)
        b = parse_batch_size(batch_size)
        super().__init__(device=torch.device(device) if device is not None else torch.device("cpu"),
                         batch_size=torch.Size([b]))
        if scenario is not None and scenarios is not None:
            raise ValueError("UAVWorldEnv: pass either scenario= (one layout for every world) or "
                             "scenarios= (one per world), not both")
        if scenario is not None and not isinstance(scenario, Scenario):
            scenario = Scenario(**dict(scenario))
        if scenario is not None:
            scenario.validate(self.config)
            scenarios = [scenario] * b
        self.scenario = scenario
        self.params = world_params(self.config, self.device)
        self._param_tensors = dict(self.params.items())
        self._fixed = (fixed_worlds(scenarios, b, self.config, self.params, self.device)
                       if scenarios is not None else None)
        self._make_specs()
        c = self.config
        self.register_buffer("disturbance", torch.zeros(3, device=self.device))
        self.set_disturbance(c.sigma_xdot, c.sigma_ydot, c.sigma_psidot_deg)
        opt = Outputs(c.output_threats, c.output_front_distance, c.output_reward_terms,
                      kinematics=c.output_kinematics, observation=c.observation_encoding,
                      history=c.observation_history)
        compile_ok = c.compile_step and compiler_available(self.device, warn=True)
        physics = dict(dt=c.dt, substeps=c.substeps, discrete=c.discrete_actions,
                       sense_border=c.sense_border, opt=opt)
        by_world = self._fixed is not None
        self._step_fn = MaybeCompiled(step_worlds, physics, compile_ok, "step")
        self._reset_fn = MaybeCompiled(reset_worlds, dict(dt=c.dt, opt=opt, by_world=by_world),
                                       compile_ok, "reset")
        self._step_reset_fn = MaybeCompiled(step_and_reset_worlds, dict(physics, by_world=by_world),
                                            compile_ok, "step with auto-reset")
        self._outputs = functools.partial(outputs, dt=c.dt, opt=opt)
        # the pool's deployments (off the step path, but ~12 us per world eagerly)
        self._compile_ok = compile_ok
        self._deploy_config = c  # the fixed world after fix_deployments()
        self._place_fn = MaybeCompiled(place_worlds, placement_constants(c, self.device),
                                       compile_ok, "deployment")
        self.deploy_rng = torch.Generator(device=self.device)
        self.noise_rng = torch.Generator(device=self.device)
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # -- construction -----------------------------------------------------------------------
    @property
    def num_worlds(self) -> int:
        return self.batch_size[0]

    @property
    def num_threats(self) -> int:
        if self._fixed is not None:
            return self._fixed["threat_radii"].shape[-1]
        return self.config.threat_count

    @property
    def compiled(self) -> bool:
        """Whether the step and reset run compiled (False after a fall-back to eager)."""
        return self._step_fn.compiled and self._reset_fn.compiled and self._step_reset_fn.compiled

    def _make_specs(self) -> None:
        (self.observation_spec, self.action_spec, self.reward_spec,
         self.done_spec) = world_specs(self.config, self.batch_size, self.device, self.num_threats)

    # -- randomness and the deployment pool ---------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Reseed both generators and redraw the pool. ``set_seed(None)`` is seed 0 (TorchRL
        passes None through; the constructor draws a random seed for ``seed=None`` itself)."""
        seed = int(seed) if seed is not None else 0
        self.deploy_rng.manual_seed(seed)
        # a fixed odd offset keeps the noise stream apart from the deployment stream
        self.noise_rng.manual_seed((seed + 0x9E3779B97F4A7C15) % (1 << 63))
        self._pool_cursor = torch.zeros((), dtype=torch.int64, device=self.device)
        if self._fixed is not None:
            self._pool = self._fixed
            return
        self._chunk = max(self.num_worlds, _MIN_CHUNK)
        self._pool = self._draw_pool()
        self._pool_drawn = _POOL_CHUNKS * self._chunk
        self._calls_until_check = _POOL_CHUNKS - 2

    def _draw_pool(self) -> dict[str, torch.Tensor]:
        return {k: torch.cat(v, 0) for k, v in _transpose(
            [self._draw_chunk(self._chunk) for _ in range(_POOL_CHUNKS)]).items()}

    def _draw_chunk(self, n: int) -> dict[str, torch.Tensor]:
        state = deploy_random(n, self._deploy_config, self.deploy_rng, self.device,
                              place=self._place_fn)
        state = pad_threats(state, self.num_threats)
        chunk = dict(state.items())
        chunk["ranges"] = sense(state, self.params, self.config.sense_border)
        return chunk

    def _refill_pool(self) -> None:
        """Replace the consumed chunks of the ring pool (every ``_POOL_CHUNKS - 1`` resets).

        A reset takes at most ``B <= C`` worlds, and after a refill more than
        ``(_POOL_CHUNKS - 1) C`` are left, so the pool cannot run dry in between. Reading the
        cursor is the only host synchronisation of the reset path.
        """
        if self._calls_until_check > 0:
            self._calls_until_check -= 1
            return
        self._calls_until_check = _POOL_CHUNKS - 2
        consumed = int(self._pool_cursor)
        size = _POOL_CHUNKS * self._chunk
        for _ in range(_POOL_CHUNKS):  # the cursor never passes the drawn count: <= all chunks
            if self._pool_drawn + self._chunk > consumed + size:
                break
            start = self._pool_drawn % size
            for key, value in self._draw_chunk(self._chunk).items():
                self._pool[key][start:start + self._chunk] = value
            self._pool_drawn += self._chunk

    def fix_deployments(self) -> None:
        """From the next reset on, deploy the fixed world a randomised config widens
        (``config.without_randomisation()``) in this env's threat slots: the exploiting stage of
        a run that learnt in randomised worlds. The deployments not yet reset are redrawn;
        idempotent, and part of ``state_dict()`` (a restored env deploys as it did)."""
        if self._fixed is not None or not self.config.randomised:
            raise ValueError("UAVWorldEnv.fix_deployments: only an env of random worlds with "
                             "threat_density_range or moving_fraction_range has a fixed world "
                             "to switch to")
        if self._deploy_config is not self.config:
            return
        fixed = self.config.without_randomisation()
        if fixed.threat_count > self.num_threats:
            raise ValueError(f"UAVWorldEnv.fix_deployments: the fixed world's {fixed.threat_count} "
                             f"threats do not fit the {self.num_threats} slots of "
                             f"threat_density_range={self.config.threat_density_range}")
        self._use_fixed_deployments()
        self._pool = self._draw_pool()  # every slot not yet reset; cursor and counts stay

    def _use_fixed_deployments(self) -> None:
        self._deploy_config = self.config.without_randomisation()
        self._place_fn = MaybeCompiled(place_worlds, placement_constants(self._deploy_config,
                                                                         self.device),
                                       self._compile_ok, "deployment")

    def get_extra_state(self) -> dict:
        """Generators, deployment pool and its cursor (part of ``state_dict()``)."""
        extra = {"deploy_rng": self.deploy_rng.get_state(), "noise_rng": self.noise_rng.get_state(),
                 "pool_cursor": self._pool_cursor.clone(),
                 "fixed_deployments": self._deploy_config is not self.config}
        if self._fixed is None:
            extra.update(pool={k: v.clone() for k, v in self._pool.items()},
                         pool_drawn=self._pool_drawn, calls_until_check=self._calls_until_check)
        return extra

    def set_extra_state(self, state: dict) -> None:
        if ("pool" in state) != (self._fixed is None):
            raise ValueError("UAVWorldEnv.load_state_dict: the state is of an env with "
                             f"{'random' if 'pool' in state else 'fixed'} deployments, this env has "
                             f"{'random' if self._fixed is None else 'fixed'} ones")
        if "pool" in state:
            pool = state["pool"]
            for key, value in self._pool.items():
                if key not in pool or pool[key].shape != value.shape:
                    raise ValueError(
                        f"UAVWorldEnv.load_state_dict: pool entry {key!r} of shape "
                        f"{tuple(pool[key].shape) if key in pool else None}, this env needs "
                        f"{tuple(value.shape)} (same batch size and config)")
            self._pool = {k: pool[k].to(self.device).clone() for k in self._pool}
            self._pool_drawn = int(state["pool_drawn"])
            self._calls_until_check = int(state["calls_until_check"])
        if state.get("fixed_deployments", False) and self._deploy_config is self.config:
            self._use_fixed_deployments()  # the pool above already holds its deployments
        self.deploy_rng.set_state(state["deploy_rng"])
        self.noise_rng.set_state(state["noise_rng"])
        self._pool_cursor = state["pool_cursor"].to(self.device).clone()

    # -- disturbances -------------------------------------------------------------------------
    def set_disturbance(self, sigma_xdot: float, sigma_ydot: float, sigma_psidot_deg: float) -> None:
        """Set the motion disturbances of eq. (1): sigma_xdot, sigma_ydot (m/s) and
        sigma_psidot (deg/s), e.g. for the exploiting stage.

        They live in the buffer :attr:`disturbance` = (sigma_xdot m/s, sigma_ydot m/s,
        sigma_psidot rad/s), which ``state_dict()`` checkpoints; the config keeps the values
        the env was built with. Takes effect from the next step.
        """
        for name, v in (("sigma_xdot", sigma_xdot), ("sigma_ydot", sigma_ydot),
                        ("sigma_psidot_deg", sigma_psidot_deg)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r}: expected a finite number >= 0")
        self.disturbance.copy_(torch.tensor(
            [float(sigma_xdot), float(sigma_ydot), math.radians(sigma_psidot_deg)]))

    @property
    def disturbed(self) -> bool:
        """Whether any disturbance is on (reads the buffer: a host sync)."""
        return bool((self.disturbance > 0).any())

    # -- reset / step -------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None, set_state: bool = False,
               **kwargs) -> TensorDictBase:
        """Deploy fresh worlds where ``"_reset"`` is True (all worlds without the key).

        Partial resets: TorchRL's ``EnvBase.reset`` merges this output into the input
        tensordict with ``torch.where`` on the ``"_reset"`` mask (as ``StepCounter._reset``
        does), so the worlds outside the mask keep every entry bit for bit; here only the
        masked worlds consume pool deployments. ``set_state=True`` restarts every world from
        ``tensordict["state"]`` instead.
        """
        if set_state:
            return self._from_state(tensordict)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        else:
            mask = reset.reshape(self.batch_size)
        if self._fixed is None:
            self._refill_pool()
        out, self._pool_cursor = self._reset_fn(mask, self._pool_cursor, self._pool,
                                                self._param_tensors)
        if self._fixed is not None:  # the pool rows must not be shared with the outputs
            out["state"] = {k: v.clone() for k, v in out["state"].items()}
        return self._tensordict(out)

    def _from_state(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        state = None if tensordict is None else tensordict.get("state", None)
        if state is None:
            raise ValueError("UAVWorldEnv.reset(set_state=True) needs a tensordict with the "
                             "'state' entry of a previous reset or step")
        missing = sorted(set(STATE_KEYS) - set(state.keys()))
        k, stack = self.config.observation_history, state.get("history", None)
        if missing or tuple(state["threat_radii"].shape) != (self.num_worlds, self.num_threats) or (
                k > 1 and stack is not None and stack.shape[-1] != self.config.observation_size):
            raise ValueError(f"UAVWorldEnv.reset(set_state=True): the state lacks {missing} or "
                             f"does not fit {self.num_worlds} worlds of {self.num_threats} threats "
                             f"and {k} observation frames")
        past = past_frames(stack, k, False)
        state = {k: state[k].clone() for k in STATE_KEYS}
        ranges = sense(state, self._param_tensors, self.config.sense_border)
        out = self._outputs(state, ranges, self._param_tensors, past=past)
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        if self.config.output_reward_terms:
            out["reward_terms"] = torch.zeros((*self.batch_size, 4), device=self.device)
        return self._tensordict(out)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self._read_action(tensordict.get("action", None))
        state = tensordict.get("state", None)
        if state is None:
            raise RuntimeError("UAVWorldEnv.step(): the input tensordict has no 'state' entry (a "
                               "step before reset, or a tensordict not from reset() or step()): "
                               "step the tensordict that reset() or the previous step returned")
        noise = torch.randn((self.num_worlds, 3), generator=self.noise_rng, device=self.device)
        out = self._step_fn(dict(state.items()), action, noise, self.disturbance,
                            self._param_tensors)
        partial = tensordict.get("_step", None)
        if partial is not None:
            out = keep_unstepped(partial.reshape(self.batch_size), out, tensordict)
        return self._tensordict(out)

    def _step_and_maybe_reset(self, tensordict: TensorDictBase
                              ) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's ``step_and_maybe_reset`` as one call of the pure
        :func:`~uav_torchrl.envs.transition.step_and_reset_worlds` (compiled with
        ``compile_step``): the step, then fresh deployments for the finished worlds merged
        with ``torch.where``, with no host synchronisation (``maybe_reset`` needs one to test
        ``done.any()``). Same outputs, pool slots and values as the generic path
        (``EnvBase._step_and_maybe_reset``, which partial steps and post-step hooks still take).
        """
        if "_step" in tensordict.keys() or self._post_step_mdp_hooks is not None:
            return super()._step_and_maybe_reset(tensordict)
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        action = self._read_action(tensordict.get("action", None))
        state = tensordict.get("state", None)
        if state is None:
            return super()._step_and_maybe_reset(tensordict)  # raises the step's error
        noise = torch.randn((self.num_worlds, 3), generator=self.noise_rng, device=self.device)
        if self._fixed is None:
            self._refill_pool()
        nxt, root, self._pool_cursor = self._step_reset_fn(
            dict(state.items()), action, noise, self.disturbance, self._pool_cursor, self._pool,
            self._param_tensors)
        tensordict.set("next", self._step_proc_data(self._tensordict(nxt)))
        tensordict_ = self._step_mdp(tensordict)
        tensordict_.update(self._tensordict(root))
        return tensordict, tensordict_

    def _tensordict(self, entries: dict) -> TensorDict:
        return TensorDict(entries, batch_size=self.batch_size, device=self.device)

    def _read_action(self, action: torch.Tensor | None) -> torch.Tensor:
        """Check the action's shape (and, with ``check_actions``, its values)."""
        b = self.num_worlds
        if action is None:
            raise KeyError("UAVWorldEnv.step(): the input tensordict has no 'action' entry")
        if self.config.discrete_actions:
            expected = (b,)
            if action.shape == (b, 1):
                action = action.squeeze(-1)
            if action.is_floating_point():
                raise TypeError(f"UAVWorldEnv.step(): discrete action must be an integer tensor, "
                                f"got {action.dtype}")
        else:
            expected = (b, 2)
        if tuple(action.shape) != expected:
            raise ValueError(f"UAVWorldEnv.step(): action of shape {tuple(action.shape)}, "
                             f"expected {expected}")
        if self.config.check_actions and action.is_floating_point() and not bool(torch.isfinite(action).all()):
            bad = action[~torch.isfinite(action)]
            raise ValueError(f"UAVWorldEnv.step(): action contains non-finite values {bad.tolist()}")
        return action

    # -- checkpointing ------------------------------------------------------------------------
    def runtime_state(self) -> dict:
        """Deprecated: the world state is in the tensordict; this is ``state_dict()``."""
        warnings.warn("UAVWorldEnv.runtime_state() is deprecated: the worlds live in the "
                      "tensordict ('state'); checkpoint env.state_dict() and the last tensordict",
                      DeprecationWarning, stacklevel=2)
        return self.state_dict()

    def load_runtime_state(self, runtime: dict) -> None:
        """Deprecated: ``load_state_dict``."""
        warnings.warn("UAVWorldEnv.load_runtime_state() is deprecated: use load_state_dict()",
                      DeprecationWarning, stacklevel=2)
        self.load_state_dict(runtime)

    # -- pictures -----------------------------------------------------------------------------
    def render(self, tensordict: TensorDictBase, index: int = 0, **kwargs):
        """RGB frame ``[H, W, 3]`` uint8 of world ``index`` of ``tensordict`` (the output of
        ``reset()`` or ``step()["next"]``; see :mod:`uav_torchrl.envs.render`)."""
        from uav_torchrl.envs.render import render_frame

        if not isinstance(tensordict, TensorDictBase) or "state" not in tensordict.keys():
            raise TypeError("UAVWorldEnv.render(tensordict, index=0): pass the tensordict "
                            "returned by reset() (or step()['next']), whose 'state' is drawn; "
                            f"got {type(tensordict).__name__}")
        state = tensordict["state"][index]
        if "ranges" in tensordict.keys():
            ranges = tensordict["ranges"][index]
        else:  # output_kinematics=False: sense the drawn world again
            ranges = sense(state.unsqueeze(0), self._param_tensors, self.config.sense_border)[0]
        return render_frame(state, ranges, self.config, **kwargs)


def _transpose(chunks: list[dict]) -> dict[str, list]:
    return {k: [c[k] for c in chunks] for k in chunks[0]}
