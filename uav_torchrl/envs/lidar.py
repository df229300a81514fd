"""The UAV's LiDAR: exact ray casting against circles and the world border (batched)."""

from __future__ import annotations

import torch

__all__ = ["ray_directions", "cast_rays"]


def ray_directions(heading: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Unit ray directions ``[..., R, 2]`` for headings ``[...]`` (rad) and ray offsets ``[R]``."""
    angles = heading.unsqueeze(-1) + offsets
    return torch.stack((torch.cos(angles), torch.sin(angles)), dim=-1)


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

    The ``[B, M, R]`` pair terms are written elementwise (no ``einsum``) with the rays last, so
    that ``torch.compile`` fuses them and the reduction over threats into one loop nest.
    """
    inf = torch.full((), float("inf"), dtype=origin.dtype, device=origin.device)
    # ``+ max_range`` rather than ``float(max_range)``: a tensor range stays on the device
    # (no host sync, no torch.compile graph break)
    dist = torch.zeros(directions.shape[:-1], dtype=origin.dtype, device=origin.device) + max_range
    if centres.shape[-2] > 0:
        w = centres - origin.unsqueeze(-2)  # [B, M, 2]
        c = ((w * w).sum(-1) - radii * radii).unsqueeze(-1)  # [B, M, 1]
        ux, uy = directions[..., 0].unsqueeze(-2), directions[..., 1].unsqueeze(-2)  # [B, 1, R]
        b = ux * w[..., 0].unsqueeze(-1) + uy * w[..., 1].unsqueeze(-1)  # [B, M, R]
        disc = b * b - c
        t = torch.where((disc >= 0) & (b >= 0), b - torch.sqrt(torch.clamp(disc, min=0.0)), inf)
        t = torch.where(c <= 0, torch.zeros_like(t), t)
        dist = torch.minimum(dist, torch.clamp(t.amin(-2), min=0.0))
    if bounds is not None:
        ox, oy = origin[..., 0:1], origin[..., 1:2]  # [B, 1]
        ux, uy = directions[..., 0], directions[..., 1]  # [B, R]
        tx = _exit_time(ox, ux, bounds[0], bounds[1], inf)
        ty = _exit_time(oy, uy, bounds[2], bounds[3], inf)
        dist = torch.minimum(dist, torch.clamp(torch.minimum(tx, ty), min=0.0))
    return dist


def _exit_time(o: torch.Tensor, u: torch.Tensor, low, high, inf: torch.Tensor) -> torch.Tensor:
    """Ray parameter at which coordinate ``o + t u`` leaves ``[low, high]`` (inf if never).

    0 when ``o`` already lies outside ``[low, high]`` (whatever the direction).
    """
    safe = torch.where(u == 0, torch.ones_like(u), u)
    t = torch.where(u > 0, (high - o) / safe, (low - o) / safe)
    t = torch.where(u == 0, inf, t)
    return torch.where((o < low) | (o > high), torch.zeros_like(t), t)
