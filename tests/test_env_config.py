"""Config validation, threat density and random deployment."""

from __future__ import annotations

import math
import re

import pytest
import torch

from uav_torchrl.envs import Scenario, UAVWorldConfig, UAVWorldEnv, threats_for_density
from uav_torchrl.envs.deploy import STATE_KEYS, deploy_random, deploy_scenario


def test_defaults_follow_the_paper():
    c = UAVWorldConfig()
    assert (c.x_range[1] - c.x_range[0], c.y_range[1] - c.y_range[0]) == (300.0, 400.0)
    assert c.num_threats == 24 and c.threat_speed_range == (1.0, 6.0)
    assert c.v_max == 45.0 and c.phi_max == pytest.approx(math.pi / 2)
    assert c.sensor_range == 40.0 and c.sensor_half_angle_deg == 45.0 and c.num_rays == 30
    assert c.reward_weights == (0.3, 0.4, 0.15, 0.15)
    assert c.max_steps == 1000 and c.discrete_speed == 20.0
    assert c.world_area == 120000.0 and c.threat_count == 24
    assert c.roll_limit == pytest.approx(math.radians(80.0))


# -- validation --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "overrides,field",
    [
        (dict(threat_radius_range=(-5.0, 10.0)), "threat_radius_range"),
        (dict(threat_radius_range=(20.0, 10.0)), "threat_radius_range"),
        (dict(threat_density=0.0), "threat_density"),
        (dict(threat_density=1.0), "threat_density"),
        (dict(threat_density=-0.2), "threat_density"),
        (dict(threat_density=1.5), "threat_density"),
        (dict(num_threats=-1), "num_threats"),
        (dict(moving_fraction=1.2), "moving_fraction"),
        (dict(threat_speed_range=(-1.0, 6.0)), "threat_speed_range"),
        (dict(spawn_clearance=-1.0), "spawn_clearance"),
        (dict(v_max=0.0), "v_max"),
        (dict(sensor_range=-40.0), "sensor_range"),
        (dict(target_radius=-1.0), "target_radius"),
        (dict(dt=float("nan")), "dt"),
        (dict(lambda_v=0.0), "lambda_v"),
        (dict(lambda_phi=1.5), "lambda_phi"),
        (dict(roll_limit_deg=90.0), "roll_limit_deg"),
        (dict(num_rays=0), "num_rays"),
        (dict(max_steps=0), "max_steps"),
        (dict(substeps=1.5), "substeps"),
        (dict(sigma_xdot=-1.0), "sigma_xdot"),
        (dict(front_half_angle_deg=60.0), "front_half_angle_deg"),
        (dict(reward_weights=(0.3, 0.4, 0.3)), "reward_weights"),
        (dict(reward_hit=float("inf")), "reward_hit"),
        (dict(initial_speed=50.0), "initial_speed"),
        (dict(discrete_speed=60.0), "discrete_speed"),
        (dict(border_margin=160.0), "border_margin"),
        (dict(min_start_target_distance=1000.0), "min_start_target_distance"),
        (dict(x_range=(10.0, 10.0)), "x_range"),
    ],
)
def test_invalid_config_values_raise_naming_field_and_value(overrides, field):
    (name, value), = overrides.items()
    with pytest.raises(ValueError) as err:
        UAVWorldConfig(**overrides)
    msg = str(err.value)
    assert field in msg
    shown = tuple(float(v) for v in value) if isinstance(value, tuple) else value
    assert repr(shown) in msg or str(value) in msg
    # the env raises the same way
    with pytest.raises(ValueError, match=field):
        UAVWorldEnv(batch_size=1, **overrides)


def test_unknown_config_key_raises_naming_the_key():
    with pytest.raises(TypeError, match="num_threat_s"):
        UAVWorldEnv(batch_size=1, num_threat_s=3)
    with pytest.raises(TypeError, match="bogus"):
        UAVWorldConfig.from_overrides({"bogus": 1})


@pytest.mark.parametrize("bad", [0, -3, [2, 3], []])
def test_batch_size_below_one_raises(bad):
    with pytest.raises(ValueError, match=r"batch_size=" + re.escape(repr(bad))):
        UAVWorldEnv(batch_size=bad)


def test_config_from_overrides_and_mapping():
    base = UAVWorldConfig(num_threats=5)
    c = UAVWorldConfig.from_overrides(base, sensor_range=30.0)
    assert c.num_threats == 5 and c.sensor_range == 30.0 and base.sensor_range == 40.0
    env = UAVWorldEnv({"num_threats": 3, "x_range": [-100, 100]}, batch_size=2, seed=0)
    assert env.config.num_threats == 3 and env.config.x_range == (-100.0, 100.0)
    assert env.reset()["state", "threat_radii"].shape == (2, 3)
    # the env works on its own copy of the config, and set_disturbance changes neither
    env2 = UAVWorldEnv(base, batch_size=1, seed=0, sigma_ydot=0.5)
    env2.set_disturbance(1.0, 2.0, 3.0)
    assert base.sigma_xdot == 0.0 and env2.config.sigma_ydot == 0.5


def test_set_disturbance_validates():
    env = UAVWorldEnv(batch_size=1, seed=0)
    with pytest.raises(ValueError, match="sigma_ydot=-1"):
        env.set_disturbance(1.0, -1.0, 0.0)
    with pytest.raises(ValueError, match="sigma_psidot_deg=nan"):
        env.set_disturbance(1.0, 1.0, float("nan"))
    env.set_disturbance(10.0, 10.0, 5.0)
    assert env.disturbed
    torch.testing.assert_close(env.disturbance, torch.tensor([10.0, 10.0, math.radians(5.0)]))
    # the disturbances are env state: state_dict carries them to another env
    other = UAVWorldEnv(batch_size=1, seed=0)
    other.load_state_dict(env.state_dict())
    torch.testing.assert_close(other.disturbance, env.disturbance)
    env.set_disturbance(0.0, 0.0, 0.0)
    assert not env.disturbed


# -- scenario validation -----------------------------------------------------------------------------
_OK = dict(threat_centers=[[0.0, 0.0]], threat_radii=[10.0], start=[0.0, -100.0], target=[0.0, 100.0])


@pytest.mark.parametrize(
    "change,pattern",
    [
        (dict(start=[3.0, 4.0]), r"start=\(3.0, 4.0\).*inside or on threat 0"),
        (dict(target=[6.0, 8.0]), r"target=\(6.0, 8.0\).*inside or on threat 0"),  # on the edge
        (dict(start=[200.0, 0.0]), r"start=\(200.0, 0.0\).*outside the world"),
        (dict(target=[0.0, -250.0]), r"target=\(0.0, -250.0\).*outside the world"),
        (dict(start=[float("nan"), 0.0]), r"start=.*nan"),
        (dict(threat_radii=[-2.0]), r"threat_radii\[0\]=-2.0"),
        (dict(threat_centers=[[0.0, 0.0, 1.0]]), r"threat_centers"),
        (dict(threat_velocities=[[1.0]]), r"threat_velocities"),
        (dict(start_speed=99.0), r"start_speed=99.0"),
        (dict(start_heading=float("inf")), r"start_heading=inf"),
    ],
)
def test_bad_scenario_raises(change, pattern):
    scenario = Scenario(**{**_OK, **change})
    with pytest.raises(ValueError, match=pattern):
        UAVWorldEnv(batch_size=1, scenario=scenario)
    with pytest.raises(ValueError, match=pattern):
        deploy_scenario(1, scenario, UAVWorldConfig(), "cpu")


def test_scenario_from_mapping_and_replay():
    env = UAVWorldEnv(batch_size=3, seed=0, scenario=dict(_OK, start_heading=0.25, start_speed=12.0))
    a = env.reset()
    torch.testing.assert_close(a["position"], torch.tensor([[0.0, -100.0]]).expand(3, 2))
    torch.testing.assert_close(a["heading"], torch.full((3, 1), 0.25))
    torch.testing.assert_close(a["speed"], torch.full((3, 1), 12.0))
    b = env.reset()
    for key in ("observation", "position", "target", "ranges"):
        assert torch.equal(a[key], b[key])
    # headings are wrapped to [-pi, pi) like every other heading of the env
    env = UAVWorldEnv(batch_size=1, seed=0, scenario=dict(_OK, start_heading=4.0))
    td = env.reset()
    assert td["heading"].item() == pytest.approx(4.0 - 2 * math.pi, abs=1e-6)
    assert env.observation_spec["heading"].is_in(td["heading"])
    assert abs(td["observation"][0, 4].item()) <= 1.0
    # default heading: towards the target
    env = UAVWorldEnv(batch_size=1, seed=0, scenario=Scenario(**_OK))
    assert env.reset()["heading"].item() == pytest.approx(math.pi / 2)


# -- threat density ----------------------------------------------------------------------------------
def test_threats_for_density_formula():
    area, lo, hi = 120000.0, 10.0, 20.0
    mean_area = math.pi * (lo * lo + lo * hi + hi * hi) / 3
    for d in (0.1, 0.3, 0.5):
        n = threats_for_density(d, area, (lo, hi))
        assert n == round(-area * math.log(1 - d) / mean_area)
        assert 1 - math.exp(-n * mean_area / area) == pytest.approx(d, abs=mean_area / area)
    assert UAVWorldConfig(threat_density=0.3).threat_count == threats_for_density(0.3, area, (lo, hi))
    assert threats_for_density(1e-9, area, (lo, hi)) == 1
    with pytest.raises(ValueError, match="threat_density=1.0"):
        threats_for_density(1.0, area, (lo, hi))
    with pytest.raises(ValueError, match="threat_radius_range"):
        threats_for_density(0.3, area, (0.0, 0.0))


@pytest.mark.parametrize("density, count, measured", [(0.1, 17, 0.094), (0.3, 58, 0.287),
                                                     (0.5, 113, 0.480)])
def test_readme_density_figures(density, count, measured):
    """The counts and measured coverages docs/modelling-choices.md states for the default world."""
    cfg = UAVWorldConfig(threat_density=density)
    assert cfg.threat_count == count
    gen = torch.Generator().manual_seed(5)
    state = deploy_random(256, cfg, gen, "cpu")
    lo = torch.tensor([cfg.x_range[0], cfg.y_range[0]])
    hi = torch.tensor([cfg.x_range[1], cfg.y_range[1]])
    pts = lo + (hi - lo) * torch.rand(256, 4000, 2, generator=gen)
    d = torch.cdist(pts, state["threat_centres"])
    covered = (d <= state["threat_radii"].unsqueeze(1)).any(-1).float().mean().item()
    assert covered == pytest.approx(measured, abs=0.005)  # seeded; spread over worlds ~0.002


@pytest.mark.parametrize("density", [0.1, 0.3, 0.5])
def test_density_gives_covered_fraction(density):
    cfg = UAVWorldConfig(threat_density=density)
    gen = torch.Generator().manual_seed(int(density * 100))
    state = deploy_random(48, cfg, gen, "cpu")
    assert state["threat_radii"].shape == (48, cfg.threat_count)
    lo = torch.tensor([cfg.x_range[0], cfg.y_range[0]])
    hi = torch.tensor([cfg.x_range[1], cfg.y_range[1]])
    pts = lo + (hi - lo) * torch.rand(48, 3000, 2, generator=gen)
    d = torch.cdist(pts, state["threat_centres"])  # [B, P, M]
    covered = (d <= state["threat_radii"].unsqueeze(1)).any(-1).float().mean().item()
    # the Boolean-model count ignores border losses (~4% of the disc area for the defaults)
    assert covered == pytest.approx(density, abs=0.03)
    assert covered < density + 0.01  # border losses only ever reduce the coverage


# -- deployment ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [{}, dict(threat_density=0.5, spawn_clearance=5.0),
                                       dict(border_margin=40.0, min_start_target_distance=120.0)])
def test_random_deployment_constraints(overrides):
    cfg = UAVWorldConfig(**overrides)
    b = 2048
    s = deploy_random(b, cfg, torch.Generator().manual_seed(0), "cpu")
    assert set(s.keys()) == set(STATE_KEYS)
    (x0, x1), (y0, y1), m = cfg.x_range, cfg.y_range, cfg.border_margin
    for key in ("position", "target"):
        p = s[key]
        assert bool(((p[:, 0] >= x0 + m) & (p[:, 0] <= x1 - m)).all()), key
        assert bool(((p[:, 1] >= y0 + m) & (p[:, 1] <= y1 - m)).all()), key
        gap = torch.linalg.vector_norm(s["threat_centres"] - p.unsqueeze(1), dim=-1) - s["threat_radii"]
        assert float(gap.min()) > cfg.spawn_clearance, key  # never inside nor touching
    st = torch.linalg.vector_norm(s["target"] - s["position"], dim=-1)
    assert float(st.min()) >= cfg.min_start_target_distance
    torch.testing.assert_close(s["dist_target"], st)
    # threat centres inside the world, radii in range (or 0 for the improbable fallback)
    c, r = s["threat_centres"], s["threat_radii"]
    assert bool(((c[..., 0] >= x0) & (c[..., 0] <= x1) & (c[..., 1] >= y0) & (c[..., 1] <= y1)).all())
    lo, hi = cfg.threat_radius_range
    assert bool(((r >= lo) & (r <= hi)).all())
    # heading uniform in [-pi, pi), roll 0, speed initial_speed, counters zero
    assert float(s["heading"].min()) >= -math.pi and float(s["heading"].max()) < math.pi
    assert s["heading"].std().item() == pytest.approx(2 * math.pi / math.sqrt(12), rel=0.05)
    assert bool((s["roll"] == 0).all()) and bool((s["speed"] == cfg.initial_speed).all())
    assert bool((s["steps"] == 0).all()) and bool((s["outcome"] == 0).all())
    assert bool((s["path_length"] == 0).all())


def test_starts_and_targets_spread_over_the_world():
    cfg = UAVWorldConfig()
    s = deploy_random(2048, cfg, torch.Generator().manual_seed(1), "cpu")
    p = s["position"]
    # starts: uniform over the deployable rectangle 260 x 360
    assert p.mean(0).abs().max().item() < 10.0
    assert p[:, 0].std().item() == pytest.approx(260 / math.sqrt(12), rel=0.1)
    assert p[:, 1].std().item() == pytest.approx(360 / math.sqrt(12), rel=0.1)
    # targets: far from the start, so biased outwards, but reaching every corner of the rectangle
    t = s["target"]
    for sx in (-1, 1):
        for sy in (-1, 1):
            corner = torch.tensor([sx * 130.0, sy * 180.0])
            assert float(torch.linalg.vector_norm(t - corner, dim=-1).min()) < 15.0


def test_deployment_without_threats():
    env = UAVWorldEnv(batch_size=4, seed=0, num_threats=0)
    out = env.reset()
    assert out["state", "threat_centres"].shape == (4, 0, 2)
    out["action"] = torch.tensor([[0.5, 0.0]]).expand(4, 2)
    nxt = env.step(out)["next"]
    assert torch.isfinite(nxt["observation"]).all()


def test_env_reset_uses_random_deployment_per_world():
    env = UAVWorldEnv(batch_size=8, seed=0)
    a = env.reset()
    assert len({tuple(p) for p in a["position"].tolist()}) == 8
    b = env.reset()
    assert not torch.equal(a["position"], b["position"])

