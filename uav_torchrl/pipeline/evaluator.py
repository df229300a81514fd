"""Evaluation during training: the deterministic policy on fixed validation worlds.

Every ``trainer.eval_every_frames`` collected frames of the learning stage (and when it ends),
the run flies its deterministic policy (``agent.actor``) once on ``trainer.eval_worlds``
validation worlds, clean and with Section 4.1's motion disturbances (sigma 10 / 10 m/s,
5 deg/s), each condition one batched env, and appends a row to ``eval.csv``. The worlds are
deployed from their own seeds (``trainer.eval_seed + i``, :func:`deploy_from_seeds`), apart
from the evaluation report's worlds and the training stream, and the disturbed flights draw
the same noise at every evaluation (``trainer.eval_noise_seed``), so two rows differ only by
the policy. Checkpoint selection (``best.pt``) and the optional stops read these worlds only.

:class:`EvalLog` holds the rows, the best row (highest disturbed hit; ties: higher clean hit,
then the earlier row) and writes ``eval.csv``; its state goes into the
run's checkpoints, so a resumed run continues the same file.
"""

from __future__ import annotations

import csv
import dataclasses
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Callable

from tensordict import TensorDictBase

from uav_torchrl.envs import Outcome, UAVWorldConfig
from uav_torchrl.envs.deploy import deploy_from_seeds
from uav_torchrl.pipeline.flights import EXPLOITING_DISTURBANCE, fly_policy

__all__ = ["EvalRow", "EVAL_FIELDS", "ValidationWorlds", "EvalLog", "read_eval_csv",
           "first_reaching", "meets", "LEVELS"]

CLEAN = (0.0, 0.0, 0.0)
OUTCOMES = {"hit": Outcome.HIT, "crash": Outcome.CRASH, "lost": Outcome.LOST}


@dataclass
class EvalRow:
    """One evaluation (a row of ``eval.csv``): progress when it ran and the rates it measured."""

    frames: int
    updates: int
    episodes: int
    wall_s: float
    clean_hit: float
    clean_crash: float
    clean_lost: float
    disturbed_hit: float
    disturbed_crash: float
    disturbed_lost: float


EVAL_FIELDS = [f.name for f in fields(EvalRow)]

#: Time-to-quality levels: name -> (minimum clean hit, minimum disturbed hit) at one evaluation.
LEVELS = {"clean94": (0.94, 0.0), "robust88": (0.94, 0.88)}


class ValidationWorlds:
    """``num_worlds`` fixed worlds of ``world`` (seeds ``seed + i``), flown clean and disturbed.

    The deployments are drawn once here; every :meth:`fly` flies the same worlds with the same
    disturbance draws (``noise_seed``), whatever the policy.
    """

    def __init__(self, world: UAVWorldConfig, *, num_worlds: int, seed: int, noise_seed: int,
                 device="cpu") -> None:
        if not isinstance(num_worlds, int) or num_worlds < 1:
            raise ValueError(f"trainer.eval_worlds={num_worlds!r}: expected an integer >= 1")
        # the flights set their disturbance themselves; the deployment does not depend on it.
        # A randomised learning world is validated in the fixed world it widens.
        self.world = dataclasses.replace(world.without_randomisation(), sigma_xdot=0.0,
                                         sigma_ydot=0.0, sigma_psidot_deg=0.0)
        self.num_worlds, self.seed, self.noise_seed, self.device = num_worlds, seed, noise_seed, device
        self.scenarios = deploy_from_seeds(range(seed, seed + num_worlds), self.world, device=device)

    def fly(self, policy: Callable[[TensorDictBase], TensorDictBase]) -> dict[str, float]:
        """``{"clean_hit": .., "clean_crash": .., ..., "disturbed_lost": ..}`` of ``policy``."""
        out: dict[str, float] = {}
        for name, sigma in (("clean", CLEAN), ("disturbed", EXPLOITING_DISTURBANCE)):
            res = fly_policy(policy, self.world, scenarios=self.scenarios, seed=self.noise_seed,
                             disturbance=sigma, device=self.device)
            counts = {k: int((res.outcome == int(code)).sum()) for k, code in OUTCOMES.items()}
            out.update({f"{name}_{k}": c / self.num_worlds for k, c in counts.items()})
        return out


def _better(row: EvalRow, best: EvalRow | None) -> bool:
    return best is None or (row.disturbed_hit, row.clean_hit) > (best.disturbed_hit, best.clean_hit)


class EvalLog:
    """The evaluations of one run: rows in order, the best one, ``eval.csv`` and its figure."""

    def __init__(self) -> None:
        self.rows: list[EvalRow] = []
        self.best: EvalRow | None = None
        self.seconds = 0.0  #: wall-clock spent flying the validation worlds

    def add(self, row: EvalRow) -> bool:
        """Append ``row``; return whether it is the new best."""
        self.rows.append(row)
        if _better(row, self.best):
            self.best = row
            return True
        return False

    def state_dict(self) -> dict:
        return {"rows": [asdict(r) for r in self.rows],
                "best": None if self.best is None else asdict(self.best), "seconds": self.seconds}

    def load_state_dict(self, state: dict) -> None:
        self.rows = [EvalRow(**r) for r in state["rows"]]
        self.best = None if state["best"] is None else EvalRow(**state["best"])
        self.seconds = float(state.get("seconds", 0.0))

    def write_csv(self, path: Path) -> None:
        """Write every row to ``path`` atomically (temp file + rename)."""
        tmp = path.with_suffix(path.suffix + ".tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=EVAL_FIELDS)
            writer.writeheader()
            writer.writerows(asdict(r) for r in self.rows)
        os.replace(tmp, path)


def read_eval_csv(path: str | os.PathLike) -> list[EvalRow]:
    """The rows of an ``eval.csv``; a header that is not :data:`EVAL_FIELDS` is refused."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != EVAL_FIELDS:
            raise ValueError(f"{path}: not an eval.csv (columns {reader.fieldnames}, expected "
                             f"{EVAL_FIELDS})")
        ints = {f.name for f in fields(EvalRow) if f.type == "int"}  # annotations are strings here
        return [EvalRow(**{k: int(v) if k in ints else float(v) for k, v in r.items()})
                for r in reader]


def meets(row: EvalRow, level: str) -> bool:
    """Whether ``row`` meets ``level`` (a key of :data:`LEVELS`)."""
    clean, disturbed = LEVELS[level]
    return row.clean_hit >= clean and row.disturbed_hit >= disturbed


def first_reaching(rows: list[EvalRow], level: str) -> EvalRow | None:
    """The first row at which ``level`` is met, or ``None``."""
    return next((r for r in rows if meets(r, level)), None)
