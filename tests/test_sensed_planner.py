"""The planner that knows what the sensor knows (``uav_torchrl.planners.sensed``): the sensor
sees the first circle along each ray and nothing hidden, the planner plans without the threats
it has not seen, its memory lasts an episode, and knowing the world it is the MPPI planner."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from uav_torchrl.controllers import observation_heuristic
from uav_torchrl.envs import Outcome, UAVWorldConfig, deploy_from_seeds
from uav_torchrl.envs.lidar import ray_components, sensed_circles
from uav_torchrl.envs.params import world_params
from uav_torchrl.pipeline.flights import fly_policy
from uav_torchrl.planners import MPPIPlanner, PlannerConfigError, SensedPlanner, make_planner

WORLD = UAVWorldConfig(check_actions=False, compile_step=False)
SMALL = dict(samples=32, horizon=15, compile=False)


def _sensed(world, position, heading, centres, radii, border=True):
    p = world_params(world, "cpu")
    ux, uy = ray_components(torch.tensor(heading), p["ray_offsets"])
    return sensed_circles(torch.tensor(position), ux, uy, torch.tensor(centres),
                          torch.tensor(radii), p["sensor_range"], p["bounds"] if border else None)


def test_the_sensor_sees_the_first_circle_along_each_ray_and_nothing_hidden():
    """A hand-made scene (UAV at the origin heading +x; 30 rays over +-45 deg, 40 m)."""
    spacing = 90.0 / 29
    between = math.radians(-45 + 6.5 * spacing)  # half-way between two rays
    scene = {  # name: (centre, radius, seen)
        "ahead": ((20.0, 0.0), 5.0, True),
        "behind the one ahead": ((35.0, 0.0), 3.0, False),
        "abeam": ((0.0, 20.0), 5.0, False),
        "near the edge of the view": ((28.0, 24.0), 4.0, True),
        "just outside the view": ((10.0, -14.0), 2.0, False),
        "out of range": ((45.0, -10.0), 5.0, False),
        "between two rays": ((30 * math.cos(between), 30 * math.sin(between)), 0.3, False),
        "to the right": ((15.0, -12.0), 3.0, True),
    }
    centres = [[list(c) for c, _, _ in scene.values()]]
    radii = [[r for _, r, _ in scene.values()]]
    seen = _sensed(WORLD, [[0.0, 0.0]], [0.0], centres, radii)[0].tolist()
    assert dict(zip(scene, seen)) == {k: v[2] for k, v in scene.items()}
    # a circle that holds the UAV is seen (its rays read 0)
    assert _sensed(WORLD, [[0.0, 0.0]], [0.0], [[[1.0, 1.0]]], [[3.0]])[0].tolist() == [True]


def _marched(world, position, heading, centres, radii):
    """Oracle: walk each ray in 1 cm steps; the first point inside a circle (or outside the
    world) names what the ray sees."""
    offsets = np.radians(np.linspace(-world.sensor_half_angle_deg, world.sensor_half_angle_deg,
                                     world.num_rays))
    t = np.arange(0.0, world.sensor_range, 0.01)
    (x0, x1), (y0, y1) = world.x_range, world.y_range
    seen = np.zeros((len(position), len(radii[0])), dtype=bool)
    for b in range(len(position)):
        for a in heading[b] + offsets:
            px = position[b][0] + t * math.cos(a)
            py = position[b][1] + t * math.sin(a)
            inside = ((px[:, None] - centres[b][:, 0]) ** 2 + (py[:, None] - centres[b][:, 1]) ** 2
                      <= radii[b] ** 2)
            out = (px < x0) | (px > x1) | (py < y0) | (py > y1)
            stop = np.flatnonzero(inside.any(1) | out)
            if stop.size and not out[stop[0]]:
                seen[b, np.flatnonzero(inside[stop[0]])] = True
    return seen


def test_the_sensor_matches_rays_walked_point_by_point_on_random_worlds():
    rng = np.random.default_rng(5)
    b, m = 12, 40
    position = rng.uniform([-140, -190], [140, 190], (b, 2))
    heading = rng.uniform(-math.pi, math.pi, b)
    centres = position[:, None] + rng.uniform(-45, 45, (b, m, 2))
    radii = rng.uniform(1.0, 8.0, (b, m))
    got = _sensed(WORLD, position.tolist(), heading.tolist(), centres.tolist(), radii.tolist())
    want = _marched(WORLD, position, heading, centres, radii)
    assert want.sum() > 2 * b and (~want).sum() > 2 * b  # both kinds occur
    assert np.array_equal(got.numpy(), want), np.argwhere(got.numpy() != want)


def _state(seeds, world=WORLD):
    scen = deploy_from_seeds(seeds, world)
    return {k: scen[k].clone() for k in scen.keys()}


def test_the_planner_is_handed_only_the_threats_the_sensor_has_seen():
    state = _state(range(700, 704))
    planner = SensedPlanner(WORLD, SMALL, knowledge="sensor")
    handed = []
    planner.planner.act = lambda s: handed.append(s) or torch.zeros(4, 2)
    planner.act(state)
    seen = planner.sees(state)
    assert seen.any() and (~seen).any()
    got = handed[0]
    assert torch.equal(got["threat_centres"][seen], state["threat_centres"][seen])
    assert torch.equal(got["threat_velocities"][seen], state["threat_velocities"][seen])
    assert torch.equal(got["threat_radii"][seen], state["threat_radii"][seen])
    assert (got["threat_radii"][~seen] == 0).all() and (got["threat_velocities"][~seen] == 0).all()
    assert (got["threat_centres"][~seen] > 1000).all()  # parked outside the world
    for key in ("position", "heading", "speed", "target", "steps"):
        assert torch.equal(got[key], state[key])


@pytest.mark.parametrize("knowledge, kept", [("memory", True), ("sensor", False)])
def test_memory_keeps_what_was_seen_until_the_episode_restarts(knowledge, kept):
    """One threat straight ahead, then the UAV turned away from it, then a new episode."""
    state = _state(range(1))
    state["position"] = torch.tensor([[0.0, 0.0]])
    state["threat_centres"][0, :] = torch.tensor([140.0, 190.0])  # all in a far corner ...
    state["threat_centres"][0, 0] = torch.tensor([20.0, 0.0])  # ... but one ahead
    state["threat_radii"][0, 0] = 5.0
    planner = SensedPlanner(WORLD, SMALL, knowledge=knowledge)
    radius = lambda s: float(planner.known_state(s)["threat_radii"][0, 0])  # noqa: E731
    state["heading"], state["steps"] = torch.tensor([0.0]), torch.tensor([3])
    assert radius(state) == 5.0
    state["heading"], state["steps"] = torch.tensor([math.pi]), torch.tensor([4])
    assert radius(state) == (5.0 if kept else 0.0)
    state["steps"] = torch.tensor([0])  # a new episode, still turned away
    assert radius(state) == 0.0


def test_knowing_the_world_it_is_the_mppi_planner_action_for_action():
    state = _state(range(720, 724))
    assert type(make_planner(WORLD, SMALL)) is MPPIPlanner
    assert torch.equal(SensedPlanner(WORLD, SMALL, knowledge="world").act(state),
                       MPPIPlanner(WORLD, SMALL).act(state))
    assert not torch.equal(SensedPlanner(WORLD, SMALL, knowledge="sensor").act(state),
                           MPPIPlanner(WORLD, SMALL).act(state))


def test_the_sensed_planner_flies_better_than_the_controller():
    """It avoids what it sees: a planner that saw nothing would fly into the threats."""
    scen = deploy_from_seeds(range(200000, 200024), WORLD)
    hits = lambda p: int((fly_policy(p, WORLD, seed=7, scenarios=scen).outcome  # noqa: E731
                          == int(Outcome.HIT)).sum())
    controller = hits(observation_heuristic(WORLD))
    sensed = hits(SensedPlanner(WORLD, SMALL, knowledge="sensor"))
    assert sensed > controller and sensed >= 22, (sensed, controller)


def test_a_bad_knowledge_is_refused_by_name():
    with pytest.raises(PlannerConfigError, match="knowledge='everything'"):
        SensedPlanner(WORLD, SMALL, knowledge="everything")
    with pytest.raises(PlannerConfigError, match="knowledge='radar'"):
        make_planner(WORLD, SMALL, knowledge="radar")
