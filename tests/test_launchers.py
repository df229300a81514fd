"""The Hydra launcher presets of conf/hydra/launcher: joblib and a local Ray instance run a
two-job multirun of the evaluate app; the SLURM preset composes (no cluster here)."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from uav_torchrl.pipeline import register_configs

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
register_configs()


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


#: Two jobs (the controller on two noise levels) of a tiny evaluation that only fills the cache;
#: root is an empty folder, so no policy is found and only the controller flies.
JOB = ["heuristic=true", "report=false", "parts=[sweeps]",
       "sweeps.points=[noise]", "sweeps.worlds=2", "world={num_threats: 4, max_steps: 30}"]


def _multirun(tmp_path: Path, launcher: list[str]) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "uav_torchrl.evaluate", "-m", *launcher, *JOB,
           f"root={tmp_path}", "sweeps.noise.values=[0.0],[30.0]"]
    # its own process group: a timeout ends the launcher's workers too, not only the app
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _cached_points(tmp_path: Path) -> set[str]:
    return {json.loads(p.read_text())["spec"]["point"] for p in (tmp_path / "eval_cache").glob("*.json")}


@pytest.mark.slow
@pytest.mark.skipif(not _has("hydra_plugins.hydra_joblib_launcher"),
                    reason="the joblib extra is missing: pip install -e '.[joblib]'")
def test_joblib_runs_a_two_job_multirun(tmp_path):
    out = _multirun(tmp_path, ["hydra/launcher=local"])
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in out.stderr + out.stdout
    assert _cached_points(tmp_path) == {"noise=0", "noise=30"}


@pytest.mark.slow
@pytest.mark.skipif(not _has("hydra_plugins.hydra_ray_launcher"),
                    reason="the ray extra is missing: pip install -e '.[ray]'")
def test_ray_runs_a_two_job_multirun_on_a_local_instance(tmp_path):
    out = _multirun(tmp_path, ["hydra/launcher=ray_cluster", "+hydra.launcher.ray.init.num_cpus=2",
                               "+hydra.launcher.ray.init.include_dashboard=false"])
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Ray Launcher is launching 2 jobs" in out.stderr + out.stdout
    assert _cached_points(tmp_path) == {"noise=0", "noise=30"}


@pytest.mark.skipif(not _has("hydra_plugins.hydra_submitit_launcher"),
                    reason="the submitit extra is missing: pip install -e '.[submitit]'")
@pytest.mark.parametrize("app, extra", [("evaluate", []), ("config", ["+experiment=robust_ddpg"])])
def test_the_slurm_preset_composes_for_both_apps(app, extra):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(app, overrides=["hydra/launcher=slurm", "hydra.launcher.partition=cpu",
                                      *extra], return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert launcher.partition == "cpu" and launcher.timeout_min == 720
    assert launcher.cpus_per_task == 2 and launcher.mem_gb == 8
    # the plugin's own fields come with the preset (it extends the plugin's config)
    assert "submitit_folder" in launcher and "array_parallelism" in launcher


@pytest.mark.skipif(not (_has("hydra_plugins.hydra_joblib_launcher")
                         and _has("hydra_plugins.hydra_ray_launcher")),
                    reason="the joblib and ray extras are missing")
def test_the_local_presets_compose_with_the_plugins_schema():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        joblib = compose("evaluate", overrides=["hydra/launcher=local"], return_hydra_config=True)
        ray = compose("evaluate", overrides=["hydra/launcher=ray_cluster"], return_hydra_config=True)
    assert joblib.hydra.launcher.n_jobs == 2 and joblib.hydra.launcher.prefer == "processes"
    assert ray.hydra.launcher.ray.init.address is None
    assert ray.hydra.launcher.ray.remote.num_cpus == 1
