"""Guards of a training run: a clean stop on SIGINT / SIGTERM, and a stop on NaN / inf.

:class:`StopSignals` turns the first SIGINT or SIGTERM into a request that the loop honours at
the end of the current step (it then writes a checkpoint and returns a resumable run); a second
signal acts as it would without the guard.

:class:`FiniteGuard` watches losses and observations as they are produced, without reading
anything back: it folds ``isfinite(x).all()`` into boolean tensors on the tensors' device, and
:meth:`FiniteGuard.check` reads them, together with the finiteness of every parameter, in one
transfer, when the bookkeeping reads the batch anyway (when episodes end, before a checkpoint).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
from typing import Callable, Iterable, Mapping

import torch

__all__ = ["StopSignals", "FiniteGuard", "NonFiniteError", "describe"]

log = logging.getLogger(__name__)


class NonFiniteError(RuntimeError):
    """A loss, a parameter or an observation became NaN or infinite; the message says where."""


class StopSignals:
    """Context manager: while active, the first SIGINT / SIGTERM only sets :attr:`received`.

    The handlers are installed only in the main thread and only for signals that are not
    ignored (a run started with SIGINT ignored keeps ignoring it). On the first signal the
    previous handlers are put back, so a second one interrupts at once (``KeyboardInterrupt``
    for SIGINT, termination for SIGTERM): checkpoints are written atomically, so the previous
    good one survives that too.
    """

    def __init__(self, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.signals = tuple(signals)
        self.received: signal.Signals | None = None
        self._previous: dict[int, object] = {}

    def install(self) -> "StopSignals":
        """Start catching the signals (what ``with`` does on entry)."""
        self.received = None
        if threading.current_thread() is threading.main_thread():
            for sig in self.signals:
                if signal.getsignal(sig) is signal.SIG_IGN:
                    continue
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def uninstall(self) -> None:
        """Put the previous handlers back (what ``with`` does on exit); keeps :attr:`received`."""
        self._restore()

    __enter__ = install

    def __exit__(self, *exc) -> None:
        self._restore()

    def _restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)
        self._previous.clear()

    def _handle(self, signum: int, frame) -> None:
        self.received = signal.Signals(signum)
        self._restore()
        log.warning("received %s: finishing the current step, then writing a checkpoint "
                    "(send it again to stop at once)", self.received.name)

    @property
    def exit_code(self) -> int:
        """The shell's status for a process ended by the received signal (128 + number)."""
        return 0 if self.received is None else 128 + int(self.received)


class FiniteGuard:
    """Detects NaN / inf in losses, observations and parameters, reading the device once per check.

    Args:
        named_tensors: the tensors to check at each :meth:`check` (parameters and floating
            buffers of the learner), as ``(name, tensor)`` pairs; read in place each time.
    """

    def __init__(self, named_tensors: Iterable[tuple[str, torch.Tensor]]) -> None:
        self._params = [(n, t) for n, t in named_tensors if t.is_floating_point()]
        self._flags: dict[str, torch.Tensor] = {}  # name -> bool scalar on the tensor's device
        self._host_bad: list[str] = []  # non-finite Python floats, known without a sync

    @classmethod
    def for_module(cls, module: torch.nn.Module) -> "FiniteGuard":
        """Watch every parameter and floating buffer of ``module`` (e.g. a TorchRL loss)."""
        named = list(module.named_parameters()) + list(module.named_buffers())
        return cls(named)

    def watch(self, name: str, value: torch.Tensor | float) -> None:
        """Fold the finiteness of ``value`` into the flag ``name`` (no host synchronisation)."""
        if isinstance(value, torch.Tensor):
            if not value.is_floating_point():
                return
            ok = torch.isfinite(value.detach()).all()
            prev = self._flags.get(name)
            self._flags[name] = ok if prev is None else prev & ok
        elif isinstance(value, float) and not math.isfinite(value):
            if name not in self._host_bad:
                self._host_bad.append(name)

    def watch_many(self, prefix: str, values: Mapping[str, object], keys: Iterable[str] | None = None) -> None:
        """:meth:`watch` each entry of ``values`` (only ``keys`` if given) as ``prefix + key``."""
        for key in (values.keys() if keys is None else keys):
            if key in values:
                self.watch(f"{prefix}{key}", values[key])

    def bad(self) -> list[str]:
        """What became non-finite since the last call: watched values in the order first
        watched, then parameters. Resets the accumulated flags. One device read."""
        names = list(self._flags) + [f"parameter {n}" for n, _ in self._params]
        tensors = [f.reshape(()) for f in self._flags.values()]
        tensors += [torch.isfinite(t.detach()).all() for _, t in self._params]
        host_bad, self._host_bad = self._host_bad, []
        self._flags = {}
        if not tensors:
            return host_bad
        device = tensors[0].device
        ok = torch.stack([t.to(device) for t in tensors]).tolist()  # the one device read
        return host_bad + [name for name, good in zip(names, ok) if not good]

    def check(self, when: str | Callable[[], str]) -> None:
        """Raise :class:`NonFiniteError` naming what became non-finite and ``when`` (a string,
        or a callable giving it, built only on failure)."""
        bad = self.bad()
        if bad:
            raise NonFiniteError(describe(bad, when() if callable(when) else when))


def describe(bad: list[str], when: str, limit: int = 4) -> str:
    """``"non-finite value (NaN or inf) in A, B and 3 more <when>"``."""
    names = ", ".join(bad[:limit]) + (f" and {len(bad) - limit} more" if len(bad) > limit else "")
    return f"non-finite value (NaN or inf) in {names} {when}"
