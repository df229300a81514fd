"""The UAV's LiDAR: exact ray casting against circles and the world border (batched)."""

from __future__ import annotations

import torch

__all__ = ["ray_components", "ray_directions", "cast_rays", "cast_rays_xy", "sensed_circles"]


def ray_components(heading: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(cos, sin)`` ``[..., R]`` of the rays for headings ``[...]`` (rad) and offsets ``[R]``."""
    angles = heading.unsqueeze(-1) + offsets
    return torch.cos(angles), torch.sin(angles)


def ray_directions(heading: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Unit ray directions ``[..., R, 2]`` for headings ``[...]`` (rad) and ray offsets ``[R]``."""
    return torch.stack(ray_components(heading, offsets), dim=-1)


def cast_rays(
    origin: torch.Tensor,
    directions: torch.Tensor,
    centres: torch.Tensor,
    radii: torch.Tensor,
    max_range,
    bounds: torch.Tensor | None = None,
) -> torch.Tensor:
    """Distance (m) along each ray to its first hit, ``max_range`` when nothing is hit.

    Args:
        origin: ``[B, 2]`` ray origin (m).
        directions: ``[B, R, 2]`` unit directions.
        centres: ``[B, M, 2]`` circle centres (m); radii: ``[B, M]`` (m). ``M`` may be 0.
        max_range: sensor range (m).
        bounds: optional ``[4]`` world rectangle ``(x_min, x_max, y_min, y_max)``: rays also
            stop where they leave it. An origin inside a circle, or outside the rectangle,
            reads 0.

    Returns:
        ``[B, R]`` distances in ``[0, max_range]``.

    A ray ``o + t u`` meets circle ``(c, r)`` where ``t^2 - 2 t b + |w|^2 - r^2 = 0`` with
    ``w = c - o`` and ``b = w . u``. From outside (``|w|^2 - r^2 > 0``) it hits iff ``b >= 0``
    and ``b^2 >= |w|^2 - r^2``, at ``b - sqrt(b^2 - |w|^2 + r^2)``; from inside or on the
    circle it reads 0.

    Eager, only the (world, threat) pairs within reach are cast: a circle whose nearest point
    lies beyond ``max_range`` (``|w| - r > max_range``) cannot shorten any ray, so the pairs
    with ``|w| < max_range + r + 1 m`` are gathered (a host sync: ``nonzero``) and their ray
    distances reduced per world with ``scatter_reduce(amin)``; on the default world that is
    ~2 of 24 threats per world. Under ``torch.compile`` (static shapes, no sync) every pair is
    cast, one threat at a time into a running minimum over ``[B, R]``, which Inductor fuses
    into one vectorised loop over worlds and rays (a ``[B, M, R]`` tensor would be
    materialised between two kernels). Both give the same distances.
    """
    return cast_rays_xy(origin, directions[..., 0], directions[..., 1], centres, radii,
                        max_range, bounds)


def cast_rays_xy(origin: torch.Tensor, ux: torch.Tensor, uy: torch.Tensor,
                 centres: torch.Tensor, radii: torch.Tensor, max_range,
                 bounds: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`cast_rays` with the ray directions as two ``[B, R]`` tensors (cos, sin)."""
    # ``+ max_range`` rather than ``float(max_range)``: a tensor range stays on the device
    # (no host sync, no torch.compile graph break)
    dist = torch.zeros(ux.shape, dtype=origin.dtype, device=origin.device) + max_range
    # (no threat, M = 0: both paths leave every ray at max_range)
    w = centres - origin.unsqueeze(-2)  # [B, M, 2]
    wx, wy = w[..., 0], w[..., 1]  # [B, M]
    d2 = wx * wx + wy * wy  # |w|^2, [B, M]
    c = d2 - radii * radii
    if torch.compiler.is_compiling():
        for m in range(centres.shape[-2]):
            t = _circle_hit(ux, uy, wx[..., m:m + 1], wy[..., m:m + 1], c[..., m:m + 1],
                            max_range)
            dist = torch.minimum(dist, t)
    else:
        reach = max_range + radii + _REACH_MARGIN  # [B, M]
        near = (d2 < reach * reach).flatten(0, -2)  # [B', M]
        world, threat = torch.nonzero(near, as_tuple=True)  # K pairs
        ux_, uy_ = ux.flatten(0, -2)[world], uy.flatten(0, -2)[world]  # [K, R]
        pick = lambda v: v.flatten(0, -2)[world, threat].unsqueeze(-1)  # noqa: E731, [K, 1]
        t = _circle_hit(ux_, uy_, pick(wx), pick(wy), pick(c), max_range)  # [K, R]
        rows = world.unsqueeze(-1).expand_as(t)
        dist = dist.flatten(0, -2).scatter_reduce(0, rows, t, "amin",
                                                  include_self=True).view_as(dist)
    dist = torch.clamp(dist, min=0.0)
    if bounds is not None:
        ox, oy = origin[..., 0:1], origin[..., 1:2]  # [B, 1]
        inf = _inf(origin)
        tx = _exit_time(ox, ux, bounds[0], bounds[1], inf)
        ty = _exit_time(oy, uy, bounds[2], bounds[3], inf)
        dist = torch.minimum(dist, torch.clamp(torch.minimum(tx, ty), min=0.0))
    return dist


def sensed_circles(origin: torch.Tensor, ux: torch.Tensor, uy: torch.Tensor,
                   centres: torch.Tensor, radii: torch.Tensor, max_range,
                   bounds: torch.Tensor | None = None) -> torch.Tensor:
    """Which circles the rays see: ``[B, M]`` bool, True where some ray's first hit lies on
    that circle (nearer than ``max_range``, and than the border when ``bounds`` is given).

    Arguments as :func:`cast_rays_xy`, whose distances are the first hits. A circle behind a
    nearer one along every ray, between two rays, or out of range is not seen; one that holds
    the origin is (its rays read 0). Every (world, circle, ray) triple is cast, ``[B, M, R]``:
    for the planner that knows what the sensor knows, not for the env's hot path.
    """
    first = cast_rays_xy(origin, ux, uy, centres, radii, max_range, bounds)  # [B, R]
    w = centres - origin.unsqueeze(-2)  # [B, M, 2]
    wx, wy = w[..., 0:1], w[..., 1:2]  # [B, M, 1]
    c = wx * wx + wy * wy - (radii * radii).unsqueeze(-1)
    t = _circle_hit(ux.unsqueeze(-2), uy.unsqueeze(-2), wx, wy, c, max_range)  # [B, M, R]
    return ((t <= first.unsqueeze(-2)) & (t < max_range)).any(-1)


#: Extra reach (m) of the eager pair culling, so that rounding never drops a pair that hits.
_REACH_MARGIN = 1.0


def _inf(like: torch.Tensor) -> torch.Tensor:
    return torch.full((), float("inf"), dtype=like.dtype, device=like.device)


def _circle_hit(ux: torch.Tensor, uy: torch.Tensor, wx: torch.Tensor, wy: torch.Tensor,
                c: torch.Tensor, max_range) -> torch.Tensor:
    """Distance along rays ``(ux, uy)`` ``[N, R]`` to circles at offset ``(wx, wy)`` ``[N, 1]``
    (m) with ``c = |w|^2 - r^2`` ``[N, 1]``; ``max_range`` on a miss, 0 from inside."""
    b = ux * wx + uy * wy
    disc = b * b - c
    t = torch.where((disc >= 0) & (b >= 0), b - torch.sqrt(torch.clamp(disc, min=0.0)), max_range)
    return torch.where(c <= 0, torch.zeros_like(t), t)


def _exit_time(o: torch.Tensor, u: torch.Tensor, low, high, inf: torch.Tensor) -> torch.Tensor:
    """Ray parameter at which coordinate ``o + t u`` leaves ``[low, high]`` (inf if never).

    0 when ``o`` already lies outside ``[low, high]`` (whatever the direction).
    """
    safe = torch.where(u == 0, torch.ones_like(u), u)
    t = torch.where(u > 0, (high - o) / safe, (low - o) / safe)
    t = torch.where(u == 0, inf, t)
    return torch.where((o < low) | (o > high), torch.zeros_like(t), t)
