"""A run's checkpoints: what one holds, ``last.pt`` and the one before it, ``prev.pt``;
``metrics.csv`` checked against them.

:func:`checkpoint_state` gathers everything an exact resume needs (weights, optimisers, replay
buffer, generators, the collector's next input); :func:`restore_checkpoint` puts it back. The
replay rows stay in the run's segment files (:mod:`uav_torchrl.pipeline.replay_files`): a
checkpoint names them with their digests. Each
checkpoint is a safe, digest-checked file of :mod:`uav_torchrl.pipeline.safe_files`.
:func:`save_checkpoint` keeps the previous good checkpoint as ``prev.pt`` beside ``last.pt``;
:func:`load_latest_checkpoint` falls back to it (and says so) when ``last.pt`` is missing,
truncated or corrupt.
"""

from __future__ import annotations

import csv
import io
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable

import torch

from uav_torchrl.pipeline.replay_files import ReplayFiles
from uav_torchrl.pipeline.safe_files import (
    FileError,
    _first_line,
    envelope,
    fsync_dir,
    load_file,
    write_temp,
)
from uav_torchrl.transforms import NextInput

if TYPE_CHECKING:
    from uav_torchrl.pipeline.episodes import EpisodeLog
    from uav_torchrl.pipeline.factories import Pipeline

__all__ = ["NoGoodCheckpointError", "RUN_FORMAT", "checkpoint_state", "restore_checkpoint",
           "save_checkpoint", "load_latest_checkpoint", "check_metrics_csv",
           "reconcile_metrics_csv", "LAST", "PREV"]

log = logging.getLogger(__name__)

#: The format of a run directory's ``run.json`` and of its checkpoints.
RUN_FORMAT = "uav_torchrl.run/1"
LAST, PREV = "last.pt", "prev.pt"


class NoGoodCheckpointError(FileError):
    """No checkpoint of a run directory could be loaded."""


# ---- what a checkpoint holds -------------------------------------------------------------------
def checkpoint_state(p: Pipeline, episodes: EpisodeLog, stage: str, extra: dict) -> dict:
    """Everything an exact resume needs, with the run's own ``extra`` entries (wall clock...)."""
    return {
        "format": RUN_FORMAT,
        "stage": stage,
        "episodes": episodes.state_dict(),
        "loss": p.agent.loss.state_dict(),
        "optimizers": {k: o.state_dict() for k, o in p.agent.optimizers.items()},
        "exploration": None if p.agent.exploration is None else p.agent.exploration.state_dict(),
        "attack": None if p.attack is None else p.attack.state_dict(),
        "learner": p.learner.state_dict(),
        "buffer": _buffer_state(p),  # the rows stay in run_dir/replay/ (replay_files)
        "buffer_rng": p.buffer_rng.get_state(),
        "env": p.base.state_dict(),  # generators, deployment pool, disturbances
        # What the collector steps next: the observation the policy acts on, the worlds
        # ("state"), step counts, returns, the attack's episode numbers and the OU noise.
        "next_input": p.carry.next_input(),
        "collector": p.collector.state_dict(),
        "torch_rng": torch.get_rng_state(),
        **extra,
    }


def restore_checkpoint(p: Pipeline, state: dict, episodes: EpisodeLog) -> str:
    """Put ``state`` (of :func:`checkpoint_state`) back into the pipeline; return its stage."""
    p.agent.loss.load_state_dict(state["loss"])
    for k, o in p.agent.optimizers.items():
        o.load_state_dict(state["optimizers"][k])
    p.collector.load_state_dict(state["collector"], strict=False)
    # the collector's public reset puts the saved next input in place (an all-false "_reset"
    # keeps every entry); the transforms' and the env's own state are restored after it
    p.collector.reset(tensordict=NextInput.as_reset_input(state["next_input"]))
    if p.agent.exploration is not None:
        p.agent.exploration.load_state_dict(state["exploration"])
    if p.attack is not None:
        p.attack.load_state_dict(state["attack"])
    p.learner.load_state_dict(state["learner"])
    _load_buffer(p, state["buffer"])
    p.buffer_rng.set_state(state["buffer_rng"])
    p.base.load_state_dict(state["env"])
    torch.set_rng_state(state["torch_rng"])
    episodes.load_state_dict(state["episodes"])
    return state["stage"]


def _buffer_state(p: Pipeline) -> dict:
    return p.buffer.state_dict() if p.replay_files is None else p.replay_files.save(p.buffer)


def _load_buffer(p: Pipeline, state: dict) -> None:
    if not ReplayFiles.holds_files(state):  # a checkpoint holding the rows themselves
        p.buffer.load_state_dict(state)
    elif p.replay_files is None:
        raise ValueError("the checkpoint's replay rows are in segment files: give the pipeline "
                         "its run's ReplayFiles (run_dir/replay) to load them")
    else:
        p.replay_files.load(p.buffer, state)


# ---- last.pt and prev.pt --------------------------------------------------------------------------
CHECKPOINT = "checkpoint"


def save_checkpoint(directory: str | os.PathLike, payload: Any) -> Path:
    """Atomically write ``payload`` as ``directory/last.pt``; the former ``last.pt`` becomes
    ``prev.pt``. At no moment is there no good checkpoint on disk: a crash between the renames
    leaves ``prev.pt``, which :func:`load_latest_checkpoint` falls back to."""
    directory = Path(directory)
    last, prev = directory / LAST, directory / PREV
    env = envelope(payload, CHECKPOINT)
    tmp = write_temp(last, lambda f: torch.save(env, f))
    try:
        if last.exists():
            os.replace(last, prev)
        os.replace(tmp, last)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(directory)
    for stale in directory.glob(f".{LAST}.*.tmp"):  # left by runs killed while writing
        stale.unlink(missing_ok=True)
    return last


def load_latest_checkpoint(directory: str | os.PathLike, map_location=None,
                           check: Callable[[Any], None] | None = None) -> tuple[Any, Path]:
    """Load ``last.pt`` of ``directory``, or ``prev.pt`` when ``last.pt`` is missing or damaged.

    ``check(payload)`` may verify the files a checkpoint names (its replay segments): a
    :class:`FileError` it raises counts as damage of that checkpoint.

    A damaged ``last.pt`` is logged (one line naming it and why) and renamed
    ``last.pt.corrupt`` (kept for inspection, and so that the next save does not rotate it into
    ``prev.pt``). Raises :class:`NoGoodCheckpointError` naming both files when neither loads, or
    ``FileNotFoundError`` when the directory holds no checkpoint at all.
    """
    directory = Path(directory)
    last, prev = directory / LAST, directory / PREV
    if not last.exists() and not prev.exists():
        raise FileNotFoundError(f"{directory}: no checkpoint ({LAST} or {PREV})")
    problems = []
    for path in (last, prev):
        if not path.exists():
            problems.append(f"{path}: missing")
            continue
        try:
            payload = load_file(path, kind=CHECKPOINT, map_location=map_location)
            if check is not None:
                check(payload)
        except FileError as err:
            problems.append(str(err))
            continue
        if path == prev:
            kept = f" (kept as {_set_aside(last).name})" if last.exists() else ""
            log.warning("%s%s; resuming from the previous checkpoint %s", problems[0], kept, path)
        return payload, path
    raise NoGoodCheckpointError("no good checkpoint to resume from: " + "; ".join(problems))


def _set_aside(path: Path) -> Path:
    target = path.with_name(path.name + ".corrupt")
    n = 1
    while target.exists():
        n += 1
        target = path.with_name(f"{path.name}.corrupt{n}")
    os.replace(path, target)
    return target


# ---- metrics.csv -----------------------------------------------------------------------------------
def check_metrics_csv(path: str | os.PathLike, fields: list[str],
                      records: Iterable[dict]) -> str | None:
    """Compare ``metrics.csv`` with the episode ``records`` of a checkpoint.

    Returns ``None`` when the file's first rows equal ``records`` (rows past them, written
    after the checkpoint, are allowed), else a one-line description naming the file and the
    first bad line. A missing file is a problem only when ``records`` is not empty.
    """
    path = Path(path)
    records = list(records)
    if not path.exists():
        return None if not records else f"{path}: missing (the checkpoint holds {len(records)} episodes)"
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        return f"{path}: unreadable ({_first_line(str(err))})"
    if text and not text.endswith("\n"):
        lines = text.count("\n") + 1
        return f"{path}: truncated: line {lines} is not complete"
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return None if not records else f"{path}: empty (the checkpoint holds {len(records)} episodes)"
    if rows[0] != fields:
        return f"{path}: line 1 is not the header {','.join(fields)}"
    body = rows[1:]
    if len(body) < len(records):
        return f"{path}: holds {len(body)} episodes, the checkpoint {len(records)}"
    for i, (row, rec) in enumerate(zip(body, records), start=2):
        want = [_csv_cell(rec[k]) for k in fields]
        if row != want:
            return f"{path}: line {i} differs from the checkpoint's episode {rec.get('episode', i - 1)}"
    for i, row in enumerate(body[len(records):], start=len(records) + 2):
        if len(row) != len(fields):
            return f"{path}: line {i} has {len(row)} fields, expected {len(fields)}"
    return None


def _csv_cell(value: Any) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerow([value])
    return next(csv.reader(io.StringIO(buf.getvalue())))[0]


def reconcile_metrics_csv(path: str | os.PathLike, fields: list[str], records: Iterable[dict]) -> bool:
    """Before ``metrics.csv`` is rewritten from a checkpoint's ``records``: if the file is
    damaged or disagrees with them, log one line saying so and keep it as
    ``metrics.csv.corrupt``. Returns whether it was damaged."""
    problem = check_metrics_csv(path, fields, records)
    if problem is None:
        return False
    path = Path(path)
    if path.exists():
        kept = _set_aside(path)
        log.warning("%s; rewriting it from the checkpoint (the damaged file is kept as %s)",
                    problem, kept.name)
    else:
        log.warning("%s; rewriting it from the checkpoint", problem)
    return True
