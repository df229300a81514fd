"""The world a training run learnt in, and the one its exploiting stage flew.

Both are read from the run's ``config.yaml``: the learning world's motion disturbances are
``env.world.sigma_*`` and its per-world draws ``env.world.threat_density_range`` /
``moving_fraction_range`` (randomised worlds), the exploiting stage's
``trainer.exploit_sigma_*``; a key the config lacks takes the schema's default.
:func:`worlds_line` is the sentence the protocol report (``learning/protocol.md``) and the
evaluation report (``REPORT.md``) print about them, so a table that mixes runs learnt in
different worlds says so.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

from uav_torchrl.envs import UAVWorldConfig
from uav_torchrl.pipeline.schema import TrainerConf

__all__ = ["SIGMA_KEYS", "RANGE_KEYS", "CLEAN", "Sigmas", "LearningWorld", "run_disturbances",
           "run_learning_world", "format_sigmas", "worlds_line"]

#: The disturbance keys, in the order of every ``Sigmas`` tuple.
SIGMA_KEYS = ("sigma_xdot", "sigma_ydot", "sigma_psidot_deg")
#: ``(sigma_xdot [m/s], sigma_ydot [m/s], sigma_psidot [deg/s])``
Sigmas = tuple[float, float, float]
CLEAN: Sigmas = (0.0, 0.0, 0.0)
#: The per-world draws of a randomised world, and how the report names them.
RANGE_KEYS = {"threat_density_range": "density", "moving_fraction_range": "moving share"}

_WORLD, _TRAINER = UAVWorldConfig(), TrainerConf()


def _sections(config: Path) -> tuple[dict, dict]:
    """``env.world`` and ``trainer`` of a run's ``config.yaml`` (empty where missing)."""
    cfg = (yaml.safe_load(config.read_text()) if config.exists() else None) or {}
    return (cfg.get("env") or {}).get("world") or {}, cfg.get("trainer") or {}


def _learning_sigmas(world: dict) -> Sigmas:
    """The sigmas of a config's ``env.world`` section (the world's defaults where missing)."""
    return tuple(float(world.get(k, getattr(_WORLD, k))) for k in SIGMA_KEYS)


def run_disturbances(config: Path) -> tuple[Sigmas, Sigmas]:
    """``(learning world, exploiting stage)`` sigmas of the run whose ``config.yaml`` is
    ``config`` (a missing file or key: the schema's defaults, a clean learning world)."""
    world, trainer = _sections(config)
    learn = _learning_sigmas(world)
    exploit = tuple(float(trainer.get(f"exploit_{k}", getattr(_TRAINER, f"exploit_{k}")))
                    for k in SIGMA_KEYS)
    return learn, exploit


@dataclass(frozen=True, order=True)
class LearningWorld:
    """The world a run learnt in: its disturbances and the ranges its worlds were drawn from."""

    #: ``(sigma_xdot, sigma_ydot, sigma_psidot_deg)`` of the learning world
    sigmas: Sigmas = CLEAN
    #: ``(key of RANGE_KEYS, (low, high))`` of each per-world draw; empty for a fixed world
    ranges: tuple[tuple[str, tuple[float, float]], ...] = ()

    @classmethod
    def of(cls, value: "LearningWorld | Iterable[float]") -> "LearningWorld":
        """``value`` itself, or the fixed world of a sigmas tuple."""
        return value if isinstance(value, cls) else cls(tuple(float(v) for v in value))

    def __str__(self) -> str:
        text = format_sigmas(self.sigmas)
        if self.ranges:
            text += ", randomised worlds (" + ", ".join(
                f"{RANGE_KEYS[k]} U({lo:g}, {hi:g})" for k, (lo, hi) in self.ranges) + ")"
        return text


def run_learning_world(config: Path) -> LearningWorld:
    """The learning world of the run whose ``config.yaml`` is ``config`` (see
    :func:`run_disturbances`), with the per-world ranges it drew its worlds from."""
    world = _sections(config)[0]
    ranges = tuple((k, (float(world[k][0]), float(world[k][1])))
                   for k in RANGE_KEYS if world.get(k) is not None)
    return LearningWorld(_learning_sigmas(world), ranges)


def format_sigmas(s: Sigmas) -> str:
    """``"clean"`` for zeros, else ``"σ = 15 / 15 / 7.5°"``."""
    return "clean" if not any(s) else f"σ = {s[0]:g} / {s[1]:g} / {s[2]:g}°"


def _seeds(seeds: list[int]) -> str:
    return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))


def worlds_line(learning: Mapping[str, Mapping[int, LearningWorld | Sigmas]],
                exploiting: Iterable[Sigmas]) -> str:
    """One paragraph: the learning world per experiment and the exploiting stage's.

    ``learning``: experiment -> seed -> its learning world (a :class:`LearningWorld`, or the
    sigmas of a fixed one); ``exploiting``: the exploiting stages' sigmas (distinct ones are
    listed). All clean and fixed is the paper's protocol; an experiment whose seeds learnt in
    different worlds is listed seed by seed and named.
    """
    learning = {n: {s: LearningWorld.of(w) for s, w in seeds.items()} for n, seeds in learning.items()}
    exploit = sorted(set(map(tuple, exploiting)))
    stage = ("exploiting stage " + ", ".join(("disturbed, " if any(e) else "") + format_sigmas(e)
                                             for e in exploit) if exploit else "")
    every = [w for seeds in learning.values() for w in seeds.values()]
    if all(w == LearningWorld() for w in every):
        return "Learning world clean (the paper's protocol)" + (f"; {stage}." if stage else ".")
    parts, mixed = [], []
    for name, seeds in learning.items():
        by_world: dict[LearningWorld, list[int]] = {}
        for seed, w in sorted(seeds.items()):
            by_world.setdefault(w, []).append(seed)
        if len(by_world) == 1:
            parts.append(f"{name}: {next(iter(by_world))}")
        else:
            mixed.append(name)
            parts.append(f"{name}: " + ", ".join(f"{w} ({_seeds(k)})"
                                                 for w, k in sorted(by_world.items())))
    kind = " or ".join(k for k, on in (("disturbed", any(any(w.sigmas) for w in every)),
                                       ("randomised", any(w.ranges for w in every))) if on)
    line = (f"**Learning world {kind}** (not the paper's protocol; learning-stage rates are "
            f"measured in it): {'; '.join(parts)}.")
    if mixed:
        line += (f" **Mixed:** the seeds of {', '.join(mixed)} learnt in different worlds, so "
                 "their means pool two protocols.")
    return line + (f" The {stage}." if stage else "")
