"""Trainer hooks: the paper's delayed learning trick (Algorithm 1)."""
from uav_torchrl.trainers.delayed_learning import DelayedLearning

__all__ = ["DelayedLearning"]
