"""The world a training run learnt in, and the one its exploiting stage flew.

Both are read from the run's ``config.yaml``: the learning world's motion disturbances are
``env.world.sigma_*``, the exploiting stage's ``trainer.exploit_sigma_*``; a key the config
lacks takes the schema's default. :func:`worlds_line` is the sentence the protocol report
(``learning/protocol.md``) and the evaluation report (``REPORT.md``) print about them, so a
table that mixes runs learnt in different worlds says so.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import yaml

from uav_torchrl.envs import UAVWorldConfig
from uav_torchrl.pipeline.schema import TrainerConf

__all__ = ["SIGMA_KEYS", "CLEAN", "Sigmas", "run_disturbances", "format_sigmas", "worlds_line"]

#: The disturbance keys, in the order of every ``Sigmas`` tuple.
SIGMA_KEYS = ("sigma_xdot", "sigma_ydot", "sigma_psidot_deg")
#: ``(sigma_xdot [m/s], sigma_ydot [m/s], sigma_psidot [deg/s])``
Sigmas = tuple[float, float, float]
CLEAN: Sigmas = (0.0, 0.0, 0.0)

_WORLD, _TRAINER = UAVWorldConfig(), TrainerConf()


def run_disturbances(config: Path) -> tuple[Sigmas, Sigmas]:
    """``(learning world, exploiting stage)`` sigmas of the run whose ``config.yaml`` is
    ``config`` (a missing file or key: the schema's defaults, a clean learning world)."""
    cfg = (yaml.safe_load(config.read_text()) if config.exists() else None) or {}
    world = (cfg.get("env") or {}).get("world") or {}
    trainer = cfg.get("trainer") or {}
    learn = tuple(float(world.get(k, getattr(_WORLD, k))) for k in SIGMA_KEYS)
    exploit = tuple(float(trainer.get(f"exploit_{k}", getattr(_TRAINER, f"exploit_{k}")))
                    for k in SIGMA_KEYS)
    return learn, exploit


def format_sigmas(s: Sigmas) -> str:
    """``"clean"`` for zeros, else ``"σ = 15 / 15 / 7.5°"``."""
    return "clean" if not any(s) else f"σ = {s[0]:g} / {s[1]:g} / {s[2]:g}°"


def _seeds(seeds: list[int]) -> str:
    return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))


def worlds_line(learning: Mapping[str, Mapping[int, Sigmas]], exploiting: Iterable[Sigmas]) -> str:
    """One paragraph: the learning world per experiment and the exploiting stage's.

    ``learning``: experiment -> seed -> its learning world's sigmas; ``exploiting``: the
    exploiting stages' sigmas (distinct ones are listed). All clean is the paper's protocol;
    an experiment whose seeds learnt in different worlds is listed seed by seed and named.
    """
    exploit = sorted(set(map(tuple, exploiting)))
    stage = ("exploiting stage " + ", ".join(("disturbed, " if any(e) else "") + format_sigmas(e)
                                             for e in exploit) if exploit else "")
    if all(tuple(s) == CLEAN for seeds in learning.values() for s in seeds.values()):
        return "Learning world clean (the paper's protocol)" + (f"; {stage}." if stage else ".")
    parts, mixed = [], []
    for name, seeds in learning.items():
        by_world: dict[tuple, list[int]] = {}
        for seed, s in sorted(seeds.items()):
            by_world.setdefault(tuple(s), []).append(seed)
        if len(by_world) == 1:
            parts.append(f"{name}: {format_sigmas(next(iter(by_world)))}")
        else:
            mixed.append(name)
            parts.append(f"{name}: " + ", ".join(f"{format_sigmas(s)} ({_seeds(k)})"
                                                 for s, k in sorted(by_world.items())))
    line = ("**Learning world disturbed** (not the paper's protocol; learning-stage rates are "
            f"measured in it): {'; '.join(parts)}.")
    if mixed:
        line += (f" **Mixed:** the seeds of {', '.join(mixed)} learnt in different worlds, so "
                 "their means pool two protocols.")
    return line + (f" The {stage}." if stage else "")
