"""Per-episode bookkeeping: returns, outcomes, rolling rates, ``metrics.csv``.

:class:`EpisodeLog` records the episodes of a run and writes ``metrics.csv``;
:func:`read_metrics_csv` is the one reader of that file (the analysis tools and the
evaluation harness read runs with it).
"""

from __future__ import annotations

import csv
import math
import os
from collections import deque
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from tensordict import TensorDictBase

from uav_torchrl.envs.world_step import Outcome

__all__ = ["EpisodeRecord", "EpisodeLog", "CSV_FIELDS", "read_metrics_csv"]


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
#: column -> the type :func:`read_metrics_csv` parses it to (the annotation of its field)
_TYPES = {f.name: {"int": int, "float": float, "str": str}[f.type] for f in fields(EpisodeRecord)}


class EpisodeLog:
    """Records the episodes that end in collected batches; rolling rates; ``metrics.csv``.

    It keeps no per-world counters: the env's ``StepCounter`` and ``RewardSum`` transforms
    carry each world's episode length and return, and :meth:`update` reads them at the
    ``done`` steps of a collected batch ``[B, T]`` (``("next", "done")``,
    ``("next", "episode_reward")``, ``("next", "step_count")``, ``("next", "outcome" |
    "path_length" | "flight_time")``). It returns the episodes that ended in the batch, in
    time order (world index within a step). One host read per batch tells whether any
    episode ended; only then are the finished rows copied to the host, in one transfer.
    Rates are over the latest ``window`` episodes (the paper's 500) the learner flew: with a
    planner teacher (``exploration.teacher_share``) the learning-stage episodes of worlds
    ``[0, teacher_worlds)`` are the teacher's; they are recorded (``metrics.csv``, their
    ``world``) and count towards the stage's episodes, but not towards the rates.
    """

    #: batch entries read at the done steps, in the column order of the host copy
    KEYS = (("next", "episode_reward"), ("next", "step_count"), ("next", "outcome"),
            ("next", "path_length"), ("next", "flight_time"))

    def __init__(self, window: int = 500, teacher_worlds: int = 0) -> None:
        if window < 1:
            raise ValueError(f"trainer.rate_window={window!r}: expected an integer >= 1")
        self.window = int(window)
        self.teacher_worlds = int(teacher_worlds)
        self.records: list[EpisodeRecord] = []
        self._recent: deque[str] = deque(maxlen=self.window)

    @property
    def episodes(self) -> int:
        return len(self.records)

    def update(self, batch: TensorDictBase, stage: str, epsilon: float) -> list[EpisodeRecord]:
        shape = batch.batch_size  # [B, T] (collector layout) or [T]
        done = batch.get(("next", "done")).reshape(shape)
        if not bool(done.any()):  # the batch's one host read when no episode ended
            return []
        if len(shape) == 1:
            done, columns = done.unsqueeze(0), [batch.get(k).reshape(1, -1) for k in self.KEYS]
        else:
            columns = [batch.get(k).reshape(shape) for k in self.KEYS]
        world = torch.arange(done.shape[0], device=done.device).unsqueeze(-1).expand(done.shape)
        table = torch.stack([c.to(torch.float64) for c in (*columns, world)], -1)  # [B, T, 6]
        rows = table.transpose(0, 1)[done.transpose(0, 1)].tolist()  # time order, then world
        finished: list[EpisodeRecord] = []
        for ret, length, outcome, path, time, w in rows:
            rec = EpisodeRecord(
                episode=len(self.records) + 1, stage=stage,
                outcome=Outcome(int(outcome)).name.lower(), ret=ret, length=int(length),
                path_length=path, flight_time=time, epsilon=float(epsilon), world=int(w),
            )
            self.records.append(rec)
            if self.learner_flew(rec):
                self._recent.append(rec.outcome)
            finished.append(rec)
        return finished

    def learner_flew(self, rec: EpisodeRecord) -> bool:
        """Whether the learner's policy flew ``rec`` (not the teacher, see the class)."""
        return rec.stage != "learning" or rec.world >= self.teacher_worlds

    def rates(self) -> dict[str, float]:
        """Hit / crash / lost rates over the latest ``window`` episodes."""
        n = max(len(self._recent), 1)
        return {k: sum(o == k for o in self._recent) / n for k in ("hit", "crash", "lost")}

    # -- persistence ------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"records": [asdict(r) for r in self.records], "window": self.window}

    def load_state_dict(self, state: dict) -> None:
        self.records = [EpisodeRecord(**r) for r in state["records"]]
        mine = [r.outcome for r in self.records if self.learner_flew(r)]
        self._recent = deque(mine[-self.window:], maxlen=self.window)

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


# ---- reading metrics.csv ------------------------------------------------------------------------
def read_metrics_csv(path: str | os.PathLike) -> list[EpisodeRecord]:
    """The episodes of a ``metrics.csv`` (as :class:`EpisodeLog` writes it), in file order, with
    typed columns (:class:`EpisodeRecord`).

    An empty ``epsilon`` (a learner without one, e.g. the SB3 reference) reads as NaN; columns
    beyond :data:`CSV_FIELDS` are ignored. Raises ``FileNotFoundError`` naming the file when it
    is missing, ``ValueError`` naming the file (and the line) when a column is missing or a
    value does not parse.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [k for k in CSV_FIELDS if k not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: not a metrics.csv, no column {', '.join(missing)} "
                             f"(expected {', '.join(CSV_FIELDS)})")
        return [EpisodeRecord(**{name: _parse(path, reader.line_num, name, kind, row[name])
                                 for name, kind in _TYPES.items()})
                for row in reader]


def _parse(path: Path, line: int, name: str, kind: type, text: str | None):
    if text is None:  # csv's value for the columns a short row lacks
        raise ValueError(f"{path}: line {line}: the row ends before column {name}")
    if name == "epsilon" and text == "":
        return math.nan
    try:
        return kind(text)
    except ValueError as err:
        raise ValueError(f"{path}: line {line}: {name}={text!r} is not "
                         f"{'an' if kind is int else 'a'} {kind.__name__}") from err
