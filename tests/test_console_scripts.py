"""The console scripts of ``pyproject.toml`` (``uav-train``, ``uav-evaluate``, ``uav-bench``,
``uav-demo``): each names a callable, and each runs from any directory as its ``python -m``
form does.

A console script is ``sys.exit(function())`` with ``sys.argv[0]`` the script's name; the child
processes below run exactly that, from a temporary directory, importing this checkout.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import tomllib

import pytest
from _configs import ROOT

SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]

#: script -> the module its ``python -m`` form runs
MODULES = {"uav-train": "uav_torchrl.train", "uav-evaluate": "uav_torchrl.evaluate",
           "uav-bench": "uav_torchrl.bench", "uav-demo": "uav_torchrl.demo"}


def _resolve(target: str):
    module, _, name = target.partition(":")
    return importlib.import_module(module), name


def _run(cwd, *argv: str, script: str | None = None) -> subprocess.CompletedProcess:
    """``script ARGV`` as the installed console script runs it (``python -m MODULE ARGV``
    when ``script`` is None), in ``cwd``, with this checkout first on the import path."""
    if script is None:
        cmd = [sys.executable, "-m", MODULES[argv[0]], *argv[1:]]
    else:
        module, _, name = SCRIPTS[script].partition(":")
        code = (f"import sys; from {module} import {name}; sys.argv = {[script, *argv]!r}; "
                f"sys.exit({name}())")
        cmd = [sys.executable, "-c", code]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "UAV_TORCHRL_COMPILE": "0"}
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_each_script_names_a_function_of_its_command_module():
    assert set(SCRIPTS) == set(MODULES)
    for script, target in SCRIPTS.items():
        module, name = _resolve(target)
        assert callable(getattr(module, name, None)), f"{script} = {target!r}: no such function"
        # the function lives in the package that `python -m` runs (its __main__ for packages)
        assert module.__name__.split(".__main__")[0] == MODULES[script], (script, target)


@pytest.mark.parametrize("script, usage", [
    ("uav-train", "uav-train [+experiment=NAME] [+settings=PRESET]"),
    ("uav-evaluate", "== Config =="),
    ("uav-bench", "usage: uav-bench"),
    ("uav-demo", "usage: uav-demo"),
])
def test_help_from_another_directory(tmp_path, script, usage):
    out = _run(tmp_path, "--help", script=script)
    assert out.returncode == 0, out.stderr
    assert usage in out.stdout, out.stdout
    assert not any(tmp_path.iterdir()), "--help wrote files"


def test_train_overrides_compose_as_with_python_m(tmp_path):
    # --cfg job prints the composed config without running: the same for both forms
    args = ("+experiment=td3", "+settings=fast", "seed=3", "--cfg", "job")
    script = _run(tmp_path, *args, script="uav-train")
    module = _run(tmp_path, "uav-train", *args)
    assert script.returncode == 0 and module.returncode == 0, (script.stderr, module.stderr)
    assert "name: td3" in script.stdout and "seed: 3" in script.stdout
    assert script.stdout == module.stdout


def test_demo_script_exits_0_after_a_flight(tmp_path):
    out = _run(tmp_path, "--out", "demo", "--max-steps", "2", "--no-gif", script="uav-demo")
    assert out.returncode == 0, out.stderr
    assert "outcome" in out.stdout and (tmp_path / "demo" / "trajectory.png").is_file()
