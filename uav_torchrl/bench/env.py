"""``python -m uav_torchrl.bench env``: world-steps per second of ``UAVWorldEnv``.

For every thread count, batch size ``B`` and step path (eager, compiled) it builds
``UAVWorldEnv(batch_size=B, check_actions=False)`` and times ``env.step_and_maybe_reset``
(TorchRL's auto-reset path, the one collectors take) with a fixed action, after a warm-up.
"compiled" is ``compile_step=True``; its first call compiles the step and the reset
(``torch.compile``), and that time is the "compile s" column (Inductor's on-disk cache can
make it short on a second run; ``TORCHINDUCTOR_FORCE_DISABLE_CACHES=1`` measures a cold one).
Beside it, in the same run, the per-world NumPy reference of the same model
(:mod:`uav_torchrl.envs.reference_numpy`, one world at a time in a Python loop; its cost per
world-step does not depend on ``B``) and the ratio.

Figures are world-steps per second (``B x steps / wall-clock s``) and per CPU-second of
this process (all its threads: less sensitive to other processes on a shared machine). The
machine's load is printed before and after: compare ratios measured in the same run.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np
import torch
import torch._dynamo

from uav_torchrl.compiler import compiler_available
from uav_torchrl.envs import UAVWorldEnv

__all__ = ["add_arguments", "run", "measure_env", "measure_numpy_reference", "format_table"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096, 16384])
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--modes", nargs="+", choices=["eager", "compiled"], default=["eager", "compiled"])
    p.add_argument("--world-steps", type=int, default=1 << 16,
                   help="timed world-steps per row (steps = world-steps / B, 5 to 400)")
    p.add_argument("--numpy-world-steps", type=int, default=400,
                   help="timed world-steps of the NumPy reference per thread count")
    p.add_argument("--device", default="cpu")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure_env(batch_size: int, *, compiled: bool, steps: int, warmup: int = 3,
                device: str = "cpu", seed: int = 0) -> dict[str, Any]:
    """World-steps/s of ``step_and_maybe_reset`` for ``B = batch_size``; compile time (s)."""
    env = UAVWorldEnv(batch_size=batch_size, device=device, seed=seed, check_actions=False,
                      compile_step=compiled)
    action = torch.tensor([0.3, 0.1], device=env.device).expand(batch_size, 2).clone()
    with torch.no_grad():
        td = env.reset()
        t0 = time.perf_counter()
        _, td = env.step_and_maybe_reset(td.set("action", action))
        _sync(env.device)
        first = time.perf_counter() - t0
        for _ in range(warmup):
            _, td = env.step_and_maybe_reset(td.set("action", action))
        _sync(env.device)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            _, td = env.step_and_maybe_reset(td.set("action", action))
        _sync(env.device)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"world_steps_per_s": batch_size * steps / wall,
            "world_steps_per_cpu_s": batch_size * steps / cpu,
            "compile_s": first if env.compiled else 0.0, "compiled_ok": env.compiled,
            "steps": steps}


def measure_numpy_reference(world_steps: int, *, seed: int = 0, num_worlds: int = 64) -> float:
    """World-steps/s of the NumPy reference model, one world at a time (round-robin)."""
    from uav_torchrl.envs.reference_numpy import reference_step, worlds_from_state

    env = UAVWorldEnv(batch_size=num_worlds, seed=seed, compile_step=False)
    initial = worlds_from_state(env.reset()["state"])
    worlds = [dict(w) for w in initial]
    action, zero = np.array([0.3, 0.1]), np.zeros(2)
    for i in range(min(5, num_worlds)):  # warm-up
        reference_step(worlds[i], action, zero, 0.0, env.config)
    t0 = time.perf_counter()
    for k in range(world_steps):
        i = k % num_worlds
        new, _, _ = reference_step(worlds[i], action, zero, 0.0, env.config)
        worlds[i] = new if int(new["outcome"]) == 0 else dict(initial[i])
    return world_steps / (time.perf_counter() - t0)


def format_table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'threads':>7} | {'B':>6} | {'path':>8} | {'world-steps/s':>14} | "
            f"{'per CPU-s':>11} | {'compile s':>9} | {'numpy ref ws/s':>14} | {'ratio':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        path = "compiled" if r["compiled"] else "eager"
        if r["compiled"] and not r.get("compiled_ok", True):
            path = "eager!"  # compilation unavailable or failed: fell back
        compile_s = f"{r['compile_s']:.1f}" if r["compiled"] else "-"
        lines.append(
            f"{r['threads']:>7} | {r['B']:>6} | {path:>8} | {r['world_steps_per_s']:>14,.0f} | "
            f"{r.get('world_steps_per_cpu_s', float('nan')):>11,.0f} | {compile_s:>9} | "
            f"{r['numpy_ref_world_steps_per_s']:>14,.0f} | "
            f"{r['world_steps_per_s'] / r['numpy_ref_world_steps_per_s']:>6.0f}x")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> tuple[str, list[dict[str, Any]]]:
    """Measure every (threads, B, path); return the table and the JSON rows."""
    modes = [m == "compiled" for m in args.modes]
    if True in modes and not compiler_available(args.device, warn=True):
        print("note: torch.compile is unavailable here; 'compiled' rows run eagerly (eager!)")
    rows = []
    before = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    for threads in args.threads:
        torch.set_num_threads(threads)
        torch._dynamo.reset()  # compiled kernels bake in the thread count: compile afresh
        ref = measure_numpy_reference(args.numpy_world_steps)
        for b in args.batch_sizes:
            steps = int(min(400, max(5, args.world_steps // b)))
            for compiled in modes:
                r = measure_env(b, compiled=compiled, steps=steps, device=args.device)
                rows.append({"B": b, "threads": threads, "compiled": compiled,
                             "world_steps_per_s": r["world_steps_per_s"],
                             "numpy_ref_world_steps_per_s": ref, "compile_s": r["compile_s"],
                             "world_steps_per_cpu_s": r["world_steps_per_cpu_s"],
                             "compiled_ok": r["compiled_ok"], "steps": r["steps"]})
                print(f"  threads={threads} B={b} {'compiled' if compiled else 'eager'}: "
                      f"{r['world_steps_per_s']:,.0f} world-steps/s", flush=True)
    after = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    table = (format_table(rows) + f"\n(step_and_maybe_reset with auto-reset, check_actions="
             f"False; load avg {before:.2f} before, {after:.2f} after; {os.cpu_count()} cpus)")
    return table, rows
