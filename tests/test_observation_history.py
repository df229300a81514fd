"""`observation_history=k`: the current frame of eq. (3) followed by the k - 1 frames before it."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv

#: small, crowded worlds: episodes end (crash or hit) within the rollout, so resets are covered
SMALL = dict(x_range=(-60.0, 60.0), y_range=(-60.0, 60.0), num_threats=6,
             min_start_target_distance=60.0, border_margin=10.0, compile_step=False)


def _stack_oracle(frames: torch.Tensor, nexts: torch.Tensor, starts: torch.Tensor,
                  k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The expected stacked observations (root and ``next``) from the one-frame env's
    ``frames`` and ``nexts`` [B, T, F]: frame t, then t - 1, ..., t - k + 1, where a frame
    before the episode's first repeats that first one; ``next`` at t is ``nexts[t]`` followed
    by frames t, t - 1, ... ``starts`` [B, T] bool marks an episode's first step. A plain loop,
    written apart from the env's code."""
    b, t_len, f = frames.shape
    root, nxt = torch.empty(b, t_len, k * f), torch.empty(b, t_len, k * f)
    for i in range(b):
        first = 0
        for t in range(t_len):
            if starts[i, t]:
                first = t
            for j in range(k):
                root[i, t, j * f:(j + 1) * f] = frames[i, max(t - j, first)]
                nxt[i, t, j * f:(j + 1) * f] = nexts[i, t] if j == 0 else frames[i, max(t - j + 1, first)]
    return root, nxt


@pytest.mark.parametrize("k", [2, 3])
def test_specs_and_sizes(k):
    env = UAVWorldEnv(batch_size=3, seed=0, observation_history=k, compile_step=False)
    check_env_specs(env)
    assert env.config.observation_size == k * 38 == env.observation_spec["observation"].shape[-1]
    assert env.observation_spec["state", "history"].shape == (3, k * 38)


def test_bad_history_is_refused_by_name():
    with pytest.raises(ValueError, match="observation_history=0"):
        UAVWorldConfig(observation_history=0)


@pytest.mark.parametrize("k", [2, 4])
def test_frames_stack_newest_first_across_automatic_resets(k):
    """Same seed and actions: the stacked env's observation is the one-frame env's observation
    stacked over time, restarted at every episode's first step (TorchRL's step_and_maybe_reset
    path, with worlds ending and restarting inside the rollout)."""
    world = UAVWorldConfig(**SMALL)
    one = UAVWorldEnv(world, batch_size=8, seed=5)
    many = UAVWorldEnv(dataclasses.replace(world, observation_history=k), batch_size=8, seed=5)
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand(60, 8, 2, generator=gen) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0])
    step = {"t": 0}

    def policy(td):
        td.set("action", actions[step["t"] % 60].clone())
        step["t"] += 1
        return td

    r1 = one.rollout(60, policy, break_when_any_done=False)
    step["t"] = 0
    rk = many.rollout(60, policy, break_when_any_done=False)
    starts = torch.zeros(8, 60, dtype=torch.bool)
    starts[:, 0] = True
    starts[:, 1:] = r1["next", "done"][:, :-1, 0]
    assert starts[:, 1:].any(), "no episode ended: the reset path is not covered"
    root, nxt = _stack_oracle(r1["observation"], r1["next", "observation"], starts, k)
    torch.testing.assert_close(rk["observation"], root, rtol=0, atol=0)
    torch.testing.assert_close(rk["next", "observation"], nxt, rtol=0, atol=0)


def test_set_state_keeps_the_history():
    env = UAVWorldEnv(batch_size=4, seed=1, observation_history=3, compile_step=False)
    td = env.reset()
    for _ in range(3):
        td = env.rand_step(td)["next"]
    again = env.reset(td.clone(), set_state=True)
    torch.testing.assert_close(again["observation"], td["observation"], rtol=0, atol=0)


def test_the_controller_reads_the_current_frame():
    """The hand-written controller decodes only the current frame: with a history it flies
    the same worlds the same way."""
    from uav_torchrl.controllers import observation_heuristic
    from uav_torchrl.pipeline.flights import fly_policy

    world = UAVWorldConfig(**SMALL)
    deep = dataclasses.replace(world, observation_history=3)
    a = fly_policy(observation_heuristic(world), world, num_worlds=16, seed=2)
    b = fly_policy(observation_heuristic(deep), deep, num_worlds=16, seed=2)
    assert torch.equal(a.outcome, b.outcome) and torch.equal(a.length, b.length)


def test_an_exported_policy_carries_its_history_into_the_evaluation(tmp_path):
    from uav_torchrl.evaluate.agents import EvalAgent
    from uav_torchrl.pipeline import load_policy
    from uav_torchrl.pipeline.export import export_policy
    from uav_torchrl.pipeline.models import deterministic_actor
    from uav_torchrl.pipeline.schema import NetworkConf

    world = UAVWorldConfig(observation_history=3)
    env = UAVWorldEnv(world, batch_size=1, seed=0, compile_step=False)
    actor = deterministic_actor(world.observation_size, env.action_spec_unbatched, NetworkConf())
    export_policy(tmp_path / "p.pt", actor, algorithm="td3", network=NetworkConf(), world=world)
    loaded, wcfg = load_policy(tmp_path / "p.pt")
    assert wcfg.observation_history == 3
    out = loaded(TensorDict({"observation": env.reset()["observation"]}, [1]))
    assert out["action"].shape == (1, 2)
    agent = EvalAgent("probe", 0, tmp_path / "p.pt")
    assert agent.world(UAVWorldConfig()).observation_history == 3


def test_the_stack_comes_from_the_state_not_from_the_observation_it_was_given():
    """An observation attack replaces ``observation`` before the step: the next stack is
    still built from the clean frames the state carries (no disturbances: the two steps'
    noise draws do not matter)."""
    env = UAVWorldEnv(batch_size=4, seed=3, observation_history=3, compile_step=False)
    action = torch.tensor([[0.5, 0.2]]).expand(4, 2).clone()
    td = env.step(env.reset().set("action", action))["next"]
    clean = env.step(td.clone().set("action", action))["next", "observation"]
    noise = torch.randn(td["observation"].shape, generator=torch.Generator().manual_seed(0))
    attacked = td.clone().set("observation", noise).set("action", action)
    torch.testing.assert_close(env.step(attacked)["next", "observation"], clean, rtol=0, atol=0)
    assert not torch.equal(clean[:, 38:76], noise[:, :38])


def test_set_state_refuses_a_stack_of_another_length():
    three = UAVWorldEnv(batch_size=2, seed=0, observation_history=3, compile_step=False)
    two = UAVWorldEnv(batch_size=2, seed=0, observation_history=2, compile_step=False)
    with pytest.raises(ValueError, match="3 observation frames"):
        three.reset(two.reset(), set_state=True)
