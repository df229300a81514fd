"""Fault injection: SIGKILL a child training run at random moments, resume it, and require the
metrics and the policy of an uninterrupted run.

Moments: mid-episode (an env step), mid-burst of delayed updates (an ``Update.step``), mid-
checkpoint write (the temporary file half written), mid-write of a replay segment (with a ring
that wraps between checkpoints), between the renames of a checkpoint
rotation (``last.pt`` already moved to ``prev.pt``), and a random wall-clock instant. The child
kills itself with SIGKILL at the ``at``-th such event after its first checkpoint: a real kill, at
a moment drawn from ``UAV_FAULT_SEED`` (printed on failure; random when unset).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from _configs import CONF, ROOT, compose_config, fast_overrides, resume

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline import load_policy, safe_files, train
from uav_torchrl.pipeline.evaluator import read_eval_csv
from uav_torchrl.trainers import Update

OVERRIDES = ["+experiment=robust_ddpg",
             *fast_overrides(max_steps=25, learning_episodes=6, attack_point=3)]
#: The fast preset: 4 worlds per step, a quarter update per step, an evaluation every 40 frames.
FAST_OVERRIDES = ["+experiment=robust_ddpg", "+settings=fast",
                  *fast_overrides(max_steps=25, learning_episodes=12, attack_point=3,
                                  checkpoint_every=3),
                  "env.batch_size=4", "trainer.eval_every_frames=40", "trainer.eval_worlds=4"]

#: A replay of 40 transitions: the ring wraps between checkpoints (episodes of up to 25 steps,
#: a checkpoint every 2), so rows a checkpoint saw are overwritten before the kill.
WRAPPED_OVERRIDES = [*OVERRIDES, "algo.buffer_size=40"]

CHILD = textwrap.dedent('''
    import json, os, signal, sys
    from pathlib import Path
    import torch
    from hydra import compose, initialize_config_dir
    from uav_torchrl.envs import UAVWorldEnv
    from uav_torchrl.pipeline import register_configs, safe_files, train
    from uav_torchrl.trainers import Update

    plan = json.loads(sys.argv[1])
    ckpts = Path(plan["run_dir"]) / "checkpoints"
    seen = [0]

    def hit(kind):
        """SIGKILL ourselves at the plan's event, counted once a checkpoint exists."""
        if kind != plan["kind"] or not any(ckpts.glob("*.pt")):
            return False
        seen[0] += 1
        return seen[0] >= plan["at"]

    def die():
        os.kill(os.getpid(), signal.SIGKILL)

    env_step, update_step, save, replace = UAVWorldEnv._step, Update.step, torch.save, os.replace

    def _step(self, td):
        if hit("env_step"):
            die()
        return env_step(self, td)

    def _update(self, batch):
        if hit("update"):
            die()
        return update_step(self, batch)

    def _save(obj, f, *a, **k):
        save(obj, f, *a, **k)
        if hasattr(f, "truncate") and hit("checkpoint_write"):
            f.flush()
            f.truncate(f.tell() // 2)  # half of the temporary file reaches the disk
            os.fsync(f.fileno())
            die()

    def _replace(src, dst):
        if str(dst).endswith("last.pt") and hit("rename"):
            die()  # last.pt was already moved to prev.pt
        return replace(src, dst)

    def _write_temp(path, write):
        if Path(path).parent.name != "replay" or not hit("replay_write"):
            return write_temp(path, write)

        def half(f):
            write(f)
            f.flush()
            f.truncate(f.tell() // 2)  # half of the replay segment reaches the disk
            os.fsync(f.fileno())
            die()
        return write_temp(path, half)

    UAVWorldEnv._step, Update.step, torch.save, os.replace = _step, _update, _save, _replace
    write_temp, safe_files.write_temp = safe_files.write_temp, _write_temp  # segments are written through it
    register_configs()
    with initialize_config_dir(config_dir=plan["conf"], version_base="1.3"):
        cfg = compose(config_name="config", overrides=plan["overrides"])
    if plan["kind"] == "timer":
        print("started", flush=True)
    train(cfg)
    sys.exit(3)  # the planned kill never came
''')


def _child(run_dir: Path, kind: str, at: float, timeout: float = 90,
           overrides: list[str] = OVERRIDES) -> int:
    plan = {"run_dir": str(run_dir), "kind": kind, "at": at, "conf": str(CONF),
            "overrides": [*overrides, f"output_dir={run_dir}"]}
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(plan)], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if kind == "timer":  # a kill from outside at a random instant after the first checkpoint
            deadline = time.monotonic() + timeout
            while not any((run_dir / "checkpoints").glob("*.pt")) and child.poll() is None:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            time.sleep(at)
            child.send_signal(signal.SIGKILL)
        child.communicate(timeout=timeout)
    finally:
        if child.poll() is None:
            child.kill()
    return child.returncode


def _reference(tmp_path_factory, overrides: list[str]):
    """The uninterrupted run, and how many env steps and updates it makes after its first
    checkpoint (the range the kills are drawn from)."""
    run_dir = tmp_path_factory.mktemp("ref") / "run"
    counts = {"env_step": 0, "update": 0, "replay_write": 0}
    env_step, update_step, write_temp = UAVWorldEnv._step, Update.step, safe_files.write_temp

    def counted(kind, fn):
        def wrapper(self, *args):
            if any((run_dir / "checkpoints").glob("*.pt")):
                counts[kind] += 1
            return fn(self, *args)
        return wrapper

    def counted_write(path, write):  # the child's hit("replay_write") counts the same events
        if Path(path).parent.name == "replay" and any((run_dir / "checkpoints").glob("*.pt")):
            counts["replay_write"] += 1
        return write_temp(path, write)

    UAVWorldEnv._step, Update.step = counted("env_step", env_step), counted("update", update_step)
    safe_files.write_temp = counted_write
    try:
        train(compose_config(*overrides, f"output_dir={run_dir}"))
    finally:
        UAVWorldEnv._step, Update.step, safe_files.write_temp = env_step, update_step, write_temp
    assert counts["env_step"] > 0 and counts["update"] > 0, counts
    return run_dir, counts


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return _reference(tmp_path_factory, OVERRIDES)


@pytest.fixture(scope="module")
def wrapped_reference(tmp_path_factory):
    return _reference(tmp_path_factory, WRAPPED_OVERRIDES)


@pytest.fixture(scope="module")
def fast_reference(tmp_path_factory):
    return _reference(tmp_path_factory, FAST_OVERRIDES)


def _kill_and_resume(run_dir: Path, kind: str, at: float, where: str, reference: Path,
                     overrides: list[str]) -> Path:
    """Kill a child run at the planned moment, resume it here, and require it finished with the
    reference's metrics.csv; returns the run directory."""
    code = _child(run_dir, kind, at, overrides=overrides)
    if kind == "timer" and code == 0:
        pytest.skip(f"{where}: the child finished before the kill")
    assert code == -signal.SIGKILL, f"{where}: the child exited with {code}"
    resumed = resume(run_dir)
    assert resumed.summary["completed"] is True, where
    assert (run_dir / "metrics.csv").read_text() == (reference / "metrics.csv").read_text(), where
    return run_dir


def _policy(run_dir: Path) -> dict:
    return load_policy(run_dir / "policy.pt")[0].state_dict()


SEED = int(os.environ.get("UAV_FAULT_SEED", random.SystemRandom().randrange(1 << 30)))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["env_step", "update", "checkpoint_write", "rename", "timer"])
def test_sigkill_then_resume_equals_uninterrupted_run(tmp_path, reference, kind):
    reference, counts = reference
    rng = random.Random(f"{SEED}-{kind}")
    # Moments after the first checkpoint (episode 2): any env step or update the uninterrupted
    # run makes from there, any of the checkpoint writes after episodes 4, 6 and 8.
    at = {"env_step": rng.randint(1, counts["env_step"]), "update": rng.randint(1, counts["update"]),
          "checkpoint_write": rng.randint(1, 3), "rename": rng.randint(1, 3),
          "timer": rng.uniform(0.0, 1.0)}[kind]
    where = f"UAV_FAULT_SEED={SEED}: SIGKILL at {kind} #{at}"
    run_dir = _kill_and_resume(tmp_path / "run", kind, at, where, reference, OVERRIDES)
    ours, ref = _policy(run_dir), _policy(reference)
    assert all(torch.equal(ours[k], ref[k]) for k in ref), where
    assert not list((run_dir / "checkpoints").glob(".*.tmp")), f"{where}: stale temporary files"


def _evaluations(run_dir: Path) -> list[dict]:
    """eval.csv without its wall-clock column (the only one a resume may change)."""
    return [{k: v for k, v in row.__dict__.items() if k != "wall_s"}
            for row in read_eval_csv(run_dir / "eval.csv")]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["env_step", "update", "timer"])
def test_sigkill_then_resume_of_a_fast_run_equals_uninterrupted_run(tmp_path, fast_reference, kind):
    reference, counts = fast_reference
    rng = random.Random(f"{SEED}-fast-{kind}")
    at = {"env_step": rng.randint(1, counts["env_step"]), "update": rng.randint(1, counts["update"]),
          "timer": rng.uniform(0.0, 1.0)}[kind]
    where = f"UAV_FAULT_SEED={SEED}: SIGKILL of the fast run at {kind} #{at}"
    run_dir = _kill_and_resume(tmp_path / "run", kind, at, where, reference, FAST_OVERRIDES)
    assert _evaluations(run_dir) == _evaluations(reference), where
    for name in ("policy.pt", "best.pt"):
        ours = load_policy(run_dir / name)[0].state_dict()
        ref = load_policy(reference / name)[0].state_dict()
        assert all(torch.equal(ours[k], ref[k]) for k in ref), f"{where}: {name}"


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["env_step", "replay_write", "checkpoint_write"])
def test_sigkill_then_resume_with_a_wrapping_replay_equals_uninterrupted_run(tmp_path, wrapped_reference,
                                                                            kind):
    """Rows written to the ring after the last checkpoint overwrite rows it saw; the resumed run
    reads the checkpoint's own segments and continues as the uninterrupted one."""
    reference, counts = wrapped_reference
    assert counts["replay_write"] > 0, counts  # segments are written after the first checkpoint
    rng = random.Random(f"{SEED}-wrapped-{kind}")
    at = {"env_step": rng.randint(1, counts["env_step"]), "replay_write": rng.randint(1, counts["replay_write"]),
          "checkpoint_write": rng.randint(1, 3)}[kind]
    where = f"UAV_FAULT_SEED={SEED}: SIGKILL of the wrapping-replay run at {kind} #{at}"
    run_dir = _kill_and_resume(tmp_path / "run", kind, at, where, reference, WRAPPED_OVERRIDES)
    ours, ref = _policy(run_dir), _policy(reference)
    assert all(torch.equal(ours[k], ref[k]) for k in ref), where
    assert not list((run_dir / "replay").glob(".*.tmp")), f"{where}: stale temporary files"
