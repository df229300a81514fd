"""UAV and threat motion: paper eqs. (1)-(2) as batched tensor functions.

Conventions: positions in m, speeds in m/s, angles in rad. The heading ``psi`` is measured
counter-clockwise from the +x axis; a positive roll turns the UAV clockwise, hence the minus
sign of eq. (1). Leading dimensions (``...``) are batch dimensions and broadcast.
"""

from __future__ import annotations

import math

import torch

__all__ = ["wrap_angle", "low_pass", "integrate_uav", "move_threats"]


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wrap angles (rad) to ``[-pi, pi)``."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def low_pass(previous: torch.Tensor, command: torch.Tensor, factor) -> torch.Tensor:
    """One step of the first-order filter of eq. (2): ``(1 - factor) * prev + factor * cmd``."""
    return previous + factor * (command - previous)


def integrate_uav(
    position: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    roll: torch.Tensor,
    eta_xy: torch.Tensor,
    eta_psi: torch.Tensor,
    *,
    g,
    dt: float,
    substeps: int,
    min_turn_speed,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integrate eq. (1) over one control period with speed and roll held.

    Args:
        position: ``[..., 2]`` m. heading, speed, roll: ``[...]`` (rad, m/s, rad).
        eta_xy: ``[..., 2]`` velocity disturbance (m/s), held over the period.
        eta_psi: ``[...]`` heading-rate disturbance (rad/s), held over the period.
        g: gravity (m/s^2). dt: control period (s). substeps: integration sub-steps.
        min_turn_speed: floor (m/s) on the speed in ``g / v`` (guards ``v -> 0``).

    Returns:
        ``(position [..., 2], heading [...] wrapped to [-pi, pi), path_increment [...] m,
        velocity [..., 2] m/s at the end of the period)``.

    The heading rate is constant over the period, so each sub-step moves along the chord of
    the arc using the mid-step heading (second-order accurate; exact for straight flight).
    """
    h = dt / substeps
    turn_speed = torch.clamp(speed, min=min_turn_speed)
    psi_dot = -(g / turn_speed) * torch.tan(roll) + eta_psi
    path = torch.zeros_like(speed)
    for _ in range(substeps):
        mid = heading + 0.5 * h * psi_dot
        velocity = torch.stack((speed * torch.cos(mid), speed * torch.sin(mid)), dim=-1) + eta_xy
        position = position + h * velocity
        path = path + h * torch.linalg.vector_norm(velocity, dim=-1)
        heading = heading + h * psi_dot
    heading = wrap_angle(heading)
    velocity = torch.stack((speed * torch.cos(heading), speed * torch.sin(heading)), dim=-1) + eta_xy
    return position, heading, path, velocity


def move_threats(
    centres: torch.Tensor, velocities: torch.Tensor, low: torch.Tensor, high: torch.Tensor, dt: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advance threat centres ``[..., M, 2]`` (m) by ``velocities`` (m/s) for ``dt`` s.

    Centres that cross the world border (``low``/``high``: ``[2]`` m) are mirrored back inside
    and the velocity component normal to that border changes sign (specular reflection).
    """
    centres = centres + dt * velocities
    below = centres < low
    above = centres > high
    centres = torch.where(below, 2 * low - centres, centres)
    centres = torch.where(above, 2 * high - centres, centres)
    velocities = torch.where(below | above, -velocities, velocities)
    return centres, velocities
