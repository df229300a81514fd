"""TorchRL transforms: the paper's adversarial attack trick (Algorithm 2: the transform, the
target critic it prices candidates with, the clean observations the replay stores), and
``NextInput`` (the tensordict a collector steps next, for checkpoints)."""
from uav_torchrl.transforms.adversarial import AdversarialObservation
from uav_torchrl.transforms.clean_observation import default_clean_key, restore_clean_observation
from uav_torchrl.transforms.next_input import NextInput
from uav_torchrl.transforms.target_critic import TargetCritic, target_critic_from_loss

__all__ = [
    "AdversarialObservation",
    "NextInput",
    "TargetCritic",
    "default_clean_key",
    "restore_clean_observation",
    "target_critic_from_loss",
]
