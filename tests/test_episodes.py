"""EpisodeLog reads the env's StepCounter / RewardSum at the done steps of a batch;
metrics.csv written by it reads back typed (read_metrics_csv)."""
from __future__ import annotations

import csv
import math
import re

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TransformedEnv

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.envs.world_step import Outcome
from uav_torchrl.pipeline.episodes import EpisodeLog, EpisodeRecord, read_metrics_csv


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


# -- hand-built batches: exact records without an env ------------------------------------------
def _hand_batch(done, ret, length, outcome, path, time, worlds_first=True):
    """A collector-like batch from nested lists ``[B][T]`` (or ``[T]``) of the read entries."""
    done = torch.tensor(done, dtype=torch.bool)
    shape = done.shape
    return TensorDict({"next": {
        "done": done.unsqueeze(-1),
        "episode_reward": torch.tensor(ret, dtype=torch.float32).unsqueeze(-1),
        "step_count": torch.tensor(length, dtype=torch.int64).unsqueeze(-1),
        "outcome": torch.tensor(outcome, dtype=torch.int64).unsqueeze(-1),
        "path_length": torch.tensor(path, dtype=torch.float32),
        "flight_time": torch.tensor(time, dtype=torch.float32),
    }}, batch_size=shape)


H, C, L, R = int(Outcome.HIT), int(Outcome.CRASH), int(Outcome.LOST), int(Outcome.RUNNING)


def _two_world_batch():
    # world 0 ends at t=2 (hit); world 1 ends at t=0 (crash) and t=2 (lost)
    return _hand_batch(
        done=[[False, False, True], [True, False, True]],
        ret=[[0.5, 1.0, 1.5], [-1.25, 0.25, 2.75]],
        length=[[1, 2, 3], [4, 1, 2]],
        outcome=[[R, R, H], [C, R, L]],
        path=[[0.0, 1.0, 2.5], [8.0, 0.5, 3.0]],
        time=[[0.0, 0.1, 0.25], [0.75, 0.125, 0.5]],
    )


def test_hand_built_batch_gives_exact_records_in_time_then_world_order():
    log = EpisodeLog(window=10)
    got = log.update(_two_world_batch(), "exploring", 0.5)
    assert got == [
        EpisodeRecord(1, "exploring", "crash", -1.25, 4, 8.0, 0.75, 0.5, 1),
        EpisodeRecord(2, "exploring", "hit", 1.5, 3, 2.5, 0.25, 0.5, 0),
        EpisodeRecord(3, "exploring", "lost", 2.75, 2, 3.0, 0.5, 0.5, 1),
    ]
    assert log.records == got and log.episodes == 3
    assert all(type(r.length) is int and type(r.world) is int and type(r.epsilon) is float
               for r in got)
    assert log.rates() == {"hit": 1 / 3, "crash": 1 / 3, "lost": 1 / 3}
    # a second batch numbers on; a tensor epsilon becomes a float
    more = log.update(_two_world_batch(), "learning", torch.tensor(0.25))
    assert [r.episode for r in more] == [4, 5, 6]
    assert [r.stage for r in more] == ["learning"] * 3
    assert all(type(r.epsilon) is float and r.epsilon == 0.25 for r in more)


def test_flat_time_batch_reads_world_zero():
    batch = _hand_batch(done=[False, True, False, True], ret=[1.0, 2.0, 3.0, 4.5],
                        length=[1, 2, 1, 2], outcome=[R, L, R, H],
                        path=[0.5, 1.5, 0.25, 0.75], time=[0.1, 0.2, 0.1, 0.2])
    log = EpisodeLog()
    got = log.update(batch, "learning", 0.0)
    assert got == [EpisodeRecord(1, "learning", "lost", 2.0, 2, 1.5, pytest.approx(0.2), 0.0, 0),
                   EpisodeRecord(2, "learning", "hit", 4.5, 2, 0.75, pytest.approx(0.2), 0.0, 0)]
    assert log.update(batch[:1], "learning", 0.0) == []  # [T] batch without an ending


def test_window_is_validated_and_names_the_value():
    with pytest.raises(ValueError, match=r"trainer\.rate_window=0: expected an integer >= 1"):
        EpisodeLog(window=0)
    with pytest.raises(ValueError, match=r"rate_window=-3"):
        EpisodeLog(window=-3)
    log = EpisodeLog(window=1)  # the smallest window
    assert log.window == 1
    log2 = EpisodeLog(window=2.0)
    assert log2.window == 2 and type(log2.window) is int
    assert EpisodeLog().window == 500


def test_rates_empty_single_and_rolling():
    assert EpisodeLog().rates() == {"hit": 0.0, "crash": 0.0, "lost": 0.0}
    one = EpisodeLog(window=5)
    one.update(_hand_batch([[True]], [[1.0]], [[1]], [[H]], [[1.0]], [[0.1]]), "learning", 0.0)
    assert one.rates() == {"hit": 1.0, "crash": 0.0, "lost": 0.0}
    log = EpisodeLog(window=2)  # crash, hit, lost: the window keeps hit, lost
    log.update(_two_world_batch(), "learning", 0.0)
    assert log.rates() == {"hit": 0.5, "crash": 0.0, "lost": 0.5}
    assert log.episodes == 3  # records are not windowed


def test_state_dict_is_plain_and_reloads_into_a_smaller_window():
    log = EpisodeLog(window=7)
    log.update(_two_world_batch(), "learning", 0.5)
    state = log.state_dict()
    assert state["window"] == 7
    assert state["records"][0] == {"episode": 1, "stage": "learning", "outcome": "crash",
                                   "ret": -1.25, "length": 4, "path_length": 8.0,
                                   "flight_time": 0.75, "epsilon": 0.5, "world": 1}
    small = EpisodeLog(window=2)
    small.load_state_dict(state)
    assert small.records == log.records and small.window == 2
    assert small.rates() == {"hit": 0.5, "crash": 0.0, "lost": 0.5}  # the latest two
    # the reloaded window still rolls: one more crash pushes the hit out
    small.update(_hand_batch([[True]], [[1.0]], [[1]], [[C]], [[1.0]], [[0.1]]), "learning", 0.0)
    assert small.rates() == {"hit": 0.0, "crash": 0.5, "lost": 0.5}
    assert small.records[-1].episode == 4
    big = EpisodeLog(window=7)
    big.load_state_dict(state)
    assert big.rates() == log.rates()


def _csv_rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


HEADER = ["episode", "stage", "outcome", "ret", "length", "path_length", "flight_time",
          "epsilon", "world"]


def test_write_csv_replaces_the_file_atomically(tmp_path):
    log = EpisodeLog()
    log.update(_two_world_batch(), "learning", 0.5)
    path = tmp_path / "metrics.csv"
    path.write_text("stale\n")
    log.write_csv(path)
    rows = _csv_rows(path)
    assert rows[0] == HEADER
    assert rows[1:] == [["1", "learning", "crash", "-1.25", "4", "8.0", "0.75", "0.5", "1"],
                        ["2", "learning", "hit", "1.5", "3", "2.5", "0.25", "0.5", "0"],
                        ["3", "learning", "lost", "2.75", "2", "3.0", "0.5", "0.5", "1"]]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv"]  # no temp file left


def test_append_csv_writes_the_header_once(tmp_path):
    log = EpisodeLog()
    first = log.update(_two_world_batch(), "learning", 0.5)
    path = tmp_path / "metrics.csv"
    EpisodeLog.append_csv(path, first[:1])
    EpisodeLog.append_csv(path, first[1:])
    rows = _csv_rows(path)
    assert rows[0] == HEADER and HEADER not in rows[1:]
    assert [r[0] for r in rows[1:]] == ["1", "2", "3"]
    EpisodeLog.append_csv(path, [])
    assert _csv_rows(path) == rows


def test_lengths_beyond_float32_precision_stay_exact():
    # the host copy is float64: a float32 table would round 2**24 + 1 to 2**24
    big = 2**24 + 1
    log = EpisodeLog()
    (rec,) = log.update(_hand_batch([[False, True]], [[0.0, 1.0]], [[1, big]], [[R, H]],
                                    [[0.0, 1.0]], [[0.0, 1.0]]), "learning", 0.0)
    assert rec.length == big


# -- reading metrics.csv --------------------------------------------------------------------
def test_read_metrics_csv_returns_the_written_records_typed(tmp_path):
    log = EpisodeLog()
    log.update(_two_world_batch(), "learning", 0.5)
    path = tmp_path / "metrics.csv"
    log.write_csv(path)
    EpisodeLog.append_csv(path, log.update(_two_world_batch(), "exploiting", 0.25))
    got = read_metrics_csv(path)
    assert got == log.records and len(got) == 6
    assert [type(getattr(got[0], k)) for k in ("episode", "ret", "length", "epsilon", "world")] \
        == [int, float, int, float, int]
    assert [r.stage for r in got] == ["learning"] * 3 + ["exploiting"] * 3


def test_read_metrics_csv_reads_an_empty_epsilon_as_nan(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text(",".join(HEADER) + "\n1,learning,hit,2.5,7,3.0,0.7,,0\n")
    (rec,) = read_metrics_csv(path)
    assert math.isnan(rec.epsilon) and (rec.outcome, rec.ret, rec.length) == ("hit", 2.5, 7)


@pytest.mark.parametrize("text, match", [
    ("episode,stage,outcome,ret,length\n1,learning,hit,1.0,10\n",
     r"not a metrics.csv, no column path_length, flight_time, epsilon, world"),
    (",".join(HEADER) + "\n1,learning,hit,1.0,10,1,1,0,0\n2,learning,hit,x,10,1,1,0,0\n",
     r"line 3: ret='x' is not a float"),
    (",".join(HEADER) + "\n1,learning,hit,1.0,10,1,1,0,0\n2,learning,hit,1.0\n",
     r"line 3: the row ends before column length"),
    (",".join(HEADER) + "\n1,learning\n", r"line 2: the row ends before column outcome"),
    ("", r"not a metrics.csv"),
])
def test_read_metrics_csv_names_the_file_and_line_of_a_malformed_one(tmp_path, text, match):
    path = tmp_path / "metrics.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: .*{match}"):
        read_metrics_csv(path)


def test_read_metrics_csv_names_a_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=re.escape(str(tmp_path / "metrics.csv"))):
        read_metrics_csv(tmp_path / "metrics.csv")

