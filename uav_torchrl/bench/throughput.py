"""``python -m uav_torchrl.bench throughput``: the env's world-steps per second, path by path.

World-steps per second of the batched TorchRL env against the per-world NumPy reference, the
step broken down by path (``bench env`` times the auto-reset path only). Run::

    python -m uav_torchrl.bench throughput [--batch-sizes 1 64 1024 4096]
        [--steps 100] [--device cpu] [--numpy-world-steps 300] [--compile] [--no-check]
        [--threads N] [--out FILE] [--json FILE]

For each batch size B it measures, after a warm-up:

* ``torchrl``: ``env.step_and_maybe_reset`` of ``UAVWorldEnv(batch_size=B)`` with a fixed
  action tensor and ``check_actions=False`` (no host synchronisation on the step path), the
  path a collector takes (finished worlds are re-deployed);
* ``+check``: the same with ``check_actions=True`` (one ``isfinite`` host sync per step);
* ``no-reset``: plain ``env.step`` without auto-reset (finished worlds fly on): the gap to
  ``torchrl`` is the cost of re-deploying finished worlds (``_reset`` samples all B worlds);
* ``raw``: the pure :func:`~uav_torchrl.envs.world_step.world_step` function on the state, no
  TensorDict env plumbing and no resets (an upper bound for the model's tensor code);
* ``compiled`` (``--compile`` only): ``torch.compile(world_step)`` in the same loop;
* ``numpy``: :func:`~uav_torchrl.envs.reference_numpy.reference_step` on the same B worlds
  looped in Python (round-robin, finished worlds restart), timed over ``--numpy-world-steps``
  world-steps and expressed per world-step: its cost per world does not depend on B.

Throughputs are world-steps per second (B x steps / s); ``ratio`` = torchrl / numpy. Timings on
a shared machine are noisy: the load average is printed with the table. On a loaded machine
with few cores, torch's intra-op threads can slow small ops down by one or two orders of
magnitude (a parallel region waits for a descheduled thread): use ``--threads 1`` there.

``--out FILE`` writes ``{setup, steps, numpy_world_steps, rows}`` (``.json``) or the rows
(``.csv``); ``--json FILE`` stores the same object under the key ``throughput``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from typing import Any

import numpy as np
import torch

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.envs.reference_numpy import reference_step, worlds_from_state
from uav_torchrl.envs.world_step import world_step

__all__ = ["add_arguments", "run", "bench_torchrl", "bench_raw", "bench_numpy", "measure_rows",
           "format_table"]


# ---- measurements ----------------------------------------------------------------------------
def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _action(env: UAVWorldEnv) -> torch.Tensor:
    b = env.num_worlds
    if env.config.discrete_actions:
        return torch.ones(b, dtype=torch.int64, device=env.device)
    return torch.tensor([0.3, 0.1], device=env.device).expand(b, 2).clone()


def bench_torchrl(batch_size: int, steps: int, device: str = "cpu", *, check_actions: bool = False,
                  auto_reset: bool = True, warmup: int = 10, seed: int = 0,
                  **config: Any) -> float:
    """World-steps/s of ``env.step_and_maybe_reset`` (fixed action) for B = ``batch_size``.

    ``auto_reset=False``: plain ``env.step`` (finished worlds keep flying, never re-deployed),
    which isolates the cost of the partial resets.
    """
    env = UAVWorldEnv(batch_size=batch_size, device=device, seed=seed,
                      check_actions=check_actions, **config)
    action = _action(env)
    td = env.reset()

    def one(td):
        td.set("action", action)
        if auto_reset:
            return env.step_and_maybe_reset(td)[1]
        return env.step(td)["next"]

    for _ in range(warmup):
        td = one(td)
    _sync(env.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        td = one(td)
    _sync(env.device)
    return batch_size * steps / (time.perf_counter() - t0)


def bench_raw(batch_size: int, steps: int, device: str = "cpu", *, compile: bool = False,
              warmup: int = 10, seed: int = 0, **config: Any) -> float:
    """World-steps/s of the pure ``world_step`` function (optionally ``torch.compile``-d)."""
    env = UAVWorldEnv(batch_size=batch_size, device=device, seed=seed, **config)
    state = dict(env.reset()["state"].items())
    c, dev, b = env.config, env.device, batch_size
    fn = torch.compile(world_step, dynamic=False) if compile else world_step
    a_v = torch.full((b,), 0.3, device=dev)
    a_phi = torch.full((b,), 0.1, device=dev)
    eta_xy, eta_psi = torch.zeros(b, 2, device=dev), torch.zeros(b, device=dev)
    kw = dict(dt=c.dt, substeps=c.substeps, fixed_speed=c.discrete_actions,
              sense_border=c.sense_border)
    with torch.no_grad():
        for _ in range(warmup + (3 if compile else 0)):
            state = fn(state, a_v, a_phi, eta_xy, eta_psi, env.params, **kw)[0]
        _sync(dev)
        t0 = time.perf_counter()
        for _ in range(steps):
            state = fn(state, a_v, a_phi, eta_xy, eta_psi, env.params, **kw)[0]
        _sync(dev)
    return b * steps / (time.perf_counter() - t0)


def bench_numpy(batch_size: int, world_steps: int, *, seed: int = 0, **config: Any) -> float:
    """World-steps/s of the NumPy reference on B worlds looped in Python (round-robin)."""
    env = UAVWorldEnv(batch_size=batch_size, seed=seed, **config)
    initial = worlds_from_state(env.reset()["state"])
    worlds = [dict(w) for w in initial]
    c = env.config
    action = np.array([0.3, 0.1]) if not c.discrete_actions else np.array(1)
    zero = np.zeros(2)
    for i in range(min(5, batch_size)):  # warm-up
        reference_step(worlds[i], action, zero, 0.0, c)
    t0 = time.perf_counter()
    for k in range(world_steps):
        i = k % batch_size
        new, _, _ = reference_step(worlds[i], action, zero, 0.0, c)
        worlds[i] = new if int(new["outcome"]) == 0 else initial[i]
    return world_steps / (time.perf_counter() - t0)


def measure_rows(batch_sizes=(1, 64, 1024, 4096), steps: int = 100, device: str = "cpu",
        numpy_world_steps: int = 300, compile: bool = False, check: bool = True,
        verbose: bool = True) -> list[dict[str, Any]]:
    """Measure every variant for every B; return one dict per B (world-steps/s)."""
    rows = []
    for b in batch_sizes:
        row: dict[str, Any] = {"batch_size": b}
        row["torchrl"] = bench_torchrl(b, steps, device)
        if check:
            row["torchrl_check"] = bench_torchrl(b, max(10, steps // 2), device,
                                                 check_actions=True)
        row["torchrl_noreset"] = bench_torchrl(b, max(10, steps // 2), device, auto_reset=False)
        row["raw"] = bench_raw(b, max(10, steps // 2), device)
        if compile:
            try:
                row["compiled"] = bench_raw(b, max(10, steps // 2), device, compile=True)
            except Exception as exc:  # noqa: BLE001 - report and go on
                row["compiled"] = float("nan")
                row["compile_error"] = f"{type(exc).__name__}: {exc}"[:200]
        row["numpy"] = bench_numpy(b, numpy_world_steps)
        row["ratio"] = row["torchrl"] / row["numpy"]
        rows.append(row)
        if verbose:
            print(f"  B={b:>5}: done", flush=True)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    cols = [("batch_size", "B", "{:>6d}")] + [
        (k, h, "{:>14,.0f}") for k, h in (("torchrl", "torchrl ws/s"),
                                          ("torchrl_check", "+check ws/s"),
                                          ("torchrl_noreset", "no-reset ws/s"),
                                          ("raw", "raw fn ws/s"),
                                          ("compiled", "compiled ws/s"),
                                          ("numpy", "numpy ws/s"))
        if any(k in r for r in rows)
    ] + [("ratio", "torchrl/numpy", "{:>14.1f}")]
    head = " | ".join(f"{h:>{6 if k == 'batch_size' else 14}}" for k, h, _ in cols)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = []
        for k, _, fmt in cols:
            v = r.get(k, float("nan"))
            cells.append(fmt.format(v) if not (isinstance(v, float) and math.isnan(v))
                         else f"{'n/a':>14}")
        lines.append(" | ".join(cells))
    return "\n".join(lines)


# ---- the bench subcommand -------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--steps", type=int, default=100, help="timed env steps per B (torchrl)")
    p.add_argument("--numpy-world-steps", type=int, default=300,
                   help="timed world-steps of the NumPy reference per B")
    p.add_argument("--device", default="cpu")
    p.add_argument("--compile", action="store_true", help="also time torch.compile(world_step)")
    p.add_argument("--no-check", action="store_true", help="skip the check_actions=True run")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    p.add_argument("--out", default=None, help="write results to this .json or .csv file")


def run(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    """Measure every variant for every B; return the table and ``{setup, steps, numpy_world_steps,
    rows}`` (what ``--out FILE.json`` holds)."""
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    desc = (f"device={dev}" + (f" ({torch.cuda.get_device_name(dev)})" if dev.type == "cuda"
                               else f" ({platform.processor() or platform.machine()})")
            + f", torch {torch.__version__}, threads={torch.get_num_threads()}, "
              f"cpus={os.cpu_count()}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"UAV world throughput: {desc}, load avg {load:.1f}")
    if load > (os.cpu_count() or 1) - 0.5 and torch.get_num_threads() > 1:
        print("warning: the machine is loaded; intra-op threads may stall, consider --threads 1")
    print(f"torchrl: step_and_maybe_reset x {args.steps} steps after 10 warm-up steps, "
          f"check_actions=False (+check: True); numpy: {args.numpy_world_steps} world-steps")
    t0 = time.perf_counter()
    rows = measure_rows(args.batch_sizes, args.steps, args.device, args.numpy_world_steps,
                        compile=args.compile, check=not args.no_check)
    print()
    lines = [format_table(rows),
             f"\n(world-steps per second; total {time.perf_counter() - t0:.1f} s; "
             f"load avg now {os.getloadavg()[0]:.1f})"]
    for r in rows:
        if "compile_error" in r:
            lines.append(f"compile failed for B={r['batch_size']}: {r['compile_error']}")
    figures = {"setup": desc, "steps": args.steps, "numpy_world_steps": args.numpy_world_steps,
               "rows": rows}
    if args.out:
        _write_out(args.out, figures)
        lines.append(f"wrote {args.out}")
    return "\n".join(lines), figures


def _write_out(path: str, figures: dict[str, Any]) -> None:
    """``figures`` as JSON, or its rows as CSV (by the file's extension)."""
    rows = figures["rows"]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if path.endswith(".csv"):
        keys = sorted({k for r in rows for k in r}, key=lambda k: (k != "batch_size", k))
        with open(path, "w") as f:
            f.write(",".join(keys) + "\n")
            for r in rows:
                f.write(",".join(str(r.get(k, "")) for k in keys) + "\n")
    else:
        with open(path, "w") as f:
            json.dump(figures, f, indent=2)
