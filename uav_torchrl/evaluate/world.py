"""The evaluation's world: a :class:`UAVWorldConfig` built from the config's field overrides.

The one place that turns override fields (lists where the config has tuples) into the world
every evaluation flies in: :func:`world_from_fields` for a unit's stored fields,
:func:`eval_world` for ``cfg.world``, and :class:`EvalConfigError`, what a bad value raises.
A leaf of :mod:`uav_torchrl.evaluate`: the app, the units of work and the figures import it.
"""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from uav_torchrl.envs import UAVWorldConfig

__all__ = ["EvalConfigError", "eval_world", "world_from_fields"]


class EvalConfigError(ValueError):
    """A bad evaluation config value (the message names the key and the value)."""


def world_from_fields(fields: dict) -> UAVWorldConfig:
    """The paper's defaults with ``fields``' overrides (lists read as the tuples they stand for:
    JSON and the config hold no tuple)."""
    return UAVWorldConfig.from_overrides(
        None, **{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in fields.items()})


def eval_world(cfg: DictConfig) -> UAVWorldConfig:
    """The evaluation's world: the paper's defaults with ``cfg.world``'s overrides."""
    fields = OmegaConf.to_container(cfg.world, resolve=True) if cfg.world is not None else {}
    try:
        return world_from_fields(fields)
    except (TypeError, ValueError) as err:
        raise EvalConfigError(f"world={fields!r}: {err}") from None
