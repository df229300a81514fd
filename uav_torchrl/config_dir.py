"""Where the project's Hydra configs live: ``conf/`` beside the package (an editable install).

Every Hydra app (train, evaluate) and every tool that composes a config (the help text, the
benchmarks, the analysis tools) reads it from here.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["CONFIG_DIR", "require_config_dir"]

#: The ``conf/`` directory of the checkout this package was installed from.
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def require_config_dir() -> str:
    """:data:`CONFIG_DIR`, or an ``ImportError`` saying how to get it (a non-editable install)."""
    if not Path(CONFIG_DIR).is_dir():  # pragma: no cover - only for non-editable installs
        raise ImportError(f"uav_torchrl needs the project's conf/ directory at {CONFIG_DIR}: "
                          "install from a checkout with `pip install -e .`")
    return CONFIG_DIR
