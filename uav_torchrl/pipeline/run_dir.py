"""The run directory's text files: ``run.json`` and ``config.yaml``, checked against the digest
written with them."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from uav_torchrl.pipeline.safe_files import CorruptFileError, _first_line

__all__ = ["text_digest", "read_json", "read_run_config"]


def text_digest(text: str) -> str:
    """SHA-256 of ``text`` (UTF-8), as stored beside a file to detect later changes."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def read_json(path: str | os.PathLike) -> Any:
    """Parse the JSON file ``path``; a damaged one raises :class:`CorruptFileError` naming it."""
    import json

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
    from omegaconf import OmegaConf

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
