"""Per-world NumPy / plain-Python reference of one control period of the UAV world.

An independent model of :func:`uav_torchrl.envs.world_step.world_step`, written from the
paper's equations (1)-(8) and the modelling choices of docs/modelling-choices.md, one world
at a time in float64 scalars, and deliberately *not* from the tensor code:

* **motion (eq. 1)** -- with speed v, roll phi and the disturbances held over the control
  period, the heading rate ``w = -(g / max(v, v_turn)) tan(phi) + eta_psi`` is constant,
  so the UAV flies an exact circular arc (a straight line when ``w = 0``): the displacement
  over ``dt`` is ``v dt sinc(w dt / 2)`` along the mid-period heading, plus ``eta dt``. The
  tensor code integrates the same ODE in ``substeps`` mid-heading chords instead; the two
  differ by at most :func:`chord_error_bound`. The path length, the integral of
  ``|v (cos psi, sin psi) + eta|``, is computed by 8-point Gauss-Legendre quadrature
  (exact when ``eta = 0``).
* **sensing** -- each ray meets each threat circle where the parametric quadratic
  ``|o + t u - c|^2 = r^2`` has its smaller non-negative root, solved in the cancellation-free
  form ``q = -(b + sign(b) sqrt(b^2 - 4 a c)) / 2``, roots ``q / a`` and ``c / q``; the border
  is the nearest crossing of the ray with the four edge *segments* of the world rectangle,
  from 2-D cross products. A UAV inside a threat or outside the world reads 0.
* **the front cone of D_f** is chosen in exact rational arithmetic on the configured
  degrees (ray k is in front when ``|2k - (R - 1)| * half_angle <= front_angle * (R - 1)``),
  not with a floating-point margin.
* **heading error** is ``|atan2(u x d, u . d)|`` between the heading unit vector ``u`` and the
  direction ``d`` to the target (no angle wrapping).

Uses: the cross-check of the batched torch implementation (``tests/test_reference_numpy.py``,
which documents the tolerances), and the "naive simulator" baseline of
``python -m uav_torchrl.bench throughput``.

A *world* is a ``dict`` of NumPy arrays keyed like :data:`~uav_torchrl.envs.deploy.STATE_KEYS`
without the batch dimension: ``position`` [2] m, ``heading`` [] rad, ``roll`` [] rad, ``speed``
[] m/s, ``velocity`` [2] m/s, ``target`` [2] m, ``threat_centres`` [M, 2] m,
``threat_velocities`` [M, 2] m/s, ``threat_radii`` [M] m, ``dist_target`` [] m, ``steps`` []
int, ``path_length`` [] m, ``outcome`` [] int (:class:`~uav_torchrl.envs.Outcome`).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any, Mapping

import numpy as np

from uav_torchrl.envs.config import UAVWorldConfig

__all__ = [
    "reference_step",
    "reference_fly",
    "reference_sense",
    "reference_judge",
    "reference_observe",
    "chord_error_bound",
    "ray_offsets",
    "front_ray_mask",
    "world_from_state",
    "worlds_from_state",
    "RUNNING",
    "HIT",
    "CRASH",
    "LOST",
]

# Outcome codes (same values as uav_torchrl.envs.world_step.Outcome).
RUNNING, HIT, CRASH, LOST = 0, 1, 2, 3

# 8-point Gauss-Legendre nodes and weights on [-1, 1] (path-length quadrature).
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


def _wrap(angle: float) -> float:
    """Wrap an angle (rad) to ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _sinc(u: float) -> float:
    """``sin(u) / u`` (1 at 0; the Taylor series below |u| = 1e-4, exact there in float64)."""
    if abs(u) < 1e-4:
        return 1.0 - u * u / 6.0
    return math.sin(u) / u


def ray_offsets(config: UAVWorldConfig) -> np.ndarray:
    """Ray angles ``[R]`` (rad) relative to the heading, evenly spread over +-half angle."""
    r = config.num_rays
    if r == 1:
        return np.zeros(1)
    half = math.radians(config.sensor_half_angle_deg)
    return np.array([half * (2 * k - (r - 1)) / (r - 1) for k in range(r)])


def front_ray_mask(config: UAVWorldConfig) -> np.ndarray:
    """Which rays ``[R]`` define D_f: ``|offset| <= front_half_angle``, decided exactly."""
    r = config.num_rays
    if r == 1:
        return np.ones(1, dtype=bool)
    half, front = Fraction(config.sensor_half_angle_deg), Fraction(config.front_half_angle_deg)
    return np.array([abs(2 * k - (r - 1)) * half <= front * (r - 1) for k in range(r)])


# -- motion ---------------------------------------------------------------------------------------
def _heading_rate(speed: float, roll: float, eta_psi: float, config: UAVWorldConfig) -> float:
    return -(config.g / max(speed, config.min_turn_speed)) * math.tan(roll) + eta_psi


def chord_error_bound(speed: float, roll: float, eta_psi: float, config: UAVWorldConfig) -> float:
    """Upper bound (m) on the gap between the exact arc and ``config.substeps`` chords.

    A chord of a sub-step of ``h = dt / n`` along its mid heading is shorter than the arc by
    ``v h (1 - sinc(w h / 2)) <= v h (w h)^2 / 24``, and points the same way as the arc's
    chord: over the period the positions differ by at most ``v dt (w h)^2 / 24``.
    """
    h = config.dt / config.substeps
    w = _heading_rate(speed, roll, eta_psi, config)
    return speed * config.dt * (w * h) ** 2 / 24.0


def reference_fly(world: Mapping[str, np.ndarray], action: Any, eta_xy: Any, eta_psi: float,
                  config: UAVWorldConfig) -> dict[str, np.ndarray]:
    """The kinematics of one control period: eq. (2) filters, then eq. (1) flown exactly.

    Returns a new world with ``speed``, ``roll``, ``position``, ``heading`` (wrapped to
    ``[-pi, pi)``), ``velocity`` (at the end of the period, disturbance included),
    ``path_length`` and the moved threats; reward and outcome fields are not updated (see
    :func:`reference_judge`).
    """
    c = config
    if c.discrete_actions:
        command = min(max(int(np.asarray(action).reshape(-1)[0]), 0), 2)
        a_phi = float(command - 1)
        speed = float(c.discrete_speed)
    else:
        a = np.asarray(action, dtype=np.float64).reshape(2)
        a_v = min(max(float(a[0]), 0.0), 1.0)
        a_phi = min(max(float(a[1]), -1.0), 1.0)
        speed = (1.0 - c.lambda_v) * float(world["speed"]) + c.lambda_v * (1.0 - a_v) * c.v_max
        speed = max(speed, c.min_speed)
    roll = (1.0 - c.lambda_phi) * float(world["roll"]) + c.lambda_phi * a_phi * c.phi_max
    roll = min(max(roll, -c.roll_limit), c.roll_limit)

    ex, ey = (float(v) for v in np.asarray(eta_xy, dtype=np.float64).reshape(2))
    w = _heading_rate(speed, roll, float(eta_psi), c)
    psi0 = float(world["heading"])
    x0, y0 = (float(v) for v in world["position"])
    dt = c.dt
    # exact arc: the chord of a circular arc of turn angle w dt is v dt sinc(w dt / 2) long
    # and points along the mid-period heading
    chord = speed * dt * _sinc(0.5 * w * dt)
    mid = psi0 + 0.5 * w * dt
    x, y = x0 + chord * math.cos(mid) + ex * dt, y0 + chord * math.sin(mid) + ey * dt
    psi_end = psi0 + w * dt
    # path length: integral over [0, dt] of the ground speed, Gauss-Legendre
    path = 0.0
    for node, weight in zip(_GL_NODES, _GL_WEIGHTS):
        psi = psi0 + w * 0.5 * dt * (node + 1.0)
        path += weight * math.hypot(speed * math.cos(psi) + ex, speed * math.sin(psi) + ey)
    path *= 0.5 * dt
    psi_end = _wrap(psi_end)

    low, high = (c.x_range[0], c.y_range[0]), (c.x_range[1], c.y_range[1])
    centres = np.array(world["threat_centres"], dtype=np.float64).reshape(-1, 2)
    t_vel = np.array(world["threat_velocities"], dtype=np.float64).reshape(-1, 2)
    for i in range(centres.shape[0]):
        for j in range(2):
            p = centres[i, j] + dt * t_vel[i, j]
            if p < low[j]:  # specular reflection at the border
                p, t_vel[i, j] = 2 * low[j] - p, -t_vel[i, j]
            elif p > high[j]:
                p, t_vel[i, j] = 2 * high[j] - p, -t_vel[i, j]
            centres[i, j] = p

    new = {k: np.array(v, copy=True) for k, v in world.items()}
    new.update(position=np.array([x, y]), heading=np.array(psi_end), roll=np.array(roll),
               speed=np.array(speed),
               velocity=np.array([speed * math.cos(psi_end) + ex, speed * math.sin(psi_end) + ey]),
               threat_centres=centres, threat_velocities=t_vel,
               path_length=np.array(float(world["path_length"]) + path))
    return new


# -- sensing --------------------------------------------------------------------------------------
def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def _ray_circle(ox: float, oy: float, ux: float, uy: float, cx: float, cy: float,
                r: float) -> float:
    """Smallest ``t >= 0`` with ``|o + t u - c| = r`` (unit ``u``); inf if the ray misses.

    Quadratic ``a t^2 + b t + k = 0`` with ``a = |u|^2``, ``b = 2 u . (o - c)``,
    ``k = |o - c|^2 - r^2``, solved without cancellation. ``k <= 0``: the origin is inside.
    """
    px, py = ox - cx, oy - cy
    k = px * px + py * py - r * r
    if k <= 0.0:
        return 0.0
    a = ux * ux + uy * uy
    b = 2.0 * (ux * px + uy * py)
    disc = b * b - 4.0 * a * k
    if disc < 0.0 or b >= 0.0:  # the line misses, or the circle is behind (k > 0, b >= 0)
        return math.inf
    q = -0.5 * (b - math.sqrt(disc))  # b < 0: q = -(b + sign(b) sqrt(disc)) / 2 > 0
    return min(q / a, k / q)


def _ray_border(ox: float, oy: float, ux: float, uy: float, config: UAVWorldConfig) -> float:
    """Distance along the unit ray to the nearest edge segment of the world rectangle.

    Segment ``P + s (Q - P)``, ``s in [0, 1]``, meets ``o + t u`` at
    ``t = ((P - o) x e) / (u x e)``, ``s = ((P - o) x u) / (u x e)`` with ``e = Q - P``.
    0 when the origin is outside the rectangle.
    """
    (x0, x1), (y0, y1) = config.x_range, config.y_range
    if ox < x0 or ox > x1 or oy < y0 or oy > y1:
        return 0.0
    corners = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
    best = math.inf
    for (px, py), (qx, qy) in zip(corners, corners[1:] + corners[:1]):
        ex, ey = qx - px, qy - py
        den = _cross(ux, uy, ex, ey)  # u . (outward normal of a counter-clockwise edge)
        if den <= 0.0:  # parallel to this edge, or crossing it inwards
            continue
        wx, wy = px - ox, py - oy
        t = _cross(wx, wy, ex, ey) / den
        s = _cross(wx, wy, ux, uy) / den
        if t >= 0.0 and -1e-12 <= s <= 1.0 + 1e-12:
            best = min(best, t)
    return best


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


# -- reward and outcome ---------------------------------------------------------------------------
def reference_judge(world: Mapping[str, np.ndarray], new: Mapping[str, np.ndarray],
                    ranges: np.ndarray, config: UAVWorldConfig) -> tuple[dict[str, np.ndarray], float]:
    """Reward (eqs. (4)-(8) plus the terminal rewards) and outcome of the period that took
    ``world`` to the kinematic state ``new`` (from :func:`reference_fly`), which sensed
    ``ranges``. Returns ``(new with dist_target, steps, outcome set, reward)``."""
    c = config
    x, y = (float(v) for v in new["position"])
    tx, ty = (float(v) for v in world["target"])
    psi, speed = float(new["heading"]), float(new["speed"])
    dist = math.hypot(tx - x, ty - y)
    ux, uy = math.cos(psi), math.sin(psi)
    dpsi = abs(math.atan2(_cross(ux, uy, tx - x, ty - y), ux * (tx - x) + uy * (ty - y)))
    front = [d for d, ahead in zip(ranges, front_ray_mask(c)) if ahead]
    d_f = min(min(front), c.sensor_range) if front else c.sensor_range
    ratio = speed / c.v_max
    terms = (float(world["dist_target"]) - dist, ratio * math.cos(dpsi), -dpsi / 4.0,
             ratio * (d_f / c.sensor_range - 1.0))
    reward = sum(m * t for m, t in zip(c.reward_weights, terms))

    crash = not (c.x_range[0] <= x <= c.x_range[1] and c.y_range[0] <= y <= c.y_range[1])
    centres = np.asarray(new["threat_centres"], dtype=np.float64).reshape(-1, 2)
    radii = np.asarray(new["threat_radii"], dtype=np.float64).reshape(-1)
    crash = crash or any(math.hypot(cx - x, cy - y) <= r for (cx, cy), r in zip(centres, radii))
    steps = int(world["steps"]) + 1
    if crash:
        outcome, reward = CRASH, reward + c.reward_crash
    elif dist <= c.target_radius:
        outcome, reward = HIT, reward + c.reward_hit
    elif steps >= c.max_steps:
        outcome, reward = LOST, reward + c.reward_lost
    else:
        outcome = RUNNING
    out = dict(new)
    out.update(dist_target=np.array(dist), steps=np.array(steps), outcome=np.array(outcome))
    return out, float(reward)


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
    new = reference_fly(world, action, eta_xy, eta_psi, config)
    ranges = reference_sense(new, config)
    new, reward = reference_judge(world, new, ranges, config)
    return new, ranges, reward


def reference_observe(world: Mapping[str, np.ndarray], ranges: np.ndarray,
                      config: UAVWorldConfig) -> np.ndarray:
    """Normalised observation ``[6 + R + 2]`` of eq. (3) (docs/modelling-choices.md)."""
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


def worlds_from_state(state) -> list[dict[str, np.ndarray]]:
    """Split a batched state TensorDict ``[B]`` (``td["state"]``) into B float64 world dicts."""
    arrays = {k: v.detach().cpu().numpy() for k, v in state.items()}
    n = state.batch_size[0]
    return [{k: (v[i].astype(np.float64) if v.dtype.kind == "f" else v[i].copy())
             for k, v in arrays.items()} for i in range(n)]


def world_from_state(state, index: int = 0) -> dict[str, np.ndarray]:
    """World ``index`` of a batched state TensorDict as a float64 world dict."""
    return worlds_from_state(state[index:index + 1])[0]
