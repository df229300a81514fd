"""The planner that knows what the UAV's sensor knows: what a policy's information allows.

:class:`~uav_torchrl.planners.MPPIPlanner` knows every threat of the world, so its hit rate
bounds what any controller can do, but not what a controller can do with what a learnt policy
observes: the first hit of each of the sensor's rays (30 rays over +-45 deg, 40 m, by
default). :class:`SensedPlanner` flies the same planner on a copy of the world state in which
every threat the sensor has not seen is taken out of the world (moved far outside it, radius 0,
standing still), so neither its rollouts nor its grid cost-to-go know about it (the rollouts
from the decision it is seen on; the grid, as for the planner that knows the world, from its
next recomputation, every ``grid_every`` decisions):

- ``knowledge="sensor"``: the threats a ray of this decision's scan hits first
  (:func:`~uav_torchrl.envs.lidar.sensed_circles`: one behind another, between two rays or out
  of range is unseen);
- ``knowledge="memory"``: those and every threat a ray hit at an earlier decision of the same
  episode, tracked exactly from then on (a perfect memory of what was seen);
- ``knowledge="world"``: every threat (the :class:`MPPIPlanner` itself, action for action).

It estimates what a controller with the policy's information can do; it is not a bound either
way: it knows each seen threat's centre, radius and velocity exactly (a ray gives one distance),
and it plans as if the space it has not seen were free.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from uav_torchrl.envs.config import UAVWorldConfig
from uav_torchrl.envs.lidar import ray_components, sensed_circles
from uav_torchrl.envs.params import world_params
from uav_torchrl.planners.mppi import MPPIPlanner, PlannerConfig, PlannerConfigError

__all__ = ["KNOWLEDGE", "SensedPlanner", "make_planner"]

#: What a planner may know of the threats, most to least.
KNOWLEDGE = ("world", "memory", "sensor")

#: Distance (m) beyond the world's far corner at which an unseen threat is parked: farther
#: than any look-ahead reaches, so it never comes within a margin of a rollout.
_PARK = 1.0e4


class SensedPlanner:
    """``td -> td``: :class:`MPPIPlanner` told only the threats the sensor has seen.

    Args:
        world: the world it flies in (its sensor: ``num_rays``, ``sensor_half_angle_deg``,
            ``sensor_range``, ``sense_border``).
        config: the planner's :class:`PlannerConfig` (or a mapping of its fields).
        knowledge: ``"sensor"``, ``"memory"`` or ``"world"`` (module docstring).
        device: where it plans.

    The memory of a world restarts with its episode (``state["steps"] == 0``).
    """

    def __init__(self, world: UAVWorldConfig, config: PlannerConfig | dict | None = None,
                 knowledge: str = "memory", device: torch.device | str | None = None) -> None:
        if knowledge not in KNOWLEDGE:
            raise PlannerConfigError(f"planner knowledge={knowledge!r}: expected one of "
                                     f"{list(KNOWLEDGE)}")
        self.planner = MPPIPlanner(world, config, device)
        self.world, self.knowledge = world, knowledge
        self._params: dict[str, torch.Tensor] | None = None
        self._known: torch.Tensor | None = None  # [B, M] bool: seen so far this episode

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get("state")
        tensordict.set("action", self.act({k: state.get(k) for k in state.keys()}))
        return tensordict

    def reset(self) -> None:
        """Forget every plan and everything seen."""
        self.planner.reset()
        self._known = None

    def state_dict(self) -> dict:
        """The planner's state (:meth:`MPPIPlanner.state_dict`) and what was seen so far."""
        return {"planner": self.planner.state_dict(), "known": self._known}

    def load_state_dict(self, state: dict) -> None:
        """Continue from :meth:`state_dict`'s state."""
        self.planner.load_state_dict(state["planner"])
        self._known = state["known"]

    def act(self, state: dict[str, torch.Tensor]) -> torch.Tensor:
        """The action ``[B, 2]`` the planner takes knowing only what the sensor has seen."""
        if self.knowledge == "world":
            return self.planner.act(state)
        return self.planner.act(self.known_state(state))

    @torch.no_grad()
    def known_state(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``state`` with every threat not (yet) seen parked outside the world (and the seen
        set updated: call once per decision)."""
        seen = self.sees(state)
        fresh = (state["steps"] == 0).unsqueeze(-1)
        if self.knowledge == "memory" and self._known is not None and self._known.shape == seen.shape:
            seen = seen | (self._known & ~fresh)
        self._known = seen
        park = torch.tensor([self.world.x_range[1] + _PARK, self.world.y_range[1] + _PARK],
                            dtype=state["threat_centres"].dtype, device=seen.device)
        out = dict(state)
        out["threat_centres"] = torch.where(seen.unsqueeze(-1), state["threat_centres"], park)
        out["threat_velocities"] = torch.where(seen.unsqueeze(-1), state["threat_velocities"], 0.0)
        out["threat_radii"] = torch.where(seen, state["threat_radii"], 0.0)
        return out

    def sees(self, state: dict[str, torch.Tensor]) -> torch.Tensor:
        """``[B, M]`` bool: the threats a ray of the UAV's sensor hits first now."""
        dev = state["position"].device
        if self._params is None or self._params["bounds"].device != dev:
            self._params = dict(world_params(self.world, dev).items())
        p = self._params
        ux, uy = ray_components(state["heading"], p["ray_offsets"])
        return sensed_circles(state["position"], ux, uy, state["threat_centres"],
                              state["threat_radii"], p["sensor_range"],
                              p["bounds"] if self.world.sense_border else None)


def make_planner(world: UAVWorldConfig, config: PlannerConfig | dict | None = None,
                 knowledge: str = "world", device: torch.device | str | None = None):
    """The planner of ``knowledge``: :class:`MPPIPlanner` for ``"world"``, else a
    :class:`SensedPlanner`."""
    if knowledge == "world":
        return MPPIPlanner(world, config, device)
    return SensedPlanner(world, config, knowledge, device)
