"""Flights on fresh worlds (`uav_torchrl.pipeline.flights`): paired worlds, outcomes, errors."""

from __future__ import annotations

import pytest
import torch

from uav_torchrl.controllers import heuristic_policy, random_policy
from uav_torchrl.envs import Outcome, UAVWorldConfig, UAVWorldEnv
from uav_torchrl.pipeline.flights import EXPLOITING_DISTURBANCE, fly_policy


@pytest.fixture(scope="module")
def world():
    return UAVWorldConfig()


def test_heuristic_controller_hits_most_worlds_and_random_does_not(world):
    env = UAVWorldEnv(world, batch_size=1, seed=0)
    good = fly_policy(heuristic_policy(env), world, num_worlds=100, seed=7)
    bad = fly_policy(random_policy(UAVWorldEnv(world, batch_size=100, seed=0)), world,
                     num_worlds=100, seed=7)
    assert good.rate("hit") >= 0.85
    assert bad.rate("hit") <= 0.2
    for r in (good, bad):
        assert sum(r.rates().values()) == pytest.approx(1.0)
        assert bool((r.outcome != int(Outcome.RUNNING)).all())
        assert bool((r.length >= 1).all()) and bool((r.length <= world.max_steps).all())
        assert torch.allclose(r.flight_time, r.length.float() * world.dt)


def test_same_seed_flies_the_same_worlds_and_disturbance_changes_them(world):
    env = UAVWorldEnv(world, batch_size=1, seed=0)
    pol = heuristic_policy(env)
    a = fly_policy(pol, world, num_worlds=32, seed=3)
    b = fly_policy(pol, world, num_worlds=32, seed=3)
    c = fly_policy(pol, world, num_worlds=32, seed=3, disturbance=EXPLOITING_DISTURBANCE)
    assert torch.equal(a.ret, b.ret) and torch.equal(a.outcome, b.outcome)
    assert not torch.equal(a.ret, c.ret)


def test_episode_return_is_the_sum_of_the_first_episode_rewards(world):
    env = UAVWorldEnv(world, batch_size=4, seed=5)
    pol = heuristic_policy(env)
    res = fly_policy(pol, world, num_worlds=4, seed=5)
    td = UAVWorldEnv(world, batch_size=4, seed=5).rollout(world.max_steps, pol,
                                                          break_when_any_done=False,
                                                          auto_reset=True)
    done = td["next", "done"].squeeze(-1)  # [B, T]
    first = done.float().argmax(-1)
    for i in range(4):
        expected = td["next", "reward"][i, : first[i] + 1].sum().double()
        assert float(res.ret[i]) == pytest.approx(float(expected), rel=1e-5, abs=1e-4)
        assert int(res.length[i]) == int(first[i]) + 1


@pytest.mark.parametrize("kw, match", [
    (dict(num_worlds=0), "num_worlds=0"),
    (dict(num_worlds=4, disturbance=(1.0, float("nan"), 0.0)), "disturbance="),
    (dict(num_worlds=4, disturbance=(1.0, -1.0, 0.0)), "disturbance="),
])
def test_bad_arguments_name_the_value(world, kw, match):
    env = UAVWorldEnv(world, batch_size=1, seed=0)
    with pytest.raises(ValueError, match=match):
        fly_policy(heuristic_policy(env), world, seed=0, **kw)
