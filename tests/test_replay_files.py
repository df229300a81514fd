"""Replay rows in segment files: a checkpoint names them, each row reaches the disk once, a ring
that wraps after a checkpoint leaves that checkpoint's rows intact, damaged files are named."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from uav_torchrl.pipeline.replay_files import ReplayFiles
from uav_torchrl.pipeline.safe_files import CorruptFileError
from uav_torchrl.trainers import TransitionReplay

KEYS = ["obs", ("next", "done"), "action"]


def _batch(start: int, n: int) -> TensorDict:
    i = torch.arange(start, start + n)
    return TensorDict({"obs": torch.stack([i.float(), -i.float()], -1),
                       "next": {"done": (i % 3 == 0).unsqueeze(-1)},
                       "action": i.to(torch.int64)}, batch_size=[n])


def _buffer(capacity: int = 10) -> TransitionReplay:
    return TransitionReplay(capacity, keys=KEYS, generator=torch.Generator().manual_seed(5))


def _same(a: TransitionReplay, b: TransitionReplay) -> None:
    assert (len(a), a.rows_written) == (len(b), b.rows_written)
    assert (a[:] == b[:]).all()
    assert torch.equal(a.sample_indices(8), b.sample_indices(8))  # generator restored


def _restored(files: ReplayFiles, state: dict, capacity: int = 10) -> TransitionReplay:
    back = _buffer(capacity)
    ReplayFiles(files.directory).load(back, state)
    return back


def test_each_row_is_written_once_and_the_checkpoint_holds_no_rows(tmp_path):
    rb, files = _buffer(100), ReplayFiles(tmp_path)
    rb.extend(_batch(0, 30))
    s1 = files.save(rb)
    rb.extend(_batch(30, 20))
    s2 = files.save(rb)
    assert s1["storage"] is None and s2["storage"] is None
    assert [(s["first"], s["rows"]) for s in s2["segments"]] == [(0, 30), (30, 20)]
    assert files.save(rb)["segments"] == s2["segments"]  # nothing new: no new file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows-000000000000.bin",
                                                           "rows-000000000030.bin"]
    _same(_restored(files, s2, 100), rb)


def test_rows_overwritten_after_a_checkpoint_do_not_change_it(tmp_path):
    """The ring wraps after checkpoint 2 and writes rows checkpoint 3 never saves (a kill before
    it): checkpoints 1 and 2 (prev.pt and last.pt) still restore exactly what they saw."""
    rb, files = _buffer(), ReplayFiles(tmp_path)
    rb.extend(_batch(0, 7))
    s1 = files.save(rb)
    files.commit(s1)
    want1 = _restored(files, s1)
    rb.extend(_batch(7, 6))  # wraps: slots 0-2 (rows checkpoint 1 saw) are overwritten
    s2 = files.save(rb)
    files.commit(s2)
    want2 = _restored(files, s2)
    rb.extend(_batch(13, 9))  # after checkpoint 2, never saved
    files.save(rb)  # a segment written, its checkpoint never (killed before last.pt)
    _same(_restored(files, s2), want2)
    _same(_restored(files, s1), want1)  # prev.pt, used when last.pt is damaged
    assert want2.rows_written == 13 and torch.equal(want2[:]["action"],
                                                    torch.tensor([10, 11, 12, 3, 4, 5, 6, 7, 8, 9]))


def test_a_resumed_buffer_continues_as_the_uninterrupted_one(tmp_path):
    rb, files = _buffer(), ReplayFiles(tmp_path)
    rb.extend(_batch(0, 8))
    files.commit(state := files.save(rb))
    rb.extend(_batch(8, 25))  # more than the capacity since the checkpoint
    files.save(rb)  # killed after this segment, before its checkpoint
    back, again = _buffer(), ReplayFiles(tmp_path)
    again.load(back, state)
    ref = _buffer()
    ref.extend(_batch(0, 8))
    for b in (back, ref):
        b.extend(_batch(8, 25))
    s_back = again.save(back)
    assert s_back["segments"][-1]["file"] == "rows-000000000008.bin"  # the same name, rewritten
    again.commit(s_back)
    _same(_restored(again, s_back), ref)


def test_commit_keeps_the_previous_checkpoints_segments_and_deletes_the_rest(tmp_path):
    rb, files = _buffer(), ReplayFiles(tmp_path)
    states = []
    for start in range(0, 40, 6):
        rb.extend(_batch(start, 6))
        states.append(files.save(rb))
        files.commit(states[-1])
        (tmp_path / ".rows-000000000099.bin.abc.tmp").write_bytes(b"left by a killed write")
    named = {s["file"] for st in states[-2:] for s in st["segments"]}
    assert {p.name for p in tmp_path.iterdir()} == named | {".rows-000000000099.bin.abc.tmp"}
    files.commit(states[-1])
    assert {p.name for p in tmp_path.iterdir()} == named
    _same(_restored(files, states[-2]), _restored(files, states[-2]))
    assert len(named) <= 4  # about capacity rows plus two checkpoint intervals


@pytest.mark.parametrize("damage, message", [
    (lambda p: p.unlink(), "missing"),
    (lambda p: p.write_bytes(p.read_bytes()[:-5]), "truncated or damaged"),
    (lambda p: p.write_bytes(p.read_bytes()[:40] + bytes([p.read_bytes()[40] ^ 1]) + p.read_bytes()[41:]),
     "corrupt: its content does not match the SHA-256"),
])
def test_a_damaged_segment_is_refused_naming_the_file(tmp_path, damage, message):
    rb, files = _buffer(), ReplayFiles(tmp_path)
    rb.extend(_batch(0, 7))
    state = files.save(rb)
    seg = tmp_path / state["segments"][0]["file"]
    damage(seg)
    with pytest.raises(CorruptFileError, match=rf"^{seg}: {message}") as err:
        files.check(state)
    assert "\n" not in str(err.value)
    back = _buffer()
    with pytest.raises(CorruptFileError, match=str(seg)):
        ReplayFiles(tmp_path).load(back, state)
    assert len(back) == 0  # nothing loaded before every file was checked


def test_an_empty_buffer_saves_no_file(tmp_path):
    rb, files = _buffer(), ReplayFiles(tmp_path)
    state = files.save(rb)
    assert state["segments"] == [] and not list(tmp_path.iterdir())
    back = _buffer()
    ReplayFiles(tmp_path).load(back, state)
    assert len(back) == 0
