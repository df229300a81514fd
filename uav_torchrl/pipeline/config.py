"""A training config made ready to run: merged onto the schema, every value checked.

:func:`resolve_config` is the first thing :func:`~uav_torchrl.pipeline.train` does;
:func:`world_config` turns its ``env.world`` into the :class:`UAVWorldConfig` the env is built
from. The logger's package is checked here too (:func:`~uav_torchrl.pipeline.run_logger.check_backend`).
"""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from uav_torchrl.envs import UAVWorldConfig
from uav_torchrl.pipeline.run_logger import check_backend
from uav_torchrl.pipeline.schema import TrainConfig
from uav_torchrl.pipeline.validation import ConfigError, validate

__all__ = ["resolve_config", "world_config"]


def resolve_config(cfg: DictConfig | TrainConfig | dict) -> DictConfig:
    """Merge ``cfg`` onto the schema and check every value; raise before any work is done.

    Raises ``omegaconf`` errors naming the key for unknown keys or wrong types / enum
    values, and :class:`~uav_torchrl.pipeline.validation.ConfigError` (a ``ValueError``)
    naming the key for out-of-range or inconsistent values.
    """
    merged = OmegaConf.merge(OmegaConf.structured(TrainConfig), cfg)
    validate(merged)
    try:
        world_config(merged)  # UAVWorldConfig validates every world value
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err).replace("UAVWorldConfig.", "env.world.", 1)) from None
    check_backend(merged)
    discrete = merged.env.world.discrete_actions
    if (merged.algo.name.value == "dqn") != bool(discrete):
        raise ConfigError(f"algo.name={merged.algo.name.value} with env.world.discrete_actions="
                         f"{discrete}: DQN needs discrete actions, the other algorithms continuous")
    return merged


def world_config(cfg: DictConfig) -> UAVWorldConfig:
    """``cfg.env.world`` as the world config the env is built from (lists become tuples)."""
    values = OmegaConf.to_container(cfg.env.world, resolve=True)
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    return UAVWorldConfig.from_overrides(None, **values)
