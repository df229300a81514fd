"""The shared training pipeline (config schema, agent builder, run loop, outputs)."""

from uav_torchrl.pipeline.export import export_critic, export_policy, load_critic, load_policy
from uav_torchrl.pipeline.run import RunResult, resolve_config, train
from uav_torchrl.pipeline.schema import TrainConfig, register_configs

__all__ = ["train", "resolve_config", "RunResult", "TrainConfig", "register_configs",
           "export_policy", "load_policy", "export_critic", "load_critic"]
