"""``python -m uav_torchrl.bench train``: end-to-end training cost and collection cost.

Two measurements, in one process on one torch thread (``threads=1``, as training runs):

* **End to end**: for each experiment (default ``robust_ddpg``, all three tricks, with the
  attack on from the first episode, ``attack.attack_point=1``; and ``ddpg``), the real
  :func:`uav_torchrl.pipeline.train` runs a short learning protocol (paper world and
  networks, ``trainer.learning_episodes`` episodes, no exploiting stage) after an untimed
  warm-up run of the same config, and the figure is its wall-clock (collection, updates,
  bookkeeping, checkpoints; not the final figures) per 1,000 learning frames.
* **Collection only**: milliseconds per collected frame at ``B = 1`` through the pipeline's
  own collector and policy (robust_ddpg's env, exploration and policy), with the attack on
  and off, no learning.

JSON (key ``train``)::

    {"s_per_1000_frames": [{"experiment": "robust_ddpg", "s_per_1000_frames": ..,
                            "frames": .., "updates": .., "episodes": ..}, ...],
     "experiment": ["robust_ddpg", "ddpg"],
     "collect_ms_per_frame": {"attack": {"wall": .., "cpu": ..}, "no_attack": {..}}}

``cpu`` figures are this process's CPU time (``time.process_time``): on a loaded machine they
are closer to what the same run costs on a quiet one than the wall-clock figures.

Timings on a shared machine are noisy: compare figures of the same run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

__all__ = ["add_arguments", "run", "experiment_config", "measure_training", "measure_collection"]

CONF = Path(__file__).resolve().parents[2] / "conf"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--experiments", nargs="+", default=["robust_ddpg", "ddpg"])
    p.add_argument("--episodes", type=int, default=40,
                   help="learning episodes of the timed run (per experiment)")
    p.add_argument("--warmup-episodes", type=int, default=4)
    p.add_argument("--collect-frames", type=int, default=400,
                   help="timed frames of the collection-only measurement")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", default=[],
                   help="extra Hydra overrides for every run, e.g. env.world.compile_step=false")


def experiment_config(name: str, *overrides: str):
    """The composed, checked config of ``conf/experiment/<name>.yaml`` plus ``overrides``."""
    from hydra import compose, initialize_config_dir

    from uav_torchrl.pipeline import register_configs
    from uav_torchrl.pipeline.run import resolve_config

    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"+experiment={name}", *overrides])
    return resolve_config(cfg)


def _protocol(episodes: int, seed: int, out: str) -> list[str]:
    return [f"trainer.learning_episodes={episodes}", "trainer.exploiting_episodes=0",
            "trainer.progress=false", "attack.attack_point=1", "threads=1", f"seed={seed}",
            f"output_dir={out}"]


def measure_training(name: str, episodes: int, warmup_episodes: int, seed: int = 0,
                     overrides: tuple[str, ...] = ()) -> dict[str, Any]:
    """Seconds per 1,000 learning frames of ``train()`` for experiment ``name``."""
    from uav_torchrl.pipeline import train

    with tempfile.TemporaryDirectory() as tmp:
        if warmup_episodes > 0:  # compile caches, allocator, imports
            train(experiment_config(name, *_protocol(warmup_episodes, seed, f"{tmp}/warm"),
                                    *overrides))
        cpu = time.process_time()
        result = train(experiment_config(name, *_protocol(episodes, seed + 1, f"{tmp}/run"),
                                         *overrides))
        cpu = time.process_time() - cpu  # includes the final outputs (figures, export)
    s = result.summary
    frames = max(s["frames"], 1)
    return {"experiment": name, "s_per_1000_frames": 1000.0 * s["wall_clock_s"] / frames,
            "cpu_s_per_1000_frames": 1000.0 * cpu / frames,
            "frames": s["frames"], "updates": s["updates"], "episodes": s["episodes"]}


def measure_collection(frames: int, attack: bool, seed: int = 0,
                       overrides: tuple[str, ...] = ()) -> dict[str, float]:
    """Milliseconds per collected frame at ``B = 1`` (robust_ddpg's pipeline, no learning):
    ``{"wall": .., "cpu": ..}`` (process CPU time, less sensitive to a shared machine's load)."""
    from uav_torchrl.pipeline.run import _build

    cfg = experiment_config("robust_ddpg", "env.batch_size=1", "attack.attack_point=1",
                            f"tricks.adversarial_attack={str(attack).lower()}", f"seed={seed}",
                            *overrides)
    p = _build(cfg)
    try:
        batches = iter(p.collector)
        for _ in range(max(frames // 10, 20)):  # warm-up (compiled step, first calls)
            next(batches)
        n = 0
        start, cpu = time.perf_counter(), time.process_time()
        while n < frames:
            n += next(batches).numel()
        return {"wall": 1000.0 * (time.perf_counter() - start) / n,
                "cpu": 1000.0 * (time.process_time() - cpu) / n}
    finally:
        p.collector.shutdown()


def format_table(rows: list[dict[str, Any]], collect: dict[str, dict[str, float]]) -> str:
    lines = [f"{'experiment':<14}{'s / 1000 frames':>17}{'cpu s / 1000':>14}{'frames':>9}"
             f"{'updates':>9}{'episodes':>10}"]
    for r in rows:
        lines.append(f"{r['experiment']:<14}{r['s_per_1000_frames']:>17.2f}"
                     f"{r['cpu_s_per_1000_frames']:>14.2f}{r['frames']:>9}{r['updates']:>9}"
                     f"{r['episodes']:>10}")
    lines.append("")
    lines.append(f"{'collection, B = 1':<20}{'ms / frame':>12}{'cpu ms / frame':>16}")
    for k, v in collect.items():
        lines.append(f"{k.replace('_', ' '):<20}{v['wall']:>12.3f}{v['cpu']:>16.3f}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    torch.set_num_threads(1)
    overrides = tuple(args.overrides)
    collect = {key: measure_collection(args.collect_frames, attack, args.seed, overrides)
               for key, attack in (("no_attack", False), ("attack", True))}
    rows = [measure_training(name, args.episodes, args.warmup_episodes, args.seed, overrides)
            for name in args.experiments]
    figures = {"s_per_1000_frames": rows, "experiment": list(args.experiments),
               "collect_ms_per_frame": collect}
    return format_table(rows, collect), figures
