"""TransitionReplay on its own: ring order, validation messages, sampling, state round trips.

Small hand-made rows (row i holds the value i) so that every stored row can be checked by value;
the comparison with TorchRL's ReplayBuffer lives in test_update.py.
"""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from uav_torchrl.trainers.replay import TransitionReplay


def rows(start: int, n: int) -> TensorDict:
    """``n`` rows numbered from ``start``: obs = [i, -i] (float32), ("next", "reward") = [i] (int64)."""
    i = torch.arange(start, start + n)
    return TensorDict({"obs": torch.stack((i, -i), -1).float(),
                       ("next", "reward"): i.unsqueeze(-1)}, [n])


def ids(replay: TransitionReplay) -> list[int]:
    return replay[:]["next", "reward"].squeeze(-1).tolist()


def test_ring_overwrites_the_oldest_and_returns_the_rows_written():
    rb = TransitionReplay(5)
    assert len(rb) == 0
    assert rb.extend(rows(0, 3)).tolist() == [0, 1, 2]
    assert len(rb) == 3 and ids(rb) == [0, 1, 2]
    assert rb.extend(rows(3, 4)).tolist() == [3, 4, 0, 1]  # wraps
    assert len(rb) == 5 and ids(rb) == [5, 6, 2, 3, 4]
    assert rb._cursor == 2
    assert rb.extend(rows(7, 3)).tolist() == [2, 3, 4]
    assert ids(rb) == [5, 6, 7, 8, 9] and rb._cursor == 0
    torch.testing.assert_close(rb[:]["obs"], torch.tensor([[5.0, -5], [6, -6], [7, -7], [8, -8],
                                                           [9, -9]]))
    assert rb[1]["obs"].tolist() == [6.0, -6.0]


def test_a_batch_larger_than_capacity_keeps_its_last_rows():
    rb = TransitionReplay(4)
    rb.extend(rows(0, 1))
    out = rb.extend(rows(10, 6))  # 6 > 4: rows 12..15 kept, written from the cursor (1)
    assert out.tolist() == [1, 2, 3, 0]
    assert len(rb) == 4 and ids(rb) == [15, 12, 13, 14] and rb._cursor == 1
    exact = TransitionReplay(3)
    assert exact.extend(rows(0, 3)).tolist() == [0, 1, 2] and exact._cursor == 0


def test_a_multi_dim_batch_is_flattened_row_major_like_reshape():
    """A collector's ``[B, T]`` batch goes in as it is: the stored keys are flattened as
    ``reshape(-1)`` flattens them, and the entries not stored are never touched."""
    grid = rows(0, 6).reshape(2, 3)
    grid.set("not_stored", torch.zeros(2, 3, 5))
    flat, direct = TransitionReplay(4, keys=["obs", ("next", "reward")]), TransitionReplay(
        4, keys=["obs", ("next", "reward")])
    assert direct.extend(grid).tolist() == flat.extend(grid.reshape(-1)).tolist() == [0, 1, 2, 3]
    assert ids(direct) == ids(flat) == [2, 3, 4, 5]  # the last 4 of 6
    torch.testing.assert_close(direct[:]["obs"], flat[:]["obs"])
    assert direct._storage["obs"].shape == (4, 2)  # the batch dims are not part of a row
    three = TransitionReplay(3)  # larger than capacity: the last rows of the flattened batch
    three.extend(rows(0, 4).reshape(2, 2))
    assert ids(three) == [1, 2, 3]


def test_capacity_one_keeps_the_latest_row():
    rb = TransitionReplay(1)
    rb.extend(rows(0, 1))
    rb.extend(rows(4, 2))
    assert len(rb) == 1 and ids(rb) == [5]


def test_storage_is_allocated_from_the_first_batch():
    rb = TransitionReplay(6)
    assert rb.keys is None and rb.device is None
    rb.extend(rows(0, 2))
    assert sorted(map(str, rb.keys)) == sorted(map(str, ["obs", ("next", "reward")]))
    assert rb.device == torch.device("cpu")
    assert rb._storage["obs"].shape == (6, 2) and rb._storage["obs"].dtype == torch.float32
    assert rb._storage[("next", "reward")].shape == (6, 1)
    assert rb._storage[("next", "reward")].dtype == torch.int64
    assert (rb._storage["obs"][2:] == 0).all()  # preallocated with zeros
    # later batches are cast to the stored dtype
    more = TensorDict({"obs": torch.full((1, 2), 2.5, dtype=torch.float64),
                       ("next", "reward"): torch.tensor([[7]], dtype=torch.int32)}, [1])
    rb.extend(more)
    assert rb._storage["obs"].dtype == torch.float32 and rb[2]["obs"].tolist() == [2.5, 2.5]
    assert rb[2]["next", "reward"].dtype == torch.int64


def test_keys_select_entries_and_one_element_tuples_are_plain_keys():
    rb = TransitionReplay(4, keys=[("obs",), ("next", "reward")])
    assert rb.keys == ["obs", ("next", "reward")]
    rb.extend(rows(0, 2).set("extra", torch.zeros(2)))
    assert set(rb._storage) == {"obs", ("next", "reward")}
    with pytest.raises(KeyError, match=r"no entry 'obs' \(stored keys: \['obs', \('next', 'reward'\)\]\)"):
        TransitionReplay(4, keys=["obs", ("next", "reward")]).extend(rows(0, 2).exclude("obs"))
    with pytest.raises(KeyError, match=r"TransitionReplay\.extend: the batch has no entry 'obs'$|"
                                       r"the batch has no entry 'obs'\"?$"):
        rb.extend(rows(0, 2).exclude("obs"))


def test_bad_arguments_name_the_value():
    for bad in (0, -2, 2.5, True):
        with pytest.raises(ValueError, match=rf"capacity must be an integer >= 1, got {bad!r}$"):
            TransitionReplay(bad)
    assert TransitionReplay(3.0).capacity == 3 and type(TransitionReplay(3.0).capacity) is int
    for bad in (0, -1, True, False):
        with pytest.raises(ValueError, match=rf"batch_size must be >= 1 or None, got {bad!r}$"):
            TransitionReplay(4, batch_size=bad)
    assert TransitionReplay(4, batch_size=1).batch_size == 1
    assert TransitionReplay(4).batch_size is None
    rb = TransitionReplay(4)
    with pytest.raises(ValueError, match=r"expects a TensorDict with at least one batch dim, "
                                         r"got batch size \(\)$"):
        rb.extend(rows(0, 1)[0])
    with pytest.raises(RuntimeError, match=r"^cannot sample from an empty TransitionReplay$"):
        rb.sample_indices(2)
    rb.extend(rows(0, 2))
    with pytest.raises(ValueError, match=r"^TransitionReplay\.sample needs a batch_size "
                                         r"\(none set at construction\)$"):
        rb.sample()


def test_device_argument_and_default_generator():
    rb = TransitionReplay(4, device="cpu")
    assert rb.device == torch.device("cpu") and isinstance(rb.device, torch.device)
    assert rb.generator.device == torch.device("cpu")
    # the default generator is seeded with 0
    rb.extend(rows(0, 4))
    expected = torch.randint(0, 4, (50,), generator=torch.Generator().manual_seed(0))
    assert rb.sample_indices(50).tolist() == expected.tolist()
    # a given generator is used as is
    gen = torch.Generator().manual_seed(11)
    own = TransitionReplay(4, generator=gen)
    assert own.generator is gen


def test_sample_indices_cover_only_filled_rows_and_have_the_requested_shape():
    rb = TransitionReplay(100, generator=torch.Generator().manual_seed(1))
    rb.extend(rows(0, 3))
    idx = rb.sample_indices(400)
    assert idx.shape == (400,) and set(idx.tolist()) == {0, 1, 2}
    g = torch.Generator().manual_seed(1)
    torch.randint(0, 3, (400,), generator=g)
    assert rb.sample_indices(6).tolist() == torch.randint(0, 3, (6,), generator=g).tolist()
    two = rb.sample_indices(5, 2)
    assert two.shape == (2, 5) and two.tolist() == torch.randint(0, 3, (2, 5), generator=g).tolist()


def test_gather_and_sample():
    rb = TransitionReplay(8, batch_size=3, generator=torch.Generator().manual_seed(2))
    rb.extend(rows(0, 5))
    got = rb.gather(torch.tensor([4, 0]))
    assert set(got) == {"obs", ("next", "reward")}
    assert got["obs"].tolist() == [[4.0, -4.0], [0.0, 0.0]]
    only = rb.gather(torch.tensor([1]), keys=[("next", "reward")])
    assert list(only) == [("next", "reward")] and only[("next", "reward")].tolist() == [[1]]
    s = rb.sample()
    assert isinstance(s, TensorDict) and s.batch_size == torch.Size([3])
    assert s.device == torch.device("cpu")
    # each sampled row is a stored row, consistent across keys
    assert (s["obs"][:, 0] == s["next", "reward"][:, 0].float()).all()
    assert (s["obs"][:, 1] == -s["obs"][:, 0]).all()
    assert rb.sample(7).batch_size == torch.Size([7])  # the argument wins over the default


def test_state_round_trip_continues_exactly():
    rb = TransitionReplay(5, generator=torch.Generator().manual_seed(4))
    rb.extend(rows(0, 4))
    rb.extend(rows(4, 3))  # wrapped: cursor 2
    rb.sample_indices(3)
    state = rb.state_dict()
    assert state["capacity"] == 5 and state["cursor"] == 2 and state["len"] == 5
    assert sorted(map(str, state["keys"])) == sorted(map(str, ["obs", ("next", "reward")]))
    assert state["storage"]["next", "reward"].squeeze(-1).tolist() == [5, 6, 2, 3, 4]
    assert state["storage"].batch_size == torch.Size([5])
    back = TransitionReplay(5, generator=torch.Generator())
    back.load_state_dict(state)
    assert len(back) == 5 and back._cursor == 2 and ids(back) == [5, 6, 2, 3, 4]
    assert back.device == torch.device("cpu")
    assert back.sample_indices(20).tolist() == rb.sample_indices(20).tolist()
    back.extend(rows(20, 1))
    rb.extend(rows(20, 1))
    assert ids(back) == ids(rb) == [5, 6, 20, 3, 4]
    # the state is a copy: writing on after state_dict leaves it unchanged
    assert state["storage"]["next", "reward"].squeeze(-1).tolist() == [5, 6, 2, 3, 4]


def test_state_of_a_partly_filled_and_of_an_empty_buffer():
    rb = TransitionReplay(6)
    rb.extend(rows(0, 2))
    back = TransitionReplay(6)
    back.load_state_dict(rb.state_dict())
    assert len(back) == 2 and back._cursor == 2 and ids(back) == [0, 1]
    assert back._storage["obs"].shape == (6, 2)  # the whole capacity, not the saved rows
    back.extend(rows(2, 5))
    assert ids(back) == [6, 1, 2, 3, 4, 5]
    empty = TransitionReplay(6).state_dict()
    assert empty["storage"] is None and empty["keys"] is None
    assert empty["cursor"] == 0 and empty["len"] == 0
    fresh = TransitionReplay(6)
    fresh.extend(rows(0, 3))
    fresh.load_state_dict(empty)  # loading an empty state empties the buffer
    assert len(fresh) == 0 and fresh._storage == {} and fresh.keys is None
    fresh.extend(rows(9, 1))
    assert ids(fresh) == [9]
    keyed = TransitionReplay(6, keys=["obs"]).state_dict()
    assert keyed["keys"] == ["obs"] and keyed["storage"] is None
    k2 = TransitionReplay(6)
    k2.load_state_dict(keyed)
    assert k2.keys == ["obs"]


def test_load_refuses_another_capacity():
    state = TransitionReplay(5).state_dict()
    with pytest.raises(ValueError, match=r"the state holds capacity 5, this buffer has 4$"):
        TransitionReplay(4).load_state_dict(state)


def _torchrl_state(cap: int, n: int, wraps: int = 0) -> dict:
    rb = ReplayBuffer(storage=LazyTensorStorage(cap))
    rb.extend(rows(0, n))
    for _ in range(wraps):
        rb.extend(rows(100, 1))
    return rb.state_dict()


def test_loads_a_torchrl_lazy_tensor_storage_state():
    state = _torchrl_state(8, 5)
    rb = TransitionReplay(8)
    rb.load_state_dict(state)
    assert len(rb) == 5 and rb._cursor == 5 and ids(rb) == [0, 1, 2, 3, 4]
    assert rb[:]["obs"][:, 1].tolist() == [0.0, -1.0, -2.0, -3.0, -4.0]  # nested keys restored
    assert rb.device == torch.device("cpu")
    rb.extend(rows(5, 4))  # continues at TorchRL's cursor, wraps like it
    assert ids(rb) == [8, 1, 2, 3, 4, 5, 6, 7]
    # a TorchRL buffer that wrapped: its cursor, modulo this capacity
    wrapped = _torchrl_state(4, 4, wraps=1)
    rb2 = TransitionReplay(4)
    rb2.load_state_dict(wrapped)
    assert len(rb2) == 4 and rb2._cursor == 1 and ids(rb2) == [100, 1, 2, 3]
    # ... loaded into a larger ring: oldest first, the next rows after the newest
    rb3 = TransitionReplay(6)
    rb3.load_state_dict(wrapped)
    assert len(rb3) == 4 and rb3._cursor == 4 and ids(rb3) == [1, 2, 3, 100]
    rb3.extend(rows(50, 1))
    assert len(rb3) == 5 and ids(rb3) == [1, 2, 3, 100, 50]  # no unwritten row counted


def test_torchrl_state_too_large_or_empty():
    with pytest.raises(ValueError, match=r"the saved buffer holds 5 rows, this one has capacity 3$"):
        TransitionReplay(3).load_state_dict(_torchrl_state(8, 5))
    empty = ReplayBuffer(storage=LazyTensorStorage(4)).state_dict()
    rb = TransitionReplay(4)
    rb.extend(rows(0, 2))
    rb.load_state_dict(empty)
    assert len(rb) == 0 and rb._cursor == 0 and rb._storage == {}


def test_torchrl_state_without_writer_or_with_a_tensordict_storage():
    stored = TensorDict({"obs": torch.arange(6.0).reshape(3, 2),
                         "next": {"reward": torch.tensor([[7], [8], [9]])}}, [3])
    rb = TransitionReplay(5)
    rb.load_state_dict({"_storage": {"_storage": stored, "_len": 2}})
    assert len(rb) == 2 and rb._cursor == 2 and ids(rb) == [7, 8]  # cursor defaults to the length
    assert rb[:]["obs"].tolist() == [[0.0, 1.0], [2.0, 3.0]]
    rb2 = TransitionReplay(2)
    rb2.load_state_dict({"_storage": {"_storage": stored, "_len": 2}, "_writer": {"_cursor": 2}})
    assert rb2._cursor == 0  # modulo the capacity
    rb2.extend(rows(30, 1))
    assert ids(rb2) == [30, 8]
    rb3 = TransitionReplay(5)
    rb3.load_state_dict({"_storage": {"_storage": dict(stored.flatten_keys(".").items()), "_len": 3}})
    assert ids(rb3) == [7, 8, 9]


def test_repr():
    rb = TransitionReplay(3, keys=["obs"])
    assert repr(rb) == "TransitionReplay(capacity=3, len=0, keys=['obs'], device=None)"
    rb.extend(rows(0, 2))
    assert repr(rb) == "TransitionReplay(capacity=3, len=2, keys=['obs'], device=cpu)"


def test_storage_indices_and_views_live_on_the_given_device():
    # `meta` stands in for an accelerator on this CPU-only machine: any tensor left on the CPU
    # (storage, row indices, the copied rows) makes index_copy_ fail or shows in the devices
    meta = torch.device("meta")
    rb = TransitionReplay(4, device="meta", generator=torch.Generator(), batch_size=2)
    out = rb.extend(rows(0, 3))
    assert out.device == meta and rb.device == meta
    assert all(v.device == meta for v in rb._storage.values())
    assert rb[:].device == meta and rb[:]["obs"].device == meta
    assert rb.sample_indices(5).device == meta
    s = rb.sample()
    assert s.device == meta and s["obs"].device == meta
    assert rb.state_dict()["storage"].device == meta


def test_state_whose_rows_carry_no_device_loads_on_the_cpu():
    rb = TransitionReplay(4)
    rb.extend(rows(0, 3))
    state = rb.state_dict()
    state["storage"] = TensorDict(dict(state["storage"].items()), batch_size=[3])  # device None
    assert state["storage"].device is None
    back = TransitionReplay(4)
    back.load_state_dict(state)
    assert back.device == torch.device("cpu") and ids(back) == [0, 1, 2]


def test_torchrl_state_with_only_nested_keys_or_a_nested_key_first():
    # TorchRL flattens nested keys with "."; here every key (or the first one) is dotted
    only = ReplayBuffer(storage=LazyTensorStorage(4))
    only.extend(TensorDict({"next": {"reward": torch.arange(3).unsqueeze(-1)}}, [3]))
    rb = TransitionReplay(4)
    rb.load_state_dict(only.state_dict())
    assert rb.keys == [("next", "reward")] and ids(rb) == [0, 1, 2] and len(rb) == 3
    first = ReplayBuffer(storage=LazyTensorStorage(4))
    first.extend(TensorDict({"next": {"reward": torch.arange(3).unsqueeze(-1)},
                             "obs": torch.zeros(3, 2)}, [3]))
    assert next(iter(first.state_dict()["_storage"]["_storage"])) == "next.reward"
    rb2 = TransitionReplay(4)
    rb2.load_state_dict(first.state_dict())
    assert ids(rb2) == [0, 1, 2] and rb2[:]["obs"].shape == (3, 2)
    assert sorted(map(str, rb2.keys)) == sorted(map(str, ["obs", ("next", "reward")]))


def test_torchrl_storage_state_without_a_length_is_empty():
    rb = TransitionReplay(4)
    rb.extend(rows(0, 2))
    rb.load_state_dict({"_storage": {}})
    assert len(rb) == 0 and rb._cursor == 0 and rb._storage == {}


def test_device_defaults_to_the_first_batch_and_to_the_saved_rows():
    meta = torch.device("meta")
    rb = TransitionReplay(4)  # no device given: the batch's (meta) wins over the CPU default
    rb.extend(rows(0, 3).to(meta))
    assert rb.device == meta and rb._storage["obs"].device == meta
    state = rb.state_dict()
    back = TransitionReplay(4)  # no device given: the saved rows' device
    back.load_state_dict(state)
    assert back.device == meta and back._storage["obs"].device == meta and len(back) == 3


def test_last_rows_write_at_and_rows_written_across_the_wrap():
    rb = TransitionReplay(10)
    for start, n in [(0, 7), (7, 6), (13, 9)]:
        rb.extend(rows(start, n))
        for k in range(len(rb) + 1):
            got = rb.last_rows(k)["next", "reward"].squeeze(-1).tolist()
            assert got == list(range(rb.rows_written - k, rb.rows_written)), (start, k)
    assert rb.rows_written == 22
    rb.extend(rows(22, 25))  # more than the capacity: only the last 10 are written
    assert rb.rows_written == 32 and ids(rb) == [45, 46, 37, 38, 39, 40, 41, 42, 43, 44]
    with pytest.raises(ValueError, match="11 rows asked, 10 stored"):
        rb.last_rows(11)
    # rows kept elsewhere go back into their slots; cursor and length stay
    back = TransitionReplay(10)
    back.load_state_dict(rb.state_dict(rows=False))
    back.write_at(25, rb.last_rows(7))
    back.write_at(22, rb.last_rows(10)[:3])
    assert ids(back) == ids(rb) and back.rows_written == 32
    assert back.extend(rows(0, 1)).tolist() == rb.extend(rows(0, 1)).tolist() == [2]
    with pytest.raises(ValueError, match="do not fit"):
        back.write_at(0, rows(0, 11))


def test_state_of_an_older_buffer_without_a_write_count():
    rb = TransitionReplay(4)
    rb.extend(rows(0, 3))
    rb.extend(rows(3, 3))
    state = rb.state_dict()
    del state["written"]
    back = TransitionReplay(4)
    back.load_state_dict(state)
    assert back.rows_written == 6 and back.last_rows(4)["next", "reward"].squeeze(-1).tolist() == [2, 3, 4, 5]


def test_the_stream_layout_is_kept_while_every_batch_has_one_shape():
    """``stream_layout`` is ``(worlds, steps)`` of equal ``[B, T]`` batches (a ``[T]`` batch is one
    world), lost with a batch of another shape or one larger than the capacity, and carried by
    the state."""
    rb = TransitionReplay(50)
    assert rb.stream_layout is None
    rb.extend(rows(0, 6).reshape(3, 2))
    rb.extend(rows(6, 6).reshape(3, 2))
    assert rb.stream_layout == (3, 2)
    again = TransitionReplay(50)
    again.load_state_dict(rb.state_dict())
    assert again.stream_layout == (3, 2)
    rb.extend(rows(12, 6))  # [6]: one world of 6 steps, another stream
    assert rb.stream_layout is None
    again.load_state_dict(rb.state_dict())
    assert again.stream_layout is None
    single = TransitionReplay(50)
    single.extend(rows(0, 4))
    assert single.stream_layout == (1, 4)
    over = TransitionReplay(4)
    over.extend(rows(0, 6).reshape(3, 2))  # 6 rows into 4: the first two are gone
    assert over.stream_layout is None
