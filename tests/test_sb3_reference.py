"""The SB3 yardstick: its episode log, its policy view and the side-by-side table."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from uav_torchrl.analysis.sb3_reference import COLUMNS, SB3Policy, compare


def _write_run(d, outcomes, reflight=None):
    d.mkdir(parents=True)
    with (d / "metrics.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for i, o in enumerate(outcomes, 1):
            w.writerow([i, "learning", o, 0.0, 10, 1.0, 1.0, "", 0])
        w.writerow([len(outcomes) + 1, "exploiting", "crash", 0.0, 10, 1.0, 1.0, "", 0])
    if reflight is not None:
        (d / "reflight.json").write_text(json.dumps(reflight))


def test_compare_counts_episodes_to_each_rolling_hit_rate(tmp_path):
    # 100 crashes, then hits only: the rolling-100 rate reaches 50 % at episode 150, 70 % at
    # 170 and 90 % at 190.
    outcomes = ["crash"] * 100 + ["hit"] * 100
    _write_run(tmp_path / "sb3", outcomes, None)
    _write_run(tmp_path / "ours", ["hit"] * 120,
               {"clean": {"hit": 0.9}, "disturbed": {"hit": 0.75}})
    table = compare(tmp_path / "sb3", tmp_path / "ours").splitlines()
    assert table[2].split("|")[2:6] == [" 200 ", " 150 ", " 170 ", " 190 "]
    assert table[3].split("|")[2:7] == [" 120 ", " 100 ", " 100 ", " 100 ", " 90.0 / 75.0 "]


class _FakeModel:
    def __init__(self):
        self.seen = None

    def predict(self, obs, deterministic):
        assert deterministic
        self.seen = obs
        return np.stack([obs[:, 0], -obs[:, 1]], axis=-1), None


def test_sb3_policy_writes_the_models_deterministic_action_per_world():
    model = _FakeModel()
    obs = torch.arange(12.0).reshape(3, 4)
    td = SB3Policy(model)(TensorDict({"observation": obs}, batch_size=[3]))
    np.testing.assert_array_equal(model.seen, obs.numpy())
    assert td["action"].shape == (3, 2) and td["action"].dtype == torch.float32
    torch.testing.assert_close(td["action"], torch.stack([obs[:, 0], -obs[:, 1]], -1))


def test_sb3_sac_run_logs_every_finished_episode(tmp_path):
    pytest.importorskip("stable_baselines3")
    from uav_torchrl.analysis.sb3_reference import train_sb3_sac

    summary = train_sb3_sac(tmp_path, steps=300, seed=0, world={}, reflight_worlds=4,
                            progress=False)
    with (tmp_path / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == summary["episodes"] >= 2
    lengths = [int(r["length"]) for r in rows]
    assert sum(lengths) <= 300 and sum(lengths) > 300 - 1000
    assert {r["outcome"] for r in rows} <= {"hit", "crash", "lost"}
    assert summary["hyper_parameters"]["gamma"] == pytest.approx(0.99)
    assert set(summary["reflight"]) == {"worlds", "seed", "clean", "disturbed"}
    assert (tmp_path / "policy.pt").is_file()  # the harness flies it as agent sb3_sac


def test_the_exported_actor_acts_as_sb3s_deterministic_policy(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import SAC

    import uav_torchrl.envs.gym  # noqa: F401
    from uav_torchrl.analysis.sb3_reference import export_sb3_actor
    from uav_torchrl.pipeline.export import load_policy

    env = gym.make("uav_torchrl/UAVWorld-v0", observation_encoding="relative")
    model = SAC("MlpPolicy", env, seed=3, verbose=0)
    with torch.no_grad():  # weights away from SB3's init, so the mapping is visible
        for p in model.actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
    export_sb3_actor(model, tmp_path / "policy.pt", env.unwrapped.config)
    actor, world = load_policy(tmp_path / "policy.pt")
    assert world.observation_encoding == "relative"
    obs = np.random.default_rng(0).normal(size=(64, world.observation_size)).astype(np.float32)
    expected, _ = model.predict(obs, deterministic=True)  # the oracle: SB3 itself
    with torch.no_grad():
        got = actor(TensorDict({"observation": torch.from_numpy(obs)}, batch_size=[64]))["action"]
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-5)
    assert float(np.abs(expected[:, 0] - 0.5).max()) > 0.1  # not a trivial constant action
