"""Short runs of every experiment, their artifacts, resume equivalence, run-dir safety."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
import yaml
from _configs import CONF, compose_config, fast_overrides, resume
from _spies import EnvTrace
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uav_torchrl.pipeline import load_critic, load_policy, train
from uav_torchrl.pipeline.critic import main as critic_main

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))

#: A small, fast world and protocol so a run takes seconds.
FAST = fast_overrides(max_steps=40, learning_episodes=3, attack_point=2)


def _cfg(tmp_path: Path, *overrides: str, name: str = "ddpg"):
    return compose_config(f"+experiment={name}", *FAST, f"output_dir={tmp_path}", *overrides)


def _rows(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_short_run_writes_every_artifact(tmp_path, name):
    result = train(_cfg(tmp_path / "run", name=name))
    run = result.run_dir
    for artifact in ("config.yaml", "run.json", "metrics.csv", "summary.json", "learning_curves.png",
                     "policy.pt", "critic.pt", "checkpoints/last.pt"):
        assert (run / artifact).is_file(), artifact
    assert any((run / "logs").rglob("*")), "the TorchRL logger wrote nothing"
    rows = _rows(run)
    stages = [r["stage"] for r in rows]
    learnt = stages.count("learning")
    # one world learns exactly 3 episodes; with many (robust's fast preset) the batch that ends
    # the learning stage may finish a few more, and the exploiting stage still flies its 2
    many = yaml.safe_load((run / "config.yaml").read_text())["env"]["batch_size"] > 1
    assert learnt >= 3 if many else learnt == 3
    assert stages == ["learning"] * learnt + ["exploiting"] * 2
    assert [int(r["episode"]) for r in rows] == list(range(1, learnt + 3))
    assert {r["outcome"] for r in rows} <= {"hit", "crash", "lost"}
    assert set(rows[0]) == {"episode", "stage", "outcome", "ret", "length", "path_length",
                            "flight_time", "epsilon", "world"}
    summary = json.loads((run / "summary.json").read_text())
    # the learning stage's rates are over its last 3 episodes (the rate window)
    assert summary["learning"]["episodes"] == 3 and summary["exploiting"]["episodes"] == 2
    assert sum(summary["learning"][k] for k in ("hit", "crash", "lost")) == pytest.approx(1.0)
    actor, world = load_policy(run / "policy.pt")
    assert world.discrete_actions == (name == "dqn")
    _, info = load_critic(run / "critic.pt")
    assert info.action["discrete"] == (name == "dqn")
    assert info.observation_dim == world.observation_size

    # A run from before critic.pt: the command writes the same critic from the checkpoint, and
    # nothing else in the run directory changes.
    written = (run / "critic.pt").rename(tmp_path / "written_by_training.pt")
    before = _files(run)
    critic_main([str(run)])
    assert _files(run) == before | {"critic.pt": _files(run)["critic.pt"]}
    assert _content_digest(run / "critic.pt") == _content_digest(written)


def _files(root: Path) -> dict[str, tuple]:
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, p.read_bytes())
            for p in root.rglob("*") if p.is_file()}


def _content_digest(path: Path) -> str:
    """The digest of a safe file's payload (the weights and metadata, not the zip's bytes)."""
    return torch.load(path, weights_only=True)["sha256"]


def test_exploiting_stage_flies_deterministic_with_disturbances(tmp_path, monkeypatch):
    """Exploiting episodes are flown by the exported actor itself (no exploration noise, no
    attack) under the motion disturbances; learning episodes are flown without them."""
    trace = EnvTrace().install(monkeypatch)
    # no validation flights: the trace follows the training env's steps only
    result = train(_cfg(tmp_path / "run", "trainer.eval_every_frames=0", name="robust_ddpg"))
    rows = _rows(result.run_dir)
    assert all(0.0 < float(r["epsilon"]) < 0.5 for r in rows[:3])
    assert all(float(r["epsilon"]) == 0.0 for r in rows[3:])

    actor, _ = load_policy(result.run_dir / "policy.pt")
    learning = [s for s in trace.steps if s.episode <= 3]
    exploiting = [s for s in trace.steps if 4 <= s.episode <= 5]
    assert learning and exploiting

    def stacked(steps, get):
        return torch.cat([get(s) for s in steps])

    # a disturbance eta shows as the gap between the velocity and v (cos psi, sin psi)
    def eta(steps):
        out = stacked(steps, lambda s: torch.cat((s.out["state", "velocity"],
                                                   s.out["state", "speed"].unsqueeze(-1),
                                                   s.out["state", "heading"].unsqueeze(-1)), -1))
        v, speed, psi = out[:, :2], out[:, 2], out[:, 3]
        return v - speed.unsqueeze(-1) * torch.stack((psi.cos(), psi.sin()), -1)

    assert eta(learning).abs().max() < 1e-3
    assert eta(exploiting).std() > 5.0  # sigma_x = sigma_y = 10 m/s
    obs = stacked(exploiting, lambda s: s.obs)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = actor(TensorDict({"observation": obs}, [obs.shape[0]]))["action"]
    action = stacked(exploiting, lambda s: s.action)
    # the first one too: the attack ends with the last learning episode (attack_until)
    torch.testing.assert_close(action, greedy, rtol=1e-5, atol=1e-6)


def _same_run(a: Path, b: Path) -> None:
    assert _rows(a) == _rows(b)
    pa = load_policy(a / "policy.pt")[0].state_dict()
    pb = load_policy(b / "policy.pt")[0].state_dict()
    assert pa.keys() == pb.keys()
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k


@pytest.mark.parametrize("name, extra", [("robust_ddpg", []), ("ddpg", ["env.batch_size=3"]),
                                         ("sac", []), ("dqn", [])])
def test_resume_equals_uninterrupted_run(tmp_path, name, extra):
    full = train(_cfg(tmp_path / "full", *extra, name=name))
    cut = train(_cfg(tmp_path / "cut", *extra, name=name), stop_after_episodes=2)
    assert cut.summary["completed"] is False and 2 <= len(_rows(cut.run_dir)) < 5
    resumed = resume(cut.run_dir)
    assert resumed.run_dir == cut.run_dir and resumed.summary["completed"] is True
    _same_run(full.run_dir, resumed.run_dir)


def test_snapshots_are_the_learning_policies_and_survive_a_resume(tmp_path):
    """snapshot_every=2 over 4 learning episodes: the policies after episodes 2 and 4; the
    last equals the exported policy (nothing learns while exploiting); a run cut after
    episode 3 and resumed writes the same files; none in the exploiting stage."""
    extra = ("trainer.snapshot_every=2", "trainer.learning_episodes=4",
             "trainer.exploiting_episodes=2")
    full = train(_cfg(tmp_path / "full", *extra))
    names = sorted(p.name for p in (full.run_dir / "snapshots").iterdir())
    assert names == ["policy_ep00002.pt", "policy_ep00004.pt"]

    def weights(path):
        return load_policy(path)[0].state_dict()

    last, final, first = (weights(full.run_dir / "snapshots" / "policy_ep00004.pt"),
                          weights(full.run_dir / "policy.pt"),
                          weights(full.run_dir / "snapshots" / "policy_ep00002.pt"))
    assert all(torch.equal(last[k], final[k]) for k in final)
    assert not all(torch.equal(first[k], final[k]) for k in final)  # it learnt in between
    cut = train(_cfg(tmp_path / "cut", *extra), stop_after_episodes=3)
    resumed = resume(cut.run_dir)
    for name in names:
        a, b = weights(full.run_dir / "snapshots" / name), weights(resumed.run_dir / "snapshots" / name)
        assert all(torch.equal(a[k], b[k]) for k in a), name
    assert train(_cfg(tmp_path / "none")).run_dir.joinpath("snapshots").exists() is False


def test_new_run_refuses_an_existing_run_dir(tmp_path):
    first = train(_cfg(tmp_path / "run"))
    before = (first.run_dir / "metrics.csv").read_bytes()
    with pytest.raises(FileExistsError, match="resume="):
        train(_cfg(tmp_path / "run"))
    assert (first.run_dir / "metrics.csv").read_bytes() == before


def test_resume_of_missing_or_foreign_directory(tmp_path):
    missing = compose_config(f"resume={tmp_path / 'nope'}")
    (tmp_path / "foreign").mkdir()
    foreign = compose_config(f"resume={tmp_path / 'foreign'}")
    with pytest.raises(FileNotFoundError, match="no such run directory"):
        train(missing)
    with pytest.raises(ValueError, match="not a uav_torchrl run directory"):
        train(foreign)
