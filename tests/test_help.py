"""``python -m uav_torchrl.train --help``: every config group, preset and key, each key described."""

from __future__ import annotations

import subprocess
import sys

from _configs import CONF, ROOT

from uav_torchrl.pipeline.help import field_docs, help_text


def test_every_schema_key_has_a_one_line_description():
    missing = [key for key, _, doc in field_docs() if not doc]
    assert not missing, f"schema keys without a #: description: {missing}"
    keys = [key for key, _, _ in field_docs()]
    for key in ("trainer.utd_ratio", "trainer.eval_every_frames", "algo.actor_lr", "env.world",
                "seed", "logger.backend"):
        assert key in keys


def test_help_lists_every_group_option_and_key():
    text = help_text()
    for group in (d for d in CONF.iterdir() if d.is_dir() and d.name != "hydra"):
        options = sorted(f.stem for f in group.glob("*.yaml"))
        assert f"{group.name}=" + "|".join(options) in text, group.name
    assert "hydra/launcher=local|ray_cluster|slurm" in text
    assert "fast: Fast training: many worlds per collector step" in text
    for key, _, doc in field_docs():
        assert f"{key}" in text and doc in text, key


def test_the_train_command_shows_it():
    out = subprocess.run([sys.executable, "-m", "uav_torchrl.train", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "== Config groups ==" in out.stdout and "trainer.utd_ratio: 1.0" in out.stdout
