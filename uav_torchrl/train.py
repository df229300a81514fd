"""Command line: ``python -m uav_torchrl.train +experiment=robust_ddpg [key=value ...]``, or the
console script ``uav-train`` with the same arguments.

A thin ``@hydra.main`` around :func:`uav_torchrl.pipeline.train`; see ``conf/`` and README.
"""

from __future__ import annotations

import signal
import sys

import hydra
from omegaconf import DictConfig

from uav_torchrl.config_dir import require_config_dir
from uav_torchrl.pipeline import register_configs, train
from uav_torchrl.pipeline.guard import NonFiniteError
from uav_torchrl.pipeline.help import register_help
from uav_torchrl.pipeline.safe_files import FileError
from uav_torchrl.pipeline.validation import ConfigError

CONFIG_DIR = require_config_dir()

register_configs()
register_help()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> dict:
    try:
        result = train(cfg)
    except (ConfigError, FileError, NonFiniteError, FileExistsError, FileNotFoundError) as err:
        # Errors that explain themselves: one line, no traceback; 2 for a bad config (usage).
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2 if isinstance(err, ConfigError) else 1)
    print(f"run directory: {result.run_dir}")
    if result.interrupted:
        # The shell's convention for a process ended by a signal: 128 + its number.
        print(f"interrupted by {result.interrupted} after {result.summary['episodes']} episodes; "
              f"a checkpoint was written: continue with  python -m uav_torchrl.train "
              f"resume={result.run_dir}", file=sys.stderr)
        sys.exit(128 + int(signal.Signals[result.interrupted]))
    summary = result.summary
    if summary.get("stopped"):
        print(f"stopped early by {_STOPS[summary['stopped']]} after {summary['episodes']} episodes "
              f"({summary['frames']} frames, {summary['wall_clock_s']:.0f} s)")
    for stage in ("learning", "exploiting"):
        s = summary[stage]
        if s["episodes"]:
            print(f"{stage:>10}: hit {s['hit']:.1%}  crash {s['crash']:.1%}  lost {s['lost']:.1%}"
                  f"  ({s['episodes']} episodes)")
    if "validation" in summary:
        for which in ("last", "best"):
            r = summary["validation"][which]
            print(f"{which + ' eval':>10}: clean hit {r['clean_hit']:.1%}  disturbed hit "
                  f"{r['disturbed_hit']:.1%}  at {r['frames']} frames, {r['wall_s']:.0f} s "
                  f"({summary['validation']['worlds']} validation worlds)")
    return summary


_STOPS = {"max_wall_s": "trainer.max_wall_s", "stop_at_hit": "trainer.stop_at_hit",
          "on_eval": "the on_eval callback"}


if __name__ == "__main__":
    main()
