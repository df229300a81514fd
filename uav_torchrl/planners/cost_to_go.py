"""The length of the shortest path to the target around the threats, on a grid, per world.

A straight-line distance traps a short-horizon planner behind a wall of threats: every
sequence that goes round first goes away from the target. :class:`GridCostToGo` gives it the
distance a UAV would still have to fly: cells whose centre lies within a threat (radius plus
the planner's margin) are blocked, and the distance
field is relaxed from the target's cells over the 8-neighbour grid (cost: the step's length)
until it stops changing; every world is one slice of one ``[B, ny, nx]`` tensor.
Positions between cell centres read the field bilinearly; a blocked or unreachable cell reads
as the largest reachable distance plus its straight-line distance to the target.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from uav_torchrl.envs.config import UAVWorldConfig
from uav_torchrl.envs.maybe_compiled import MaybeCompiled

__all__ = ["GridCostToGo", "relax_sweep"]

#: Worlds per chunk when the blocked cells are computed ([chunk, cells, threats] floats).
_CHUNK = 64


class GridCostToGo:
    """Shortest-path distances (m) to the target on a ``cell``-metre grid of ``world``."""

    def __init__(self, world: UAVWorldConfig, cell: float, margin: float,
                 compile: bool = False) -> None:
        (x0, x1), (y0, y1) = world.x_range, world.y_range
        self.cell, self.margin = float(cell), float(margin)
        self.origin = (x0, y0)
        self.nx, self.ny = max(2, math.ceil((x1 - x0) / cell)), max(2, math.ceil((y1 - y0) / cell))
        self.field: torch.Tensor | None = None  # [B, ny, nx] m
        self._sweep = MaybeCompiled(relax_sweep, dict(cell=self.cell), compile,
                                    "cost-to-go sweep", dynamic=True, owner="GridCostToGo")

    def _centres(self, dev) -> tuple[torch.Tensor, torch.Tensor]:
        xs = self.origin[0] + (torch.arange(self.nx, device=dev) + 0.5) * self.cell
        ys = self.origin[1] + (torch.arange(self.ny, device=dev) + 0.5) * self.cell
        return xs, ys

    @torch.no_grad()
    def update(self, state: dict[str, torch.Tensor], rows: torch.Tensor | None = None) -> None:
        """Recompute the fields for the threats where they are now: of every world of
        ``state`` ``[B]``, or only of the worlds ``rows`` (the others keep theirs)."""
        if rows is None or self.field is None or self.field.shape[0] != state["target"].shape[0]:
            self.field = self._fields(state)
        elif rows.numel():
            self.field = self.field.index_copy(
                0, rows, self._fields({k: v.index_select(0, rows) for k, v in state.items()}))

    def _fields(self, state: dict[str, torch.Tensor]) -> torch.Tensor:
        """The distance fields ``[B, ny, nx]`` (m) of the worlds of ``state``."""
        centres, radii, target = state["threat_centres"], state["threat_radii"], state["target"]
        dev, b = target.device, target.shape[0]
        xs, ys = self._centres(dev)
        gx, gy = xs.view(1, 1, -1), ys.view(1, -1, 1)
        blocked = torch.zeros((b, self.ny, self.nx), dtype=torch.bool, device=dev)
        reach = radii + self.margin
        for lo in range(0, b, _CHUNK):
            c, r = centres[lo:lo + _CHUNK], reach[lo:lo + _CHUNK]
            if c.shape[1] == 0:
                break
            dx = gx.unsqueeze(-1) - c[:, None, None, :, 0]
            dy = gy.unsqueeze(-1) - c[:, None, None, :, 1]
            blocked[lo:lo + _CHUNK] = (dx * dx + dy * dy <= r[:, None, None, :] ** 2).any(-1)
        to_target = torch.hypot(gx - target[:, 0].view(-1, 1, 1), gy - target[:, 1].view(-1, 1, 1))
        inf = torch.tensor(math.inf, device=dev)
        # the target's own neighbourhood starts at its straight-line distance
        field = torch.where((to_target <= 1.5 * self.cell) & ~blocked, to_target, inf)
        field = self._relax(field, blocked)
        finite = torch.isfinite(field)
        worst = torch.where(finite, field, torch.zeros_like(field)).amax((1, 2), keepdim=True)
        # cut off (or blocked): beyond every reachable cell, and still nearer where nearer the
        # target in a straight line, so a UAV shut in waits on the side the way will open
        return torch.where(finite, field, worst + to_target)

    def _relax(self, field: torch.Tensor, blocked: torch.Tensor) -> torch.Tensor:
        """Bellman-Ford on the 8-neighbour grid, batched over worlds, until nothing changes
        (checked every 8 sweeps; each sweep is one compiled pass where a compiler works)."""
        for it in range(4 * (self.nx + self.ny)):
            best = self._sweep(field, blocked)
            if it % 8 == 7 and torch.equal(best, field):
                break
            field = best
        return field

    def distance(self, position: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """The field at ``position`` ``[N, 2]`` (m) in worlds ``rows`` ``[N]`` (bilinear)."""
        fx = (position[:, 0] - self.origin[0]) / self.cell - 0.5
        fy = (position[:, 1] - self.origin[1]) / self.cell - 0.5
        fx, fy = fx.clamp(0, self.nx - 1), fy.clamp(0, self.ny - 1)
        x0, y0 = fx.floor().long().clamp(max=self.nx - 2), fy.floor().long().clamp(max=self.ny - 2)
        ax, ay = fx - x0, fy - y0
        flat = self.field.view(self.field.shape[0], -1)
        at = lambda yy, xx: flat[rows, yy * self.nx + xx]  # noqa: E731
        return ((1 - ay) * ((1 - ax) * at(y0, x0) + ax * at(y0, x0 + 1))
                + ay * ((1 - ax) * at(y0 + 1, x0) + ax * at(y0 + 1, x0 + 1)))


def relax_sweep(field: torch.Tensor, blocked: torch.Tensor, *, cell: float) -> torch.Tensor:
    """One Bellman-Ford sweep of ``field`` ``[B, ny, nx]`` (m): every free cell takes the least
    of itself and each of its 8 neighbours plus the step to it (``cell`` or ``cell * sqrt 2``)."""
    ny, nx = field.shape[-2:]
    diagonal = cell * math.sqrt(2)
    padded = F.pad(field.unsqueeze(1), (1, 1, 1, 1), value=math.inf).squeeze(1)
    best = field
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                step = diagonal if dy and dx else cell
                best = torch.minimum(best, padded[:, 1 + dy:1 + dy + ny, 1 + dx:1 + dx + nx] + step)
    return torch.where(blocked, math.inf, best)
