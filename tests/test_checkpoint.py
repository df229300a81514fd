"""Safe files: weights-only loading, tagged conversion, digests, atomic rotation, fallback."""

from __future__ import annotations

import dataclasses
import enum
import logging
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import LazyStackedTensorDict, TensorDict

from uav_torchrl.pipeline import checkpoint as ck
from uav_torchrl.pipeline import safe_files as sf
from uav_torchrl.pipeline.checkpoint import (
    NoGoodCheckpointError,
    check_metrics_csv,
    load_latest_checkpoint,
    save_checkpoint,
)
from uav_torchrl.pipeline.export import load_policy
from uav_torchrl.pipeline.safe_files import (
    CorruptFileError,
    UnsafeFileError,
    from_plain,
    load_file,
    save_file,
    to_plain,
)


@sf.register_plain_type
@dataclasses.dataclass
class _Record:
    episode: int
    outcome: str


@sf.register_plain_type
class _Stage(str, enum.Enum):
    learning = "learning"


class _Payload:
    """A pickle whose unpickling calls ``open(marker, "w")``: code named by the file."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _malicious(path: Path, marker: Path, **extra) -> Path:
    torch.save({"format": "uav_torchrl.policy/1", "x": _Payload(marker), **extra}, path)
    return path


def _rich_payload() -> dict:
    nested = TensorDict({"a": torch.arange(6.0).reshape(3, 2),
                         "sub": TensorDict({"b": torch.ones(3, dtype=torch.bool)}, [3])}, [3])
    nested["label"] = "worlds"
    gen = torch.Generator().manual_seed(7)
    sd = torch.nn.Linear(2, 2).state_dict()
    return {
        "td": nested,
        "stack": LazyStackedTensorDict(TensorDict({"x": torch.zeros(2)}, []),
                                       TensorDict({"x": torch.ones(2)}, []), stack_dim=0),
        "gen": gen,
        "array": np.arange(4, dtype=np.int32),
        "npscalar": np.float64(2.5),
        "record": _Record(3, "hit"),
        "stage": _Stage.learning,
        "module": sd,
        "tuple": (1, 2.0, "three", None, torch.Size([2, 3])),
        "ints": {0: torch.tensor([1]), 1: [True, False]},
    }


def test_round_trip_rebuilds_every_tagged_type(tmp_path):
    payload = _rich_payload()
    path = save_file(tmp_path / "f.pt", payload, kind="test")
    # The file itself is only tensors and plain containers: torch's own weights-only loader reads it.
    raw = torch.load(path, weights_only=True)
    assert raw["kind"] == "test" and isinstance(raw["payload"]["td"], dict)
    back = load_file(path, kind="test")
    td = back["td"]
    assert isinstance(td, TensorDict) and td.batch_size == torch.Size([3])
    assert torch.equal(td["a"], payload["td"]["a"]) and torch.equal(td["sub", "b"], payload["td"]["sub", "b"])
    assert td["sub"].batch_size == torch.Size([3]) and td["label"] == "worlds"
    assert isinstance(back["stack"], LazyStackedTensorDict)
    assert torch.equal(back["stack"]["x"], torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
    assert isinstance(back["gen"], torch.Generator)
    assert torch.equal(torch.rand(3, generator=back["gen"]), torch.rand(3, generator=payload["gen"]))
    assert back["array"].dtype == np.int32 and back["array"].tolist() == [0, 1, 2, 3]
    assert isinstance(back["npscalar"], np.float64) and back["npscalar"] == pytest.approx(2.5)
    assert back["record"] == _Record(3, "hit") and back["stage"] is _Stage.learning
    assert isinstance(back["module"], OrderedDict) and back["module"]._metadata == payload["module"]._metadata
    assert back["tuple"] == payload["tuple"]
    assert torch.equal(back["ints"][0], torch.tensor([1])) and back["ints"][1] == [True, False]


def test_unstorable_object_is_named_at_save(tmp_path):
    @dataclasses.dataclass
    class Unregistered:
        x: int

    with pytest.raises(TypeError, match=r"payload\.learner\.state.*Unregistered.*register_plain_type"):
        to_plain({"learner": {"state": Unregistered(1)}})
    with pytest.raises(TypeError, match=r"payload\.obj: an object of type builtins.object"):
        save_file(tmp_path / "f.pt", {"obj": object()}, kind="test")
    assert not (tmp_path / "f.pt").exists()


def test_file_naming_an_unregistered_type_is_refused():
    node = {sf.TAG: "dataclass", "type": "os.system", "fields": {}}
    with pytest.raises(CorruptFileError, match="os.system"):
        from_plain({"x": node})


def test_malicious_policy_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = _malicious(tmp_path / "policy.pt", marker)
    with pytest.raises(UnsafeFileError) as err:
        load_policy(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: refused") and "open" in msg and "\n" not in msg
    assert not marker.exists()


def test_malicious_checkpoint_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    _malicious(tmp_path / ck.LAST, marker)
    with pytest.raises(NoGoodCheckpointError, match=r"last\.pt: refused.*prev\.pt: missing"):
        load_latest_checkpoint(tmp_path)
    assert not marker.exists()


def test_truncated_file_names_the_file_in_one_line(tmp_path):
    path = save_file(tmp_path / "policy.pt", {"w": torch.randn(1000)}, kind="test")
    data = path.read_bytes()
    for cut in (0, 10, len(data) // 2, len(data) - 1):
        path.write_bytes(data[:cut])
        with pytest.raises(CorruptFileError) as err:
            load_file(path, kind="test")
        assert str(err.value).startswith(f"{path}: truncated or corrupt") and "\n" not in str(err.value)


def test_flipped_bit_in_a_tensor_is_caught_by_the_digest(tmp_path):
    weights = torch.linspace(0, 1, 4096)
    path = save_file(tmp_path / "f.pt", {"w": weights}, kind="test")
    data = bytearray(path.read_bytes())
    offset = bytes(data).find(weights.numpy().tobytes()[:64])  # the tensor's stored bytes
    assert offset > 0
    data[offset + 1000] ^= 0x10
    path.write_bytes(bytes(data))
    # torch's own loader does not notice ...
    assert not torch.equal(torch.load(path, weights_only=True)["payload"]["w"], weights)
    # ... the digest does.
    with pytest.raises(CorruptFileError, match=r"f\.pt: corrupt: its content does not match"):
        load_file(path, kind="test")


def test_file_of_another_kind_is_refused(tmp_path):
    path = save_file(tmp_path / "f.pt", {"w": torch.ones(1)}, kind="policy")
    with pytest.raises(CorruptFileError, match="kind 'policy'.*expected a checkpoint file"):
        load_file(path, kind="checkpoint")
    torch.save({"w": torch.ones(1)}, tmp_path / "plain.pt")
    with pytest.raises(CorruptFileError, match="plain.pt: not a uav_torchrl checkpoint file"):
        load_file(tmp_path / "plain.pt", kind="checkpoint")


def test_legacy_policy_file_still_loads(tmp_path):
    from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
    from uav_torchrl.pipeline.models import deterministic_actor
    from uav_torchrl.pipeline.schema import NetworkConf

    world = UAVWorldConfig()
    actor = deterministic_actor(38, UAVWorldEnv(world, batch_size=1).action_spec_unbatched,
                                NetworkConf(), "cpu")
    legacy = {"format": "uav_torchrl.policy/1", "algorithm": "ddpg",
              "network": dataclasses.asdict(NetworkConf()) | {"activation": "relu"},
              "world": dataclasses.asdict(world), "state_dict": actor.state_dict()}
    torch.save(legacy, tmp_path / "old.pt")
    loaded, _ = load_policy(tmp_path / "old.pt")
    for k, v in actor.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k


def test_checkpoint_rotation_keeps_the_previous_one(tmp_path):
    save_checkpoint(tmp_path, {"n": 1})
    assert not (tmp_path / ck.PREV).exists()
    save_checkpoint(tmp_path, {"n": 2})
    save_checkpoint(tmp_path, {"n": 3})
    assert load_file(tmp_path / ck.LAST, kind="checkpoint") == {"n": 3}
    assert load_file(tmp_path / ck.PREV, kind="checkpoint") == {"n": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == [ck.LAST, ck.PREV]


def test_write_is_fsynced_before_the_rename_and_the_directory_after(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", "dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "file"))
        real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", Path(dst).name))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    save_checkpoint(tmp_path, {"n": 1})
    save_checkpoint(tmp_path, {"n": 2})
    assert events == [("fsync", "file"), ("replace", ck.LAST), ("fsync", "dir"),
                      ("fsync", "file"), ("replace", ck.PREV), ("replace", ck.LAST), ("fsync", "dir")]


def test_failed_write_leaves_both_checkpoints_intact(tmp_path, monkeypatch):
    save_checkpoint(tmp_path, {"n": 1})
    save_checkpoint(tmp_path, {"n": 2})
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real_save = torch.save

    def dies_half_way(obj, f, *a, **k):
        real_save(obj, f, *a, **k)
        f.truncate(f.tell() // 2)
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", dies_half_way)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(tmp_path, {"n": 3})
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_crash_between_renames_falls_back_to_prev(tmp_path, monkeypatch, caplog):
    save_checkpoint(tmp_path, {"n": 1})
    real_replace = os.replace
    calls = []

    def crash_on_second(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt  # stands for a kill after last.pt became prev.pt
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path, {"n": 2})
    monkeypatch.setattr(os, "replace", real_replace)
    with caplog.at_level(logging.WARNING, logger=ck.__name__):
        payload, used = load_latest_checkpoint(tmp_path)
    assert payload == {"n": 1} and used == tmp_path / ck.PREV
    assert "last.pt: missing; resuming from the previous checkpoint" in caplog.text


def test_corrupt_last_falls_back_to_prev_and_is_kept_aside(tmp_path, caplog):
    save_checkpoint(tmp_path, {"n": 1})
    save_checkpoint(tmp_path, {"n": 2})
    last = tmp_path / ck.LAST
    damaged = last.read_bytes()[:100]
    last.write_bytes(damaged)
    with caplog.at_level(logging.WARNING, logger=ck.__name__):
        payload, used = load_latest_checkpoint(tmp_path)
    assert payload == {"n": 1} and used.name == ck.PREV
    [line] = [r.getMessage() for r in caplog.records]
    assert f"{last}: truncated or corrupt" in line and "kept as last.pt.corrupt" in line
    assert (tmp_path / "last.pt.corrupt").read_bytes() == damaged
    # The next save must not rotate the damaged file into prev.pt.
    save_checkpoint(tmp_path, {"n": 3})
    assert load_file(tmp_path / ck.PREV, kind="checkpoint") == {"n": 1}


def test_no_good_checkpoint_names_both_files(tmp_path):
    save_checkpoint(tmp_path, {"n": 1})
    save_checkpoint(tmp_path, {"n": 2})
    for name in (ck.LAST, ck.PREV):
        (tmp_path / name).write_bytes(b"garbage")
    with pytest.raises(NoGoodCheckpointError) as err:
        load_latest_checkpoint(tmp_path)
    assert str(tmp_path / ck.LAST) in str(err.value) and str(tmp_path / ck.PREV) in str(err.value)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_latest_checkpoint(tmp_path / "empty")


FIELDS = ["episode", "outcome", "ret"]
RECORDS = [{"episode": 1, "outcome": "hit", "ret": 1.5}, {"episode": 2, "outcome": "crash", "ret": -0.25}]


def _csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, problem", [
    ("episode,outcome,ret\n1,hit,1.5\n2,crash,-0.25\n", None),
    ("episode,outcome,ret\n1,hit,1.5\n2,crash,-0.25\n3,lost,0.0\n", None),  # written after the checkpoint
    ("episode,outcome,ret\n1,hit,1.5\n2,crash,-0.2", "truncated: line 3 is not complete"),
    ("episode,outcome,ret\n1,hit,1.5\n", "holds 1 episodes, the checkpoint 2"),
    ("episode,outcome\n1,hit\n2,crash\n", "line 1 is not the header"),
    ("episode,outcome,ret\n1,hit,1.5\n2,hit,-0.25\n", "line 3 differs from the checkpoint's episode 2"),
    ("episode,outcome,ret\n1,hit,1.5\n2,crash,-0.25\n3,lost\n", "line 4 has 2 fields, expected 3"),
    ("", "empty"),
])
def test_metrics_csv_check(tmp_path, text, problem):
    path = _csv(tmp_path / "metrics.csv", text)
    found = check_metrics_csv(path, FIELDS, RECORDS)
    if problem is None:
        assert found is None
    else:
        assert found.startswith(f"{path}: ") and problem in found and "\n" not in found
