"""A preallocated transition replay: flat tensors per key, a ring buffer, device-side indices.

TorchRL's ``ReplayBuffer(LazyTensorStorage, RandomSampler)`` builds a TensorDict per sample
(index, gather, wrap) and its ``extend`` goes through the writer and the storage's
TensorDict machinery. A learner that makes one update per frame pays that overhead a
thousand times per thousand frames. :class:`TransitionReplay` keeps one tensor per key,
allocated on the first ``extend``, and hands the update a plain ``{key: tensor}`` mapping.

It speaks TorchRL's language where it matters: ``extend(tensordict)``, ``sample()`` returning
a TensorDict, ``len()``, ``state_dict()`` / ``load_state_dict()``. Indices are drawn with
``torch.randint(0, len(self), ..., generator=self.generator, device=self.device)``, the
same call as TorchRL's ``RandomSampler``, so with the same generator state both draw the
same mini-batches.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["TransitionReplay"]


def _key(key: NestedKey) -> NestedKey:
    if isinstance(key, tuple) and len(key) == 1:
        return key[0]
    return key


class TransitionReplay:
    """Ring buffer of ``capacity`` transitions, one preallocated ``[capacity, *shape]`` tensor per key.

    Args:
        capacity: maximum number of transitions kept; the oldest are overwritten first.

    Keyword Args:
        keys: entries stored (nested keys, e.g. ``("next", "reward")``); default: every leaf of
            the first batch given to :meth:`extend`.
        device: where the storage lives and indices are drawn; default: the first batch's.
        generator: the ``torch.Generator`` indices are drawn from (the run's own; it must be on
            ``device``). Default: a fresh one seeded with 0.
        batch_size: default mini-batch size of :meth:`sample`.
    """

    def __init__(
        self,
        capacity: int,
        *,
        keys: Sequence[NestedKey] | None = None,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        batch_size: int | None = None,
    ) -> None:
        if isinstance(capacity, bool) or int(capacity) != capacity or capacity < 1:
            raise ValueError(f"capacity must be an integer >= 1, got {capacity!r}")
        if batch_size is not None and (isinstance(batch_size, bool) or batch_size < 1):
            raise ValueError(f"batch_size must be >= 1 or None, got {batch_size!r}")
        self.capacity = int(capacity)
        self.keys = None if keys is None else [_key(k) for k in keys]
        self.device = None if device is None else torch.device(device)
        self.generator = generator if generator is not None else torch.Generator(
            device=self.device or "cpu").manual_seed(0)
        self.batch_size = batch_size
        self._storage: dict[NestedKey, torch.Tensor] = {}
        self._cursor = 0  # next row written
        self._len = 0
        self._written = 0  # rows stored since creation: the write index of the next row
        # (worlds, steps) while every extend was one [worlds, steps] stream batch; False once
        # one was not (see stream_layout)
        self._layout: tuple[int, int] | None | bool = None

    # ------------------------------------------------------------------ writing
    def __len__(self) -> int:
        return self._len

    @property
    def rows_written(self) -> int:
        """Rows stored since the buffer was created (the write index of the next row; row ``w``
        sits in slot ``w % capacity``); the live rows are the last ``len(self)`` of them."""
        return self._written

    @property
    def stream_layout(self) -> tuple[int, int] | None:
        """``(worlds, steps)`` while every :meth:`extend` since the buffer was created stored
        one batch of the same ``[*worlds, steps]`` shape (a collector's ``[B, T]``; a ``[T]``
        batch is one world: TorchRL's convention that the last batch dim is time). Then the
        row after write index ``w`` in the same world is known (:mod:`~uav_torchrl.trainers.nstep`).
        ``None`` when nothing was stored, or when a batch of another shape, or more rows than
        the capacity at once, was stored."""
        return self._layout or None

    def _track_layout(self, data: TensorDictBase, overflow: bool) -> None:
        steps = data.batch_size[-1]
        worlds = data.batch_size.numel() // max(steps, 1)
        if self._layout is None and not overflow:  # the first batch: None only before it
            self._layout = (worlds, steps)
        elif self._layout != (worlds, steps) or overflow:
            self._layout = False

    def _allocate(self, data: TensorDictBase) -> None:
        if self.keys is None:
            self.keys = [_key(k) for k in data.keys(include_nested=True, leaves_only=True)]
        if self.device is None:
            self.device = data.device if data.device is not None else torch.device("cpu")
        for k in self.keys:
            v = data.get(k, None)
            if v is None:
                raise KeyError(f"TransitionReplay.extend: the batch has no entry {k!r} "
                               f"(stored keys: {self.keys})")
            self._storage[k] = torch.zeros((self.capacity, *v.shape[data.batch_dims:]), dtype=v.dtype,
                                           device=self.device)

    def extend(self, data: TensorDictBase) -> torch.Tensor:
        """Append the transitions of ``data``; return their ``[N]`` row indices.

        ``data`` is a TensorDict of batch size ``[N]`` or ``[*B]`` (e.g. a collector's
        ``[B, T]`` batch): its batch dims are flattened row-major, as ``data.reshape(-1)``
        would, but only for the stored keys (a collector's batch holds many more). Rows past
        ``capacity`` overwrite the oldest; ``N > capacity`` keeps the last ``capacity``.
        """
        if data.batch_dims < 1:
            raise ValueError(f"TransitionReplay.extend expects a TensorDict with at least one "
                             f"batch dim, got batch size {tuple(data.batch_size)}")
        if not self._storage:
            self._allocate(data)
        n = data.batch_size.numel()
        first = max(n - self.capacity, 0)
        self._track_layout(data, overflow=first > 0)
        n -= first
        rows = self._put(data, self._cursor, first)
        self._cursor = (self._cursor + n) % self.capacity
        self._len = min(self._len + n, self.capacity)
        self._written += n
        return rows

    def _put(self, data: TensorDictBase, slot: int, first: int = 0) -> torch.Tensor:
        """Write the rows ``first:`` of ``data`` (batch dims flattened) from ``slot`` on, wrapping."""
        nb = data.batch_dims
        n = data.batch_size.numel() - first
        rows = torch.arange(slot, slot + n, device=self.device) % self.capacity
        for k, store in self._storage.items():
            v = data.get(k, None)
            if v is None:
                raise KeyError(f"TransitionReplay.extend: the batch has no entry {k!r}")
            v = v.reshape(-1, *v.shape[nb:])[first:]
            store.index_copy_(0, rows, v.to(device=store.device, dtype=store.dtype))
        return rows

    def write_at(self, index: int, data: TensorDictBase) -> None:
        """Put the ``[n]`` rows of ``data`` back as the rows of write indices ``index ..
        index + n - 1`` (slots ``index % capacity`` on), leaving cursor and length as they are:
        how rows saved elsewhere are restored after :meth:`load_state_dict` of a state
        without rows."""
        if not self._storage:
            self._allocate(data)
        if data.batch_size.numel() > self.capacity:
            raise ValueError(f"TransitionReplay.write_at: {data.batch_size.numel()} rows do not "
                             f"fit a capacity of {self.capacity}")
        self._put(data, int(index) % self.capacity)

    # ------------------------------------------------------------------ reading
    def sample_indices(self, batch_size: int, num_batches: int | None = None) -> torch.Tensor:
        """``[batch_size]`` (or ``[num_batches, batch_size]``) uniform row indices, drawn on the device."""
        if self._len == 0:
            raise RuntimeError("cannot sample from an empty TransitionReplay")
        shape = (batch_size,) if num_batches is None else (num_batches, batch_size)
        return torch.randint(0, self._len, shape, generator=self.generator, device=self.device)

    def gather(self, index: torch.Tensor, keys: Sequence[NestedKey] | None = None
               ) -> dict[NestedKey, torch.Tensor]:
        """``{key: storage[key][index]}``: the rows of ``index`` (of ``keys``, default all) as tensors."""
        if keys is None:
            return {k: v[index] for k, v in self._storage.items()}
        return {k: self._storage[k][index] for k in keys}

    def sample(self, batch_size: int | None = None) -> TensorDict:
        """A TorchRL-style mini-batch: a ``[batch_size]`` TensorDict of the stored keys."""
        batch_size = batch_size or self.batch_size
        if batch_size is None:
            raise ValueError("TransitionReplay.sample needs a batch_size (none set at construction)")
        data = self.gather(self.sample_indices(batch_size))
        return TensorDict(data, batch_size=[batch_size], device=self.device)

    def __getitem__(self, index) -> TensorDict:
        """Stored rows in storage order (``rb[:]`` is everything written, oldest row first when not full)."""
        view = TensorDict({k: v[: self._len] for k, v in self._storage.items()},
                          batch_size=[self._len], device=self.device)
        return view[index]

    # -------------------------------------------------------------------- state
    def last_rows(self, n: int) -> TensorDict:
        """The ``n`` rows written last (``n <= len(self)``), oldest first, as a ``[n]`` TensorDict copy."""
        if not 0 <= n <= self._len:
            raise ValueError(f"TransitionReplay.last_rows: {n} rows asked, {self._len} stored")
        start = (self._written - n) % self.capacity
        end = start + n  # at most two contiguous slices: before and after the wrap
        if end <= self.capacity:
            data = {k: v[start:end].clone() for k, v in self._storage.items()}
        else:
            data = {k: torch.cat([v[start:], v[: end - self.capacity]]) for k, v in self._storage.items()}
        return TensorDict(data, batch_size=[n], device=self.device)

    def state_dict(self, rows: bool = True) -> dict[str, Any]:
        """Filled rows (a TensorDict), cursor, length and generator state: enough to continue exactly.

        Plain values only (tensors, TensorDicts, ints, lists), so it fits a weights-only file.
        ``rows=False`` leaves the rows out (``"storage": None``), for a caller that keeps them
        elsewhere and puts them back with :meth:`write_at`.
        """
        return {
            "capacity": self.capacity,
            "keys": None if self.keys is None else list(self.keys),
            "storage": None if not (self._storage and rows) else self[:].clone(),
            "cursor": self._cursor,
            "len": self._len,
            "written": self._written,
            "stream_layout": None if not self._layout else list(self._layout),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; a TorchRL ``ReplayBuffer(LazyTensorStorage)`` state loads too."""
        if "_storage" in state and "capacity" not in state:
            self._load_torchrl_state(state)
            return
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"TransitionReplay.load_state_dict: the state holds capacity "
                             f"{state['capacity']}, this buffer has {self.capacity}")
        self.keys = None if state["keys"] is None else [_key(k) for k in state["keys"]]
        self._storage = {}
        self._cursor, self._len = 0, 0
        rows = state["storage"]
        if rows is not None:
            if self.device is None:
                self.device = rows.device if rows.device is not None else torch.device("cpu")
            self._allocate(rows)
            if rows.batch_size[0]:
                self.extend(rows)
        self._cursor = int(state["cursor"])
        self._len = int(state["len"])
        self._written = int(state.get("written", self._len + (self._cursor - self._len) % self.capacity))
        layout = state.get("stream_layout")  # absent from states written before it was tracked
        self._layout = tuple(int(v) for v in layout) if layout else (None if self._written == 0 else False)
        self.generator.set_state(state["generator"])

    def _load_torchrl_state(self, state: Mapping[str, Any]) -> None:
        """Rows, length and cursor of a TorchRL ``ReplayBuffer`` with a ``LazyTensorStorage``
        (checkpoints written before this class); its generator lives elsewhere."""
        storage = state["_storage"]
        n = int(storage.get("_len", 0))
        cursor = int(state.get("_writer", {}).get("_cursor", n))
        self._storage, self._cursor, self._len = {}, 0, 0
        if n:
            rows = storage["_storage"]
            if not isinstance(rows, TensorDictBase):
                rows = TensorDict(dict(rows), batch_size=[])
            rows = rows.unflatten_keys(".") if any(
                isinstance(k, str) and "." in k for k in rows.keys()) else rows
            rows = TensorDict({k: v for k, v in rows.items(True, True)},
                              batch_size=[next(iter(rows.values(True, True))).shape[0]])[:n]
            if n > self.capacity:
                raise ValueError(f"the saved buffer holds {n} rows, this one has capacity "
                                 f"{self.capacity}")
            if self.device is None:
                self.device = torch.device("cpu")
            if n != self.capacity and cursor % n:  # a full TorchRL ring loaded into a larger
                # one: oldest row first, so the next rows follow the newest and no unwritten
                # row is ever counted
                rows = torch.cat([rows[cursor % n:], rows[:cursor % n]])
                cursor = n
            self._allocate(rows)
            self.extend(rows)
        self._cursor = cursor % self.capacity
        self._len = n
        self._written = n + (self._cursor - n) % self.capacity
        self._layout = False if n else None  # a TorchRL buffer does not record its batches

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(capacity={self.capacity}, len={self._len}, "
                f"keys={self.keys}, device={self.device})")
