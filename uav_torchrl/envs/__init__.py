"""The UAV world: a batched TorchRL environment of the paper's platform."""

from uav_torchrl.envs.config import Scenario, UAVWorldConfig, threats_for_density
from uav_torchrl.envs.deploy import deploy_from_seeds
from uav_torchrl.envs.uav_world import UAVWorldEnv
from uav_torchrl.envs.world_step import OBS_LAYOUT, Outcome

__all__ = ["UAVWorldEnv", "UAVWorldConfig", "Scenario", "Outcome", "OBS_LAYOUT",
           "threats_for_density", "deploy_from_seeds"]
