"""The run's logger: every backend gets the hyper-parameters and every series, and a run killed
after its last checkpoint and resumed logs each series once, in order, without a gap.

The series are read back from each backend's own files with the backend's own reader (CSV
files, TensorBoard's event reader, MLflow's client), not through the code under test. W&B's
offline files have no public reader: its run is checked through its record stream (the config
keys are text there), its run id, and the logger's own record of the last step of each series.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _configs import ROOT, compose_config, fast_overrides
from test_fault_injection import _child

from uav_torchrl.pipeline import train

LEARNING, EXPLOITING = 6, 2
OVERRIDES = ["+experiment=ddpg", *fast_overrides(max_steps=25, learning_episodes=LEARNING,
                                                 exploiting_episodes=EXPLOITING, checkpoint_every=2),
             "trainer.eval_every_frames=50", "trainer.eval_worlds=2"]
BACKENDS = [pytest.param(b, marks=pytest.mark.skipif(
    b != "csv" and importlib.util.find_spec(b) is None, reason=f"{b} is not installed"))
    for b in ("csv", "tensorboard", "mlflow", "wandb")]


@pytest.fixture(autouse=True)
def _local_stores(monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")
    # the W&B service an earlier in-process run started: a child process would join it (and a
    # resumed child would find the killed child's run id still in use there)
    monkeypatch.delenv("WANDB_SERVICE", raising=False)


def read_series(run_dir: Path, backend: str) -> dict[str, list[tuple[int, float]]]:
    """``{series: [(step, value), ...]}`` in the order the backend stored them."""
    logs = run_dir / "logs"
    if backend == "csv":
        root = logs / "csv" / "scalars"
        return {p.relative_to(root).with_suffix("").as_posix():
                [(int(s), float(v)) for s, v in csv.reader(p.open())] for p in sorted(root.rglob("*.csv"))}
    if backend == "tensorboard":
        from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer

        # one event file per process that logged: read them all, in the order they were written
        out: dict[str, list] = {}
        for events in sorted((logs / "tensorboard").glob("events.*")):
            mux = EventMultiplexer({"run": str(events)}, size_guidance={"scalars": 0})
            mux.Reload()
            acc = mux.GetAccumulator("run")
            for tag in acc.Tags()["scalars"]:
                out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
        return out
    if backend == "mlflow":
        import mlflow

        client = mlflow.MlflowClient(tracking_uri=(logs / "mlruns").resolve().as_uri())
        (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
        return {k: [(m.step, m.value) for m in sorted(client.get_metric_history(run.info.run_id, k),
                                                      key=lambda m: m.timestamp)]
                for k in run.data.metrics}
    steps = json.loads((logs / "wandb_steps.json").read_text())
    return {k: [(v, float("nan"))] for k, v in steps.items()}


def hparams_logged(run_dir: Path, backend: str) -> bool:
    """Whether the backend holds the config's ``algo.actor_lr``."""
    logs = run_dir / "logs"
    if backend == "csv":
        return any("algo.actor_lr" in p.read_text() for p in (logs / "csv" / "texts").rglob("*"))
    if backend == "tensorboard":
        return any(b"algo.actor_lr" in p.read_bytes() for p in (logs / "tensorboard").rglob("events.*"))
    if backend == "mlflow":
        import mlflow

        client = mlflow.MlflowClient(tracking_uri=(logs / "mlruns").resolve().as_uri())
        (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
        return "algo.actor_lr" in run.data.params
    # the offline run's record stream holds the config keys as text
    runs = list((logs / "wandb").glob("offline-run-*/run-*.wandb"))
    return bool(runs) and b"algo.actor_lr" in runs[0].read_bytes()


def episode_returns(run_dir: Path) -> dict[int, float]:
    with (run_dir / "metrics.csv").open() as f:
        return {int(r["episode"]): float(r["ret"]) for r in csv.DictReader(f)}


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_gets_the_config_and_every_series(tmp_path, backend):
    run_dir = tmp_path / "run"
    train(compose_config(*OVERRIDES, f"logger.backend={backend}", f"output_dir={run_dir}"))
    series = read_series(run_dir, backend)
    assert {"hit_rate", "crash_rate", "lost_rate", "return", "epsilon", "eval/clean_hit",
            "eval/disturbed_hit"} <= set(series), sorted(series)
    assert series["return"][-1][0] == LEARNING + EXPLOITING
    assert hparams_logged(run_dir, backend)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_run_killed_after_a_checkpoint_logs_each_step_once_after_resume(tmp_path, backend):
    run_dir = tmp_path / "run"
    # a checkpoint every 4 episodes, killed 140 env steps (5+ episodes) into the run: episodes
    # 5 and on were logged, and no checkpoint covers them
    code = _child(run_dir, "env_step", 140,
                  overrides=[*OVERRIDES, "trainer.checkpoint_every=4", f"logger.backend={backend}"])
    assert code == -9, code
    before = read_series(run_dir, backend)["return"]
    # resumed as a user would, in a fresh process (W&B and MLflow keep per-process run state)
    done = subprocess.run([sys.executable, "-m", "uav_torchrl.train", f"resume={run_dir}"], cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads((run_dir / "summary.json").read_text())["completed"]
    series = read_series(run_dir, backend)
    if backend == "wandb":  # one W&B run, continued: the same id in both offline directories
        ids = {p.name.rsplit("-", 1)[1] for p in (run_dir / "logs" / "wandb").glob("offline-run-*")}
        assert len(ids) == 1 and len(list((run_dir / "logs" / "wandb").glob("offline-run-*"))) == 2
        assert series["return"][-1][0] == LEARNING + EXPLOITING and before[-1][0] > 4
        return
    steps = [s for s, _ in series["return"]]
    assert steps == list(range(1, LEARNING + EXPLOITING + 1))  # increasing, no gap, no repeat
    assert len(steps) > len(before) > 4
    for name, rows in series.items():
        s = [step for step, _ in rows]
        assert s == sorted(set(s)), f"{name}: steps {s}"
    returns = episode_returns(run_dir)
    assert [v for _, v in series["return"]] == pytest.approx([returns[s] for s in steps], rel=1e-5)
    assert hparams_logged(run_dir, backend)
