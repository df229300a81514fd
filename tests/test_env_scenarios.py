"""Per-world fixed scenarios (the same evaluation worlds for every agent) and opt-in keys."""

import re

import pytest
import torch

from uav_torchrl.envs import Outcome, Scenario, UAVWorldEnv
from uav_torchrl.envs.config import UAVWorldConfig
from uav_torchrl.envs.deploy import STATE_KEYS, deploy_from_seeds

WORLD = ("position", "heading", "target", "threat_centres", "threat_velocities", "threat_radii")


def test_world_from_seed_does_not_depend_on_the_others():
    cfg = UAVWorldConfig(num_threats=7)
    many = deploy_from_seeds([11, 12, 13, 14], cfg)
    one = deploy_from_seeds([13], cfg)
    assert many.batch_size == (4,)
    for key in STATE_KEYS:
        assert torch.equal(many[key][2], one[key][0]), key
    assert not torch.equal(many["position"][0], many["position"][1])


def test_env_flies_the_given_worlds_and_restarts_each_from_its_own():
    cfg = dict(num_threats=5, max_steps=8)
    worlds = deploy_from_seeds(range(100, 106), UAVWorldConfig(**cfg))
    env = UAVWorldEnv(batch_size=6, seed=0, scenarios=worlds, **cfg)
    td = env.reset()
    for key in WORLD:
        assert torch.equal(td["state", key], worlds[key]), key
    # a smaller batch of the first worlds flies the same first worlds
    small = UAVWorldEnv(batch_size=2, seed=9, scenarios=worlds[:2], **cfg).reset()
    for key in WORLD:
        assert torch.equal(small["state", key], worlds[key][:2]), key
    # after an auto-reset (every episode lost after 8 steps) each world restarts from its own
    a = torch.tensor([[0.9, 0.0]]).expand(6, 2)
    for _ in range(8):
        out, td = env.step_and_maybe_reset(td.set("action", a))
    assert out["next", "done"].all()
    for key in WORLD:
        assert torch.equal(td["state", key], worlds[key]), key
    assert (td["state", "steps"] == 0).all()
    # a partial reset of world 3 alone brings back world 3 (not the next row of some pool)
    for _ in range(3):
        out, td = env.step_and_maybe_reset(td.set("action", a))
    td = env.reset(td.set("_reset", torch.arange(6) == 3))
    assert torch.equal(td["state", "position"][3], worlds["position"][3])
    assert (td["state", "steps"] == torch.tensor([3, 3, 3, 0, 3, 3])).all()


def test_scenario_objects_per_world_and_bad_counts():
    s = [Scenario(threat_centers=[[50.0, 50.0]], threat_radii=[r], start=[0.0, 0.0],
                  target=[0.0, 150.0]) for r in (5.0, 10.0)]
    env = UAVWorldEnv(batch_size=2, seed=0, scenarios=s)
    assert env.reset()["state", "threat_radii"].tolist() == [[5.0], [10.0]]
    message = "UAVWorldEnv(scenarios=...): 2 scenarios for batch_size=3: give exactly one per world"
    with pytest.raises(ValueError, match=re.escape(message)):
        UAVWorldEnv(batch_size=3, seed=0, scenarios=s)
    odd = s + [Scenario(threat_centers=[], threat_radii=[], start=[0.0, 0.0], target=[0.0, 150.0])]
    with pytest.raises(ValueError, match=r"threat counts \[1, 1, 0\]"):
        UAVWorldEnv(batch_size=3, seed=0, scenarios=odd)
    with pytest.raises(ValueError, match="either scenario= .* or scenarios="):
        UAVWorldEnv(batch_size=2, seed=0, scenario=s[0], scenarios=s)


def test_opt_in_keys_are_off_by_default_and_consistent_when_on():
    plain = UAVWorldEnv(batch_size=4, seed=2).reset()
    for key in ("threat_centres", "front_distance", "reward_terms"):
        assert key not in plain.keys()
    env = UAVWorldEnv(batch_size=16, seed=2, num_threats=30, output_threats=True,
                      output_front_distance=True, output_reward_terms=True)
    td = env.reset()
    assert (td["reward_terms"] == 0).all()
    mu = torch.tensor(env.config.reward_weights)
    front = env.params["front_rays"]
    for _ in range(30):
        td["action"] = torch.tensor([[0.2, 0.3]]).expand(16, 2)
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        for key in ("threat_centres", "threat_velocities", "threat_radii"):
            assert torch.equal(nxt[key], nxt["state", key]), key
        d_f = nxt["ranges"][:, front].amin(-1, keepdim=True).clamp(max=env.config.sensor_range)
        assert torch.equal(nxt["front_distance"], d_f)
        o = nxt["outcome"]
        terminal = (torch.where(o == Outcome.HIT, env.config.reward_hit, 0.0)
                    + torch.where(o == Outcome.CRASH, env.config.reward_crash, 0.0))
        shaped = (nxt["reward_terms"] * mu).sum(-1, keepdim=True)
        torch.testing.assert_close(nxt["reward"], shaped + terminal, rtol=1e-5, atol=1e-5)
        # r_D = v / v_max (D_f / D_s - 1)
        torch.testing.assert_close(nxt["reward_terms"][:, 3:],
                                   nxt["speed"] / env.config.v_max * (d_f / 40.0 - 1.0))
    assert (nxt["front_distance"] < 40.0).any()
