"""EpisodeLog reads the env's StepCounter / RewardSum at the done steps of a batch."""
from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TransformedEnv

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.envs.world_step import Outcome
from uav_torchrl.pipeline.episodes import EpisodeLog


def _batch(worlds: int = 3, steps: int = 40):
    base = UAVWorldEnv(batch_size=worlds, seed=0, num_threats=6, max_steps=7)
    env = TransformedEnv(base, Compose(StepCounter(), RewardSum(), InitTracker()))
    env.set_seed(0)
    gen = torch.Generator().manual_seed(1)

    def policy(td):
        return td.set("action", torch.rand(worlds, 2, generator=gen) * torch.tensor([1.0, 2.0])
                      - torch.tensor([0.0, 1.0]))

    collector = Collector(env, policy, frames_per_batch=worlds * steps, total_frames=worlds * steps)
    batch = next(iter(collector))
    collector.shutdown()
    return batch


def _reference(batch, epsilon):
    """Episodes from the raw rewards and done flags, world by world, by plain loops."""
    reward = batch["next", "reward"].squeeze(-1)
    done = batch["next", "done"].squeeze(-1)
    worlds, steps = done.shape
    out = []
    for w in range(worlds):
        ret, length = 0.0, 0
        for t in range(steps):
            ret += float(reward[w, t])
            length += 1
            if done[w, t]:
                out.append((t, w, ret, length, Outcome(int(batch["next", "outcome"][w, t])).name.lower(),
                            float(batch["next", "path_length"][w, t]),
                            float(batch["next", "flight_time"][w, t])))
                ret, length = 0.0, 0
    return sorted(out)  # time order, then world index


def test_records_match_a_loop_over_rewards_and_dones():
    batch = _batch()
    log = EpisodeLog(window=4)
    got = log.update(batch, "learning", torch.tensor(0.25))
    ref = _reference(batch, 0.25)
    # every episode that started in the batch and ended in it (the first ones start at reset)
    assert len(ref) >= 12 and len(got) == len(ref)
    for i, (rec, (t, w, ret, length, outcome, path, time)) in enumerate(zip(got, ref)):
        assert rec.episode == i + 1 and rec.world == w and rec.stage == "learning"
        assert rec.length == length and rec.outcome == outcome
        assert rec.ret == pytest.approx(ret, rel=1e-5, abs=1e-4)
        assert rec.path_length == pytest.approx(path) and rec.flight_time == pytest.approx(time)
        assert rec.epsilon == 0.25
    assert log.episodes == len(ref)
    recent = [r[4] for r in ref[-4:]]
    assert log.rates() == {k: recent.count(k) / 4 for k in ("hit", "crash", "lost")}


def test_batch_without_an_ending_adds_nothing():
    batch = _batch()
    first = batch[:, :1]  # no episode ends at the first step (max_steps = 7)
    assert not first["next", "done"].any()
    log = EpisodeLog()
    assert log.update(first, "learning", 0.0) == [] and log.episodes == 0


def test_state_round_trip_keeps_records_and_rates():
    batch = _batch()
    log = EpisodeLog(window=3)
    log.update(batch, "exploiting", 0.0)
    fresh = EpisodeLog(window=3)
    fresh.load_state_dict(log.state_dict())
    assert fresh.records == log.records and fresh.rates() == log.rates()
