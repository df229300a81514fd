"""The run directory: a fresh one (``config.yaml`` and ``run.json`` written before any work), or
the one a ``resume=`` continues (its config checked against the digest in ``run.json``, its latest
good checkpoint loaded)."""

from __future__ import annotations

import hashlib
import json
import logging
import os
from datetime import datetime
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from uav_torchrl.pipeline.checkpoint import RUN_FORMAT, load_latest_checkpoint
from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.pipeline.replay_files import REPLAY_DIR, ReplayFiles
from uav_torchrl.pipeline.safe_files import CorruptFileError, _first_line, atomic_write_text

__all__ = ["open_run_dir", "open_resume", "run_dir_for", "text_digest", "read_json",
           "read_run_config"]

log = logging.getLogger(__name__)


# ---- opening the run directory ----------------------------------------------------------------
def open_run_dir(cfg: DictConfig) -> tuple[DictConfig, Path, dict | None]:
    """A fresh run directory (refusing one that holds a run), or the one to resume.

    Returns the config (the run's own when resuming), the directory and the checkpoint's
    state to restore (``None`` for a fresh run).
    """
    if cfg.resume:
        run_dir = Path(cfg.resume)
        cfg, resume_state = open_resume(run_dir)
        return cfg, run_dir, resume_state
    run_dir = run_dir_for(cfg)
    if (run_dir / "run.json").exists() or (run_dir / "checkpoints").exists():
        raise FileExistsError(f"{run_dir} already holds a uav_torchrl run; continue it with "
                              f"resume={run_dir} or choose another output_dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    text = OmegaConf.to_yaml(cfg, resolve=True)
    atomic_write_text(run_dir / "config.yaml", text)
    atomic_write_text(run_dir / "run.json", json.dumps({"format": RUN_FORMAT,
                                                        "config_sha256": text_digest(text)}))
    return cfg, run_dir, None


def run_dir_for(cfg: DictConfig) -> Path:
    """``output_dir``, else Hydra's run directory, else ``outputs/<experiment>/<time stamp>``."""
    if cfg.output_dir:
        return Path(cfg.output_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ImportError, ValueError):
        stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S-%f")
        return Path("outputs") / cfg.experiment_name / stamp


def open_resume(run_dir: Path) -> tuple[DictConfig, dict]:
    """The config and the latest good checkpoint of the run in ``run_dir``; errors name the file."""
    if not run_dir.is_dir():
        raise FileNotFoundError(f"resume={run_dir}: no such run directory")
    marker = run_dir / "run.json"
    info = read_json(marker) if marker.exists() else None
    if not isinstance(info, dict) or info.get("format") != RUN_FORMAT:
        raise CorruptFileError(f"resume={run_dir}: not a uav_torchrl run directory (no run.json of "
                         f"format {RUN_FORMAT})")
    cfg = resolve_config(read_run_config(run_dir / "config.yaml", info.get("config_sha256")))
    cfg.resume = None
    try:
        state, ckpt = load_latest_checkpoint(run_dir / "checkpoints", map_location=cfg.device,
                                             check=lambda s: _check_replay(run_dir, s))
    except FileNotFoundError:
        raise FileNotFoundError(f"resume={run_dir}: the run has no checkpoint yet "
                                f"({run_dir / 'checkpoints'})") from None
    if not isinstance(state, dict) or state.get("format") != RUN_FORMAT:
        raise CorruptFileError(f"{ckpt}: not a uav_torchrl checkpoint of format {RUN_FORMAT}")
    log.info("resuming %s from %s", run_dir, ckpt)
    return cfg, state


def _check_replay(run_dir: Path, state: Any) -> None:
    """The replay segments a checkpoint names are intact (a damaged one rules the checkpoint out)."""
    buffer = state.get("buffer") if isinstance(state, dict) else None
    if isinstance(buffer, dict) and ReplayFiles.holds_files(buffer):
        ReplayFiles(run_dir / REPLAY_DIR).check(buffer)


# ---- the run's text files ---------------------------------------------------------------------
def text_digest(text: str) -> str:
    """SHA-256 of ``text`` (UTF-8), as stored beside a file to detect later changes."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def read_json(path: str | os.PathLike) -> Any:
    """Parse the JSON file ``path``; a damaged one raises :class:`CorruptFileError` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except (ValueError, UnicodeDecodeError) as err:
        raise CorruptFileError(f"{path}: corrupt JSON ({_first_line(str(err))})") from None


def read_run_config(path: str | os.PathLike, digest: str | None = None):
    """Load a run's ``config.yaml`` as a DictConfig. With ``digest`` (written with the run),
    a file whose content changed since (a truncated one still parses) raises
    :class:`CorruptFileError` naming it; so does YAML that does not parse."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except UnicodeDecodeError as err:
        raise CorruptFileError(f"{path}: not UTF-8 text ({_first_line(str(err))})") from None
    if digest is not None and text_digest(text) != digest:
        raise CorruptFileError(f"{path}: changed or damaged since the run started (its SHA-256 "
                               "differs from the one in run.json); restore it, or remove "
                               "'config_sha256' from run.json to resume with the edited file")
    try:
        cfg = OmegaConf.create(text)
    except Exception as err:  # yaml.YAMLError and OmegaConf's errors share no base class
        raise CorruptFileError(f"{path}: not valid YAML ({_first_line(str(err))})") from None
    if not OmegaConf.is_dict(cfg):
        raise CorruptFileError(f"{path}: not a mapping of config keys")
    return cfg
