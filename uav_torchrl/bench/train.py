"""``python -m uav_torchrl.bench train``: end-to-end training cost, collection cost, and the
time a learner needs to reach a quality on the validation worlds.

Measurements, in one process on one torch thread (``threads=1``, as training runs):

* **End to end**: for each experiment (default ``robust_ddpg``, all three tricks, with the
  attack on from the first episode, ``attack.attack_point=1``; and ``ddpg``) and each preset
  (``default``: the paper's B = 1 schedule, ``--episodes`` episodes; ``fast``:
  ``+settings=fast``, ``--fast-episodes`` episodes), the real
  :func:`uav_torchrl.pipeline.train` runs a short learning protocol (paper world and
  networks, no exploiting stage) after an untimed warm-up run of the same config, and the
  figure is its wall-clock (building, collection, updates, evaluations, bookkeeping,
  checkpoints; not the final figures) per 1,000 learning frames.
* **Collection only**: milliseconds per collected frame at ``B = 1`` through the pipeline's
  own collector and policy (robust_ddpg's env, exploration and policy), with the attack on
  and off, no learning.

* **Time to quality** (``--time-to-quality``): ``--ttq-experiment`` (default ``td3``) under
  the fast preset for each of ``--ttq-seeds``, the same experiment at the B = 1 default (first
  seed), and stable-baselines3's SAC with its defaults through the gymnasium id (first seed,
  at most ``--sb3-steps`` steps), one after the other. Each flies its deterministic policy on
  the same ``--ttq-worlds`` validation worlds every ``--ttq-eval-every`` frames and stops
  once both levels are met (or at its cap); the figure is the wall-clock from the start of
  the run (building included) to the first evaluation meeting the level:
  ``clean94`` (clean hit >= 94 %) and ``robust88`` (disturbed hit >= 88 % and clean >= 94 %
  at the same evaluation).

JSON (key ``train``)::

    {"s_per_1000_frames": [{"experiment": "robust_ddpg", "preset": "default",
                            "s_per_1000_frames": .., "frames": .., "updates": ..,
                            "episodes": ..}, ...],
     "experiment": ["robust_ddpg", "ddpg"],
     "collect_ms_per_frame": {"attack": {"wall": .., "cpu": ..}, "no_attack": {..}},
     "time_to_quality": [{"agent": "td3", "preset": "fast", "seed": 0, "level": "clean94",
                          "reached": true, "seconds": .., "frames": ..}, ...],
     "time_to_quality_curves": [{"agent": .., "preset": .., "seed": .., "cap": ..,
                                 "rows": [eval.csv rows]}, ...]}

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

from uav_torchrl.config_dir import CONFIG_DIR

__all__ = ["add_arguments", "run", "experiment_config", "measure_training", "measure_collection"]



PRESETS = {"default": (), "fast": ("+settings=fast",)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--experiments", nargs="+", default=["robust_ddpg", "ddpg"])
    p.add_argument("--presets", nargs="+", default=["default", "fast"], choices=sorted(PRESETS))
    p.add_argument("--episodes", type=int, default=40,
                   help="learning episodes of the timed run at the default preset")
    p.add_argument("--fast-episodes", type=int, default=1000,
                   help="learning episodes of the timed run at the fast preset")
    p.add_argument("--time-to-quality", action="store_true",
                   help="also measure the time to the clean94 and robust88 levels")
    p.add_argument("--ttq-experiment", default="td3")
    p.add_argument("--ttq-seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--ttq-eval-every", type=int, default=10_000, help="frames between evaluations")
    p.add_argument("--ttq-worlds", type=int, default=200, help="validation worlds")
    p.add_argument("--ttq-fast-cap-s", type=float, default=300.0,
                   help="wall-clock cap of a fast run that has not met both levels")
    p.add_argument("--ttq-default-cap-s", type=float, default=900.0,
                   help="wall-clock cap of the B = 1 run")
    p.add_argument("--sb3-steps", type=int, default=100_000,
                   help="step cap of stable-baselines3's SAC (0: leave it out)")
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
    from uav_torchrl.pipeline.config import resolve_config

    register_configs()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"+experiment={name}", *overrides])
    return resolve_config(cfg)


def _protocol(episodes: int, seed: int, out: str) -> list[str]:
    return [f"trainer.learning_episodes={episodes}", "trainer.exploiting_episodes=0",
            "trainer.progress=false", "attack.attack_point=1", "threads=1", f"seed={seed}",
            f"output_dir={out}"]


def measure_training(name: str, episodes: int, warmup_episodes: int, seed: int = 0,
                     overrides: tuple[str, ...] = (), preset: str = "default") -> dict[str, Any]:
    """Seconds per 1,000 learning frames of ``train()`` for experiment ``name`` under ``preset``
    (a key of :data:`PRESETS`)."""
    from uav_torchrl.pipeline import train

    overrides = (*PRESETS[preset], *overrides)
    with tempfile.TemporaryDirectory() as tmp:
        if warmup_episodes > 0:  # compile caches, allocator, imports
            train(experiment_config(name, *overrides,
                                    *_protocol(warmup_episodes, seed, f"{tmp}/warm")))
        cpu = time.process_time()
        result = train(experiment_config(name, *overrides,
                                         *_protocol(episodes, seed + 1, f"{tmp}/run")))
        cpu = time.process_time() - cpu  # includes the final outputs (figures, export)
    s = result.summary
    frames = max(s["frames"], 1)
    return {"experiment": name, "preset": preset,
            "s_per_1000_frames": 1000.0 * s["wall_clock_s"] / frames,
            "cpu_s_per_1000_frames": 1000.0 * cpu / frames,
            "frames": s["frames"], "updates": s["updates"], "episodes": s["episodes"]}


def measure_collection(frames: int, attack: bool, seed: int = 0,
                       overrides: tuple[str, ...] = ()) -> dict[str, float]:
    """Milliseconds per collected frame at ``B = 1`` (robust_ddpg's pipeline, no learning):
    ``{"wall": .., "cpu": ..}`` (process CPU time, less sensitive to a shared machine's load)."""
    from uav_torchrl.pipeline.factories import make_pipeline

    cfg = experiment_config("robust_ddpg", "env.batch_size=1", "attack.attack_point=1",
                            f"tricks.adversarial_attack={str(attack).lower()}", f"seed={seed}",
                            *overrides)
    p = make_pipeline(cfg)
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


# -- time to quality --------------------------------------------------------------------------
def _reached(rows: list, agent: str, preset: str, seed: int) -> list[dict[str, Any]]:
    from uav_torchrl.pipeline.evaluator import LEVELS, first_reaching

    out = []
    for level in LEVELS:
        # not reached: the time and frames of the last evaluation, how long it ran without it
        hit = first_reaching(rows, level)
        row = hit or (rows[-1] if rows else None)
        out.append({"agent": agent, "preset": preset, "seed": seed, "level": level,
                    "reached": hit is not None,
                    "seconds": None if row is None else row.wall_s,
                    "frames": None if row is None else row.frames})
    return out


def _both_levels(row) -> bool:
    from uav_torchrl.pipeline.evaluator import LEVELS, meets

    return all(meets(row, level) for level in LEVELS)


def measure_time_to_quality(args: argparse.Namespace, overrides: tuple[str, ...] = ()
                            ) -> tuple[list[dict], list[dict]]:
    """The levels' rows (``time_to_quality``) and the evaluation curves behind them."""
    from dataclasses import asdict

    from uav_torchrl.pipeline import train
    from uav_torchrl.pipeline.config import world_config
    from uav_torchrl.pipeline.evaluator import ValidationWorlds

    levels, curves = [], []
    runs = [("fast", s, args.ttq_fast_cap_s) for s in args.ttq_seeds]
    runs.append(("default", args.ttq_seeds[0], args.ttq_default_cap_s))
    evaluation = [f"trainer.eval_every_frames={args.ttq_eval_every}",
                  f"trainer.eval_worlds={args.ttq_worlds}", "trainer.learning_episodes=100000",
                  "trainer.exploiting_episodes=0", "trainer.progress=false", "threads=1"]
    for preset, seed, cap in runs:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = experiment_config(args.ttq_experiment, *PRESETS[preset], *overrides, *evaluation,
                                    f"trainer.max_wall_s={cap}", f"seed={seed}",
                                    f"output_dir={tmp}/run")
            rows = []
            train(cfg, on_eval=lambda row: rows.append(row) or _both_levels(row))
        levels += _reached(rows, args.ttq_experiment, preset, seed)
        curves.append({"agent": args.ttq_experiment, "preset": preset, "seed": seed, "cap": cap,
                       "rows": [asdict(r) for r in rows]})
        print(f"time to quality: {args.ttq_experiment} {preset} seed {seed}: "
              + ", ".join(f"{r['level']} {'at' if r['reached'] else 'not by'} {r['seconds']:.0f} s"
                          for r in levels[-2:]), flush=True)
    if args.sb3_steps:
        from uav_torchrl.analysis.sb3_reference import sb3_time_to_quality

        world = experiment_config(args.ttq_experiment, *overrides)
        validation = ValidationWorlds(world_config(world), num_worlds=args.ttq_worlds,
                                      seed=world.trainer.eval_seed,
                                      noise_seed=world.trainer.eval_noise_seed)
        seed = args.ttq_seeds[0]
        rows = sb3_time_to_quality(
            validation, steps=args.sb3_steps, eval_every=args.ttq_eval_every, seed=seed,
            world={"observation_encoding": world.env.world.observation_encoding},
            stop=_both_levels)
        levels += _reached(rows, "sb3_sac", "sb3_defaults", seed)
        curves.append({"agent": "sb3_sac", "preset": "sb3_defaults", "seed": seed,
                       "cap": args.sb3_steps, "rows": [asdict(r) for r in rows]})
    return levels, curves


def plot_time_to_quality(curves: list[dict], path) -> None:
    """Validation hit (clean, disturbed) against wall seconds, one line per run."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for ax, key, level in ((axes[0], "clean_hit", 94), (axes[1], "disturbed_hit", 88)):
        for c in curves:
            t = [r["wall_s"] for r in c["rows"]]
            ax.plot(t, [100 * r[key] for r in c["rows"]], marker="o", ms=2.5,
                    label=f"{c['agent']} {c['preset']} s{c['seed']}")
        ax.axhline(level, color="k", linestyle=":", linewidth=1)
        ax.set_xscale("log")
        ax.set_xlabel("wall-clock seconds since the run started (log)")
        ax.set_title(key.replace("_hit", "") + " validation worlds")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("hit rate (%)")
    axes[1].legend(fontsize=7, loc="lower right")
    fig.savefig(path, dpi=110)


def format_ttq(levels: list[dict]) -> str:
    lines = [f"{'agent':<10}{'preset':<14}{'seed':>5}{'level':>10}{'reached':>9}{'s':>9}"
             f"{'frames':>9}"]
    for r in levels:
        lines.append(f"{r['agent']:<10}{r['preset']:<14}{r['seed']:>5}{r['level']:>10}"
                     f"{str(r['reached']):>9}{r['seconds'] or float('nan'):>9.1f}"
                     f"{r['frames'] or 0:>9}")
    return "\n".join(lines)


def format_table(rows: list[dict[str, Any]], collect: dict[str, dict[str, float]]) -> str:
    lines = [f"{'experiment':<14}{'preset':<9}{'s / 1000 frames':>17}{'cpu s / 1000':>14}"
             f"{'frames':>9}{'updates':>9}{'episodes':>10}"]
    for r in rows:
        lines.append(f"{r['experiment']:<14}{r['preset']:<9}{r['s_per_1000_frames']:>17.2f}"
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
    rows = [measure_training(name, args.episodes if preset == "default" else args.fast_episodes,
                             args.warmup_episodes, args.seed, overrides, preset)
            for name in args.experiments for preset in args.presets]
    figures = {"s_per_1000_frames": rows, "experiment": list(args.experiments),
               "collect_ms_per_frame": collect}
    table = format_table(rows, collect)
    if args.time_to_quality:
        levels, curves = measure_time_to_quality(args, overrides)
        figures.update(time_to_quality=levels, time_to_quality_curves=curves)
        table += "\n\n" + format_ttq(levels)
        if args.json:
            png = Path(args.json).with_suffix("").as_posix() + "_time_to_quality.png"
            plot_time_to_quality(curves, png)
            table += f"\nwrote {png}"
    return table, figures
