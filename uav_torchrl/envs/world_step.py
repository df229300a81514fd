"""One control period of the whole batch of worlds, as a pure function of tensors.

:func:`world_step` maps (state, action, disturbances, params) to the next state, the reward
and the outcome without Python branching on data, host synchronisation or in-place writes, so
it can be wrapped by ``torch.compile``. :func:`observe` builds the eq. (3) observation.
"""

from __future__ import annotations

import enum
import math

import torch
from tensordict import TensorDict

from uav_torchrl.envs.dynamics import integrate_uav, low_pass, move_threats, wrap_angle
from uav_torchrl.envs.lidar import cast_rays_xy, ray_components
from uav_torchrl.envs.reward import heading_error, reward_terms, shaped_reward

__all__ = ["Outcome", "advance_worlds", "world_step", "observe", "sense", "front_distance", "OBS_LAYOUT"]


class Outcome(enum.IntEnum):
    """How an episode ended (``outcome`` key); ``RUNNING`` while it goes on."""

    RUNNING = 0
    HIT = 1
    CRASH = 2
    LOST = 3


#: Slices of the 38-value observation vector of eq. (3) (for ``num_rays = 30``).
OBS_LAYOUT = {"x": 0, "y": 1, "xdot": 2, "ydot": 3, "psi": 4, "phi": 5, "rays": slice(6, -2),
              "x_target": -2, "y_target": -1}


def sense(state: TensorDict, params: TensorDict, sense_border: bool) -> torch.Tensor:
    """LiDAR ranges ``[B, R]`` (m) of every world's UAV."""
    ux, uy = ray_components(state["heading"], params["ray_offsets"])
    return cast_rays_xy(state["position"], ux, uy, state["threat_centres"], state["threat_radii"],
                        params["sensor_range"], params["bounds"] if sense_border else None)


def front_distance(ranges: torch.Tensor, params) -> torch.Tensor:
    """D_f ``[B]`` (m): the nearest return among the front rays, D_s when nothing (or no ray)
    is ahead."""
    front = torch.where(params["front_rays"], ranges, torch.full_like(ranges, math.inf)).amin(-1)
    return torch.minimum(front, params["sensor_range"])


def advance_worlds(
    state: TensorDict,
    a_v: torch.Tensor,
    a_phi: torch.Tensor,
    eta_xy: torch.Tensor,
    eta_psi: torch.Tensor,
    params: TensorDict,
    *,
    dt: float,
    substeps: int,
    fixed_speed: bool,
) -> tuple[TensorDict, torch.Tensor]:
    """The next world state of one control period, with its ``outcome``, but no sensing and
    no reward: what :func:`world_step` computes before the LiDAR, and all a planner's rollout
    needs (the next state of both is the same, bit for bit).

    Arguments as :func:`world_step`; every function here broadcasts over leading dims, so a
    planner may give the UAV entries dims ``[n, K]`` and the threats and target ``[n, 1]``
    (``K`` rollouts sharing one world's threats). Returns ``(next_state, clearance)``: the next
    state (a ``dict`` or TensorDict, as ``state``) and the distance (m) from the UAV to the
    nearest threat edge or border (negative inside).
    """
    p = params
    if fixed_speed:
        speed = torch.full_like(state["speed"], 1.0) * p["fixed_speed"]
    else:
        speed = low_pass(state["speed"], (1 - a_v) * p["v_max"], p["lambda_v"])
        speed = torch.maximum(speed, p["min_speed"])
    roll = low_pass(state["roll"], a_phi * p["phi_max"], p["lambda_phi"])
    roll = torch.clamp(roll, -p["roll_limit"], p["roll_limit"])
    position, heading, path, velocity = integrate_uav(
        state["position"], state["heading"], speed, roll, eta_xy, eta_psi,
        g=p["g"], dt=dt, substeps=substeps, min_turn_speed=p["min_turn_speed"],
    )
    bounds = p["bounds"]
    low, high = bounds[0::2], bounds[1::2]
    centres, t_vel = move_threats(state["threat_centres"], state["threat_velocities"], low, high, dt)
    dist = torch.linalg.vector_norm(state["target"] - position, dim=-1)
    gap = torch.linalg.vector_norm(centres - position.unsqueeze(-2), dim=-1) - state["threat_radii"]
    inside_threat = (gap <= 0).any(-1) if gap.shape[-1] else torch.zeros_like(dist, dtype=torch.bool)
    outside = ((position < low) | (position > high)).any(-1)
    crash = inside_threat | outside
    clearance = torch.minimum(position - low, high - position).amin(-1)
    if gap.shape[-1]:
        clearance = torch.minimum(clearance, gap.amin(-1))
    hit = (dist <= p["target_radius"]) & ~crash
    steps = state["steps"] + 1
    lost = (steps >= p["max_steps"]) & ~crash & ~hit
    outcome = torch.where(crash, int(Outcome.CRASH), torch.where(hit, int(Outcome.HIT), torch.where(
        lost, int(Outcome.LOST), int(Outcome.RUNNING))))
    nxt = state.copy()  # a dict or a TensorDict, shallow
    nxt.update({
        "position": position, "heading": heading, "roll": roll, "speed": speed,
        "velocity": velocity, "threat_centres": centres, "threat_velocities": t_vel,
        "dist_target": dist, "steps": steps, "outcome": outcome,
        "path_length": state["path_length"] + path,
    })
    return nxt, clearance


def world_step(
    state: TensorDict,
    a_v: torch.Tensor,
    a_phi: torch.Tensor,
    eta_xy: torch.Tensor,
    eta_psi: torch.Tensor,
    params: TensorDict,
    *,
    dt: float,
    substeps: int,
    fixed_speed: bool,
    sense_border: bool,
) -> tuple[TensorDict, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Advance all worlds by one control period.

    Args:
        state: per-world state ``[B]`` (keys :data:`~uav_torchrl.envs.deploy.STATE_KEYS`), a
            ``dict`` of tensors or a TensorDict (the next state has the same type).
        a_v: ``[B]`` speed command in [0, 1]; a_phi: ``[B]`` roll command in [-1, 1].
        eta_xy: ``[B, 2]`` (m/s) and eta_psi: ``[B]`` (rad/s) disturbances of eq. (1).
        params: physics/reward constants (see ``UAVWorldEnv.params``).
        dt, substeps: control period (s) and integration sub-steps.
        fixed_speed: hold the speed at ``params["fixed_speed"]`` (DQN mode) instead of eq. (2).
        sense_border: the LiDAR sees the world border.

    Returns:
        ``(next_state, ranges [B, R] m, reward [B], reward_terms [B, 4])``; the next state's
        ``outcome`` says whether and how each episode ended at this step.
    """
    p = params
    nxt, _ = advance_worlds(state, a_v, a_phi, eta_xy, eta_psi, p, dt=dt, substeps=substeps,
                            fixed_speed=fixed_speed)
    position, speed, dist = nxt["position"], nxt["speed"], nxt["dist_target"]
    ranges = sense(nxt, p, sense_border)
    front = front_distance(ranges, p)
    terms = reward_terms(state["dist_target"], dist, speed,
                         heading_error(position, nxt["heading"], state["target"]), front,
                         p["v_max"], p["sensor_range"])
    reward = shaped_reward(terms, p["reward_weights"])
    outcome = nxt["outcome"]
    crash, hit = outcome == int(Outcome.CRASH), outcome == int(Outcome.HIT)
    lost = outcome == int(Outcome.LOST)
    reward = (reward + torch.where(crash, p["reward_crash"], 0.0)
              + torch.where(hit, p["reward_hit"], 0.0) + torch.where(lost, p["reward_lost"], 0.0))
    return nxt, ranges, reward, terms


def observe(state: TensorDict, ranges: torch.Tensor, params: TensorDict,
            encoding: str = "paper") -> torch.Tensor:
    """Normalised observation ``[B, 6 + R + 2]`` of eq. (3) (``[B, 6 + R + 7]`` if relative).

    ``[x, y, xdot, ydot, psi, phi, d_1..d_R, x_T, y_T]`` divided by
    ``params["obs_scale"]``: positions by the world half-extent (m) after centring, velocities
    by v_max (m/s), psi by pi, phi by phi_max, ranges by D_s. ``encoding="relative"`` appends
    ``(cos psi, sin psi, cos dpsi, sin dpsi, D_ut / diagonal)``: dpsi = wrap(bearing of the
    target - psi) in rad (> 0: target on the left), D_ut the UAV-target distance (m) over the
    world's diagonal (m). Both are functions of eq. (3)'s own values, made explicit.
    """
    raw = torch.cat(
        (
            state["position"],
            state["velocity"],
            state["heading"].unsqueeze(-1),
            state["roll"].unsqueeze(-1),
            ranges,
            state["target"],
        ),
        dim=-1,
    )
    obs = (raw - params["obs_offset"]) / params["obs_scale"]
    if encoding == "paper":
        return obs
    rel = state["target"] - state["position"]
    heading = state["heading"]
    bearing = wrap_angle(torch.atan2(rel[..., 1], rel[..., 0]) - heading)
    diagonal = 2 * torch.linalg.vector_norm(params["obs_scale"][:2])
    extra = torch.stack((torch.cos(heading), torch.sin(heading), torch.cos(bearing),
                         torch.sin(bearing), torch.linalg.vector_norm(rel, dim=-1) / diagonal), -1)
    return torch.cat((obs, extra), -1)
