"""The learner: one shared update, its replay storage, and the paper's delayed-learning schedule."""
from uav_torchrl.trainers.delayed_learning import DelayedLearning
from uav_torchrl.trainers.objectives import (
    DDPGObjective,
    LossModuleObjective,
    SACObjective,
    TD3Objective,
    make_objective,
)
from uav_torchrl.trainers.replay import TransitionReplay
from uav_torchrl.trainers.update import Update

__all__ = [
    "DelayedLearning",
    "TransitionReplay",
    "Update",
    "make_objective",
    "DDPGObjective",
    "SACObjective",
    "TD3Objective",
    "LossModuleObjective",
]
