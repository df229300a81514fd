"""The planner that knows the world (``uav_torchrl.planners``): its rollouts are the env's own
steps, it is deterministic under its seed, it refuses bad settings by name, and it flies better
than the hand-written controller on a fixed set of worlds."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from uav_torchrl.controllers import observation_heuristic
from uav_torchrl.envs import Outcome, UAVWorldConfig, UAVWorldEnv, deploy_from_seeds
from uav_torchrl.envs.params import world_params
from uav_torchrl.pipeline.flights import fly_policy
from uav_torchrl.planners import MPPIPlanner, PlannerConfig, PlannerConfigError
from uav_torchrl.planners.mppi import rollout_step

WORLD = UAVWorldConfig(check_actions=False, compile_step=False)
SMALL = dict(samples=32, horizon=15, compile=False)


def _state(td) -> dict[str, torch.Tensor]:
    return {k: td["state"][k] for k in td["state"].keys()}


@pytest.mark.parametrize("sigmas,nominal", [((0.0, 0.0, 0.0), False), ((0.0, 0.0, 0.0), True),
                                            ((10.0, 10.0, 5.0), False)])
def test_a_planned_rollout_is_the_envs_own_step_bit_for_bit(sigmas, nominal):
    """K rollouts per world, threats shared ([n, 1]) and the UAV per rollout ([n, K]): rollout
    k of world i after t steps is world i stepped by the env with the same actions (and, in a
    disturbed world, under the env's own disturbance draws). ``nominal``: the planner's own
    nominal rollout, ``eta=None``, in the clean world."""
    n, k, h = 3, 4, 6
    world = dataclasses.replace(WORLD, sigma_xdot=sigmas[0], sigma_ydot=sigmas[1],
                                sigma_psidot_deg=sigmas[2])
    scen = deploy_from_seeds(range(500, 500 + n), world)
    g = torch.Generator().manual_seed(0)
    actions = torch.rand((n, k, h, 2), generator=g) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0])
    params = dict(world_params(world).items())
    # the env's draws: one [n, 3] standard normal per step from its noise generator
    probe = UAVWorldEnv(world, batch_size=n, scenarios=scen, seed=0)
    probe.reset()
    rng = torch.Generator().manual_seed(0)
    rng.set_state(probe.noise_rng.get_state())
    eta = [torch.randn((n, 3), generator=rng) * probe.disturbance for _ in range(h)]
    state = {key: scen[key].unsqueeze(1) for key in scen.keys()}
    score, alive = torch.zeros(n, k), torch.ones(n, k, dtype=torch.bool)
    far = torch.tensor(-math.inf)  # no margin: only the env's own crashes end a rollout
    planned = []
    for t in range(h):
        eta_t = None if nominal else eta[t].unsqueeze(1).expand(n, k, 3)
        state, score, alive = rollout_step(state, actions[:, :, t], eta_t, score, alive, far,
                                           torch.tensor(-1.0), torch.ones(n, 1), params,
                                           dt=world.dt, substeps=world.substeps)
        planned.append({key: v.expand(n, k, *v.shape[2:]) for key, v in state.items()})
    for j in range(k):
        env = UAVWorldEnv(world, batch_size=n, scenarios=scen, seed=0)
        td = env.reset()
        for t in range(h):
            td = env.step(td.set("action", actions[:, j, t]))["next"]
            for key in ("position", "heading", "roll", "speed", "velocity", "threat_centres",
                        "threat_velocities", "dist_target", "steps", "path_length", "outcome"):
                assert torch.equal(planned[t][key][:, j], td["state"][key]), (key, t, j)
    if any(sigmas):  # the draws moved the UAV: the check above saw them
        assert not torch.equal(eta[0], torch.zeros(n, 3))


def test_disturbance_draws_score_each_sequence_by_the_mean_over_its_own_draws():
    """With ``disturbance_draws`` every sequence is rolled out under sampled disturbances and
    keeps its own score: full speed and braking stay apart by their nominal progress (draws of
    one sequence mixed with another's would pull them together), and the draws move it."""
    disturbed = dataclasses.replace(WORLD, num_threats=0, sigma_xdot=10.0, sigma_ydot=10.0,
                                    sigma_psidot_deg=5.0)
    scen = deploy_from_seeds(range(3), disturbed)
    state = {key: scen[key].unsqueeze(1) for key in scen.keys()}
    to_target = state["target"] - state["position"]
    state["heading"] = torch.atan2(to_target[..., 1], to_target[..., 0])  # facing the target
    h = 15
    seqs = torch.zeros(3, 2, h, 2)
    seqs[:, 1, :, 0] = 1.0  # sequence 1 brakes, sequence 0 flies at full speed
    rows = torch.arange(3)
    scores = {}
    for draws in (0, 8):
        planner = MPPIPlanner(disturbed, dict(SMALL, horizon=h, cost_to_go="euclidean",
                                              disturbance_draws=draws, margin_sigmas=0.0))
        planner.act(_state(UAVWorldEnv(disturbed, batch_size=3, scenarios=scen, seed=0).reset()))
        scores[draws] = planner.score(state, seqs, rows)
    nominal, drawn = scores[0], scores[8]
    assert drawn.shape == nominal.shape == (3, 2)
    gap = nominal[:, 0] - nominal[:, 1]
    assert (gap > 20).all(), nominal  # full speed makes far more progress than braking
    assert torch.allclose(drawn[:, 0] - drawn[:, 1], gap, atol=5.0), (drawn, nominal)
    assert (drawn - nominal).abs().max() > 0.1, (drawn, nominal)  # the draws moved the UAV


def test_the_planner_is_deterministic_under_its_seed():
    scen = deploy_from_seeds(range(600, 604), WORLD)
    state = {k: scen[k] for k in scen.keys()}
    first = [MPPIPlanner(WORLD, dict(SMALL, seed=3)).act(state) for _ in range(2)]
    other = MPPIPlanner(WORLD, dict(SMALL, seed=4)).act(state)
    assert torch.equal(first[0], first[1])
    assert not torch.equal(first[0], other)


def test_the_planner_restarts_its_plan_with_the_episode():
    """Without sampling noise the candidates are the plan and the fixed sequences: a planner
    that flew some steps plans a fresh episode (steps == 0) as a new planner does, not from
    its stale plan."""
    still = dict(SMALL, noise_std=(0.0, 0.0))
    env = UAVWorldEnv(WORLD, batch_size=4, scenarios=deploy_from_seeds(range(610, 614), WORLD),
                      seed=0)
    planner = MPPIPlanner(WORLD, still)
    td = env.reset()
    for _ in range(5):
        td = env.step(planner(td))["next"]
    restarted = env.reset()
    assert torch.equal(planner(restarted.clone())["action"],
                       MPPIPlanner(WORLD, still)(restarted.clone())["action"])


def test_worlds_that_ended_are_not_planned():
    scen = deploy_from_seeds(range(620, 623), WORLD)
    state = {k: scen[k] for k in scen.keys()}
    state["outcome"] = torch.tensor([int(Outcome.RUNNING), int(Outcome.CRASH), int(Outcome.HIT)])
    planner = MPPIPlanner(WORLD, SMALL)
    action = planner.act(state)
    assert torch.equal(action[1:], torch.zeros(2, 2))  # their default plan, untouched
    assert not torch.equal(action[0], torch.zeros(2))


def test_the_planner_flies_better_than_the_controller():
    """On 24 fixed worlds the controller crashes in some; a planner whose rollouts or score
    were broken would not beat it."""
    scen = deploy_from_seeds(range(200000, 200024), WORLD)
    controller = fly_policy(observation_heuristic(WORLD), WORLD, seed=7, scenarios=scen)
    planner = fly_policy(MPPIPlanner(WORLD, SMALL), WORLD, seed=7, scenarios=scen)
    hits = lambda r: int((r.outcome == int(Outcome.HIT)).sum())  # noqa: E731
    assert hits(planner) > hits(controller), (hits(planner), hits(controller))
    assert hits(planner) >= 23, hits(planner)


def test_the_planners_margin_keeps_it_off_the_threats_under_disturbances():
    """With the disturbances it plans a margin for, it still hits most disturbed worlds."""
    disturbed = dataclasses.replace(WORLD, sigma_xdot=10.0, sigma_ydot=10.0, sigma_psidot_deg=5.0)
    scen = deploy_from_seeds(range(200000, 200016), WORLD)
    res = fly_policy(MPPIPlanner(disturbed, SMALL), WORLD, seed=7, scenarios=scen,
                     disturbance=(10.0, 10.0, 5.0))
    assert res.rate("hit") >= 14 / 16, res.rates()


@pytest.mark.parametrize("key, value", [("horizon", 0), ("samples", 0), ("iterations", -1),
                                        ("temperature", 0.0), ("margin", -1.0),
                                        ("noise_std", (0.1,)), ("cost_to_go", "astar"),
                                        ("samples", 2.5), ("disturbance_draws", -1)])
def test_bad_settings_are_refused_by_name(key, value):
    with pytest.raises(PlannerConfigError, match=rf"planner\.{key}="):
        PlannerConfig(**{key: value})


def test_unknown_settings_and_worlds_it_cannot_plan_in_are_refused():
    with pytest.raises(PlannerConfigError, match="unknown key 'horizn'"):
        MPPIPlanner(WORLD, {"horizn": 3})
    with pytest.raises(PlannerConfigError, match="discrete_actions"):
        MPPIPlanner(dataclasses.replace(WORLD, discrete_actions=True))
    scen = deploy_from_seeds(range(3), WORLD)
    state = {k: scen[k] for k in scen.keys() if k != "threat_velocities"}
    with pytest.raises(KeyError, match="threat_velocities"):
        MPPIPlanner(WORLD, SMALL).act(state)
