"""The replay rows of a run on memory-mapped files in ``run_dir/replay/``: checkpoints reference them.

A checkpoint holding the whole replay buffer rewrites every stored row each time (1 M rows of a
long run are 100+ MB a checkpoint). Here each row reaches the disk once: a checkpoint writes the
rows added since the previous one as one new, immutable *segment* file, and holds only the
buffer's small state (cursor, length, write count, sampling generator) and the list of segment
files that cover its rows, each with its size and SHA-256.

Why segments written at checkpoints, not a memory-mapped ring written at every step: the ring
wraps, so a slot the last checkpoint saw is overwritten after it, and rows written after the
checkpoint reach the file before a SIGKILL; a resume would then read rows the checkpoint never
held. Segments are never overwritten in place, so every file a checkpoint names keeps exactly the
bytes it saw, whatever the run did afterwards:

- The buffer's sampling storage stays the preallocated :class:`~uav_torchrl.trainers.TransitionReplay`
  in memory (the update's speed and results are unchanged); the rows between two checkpoints
  live only there, the "tail" a checkpoint writes out.
- Segment ``rows-<w>.bin`` holds the rows of write indices ``w, w + 1, ...`` (row ``w`` sits in
  slot ``w % capacity``), each stored key as one contiguous block at a 64-byte aligned offset,
  raw bytes with no header: their dtypes and shapes are in the checkpoint, which is itself
  digest-checked. It is written to a temporary file, fsync-ed and renamed, before the checkpoint
  that names it.
- A checkpoint names only the segments that still hold live rows (the last ``len`` written).
  Once a checkpoint is on disk, :meth:`ReplayFiles.commit` deletes the segments neither it nor
  the previous checkpoint (``prev.pt``) names, so the directory holds about ``capacity`` rows
  plus two checkpoint intervals.
- A run killed after a segment was written but before its checkpoint resumes from the checkpoint
  before; that segment is named by no good checkpoint, and the resumed run writes the same rows
  under the same name again (replacing it).
- On resume every named segment is checked (missing, wrong size, SHA-256) before any row is
  loaded: a damaged one raises :class:`~uav_torchrl.pipeline.safe_files.CorruptFileError` naming
  the file, and :func:`~uav_torchrl.pipeline.checkpoint.load_latest_checkpoint` falls back to
  ``prev.pt`` when that one's segments are intact.

Segments are read back with :meth:`tensordict.MemoryMappedTensor.from_filename` (mapped, not
read into memory, then copied once into the buffer's slots).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import torch
from tensordict import MemoryMappedTensor, TensorDict

from uav_torchrl.pipeline.safe_files import CorruptFileError, atomic_write_bytes
from uav_torchrl.trainers import TransitionReplay

__all__ = ["ReplayFiles", "REPLAY_DIR"]

#: The folder of a run directory that holds the replay segments.
REPLAY_DIR = "replay"
#: Byte alignment of each key's block in a segment (a view of any dtype starts aligned).
ALIGN = 64
_PATTERN = "rows-*.bin"


def _segment_name(first: int) -> str:
    return f"rows-{first:012d}.bin"


def _offsets(layout: list, rows: int) -> tuple[list[int], int]:
    """Byte offset of each key's block in a segment of ``rows`` rows, and the file's size."""
    offsets, at = [], 0
    for _, dtype, shape in layout:
        at = -(-at // ALIGN) * ALIGN
        offsets.append(at)
        at += rows * torch.Size(shape).numel() * torch.empty((), dtype=dtype).element_size()
    return offsets, at


class ReplayFiles:
    """Segment files of a :class:`~uav_torchrl.trainers.TransitionReplay` in ``directory``.

    :meth:`save` (at each checkpoint) writes the rows added since the previous save and returns
    the buffer's state for the checkpoint; :meth:`commit` (after the checkpoint is on disk)
    deletes the segments no kept checkpoint names; :meth:`check` verifies the files a state
    names; :meth:`load` puts a state and its rows back into a buffer.
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        self._saved = 0  # write index up to which rows are in segments
        self._segments: list[dict] = []  # segments holding live rows, oldest first
        self._kept: set[str] = set()  # segments of the last committed checkpoint
        self._before: set[str] = set()  # and of the one before it (prev.pt)

    # ---- writing -------------------------------------------------------------------------------
    def save(self, buffer: TransitionReplay) -> dict[str, Any]:
        """Write the rows added since the last save as one segment; return the buffer's state
        without rows, plus ``"layout"`` and ``"segments"`` (the files covering its rows)."""
        state = buffer.state_dict(rows=False)
        written, live = state["written"], state["len"]
        start = max(self._saved, written - live)
        layout = self._layout(buffer)
        if written > start:
            self._segments.append(self._write(buffer.last_rows(written - start), start, layout))
        self._saved = written
        self._segments = [s for s in self._segments if s["first"] + s["rows"] > written - live]
        state["layout"] = layout
        state["segments"] = [dict(s) for s in self._segments]
        return state

    @staticmethod
    def _layout(buffer: TransitionReplay) -> list | None:
        if not len(buffer):
            return None
        row = buffer.last_rows(1)
        return [[k, row.get(k).dtype, list(row.get(k).shape[1:])] for k in buffer.keys]

    def _write(self, rows: TensorDict, first: int, layout: list) -> dict:
        n = rows.batch_size[0]
        offsets, size = _offsets(layout, n)
        digest = hashlib.sha256()

        def write(f) -> None:
            at = 0
            for (key, _, _), offset in zip(layout, offsets):
                pad = b"\0" * (offset - at)
                data = rows.get(key).detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().data
                for chunk in (pad, data):
                    f.write(chunk)
                    digest.update(chunk)
                at = offset + data.nbytes

        path = atomic_write_bytes(self.directory / _segment_name(first), write)
        return {"file": path.name, "first": first, "rows": n, "bytes": size,
                "sha256": digest.hexdigest()}

    def commit(self, state: dict[str, Any]) -> None:
        """The checkpoint holding ``state`` (of :meth:`save`) is on disk: delete the segments
        (and temporary files of killed writes) that neither it nor the previous one names."""
        names = {s["file"] for s in state["segments"]}
        if names != self._kept:  # committing the same files again keeps the previous ones too
            self._before, self._kept = self._kept, names
        keep = self._kept | self._before
        for path in [*self.directory.glob(_PATTERN), *self.directory.glob(f".{_PATTERN}.*.tmp")]:
            if path.name not in keep:
                path.unlink(missing_ok=True)

    # ---- reading -------------------------------------------------------------------------------
    def check(self, state: dict[str, Any]) -> None:
        """Raise :class:`CorruptFileError` naming the first segment of ``state`` that is missing,
        has another size or another SHA-256 than the checkpoint recorded."""
        self._open(state)

    def _open(self, state: dict[str, Any]) -> list[TensorDict]:
        """The rows of each segment of ``state``, memory-mapped, after checking every file."""
        out = []
        expected = state["written"] - state["len"]
        for seg in state["segments"]:
            path = self.directory / seg["file"]
            if seg["first"] > expected or seg["first"] + seg["rows"] <= expected:
                raise CorruptFileError(f"{path}: the checkpoint's replay segments do not follow "
                                       f"each other (rows from {expected} expected)")
            expected = seg["first"] + seg["rows"]
            if not path.is_file():
                raise CorruptFileError(f"{path}: missing (a replay segment of the checkpoint)")
            size = path.stat().st_size
            if size != seg["bytes"]:
                raise CorruptFileError(f"{path}: truncated or damaged: {size} bytes, the "
                                       f"checkpoint recorded {seg['bytes']}")
            raw = MemoryMappedTensor.from_filename(path, torch.uint8, (size,), mode="r")
            raw = raw.as_subclass(torch.Tensor)
            if hashlib.sha256(raw.numpy().data).hexdigest() != seg["sha256"]:
                raise CorruptFileError(f"{path}: corrupt: its content does not match the SHA-256 "
                                       "digest the checkpoint recorded (the file was damaged or changed)")
            offsets, _ = _offsets(state["layout"], seg["rows"])
            n = seg["rows"]
            out.append(TensorDict(
                {key: raw[o: o + n * torch.Size(shape).numel() * torch.empty((), dtype=dtype).element_size()]
                 .view(dtype).reshape(n, *shape)
                 for (key, dtype, shape), o in zip(state["layout"], offsets)}, batch_size=[n]))
        if state["len"] and expected != state["written"]:
            raise CorruptFileError(f"{self.directory}: the checkpoint's replay segments end at row "
                                   f"{expected}, the buffer holds rows up to {state['written']}")
        return out

    def load(self, buffer: TransitionReplay, state: dict[str, Any]) -> None:
        """Put ``state`` (of :meth:`save`) back into ``buffer``: its cursor, length and generator,
        and the live rows from the segment files (each checked first)."""
        rows = self._open(state)
        buffer.load_state_dict({k: v for k, v in state.items() if k not in ("layout", "segments")})
        lo = state["written"] - state["len"]
        for seg, data in zip(state["segments"], rows):
            skip = max(lo - seg["first"], 0)
            buffer.write_at(seg["first"] + skip, data[skip:])
        self._saved = state["written"]
        self._segments = [dict(s) for s in state["segments"]]
        self._kept, self._before = {s["file"] for s in state["segments"]}, set()

    @staticmethod
    def holds_files(state: dict[str, Any]) -> bool:
        """Whether a checkpoint's buffer ``state`` names segment files (else it holds the rows)."""
        return "segments" in state
