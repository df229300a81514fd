"""Whether ``torch.compile`` can run on a device, asked cheaply (no compilation is tried).

The world's step (:class:`uav_torchrl.envs.UAVWorldEnv`) and the learner's update
(:class:`uav_torchrl.trainers.Update`) both ask before compiling, so a machine without a C++
compiler (CPU) or triton (CUDA) runs eagerly instead of failing. ``UAV_TORCHRL_COMPILE=0``
turns compilation off everywhere (the test suite does, to stay fast).
"""

from __future__ import annotations

import functools
import logging
import os
import shutil

import torch

__all__ = ["compiler_available"]

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=None)
def _compiler_check(device_type: str) -> str | None:
    """Why ``torch.compile`` cannot work on ``device_type`` (None if it can)."""
    if os.environ.get("UAV_TORCHRL_COMPILE", "1").strip().lower() in ("0", "false", "no", "off"):
        return "UAV_TORCHRL_COMPILE=0"
    try:
        import torch._dynamo
        if not torch._dynamo.is_dynamo_supported():
            return "torch.compile does not support this Python"
    except Exception as err:  # noqa: BLE001
        return f"torch._dynamo unavailable ({err})"
    if device_type == "cpu":
        cxx = os.environ.get("CXX")
        if not any(shutil.which(c) for c in ([cxx] if cxx else []) + ["g++", "c++", "clang++"]):
            return "no C++ compiler on PATH (inductor's CPU backend needs one)"
    elif device_type == "cuda":
        from torch.utils._triton import has_triton

        if not has_triton():
            return "triton is not installed"
    return None


def compiler_available(device: torch.device | str = "cpu", *, warn: bool = False) -> bool:
    """Whether ``torch.compile`` can run on ``device`` (cheap: no compilation is tried).

    False when ``UAV_TORCHRL_COMPILE=0``, when dynamo does not support this Python, on CPU
    without a C++ compiler, on CUDA without triton. ``warn``: log why (once per device type).
    """
    why = _compiler_check(torch.device(device).type)
    if why is not None and warn and why != "UAV_TORCHRL_COMPILE=0":
        _warn_once(why)
    return why is None


@functools.lru_cache(maxsize=None)
def _warn_once(why: str) -> None:
    log.warning("UAVWorldEnv: torch.compile is off (%s); stepping eagerly", why)
