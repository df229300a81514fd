"""Shaped reward of paper eqs. (4)-(8)."""

from __future__ import annotations

import torch

from uav_torchrl.envs.dynamics import wrap_angle

__all__ = ["heading_error", "reward_terms", "shaped_reward"]


def heading_error(position: torch.Tensor, heading: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Delta psi ``[...]`` in ``[0, pi]`` (rad): angle between the heading and the target bearing."""
    rel = target - position
    bearing = torch.atan2(rel[..., 1], rel[..., 0])
    return torch.abs(wrap_angle(bearing - heading))


def reward_terms(
    dist_prev: torch.Tensor,
    dist_cur: torch.Tensor,
    speed: torch.Tensor,
    delta_psi: torch.Tensor,
    front_distance: torch.Tensor,
    v_max,
    sensor_range,
) -> torch.Tensor:
    """The four terms ``[..., 4]`` = (r_A, r_B, r_C, r_D) of eqs. (4)-(7).

    r_A = D_pre - D_cur (m); r_B = v / v_max * cos(dpsi); r_C = -dpsi / 4;
    r_D = v / v_max * (D_f / D_s - 1).
    """
    ratio = speed / v_max
    return torch.stack(
        (
            dist_prev - dist_cur,
            ratio * torch.cos(delta_psi),
            -delta_psi / 4,
            ratio * (front_distance / sensor_range - 1),
        ),
        dim=-1,
    )


def shaped_reward(terms: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Eq. (8): ``sum_i mu_i r_i`` over the last dim of ``terms`` ``[..., 4]``."""
    return (terms * weights).sum(-1)
