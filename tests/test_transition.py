"""The env's pure step and reset (``envs/transition.py``), called directly on small batches.

The env-level tests reach these functions only through ``UAVWorldEnv``; these pin each
contract of the pure functions on their own (action mapping, disturbance scaling, done flags,
optional outputs, the pool ring's slot order and cursor, the masked merge of auto-reset), so
a break names the function. Oracles are written here from the docstrings, not from the code.
"""

from __future__ import annotations

import math

import pytest
import torch

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.envs.deploy import STATE_KEYS, deploy_random
from uav_torchrl.envs.transition import Outputs, outputs, reset_worlds, step_and_reset_worlds, step_worlds
from uav_torchrl.envs.world_step import Outcome, front_distance, observe, sense, world_step

B = 4
KINEMATIC_KEYS = ("position", "velocity", "heading", "roll", "speed", "ranges", "target")
THREAT_KEYS = ("threat_centres", "threat_velocities", "threat_radii")


@pytest.fixture(scope="module")
def world():
    """(config, params, physics kwargs) of a default world, built once."""
    env = UAVWorldEnv(UAVWorldConfig(compile_step=False), batch_size=B)
    c = env.config
    physics = dict(dt=c.dt, substeps=c.substeps, discrete=False, sense_border=c.sense_border)
    return c, dict(env.params.items()), physics


def _states(config, n: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return dict(deploy_random(n, config, g, "cpu").items())


def _pool(config, params, n: int, seed: int) -> dict[str, torch.Tensor]:
    pool = _states(config, n, seed)
    pool["ranges"] = sense(pool, params, config.sense_border)
    # mark every pool row so that a row read from slot k is recognisable
    pool["path_length"] = torch.arange(n, dtype=torch.float32) + 1000.0
    return pool


def _same(a, b) -> None:
    """Bit-equal nested dicts of tensors (assert_close also checks the key sets)."""
    torch.testing.assert_close(a, b, rtol=0, atol=0)


# -- step_worlds --------------------------------------------------------------------------

def test_continuous_actions_are_clipped_to_the_action_box(world):
    c, params, physics = world
    state = _states(c, B, 0)
    noise = torch.zeros(B, 3)
    wild = torch.tensor([[-3.0, 7.0], [2.5, -9.0], [0.3, 0.2], [1.0, -1.0]])
    inside = torch.tensor([[0.0, 1.0], [1.0, -1.0], [0.3, 0.2], [1.0, -1.0]])
    got = step_worlds(state, wild, noise, torch.zeros(3), params, opt=Outputs(), **physics)
    want = step_worlds(state, inside, noise, torch.zeros(3), params, opt=Outputs(), **physics)
    _same(got, want)
    # and the clipped action is what world_step receives, channel by channel
    nxt, *_ = world_step(state, inside[:, 0], inside[:, 1], torch.zeros(B, 2), torch.zeros(B),
                         params, dt=physics["dt"], substeps=physics["substeps"],
                         fixed_speed=False, sense_border=physics["sense_border"])
    _same(got["state"], nxt)


def test_a_float64_action_is_stepped_as_float32(world):
    c, params, physics = world
    state = _states(c, B, 1)
    a = torch.rand(B, 2, generator=torch.Generator().manual_seed(3))
    got = step_worlds(state, a.double(), torch.zeros(B, 3), torch.zeros(3), params,
                      opt=Outputs(), **physics)
    want = step_worlds(state, a, torch.zeros(B, 3), torch.zeros(3), params, opt=Outputs(),
                       **physics)
    assert got["observation"].dtype == torch.float32
    _same(got, want)


def test_discrete_actions_map_to_roll_commands_at_fixed_speed(world):
    c, params, physics = world
    state = _states(c, 5, 2)
    discrete = dict(physics, discrete=True)
    action = torch.tensor([0, 1, 2, -4, 9])
    got = step_worlds(state, action, torch.zeros(5, 3), torch.zeros(3), params, opt=Outputs(),
                      **discrete)
    a_phi = torch.tensor([-1.0, 0.0, 1.0, -1.0, 1.0])
    nxt, *_ = world_step(state, torch.zeros(5), a_phi, torch.zeros(5, 2), torch.zeros(5), params,
                         dt=physics["dt"], substeps=physics["substeps"], fixed_speed=True,
                         sense_border=physics["sense_border"])
    _same(got["state"], nxt)
    torch.testing.assert_close(got["speed"].squeeze(-1),
                               torch.full((5,), float(params["fixed_speed"])))


def test_the_noise_is_scaled_by_the_disturbance_per_channel(world):
    """eta = noise * disturbance: (x, y) m/s to the position, the third (rad/s) to psi."""
    c, params, physics = world
    state = _states(c, B, 4)
    action = torch.full((B, 2), 0.25)
    noise = torch.randn(B, 3, generator=torch.Generator().manual_seed(5))
    sigma = torch.tensor([10.0, 3.0, math.radians(5.0)])
    got = step_worlds(state, action, noise, sigma, params, opt=Outputs(), **physics)
    nxt, *_ = world_step(state, action[:, 0], action[:, 1], noise[:, :2] * sigma[:2],
                         noise[:, 2] * sigma[2], params, dt=physics["dt"],
                         substeps=physics["substeps"], fixed_speed=False,
                         sense_border=physics["sense_border"])
    _same(got["state"], nxt)
    # a disturbance on x alone moves x and leaves y where the undisturbed step puts it
    only_x = step_worlds(state, action, noise, torch.tensor([10.0, 0.0, 0.0]), params,
                         opt=Outputs(), **physics)
    calm = step_worlds(state, action, noise, torch.zeros(3), params, opt=Outputs(), **physics)
    assert not torch.equal(only_x["position"][:, 0], calm["position"][:, 0])
    torch.testing.assert_close(only_x["position"][:, 1], calm["position"][:, 1], rtol=0, atol=0)
    torch.testing.assert_close(only_x["heading"], calm["heading"], rtol=0, atol=0)


def test_done_flags_follow_the_outcome(world):
    """HIT and CRASH terminate, LOST truncates, RUNNING neither; done is their union."""
    c, params, physics = world
    state = _states(c, 4, 6)
    # world 0 at its target, world 1 inside a threat, world 2 at its last step, world 3 flies
    state["target"] = state["target"].clone()
    state["target"][0] = state["position"][0]
    state["threat_centres"] = state["threat_centres"].clone()
    state["threat_radii"] = state["threat_radii"].clone()
    state["threat_centres"][1, 0] = state["position"][1]
    state["threat_velocities"] = torch.zeros_like(state["threat_velocities"])
    state["threat_radii"][1, 0] = 50.0
    state["steps"] = state["steps"].clone()
    state["steps"][2] = int(params["max_steps"]) - 1
    out = step_worlds(state, torch.tensor([[0.9, 0.0]] * 4), torch.zeros(4, 3), torch.zeros(3),
                      params, opt=Outputs(), **physics)
    outcome = out["outcome"].squeeze(-1).tolist()
    assert outcome[:3] == [Outcome.HIT, Outcome.CRASH, Outcome.LOST]
    assert outcome[3] == Outcome.RUNNING
    assert out["terminated"].squeeze(-1).tolist() == [True, True, False, False]
    assert out["truncated"].squeeze(-1).tolist() == [False, False, True, False]
    assert out["done"].squeeze(-1).tolist() == [True, True, True, False]
    for key in ("terminated", "truncated", "done", "reward", "outcome"):
        assert out[key].shape == (4, 1), key
    assert out["terminated"].dtype == torch.bool


def test_step_returns_world_steps_reward_and_terms_only_when_asked(world):
    c, params, physics = world
    state = _states(c, B, 7)
    action = torch.full((B, 2), 0.4)
    nxt, ranges, reward, terms = world_step(
        state, action[:, 0], action[:, 1], torch.zeros(B, 2), torch.zeros(B), params,
        dt=physics["dt"], substeps=physics["substeps"], fixed_speed=False,
        sense_border=physics["sense_border"])
    plain = step_worlds(state, action, torch.zeros(B, 3), torch.zeros(3), params,
                        opt=Outputs(), **physics)
    torch.testing.assert_close(plain["reward"], reward.unsqueeze(-1), rtol=0, atol=0)
    assert "reward_terms" not in plain
    with_terms = step_worlds(state, action, torch.zeros(B, 3), torch.zeros(3), params,
                             opt=Outputs(reward_terms=True), **physics)
    torch.testing.assert_close(with_terms["reward_terms"], terms, rtol=0, atol=0)
    torch.testing.assert_close(with_terms["ranges"], ranges, rtol=0, atol=0)


# -- outputs --------------------------------------------------------------------------------

def test_outputs_hold_the_optional_entries_only_when_asked(world):
    c, params, physics = world
    state = _states(c, B, 8)
    state["steps"] = torch.tensor([0, 1, 7, 123])
    ranges = sense(state, params, c.sense_border)
    dt = physics["dt"]
    bare = outputs(state, ranges, params, dt, Outputs(kinematics=False))
    assert set(bare) == {"observation", "outcome", "path_length", "flight_time", "state"}
    assert bare["state"] is state
    torch.testing.assert_close(bare["flight_time"].squeeze(-1),
                               torch.tensor([0, 1, 7, 123], dtype=torch.float32) * dt)
    torch.testing.assert_close(bare["observation"], observe(state, ranges, params, "paper"))
    torch.testing.assert_close(bare["outcome"], state["outcome"].unsqueeze(-1))
    torch.testing.assert_close(bare["path_length"], state["path_length"].unsqueeze(-1))

    full = outputs(state, ranges, params, dt, Outputs(threats=True, front_distance=True,
                                                      observation="relative"))
    assert set(full) == set(bare) | set(KINEMATIC_KEYS) | set(THREAT_KEYS) | {"front_distance"}
    torch.testing.assert_close(full["observation"], observe(state, ranges, params, "relative"))
    for key in ("position", "velocity", "target"):
        assert full[key] is state[key]
    for key in ("heading", "roll", "speed"):
        torch.testing.assert_close(full[key], state[key].unsqueeze(-1))
    assert full["ranges"] is ranges
    for key in THREAT_KEYS:
        assert full[key] is state[key]
    torch.testing.assert_close(full["front_distance"],
                               front_distance(ranges, params).unsqueeze(-1))
    assert full["front_distance"].shape == (B, 1)


# -- reset_worlds ---------------------------------------------------------------------------

def test_reset_takes_the_next_ring_slots_in_world_order_and_wraps(world):
    c, params, physics = world
    pool = _pool(c, params, 5, 9)
    mask = torch.tensor([True, False, True, True])
    out, cursor = reset_worlds(mask, torch.tensor(3), pool, params, dt=physics["dt"],
                               opt=Outputs(), by_world=False)
    assert int(cursor) == 6
    # the masked worlds 0, 2, 3 take slots 3, 4 and (wrapped) 0
    got = out["path_length"].squeeze(-1)
    assert got[[0, 2, 3]].tolist() == [1003.0, 1004.0, 1000.0]
    for key in STATE_KEYS:
        torch.testing.assert_close(out["state"][key][[0, 2, 3]], pool[key][[3, 4, 0]],
                                   rtol=0, atol=0, msg=key)
    torch.testing.assert_close(out["ranges"][[0, 2, 3]], pool["ranges"][[3, 4, 0]])
    assert "ranges" not in out["state"]
    # a second reset goes on from the returned cursor
    out2, cursor2 = reset_worlds(torch.tensor([False, True, False, False]), cursor, pool, params,
                                 dt=physics["dt"], opt=Outputs(), by_world=False)
    assert int(cursor2) == 7 and out2["path_length"][1].item() == 1001.0


def test_reset_flags_are_false_and_reward_terms_zero(world):
    c, params, physics = world
    pool = _pool(c, params, 6, 10)
    out, _ = reset_worlds(torch.ones(B, dtype=torch.bool), torch.tensor(0), pool, params,
                          dt=physics["dt"], opt=Outputs(reward_terms=True), by_world=False)
    for key in ("done", "terminated", "truncated"):
        assert out[key].shape == (B, 1) and out[key].dtype == torch.bool
        assert not out[key].any()
    assert out["terminated"] is not out["done"] and out["truncated"] is not out["done"]
    assert out["reward_terms"].shape == (B, 4) and not out["reward_terms"].any()
    assert out["reward_terms"].dtype == pool["ranges"].dtype
    plain, _ = reset_worlds(torch.ones(B, dtype=torch.bool), torch.tensor(0), pool, params,
                            dt=physics["dt"], opt=Outputs(), by_world=False)
    assert "reward_terms" not in plain


def test_a_per_world_pool_restarts_each_world_from_its_own_row(world):
    c, params, physics = world
    pool = _pool(c, params, B, 11)
    mask = torch.tensor([False, True, True, False])
    out, cursor = reset_worlds(mask, torch.tensor(10), pool, params, dt=physics["dt"],
                               opt=Outputs(), by_world=True)
    assert int(cursor) == 12
    assert out["path_length"].squeeze(-1).tolist() == [1000.0, 1001.0, 1002.0, 1003.0]


# -- step_and_reset_worlds ------------------------------------------------------------------

@pytest.mark.parametrize("by_world", [False, True])
def test_auto_reset_merges_fresh_worlds_into_the_finished_rows_only(world, by_world):
    c, params, physics = world
    state = _states(c, B, 12)
    state["target"] = state["target"].clone()
    state["target"][[1, 3]] = state["position"][[1, 3]]  # worlds 1 and 3 hit this step
    pool = _pool(c, params, B if by_world else 7, 13)
    action = torch.full((B, 2), 0.5)
    noise = torch.randn(B, 3, generator=torch.Generator().manual_seed(14))
    sigma = torch.tensor([1.0, 1.0, 0.01])
    opt = Outputs(reward_terms=True)
    nxt, root, cursor = step_and_reset_worlds(state, action, noise, sigma, torch.tensor(2), pool,
                                              params, opt=opt, by_world=by_world, **physics)
    _same(nxt, step_worlds(state, action, noise, sigma, params, opt=opt, **physics))
    assert nxt["done"].squeeze(-1).tolist() == [False, True, False, True]
    fresh, want_cursor = reset_worlds(nxt["done"].squeeze(-1), torch.tensor(2), pool, params,
                                      dt=physics["dt"], opt=opt, by_world=by_world)
    assert int(cursor) == int(want_cursor) == 4
    assert set(root) == set(fresh)
    done = torch.tensor([False, True, False, True])
    for key, value in root.items():
        if key in ("done", "terminated", "truncated"):
            assert not value.any(), key
            continue
        pairs = value.items() if isinstance(value, dict) else [(None, value)]
        for sub, v in pairs:
            new = fresh[key][sub] if sub else fresh[key]
            old = nxt[key][sub] if sub else nxt[key]
            torch.testing.assert_close(v[done], new[done], rtol=0, atol=0, msg=f"{key}/{sub}")
            torch.testing.assert_close(v[~done], old[~done], rtol=0, atol=0, msg=f"{key}/{sub}")
    # the finished rows really changed: world 1 restarts from a pool row
    assert root["path_length"][1].item() >= 1000.0 > nxt["path_length"][1].item()


# -- observe (world_step.py) --------------------------------------------------------------------

def test_the_default_encoding_is_eq3_normalised_about_an_off_centre_world():
    """eq. (3) by hand for a world that is not centred on the origin: positions centred on the
    world's middle and divided by its half-extents, velocities by v_max, psi by pi, phi by
    phi_max, ranges by D_s; nothing appended."""
    config = UAVWorldConfig(x_range=(0.0, 300.0), y_range=(100.0, 500.0), compile_step=False)
    params = dict(UAVWorldEnv(config, batch_size=2).params.items())
    state = _states(config, 2, 15)
    ranges = sense(state, params, config.sense_border)
    got = observe(state, ranges, params)
    assert got.shape == (2, 6 + config.num_rays + 2)
    pos, tgt, vel = state["position"], state["target"], state["velocity"]
    centre, half = torch.tensor([150.0, 300.0]), torch.tensor([150.0, 200.0])
    want = torch.cat([(pos - centre) / half, vel / config.v_max,
                      state["heading"][:, None] / math.pi, state["roll"][:, None] / config.phi_max,
                      ranges / config.sensor_range, (tgt - centre) / half], -1)
    torch.testing.assert_close(got, want)


def test_observe_keeps_any_leading_batch_shape():
    c = UAVWorldConfig(compile_step=False)
    params = dict(UAVWorldEnv(c, batch_size=1).params.items())
    state = _states(c, 6, 16)
    ranges = sense(state, params, c.sense_border)
    for encoding in ("paper", "relative"):
        flat = observe(state, ranges, params, encoding)
        grid = observe({k: v.reshape(2, 3, *v.shape[1:]) for k, v in state.items()},
                       ranges.reshape(2, 3, -1), params, encoding)
        torch.testing.assert_close(grid, flat.reshape(2, 3, -1), rtol=0, atol=0)


def test_step_flags_reach_world_step_through_both_step_functions(world):
    """``discrete`` and ``sense_border`` are passed on by step_worlds and by the auto-reset
    step: near the east border, facing it, the LiDAR sees the border only when asked."""
    c, params, physics = world
    state = _states(c, B, 17)
    state["position"] = torch.tensor([[c.x_range[1] - 20.0, 0.0]] * B)
    state["heading"] = torch.zeros(B)
    state["threat_radii"] = torch.zeros_like(state["threat_radii"])  # nothing else in sight
    pool = _pool(c, params, 6, 18)
    action = torch.tensor([0, 1, 2, 1])
    for border in (False, True):
        flags = dict(physics, discrete=True, sense_border=border)
        alone = step_worlds(state, action, torch.zeros(B, 3), torch.zeros(3), params,
                            opt=Outputs(), **flags)
        nxt, _, _ = step_and_reset_worlds(state, action, torch.zeros(B, 3), torch.zeros(3),
                                          torch.tensor(0), pool, params, opt=Outputs(),
                                          by_world=False, **flags)
        _same(nxt, alone)
        torch.testing.assert_close(alone["ranges"], sense(alone["state"], params, border))
        torch.testing.assert_close(alone["speed"].squeeze(-1),
                                   torch.full((B,), float(params["fixed_speed"])))
        front = alone["ranges"].amin(-1)
        if border:
            assert (front < c.sensor_range).all()
        else:
            assert (front == c.sensor_range).all()


# -- world_step ---------------------------------------------------------------------------

def _ws(state, params, physics, a_v=0.2):
    n = state["position"].shape[:-1]
    return world_step(state, torch.full(n, a_v), torch.zeros(n), torch.zeros(*n, 2),
                      torch.zeros(n), params, dt=physics["dt"], substeps=physics["substeps"],
                      fixed_speed=False, sense_border=physics["sense_border"])


def test_world_step_keeps_any_leading_batch_shape(world):
    """A ``[2, 3]`` batch steps as the same six worlds flattened: every reduction is over the
    vector / ray / threat dimension, never over a batch dimension."""
    c, params, physics = world
    state = _states(c, 6, 19)
    state["threat_velocities"] = state["threat_velocities"].clone()
    flat = _ws(state, params, physics)
    grid = _ws({k: v.reshape(2, 3, *v.shape[1:]) for k, v in state.items()}, params, physics)
    for got, want in zip(grid[1:], flat[1:]):
        torch.testing.assert_close(got, want.reshape(2, 3, *want.shape[1:]), rtol=0, atol=0)
    for key, want in flat[0].items():
        torch.testing.assert_close(grid[0][key], want.reshape(2, 3, *want.shape[1:]),
                                   rtol=0, atol=0, msg=key)


def _one_clear_world(c, params, physics, seed):
    """A world with its threats far away and still, and where its UAV is one step later."""
    state = _states(c, 1, seed)
    state["threat_velocities"] = torch.zeros_like(state["threat_velocities"])
    state["threat_radii"] = torch.zeros_like(state["threat_radii"])
    state["position"] = torch.tensor([[10.0, -20.0]])
    state["target"] = torch.tensor([[200.0, 150.0]])
    nxt, *_ = _ws(state, params, physics)
    return state, nxt["position"][0]


def test_the_outcome_sets_are_closed_at_their_boundaries(world):
    """A UAV exactly on the target circle has hit it, exactly on a threat circle has crashed
    into it, and exactly on the world border is still inside (crash only beyond it). Each
    boundary is set to the float distance the step itself computes, so "exactly" is exact."""
    c, params, physics = world
    state, p = _one_clear_world(c, params, physics, 20)
    assert _ws(state, params, physics)[0]["outcome"].item() == Outcome.RUNNING

    on_target = dict(params, target_radius=torch.linalg.vector_norm(state["target"][0] - p))
    assert _ws(state, on_target, physics)[0]["outcome"].item() == Outcome.HIT

    threat = dict(state, threat_centres=state["threat_centres"].clone(),
                  threat_radii=state["threat_radii"].clone())
    threat["threat_centres"][0, 0] = p + torch.tensor([30.0, 40.0])
    threat["threat_radii"][0, 0] = torch.linalg.vector_norm(threat["threat_centres"][0, 0] - p)
    assert _ws(threat, params, physics)[0]["outcome"].item() == Outcome.CRASH

    x_lo, x_hi, y_lo, y_hi = params["bounds"].tolist()
    for bounds in ([x_lo, p[0], y_lo, y_hi], [x_lo, x_hi, p[1], y_hi]):
        on_border = dict(params, bounds=torch.tensor(bounds, dtype=torch.float32))
        assert _ws(state, on_border, physics)[0]["outcome"].item() == Outcome.RUNNING, bounds
    beyond = dict(params, bounds=torch.tensor([x_lo, torch.nextafter(p[0], p[0] - 1).item(),
                                               y_lo, y_hi], dtype=torch.float32))
    assert _ws(state, beyond, physics)[0]["outcome"].item() == Outcome.CRASH
