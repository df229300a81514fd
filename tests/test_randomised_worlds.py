"""Randomised worlds: each world draws its own threat density and moving share.

The oracle of the threat count is the closed form of ``threats_for_density`` evaluated here
with NumPy on the density range; the "a world of k slots is the world of its k distinct
threats" test flies both worlds through the env's own step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.envs.config import UAVWorldConfig
from uav_torchrl.envs.deploy import STATE_KEYS, deploy_random, deployment_draws
from uav_torchrl.pipeline.evaluator import ValidationWorlds
from uav_torchrl.pipeline.export import export_policy, load_policy
from uav_torchrl.pipeline.models import deterministic_actor
from uav_torchrl.pipeline.schema import NetworkConf

RANGE = (0.1, 0.5)


def _count(density: float, cfg: UAVWorldConfig) -> int:
    lo, hi = cfg.threat_radius_range
    mean_area = math.pi * (lo * lo + lo * hi + hi * hi) / 3
    return max(1, round(-cfg.world_area * math.log(1 - density) / mean_area))


def _distinct(state, i: int) -> int:
    discs = torch.cat([state["threat_centres"][i], state["threat_radii"][i, :, None],
                       state["threat_velocities"][i]], -1)
    return len({tuple(row) for row in discs.tolist()})


def test_each_world_holds_the_count_of_its_own_density():
    cfg = UAVWorldConfig(threat_density_range=RANGE, moving_fraction_range=(0.0, 1.0))
    worlds = deploy_random(512, cfg, torch.Generator().manual_seed(0), "cpu")
    assert worlds["threat_radii"].shape == (512, _count(RANGE[1], cfg))
    counts = np.array([_distinct(worlds, i) for i in range(512)])
    assert counts.min() >= _count(RANGE[0], cfg) and counts.max() <= _count(RANGE[1], cfg)
    # the mean count over d ~ U(0.1, 0.5), by quadrature of the closed form
    grid = np.linspace(*RANGE, 20001)
    expected = np.mean([_count(d, cfg) for d in grid])
    assert abs(counts.mean() - expected) < 3.0  # sd of the mean of 512 draws is ~1.2
    assert counts.min() <= _count(0.15, cfg) and counts.max() >= _count(0.45, cfg)


def test_the_moving_share_is_drawn_per_world():
    base = dict(threat_density_range=None, num_threats=40)
    still = deploy_random(64, UAVWorldConfig(**base, moving_fraction_range=(0.0, 0.0)),
                          torch.Generator().manual_seed(1), "cpu")
    moving = deploy_random(64, UAVWorldConfig(**base, moving_fraction_range=(1.0, 1.0)),
                           torch.Generator().manual_seed(1), "cpu")
    spread = deploy_random(256, UAVWorldConfig(**base, moving_fraction_range=(0.0, 1.0)),
                           torch.Generator().manual_seed(1), "cpu")
    assert float(still["threat_velocities"].abs().sum()) == 0.0
    assert bool((moving["threat_velocities"].norm(dim=-1) > 0).all())
    share = (spread["threat_velocities"].norm(dim=-1) > 0).float().mean(-1)
    assert float(share.min()) < 0.15 and float(share.max()) > 0.85  # per world, not one share


def test_a_world_with_repeated_slots_flies_as_the_world_of_its_distinct_threats():
    cfg = UAVWorldConfig(threat_density_range=RANGE, compile_step=False, output_kinematics=False)
    big = UAVWorldEnv(cfg, batch_size=4, seed=3)
    td = big.reset()
    state = td["state"]
    k = min(_distinct(state, i) for i in range(4))
    assert k < big.num_threats  # some slots repeat
    # the first k slots of each world are its own threats; keep world 0's k distinct ones
    i = int(np.argmin([_distinct(state, j) for j in range(4)]))
    own = TensorDict({key: state[key][i:i + 1].clone() for key in STATE_KEYS}, batch_size=[1])
    own["threat_centres"] = own["threat_centres"][:, :k]
    own["threat_velocities"] = own["threat_velocities"][:, :k]
    own["threat_radii"] = own["threat_radii"][:, :k]
    small = UAVWorldEnv(cfg.without_randomisation(), batch_size=1, scenarios=own, seed=0)
    full = UAVWorldEnv(cfg, batch_size=1, seed=0,
                       scenarios=TensorDict({key: state[key][i:i + 1].clone() for key in STATE_KEYS},
                                            batch_size=[1]))
    a, b = full.reset(), small.reset()
    gen = torch.Generator().manual_seed(5)
    for _ in range(60):
        action = torch.stack([torch.rand(1, generator=gen), 2 * torch.rand(1, generator=gen) - 1], -1)
        a["action"], b["action"] = action, action.clone()
        a, b = full.step(a)["next"], small.step(b)["next"]
        assert torch.equal(a["observation"], b["observation"])
        assert torch.equal(a["outcome"], b["outcome"]) and torch.equal(a["reward"], b["reward"])
        if bool(a["done"].any()):
            break


def test_the_per_world_draws_come_after_the_fixed_worlds_draws():
    # same slot count, same generator: every draw of the fixed world is drawn first and alike,
    # so a config without the ranges keeps its stream
    ranged = UAVWorldConfig(threat_density_range=RANGE, moving_fraction_range=(0.0, 1.0))
    fixed = UAVWorldConfig(num_threats=ranged.threat_count)
    a = deployment_draws(5, fixed, torch.Generator().manual_seed(7), "cpu")
    b = deployment_draws(5, ranged, torch.Generator().manual_seed(7), "cpu")
    assert set(b) - set(a) == {"density", "moving_share"}
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert UAVWorldConfig(threat_density_range=RANGE).without_randomisation() == UAVWorldConfig()


def test_validation_and_evaluation_worlds_are_the_fixed_world(tmp_path):
    cfg = UAVWorldConfig(threat_density_range=RANGE, moving_fraction_range=(0.0, 1.0),
                         observation_encoding="relative")
    assert ValidationWorlds(cfg, num_worlds=2, seed=0, noise_seed=0).world == cfg.without_randomisation()
    env = UAVWorldEnv(cfg, batch_size=1, seed=0)
    actor = deterministic_actor(cfg.observation_size, env.action_spec_unbatched, NetworkConf(), "cpu")
    path = export_policy(tmp_path / "policy.pt", actor, algorithm="td3", network=NetworkConf(),
                         world=cfg)
    _, world = load_policy(path)
    assert world == cfg.without_randomisation() and not world.randomised
    _, learnt = load_policy(path, world="learning")
    assert learnt.threat_density_range == RANGE


@pytest.mark.parametrize("fields, key", [
    (dict(threat_density_range=(0.5, 0.1)), "threat_density_range=(0.5, 0.1)"),
    (dict(threat_density_range=(0.0, 0.5)), "threat_density_range=(0.0, 0.5)"),
    (dict(threat_density_range=(0.1, 1.0)), "threat_density_range=(0.1, 1.0)"),
    (dict(threat_density_range=(0.2,)), "threat_density_range=(0.2,)"),
    (dict(moving_fraction_range=(-0.1, 0.5)), "moving_fraction_range=(-0.1, 0.5)"),
    (dict(threat_density=0.3, threat_density_range=RANGE), "threat_density_range=(0.1, 0.5)"),
])
def test_bad_ranges_are_one_line_errors_naming_the_field(fields, key):
    with pytest.raises(ValueError) as err:
        UAVWorldConfig(**fields)
    assert str(err.value).startswith(f"UAVWorldConfig.{key}") and "\n" not in str(err.value)


def test_a_range_that_is_not_numbers_is_a_type_error():
    with pytest.raises(TypeError, match=r"^UAVWorldConfig.moving_fraction_range='ab'"):
        UAVWorldConfig(moving_fraction_range="ab")


def _distinct_counts(state) -> list[int]:
    return [_distinct(state, i) for i in range(state["threat_radii"].shape[0])]


def test_fixed_deployments_deploy_the_fixed_world_in_the_same_slots():
    cfg = UAVWorldConfig(threat_density_range=RANGE, moving_fraction_range=(0.0, 1.0),
                         compile_step=False)
    env = UAVWorldEnv(cfg, batch_size=64, seed=2)
    before = env.reset()["state"]
    assert max(_distinct_counts(before)) > 24
    env.fix_deployments()
    env.fix_deployments()  # idempotent: no second redraw
    for _ in range(24):  # past the pool's refills (4 chunks of 256 worlds)
        state = env.reset()["state"]
        assert state["threat_radii"].shape == (64, env.num_threats)
        assert set(_distinct_counts(state)) == {cfg.num_threats}
    moving = (state["threat_velocities"][:, :24].norm(dim=-1) > 0).float().mean()
    assert abs(float(moving) - cfg.moving_fraction) < 0.06
    # a restored env deploys as the fixed one does
    other = UAVWorldEnv(cfg, batch_size=64, seed=9)
    other.load_state_dict(env.state_dict())
    for _ in range(24):
        a, b = env.reset()["state"], other.reset()["state"]
        assert all(torch.equal(a[k], b[k]) for k in STATE_KEYS)


def test_fixed_deployments_need_a_randomised_env():
    with pytest.raises(ValueError, match="only an env of random worlds with"):
        UAVWorldEnv(UAVWorldConfig(compile_step=False), batch_size=2, seed=0).fix_deployments()
    small = UAVWorldConfig(threat_density_range=(0.05, 0.05), compile_step=False)
    with pytest.raises(ValueError, match="fixed world's 24 threats do not fit the 8 slots"):
        UAVWorldEnv(small, batch_size=2, seed=0).fix_deployments()
