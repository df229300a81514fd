"""Every value of a training config checked before any work, each error naming its key.

Types, unknown keys and enum choices are OmegaConf's part (the structured schema of
:mod:`uav_torchrl.pipeline.schema`); :func:`validate` checks what a type cannot say: ranges,
relations between keys, finiteness (every float outside ``env.world``, new keys included),
devices, seeds and names used in paths. ``env.world`` is checked by :class:`UAVWorldConfig`,
whose errors are re-raised under their key (``env.world.<field>``).
"""

from __future__ import annotations

import math
import re
from typing import Any, Callable

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf

from uav_torchrl.planners.sensed import KNOWLEDGE

__all__ = ["validate", "RULES", "ConfigError"]


class ConfigError(ValueError):
    """A config value is out of range, inconsistent or unusable; the message names the key."""


def _int_at_least(low: int) -> tuple[Callable[[Any], bool], str]:
    return (lambda v: isinstance(v, int) and v >= low), f"an integer >= {low}"


def _optional(rule: tuple[Callable[[Any], bool], str]) -> tuple[Callable[[Any], bool], str]:
    ok, what = rule
    return (lambda v: v is None or ok(v)), f"null or {what}"


_POSITIVE = (lambda v: v > 0), "a finite number > 0"
_NON_NEGATIVE = (lambda v: v >= 0), "a finite number >= 0"
_UNIT = (lambda v: 0 <= v <= 1), "a number in [0, 1]"

#: ``key -> (check, what is expected)`` for every key with a range (floats are finite anyway).
RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "seed": ((lambda v: 0 <= v < 2**63), "an integer in [0, 2**63)"),
    "threads": _optional(_int_at_least(1)),
    "env.batch_size": _int_at_least(1),
    "trainer.learning_episodes": _int_at_least(0),
    "trainer.exploiting_episodes": _int_at_least(0),
    "trainer.exploit_sigma_xdot": _NON_NEGATIVE,
    "trainer.exploit_sigma_ydot": _NON_NEGATIVE,
    "trainer.exploit_sigma_psidot_deg": _NON_NEGATIVE,
    "trainer.rate_window": _int_at_least(1),
    "trainer.checkpoint_every": _int_at_least(1),
    "trainer.snapshot_every": _int_at_least(0),
    "trainer.steps_per_batch": _int_at_least(1),
    "trainer.max_updates_per_batch": _optional(_int_at_least(1)),
    "trainer.utd_ratio": _POSITIVE,
    "trainer.eval_every_frames": _int_at_least(0),
    "trainer.eval_worlds": _int_at_least(1),
    "trainer.eval_seed": ((lambda v: 0 <= v < 2**63), "an integer in [0, 2**63)"),
    "trainer.eval_noise_seed": ((lambda v: 0 <= v < 2**63), "an integer in [0, 2**63)"),
    "trainer.max_wall_s": _optional(_POSITIVE),
    "trainer.max_frames": _optional(_int_at_least(1)),
    "trainer.stop_at_hit": _optional(((lambda v: 0 < v <= 1), "a hit rate in (0, 1]")),
    "algo.gamma": ((lambda v: 0 <= v <= 1), "a discount in [0, 1]"),
    "algo.actor_lr": _POSITIVE,
    "algo.critic_lr": _POSITIVE,
    "algo.alpha_lr": _POSITIVE,
    "algo.adam_eps": _POSITIVE,
    "algo.batch_size": _int_at_least(1),
    "algo.buffer_size": _int_at_least(1),
    "algo.learning_starts": _int_at_least(0),
    "algo.tau": ((lambda v: 0 < v <= 1), "a soft-update factor in (0, 1]"),
    "algo.actor_logit_penalty": _NON_NEGATIVE,
    "algo.target_update_interval": _int_at_least(1),
    "algo.loss_function": ((lambda v: v in ("l1", "l2", "smooth_l1")), "one of l1, l2, smooth_l1"),
    "algo.policy_noise": _NON_NEGATIVE,
    "algo.noise_clip": _NON_NEGATIVE,
    "algo.policy_delay": _int_at_least(1),
    "algo.n_steps": _int_at_least(1),
    "algo.alpha_init": _POSITIVE,
    "algo.tqc_critics": _int_at_least(1),
    "algo.tqc_atoms": _int_at_least(1),
    "algo.tqc_drop": _int_at_least(0),
    "attack.attack_point": _int_at_least(0),
    "attack.sigma": _POSITIVE,
    "attack.num_candidates": _int_at_least(1),
    "exploration.eps_init": _UNIT,
    "exploration.eps_min": _UNIT,
    "exploration.eps_lr": _NON_NEGATIVE,
    "exploration.eps_grad": _NON_NEGATIVE,
    "exploration.ou_theta": _NON_NEGATIVE,
    "exploration.ou_sigma": _NON_NEGATIVE,
    "exploration.ou_dt": _POSITIVE,
    "exploration.gaussian_sigma": _NON_NEGATIVE,
    "exploration.teacher_share": ((lambda v: 0 <= v < 1), "a fraction in [0, 1)"),
    "exploration.teacher_knowledge": ((lambda v: v in KNOWLEDGE), f"one of {', '.join(KNOWLEDGE)}"),
    "exploration.teacher_samples": _int_at_least(1),
    "exploration.teacher_horizon": _int_at_least(1),
    "exploration.teacher_bc_weight": _NON_NEGATIVE,
    "network.hidden": ((lambda v: all(isinstance(h, int) and h >= 1 for h in v)),
                       "a list of layer widths, each an integer >= 1"),
    "experiment_name": ((lambda v: bool(re.fullmatch(r"[^/\\\x00]+", v)) and v not in (".", "..")),
                        "a non-empty name without / or \\ (it names a directory)"),
}


def validate(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` ``"<key>=<value>: expected ..."`` for the first bad value of ``cfg``
    (a config merged onto the schema)."""
    _finite_floats(cfg, "")
    for key, (ok, what) in RULES.items():
        if OmegaConf.select(cfg, key, default=_MISSING) is _MISSING:
            continue  # a key the schema no longer has
        value = _plain(OmegaConf.select(cfg, key))
        if not ok(value):
            raise ConfigError(f"{key}={value!r}: expected {what}")
    t, a, e = cfg.trainer, cfg.algo, cfg.exploration
    if t.learning_episodes + t.exploiting_episodes < 1:
        raise ConfigError("trainer.learning_episodes + trainer.exploiting_episodes must be >= 1")
    if e.eps_min > e.eps_init:
        raise ConfigError(f"exploration.eps_min={e.eps_min!r}: expected <= exploration.eps_init="
                         f"{e.eps_init!r}")
    if t.learning_episodes > 0 and a.learning_starts > a.buffer_size:
        raise ConfigError(f"algo.learning_starts={a.learning_starts!r}: expected <= algo.buffer_size="
                         f"{a.buffer_size!r} (learning would never start)")
    frames_per_batch = cfg.env.batch_size * t.steps_per_batch
    if 0 < t.eval_every_frames < frames_per_batch:
        raise ConfigError(f"trainer.eval_every_frames={t.eval_every_frames!r}: expected 0 or >= the "
                         f"frames of one collected batch (env.batch_size x trainer.steps_per_batch "
                         f"= {frames_per_batch})")
    if t.stop_at_hit is not None and t.eval_every_frames == 0:
        raise ConfigError(f"trainer.stop_at_hit={t.stop_at_hit!r} needs evaluations during training: "
                         "set trainer.eval_every_frames > 0")
    for part in ("critic", "actor"):
        if cfg.network[f"{part}_layer_norm"] and a.name.value == "dqn":
            raise ConfigError(f"network.{part}_layer_norm=True: dqn has no {part} (its Q-network "
                              "is the policy)")
    if a.name.value == "tqc" and a.tqc_drop >= a.tqc_atoms:
        raise ConfigError(f"algo.tqc_drop={a.tqc_drop!r}: expected < algo.tqc_atoms={a.tqc_atoms!r} "
                          "(the target would keep no atom)")
    if e.teacher_share and a.name.value == "dqn":
        raise ConfigError(f"exploration.teacher_share={e.teacher_share!r}: the planner teacher "
                          "commands continuous actions, dqn acts discretely")
    if e.teacher_bc_weight and (not e.teacher_share or a.name.value not in ("ddpg", "td3")):
        raise ConfigError(f"exploration.teacher_bc_weight={e.teacher_bc_weight!r}: needs a teacher "
                          "(exploration.teacher_share > 0) and algo ddpg or td3, got teacher_share="
                          f"{e.teacher_share!r}, algo {a.name.value}")
    for key in ("device", "env.device"):
        _check_device(key, OmegaConf.select(cfg, key, default=None))


_MISSING = object()


def _plain(value: Any) -> Any:
    if isinstance(value, (DictConfig, ListConfig)):
        return OmegaConf.to_container(value, resolve=True)
    return getattr(value, "value", value)  # enums: their value


def _finite_floats(node: Any, prefix: str) -> None:
    """Every float of the config, ``env.world`` excepted (UAVWorldConfig checks it), is finite."""
    if isinstance(node, DictConfig):
        for key in node.keys():
            path = f"{prefix}{key}"
            if path == "env.world":
                continue
            _finite_floats(node[key], f"{path}.")
    elif isinstance(node, ListConfig):
        for i, item in enumerate(node):
            _finite_floats(item, f"{prefix[:-1]}[{i}].")
    elif isinstance(node, float) and not math.isfinite(node):
        raise ConfigError(f"{prefix[:-1]}={node!r}: expected a finite number")


def _check_device(key: str, value: Any) -> None:
    if value is None:
        return
    try:
        device = torch.device(value)
    except (RuntimeError, TypeError, ValueError) as err:
        raise ConfigError(f"{key}={value!r}: not a torch device ({err})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{key}={value!r}: CUDA is not available on this machine")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"{key}={value!r}: MPS is not available on this machine")
