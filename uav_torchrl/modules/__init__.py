"""TorchRL modules: the paper's mixed exploration (Algorithm 3)."""
from uav_torchrl.modules.mixed_exploration import MixedExploration

__all__ = ["MixedExploration"]
