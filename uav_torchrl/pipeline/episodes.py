"""Per-episode bookkeeping: returns, outcomes, rolling rates, ``metrics.csv``."""

from __future__ import annotations

import csv
import os
from collections import deque
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from tensordict import TensorDictBase

from uav_torchrl.envs.world_step import Outcome

__all__ = ["EpisodeRecord", "EpisodeLog"]


@dataclass
class EpisodeRecord:
    """One finished episode (a row of ``metrics.csv``)."""

    episode: int
    stage: str
    outcome: str
    ret: float
    length: int
    path_length: float
    flight_time: float
    epsilon: float
    world: int


CSV_FIELDS = [f.name for f in fields(EpisodeRecord)]


class EpisodeLog:
    """Accumulates returns of ``num_worlds`` running episodes and records finished ones.

    :meth:`update` reads a collected batch ``[B, T]`` (``("next", "reward")``,
    ``("next", "done")``, ``("next", "outcome" | "path_length" | "flight_time")``) and
    returns the episodes that ended in it, in time order (world index within a step).
    Rates are over the latest ``window`` episodes (the paper's 500).
    """

    def __init__(self, num_worlds: int, window: int = 500) -> None:
        if window < 1:
            raise ValueError(f"trainer.rate_window={window!r}: expected an integer >= 1")
        self.window = int(window)
        self.returns = torch.zeros(num_worlds, dtype=torch.float64)
        self.lengths = torch.zeros(num_worlds, dtype=torch.int64)
        self.records: list[EpisodeRecord] = []
        self._recent: deque[str] = deque(maxlen=self.window)

    @property
    def episodes(self) -> int:
        return len(self.records)

    def update(self, batch: TensorDictBase, stage: str, epsilon: float) -> list[EpisodeRecord]:
        nxt = batch.get("next")
        reward = nxt.get("reward").reshape(batch.batch_size).to(torch.float64).cpu()
        done = nxt.get("done").reshape(batch.batch_size).cpu()
        outcome = nxt.get("outcome").reshape(batch.batch_size).cpu()
        path = nxt.get("path_length").reshape(batch.batch_size).cpu()
        time = nxt.get("flight_time").reshape(batch.batch_size).cpu()
        finished: list[EpisodeRecord] = []
        for t in range(done.shape[1]):
            self.returns += reward[:, t]
            self.lengths += 1
            worlds = torch.nonzero(done[:, t]).flatten().tolist()
            for w in worlds:
                rec = EpisodeRecord(
                    episode=len(self.records) + 1, stage=stage,
                    outcome=Outcome(int(outcome[w, t])).name.lower(),
                    ret=float(self.returns[w]), length=int(self.lengths[w]),
                    path_length=float(path[w, t]), flight_time=float(time[w, t]),
                    epsilon=float(epsilon), world=w,
                )
                self.records.append(rec)
                self._recent.append(rec.outcome)
                finished.append(rec)
            if worlds:
                mask = done[:, t]
                self.returns = torch.where(mask, 0.0, self.returns)
                self.lengths = torch.where(mask, 0, self.lengths)
        return finished

    def rates(self) -> dict[str, float]:
        """Hit / crash / lost rates over the latest ``window`` episodes."""
        n = max(len(self._recent), 1)
        return {k: sum(o == k for o in self._recent) / n for k in ("hit", "crash", "lost")}

    # -- persistence ------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"returns": self.returns.clone(), "lengths": self.lengths.clone(),
                "records": [asdict(r) for r in self.records], "window": self.window}

    def load_state_dict(self, state: dict) -> None:
        self.returns = state["returns"].clone()
        self.lengths = state["lengths"].clone()
        self.records = [EpisodeRecord(**r) for r in state["records"]]
        self._recent = deque((r.outcome for r in self.records[-self.window:]), maxlen=self.window)

    def write_csv(self, path: Path) -> None:
        """Write all records to ``path`` atomically (temp file + rename)."""
        tmp = path.with_suffix(path.suffix + ".tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            writer.writeheader()
            for r in self.records:
                writer.writerow(asdict(r))
        os.replace(tmp, path)

    @staticmethod
    def append_csv(path: Path, records: list[EpisodeRecord]) -> None:
        new = not path.exists()
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            if new:
                writer.writeheader()
            for r in records:
                writer.writerow(asdict(r))
