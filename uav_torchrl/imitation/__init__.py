"""Learning from the planner: DAgger (:mod:`uav_torchrl.imitation.dagger`),
``python -m uav_torchrl.imitation``."""

from uav_torchrl.imitation.dagger import DaggerConfig, dagger

__all__ = ["DaggerConfig", "dagger"]
