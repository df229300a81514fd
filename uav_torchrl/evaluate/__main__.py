"""Command line: ``python -m uav_torchrl.evaluate [key=value ...]`` (``conf/evaluate.yaml``), or
the console script ``uav-evaluate`` with the same arguments.

A thin ``@hydra.main`` around :func:`uav_torchrl.evaluate.evaluate`; see docs/evaluation.md.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from uav_torchrl.config_dir import require_config_dir
from uav_torchrl.evaluate.app import MissingExtraError, evaluate
from uav_torchrl.evaluate.world import EvalConfigError
from uav_torchrl.pipeline.safe_files import FileError

CONFIG_DIR = require_config_dir()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="evaluate")
def main(cfg: DictConfig) -> dict | None:
    from hydra.core.hydra_config import HydraConfig

    overrides = [o for o in HydraConfig.get().overrides.task if not o.startswith("hydra")]
    try:
        result = evaluate(cfg, overrides)
    except (EvalConfigError, MissingExtraError, FileError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2 if isinstance(err, EvalConfigError) else 1)
    if result.results is not None and not result.skipped:
        print(f"report: {result.out_dir / 'REPORT.md'}")
    return result.results


if __name__ == "__main__":
    main()
