"""Pictures of the UAV world: frames like the paper's Figure 6, trajectories like Figure 8.

Everything draws with Matplotlib's object API on an Agg canvas (``Figure`` +
``FigureCanvasAgg``): no pyplot, no global backend switch, safe in headless processes.

* :func:`render_frame` -- one RGB frame of one world (what ``UAVWorldEnv.render(td, i)`` returns).
* :func:`plot_trajectory` -- a whole episode drawn over the world, coloured by speed.

Flying an episode for these pictures and writing its frames as a GIF is
:mod:`uav_torchrl.envs.recording`.

Units: m, m/s, rad. World ``x`` runs to the right and ``y`` upwards; headings are
counter-clockwise from +x (see :mod:`uav_torchrl.envs.dynamics`).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from uav_torchrl.envs.config import UAVWorldConfig

__all__ = ["render_frame", "plot_trajectory"]

# colours (Figure 6: blue UAV and beams, red beams on detection, green target, white threats)
_BG = "#f4f6f8"
_THREAT = "#9aa3ad"
_THREAT_MOVING = "#d9822b"
_UAV = "#0a2a8c"
_BEAM = "#5b9cff"
_HIT = "#e02020"
_TARGET = "#1aa340"
_OUTCOMES = ("RUNNING", "HIT", "CRASH", "LOST")


# -- helpers ----------------------------------------------------------------------------------
def to_numpy(x: Any) -> np.ndarray:
    """A tensor / array / number as a float64 (or int) NumPy array."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _get(state: Any, key: str, default: Any = None) -> Any:
    try:
        return state[key]
    except (KeyError, TypeError):
        return default


def _ray_offsets(config: UAVWorldConfig) -> np.ndarray:
    if config.num_rays == 1:
        return np.zeros(1)
    half = math.radians(config.sensor_half_angle_deg)
    return np.linspace(-half, half, config.num_rays)


def _new_figure(size_hw: tuple[int, int], dpi: int = 100):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h, w = size_hw
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _world_axes(fig, config: UAVWorldConfig, rect=(0.0, 0.0, 1.0, 1.0), pad: float = 8.0):
    """Axes showing the world rectangle with equal aspect (m)."""
    from matplotlib.patches import Rectangle

    ax = fig.add_axes(rect) if rect is not None else fig.add_subplot(1, 1, 1)
    (x0, x1), (y0, y1) = config.x_range, config.y_range
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=_BG, edgecolor="black",
                           linewidth=1.2, zorder=0))
    return ax


def _draw_threats(ax, centres: np.ndarray, radii: np.ndarray, velocities: np.ndarray | None,
                  *, arrow_seconds: float = 3.0) -> None:
    """Static threats grey; moving ones orange with an arrow along their velocity reaching
    ``arrow_seconds`` of travel beyond the edge."""
    from matplotlib.patches import Circle

    for i, ((cx, cy), r) in enumerate(zip(centres, radii)):
        v = velocities[i] if velocities is not None else np.zeros(2)
        moving = bool(np.hypot(*v) > 1e-6)
        ax.add_patch(Circle((cx, cy), r, facecolor=_THREAT_MOVING if moving else _THREAT,
                            edgecolor="#3c4248", linewidth=0.8, alpha=0.85, zorder=2))
        if moving:  # arrow from the centre to the edge plus `arrow_seconds` of travel
            speed = float(np.hypot(*v))
            reach = r + arrow_seconds * speed
            ax.annotate("", xy=(cx + reach * v[0] / speed, cy + reach * v[1] / speed),
                        xytext=(cx, cy), zorder=3,
                        arrowprops=dict(arrowstyle="->", color="#7a3e00", lw=1.2))


def _draw_target(ax, target: np.ndarray, radius: float) -> None:
    from matplotlib.patches import Circle

    ax.add_patch(Circle(tuple(target), radius, facecolor=_TARGET, edgecolor="#0b5e22",
                        alpha=0.55, linewidth=1.2, zorder=2))
    ax.plot([target[0]], [target[1]], marker="+", color="#0b5e22", ms=8, zorder=3)


def _uav_triangle(position: np.ndarray, heading: float, length: float) -> np.ndarray:
    """Vertices ``[3, 2]`` (m) of an isosceles triangle pointing along ``heading``."""
    c, s = math.cos(heading), math.sin(heading)
    local = np.array([[0.7, 0.0], [-0.4, 0.25], [-0.4, -0.25]]) * length
    rot = np.array([[c, -s], [s, c]])
    return position + local @ rot.T


def _draw_uav(ax, position: np.ndarray, heading: float, length: float = 14.0) -> None:
    from matplotlib.patches import Polygon

    ax.add_patch(Polygon(_uav_triangle(position, heading, length), closed=True,
                         facecolor=_UAV, edgecolor="white", linewidth=1.0, zorder=6))


def _to_rgb(fig) -> np.ndarray:
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


# -- frames -----------------------------------------------------------------------------------
def render_frame(
    state: Any,
    ranges: Any,
    config: UAVWorldConfig,
    *,
    size: tuple[int, int] = (600, 450),
    trail: Any = None,
    show_info: bool = True,
) -> np.ndarray:
    """Draw one world like the paper's Figure 6 and return the RGB image.

    Args:
        state: one world's state, unbatched (``td["state"][i]``: a TensorDict, or any mapping of
            tensors / arrays with the :data:`~uav_torchrl.envs.deploy.STATE_KEYS` keys; only
            ``position``, ``heading``, ``target``, ``threat_centres``, ``threat_radii`` are
            required, ``threat_velocities``, ``speed``, ``steps``, ``outcome`` are used if present).
        ranges: ``[R]`` LiDAR ranges (m) of that world (``td["ranges"][i]``).
        config: the world's :class:`UAVWorldConfig`.
        size: image ``(height, width)`` in pixels (default 600 x 450: the 300 m x 400 m world
            is portrait).
        trail: optional ``[T, 2]`` past positions (m), drawn as a thin line.
        show_info: write time, speed and outcome in the top-left corner.

    Returns:
        ``uint8`` array ``[H, W, 3]``.

    Drawing: world rectangle; threats as circles (grey static, orange moving with an arrow
    showing 3 s of travel); the target as a green disc of radius ``target_radius``; the UAV as a
    blue triangle along its heading; one beam per ray from the UAV: blue to ``sensor_range``
    when it sees nothing, red up to the hit point when its range is below ``sensor_range``
    (a threat or, with ``sense_border``, the border).
    """
    pos = to_numpy(state["position"]).astype(np.float64).reshape(2)
    heading = float(to_numpy(state["heading"]))
    target = to_numpy(state["target"]).astype(np.float64).reshape(2)
    centres = to_numpy(state["threat_centres"]).astype(np.float64).reshape(-1, 2)
    radii = to_numpy(state["threat_radii"]).astype(np.float64).reshape(-1)
    vel = _get(state, "threat_velocities")
    vel = None if vel is None else to_numpy(vel).astype(np.float64).reshape(-1, 2)
    ranges = to_numpy(ranges).astype(np.float64).reshape(-1)
    if ranges.shape[0] != config.num_rays:
        raise ValueError(f"render_frame: got {ranges.shape[0]} ranges, config has "
                         f"num_rays={config.num_rays}")

    fig = _new_figure(size)
    ax = _world_axes(fig, config)
    ax.set_axis_off()
    _draw_threats(ax, centres, radii, vel)
    _draw_target(ax, target, config.target_radius)
    if trail is not None:
        tr = to_numpy(trail).astype(np.float64).reshape(-1, 2)
        ax.plot(tr[:, 0], tr[:, 1], color=_UAV, lw=1.0, alpha=0.6, zorder=4)

    # sensor beams
    from matplotlib.collections import LineCollection

    angles = heading + _ray_offsets(config)
    hit = ranges < config.sensor_range * (1.0 - 1e-6)
    length = np.where(hit, ranges, config.sensor_range)
    ends = pos + length[:, None] * np.stack((np.cos(angles), np.sin(angles)), axis=-1)
    segs = np.stack((np.broadcast_to(pos, ends.shape), ends), axis=1)  # [R, 2, 2]
    colours = [_HIT if h else _BEAM for h in hit]
    ax.add_collection(LineCollection(segs, colors=colours, linewidths=0.8, alpha=0.75, zorder=5))
    if hit.any():
        ax.scatter(ends[hit, 0], ends[hit, 1], s=4, c=_HIT, zorder=5)
    _draw_uav(ax, pos, heading)

    if show_info:
        parts = []
        steps = _get(state, "steps")
        if steps is not None:
            parts.append(f"t = {float(to_numpy(steps)) * config.dt:5.1f} s")
        speed = _get(state, "speed")
        if speed is not None:
            parts.append(f"v = {float(to_numpy(speed)):4.1f} m/s")
        outcome = _get(state, "outcome")
        if outcome is not None and int(to_numpy(outcome)) != 0:
            parts.append(_OUTCOMES[int(to_numpy(outcome))])
        if parts:
            ax.text(0.035, 0.975, "   ".join(parts), transform=ax.transAxes, ha="left", va="top",
                    fontsize=9, family="monospace", zorder=10,
                    bbox=dict(facecolor="white", alpha=0.8, edgecolor="none", pad=2))
    return _to_rgb(fig)


# -- trajectories -----------------------------------------------------------------------------
def _episode_arrays(rollout: Any, index: int | None) -> dict[str, np.ndarray]:
    """Positions ``[T+1, 2]``, speeds ``[T+1]``, headings, target and the end of one episode."""
    td = rollout
    if td.batch_dims == 2:
        td = td[index or 0]
    elif td.batch_dims != 1:
        raise ValueError(f"plot_trajectory: expected a rollout of batch dims [T] or [B, T], got "
                         f"{tuple(td.batch_size)}")
    nxt = td["next"]
    done = to_numpy(nxt["done"]).reshape(-1).astype(bool)
    t_end = int(np.argmax(done)) + 1 if done.any() else done.shape[0]  # first episode only
    td, nxt = td[:t_end], nxt[:t_end]
    pos = np.concatenate((to_numpy(td["position"][:1]), to_numpy(nxt["position"])), 0).astype(np.float64)
    speed = np.concatenate((to_numpy(td["speed"][:1]), to_numpy(nxt["speed"])), 0).reshape(-1)
    heading = np.concatenate((to_numpy(td["heading"][:1]), to_numpy(nxt["heading"])), 0).reshape(-1)
    out = {"position": pos, "speed": speed.astype(np.float64), "heading": heading,
           "target": to_numpy(td["target"][0]).astype(np.float64)}
    for key in ("outcome", "path_length", "flight_time"):
        if key in nxt.keys():
            out[key] = float(to_numpy(nxt[key][-1]).reshape(-1)[0])
    return out


def _threat_arrays(threats: Any, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    if threats is None:
        return np.zeros((0, 2)), np.zeros(0), None
    if hasattr(threats, "observation_spec"):
        raise TypeError("plot_trajectory(threats=env): the worlds live in the tensordicts now; "
                        "pass the final state, e.g. threats=rollout[-1]['next', 'state']")
    if isinstance(threats, (tuple, list)):
        centres, radii = threats[0], threats[1]
        vel = threats[2] if len(threats) > 2 else None
    else:  # a mapping / TensorDict of one world (or a batch: take ``index``)
        centres, radii = threats["threat_centres"], threats["threat_radii"]
        vel = _get(threats, "threat_velocities")
        if to_numpy(radii).ndim == 2:
            centres, radii = centres[index], radii[index]
            vel = None if vel is None else vel[index]
    centres = to_numpy(centres).astype(np.float64).reshape(-1, 2)
    radii = to_numpy(radii).astype(np.float64).reshape(-1)
    vel = None if vel is None else to_numpy(vel).astype(np.float64).reshape(-1, 2)
    return centres, radii, vel


def plot_trajectory(
    rollout_td: Any,
    config: UAVWorldConfig,
    *,
    threats: Any = None,
    ax: Any = None,
    path: str | os.PathLike | None = None,
    index: int = 0,
    arrows: bool = True,
    arrow_every: int = 5,
    title: str | None = None,
    size: tuple[int, int] = (700, 560),
):
    """Draw one episode's trajectory over the world, coloured by speed (Figure 8 style).

    Args:
        rollout_td: a rollout TensorDict of batch ``[T]`` or ``[B, T]`` (``env.rollout(...)``
            or :func:`fly_episode`) with ``position`` [2] m, ``speed`` [1] m/s, ``heading``,
            ``target`` and ``("next", ...)`` entries; only its first episode (up to the first
            ``("next", "done")``) is drawn; for ``[B, T]`` world ``index`` is taken.
        config: the world's :class:`UAVWorldConfig` (world rectangle, target radius).
        threats: what to draw as threats, at their final positions. Either
            ``(centres [M, 2], radii [M])`` or ``(centres, radii, velocities [M, 2])`` arrays
            (m, m, m/s); or a mapping / TensorDict with ``threat_centres``, ``threat_radii``
            (and optionally ``threat_velocities``), unbatched or batched (world ``index``);
            such as the final world state ``rollout[-1]["next", "state"]``.
            None draws no threats.
        ax: existing Matplotlib axes to draw into (no colour bar figure is made then; the
            colour bar is attached to ``ax.figure``).
        path: if given, save the figure there (PNG, PDF, ... by extension).
        arrows: also draw arrows along the path whose length is proportional to the speed
            (every ``arrow_every`` steps), like the paper's Figure 8.
        title: figure title (default: outcome, path length and flight time).
        size: figure ``(height, width)`` in pixels when a new figure is made.

    Returns:
        The Matplotlib ``Figure``.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    ep = _episode_arrays(rollout_td, index)
    centres, radii, vel = _threat_arrays(threats, index)
    if ax is None:
        fig = _new_figure(size)
        ax = _world_axes(fig, config, rect=None)
    else:
        fig = ax.figure
        (x0, x1), (y0, y1) = config.x_range, config.y_range
        from matplotlib.patches import Rectangle

        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=_BG, edgecolor="black",
                               zorder=0))
        ax.set_xlim(x0 - 8, x1 + 8)
        ax.set_ylim(y0 - 8, y1 + 8)
        ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    _draw_threats(ax, centres, radii, vel)
    _draw_target(ax, ep["target"], config.target_radius)

    pos, speed = ep["position"], ep["speed"]
    norm = Normalize(vmin=0.0, vmax=config.v_max)
    segs = np.stack((pos[:-1], pos[1:]), axis=1)
    lc = LineCollection(segs, cmap="viridis", norm=norm, linewidths=2.2, zorder=5)
    lc.set_array(0.5 * (speed[:-1] + speed[1:]) if len(speed) > 1 else speed)
    ax.add_collection(lc)
    if arrows and len(pos) > 1:
        idx = np.arange(0, len(pos) - 1, max(1, arrow_every))
        h = ep["heading"][idx]
        scale = 0.35  # arrow length (m) per m/s of speed
        u, v = scale * speed[idx] * np.cos(h), scale * speed[idx] * np.sin(h)
        ax.quiver(pos[idx, 0], pos[idx, 1], u, v, speed[idx], cmap="viridis", norm=norm,
                  angles="xy", scale_units="xy", scale=1.0, width=0.004, zorder=6)
    ax.plot(*pos[0], marker="o", ms=8, color=_UAV, mec="white", zorder=7, label="start")
    ax.plot(*pos[-1], marker="X", ms=8, color="black", mec="white", zorder=7, label="end")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    cb = fig.colorbar(lc, ax=ax, fraction=0.046, pad=0.03)
    cb.set_label("speed (m/s)")
    if title is None:
        parts = []
        if "outcome" in ep:
            parts.append(_OUTCOMES[int(ep["outcome"])])
        if "path_length" in ep:
            parts.append(f"path {ep['path_length']:.1f} m")
        if "flight_time" in ep:
            parts.append(f"time {ep['flight_time']:.1f} s")
        title = ", ".join(parts)
    if title:
        ax.set_title(title, fontsize=10)
    if path is not None:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        fig.savefig(path, dpi=100)
    return fig
