"""Planners that know the world: the task's ceiling, and a teacher for learners.

:class:`MPPIPlanner` plans on copies of the true world state with the env's own transition;
see :mod:`uav_torchrl.planners.mppi`.
"""

from uav_torchrl.planners.mppi import MPPIPlanner, PlannerConfig, PlannerConfigError

__all__ = ["MPPIPlanner", "PlannerConfig", "PlannerConfigError"]
