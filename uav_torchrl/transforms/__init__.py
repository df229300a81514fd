"""TorchRL transforms: the paper's adversarial attack trick (Algorithm 2)."""
from uav_torchrl.transforms.adversarial import (
    AdversarialObservation,
    TargetCritic,
    default_clean_key,
    restore_clean_observation,
    target_critic_from_loss,
)

__all__ = [
    "AdversarialObservation",
    "TargetCritic",
    "default_clean_key",
    "restore_clean_observation",
    "target_critic_from_loss",
]
