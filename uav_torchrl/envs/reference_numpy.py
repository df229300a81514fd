"""Per-world NumPy / plain-Python reference of one control period of the UAV world.

This is the readable baseline of :func:`uav_torchrl.envs.world_step.world_step`: one world at a
time, scalar ``math`` and explicit loops over threats and rays, written from the paper's
equations (1)-(8) and the modelling choices documented in :class:`~uav_torchrl.envs.UAVWorldConfig`
rather than from the tensor code. It serves two purposes:

* a cross-check of the batched torch implementation (``tests/test_reference_numpy.py``);
* the "naive simulator" baseline of ``python -m uav_torchrl.benchmarks.env_throughput``.

A *world* is a ``dict`` of NumPy arrays keyed like :data:`~uav_torchrl.envs.deploy.STATE_KEYS`
without the batch dimension: ``position`` [2] m, ``heading`` [] rad, ``roll`` [] rad, ``speed``
[] m/s, ``velocity`` [2] m/s, ``target`` [2] m, ``threat_centres`` [M, 2] m,
``threat_velocities`` [M, 2] m/s, ``threat_radii`` [M] m, ``dist_target`` [] m, ``steps`` []
int, ``path_length`` [] m, ``outcome`` [] int (:class:`~uav_torchrl.envs.Outcome`).
Computation is in float64.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from uav_torchrl.envs.config import UAVWorldConfig

__all__ = [
    "reference_step",
    "reference_sense",
    "reference_observe",
    "ray_offsets",
    "world_from_state",
    "worlds_from_state",
    "RUNNING",
    "HIT",
    "CRASH",
    "LOST",
]

# Outcome codes (same values as uav_torchrl.envs.world_step.Outcome).
RUNNING, HIT, CRASH, LOST = 0, 1, 2, 3


def _wrap(angle: float) -> float:
    """Wrap an angle (rad) to ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def ray_offsets(config: UAVWorldConfig) -> np.ndarray:
    """Ray angles ``[R]`` (rad) relative to the heading, evenly spread over +-half angle."""
    if config.num_rays == 1:
        return np.zeros(1)
    half = math.radians(config.sensor_half_angle_deg)
    return np.linspace(-half, half, config.num_rays)


def _ray_circle(ox: float, oy: float, ux: float, uy: float, cx: float, cy: float,
                r: float) -> float:
    """Distance along the unit ray ``o + t u`` (t >= 0) to circle ``(c, r)``; inf if missed.

    0 when the origin is inside (or on) the circle.
    """
    wx, wy = cx - ox, cy - oy
    if wx * wx + wy * wy <= r * r:
        return 0.0
    b = wx * ux + wy * uy  # projection of the centre on the ray
    disc = b * b - (wx * wx + wy * wy - r * r)
    if disc < 0.0 or b < 0.0:  # ray line misses, or the circle lies behind the origin
        return math.inf
    return b - math.sqrt(disc)


def _ray_border(ox: float, oy: float, ux: float, uy: float, config: UAVWorldConfig) -> float:
    """Distance along the unit ray to the world border (exit of the rectangle).

    0 when the origin already lies outside the rectangle (whatever the direction).
    """
    (x0, x1), (y0, y1) = config.x_range, config.y_range
    if not (x0 <= ox <= x1 and y0 <= oy <= y1):
        return 0.0
    t = math.inf
    if ux > 0:
        t = min(t, (x1 - ox) / ux)
    elif ux < 0:
        t = min(t, (x0 - ox) / ux)
    if uy > 0:
        t = min(t, (y1 - oy) / uy)
    elif uy < 0:
        t = min(t, (y0 - oy) / uy)
    return max(t, 0.0)


def reference_sense(world: Mapping[str, np.ndarray], config: UAVWorldConfig) -> np.ndarray:
    """LiDAR ranges ``[R]`` (m) of the UAV of ``world`` (loops over rays and threats)."""
    ox, oy = (float(v) for v in world["position"])
    heading = float(world["heading"])
    centres = np.asarray(world["threat_centres"], dtype=np.float64).reshape(-1, 2)
    radii = np.asarray(world["threat_radii"], dtype=np.float64).reshape(-1)
    out = np.empty(config.num_rays)
    for k, off in enumerate(ray_offsets(config)):
        ux, uy = math.cos(heading + off), math.sin(heading + off)
        d = config.sensor_range
        for (cx, cy), r in zip(centres, radii):
            d = min(d, _ray_circle(ox, oy, ux, uy, float(cx), float(cy), float(r)))
        if config.sense_border:
            d = min(d, _ray_border(ox, oy, ux, uy, config))
        out[k] = d
    return out


def reference_observe(world: Mapping[str, np.ndarray], ranges: np.ndarray,
                      config: UAVWorldConfig) -> np.ndarray:
    """Normalised observation ``[6 + R + 2]`` of eq. (3) (same scaling as the torch env)."""
    c = config
    x_mid, y_mid = sum(c.x_range) / 2, sum(c.y_range) / 2
    x_half, y_half = (c.x_range[1] - c.x_range[0]) / 2, (c.y_range[1] - c.y_range[0]) / 2
    px, py = world["position"]
    vx, vy = world["velocity"]
    tx, ty = world["target"]
    head = [(px - x_mid) / x_half, (py - y_mid) / y_half, vx / c.v_max, vy / c.v_max,
            float(world["heading"]) / math.pi, float(world["roll"]) / c.phi_max]
    tail = [(tx - x_mid) / x_half, (ty - y_mid) / y_half]
    return np.array(head + [d / c.sensor_range for d in ranges] + tail)


def reference_step(
    world: Mapping[str, np.ndarray],
    action: Any,
    eta_xy: Any,
    eta_psi: float,
    config: UAVWorldConfig,
) -> tuple[dict[str, np.ndarray], np.ndarray, float]:
    """Advance one world by one control period ``config.dt``.

    Args:
        world: single-world state (see the module docstring), not modified.
        action: continuous mode: ``[2]`` = (a_v, a_phi), clipped to [0, 1] x [-1, 1];
            discrete mode (``config.discrete_actions``): an int in {0, 1, 2} -> a_phi = a - 1
            at the constant speed ``config.discrete_speed``.
        eta_xy: ``[2]`` velocity disturbance (m/s), eta_psi: heading-rate disturbance (rad/s),
            both held over the period.
        config: the world's :class:`UAVWorldConfig`.

    Returns:
        ``(new_world, ranges [R] m, reward)``; ``new_world["outcome"]`` tells whether (and how)
        the episode ended at this step.
    """
    c = config
    # -- eq. (2): low-pass speed and roll -------------------------------------------------
    if c.discrete_actions:
        a_phi = float(min(max(int(np.asarray(action).reshape(-1)[0]), 0), 2) - 1)
        speed = float(c.discrete_speed)
    else:
        a = np.asarray(action, dtype=np.float64).reshape(2)
        a_v = min(max(float(a[0]), 0.0), 1.0)
        a_phi = min(max(float(a[1]), -1.0), 1.0)
        v_prev = float(world["speed"])
        speed = (1.0 - c.lambda_v) * v_prev + c.lambda_v * (1.0 - a_v) * c.v_max
        speed = max(speed, c.min_speed)
    phi_prev = float(world["roll"])
    roll = (1.0 - c.lambda_phi) * phi_prev + c.lambda_phi * a_phi * c.phi_max
    roll = min(max(roll, -c.roll_limit), c.roll_limit)

    # -- eq. (1): integrate position and heading over dt in `substeps` chords -------------
    ex, ey = (float(v) for v in np.asarray(eta_xy, dtype=np.float64).reshape(2))
    psi_dot = -(c.g / max(speed, c.min_turn_speed)) * math.tan(roll) + float(eta_psi)
    h = c.dt / c.substeps
    x, y = (float(v) for v in world["position"])
    psi = float(world["heading"])
    path = 0.0
    for _ in range(c.substeps):
        mid = psi + 0.5 * h * psi_dot
        vx, vy = speed * math.cos(mid) + ex, speed * math.sin(mid) + ey
        x, y = x + h * vx, y + h * vy
        path += h * math.hypot(vx, vy)
        psi += h * psi_dot
    psi = _wrap(psi)
    velocity = np.array([speed * math.cos(psi) + ex, speed * math.sin(psi) + ey])

    # -- threats: straight motion, specular reflection at the border ----------------------
    low = (c.x_range[0], c.y_range[0])
    high = (c.x_range[1], c.y_range[1])
    centres = np.array(world["threat_centres"], dtype=np.float64).reshape(-1, 2)
    t_vel = np.array(world["threat_velocities"], dtype=np.float64).reshape(-1, 2)
    for i in range(centres.shape[0]):
        for j in range(2):
            p = centres[i, j] + c.dt * t_vel[i, j]
            if p < low[j]:
                p, t_vel[i, j] = 2 * low[j] - p, -t_vel[i, j]
            elif p > high[j]:
                p, t_vel[i, j] = 2 * high[j] - p, -t_vel[i, j]
            centres[i, j] = p
    radii = np.array(world["threat_radii"], dtype=np.float64).reshape(-1)

    new = {k: np.array(v, copy=True) for k, v in world.items()}
    new.update(position=np.array([x, y]), heading=np.array(psi), roll=np.array(roll),
               speed=np.array(speed), velocity=velocity, threat_centres=centres,
               threat_velocities=t_vel)
    ranges = reference_sense(new, c)

    # -- eqs. (4)-(8): shaped reward ----------------------------------------------------------
    tx, ty = (float(v) for v in world["target"])
    dist = math.hypot(tx - x, ty - y)
    dpsi = abs(_wrap(math.atan2(ty - y, tx - x) - psi))
    front_half = math.radians(c.front_half_angle_deg) + 1e-6
    front = [d for d, off in zip(ranges, ray_offsets(c)) if abs(off) <= front_half]
    d_f = min(front) if front else c.sensor_range  # no threat ahead: D_f = D_s
    ratio = speed / c.v_max
    r_a = float(world["dist_target"]) - dist
    r_b = ratio * math.cos(dpsi)
    r_c = -dpsi / 4.0
    r_d = ratio * (d_f / c.sensor_range - 1.0)
    mu = c.reward_weights
    reward = mu[0] * r_a + mu[1] * r_b + mu[2] * r_c + mu[3] * r_d

    # -- episode end -------------------------------------------------------------------------
    crash = not (low[0] <= x <= high[0] and low[1] <= y <= high[1])
    for (cx, cy), r in zip(centres, radii):
        if math.hypot(cx - x, cy - y) <= r:
            crash = True
    steps = int(world["steps"]) + 1
    if crash:
        outcome, reward = CRASH, reward + c.reward_crash
    elif dist <= c.target_radius:
        outcome, reward = HIT, reward + c.reward_hit
    elif steps >= c.max_steps:
        outcome, reward = LOST, reward + c.reward_lost
    else:
        outcome = RUNNING
    new.update(dist_target=np.array(dist), steps=np.array(steps),
               path_length=np.array(float(world["path_length"]) + path),
               outcome=np.array(outcome))
    return new, ranges, float(reward)


def worlds_from_state(state) -> list[dict[str, np.ndarray]]:
    """Split a batched state TensorDict ``[B]`` (``env.state``) into B float64 world dicts."""
    arrays = {k: v.detach().cpu().numpy() for k, v in state.items()}
    n = state.batch_size[0]
    return [{k: (v[i].astype(np.float64) if v.dtype.kind == "f" else v[i].copy())
             for k, v in arrays.items()} for i in range(n)]


def world_from_state(state, index: int = 0) -> dict[str, np.ndarray]:
    """World ``index`` of a batched state TensorDict as a float64 world dict."""
    return worlds_from_state(state[index:index + 1])[0]
