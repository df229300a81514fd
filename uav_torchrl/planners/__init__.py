"""Planners that know the world: the task's ceiling, and a teacher for learners.

:class:`MPPIPlanner` plans on copies of the true world state with the env's own transition;
see :mod:`uav_torchrl.planners.mppi`. :class:`SensedPlanner` is the same planner told only the
threats the UAV's sensor has seen (:mod:`uav_torchrl.planners.sensed`).
"""

from uav_torchrl.planners.mppi import MPPIPlanner, PlannerConfig, PlannerConfigError
from uav_torchrl.planners.sensed import KNOWLEDGE, SensedPlanner, make_planner

__all__ = ["MPPIPlanner", "PlannerConfig", "PlannerConfigError", "SensedPlanner", "KNOWLEDGE",
           "make_planner"]
