"""Guards of a training run: NaN / inf stops naming where and when, keeping the last good
checkpoint; SIGINT / SIGTERM to a real child process stop it cleanly with a resumable run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from _configs import ROOT, compose_config, fast_overrides, resume

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline import load_policy, train
from uav_torchrl.pipeline.checkpoint import load_latest_checkpoint
from uav_torchrl.pipeline.guard import FiniteGuard, NonFiniteError, StopSignals
from uav_torchrl.trainers import Update

FAST = fast_overrides(max_steps=30, attack_point=2)


def _cfg(run_dir: Path, *overrides: str, name: str = "robust_ddpg"):
    return compose_config(f"+experiment={name}", *FAST, "trainer.learning_episodes=5",
                          f"output_dir={run_dir}", *overrides)


# -- FiniteGuard on its own -------------------------------------------------------------------
def test_guard_names_every_non_finite_value_and_resets():
    w = torch.nn.Parameter(torch.ones(3))
    guard = FiniteGuard([("w", w)])
    guard.watch("observation", torch.zeros(2, 4))
    guard.watch("loss a", 1.0)
    assert guard.bad() == []
    guard.watch("observation", torch.tensor([0.0, float("inf")]))
    guard.watch("observation", torch.zeros(2))  # a later finite batch does not clear it
    guard.watch("loss a", float("nan"))
    with torch.no_grad():
        w[1] = float("nan")
    assert guard.bad() == ["loss a", "observation", "parameter w"]
    with torch.no_grad():
        w[1] = 0.0
    assert guard.bad() == []


def test_guard_reads_the_device_once_per_check(monkeypatch):
    guard = FiniteGuard([(f"p{i}", torch.ones(2)) for i in range(5)])
    reads = []
    real_tolist = torch.Tensor.tolist
    monkeypatch.setattr(torch.Tensor, "tolist", lambda t: reads.append(t.shape) or real_tolist(t))
    monkeypatch.setattr(torch.Tensor, "item", lambda t: pytest.fail("host read per tensor"))
    for _ in range(10):  # ten updates and batches: nothing read yet
        guard.watch("observation", torch.zeros(4))
        guard.watch("loss x", torch.tensor(0.5))
    assert reads == []
    assert guard.bad() == []
    assert reads == [torch.Size([7])]


# -- NaN in a run ------------------------------------------------------------------------------
def _after_first_checkpoint(run_dir: Path) -> bool:
    return (run_dir / "checkpoints" / "last.pt").exists()


def _assert_stopped_keeping_checkpoint(run_dir: Path, err: pytest.ExceptionInfo, where: str) -> None:
    msg = str(err.value)
    assert where in msg and "during episode 3 (learning stage)" in msg, msg
    assert f"the last good checkpoint {run_dir / 'checkpoints' / 'last.pt'} is kept" in msg
    state, used = load_latest_checkpoint(run_dir / "checkpoints")
    assert used.name == "last.pt" and len(state["episodes"]["records"]) == 2
    assert all(torch.isfinite(v).all() for v in state["loss"].values() if v.is_floating_point())
    assert not (run_dir / "policy.pt").exists() and not (run_dir / "summary.json").exists()


def test_nan_loss_stops_naming_the_loss_and_episode(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    real_step = Update.step

    def step(self, batch):  # a NaN reward in every mini-batch: the TD loss becomes NaN
        if _after_first_checkpoint(run_dir):
            key = ("next", "reward")
            batch[key] = batch[key] * float("nan")
        return real_step(self, batch)

    monkeypatch.setattr(Update, "step", step)
    with pytest.raises(NonFiniteError) as err:
        train(_cfg(run_dir))
    _assert_stopped_keeping_checkpoint(run_dir, err, "loss loss_value")


def test_nan_parameter_stops_naming_the_parameter(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    real_step = Update.step

    def step(self, batch):
        out = real_step(self, batch)
        if _after_first_checkpoint(run_dir):
            with torch.no_grad():
                self.params[0].view(-1)[0] = float("inf")
        return out

    monkeypatch.setattr(Update, "step", step)
    with pytest.raises(NonFiniteError) as err:
        train(_cfg(run_dir))
    _assert_stopped_keeping_checkpoint(run_dir, err, "parameter ")


def test_error_raised_by_a_nan_is_reported_as_the_nan(tmp_path, monkeypatch):
    """A NaN parameter may first make something else fail (e.g. the env refusing a NaN action):
    the run still says which tensor went bad, with the original error as the cause."""
    run_dir = tmp_path / "run"
    poisoned = []
    real_step, real_env_step = Update.step, UAVWorldEnv._step

    def step(self, batch):
        out = real_step(self, batch)
        if _after_first_checkpoint(run_dir) and not poisoned:
            with torch.no_grad():
                self.params[0].view(-1)[0] = float("nan")
            poisoned.append(True)
        return out

    def env_step(self, td):
        if poisoned:
            raise ValueError("UAVWorldEnv.step(): action contains non-finite values")
        return real_env_step(self, td)

    monkeypatch.setattr(Update, "step", step)
    monkeypatch.setattr(UAVWorldEnv, "_step", env_step)
    with pytest.raises(NonFiniteError) as err:  # per-step updates: mid-episode
        train(_cfg(run_dir, name="ddpg"))
    assert isinstance(err.value.__cause__, ValueError)
    _assert_stopped_keeping_checkpoint(run_dir, err, "parameter ")


def test_nan_observation_stops_naming_the_observation(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    real_step = UAVWorldEnv._step

    def _step(self, td):
        out = real_step(self, td)
        if _after_first_checkpoint(run_dir):
            out.set("observation", out.get("observation").clone().index_fill_(-1, torch.tensor([3]), float("nan")))
        return out

    monkeypatch.setattr(UAVWorldEnv, "_step", _step)
    with pytest.raises(NonFiniteError) as err:
        train(_cfg(run_dir))
    msg = str(err.value)
    assert msg.index("observation") < msg.index("during"), msg
    _assert_stopped_keeping_checkpoint(run_dir, err, "observation")


# -- signals -------------------------------------------------------------------------------------
def test_stop_signals_turn_the_first_signal_into_a_request():
    before = signal.getsignal(signal.SIGTERM)
    with StopSignals() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler runs between bytecodes
        assert stop.received is signal.SIGTERM and stop.exit_code == 143
        assert signal.getsignal(signal.SIGTERM) is before  # a second one acts as usual
    assert signal.getsignal(signal.SIGTERM) is before


def test_stop_signals_keep_an_ignored_signal_ignored():
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with StopSignals():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("full") / "run"
    return train(_cfg(run_dir, "trainer.learning_episodes=10")).run_dir


def _rows(run_dir: Path) -> list[str]:
    return (run_dir / "metrics.csv").read_text().splitlines()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_to_the_cli_stops_cleanly_and_resumes_exactly(tmp_path, uninterrupted, sig):
    run_dir = tmp_path / "run"
    overrides = ["+experiment=robust_ddpg", *FAST, "trainer.learning_episodes=10",
                 f"output_dir={run_dir}", f"hydra.run.dir={tmp_path / 'hydra'}"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    child = subprocess.Popen([sys.executable, "-m", "uav_torchrl.train", *overrides], cwd=tmp_path,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while not (run_dir / "metrics.csv").exists() or len(_rows(run_dir)) < 2:  # header + 1 episode
            assert child.poll() is None, child.communicate()
            assert time.monotonic() < deadline, "the child never finished an episode"
            time.sleep(0.02)
        child.send_signal(sig)
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 128 + int(sig), err
    assert f"interrupted by {sig.name}" in err and f"resume={run_dir}" in err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["completed"] is False and summary["interrupted"] == sig.name
    done = summary["episodes"]
    assert 1 <= done < 12, "the run should have stopped early"
    state, _ = load_latest_checkpoint(run_dir / "checkpoints")
    assert len(state["episodes"]["records"]) == done
    assert _rows(run_dir) == _rows(uninterrupted)[: done + 1]
    resumed = resume(run_dir)
    assert resumed.summary["completed"] is True and resumed.interrupted is None
    assert _rows(run_dir) == _rows(uninterrupted)
    pa = load_policy(run_dir / "policy.pt")[0].state_dict()
    pb = load_policy(uninterrupted / "policy.pt")[0].state_dict()
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
