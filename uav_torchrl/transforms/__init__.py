"""TorchRL transforms: the paper's adversarial attack trick (Algorithm 2), and ``NextInput``
(the tensordict a collector steps next, for checkpoints)."""
from uav_torchrl.transforms.adversarial import (
    AdversarialObservation,
    TargetCritic,
    default_clean_key,
    restore_clean_observation,
    target_critic_from_loss,
)
from uav_torchrl.transforms.next_input import NextInput

__all__ = [
    "AdversarialObservation",
    "NextInput",
    "TargetCritic",
    "default_clean_key",
    "restore_clean_observation",
    "target_critic_from_loss",
]
