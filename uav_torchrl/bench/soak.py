"""``python -m uav_torchrl.bench soak``: memory and finiteness over long runs.

Two parts, in one process, each sampling this process's resident memory (RSS, from
``/proc/self/statm``) along the way:

* **env**: ``--world-steps`` world-steps (default 10 M) at ``B = --batch-size`` (1024)
  through the training world exactly as training steps it: the experiment's world config
  (``check_actions=False``, ``compile_step`` as configured), wrapped in the pipeline's
  ``StepCounter``/``RewardSum``/``InitTracker``, stepped with ``step_and_maybe_reset``
  (TorchRL's auto-reset path) and uniformly random actions, so worlds crash, hit, get lost
  and restart all along. Every step counts the non-finite entries of the observation and the
  reward (read on the host only at sample points). RSS every ``--sample-every`` steps.
* **train**: one :func:`uav_torchrl.pipeline.train` run of ``--experiment`` (default
  ``robust_ddpg``, attack on from episode 1) for ``--episodes`` learning episodes, through
  its Hydra config. A sampling thread reads RSS every ``--sample-seconds`` and the episodes
  and frames done so far from the run's ``metrics.csv``. The replay buffer is preallocated
  (:class:`~uav_torchrl.trainers.replay.TransitionReplay`), so once ``frames >=
  algo.buffer_size`` memory should stay flat: growth is measured from the samples right
  after the buffer is full to the last samples of the loop (the final outputs -- figures,
  export -- are left out). Non-finite losses, parameters and observations stop the run
  (:class:`~uav_torchrl.pipeline.guard.FiniteGuard`); returns and path lengths in
  ``metrics.csv`` are checked too.

For each part: RSS of the first and last window (median over ``--window`` of the measured
span, after skipping ``--warmup`` of it: allocator and compile caches), their difference
("growth"), the peak, and throughput (world-steps/s; episodes and frames per second). A
part whose growth exceeds ``--tolerance-mib`` or that saw a non-finite value is flagged.

Writes the table, the JSON (key ``soak``) and a PNG of RSS against world-steps and episodes
(``--figure``, default: the ``--json`` path with ``.png``, else ``soak.png``).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import signal
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

__all__ = ["add_arguments", "run", "rss_bytes", "memory_summary", "soak_env", "soak_train",
           "plot_soak", "format_table"]

MIB = float(1 << 20)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--parts", nargs="+", choices=["env", "train"], default=["env", "train"])
    p.add_argument("--world-steps", type=int, default=10_000_000,
                   help="env part: world-steps in all (steps = world-steps / B)")
    p.add_argument("--batch-size", type=int, default=1024, help="env part: B")
    p.add_argument("--sample-every", type=int, default=50, help="env part: steps between RSS samples")
    p.add_argument("--episodes", type=int, default=300, help="train part: learning episodes")
    p.add_argument("--experiment", default="robust_ddpg", help="train part: conf/experiment/NAME.yaml")
    p.add_argument("--sample-seconds", type=float, default=1.0, help="train part: s between RSS samples")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="train part: stop the run cleanly (SIGTERM, as an operator would) after "
                        "this long; growth is then measured up to the last episode done")
    p.add_argument("--warmup", type=float, default=0.1,
                   help="fraction of each part's span left out before the first window")
    p.add_argument("--window", type=float, default=0.1,
                   help="fraction of the measured span in the first and in the last window")
    p.add_argument("--tolerance-mib", type=float, default=16.0,
                   help="growth (last - first window) above which a part is flagged")
    p.add_argument("--figure", default=None, metavar="PNG",
                   help="RSS figure (default: the --json path with .png, else soak.png here)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("overrides", nargs="*", default=[],
                   help="extra Hydra overrides for both parts, e.g. env.world.compile_step=false")


def rss_bytes() -> int:
    """Resident set size of this process in bytes (``/proc/self/statm``, else psutil)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        try:
            import psutil
        except ImportError:
            raise RuntimeError("bench soak: needs /proc/self/statm (Linux) or psutil to read "
                               "the resident memory") from None
        return psutil.Process().memory_info().rss


def memory_summary(x: np.ndarray, rss: np.ndarray, *, start: float, end: float, warmup: float,
                   window: float, tolerance_mib: float, resolution: float = 0.0) -> dict[str, Any]:
    """Growth of ``rss`` (bytes) over the span ``[start, end)`` of ``x`` (steps or episodes).

    The span's first ``warmup`` fraction is left out; the first window is the next ``window``
    fraction of the span, the last window its last ``window`` fraction, each at least
    ``resolution`` wide (the step of ``x``: 1 for episodes), the warm-up rounded down to
    whole ``resolution`` steps. Figures in MiB:
    ``first``/``last`` (medians of the windows), ``growth = last - first``, ``peak`` (over
    every sample); ``leak`` is ``growth > tolerance_mib``.
    """
    x, rss = np.asarray(x, dtype=float), np.asarray(rss, dtype=float)
    if not 0.0 <= warmup < 1.0 or not 0.0 < window <= (1.0 - warmup) / 2:
        raise ValueError(f"warmup={warmup}, window={window}: need 0 <= warmup < 1 and "
                         f"0 < window <= (1 - warmup) / 2")
    if not end > start:
        raise ValueError(f"memory span [{start}, {end}) is empty: nothing ran after its start")
    span = end - start
    skip = warmup * span
    lo = start + (skip // resolution * resolution if resolution > 0 else skip)
    width = max(window * span, resolution)
    first = rss[(x >= lo) & (x <= lo + width) & (x < end)]
    last = rss[(x >= end - width) & (x < end)]
    if first.size == 0 or last.size == 0:
        raise ValueError(f"too few RSS samples ({x.size}) for windows of {window:.0%} of "
                         f"[{start:g}, {end:g}): sample more often")
    f_mib, l_mib = float(np.median(first)) / MIB, float(np.median(last)) / MIB
    return {"first_mib": f_mib, "last_mib": l_mib, "growth_mib": l_mib - f_mib,
            "peak_mib": float(rss.max()) / MIB, "samples": int(x.size),
            "window_samples": [int(first.size), int(last.size)],
            "leak": bool(l_mib - f_mib > tolerance_mib), "tolerance_mib": tolerance_mib}


def _bar(total: int, desc: str, unit: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True)


def soak_env(world_steps: int, batch_size: int, world_config, *, sample_every: int = 50,
             warmup: float = 0.1, window: float = 0.1, tolerance_mib: float = 16.0,
             seed: int = 0, on_step: Callable[[int, Any], None] | None = None,
             progress: bool = True) -> dict[str, Any]:
    """Step ``batch_size`` worlds for ``world_steps`` world-steps as training does.

    ``world_config`` is a :class:`~uav_torchrl.envs.UAVWorldConfig` (the experiment's, from
    :func:`uav_torchrl.pipeline.config.world_config`). ``on_step(step, tensordict)`` is called
    after every step, before the checks (tests inject a leak or a NaN through it). Returns
    the RSS samples (``x``: world-steps, ``rss_mib``), :func:`memory_summary`'s figures over
    world-steps, ``nonfinite`` (entries
    of observations and rewards), ``world_steps_per_s`` (after the first, compiling, step)
    and ``episodes`` (worlds that ended).
    """
    from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TransformedEnv

    from uav_torchrl.envs import UAVWorldEnv

    if world_steps < batch_size or batch_size < 1 or sample_every < 1:
        raise ValueError(f"world_steps={world_steps}, batch_size={batch_size}, sample_every="
                         f"{sample_every}: need world_steps >= batch_size >= 1, sample_every >= 1")
    steps = world_steps // batch_size
    torch.manual_seed(seed)
    base = UAVWorldEnv(world_config, batch_size=batch_size, seed=seed)
    env = TransformedEnv(base, Compose(StepCounter(), RewardSum(), InitTracker()))
    xs, rss = [0], [rss_bytes()]
    bad = torch.zeros((), dtype=torch.int64)
    ended = torch.zeros((), dtype=torch.int64)
    bar = _bar(steps, f"soak env B={batch_size}", "step", progress)
    with torch.no_grad():
        td = env.reset()
        for k in range(1, steps + 1):
            td.set("action", env.action_spec.rand())
            out, td = env.step_and_maybe_reset(td)
            if on_step is not None:
                on_step(k, out)
            nxt = out["next"]
            bad += (~torch.isfinite(nxt["observation"])).sum() + (~torch.isfinite(nxt["reward"])).sum()
            ended += nxt["done"].sum()
            if k == 1:
                t1 = time.perf_counter()  # the first step compiles (compile_step)
            if k % sample_every == 0 or k == steps:
                xs.append(k * batch_size)
                rss.append(rss_bytes())
                if bar is not None:
                    bar.update(k - bar.n)
                    bar.set_postfix(rss_mib=f"{rss[-1] / MIB:.0f}", nonfinite=int(bad))
        wall = time.perf_counter() - t1
    if bar is not None:
        bar.close()
    figures = memory_summary(np.array(xs), np.array(rss), start=0, end=steps * batch_size + 1,
                             warmup=warmup, window=window, tolerance_mib=tolerance_mib)
    figures.update(
        world_steps=steps * batch_size, batch_size=batch_size, steps=steps,
        world_steps_per_s=(steps - 1) * batch_size / max(wall, 1e-9), wall_s=wall,
        nonfinite=int(bad), episodes=int(ended), compiled=bool(base.compiled),
        x=xs, rss_mib=[r / MIB for r in rss])
    figures["ok"] = not figures["leak"] and figures["nonfinite"] == 0
    return figures


def _read_metrics(path: Path) -> tuple[int, int, list[dict[str, str]]]:
    """Episodes and frames done so far, and the rows, from a (growing) ``metrics.csv``."""
    try:
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("length") not in (None, "")]
    except FileNotFoundError:
        return 0, 0, []
    frames = 0
    for r in rows:
        try:
            frames += int(r["length"])
        except ValueError:  # a row being written
            break
    return len(rows), frames, rows


class _Sampler(threading.Thread):
    """Samples ``(time, episodes, frames, rss)`` every ``every`` s until stopped."""

    def __init__(self, metrics: Path, every: float) -> None:
        super().__init__(daemon=True)
        self.metrics, self.every = metrics, every
        self.samples: list[tuple[float, int, int, int]] = []
        self._stop_event = threading.Event()

    def sample(self) -> None:
        episodes, frames, _ = _read_metrics(self.metrics)
        self.samples.append((time.perf_counter(), episodes, frames, rss_bytes()))

    def run(self) -> None:
        while not self._stop_event.wait(self.every):
            self.sample()

    def stop(self) -> None:
        self._stop_event.set()
        self.join()


def soak_train(cfg, *, sample_seconds: float = 1.0, warmup: float = 0.1, window: float = 0.1,
               tolerance_mib: float = 16.0, max_seconds: float | None = None) -> dict[str, Any]:
    """One :func:`uav_torchrl.pipeline.train` run of the composed ``cfg``, memory sampled.

    Growth is measured over episodes, from the episode at which the replay buffer became
    full (``frames >= cfg.algo.buffer_size``) to the last learning episode; if the buffer
    never fills, from the first episode (and ``buffer_full_episode`` is None). Returns the
    samples (``x``: episodes, ``frames_at_sample``, ``t_s``, ``rss_mib``), the episode
    ``lengths``, :func:`memory_summary`'s figures,
    ``nonfinite`` (non-finite returns, path lengths, flight times in ``metrics.csv``) and
    the run's episodes, frames, updates and wall-clock.

    ``max_seconds`` caps the run: then this process sends itself SIGTERM, which the pipeline
    answers by checkpointing and stopping cleanly (``interrupted``); growth is then measured
    up to the episodes done.
    """
    from uav_torchrl.pipeline import train

    metrics = Path(cfg.output_dir) / "metrics.csv"
    sampler = _Sampler(metrics, sample_seconds)
    sampler.sample()
    sampler.start()
    total = cfg.trainer.learning_episodes + cfg.trainer.exploiting_episodes

    def stop_run() -> None:
        if _read_metrics(metrics)[0] < total:  # not during the final outputs
            os.kill(os.getpid(), signal.SIGTERM)

    timer = None if max_seconds is None else threading.Timer(max_seconds, stop_run)
    if timer is not None:
        timer.daemon = True
        timer.start()
    try:
        result = train(cfg)
    finally:
        if timer is not None:
            timer.cancel()
        sampler.stop()
    t, ep, fr, rss = (np.array(c, dtype=float) for c in zip(*sampler.samples))
    s = result.summary
    end = min(total, s["episodes"])
    _, _, rows = _read_metrics(metrics)
    lengths = [int(r["length"]) for r in rows]
    frames = np.cumsum(lengths)
    full = np.flatnonzero(frames >= cfg.algo.buffer_size)
    full_episode = int(full[0]) + 1 if full.size else None
    figures = memory_summary(ep, rss, start=full_episode or 0, end=end, warmup=warmup,
                             window=window, tolerance_mib=tolerance_mib, resolution=1)
    nonfinite = sum(not math.isfinite(float(r[k])) for r in rows
                    for k in ("ret", "path_length", "flight_time"))
    figures.update(
        experiment=cfg.experiment_name, interrupted=result.interrupted,
        episodes=s["episodes"], frames=s["frames"],
        updates=s["updates"], wall_s=s["wall_clock_s"], buffer_size=int(cfg.algo.buffer_size),
        buffer_full_episode=full_episode, completed=bool(s["completed"]),
        episodes_per_s=s["episodes"] / max(s["wall_clock_s"], 1e-9),
        frames_per_s=s["frames"] / max(s["wall_clock_s"], 1e-9), nonfinite=int(nonfinite),
        lengths=lengths, x=ep.astype(int).tolist(), frames_at_sample=fr.astype(int).tolist(),
        t_s=(t - t[0]).tolist(), rss_mib=(rss / MIB).tolist())
    figures["ok"] = not figures["leak"] and nonfinite == 0
    return figures


def plot_soak(figures: dict[str, Any], path: str | Path) -> None:
    """RSS (MiB) against world-steps (env part) and episodes (train part), one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [k for k in ("env", "train") if k in figures]
    fig, axes = plt.subplots(1, len(parts), figsize=(6.5 * len(parts), 4.2), squeeze=False)
    for ax, part in zip(axes[0], parts):
        f = figures[part]
        x = np.asarray(f["x"], dtype=float)
        if part == "env":
            ax.plot(x / 1e6, f["rss_mib"], lw=1.2)
            ax.set_xlabel("world-steps (millions)")
            ax.set_title(f"env: B={f['batch_size']}, {f['world_steps'] / 1e6:.1f} M world-steps, "
                         f"{f['world_steps_per_s'] / 1e3:.0f} k ws/s", fontsize=10)
        else:
            ax.plot(x, f["rss_mib"], lw=1.2)
            if f["buffer_full_episode"] is not None:
                ax.axvline(f["buffer_full_episode"], color="k", ls="--", lw=0.8,
                           label=f"replay buffer full ({f['buffer_size']:,} transitions)")
            ax.axvline(min(f["episodes"], f["x"][-1]), color="0.5", lw=0.8, ls="-.",
                       label="end of the loop (then figures, export)")
            ax.legend(loc="lower right", fontsize=8)
            ax.set_xlabel("episodes done")
            ax.set_title(f"train: {f['experiment']}, {f['episodes']} episodes, "
                         f"{f['frames']:,} frames", fontsize=10)
        ax.axhline(f["first_mib"], color="tab:green", lw=0.8, ls=":", label="first window")
        ax.axhline(f["last_mib"], color="tab:red", lw=0.8, ls=":", label="last window")
        ax.set_ylabel("RSS (MiB)")
        ax.grid(alpha=0.3)
        ax.text(0.02, 0.97, f"growth {f['growth_mib']:+.1f} MiB, peak {f['peak_mib']:.0f} MiB, "
                f"non-finite {f['nonfinite']}", transform=ax.transAxes, va="top", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_table(figures: dict[str, Any]) -> str:
    lines = [f"{'part':<6}{'first MiB':>11}{'last MiB':>10}{'growth MiB':>12}{'peak MiB':>10}"
             f"{'non-finite':>12}  throughput"]
    for part in ("env", "train"):
        if part not in figures:
            continue
        f = figures[part]
        if part == "env":
            rate = (f"{f['world_steps_per_s']:,.0f} world-steps/s ({f['world_steps']:,} at "
                    f"B={f['batch_size']}, {f['episodes']:,} episodes ended)")
        else:
            rate = (f"{f['episodes_per_s'] * 60:.1f} episodes/min, {f['frames_per_s']:.0f} "
                    f"frames/s ({f['episodes']} episodes, {f['frames']:,} frames, {f['updates']:,} "
                    f"updates; buffer full at episode {f['buffer_full_episode']})")
        flag = "" if f["ok"] else "  <- FLAGGED"
        lines.append(f"{part:<6}{f['first_mib']:>11.1f}{f['last_mib']:>10.1f}"
                     f"{f['growth_mib']:>+12.1f}{f['peak_mib']:>10.1f}{f['nonfinite']:>12}  {rate}{flag}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    from uav_torchrl.bench.train import experiment_config
    from uav_torchrl.pipeline.config import world_config

    torch.set_num_threads(1)  # as training runs (threads=1)
    overrides = tuple(args.overrides)
    figures: dict[str, Any] = {"experiment": args.experiment, "overrides": list(overrides)}
    if "env" in args.parts:
        cfg = experiment_config(args.experiment, f"seed={args.seed}", *overrides)
        figures["env"] = soak_env(args.world_steps, args.batch_size, world_config(cfg),
                                  sample_every=args.sample_every, warmup=args.warmup,
                                  window=args.window, tolerance_mib=args.tolerance_mib,
                                  seed=args.seed, progress=not args.no_progress)
    if "train" in args.parts:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = experiment_config(
                args.experiment, f"trainer.learning_episodes={args.episodes}",
                "trainer.exploiting_episodes=0", f"trainer.progress={str(not args.no_progress).lower()}",
                "attack.attack_point=1", "threads=1", f"seed={args.seed}", f"output_dir={tmp}/run",
                *overrides)
            figures["train"] = soak_train(cfg, sample_seconds=args.sample_seconds,
                                          warmup=args.warmup, window=args.window,
                                          tolerance_mib=args.tolerance_mib,
                                          max_seconds=None if args.max_minutes is None
                                          else 60.0 * args.max_minutes)
    png = args.figure or (str(Path(args.json).with_suffix(".png")) if args.json else "soak.png")
    plot_soak(figures, png)
    figures["figure"] = png
    return format_table(figures) + f"\nwrote {png}", figures
