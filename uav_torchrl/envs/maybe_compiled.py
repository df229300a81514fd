"""The env's compile-with-eager-fallback wrapper of its pure world functions.

:class:`MaybeCompiled` runs a pure function (step, reset, step with auto-reset, deployment)
through ``torch.compile`` and falls back to the eager function, with one logged warning, the
first time compilation fails. :func:`compiled_once` keeps one compiled function per pure
function, shared by every env.
"""

from __future__ import annotations

import functools
import logging
from typing import Callable

import torch

from uav_torchrl.errors import first_line

__all__ = ["MaybeCompiled", "compiled_once"]

log = logging.getLogger(__name__)


class MaybeCompiled:
    """``fn(*args, **static)`` through ``torch.compile(fullgraph=True)``; eager if that is off
    or fails once.

    The compiled function is shared by every env (one per pure function, see
    :func:`compiled_once`): dynamo keeps one entry per (shapes, ``static`` values) and at most
    ``torch._dynamo.config.recompile_limit`` (8) entries per function; past that the env
    warns and steps eagerly.

    ``dynamic=True`` compiles one graph for every batch size (a planner's number of running
    worlds changes every step); ``owner`` names who compiles in the warning.
    """

    def __init__(self, fn: Callable, static: dict, enabled: bool, name: str, *,
                 dynamic: bool = False, owner: str = "UAVWorldEnv") -> None:
        self.eager = functools.partial(fn, **static)
        self.name, self.owner = name, owner
        self.compiled = enabled
        self._fn = (functools.partial(compiled_once(fn, dynamic), **static) if enabled
                    else self.eager)

    def __call__(self, *args):
        if not self.compiled:
            return self.eager(*args)
        try:
            return self._fn(*args)
        except Exception as err:  # noqa: BLE001 - any compiler failure: warn, go on eagerly
            log.warning("%s: torch.compile of the %s failed (%s); running eagerly",
                        self.owner, self.name, first_line(err))
            self.compiled = False
            return self.eager(*args)


@functools.lru_cache(maxsize=None)
def compiled_once(fn: Callable, dynamic: bool = False) -> Callable:
    """``torch.compile(fn)``, made once per function (and ``dynamic``) for the whole process."""
    return torch.compile(fn, fullgraph=True, dynamic=dynamic)
