"""The env's step and reset as pure functions of tensors (what ``UAVWorldEnv`` compiles).

:func:`step_worlds` maps (world state, action, noise, disturbance, params) to every output
entry of one ``env.step``, the next world state included; :func:`reset_worlds` takes fresh
deployments from a pool. Neither touches the env object: the world state comes in and goes
out as a ``dict`` of tensors (keys :data:`~uav_torchrl.envs.deploy.STATE_KEYS`, shapes
``[B, ...]``). No Python branch on data, no host synchronisation and no in-place write, so
both can be wrapped by ``torch.compile(fullgraph=True)``; the Python flags in
:class:`Outputs` are compile-time constants.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from uav_torchrl.envs.world_step import Outcome, front_distance, observe, world_step

__all__ = ["Outputs", "outputs", "past_frames", "step_worlds", "reset_worlds", "step_and_reset_worlds",
           "keep_unstepped"]

Tensors = dict[str, torch.Tensor]


@dataclass(frozen=True)
class Outputs:
    """Which optional entries the env writes (compile-time constants of the pure functions).

    ``kinematics``: ``position``, ``velocity``, ``heading``, ``roll``, ``speed``, ``ranges`` and
    ``target`` (copies of world-state entries, see ``UAVWorldConfig.output_kinematics``).
    ``threats``: ``threat_centres`` [M, 2] m, ``threat_velocities`` [M, 2] m/s,
    ``threat_radii`` [M] m. ``front_distance``: D_f [1] m. ``reward_terms``: r_A..r_D [4]
    (eqs. (4)-(7); zeros after a reset).
    """

    threats: bool = False
    front_distance: bool = False
    reward_terms: bool = False
    kinematics: bool = True
    #: ``UAVWorldConfig.observation_encoding`` (``"paper"`` or ``"relative"``).
    observation: str = "paper"
    #: ``UAVWorldConfig.observation_history``: frames ``k`` in ``observation``.
    history: int = 1


def outputs(state: Tensors, ranges: torch.Tensor, params: Tensors, dt: float,
            opt: Outputs, past: torch.Tensor | None = None) -> Tensors:
    """Observation entries of the env for world ``state`` and LiDAR ``ranges`` [B, R].

    With ``opt.history = k > 1`` the observation is this frame followed by ``past``, the
    ``k - 1`` frames before it ``[B, (k - 1) F]`` newest first (``None`` after a reset: the
    frame repeated). The state keeps the whole stack as its ``"history"`` ``[B, k F]``, so
    the step stays a pure function of the state (:func:`past_frames`).
    """
    col = lambda v: v.unsqueeze(-1)  # noqa: E731
    observation = observe(state, ranges, params, opt.observation)
    if opt.history > 1:
        if past is None:
            past = observation.repeat(1, opt.history - 1)
        observation = torch.cat((observation, past), -1)
        state = {**state, "history": observation}
    out = {
        "observation": observation,
        "outcome": col(state["outcome"]),
        "path_length": col(state["path_length"]),
        "flight_time": col(state["steps"].to(ranges.dtype) * dt),
        "state": state,
    }
    if opt.kinematics:
        out.update(position=state["position"], velocity=state["velocity"],
                   heading=col(state["heading"]), roll=col(state["roll"]),
                   speed=col(state["speed"]), ranges=ranges, target=state["target"])
    if opt.threats:
        for key in ("threat_centres", "threat_velocities", "threat_radii"):
            out[key] = state[key]
    if opt.front_distance:
        out["front_distance"] = col(front_distance(ranges, params))
    return out


def past_frames(history: torch.Tensor | None, k: int, after_step: bool) -> torch.Tensor | None:
    """The ``k - 1`` frames before the next observation's first, from a state's ``"history"``
    ``[B, k F]`` (or ``None``): its newest ``k - 1`` after a step, its oldest ``k - 1`` when
    the same state is observed again (``reset(set_state=True)``)."""
    if history is None or k < 2:
        return None
    f = history.shape[-1] // k
    return history[:, :(k - 1) * f] if after_step else history[:, f:]


def step_worlds(state: Tensors, action: torch.Tensor, noise: torch.Tensor,
                disturbance: torch.Tensor, params: Tensors, *, dt: float, substeps: int,
                discrete: bool, sense_border: bool, opt: Outputs) -> Tensors:
    """One ``env.step`` of all worlds.

    Args:
        state: world state ``[B]`` (dict of tensors).
        action: ``[B, 2]`` (a_v, a_phi), clipped here to [0, 1] x [-1, 1]; or with
            ``discrete``: ``[B]`` int in {0, 1, 2} -> a_phi in {-1, 0, 1}.
        noise: ``[B, 3]`` standard normal draws; times ``disturbance`` ``[3]`` =
            (sigma_xdot m/s, sigma_ydot m/s, sigma_psidot rad/s) they are eta of eq. (1).
        params: the env's physics and reward constants (``UAVWorldEnv.params``).

    Returns:
        The output entries (see :func:`outputs`) of the next state, plus ``reward`` [B, 1],
        ``terminated``, ``truncated``, ``done`` [B, 1] bool and, if asked, ``reward_terms``.
    """
    if discrete:
        a_phi = (torch.clamp(action, 0, 2) - 1).to(torch.float32)
        a_v = torch.zeros_like(a_phi)
    else:
        action = action.to(torch.float32)
        a_v = torch.clamp(action[:, 0], 0.0, 1.0)
        a_phi = torch.clamp(action[:, 1], -1.0, 1.0)
    eta = noise * disturbance
    nxt, ranges, reward, terms = world_step(
        state, a_v, a_phi, eta[:, :2], eta[:, 2], params, dt=dt, substeps=substeps,
        fixed_speed=discrete, sense_border=sense_border,
    )
    out = outputs(nxt, ranges, params, dt, opt, past_frames(state.get("history"), opt.history, True))
    outcome = out["outcome"]
    # int(): dynamo folds ``tensor == IntEnum`` to a Python False
    terminated = (outcome == int(Outcome.HIT)) | (outcome == int(Outcome.CRASH))
    truncated = outcome == int(Outcome.LOST)
    out.update({"reward": reward.unsqueeze(-1), "terminated": terminated,
                "truncated": truncated, "done": terminated | truncated})
    if opt.reward_terms:
        out["reward_terms"] = terms
    return out


def reset_worlds(mask: torch.Tensor, cursor: torch.Tensor, pool: Tensors, params: Tensors, *,
                 dt: float, opt: Outputs, by_world: bool) -> tuple[Tensors, torch.Tensor]:
    """Fresh deployments for the worlds in ``mask`` [B] bool, taken from ``pool``.

    ``pool`` holds ``P`` pre-drawn worlds (the state keys and their ``ranges``), a ring read in
    order: the ``k``-th world reset since seeding gets slot ``k % P``; ``cursor`` (int64 scalar)
    counts the worlds reset so far. The masked worlds take the next slots in world order; rows
    outside ``mask`` hold some pool world and are meant to be discarded (TorchRL keeps the
    previous values there, see ``UAVWorldEnv._reset``). With ``by_world`` the pool has ``B``
    rows, world ``i`` always restarts from row ``i`` (fixed per-world scenarios) and the cursor
    only counts.

    Returns:
        ``(entries, next_cursor)``: the output entries of :func:`outputs` for every row (with
        ``done`` / ``terminated`` / ``truncated`` False and, if asked, zero ``reward_terms``).
    """
    if by_world:
        fresh = pool
    else:
        slot = torch.remainder(cursor + torch.cumsum(mask.to(torch.int64), 0) - 1,
                               pool["ranges"].shape[0])
        fresh = {k: v.index_select(0, slot) for k, v in pool.items()}
    ranges = fresh["ranges"]
    state = {k: v for k, v in fresh.items() if k != "ranges"}
    out = outputs(state, ranges, params, dt, opt)
    false = torch.zeros_like(out["outcome"], dtype=torch.bool)
    out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
    if opt.reward_terms:
        out["reward_terms"] = torch.zeros(ranges.shape[:-1] + (4,), dtype=ranges.dtype,
                                          device=ranges.device)
    return out, cursor + mask.sum()


def step_and_reset_worlds(state: Tensors, action: torch.Tensor, noise: torch.Tensor,
                          disturbance: torch.Tensor, cursor: torch.Tensor, pool: Tensors,
                          params: Tensors, *, dt: float, substeps: int, discrete: bool,
                          sense_border: bool, opt: Outputs,
                          by_world: bool) -> tuple[Tensors, Tensors, torch.Tensor]:
    """:func:`step_worlds`, then :func:`reset_worlds` of the worlds whose episode ended.

    Returns ``(next, root, next_cursor)``: ``next`` the step's entries (the final state of
    finished episodes), ``root`` what the policy sees next, that is ``next``'s observation
    entries with the finished worlds replaced by fresh deployments and ``done`` /
    ``terminated`` / ``truncated`` all False: TorchRL's ``step_and_maybe_reset`` in one pure
    function (same pool slots, same values), with the masked merge inside.
    """
    nxt = step_worlds(state, action, noise, disturbance, params, dt=dt, substeps=substeps,
                      discrete=discrete, sense_border=sense_border, opt=opt)
    done = nxt["done"].squeeze(-1)
    fresh, cursor = reset_worlds(done, cursor, pool, params, dt=dt, opt=opt, by_world=by_world)

    root = {k: ({kk: _where_rows(done, vv, nxt[k][kk]) for kk, vv in v.items()}
                if isinstance(v, dict) else v if k in ("done", "terminated", "truncated")
                else _where_rows(done, v, nxt[k]))
            for k, v in fresh.items()}
    return nxt, root, cursor


def keep_unstepped(stepped: torch.Tensor, out: Tensors, before) -> Tensors:
    """TorchRL's partial steps: ``out`` (a :func:`step_worlds` result) where ``stepped`` [B] is
    True; elsewhere the entry of ``before`` (the step's input, ``state`` included) or zero
    where it has none (the reward), as ``EnvBase._skip_tensordict`` gives a skipped env."""
    def keep(new: torch.Tensor, old: torch.Tensor | None) -> torch.Tensor:
        return _where_rows(stepped, new, torch.zeros_like(new) if old is None else old)

    state = before.get("state")
    return {key: ({k: keep(v, state.get(k)) for k, v in new.items()} if key == "state"
                  else keep(new, before.get(key, None)))
            for key, new in out.items()}


def _where_rows(mask: torch.Tensor, new: torch.Tensor, old: torch.Tensor) -> torch.Tensor:
    """``new`` in the worlds of ``mask`` [B], ``old`` in the others (any trailing shape)."""
    return torch.where(mask.view(-1, *([1] * (new.ndim - 1))), new, old)
