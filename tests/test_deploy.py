"""The deployment functions on their own, on hand-made draws: every value checked by hand.

``place_worlds`` is pure (draws in, worlds out), so each rule of the deployment (first target
candidate far enough, first free threat candidate, radius 0 without one, which threats move and
how) is pinned on draws chosen to sit exactly on its bound. Ranges of 512 m keep every scaled
draw exact in float32.
"""
from __future__ import annotations

import math

import pytest
import torch

from uav_torchrl.envs import Scenario, UAVWorldConfig
from uav_torchrl.envs.deploy import (
    STATE_KEYS,
    _first_true,
    _state,
    deploy_from_seeds,
    deploy_random,
    deploy_scenario,
    deployment_draws,
    place_worlds,
    placement_constants,
    stack_scenarios,
)

R = 256.0  # half-extent of the hand-made world: u -> -256 + 512 u, exact for u = j / 512


def u(x: float) -> float:
    """The U(0, 1) draw that scales to ``x`` m in [-R, R]."""
    return (x + R) / (2 * R)


CONST = dict(start_low=torch.tensor([-R, -R]), start_high=torch.tensor([R, R]),
             world_low=torch.tensor([-R, -R]), world_high=torch.tensor([R, R]),
             min_start_target_distance=150.0, initial_speed=20.0, radius_range=(10.0, 10.0),
             spawn_clearance=5.0, moving_fraction=0.5, speed_range=(2.0, 6.0))


def draws(target_xy, threat_xy, moving, speed=0.5, heading=0.5) -> dict[str, torch.Tensor]:
    """One world starting at (0, 0): target candidates ``target_xy`` ``[c, 2]`` m, threat
    candidates ``threat_xy`` ``[k, c, 2]`` m, the moving draws ``[k]``."""
    t = torch.tensor([[[u(x), u(y)] for x, y in target_xy]])
    th = torch.tensor([[[[u(x), u(y)] for x, y in cands] for cands in threat_xy]])
    k = th.shape[1]
    return {"start": torch.tensor([[0.5, 0.5]]), "target_candidates": t,
            "heading": torch.tensor([0.75]), "radii": torch.zeros(1, k),
            "threat_candidates": th, "moving": torch.tensor([moving]),
            "threat_speed": torch.full((1, k), speed), "threat_heading": torch.full((1, k), heading)}


def test_first_true_picks_the_first_valid_else_the_best_fallback():
    valid = torch.tensor([[False, True, True], [False, False, False], [False, False, True]])
    score = torch.tensor([[0.0, 1.0, 2.0], [1.0, 5.0, 3.0], [10.0, 9.0, 0.0]])
    # row 2: the valid entry wins over fallback scores far above its own
    assert _first_true(valid, score).tolist() == [1, 1, 2]
    batched = _first_true(valid.expand(2, 3, 3), score.expand(2, 3, 3))  # any leading dims
    assert batched.tolist() == [[1, 1, 2]] * 2
    # along the last dim, whatever the others: [2 worlds, 2 threats, 3 candidates]
    assert _first_true(valid[:2].expand(2, 2, 3), score[:2].expand(2, 2, 3)).tolist() == [[1, 1]] * 2
    empty = _first_true(torch.zeros(4, 0, dtype=torch.bool), torch.zeros(4, 0))
    assert empty.dtype == torch.int64 and empty.tolist() == [0, 0, 0, 0]
    assert _first_true(torch.zeros(2, 3, 0, dtype=torch.bool), torch.zeros(2, 3, 0)).shape == (2, 3)


def test_state_by_hand_and_in_the_positions_dtype():
    position = torch.tensor([[0.0, 0.0], [3.0, 4.0]], dtype=torch.float64)
    heading = torch.tensor([math.pi / 3, -math.pi / 2], dtype=torch.float64)
    speed = torch.tensor([2.0, 10.0], dtype=torch.float64)
    target = torch.tensor([[6.0, 8.0], [3.0, 0.0]], dtype=torch.float64)
    s = _state(position, heading, speed, target, torch.zeros(2, 1, 2), torch.zeros(2, 1, 2),
               torch.ones(2, 1))
    assert set(s) == set(STATE_KEYS)
    torch.testing.assert_close(s["velocity"], torch.tensor([[1.0, math.sqrt(3.0)], [0.0, -10.0]],
                                                           dtype=torch.float64))
    assert s["dist_target"].tolist() == [10.0, 4.0]
    for key in ("roll", "path_length"):
        assert s[key].dtype == torch.float64 and s[key].tolist() == [0.0, 0.0]
    assert s["roll"] is not s["path_length"]  # two tensors: an in-place write to one is not both
    for key in ("steps", "outcome"):
        assert s[key].dtype == torch.int64 and s[key].tolist() == [0, 0]


def test_target_is_the_first_candidate_at_least_the_minimum_distance_away():
    # candidate 0 is 100 m away, 1 exactly 150 m (accepted: >=), 2 is 160 m
    d = draws([(100.0, 0.0), (0.0, -150.0), (160.0, 0.0)], [[(200.0, 200.0)]], [0.9])
    w = place_worlds(d, **CONST)
    assert w["position"].tolist() == [[0.0, 0.0]] and w["target"].tolist() == [[0.0, -150.0]]
    assert w["heading"].tolist() == [pytest.approx(math.pi / 2)]
    assert w["speed"].tolist() == [20.0]


def test_threat_takes_the_first_candidate_clear_of_start_and_target():
    # keep-out 10 + 5 = 15 m: a candidate exactly 15 m from the start, or from the target
    # (0, -150), is not clear (the disc grown by the clearance would touch it)
    d = draws([(0.0, -150.0)],
              [[(15.0, 0.0), (0.0, 16.0)],                # threat 0: candidate 1
               [(0.0, -135.0), (-100.0, 100.0)],          # threat 1: candidate 1
               [(0.0, 10.0), (0.0, -140.0)]],             # threat 2: none clear -> radius 0
              [0.2, 0.2, 0.2])
    w = place_worlds(d, **CONST)
    assert w["threat_centres"].tolist() == [[[0.0, 16.0], [-100.0, 100.0], [0.0, 10.0]]]
    assert w["threat_radii"].tolist() == [[10.0, 10.0, 0.0]]


def test_which_threats_move_and_with_what_velocity():
    # moving_fraction 0.5: a draw of exactly 0.5 stays still (< fraction moves)
    d = draws([(0.0, -150.0)], [[(100.0, 100.0)], [(-100.0, 100.0)], [(100.0, -100.0)]],
              [0.25, 0.5, 0.75], speed=0.25, heading=0.0)
    w = place_worlds(d, **CONST)
    # speed 2 + 4 * 0.25 = 3 m/s, heading -pi + 2 pi * 0 = -pi
    torch.testing.assert_close(w["threat_velocities"], torch.tensor([[[-3.0, 0.0], [0.0, 0.0],
                                                                      [0.0, 0.0]]]),
                               atol=1e-6, rtol=0)
    d = draws([(0.0, -150.0)], [[(100.0, 100.0)]], [0.0], speed=1.0, heading=2 / 3)
    v = place_worlds(d, **CONST)["threat_velocities"]  # 6 m/s at pi / 3
    torch.testing.assert_close(v, torch.tensor([[[3.0, 3.0 * math.sqrt(3.0)]]]), atol=1e-5, rtol=0)


def test_draws_have_one_value_per_world_threat_and_candidate():
    config = UAVWorldConfig(num_threats=4)
    d = deployment_draws(3, config, torch.Generator().manual_seed(0), "cpu")
    shapes = {k: tuple(v.shape) for k, v in d.items()}
    assert shapes == {"start": (3, 2), "target_candidates": (3, 64, 2), "heading": (3,),
                      "radii": (3, 4), "threat_candidates": (3, 4, 16, 2), "moving": (3, 4),
                      "threat_speed": (3, 4), "threat_heading": (3, 4)}
    assert all(v.device == torch.device("cpu") and v.dtype == torch.float32 for v in d.values())


def test_deploy_random_in_the_dtype_asked_and_through_the_place_given():
    config = UAVWorldConfig(num_threats=3)
    worlds = deploy_random(2, config, torch.Generator().manual_seed(1), "cpu", torch.float64)
    assert worlds.device == torch.device("cpu") and worlds.batch_size == (2,)
    for key in ("position", "target", "threat_centres", "threat_radii", "velocity"):
        assert worlds[key].dtype == torch.float64, key
    c = placement_constants(config, "cpu", torch.float64)
    assert c["start_low"].dtype == torch.float64 and c["start_low"].tolist() == [-130.0, -180.0]
    assert c["world_high"].tolist() == [150.0, 200.0]
    seen = []

    def place(d):
        seen.append(d)
        return place_worlds(d, **placement_constants(config, "cpu"))

    again = deploy_random(2, config, torch.Generator().manual_seed(1), "cpu", place=place)
    assert len(seen) == 1 and again["position"].dtype == torch.float32
    torch.testing.assert_close(again["position"], worlds["position"].float())


def test_deploy_scenario_by_hand():
    scenario = Scenario(threat_centers=[[50.0, 50.0], [-50.0, 50.0]], threat_radii=[5.0, 8.0],
                        threat_velocities=[[1.0, 2.0], [3.0, 4.0]], start=[10.0, 0.0],
                        target=[20.0, 10.0])
    w = deploy_scenario(3, scenario, UAVWorldConfig(), "cpu", torch.float64)
    assert w.device == torch.device("cpu") and w.batch_size == (3,)
    for key in ("position", "heading", "speed", "target", "threat_centres", "threat_velocities",
                "threat_radii"):
        assert w[key].dtype == torch.float64, key
    assert w["heading"].tolist() == [pytest.approx(math.pi / 4)] * 3  # towards the target
    assert w["threat_velocities"][0].tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert w["speed"].tolist() == [20.0] * 3
    still = deploy_scenario(1, Scenario(**{**scenario.__dict__, "threat_velocities": None}),
                            UAVWorldConfig(), "cpu", torch.float64)
    assert still["threat_velocities"].tolist() == [[[0.0, 0.0], [0.0, 0.0]]]
    assert still["threat_velocities"].dtype == torch.float64
    # a heading given beyond 2 pi is wrapped: 2.5 pi is pi / 2
    turned = deploy_scenario(1, Scenario(**{**scenario.__dict__, "start_heading": 2.5 * math.pi,
                                            "start_speed": 7.0}), UAVWorldConfig(), "cpu",
                             torch.float64)
    assert turned["heading"].tolist() == [pytest.approx(math.pi / 2)]
    assert turned["heading"].dtype == torch.float64
    assert turned["speed"].tolist() == [7.0]


def test_from_seeds_and_stacked_scenarios_keep_the_dtype_and_name_empty_input():
    config = UAVWorldConfig(num_threats=2)
    w = deploy_from_seeds(torch.tensor([3, 4]), config, "cpu", torch.float64)
    assert w.batch_size == (2,) and w["position"].dtype == torch.float64
    torch.testing.assert_close(w[1:]["position"], deploy_from_seeds([4], config, "cpu",
                                                                    torch.float64)["position"])
    with pytest.raises(ValueError, match=r"^deploy_from_seeds: expected at least one seed$"):
        deploy_from_seeds([], config)
    s = Scenario(threat_centers=[[50.0, 50.0]], threat_radii=[5.0], start=[0.0, 0.0],
                 target=[0.0, 100.0])
    stacked = stack_scenarios([s, s], config, dtype=torch.float64)
    assert stacked.batch_size == (2,) and stacked["target"].dtype == torch.float64
    assert stacked.device == torch.device("cpu")
    with pytest.raises(ValueError, match=r"^stack_scenarios: expected at least one Scenario$"):
        stack_scenarios([], config)
