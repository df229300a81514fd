"""Files that cannot attack, cannot be half-written and say when they are damaged.

Every ``.pt`` file uav_torchrl writes (checkpoints, exported policies) is an *envelope*::

    {"uav_torchrl_file": 1, "kind": "checkpoint" | "policy", "sha256": <hex>, "payload": ...}

saved with ``torch.save`` and read back with ``torch.load(..., weights_only=True)``: the file may
hold only tensors, numbers, strings and plain containers, so loading it never runs code named by
the file. Objects that are not plain (``TensorDict``, ``torch.Generator``, NumPy arrays,
registered dataclasses / enums) are turned into small *tagged* dicts by :func:`to_plain` and
rebuilt by :func:`from_plain`; only the types listed here (or registered with
:func:`register_plain_type` by our own code) can be rebuilt, whatever a file says. ``sha256`` is a
digest of the payload's content (every tensor's bytes included), so damage that still unpickles
(a flipped bit in a tensor) is detected too.

Writes are atomic: a temporary file in the same directory, flushed and ``fsync``-ed, renamed over
the target, then the directory ``fsync``-ed. The rotation of a run's checkpoints
(``last.pt`` / ``prev.pt``) is in :mod:`uav_torchrl.pipeline.checkpoint`.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import os
import pickle
import re
import tempfile
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable

import torch
from tensordict import LazyStackedTensorDict, NonTensorData, NonTensorStack, TensorDict, TensorDictBase

__all__ = [
    "FileError", "UnsafeFileError", "CorruptFileError",
    "to_plain", "from_plain", "register_plain_type", "content_digest", "atomic_write_bytes",
    "atomic_write_text", "write_temp", "fsync_dir", "envelope", "save_file", "load_raw",
    "load_file", "unwrap",
]

#: Version of the envelope (the outer dict) of every file written by :func:`save_file`.
FILE_VERSION = 1
#: The key that marks a tagged (non-plain) object in a payload.
TAG = "__uav_torchrl_type__"


class FileError(ValueError):
    """A file of a run cannot be used; the message names the file and what is wrong."""


class UnsafeFileError(FileError):
    """The file holds pickled objects other than tensors and plain containers (it may carry code)."""


class CorruptFileError(FileError):
    """The file is truncated, damaged or not the kind of file expected."""


# -- the tagged conversion ---------------------------------------------------------------------
_PLAIN_SCALARS = (type(None), bool, int, float, complex, str, bytes, torch.Size, torch.device,
                  torch.dtype)
_SCALARS = frozenset(_PLAIN_SCALARS)
_KEYS = frozenset((str, int, float, bool, type(None)))
#: Dataclasses and enums our code lets a checkpoint rebuild, by qualified name.
_REGISTERED: dict[str, type] = {}


def register_plain_type(cls: type) -> type:
    """Let checkpoints hold instances of the dataclass or enum ``cls`` (usable as a decorator).

    Instances are stored as their fields (or value) and rebuilt by calling ``cls`` on load, so
    register only types whose constructor does nothing but store its arguments.
    """
    if not (dataclasses.is_dataclass(cls) or issubclass(cls, enum.Enum)):
        raise TypeError(f"register_plain_type({cls!r}): only dataclasses and enums can be registered")
    _REGISTERED[_qualname(cls)] = cls
    return cls


def _qualname(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def to_plain(obj: Any, where: str = "payload") -> Any:
    """Return ``obj`` as nested dicts / lists / tuples of tensors, numbers and strings.

    ``TensorDict`` (nested, lazy stacks and non-tensor entries included), ``torch.Generator``,
    NumPy arrays and scalars, and registered dataclasses / enums become tagged dicts that
    :func:`from_plain` rebuilds. Tensor subclasses become plain tensors. Anything else raises
    ``TypeError`` naming where it sits in ``obj`` (``where`` is the name of the root).
    """
    if isinstance(obj, torch.Tensor):
        if type(obj) in (torch.Tensor, torch.nn.Parameter):
            return obj
        return obj.as_subclass(torch.Tensor)
    if isinstance(obj, enum.Enum):  # before the scalars: a str-enum is a str
        return {TAG: "enum", "type": _registered_name(obj, where), "value": obj.value}
    if type(obj) in _PLAIN_SCALARS:  # exact types: np.float64 is a float subclass
        return obj
    if isinstance(obj, (TensorDictBase, NonTensorData)):  # NonTensorData is a tensorclass
        return _tensordict_to_plain(obj, where)
    if isinstance(obj, torch.Generator):
        return {TAG: "generator", "device": str(obj.device), "state": obj.get_state()}
    if type(obj).__module__ == "numpy":
        import numpy as np

        if isinstance(obj, (np.ndarray, np.generic)):
            return {TAG: "ndarray", "scalar": isinstance(obj, np.generic),
                    "data": torch.from_numpy(np.array(obj, copy=True).reshape(np.shape(obj)))}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        name = _registered_name(obj, where)
        return {TAG: "dataclass", "type": name,
                "fields": {f.name: to_plain(getattr(obj, f.name), f"{where}.{f.name}")
                           for f in dataclasses.fields(obj)}}
    if type(obj) in (dict, OrderedDict):
        if TAG in obj:
            raise TypeError(f"{where}: a dict key may not be {TAG!r} (reserved for tagged objects)")
        if (not getattr(obj, "__dict__", None) and all(type(v) in _SCALARS for v in obj.values())
                and all(type(k) in _KEYS for k in obj)):
            return type(obj)(obj)  # e.g. an episode record
        out = type(obj)()
        for k, v in obj.items():
            if type(k) not in _KEYS:
                raise TypeError(f"{where}: dict key {k!r} of type {type(k).__name__} cannot be "
                                "stored safely (use str, int, float, bool or None keys)")
            # Scalars and plain tensors as they are (no path string built for them).
            out[k] = v if type(v) in _SCALARS or type(v) is torch.Tensor else to_plain(v, f"{where}.{k}")
        if getattr(obj, "__dict__", None):  # e.g. the ``_metadata`` of a module's state dict
            out.__dict__.update(to_plain(dict(obj.__dict__), f"{where}.__dict__"))
        return out
    if type(obj) in (list, tuple):
        return type(obj)(v if type(v) in _SCALARS or type(v) is torch.Tensor else to_plain(v, f"{where}[{i}]")
                         for i, v in enumerate(obj))
    if type(obj) in (set, frozenset):
        return type(obj)(to_plain(v, f"{where}{{}}") for v in obj)
    raise TypeError(f"{where}: an object of type {_qualname(type(obj))} cannot be stored in a safe "
                    "file; give it a state_dict of tensors / numbers / strings, or register it "
                    "with uav_torchrl.pipeline.safe_files.register_plain_type")


def _registered_name(obj: Any, where: str) -> str:
    name = _qualname(type(obj))
    if _REGISTERED.get(name) is not type(obj):
        raise TypeError(f"{where}: {name} is not registered for safe files; decorate it with "
                        "uav_torchrl.pipeline.safe_files.register_plain_type or store plain values")
    return name


def _tensordict_to_plain(td: TensorDictBase | NonTensorData, where: str) -> dict:
    if isinstance(td, NonTensorData):
        return {TAG: "non_tensor", "batch_size": list(td.batch_size),
                "data": to_plain(td.data, where)}
    if isinstance(td, LazyStackedTensorDict):
        return {TAG: "non_tensor_stack" if isinstance(td, NonTensorStack) else "lazy_stack",
                "dim": td.stack_dim,
                "tds": [_tensordict_to_plain(t, f"{where}[{i}]") for i, t in enumerate(td.tensordicts)]}
    if not isinstance(td, TensorDict):
        td = td.to_tensordict()
    return {TAG: "tensordict", "batch_size": list(td.batch_size),
            "device": None if td.device is None else str(td.device),
            "items": {k: to_plain(td.get(k), f"{where}.{k}") for k in td.keys()}}


def from_plain(obj: Any, device: str | torch.device | None = None) -> Any:
    """Rebuild what :func:`to_plain` produced. ``device``: where to put rebuilt TensorDicts
    (default: the device they were saved from). Unknown tags raise :class:`CorruptFileError`."""
    if isinstance(obj, dict):
        if TAG not in obj:
            out = type(obj)((k, from_plain(v, device)) for k, v in obj.items())
            if getattr(obj, "__dict__", None):
                out.__dict__.update(from_plain(dict(obj.__dict__), device))
            return out
        return _from_tagged(obj, device)
    if type(obj) in (list, tuple):
        return type(obj)(from_plain(v, device) for v in obj)
    return obj


def _from_tagged(node: dict, device) -> Any:
    tag = node[TAG]
    if tag == "tensordict":
        td_device = device if device is not None else node["device"]
        td = TensorDict({}, batch_size=node["batch_size"], device=td_device)
        for k, v in node["items"].items():
            td.set(k, from_plain(v, device))
        return td
    if tag == "non_tensor":
        return NonTensorData(data=from_plain(node["data"], device), batch_size=node["batch_size"])
    if tag in ("lazy_stack", "non_tensor_stack"):
        tds = [from_plain(t, device) for t in node["tds"]]
        if tag == "non_tensor_stack":
            return NonTensorStack(*tds, stack_dim=node["dim"])
        return LazyStackedTensorDict(*tds, stack_dim=node["dim"])
    if tag == "generator":
        gen = torch.Generator(device=node["device"])
        gen.set_state(node["state"])
        return gen
    if tag == "ndarray":
        arr = node["data"].numpy().copy()
        return arr[()] if node["scalar"] else arr
    if tag in ("dataclass", "enum"):
        cls = _REGISTERED.get(node["type"])
        if cls is None:
            raise CorruptFileError(f"the file names the type {node['type']!r}, which is not "
                                   "registered for safe files")
        if tag == "enum":
            return cls(node["value"])
        return cls(**{k: from_plain(v, device) for k, v in node["fields"].items()})
    raise CorruptFileError(f"unknown tagged object {tag!r} in the file")


# -- content digest ------------------------------------------------------------------------------
def content_digest(obj: Any) -> str:
    """SHA-256 of a plain payload: structure, keys, scalars and every tensor's dtype, shape and
    bytes, so any change of content changes it."""
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def _feed(h, obj: Any) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach()
        h.update(f"T{t.dtype}{tuple(t.shape)};".encode())
        if t.numel():
            h.update(t.cpu().contiguous().reshape(-1).view(torch.uint8).numpy().data)
    elif isinstance(obj, dict):
        if all(type(v) in _SCALARS for v in obj.values()):  # e.g. an episode record: one repr
            h.update(f"R{type(obj).__name__}{obj!r};".encode())
        else:
            h.update(f"D{len(obj)};".encode())
            for k, v in obj.items():
                _feed(h, k)
                _feed(h, v)
        if getattr(obj, "__dict__", None):
            _feed(h, dict(obj.__dict__))
    elif isinstance(obj, (list, tuple)):
        if all(type(v) in _SCALARS for v in obj):
            h.update(f"r{obj!r};".encode())
            return
        h.update(f"{type(obj).__name__[0]}{len(obj)};".encode())
        for v in obj:
            _feed(h, v)
    elif isinstance(obj, (set, frozenset)):
        h.update(f"S{len(obj)};".encode())
        for r in sorted(repr(v) for v in obj):
            h.update(r.encode() + b";")
    else:
        h.update(f"{type(obj).__name__}:{obj!r};".encode())


# -- atomic writes -------------------------------------------------------------------------------
def fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def write_temp(path: Path, write: Callable[[Any], None]) -> Path:
    """Write through ``write(file)`` to a fresh temporary file beside ``path``; flush + fsync."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def atomic_write_bytes(path: str | os.PathLike, write: Callable[[Any], None]) -> Path:
    """Atomically replace ``path`` with what ``write(binary_file)`` writes."""
    path = Path(path)
    tmp = write_temp(path, write)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomically replace ``path`` with ``text`` (UTF-8)."""
    return atomic_write_bytes(path, lambda f: f.write(text.encode("utf-8")))


def envelope(payload: Any, kind: str) -> dict:
    plain = to_plain(payload)
    return {"uav_torchrl_file": FILE_VERSION, "kind": kind, "sha256": content_digest(plain),
            "payload": plain}


def save_file(path: str | os.PathLike, payload: Any, *, kind: str) -> Path:
    """Write ``payload`` to ``path`` as a safe, digest-checked file of ``kind`` (atomically)."""
    env = envelope(payload, kind)
    return atomic_write_bytes(path, lambda f: torch.save(env, f))


# -- loading -------------------------------------------------------------------------------------
_GLOBAL = re.compile(r"GLOBAL (\S+)")


def load_raw(path: str | os.PathLike, map_location=None) -> Any:
    """``torch.load(path, weights_only=True)`` with errors that name the file.

    Raises :class:`UnsafeFileError` when the file holds pickled objects beyond tensors and plain
    containers (nothing in it is run), :class:`CorruptFileError` when it is truncated or not a
    torch file, ``FileNotFoundError`` when it does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        msg = str(err)
        if "Weights only load failed" in msg:
            found = _GLOBAL.search(msg)
            what = f" (it names {found.group(1)})" if found else ""
            raise UnsafeFileError(
                f"{path}: refused: it holds pickled objects other than tensors and plain "
                f"containers{what}, which could run code; uav_torchrl loads only files of tensors, "
                "numbers and strings") from None
        raise CorruptFileError(f"{path}: corrupt or not a torch file ({_first_line(msg)})") from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, IndexError, TypeError) as err:
        reason = _first_line(str(err)) or type(err).__name__
        raise CorruptFileError(f"{path}: truncated or corrupt ({reason})") from None


def _first_line(text: str, limit: int = 120) -> str:
    line = text.strip().splitlines()[0] if text.strip() else ""
    return line if len(line) <= limit else line[: limit - 3] + "..."


def load_file(path: str | os.PathLike, *, kind: str, map_location=None) -> Any:
    """Load a file written by :func:`save_file` with ``kind``; verify its digest; rebuild it.

    Errors (one line, naming the file): :class:`UnsafeFileError`, :class:`CorruptFileError`
    (truncated, damaged, digest mismatch, another kind of file), ``FileNotFoundError``.
    """
    path = Path(path)
    raw = load_raw(path, map_location)
    return unwrap(raw, path, kind=kind, map_location=map_location)


def unwrap(raw: Any, path: Path, *, kind: str, map_location=None) -> Any:
    """Check and rebuild the payload of an envelope already read by :func:`load_raw`."""
    if not (isinstance(raw, dict) and "uav_torchrl_file" in raw):
        raise CorruptFileError(f"{path}: not a uav_torchrl {kind} file")
    if raw["uav_torchrl_file"] != FILE_VERSION or raw.get("kind") != kind:
        raise CorruptFileError(f"{path}: a uav_torchrl file of kind {raw.get('kind')!r} "
                               f"(version {raw['uav_torchrl_file']!r}), expected a {kind} file "
                               f"(version {FILE_VERSION})")
    if content_digest(raw.get("payload")) != raw.get("sha256"):
        raise CorruptFileError(f"{path}: corrupt: its content does not match the SHA-256 digest "
                               "written with it (the file was damaged or changed)")
    device = None if map_location is None or callable(map_location) or isinstance(map_location, dict) \
        else map_location
    try:
        return from_plain(raw["payload"], device)
    except CorruptFileError as err:
        raise CorruptFileError(f"{path}: {err}") from None
