"""n-step TD targets from the replay: windows against a per-world oracle, the objective's discount
against TorchRL's own estimator, and the refusals."""
from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from uav_torchrl.trainers import LossModuleObjective, TD3Objective, TransitionReplay, Update
from uav_torchrl.trainers.nstep import STEPS_KEY, n_step_batch

GAMMA = 0.9


def streams(worlds: int, steps: int, batches: int, seed: int = 0):
    """``batches`` collector batches ``[worlds, steps]`` and, independently, each world's
    transitions in time order (dicts): observation = 1000 b + t identifies a transition."""
    g = torch.Generator().manual_seed(seed)
    total = steps * batches
    reward = torch.randn(worlds, total, generator=g)
    terminated = torch.rand(worlds, total, generator=g) < 0.15
    truncated = ~terminated & (torch.rand(worlds, total, generator=g) < 0.1)
    ident = 1000.0 * torch.arange(worlds).unsqueeze(-1) + torch.arange(total)
    per_world = [[{"id": float(ident[b, t]), "reward": float(reward[b, t]),
                   "terminated": bool(terminated[b, t]), "truncated": bool(truncated[b, t])}
                  for t in range(total)] for b in range(worlds)]
    out = []
    for k in range(batches):
        sl = slice(k * steps, (k + 1) * steps)
        done = terminated[:, sl] | truncated[:, sl]
        out.append(TensorDict({
            "observation": ident[:, sl].unsqueeze(-1),
            ("next", "observation"): ident[:, sl].unsqueeze(-1) + 0.5,  # s_{t+1} of transition t
            ("next", "reward"): reward[:, sl].unsqueeze(-1),
            ("next", "terminated"): terminated[:, sl].unsqueeze(-1),
            ("next", "truncated"): truncated[:, sl].unsqueeze(-1),
            ("next", "done"): done.unsqueeze(-1),
        }, [worlds, steps]))
    return out, per_world


def oracle(per_world, ident: float, n: int, stored: int):
    """The n-step window of transition ``ident``, walking its world's list; the first
    ``stored`` transitions of each world are in the replay."""
    b, t = divmod(int(ident), 1000)
    seq = per_world[b]
    total, m = 0.0, 0
    for i in range(n):
        if t + i >= stored:
            break
        step = seq[t + i]
        total += GAMMA ** i * step["reward"]
        m += 1
        if step["terminated"] or step["truncated"]:
            break
    last = seq[t + m - 1]
    return total, last["id"] + 0.5, last["terminated"], m


@pytest.mark.parametrize("worlds, steps, capacity", [(3, 2, 20), (4, 1, 13), (1, 5, 17), (2, 3, 500)])
@pytest.mark.parametrize("n", [1, 2, 4])
def test_windows_equal_a_walk_along_each_world(worlds, steps, capacity, n):
    batches, per_world = streams(worlds, steps, batches=7)
    replay = TransitionReplay(capacity)
    for batch in batches:
        replay.extend(batch)
    assert replay.stream_layout == (worlds, steps)
    slots = torch.arange(len(replay))
    got = n_step_batch(replay, slots, n, GAMMA)
    stored = 7 * steps
    for i, ident in enumerate(got["observation"].squeeze(-1).tolist()):
        reward, next_obs, terminated, m = oracle(per_world, ident, n, stored)
        assert got[STEPS_KEY][i].item() == m, ident
        assert got["next", "reward"][i].item() == pytest.approx(reward, rel=1e-5, abs=1e-6), ident
        assert got["next", "observation"][i].item() == next_obs, ident
        assert got["next", "terminated"][i].item() == terminated, ident
    if n == 1:
        for k, v in replay.gather(slots).items():
            assert torch.equal(got[k], v), k


def test_the_window_survives_a_state_round_trip_without_rows():
    """A resumed buffer (state without rows, rows written back) draws the same windows."""
    batches, _ = streams(3, 2, batches=6)
    replay = TransitionReplay(16)
    for batch in batches:
        replay.extend(batch)
    again = TransitionReplay(16)
    again.load_state_dict(replay.state_dict(rows=False))
    again.write_at(replay.rows_written - len(replay), replay.last_rows(len(replay)))
    slots = torch.arange(len(replay))
    want, got = n_step_batch(replay, slots, 3, GAMMA), n_step_batch(again, slots, 3, GAMMA)
    assert again.stream_layout == (3, 2)
    for k in want:
        assert torch.equal(want[k], got[k]), k


def test_a_replay_of_mixed_batches_is_refused():
    batches, _ = streams(3, 2, batches=2)
    replay = TransitionReplay(50)
    replay.extend(batches[0])
    replay.extend(batches[1].reshape(-1))  # another shape: no world follows from the index
    assert replay.stream_layout is None
    with pytest.raises(ValueError, match="one \\[worlds, steps\\] shape"):
        n_step_batch(replay, torch.arange(4), 3, GAMMA)


def _td3():
    from test_update import agent_for, transitions  # the pipeline's TD3 agent and random rows

    agent, _ = agent_for("td3")
    data = transitions(64)
    data[STEPS_KEY] = torch.randint(1, 5, (64, 1))
    return agent, data


def test_the_objective_discounts_by_gamma_to_the_steps_as_torchrl_does():
    """The tensor-level TD3 critic loss on an n-step batch equals TorchRL's TD3Loss, whose TD(0)
    estimator reads ``steps_to_next_obs``; without the key the two disagree."""
    agent, data = _td3()
    stock, fast = LossModuleObjective(agent.loss), TD3Objective(agent.loss)
    torch.manual_seed(5)
    want = stock(data.clone(), policy=False)[1]["loss_qvalue"]
    torch.manual_seed(5)
    got = fast({k: data[k] for k in data.keys(True, True)}, policy=False)[1]["loss_qvalue"]
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    torch.manual_seed(5)
    one_step = fast({k: data[k] for k in data.keys(True, True) if k != STEPS_KEY},
                    policy=False)[1]["loss_qvalue"]
    assert not torch.allclose(one_step, want, rtol=1e-3)


def test_update_refuses_bad_n_steps_in_one_line():
    agent, _ = _td3()
    replay = TransitionReplay(10)
    with pytest.raises(ValueError, match=re.escape("n_steps=0: expected an integer >= 1")):
        Update.for_loss(agent.loss, agent.optimizers, source=replay, n_steps=0, gamma=GAMMA)
    with pytest.raises(ValueError, match="MultiStepTransform"):
        Update.for_loss(agent.loss, agent.optimizers, n_steps=3, gamma=GAMMA,
                        source=ReplayBuffer(storage=LazyTensorStorage(10)))
    with pytest.raises(ValueError, match="needs the discount gamma"):
        Update.for_loss(agent.loss, agent.optimizers, source=replay, n_steps=3)
