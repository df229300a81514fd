"""``python -m uav_torchrl.train --help``: the config groups, the presets and every config key.

The keys and their one-line descriptions come from the schema itself
(:mod:`uav_torchrl.pipeline.schema`: the ``#:`` comment above each field), the groups and their
options from ``conf/``, so the help cannot fall behind either. Hydra shows it through
``conf/hydra/help/uav.yaml``, whose template calls the ``uav_help`` resolver registered by
:func:`register_help`.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from uav_torchrl.config_dir import CONFIG_DIR
from uav_torchrl.pipeline.schema import TrainConfig

__all__ = ["field_docs", "help_text", "register_help"]

CONF = Path(CONFIG_DIR)
_FIELD = re.compile(r"^\s+(\w+)\s*:")


def _comment_docs(cls: type) -> dict[str, str]:
    """``{field: the #: comment lines right above it, joined}`` of a dataclass."""
    docs: dict[str, str] = {}
    pending: list[str] = []
    for line in inspect.getsource(cls).splitlines():
        stripped = line.strip()
        if stripped.startswith("#:"):
            pending.append(stripped[2:].strip())
            continue
        match = _FIELD.match(line)
        if match and pending:
            docs[match.group(1)] = " ".join(pending)
        if not stripped.startswith("#"):  # a plain comment line keeps the block open
            pending = []
    return docs


def field_docs(cls: type = TrainConfig, prefix: str = "") -> list[tuple[str, Any, str]]:
    """``(key, default, description)`` of every key of the schema, in schema order; the nested
    sections recurse, except ``env.world`` (one entry: :class:`UAVWorldConfig` documents its
    own fields). A key without a description has ``""``."""
    docs = _comment_docs(cls)
    out: list[tuple[str, Any, str]] = []
    instance = cls()
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        value = getattr(instance, f.name)
        if dataclasses.is_dataclass(value) and key != "env.world":
            out.append((key, None, docs.get(f.name, "")))
            out += field_docs(type(value), f"{key}.")
        else:
            default = getattr(value, "value", value)
            out.append((key, "(UAVWorldConfig)" if key == "env.world" else default,
                        docs.get(f.name, "")))
    return out


def _groups() -> dict[str, list[str]]:
    groups = {}
    for d in sorted(p for p in CONF.iterdir() if p.is_dir() and p.name != "hydra"):
        groups[d.name] = sorted(f.stem for f in d.glob("*.yaml"))
    groups["hydra/launcher"] = sorted(f.stem for f in (CONF / "hydra" / "launcher").glob("*.yaml"))
    return groups


def _first_comment(path: Path) -> str:
    """The first sentence of a config file's opening comment."""
    words: list[str] = []
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        text = line.lstrip("# ").strip()
        if text.startswith("@package"):
            continue
        if not text:
            break
        words.append(text)
    text = " ".join(words)
    end = re.search(r"\.(\s|$)", text)
    return text[:end.start() + 1] if end else text


def help_text() -> str:
    """The whole help: usage, groups with their options, presets, then every key."""
    lines = ["python -m uav_torchrl.train [+experiment=NAME] [+settings=PRESET] [key=value ...]",
             "uav-train [+experiment=NAME] [+settings=PRESET] [key=value ...]  (the same)",
             "", "Runs (or with resume=RUN_DIR continues) a training run; -m sweeps "
             "comma-separated values (Hydra multirun).", "", "== Config groups =="]
    for group, options in _groups().items():
        plus = "" if group.startswith("hydra/") or group == "algo" else "+"
        lines.append(f"  {plus}{group}=" + "|".join(options))
        for option in options:
            what = _first_comment(CONF / group / f"{option}.yaml")
            if what:
                lines.append(f"      {option}: {what}")
    lines += ["", "== Keys (key: default  description) =="]
    for key, default, doc in field_docs():
        depth = key.count(".")
        shown = "" if default is None else f": {default!r}"
        lines.append(f"  {'  ' * depth}{key}{shown}  {doc}".rstrip())
    lines += ["", "Every key, its type and its default: uav_torchrl/pipeline/schema.py; "
              "Hydra's own flags: --hydra-help."]
    return "\n".join(lines)


def register_help() -> None:
    """Register the ``uav_help`` resolver the Hydra help template calls (idempotent)."""
    if not OmegaConf.has_resolver("uav_help"):
        OmegaConf.register_new_resolver("uav_help", help_text)
