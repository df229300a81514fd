"""Shaped reward of paper eqs. (4)-(8) and terminal rewards, against hand computation."""

from __future__ import annotations

import math

import pytest
import torch

from uav_torchrl.envs import Outcome, Scenario, UAVWorldEnv
from uav_torchrl.envs.reward import heading_error, reward_terms, shaped_reward

F64 = torch.float64
MU = (0.3, 0.4, 0.15, 0.15)


def _env(threats=(), radii=(), start=(0.0, 0.0), target=(0.0, 150.0), heading=None, b=1, **kw):
    scenario = Scenario(threat_centers=[list(c) for c in threats], threat_radii=list(radii),
                        start=list(start), target=list(target), start_heading=heading)
    return UAVWorldEnv(batch_size=b, seed=0, scenario=scenario, **kw)


def _step(env, td, a_v, a_phi):
    b = env.num_worlds
    action = torch.tensor([a_v, a_phi], dtype=torch.float32).expand(b, 2).clone()
    return env.step(td.set("action", action))["next"]


def _hand_reward(prev, out, env, world=0) -> tuple[float, list[float]]:
    """Eqs. (4)-(8) computed in Python floats from two consecutive env outputs."""
    c = env.config
    px, py = prev["position"][world].tolist()
    x, y = out["position"][world].tolist()
    tx, ty = prev["target"][world].tolist()
    psi = out["heading"][world].item()
    v = out["speed"][world].item()
    d_pre = math.hypot(tx - px, ty - py)
    d_cur = math.hypot(tx - x, ty - y)
    bearing = math.atan2(ty - y, tx - x)
    dpsi = abs(math.remainder(bearing - psi, 2 * math.pi))
    half = math.radians(c.sensor_half_angle_deg)
    offsets = [-half + 2 * half * k / (c.num_rays - 1) for k in range(c.num_rays)]
    front = [r for r, o in zip(out["ranges"][world].tolist(), offsets)
             if abs(o) <= math.radians(c.front_half_angle_deg) + 1e-9]
    d_f = min(front + [c.sensor_range])
    r = [d_pre - d_cur, v / c.v_max * math.cos(dpsi), -dpsi / 4,
         v / c.v_max * (d_f / c.sensor_range - 1)]
    return sum(m * t for m, t in zip(c.reward_weights, r)), r


# -- the pure functions ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "pos,heading,target,expected",
    [
        ((0, 0), 0.0, (10, 0), 0.0),
        ((0, 0), math.pi / 2, (10, 0), math.pi / 2),
        ((0, 0), -math.pi / 2, (10, 0), math.pi / 2),
        ((0, 0), math.pi, (10, 0), math.pi),
        ((0, 0), -3 * math.pi / 4, (10, 0), 3 * math.pi / 4),
        ((0, 0), 3.0, (-10, -1.4), None),  # across the +-pi cut
        ((5, 5), 0.25, (15, 15), math.pi / 4 - 0.25),
        ((1, 1), 7.0, (1, 2), abs(math.remainder(math.pi / 2 - 7.0, 2 * math.pi))),  # unwrapped heading
    ],
)
def test_heading_error(pos, heading, target, expected):
    if expected is None:
        expected = abs(math.remainder(math.atan2(target[1] - pos[1], target[0] - pos[0]) - heading,
                                      2 * math.pi))
    got = heading_error(torch.tensor(pos, dtype=F64), torch.tensor(heading, dtype=F64),
                        torch.tensor(target, dtype=F64)).item()
    assert got == pytest.approx(expected, abs=1e-12)
    assert 0.0 <= got <= math.pi


def test_reward_terms_by_hand():
    t = lambda *v: torch.tensor(v, dtype=F64)  # noqa: E731
    terms = reward_terms(t(100.0, 50.0, 10.0), t(98.0, 51.0, 10.0), t(30.0, 45.0, 0.0),
                         t(0.5, 0.0, math.pi), t(20.0, 40.0, 0.0), 45.0, 40.0)
    expected = torch.tensor([
        [2.0, 30 / 45 * math.cos(0.5), -0.125, 30 / 45 * (20 / 40 - 1)],
        [-1.0, 1.0, 0.0, 0.0],  # full speed straight at the target, nothing ahead
        [0.0, 0.0, -math.pi / 4, 0.0],  # stopped, facing away, threat touching
    ], dtype=F64)
    torch.testing.assert_close(terms, expected, rtol=0, atol=1e-12)
    weights = torch.tensor(MU, dtype=F64)
    reward = shaped_reward(terms, weights)
    for i in range(3):
        assert reward[i].item() == pytest.approx(sum(m * e for m, e in zip(MU, expected[i].tolist())),
                                                 abs=1e-12)
    # signs of the paper: r_B >= 0 for |dpsi| <= pi/2, r_C <= 0, r_D <= 0
    assert (terms[:, 2] <= 0).all() and (terms[:, 3] <= 0).all()


def test_reward_functions_broadcast_over_any_batch_shape():
    """``[..., 4]`` terms: a [2, 3] batch of worlds gives, entry by entry, what each world
    gives alone (the terms stack and the weighted sum run over the last dim only)."""
    g = torch.Generator().manual_seed(0)
    args = [torch.rand(2, 3, generator=g, dtype=F64) * s for s in (100, 100, 45, math.pi, 40)]
    terms = reward_terms(*args, 45.0, 40.0)
    weights = torch.tensor(MU, dtype=F64)
    reward = shaped_reward(terms, weights)
    assert terms.shape == (2, 3, 4) and reward.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            alone = reward_terms(*[a[i, j] for a in args], 45.0, 40.0)
            torch.testing.assert_close(terms[i, j], alone, rtol=0, atol=0)
            assert reward[i, j].item() == pytest.approx(shaped_reward(alone, weights).item(),
                                                        abs=1e-12)


def test_default_weights_and_front_rays():
    env = UAVWorldEnv(batch_size=1, seed=0)
    assert env.config.reward_weights == MU
    assert sum(env.config.reward_weights) == pytest.approx(1.0)
    torch.testing.assert_close(env.params["reward_weights"], torch.tensor(MU))
    front = env.params["front_rays"]
    offsets = env.params["ray_offsets"]
    # 30 rays over +-45 deg: spacing 90/29 deg, so |offset| <= 15 deg keeps 10 rays
    assert int(front.sum()) == 10
    assert bool((offsets[front].abs() <= math.radians(15.0) + 1e-6).all())
    assert bool((offsets[~front].abs() > math.radians(15.0)).all())
    env = UAVWorldEnv(batch_size=1, seed=0, front_half_angle_deg=45.0)
    assert bool(env.params["front_rays"].all())


# -- in the env -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "case",
    ["open", "threat_ahead", "threat_to_the_side", "heading_off"],
)
def test_env_reward_matches_hand_computation(case):
    kw = dict(start=(0.0, 0.0), target=(0.0, 150.0), heading=math.pi / 2)
    if case == "threat_ahead":
        kw.update(threats=[(1.0, 30.0)], radii=[5.0])
    elif case == "threat_to_the_side":  # seen only by rays beyond +-15 deg
        kw.update(threats=[(-20.0, 20.0)], radii=[4.0])
    elif case == "heading_off":
        kw.update(heading=0.3, threats=[(25.0, 10.0)], radii=[6.0])
    env = _env(**kw)
    prev = env.reset()
    for k, (a_v, a_phi) in enumerate([(0.2, 0.0), (0.5, 0.3), (0.0, -0.6), (0.9, 1.0)]):
        out = _step(env, prev, a_v, a_phi)
        assert out["outcome"].item() == Outcome.RUNNING
        expected, terms = _hand_reward(prev, out, env)
        assert out["reward"].item() == pytest.approx(expected, rel=1e-5, abs=1e-5)
        front = out["ranges"][0][env.params["front_rays"]]
        if case == "threat_ahead":
            assert float(front.min()) < 40.0 and terms[3] < 0
        if case == "threat_to_the_side" and k == 0:
            assert float(out["ranges"].min()) < 40.0  # the threat is seen ...
            assert float(front.min()) == 40.0 and terms[3] == 0.0  # ... but not ahead: D_f = D_s
        prev = out


def test_world_step_returns_terms_consistent_with_reward():
    from uav_torchrl.envs.transition import Outputs, outputs
    from uav_torchrl.envs.world_step import world_step

    env = _env(threats=[(1.0, 30.0)], radii=[5.0], heading=math.pi / 2, b=2)
    prev = env.reset()
    z = torch.zeros(2)
    state, ranges, reward, terms = world_step(
        prev["state"], torch.tensor([0.2, 0.6]), torch.tensor([0.0, 0.5]), torch.zeros(2, 2), z,
        env.params, dt=0.1, substeps=4, fixed_speed=False, sense_border=True)
    torch.testing.assert_close(reward, shaped_reward(terms, env.params["reward_weights"]))
    out = outputs(state, ranges, env.params, dt=0.1, opt=Outputs())
    for w in range(2):
        _, hand = _hand_reward(prev, out, env, world=w)
        torch.testing.assert_close(terms[w].to(F64), torch.tensor(hand, dtype=F64), rtol=1e-5,
                                   atol=1e-5)


def test_custom_weights_are_used():
    w = (1.0, 0.0, 0.0, 0.0)  # reward = r_A = distance gained
    env = _env(heading=math.pi / 2, reward_weights=w, initial_speed=18.0)
    prev = env.reset()
    out = _step(env, prev, 0.6, 0.0)
    gained = math.dist(prev["position"][0].tolist(), (0, 150)) - math.dist(out["position"][0].tolist(),
                                                                           (0, 150))
    assert out["reward"].item() == pytest.approx(gained, rel=1e-4)
    assert gained == pytest.approx(1.8, rel=1e-4)


# -- terminal rewards --------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [10.0, 7.5])
def test_hit_reward(value):
    env = _env(start=(0.0, 0.0), target=(0.0, 11.5), heading=math.pi / 2, reward_hit=value)
    prev = env.reset()
    out = _step(env, prev, 0.0, 0.0)
    assert out["outcome"].item() == Outcome.HIT
    shaped, _ = _hand_reward(prev, out, env)
    assert out["reward"].item() == pytest.approx(shaped + value, rel=1e-5)


@pytest.mark.parametrize("value", [-10.0, -3.0])
def test_crash_reward(value):
    env = _env(threats=[(0.0, 12.0)], radii=[10.0], start=(0.0, 0.0), target=(0.0, 150.0),
               heading=math.pi / 2, reward_crash=value)
    prev = env.reset()
    out = _step(env, prev, 0.0, 0.0)  # 20 m/s -> ~2.5 m: inside the threat
    assert out["outcome"].item() == Outcome.CRASH
    shaped, _ = _hand_reward(prev, out, env)
    assert out["reward"].item() == pytest.approx(shaped + value, rel=1e-5)


@pytest.mark.parametrize("value", [0.0, -1.25])
def test_lost_reward(value):
    env = _env(heading=math.pi / 2, max_steps=3, reward_lost=value)
    prev = env.reset()
    for k in range(3):
        out = _step(env, prev, 0.5, 0.0)
        shaped, _ = _hand_reward(prev, out, env)
        terminal = value if k == 2 else 0.0
        assert out["reward"].item() == pytest.approx(shaped + terminal, rel=1e-5, abs=1e-6)
        prev = out
    assert out["outcome"].item() == Outcome.LOST
    assert out["truncated"].item() and not out["terminated"].item()


def test_front_distance_is_sensor_range_when_no_ray_is_in_front():
    """A front cone narrower than the ray spacing holds no ray: D_f = D_s, so r_D = 0 even
    with a threat straight ahead; the same world with the default cone pays for it."""
    reward = {}
    for half_angle in (0.0, 15.0):
        env = _env(threats=[(0.0, 30.0)], radii=[5.0], heading=math.pi / 2,
                   front_half_angle_deg=half_angle)
        prev = env.reset()
        out = _step(env, prev, 0.2, 0.0)
        assert out["outcome"].item() == Outcome.RUNNING
        assert float(out["ranges"].min()) < 30.0  # the central rays see the threat
        expected, terms = _hand_reward(prev, out, env)
        assert out["reward"].item() == pytest.approx(expected, rel=1e-5, abs=1e-6)
        reward[half_angle] = out["reward"].item()
        if half_angle == 0.0:
            assert int(env.params["front_rays"].sum()) == 0 and terms[3] == 0.0
        else:
            assert terms[3] < -0.1
    # the threat ahead costs mu_4 * |r_D| only when a ray defines D_f
    assert reward[0.0] - reward[15.0] == pytest.approx(-MU[3] * terms[3], rel=1e-4)
