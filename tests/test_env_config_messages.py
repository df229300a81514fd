"""Every invalid world config or scenario value is refused with its exact one-line message
(field, value as given, why), and the values at each bound are accepted.

The expected messages are written out by hand here, not built from the code's own strings.
"""
from __future__ import annotations

import math

import pytest
from _messages import exact

from uav_torchrl.envs import Scenario, UAVWorldConfig, threats_for_density

REFUSED = [
    (dict(x_range=(0.0, float("nan"))), "x_range=(0.0, nan): expected two finite numbers (low, high)"),
    (dict(x_range=(0.0, 1.0, 2.0)), "x_range=(0.0, 1.0, 2.0): expected two finite numbers (low, high)"),
    (dict(y_range=(10.0, -10.0)), "y_range=(10.0, -10.0): low must not exceed high"),
    (dict(threat_speed_range=(6.0, 1.0)), "threat_speed_range=(6.0, 1.0): low must not exceed high"),
    (dict(x_range=(10.0, 10.0)), "x_range=(10.0, 10.0): the world must have a positive area"),
    (dict(y_range=(5.0, 5.0)), "y_range=(5.0, 5.0): the world must have a positive area"),
    (dict(observation_encoding="polar"), "observation_encoding='polar': expected one of ('paper', 'relative')"),
    (dict(threat_radius_range=(-5.0, 10.0)), "threat_radius_range=(-5.0, 10.0): radii must be >= 0"),
    (dict(threat_speed_range=(-1.0, 6.0)), "threat_speed_range=(-1.0, 6.0): speeds must be >= 0"),
    (dict(num_threats=-1), "num_threats=-1: expected an integer >= 0"),
    (dict(num_threats=2.0), "num_threats=2.0: expected an integer >= 0"),
    (dict(threat_density=0.0), "threat_density=0.0: a covered fraction must lie in (0, 1)"),
    (dict(threat_density=1.0), "threat_density=1.0: a covered fraction must lie in (0, 1)"),
    (dict(moving_fraction=1.2), "moving_fraction=1.2: expected a probability in [0, 1]"),
    (dict(moving_fraction=-0.1), "moving_fraction=-0.1: expected a probability in [0, 1]"),
    (dict(spawn_clearance=-1.0), "spawn_clearance=-1.0: expected a finite number >= 0"),
    (dict(sigma_psidot_deg=float("inf")), "sigma_psidot_deg=inf: expected a finite number >= 0"),
    (dict(reward_lost=float("nan")), "reward_lost=nan: expected a finite number >= 0"),
    (dict(v_max=0.0), "v_max=0.0: expected a finite number > 0"),
    (dict(discrete_speed=-1.0), "discrete_speed=-1.0: expected a finite number > 0"),
    (dict(dt=float("inf")), "dt=inf: expected a finite number > 0"),
    (dict(lambda_v=0.0), "lambda_v=0.0: a low-pass factor must lie in (0, 1]"),
    (dict(lambda_phi=1.5), "lambda_phi=1.5: a low-pass factor must lie in (0, 1]"),
    (dict(roll_limit_deg=90.0), "roll_limit_deg=90.0: the roll guard must lie in (0, 90) deg: "
                                "tan(90 deg) is singular"),
    (dict(roll_limit_deg=0.0), "roll_limit_deg=0.0: the roll guard must lie in (0, 90) deg: "
                               "tan(90 deg) is singular"),
    (dict(num_rays=0), "num_rays=0: expected an integer >= 1"),
    (dict(substeps=1.5), "substeps=1.5: expected an integer >= 1"),
    (dict(sensor_half_angle_deg=0.0), "sensor_half_angle_deg=0.0: expected an angle in (0, 180] deg"),
    (dict(sensor_half_angle_deg=180.5), "sensor_half_angle_deg=180.5: expected an angle in (0, 180] deg"),
    (dict(front_half_angle_deg=45.5), "front_half_angle_deg=45.5: expected an angle in "
                                      "[0, sensor_half_angle_deg]"),
    (dict(front_half_angle_deg=-1.0), "front_half_angle_deg=-1.0: expected an angle in "
                                      "[0, sensor_half_angle_deg]"),
    (dict(reward_weights=(0.3, 0.4, 0.3)), "reward_weights=(0.3, 0.4, 0.3): expected four finite "
                                           "weights mu_1..mu_4"),
    (dict(reward_weights=(0.3, 0.4, float("nan"), 0.1)), "reward_weights=(0.3, 0.4, nan, 0.1): "
                                                         "expected four finite weights mu_1..mu_4"),
    (dict(reward_hit=float("inf")), "reward_hit=inf: terminal rewards must be finite"),
    (dict(reward_crash=float("nan")), "reward_crash=nan: terminal rewards must be finite"),
    (dict(initial_speed=45.5), "initial_speed=45.5: must not exceed v_max=45.0"),
    (dict(min_speed=-1.0), "min_speed=-1.0: expected a speed in [0, v_max=45.0]"),
    (dict(min_speed=45.5), "min_speed=45.5: expected a speed in [0, v_max=45.0]"),
    (dict(discrete_speed=45.5), "discrete_speed=45.5: must not exceed v_max=45.0"),
    # the world is 300 x 400 m: a margin of 150 m leaves no width
    (dict(border_margin=150.0), "border_margin=150.0: leaves no room to deploy the UAV and the target"),
    # margin 20 m: the deployable box is 260 x 360 m, its diagonal 444.07 m
    (dict(min_start_target_distance=444.1), "min_start_target_distance=444.1: no two deployable "
                                            "points are that far apart"),
    # a 260 x 195 m deployable box: its diagonal is 325 m exactly, and "that far" is refused
    (dict(y_range=(-117.5, 117.5), min_start_target_distance=325.0),
     "min_start_target_distance=325.0: no two deployable points are that far apart"),
]


@pytest.mark.parametrize("overrides, message", REFUSED, ids=[m.split(":")[0] for _, m in REFUSED])
def test_invalid_value_gets_its_exact_message(overrides, message):
    with pytest.raises(ValueError, match=exact("UAVWorldConfig." + message)):
        UAVWorldConfig(**overrides)


ACCEPTED = [
    dict(threat_radius_range=(5.0, 5.0)), dict(threat_speed_range=(0.0, 0.0)),
    dict(threat_radius_range=(0.0, 10.0)), dict(num_threats=0),
    dict(threat_density=0.05), dict(moving_fraction=0.0), dict(moving_fraction=1.0),
    dict(spawn_clearance=0.0, sigma_xdot=0.0), dict(reward_lost=-5.0),
    dict(lambda_v=1.0, lambda_phi=1.0), dict(roll_limit_deg=89.9), dict(roll_limit_deg=0.5),
    dict(sensor_half_angle_deg=0.5, front_half_angle_deg=0.0), dict(num_rays=1, substeps=1),
    dict(max_steps=1), dict(sensor_half_angle_deg=180.0), dict(front_half_angle_deg=0.0),
    dict(front_half_angle_deg=45.0), dict(initial_speed=45.0), dict(min_speed=0.0),
    dict(min_speed=45.0), dict(discrete_speed=45.0), dict(border_margin=149.0, min_start_target_distance=1.0),
    dict(min_start_target_distance=444.0), dict(v_max=45, num_rays=30),  # an int for a float
]


@pytest.mark.parametrize("overrides", ACCEPTED, ids=[",".join(o) for o in ACCEPTED])
def test_values_at_the_bounds_are_accepted(overrides):
    config = UAVWorldConfig(**overrides)
    for name, value in overrides.items():
        assert getattr(config, name) == (tuple(value) if isinstance(value, tuple) else value)


WRONG_TYPE = [
    (dict(discrete_actions=1), "discrete_actions=1: expected a bool, got int"),
    (dict(compile_step="yes"), "compile_step='yes': expected a bool, got str"),
    (dict(num_rays="30"), "num_rays='30': expected an integer, got str"),
    (dict(max_steps=True), "max_steps=True: expected an integer, got bool"),
    (dict(v_max="45"), "v_max='45': expected a number, got str"),
    (dict(dt=False), "dt=False: expected a number, got bool"),
    (dict(threat_density="0.1"), "threat_density='0.1': expected a number or None, got str"),
    (dict(threat_density=True), "threat_density=True: expected a number or None, got bool"),
    (dict(x_range=("a", 1.0)), "x_range=('a', 1.0): expected a sequence of numbers"),
    (dict(reward_weights=5), "reward_weights=5: expected a sequence of numbers"),
]


@pytest.mark.parametrize("overrides, message", WRONG_TYPE, ids=[m.split(":")[0] for _, m in WRONG_TYPE])
def test_wrong_type_gets_its_exact_message(overrides, message):
    with pytest.raises(TypeError, match=exact("UAVWorldConfig." + message)):
        UAVWorldConfig(**overrides)


def test_unknown_field_lists_the_allowed_ones():
    allowed = sorted(f for f in UAVWorldConfig.__dataclass_fields__)
    with pytest.raises(TypeError, match=exact(f"unknown UAVWorldConfig field(s) ['bogus', 'zz']; "
                                               f"allowed: {allowed}")):
        UAVWorldConfig.from_overrides({"bogus": 1}, zz=2)


def test_threats_for_density_bounds_by_hand():
    # n = -area ln(1 - d) / (pi E[r^2]), E[r^2] = 1/3 for r ~ U(0, 1): 1e4 * 0.105361 / 1.047198
    assert threats_for_density(0.1, 1e4, (0.0, 1.0)) == 1006
    for bad in (0.0, 1.0):
        with pytest.raises(ValueError, match=exact(f"threat_density={bad!r}: a covered fraction "
                                                    "must lie in (0, 1)")):
            threats_for_density(bad, 1e4, (10.0, 20.0))
    with pytest.raises(ValueError, match=exact("threat_radius_range=(0.0, 0.0): radii must be > 0 "
                                                "to reach a density")):
        threats_for_density(0.1, 1e4, (0.0, 0.0))


_OK = dict(threat_centers=[[0.0, 0.0]], threat_radii=[10.0], start=[0.0, -100.0], target=[0.0, 100.0])
_WORLD = "x in (-150.0, 150.0), y in (-200.0, 200.0)"

SCENARIO_REFUSED = [
    (dict(threat_velocities=[[1.0, 0.0], [0.0, 1.0]]), "Scenario.threat_velocities must have shape (1, 2)"),
    (dict(threat_velocities=[[1.0, 0.0, 0.0]]), "Scenario.threat_velocities must have shape (1, 2)"),
    (dict(threat_centers=[[0.0, 0.0], [50.0, 0.0]]),
     "Scenario.threat_centers must have shape (1, 2), got [[0.0, 0.0], [50.0, 0.0]]"),
    (dict(threat_radii=[float("nan")]), "Scenario.threat_radii[0]=nan: radii must be finite and >= 0"),
    (dict(threat_centers=[[1e30, 0.0]]),
     "Scenario.threat_centers[0]=[1e+30, 0.0]: expected two finite numbers of float32 range"),
    (dict(threat_velocities=[[float("inf"), 0.0]]),
     "Scenario.threat_velocities[0]=[inf, 0.0]: expected two finite numbers of float32 range"),
    (dict(start=[0.0]), "Scenario.start=[0.0]: expected two finite coordinates"),
    (dict(target=[0.0, float("inf")]), "Scenario.target=[0.0, inf]: expected two finite coordinates"),
    (dict(start=[-150.0, 0.0]), f"Scenario.start=(-150.0, 0.0) lies outside the world {_WORLD}"),
    (dict(start=[150.0, 0.0]), f"Scenario.start=(150.0, 0.0) lies outside the world {_WORLD}"),
    (dict(target=[0.0, -200.0]), f"Scenario.target=(0.0, -200.0) lies outside the world {_WORLD}"),
    (dict(target=[0.0, 200.0]), f"Scenario.target=(0.0, 200.0) lies outside the world {_WORLD}"),
    (dict(start=[10.0, 0.0]),
     "Scenario.start=(10.0, 0.0) lies inside or on threat 0 (centre (0.0, 0.0), radius 10.0)"),
    (dict(start_heading=float("inf")), "Scenario.start_heading=inf: expected a finite angle (rad)"),
    (dict(start_speed=-1.0), "Scenario.start_speed=-1.0: expected [0, v_max]"),
    (dict(start_speed=45.5), "Scenario.start_speed=45.5: expected [0, v_max]"),
]


@pytest.mark.parametrize("change, message", SCENARIO_REFUSED,
                         ids=[m.split(" ")[0] for _, m in SCENARIO_REFUSED])
def test_invalid_scenario_gets_its_exact_message(change, message):
    with pytest.raises(ValueError, match=exact(message)):
        Scenario(**{**_OK, **change}).validate(UAVWorldConfig())


@pytest.mark.parametrize("change", [
    dict(threat_velocities=[[1.0, -2.0]]), dict(threat_radii=[0.0]), dict(threat_radii=[0.5]),
    dict(threat_centers=[[9.9e29, 0.0]]), dict(start=[-149.9, 0.0]), dict(target=[0.0, 199.9]),
    dict(start=[10.01, 0.0]), dict(start_speed=0.0), dict(start_speed=45.0),
    dict(start_heading=-math.pi),
], ids=lambda c: ",".join(c))
def test_scenario_values_at_the_bounds_are_accepted(change):
    Scenario(**{**_OK, **change}).validate(UAVWorldConfig())
