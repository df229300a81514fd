"""`UAVWorldEnv`'s refusals and bookkeeping, each message checked whole: scenarios, state
loading, the deprecated runtime-state calls, disturbances, actions and `set_state` resets."""
from __future__ import annotations

import math
import re
import sys

import pytest
import torch
from _messages import exact
from tensordict import TensorDict

from uav_torchrl.envs import Scenario, UAVWorldEnv
from uav_torchrl.envs.config import UAVWorldConfig
from uav_torchrl.envs.deploy import STATE_KEYS, deploy_from_seeds, deploy_random
from uav_torchrl.envs.world_step import sense

SMALL = dict(num_threats=3, max_steps=20, compile_step=False)
NO_STATE = ("UAVWorldEnv.step(): the input tensordict has no 'state' entry (a step before reset, "
            "or a tensordict not from reset() or step()): step the tensordict that reset() or "
            "the previous step returned")


def _scenario(r: float = 5.0) -> Scenario:
    return Scenario(threat_centers=[[50.0, 50.0]], threat_radii=[r], start=[0.0, 0.0], target=[0.0, 150.0])


def test_scenario_and_scenarios_together_are_refused():
    with pytest.raises(ValueError, match=exact(
            "UAVWorldEnv: pass either scenario= (one layout for every world) or scenarios= "
            "(one per world), not both")):
        UAVWorldEnv(batch_size=2, seed=0, scenario=_scenario(), scenarios=[_scenario()] * 2)


def test_one_scenario_for_every_world_from_a_mapping():
    env = UAVWorldEnv(batch_size=3, seed=0, compile_step=False,
                      scenario=dict(threat_centers=[[50.0, 50.0]], threat_radii=[7.0],
                                    start=[0.0, 0.0], target=[0.0, 150.0]))
    assert isinstance(env.scenario, Scenario) and env.num_threats == 1
    assert env.reset()["state", "threat_radii"].tolist() == [[7.0]] * 3


def test_world_states_must_hold_every_key_and_one_row_per_world():
    worlds = deploy_from_seeds([1, 2], UAVWorldConfig(**SMALL))
    with pytest.raises(ValueError, match=exact(
            "UAVWorldEnv(scenarios=...): the world states lack the keys ['heading', 'steps']")):
        UAVWorldEnv(batch_size=2, seed=0, scenarios=worlds.exclude("heading", "steps"), **SMALL)
    with pytest.raises(ValueError, match=exact(
            "UAVWorldEnv(scenarios=...): 2 scenarios for batch_size=3: give exactly one per world")):
        UAVWorldEnv(batch_size=3, seed=0, scenarios=worlds, **SMALL)
    for batch, shape in ((worlds[0], "()"), (worlds.unsqueeze(0), "(1, 2)")):
        with pytest.raises(ValueError, match=exact(
                f"UAVWorldEnv(scenarios=...): world states of batch size {shape} for batch_size=2: "
                "give exactly one per world")):
            UAVWorldEnv(batch_size=2, seed=0, scenarios=batch, **SMALL)
    env = UAVWorldEnv(batch_size=2, seed=0, scenarios=worlds, **SMALL)
    assert env.num_threats == 3 and env.num_worlds == 2


def test_a_state_of_another_kind_of_env_is_refused_naming_both():
    random_env = UAVWorldEnv(batch_size=2, seed=0, **SMALL)
    fixed_env = UAVWorldEnv(batch_size=2, seed=0, scenarios=deploy_from_seeds([1, 2], UAVWorldConfig(**SMALL)),
                            **SMALL)
    with pytest.raises(ValueError, match=re.escape(
            "UAVWorldEnv.load_state_dict: the state is of an env with random deployments, this "
            "env has fixed ones")):
        fixed_env.set_extra_state(random_env.get_extra_state())
    with pytest.raises(ValueError, match=re.escape(
            "UAVWorldEnv.load_state_dict: the state is of an env with fixed deployments, this "
            "env has random ones")):
        random_env.set_extra_state(fixed_env.get_extra_state())


def test_a_pool_of_another_batch_size_is_refused_naming_the_entry():
    env = UAVWorldEnv(batch_size=2, seed=0, **SMALL)
    state = UAVWorldEnv(batch_size=300, seed=0, **SMALL).get_extra_state()  # chunks of max(B, 256)
    shape = tuple(state["pool"]["position"].shape)
    with pytest.raises(ValueError, match=re.escape(
            f"UAVWorldEnv.load_state_dict: pool entry 'position' of shape {shape}, this env needs "
            f"{tuple(env.get_extra_state()['pool']['position'].shape)} (same batch size and config)")):
        env.set_extra_state(state)
    state = env.get_extra_state()
    del state["pool"]["heading"]
    with pytest.raises(ValueError, match="pool entry 'heading' of shape None"):
        env.set_extra_state(state)


def test_a_loaded_state_continues_the_same_worlds():
    a, b = UAVWorldEnv(batch_size=2, seed=3, **SMALL), UAVWorldEnv(batch_size=2, seed=4, **SMALL)
    a.reset()
    b.load_state_dict(a.state_dict())
    assert (b._pool_drawn, b._calls_until_check) == (a._pool_drawn, a._calls_until_check)
    ta, tb = a.reset(), b.reset()
    torch.testing.assert_close(tb["state"].to_dict(), ta["state"].to_dict(), rtol=0, atol=0)


def test_the_deprecated_runtime_state_calls_warn_and_still_work():
    a, b = UAVWorldEnv(batch_size=2, seed=3, **SMALL), UAVWorldEnv(batch_size=2, seed=4, **SMALL)
    with pytest.warns(DeprecationWarning, match=r"runtime_state\(\) is deprecated"):
        state = a.runtime_state()
    assert set(state) == set(a.state_dict())
    with pytest.warns(DeprecationWarning, match=re.escape("load_runtime_state() is deprecated: use load_state_dict()")):
        b.load_runtime_state(state)
    torch.testing.assert_close(b.reset()["state"].to_dict(), a.reset()["state"].to_dict(), rtol=0, atol=0)


def test_disturbances_are_held_in_si_units_and_checked():
    env = UAVWorldEnv(batch_size=1, seed=0, **SMALL)
    assert not env.disturbed
    env.set_disturbance(10, 2.5, 5.0)
    torch.testing.assert_close(env.disturbance, torch.tensor([10.0, 2.5, math.radians(5.0)]))
    assert env.disturbed
    env.set_disturbance(0, 0, 1e-3)
    assert env.disturbed
    env.set_disturbance(0.0, 0.0, 0.0)
    assert not env.disturbed
    for args, name, v in (((-1.0, 0, 0), "sigma_xdot", "-1.0"), ((0, math.nan, 0), "sigma_ydot", "nan"),
                          ((0, 0, "5"), "sigma_psidot_deg", "'5'")):
        with pytest.raises(ValueError, match=exact(f"{name}={v}: expected a finite number >= 0")):
            env.set_disturbance(*args)


def test_bad_actions_are_refused_naming_shape_dtype_or_values():
    env = UAVWorldEnv(batch_size=2, seed=0, **SMALL)
    td = env.reset()
    # str() of a KeyError is the repr of its message
    with pytest.raises(KeyError, match=exact(repr("UAVWorldEnv.step(): the input tensordict has no 'action' entry"))):
        env.step(td.exclude("action"))
    with pytest.raises(ValueError, match=exact("UAVWorldEnv.step(): action of shape (2, 3), expected (2, 2)")):
        env._read_action(torch.zeros(2, 3))
    with pytest.raises(ValueError, match=re.escape("action contains non-finite values [inf]")):
        env._read_action(torch.tensor([[0.5, 0.0], [math.inf, 0.0]]))
    discrete = UAVWorldEnv(batch_size=2, seed=0, discrete_actions=True, **SMALL)
    assert discrete._read_action(torch.tensor([[1], [2]])).tolist() == [1, 2]
    with pytest.raises(TypeError, match=exact(
            "UAVWorldEnv.step(): discrete action must be an integer tensor, got torch.float32")):
        discrete._read_action(torch.zeros(2))
    with pytest.raises(ValueError, match=exact("UAVWorldEnv.step(): action of shape (3,), expected (2,)")):
        discrete._read_action(torch.zeros(3, dtype=torch.int64))


def test_a_step_without_state_says_where_the_tensordict_should_come_from():
    env = UAVWorldEnv(batch_size=2, seed=0, **SMALL)
    td = env.reset().exclude("state").set("action", torch.zeros(2, 2))
    with pytest.raises(RuntimeError, match=exact(NO_STATE)):
        env._step(td)
    with pytest.raises(RuntimeError, match=exact(NO_STATE)):
        env.step_and_maybe_reset(td)


def _stepped(env):
    td = env.reset()
    for _ in range(3):
        _, td = env.step_and_maybe_reset(td.set("action", torch.tensor([[0.2, 0.3]] * 2)))
    return td


def test_set_state_restarts_every_world_from_the_given_state():
    env = UAVWorldEnv(batch_size=2, seed=0, output_reward_terms=True, **SMALL)
    td = _stepped(env)
    again = env.reset(td.clone(), set_state=True)
    torch.testing.assert_close(again["state"].to_dict(), td["state"].select(*STATE_KEYS).to_dict(), rtol=0, atol=0)
    torch.testing.assert_close(again["observation"], td["observation"], rtol=0, atol=0)
    # a reset's entries (the input's "action" is carried through by TorchRL's reset)
    assert set(again.exclude("action").keys(True, True)) == set(env.reset().keys(True, True))
    for key in ("done", "terminated", "truncated"):
        assert again[key].dtype == torch.bool and again[key].shape == (2, 1), key
        assert not again[key].any(), key
    assert again["reward_terms"].shape == (2, 4) and not again["reward_terms"].any()
    assert again["state", "position"].data_ptr() != td["state", "position"].data_ptr()


def test_set_state_refuses_input_without_a_state_that_fits():
    env = UAVWorldEnv(batch_size=2, seed=0, **SMALL)
    td = _stepped(env)
    with pytest.raises(ValueError, match=exact(
            "UAVWorldEnv.reset(set_state=True) needs a tensordict with the 'state' entry of a "
            "previous reset or step")):
        env._reset(None, set_state=True)
    with pytest.raises(ValueError, match=re.escape("needs a tensordict with the 'state' entry")):
        env.reset(TensorDict({}, batch_size=[2]), set_state=True)
    with pytest.raises(ValueError, match=re.escape(
            "the state lacks ['heading'] or does not fit 2 worlds of 3 threats")):
        env.reset(TensorDict({"state": td["state"].exclude("heading")}, batch_size=[2]), set_state=True)
    small = UAVWorldEnv(batch_size=2, seed=0, num_threats=2, max_steps=20, compile_step=False)
    with pytest.raises(ValueError, match=re.escape("the state lacks [] or does not fit 2 worlds of 2 threats")):
        small.reset(TensorDict({"state": td["state"]}, batch_size=[2]), set_state=True)


def test_fixed_worlds_are_not_shared_with_the_outputs():
    worlds = deploy_from_seeds([1, 2], UAVWorldConfig(**SMALL))
    env = UAVWorldEnv(batch_size=2, seed=0, scenarios=worlds, **SMALL)
    td = env.reset()
    td["state", "position"].add_(1000.0)  # an in-place write by a user of the output
    torch.testing.assert_close(env.reset()["state", "position"], worlds["position"], rtol=0, atol=0)


def test_the_pool_never_hands_out_a_world_twice():
    """B = C = 256 worlds reset at every call: the refill must keep ahead of the cursor (a
    reused pool row would repeat a start position exactly)."""
    env = UAVWorldEnv(batch_size=256, seed=5, **SMALL)
    starts = [env.reset()["state", "position"] for _ in range(14)]
    starts = torch.cat(starts)
    assert torch.unique(starts, dim=0).shape[0] == starts.shape[0] == 14 * 256


def test_the_pool_serves_the_deployment_stream_in_draw_order_with_its_border_ranges():
    """100 worlds reset 30 times take 3000 deployments, through 12 chunks of C = 256 and
    several refills: they are the env's deployment generator's draws in order, chunk after
    chunk (a refill that overwrote a chunk not yet served would break the order), each served
    with the LiDAR reading of its start, the border included (``sense_border`` is on)."""
    env = UAVWorldEnv(batch_size=100, seed=7, **SMALL)
    served = [env.reset() for _ in range(30)]
    g = torch.Generator().manual_seed(7)
    draws = [deploy_random(256, env.config, g, "cpu") for _ in range(12)]
    compared = [key for key in STATE_KEYS if key in draws[0].keys()]
    assert {"position", "heading", "target", "threat_centres", "threat_radii"} <= set(compared)
    for key in compared:
        got = torch.cat([td["state", key] for td in served])
        assert torch.equal(got, torch.cat([d[key] for d in draws])[:3000]), key
    state = {k: torch.cat([td["state", k] for td in served]) for k in STATE_KEYS}
    ranges = torch.cat([td["ranges"] for td in served])
    assert torch.equal(ranges, sense(state, env.params, True))
    assert not torch.equal(ranges, sense(state, env.params, False))  # some start sees the border


def test_fixed_worlds_from_mappings_and_their_border_ranges():
    config = UAVWorldConfig(**SMALL)
    x_hi = config.x_range[1]
    near = dict(threat_centers=[], threat_radii=[], start=[x_hi - 20.0, 0.0],
                target=[0.0, 100.0], start_heading=0.0)  # facing the east border, 20 m away
    env = UAVWorldEnv(batch_size=2, seed=0, scenarios=[near, near], **SMALL)
    assert env.reset()["state", "position"].tolist() == [[x_hi - 20.0, 0.0]] * 2
    # the pool's first LiDAR reading sees the border (the ray nearest ahead: 20 m / cos)
    assert env._fixed["ranges"].amin(-1).tolist() == pytest.approx([20.0, 20.0], abs=0.1)
    empty = deploy_from_seeds([1], config)[:0]
    with pytest.raises(ValueError, match=exact(
            "UAVWorldEnv(scenarios=...): 0 scenarios for batch_size=2: give exactly one per world")):
        UAVWorldEnv(batch_size=2, seed=0, scenarios=empty, **SMALL)


def test_the_deprecation_warnings_point_at_the_caller():
    env = UAVWorldEnv(batch_size=1, seed=0, **SMALL)
    with pytest.warns(DeprecationWarning) as record:
        state = env.runtime_state()
        env.load_runtime_state(state)
    if "mutmut" not in sys.modules:  # its trampoline is one more frame between us and the call
        assert [w.filename for w in record] == [__file__, __file__]
    assert [str(w.message) for w in record] == [
        "UAVWorldEnv.runtime_state() is deprecated: the worlds live in the tensordict ('state'); "
        "checkpoint env.state_dict() and the last tensordict",
        "UAVWorldEnv.load_runtime_state() is deprecated: use load_state_dict()"]


def test_the_params_of_an_off_centre_world_by_hand():
    """A world [0, 400] x [-100, 300] with 5 rays over +-90 deg and a front of +-45 deg: rays
    at -90, -45, 0, 45, 90 deg, the two at exactly +-45 deg in the front (closed), and
    positions normalised about the world's centre (200, 100) by its half sizes (200, 200)."""
    env = UAVWorldEnv(batch_size=1, seed=0, x_range=(0.0, 400.0), y_range=(-100.0, 300.0),
                      num_rays=5, sensor_half_angle_deg=90.0, front_half_angle_deg=45.0,
                      border_margin=10.0, **SMALL)
    p, c = env.params, env.config
    q = math.pi / 4
    assert p["ray_offsets"].tolist() == pytest.approx([-2 * q, -q, 0.0, q, 2 * q], abs=1e-7)
    assert p["front_rays"].tolist() == [False, True, True, True, False]
    assert p["obs_offset"].tolist() == [200.0, 100.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 200.0, 100.0]
    assert p["obs_scale"].tolist() == pytest.approx(
        [200.0, 200.0, c.v_max, c.v_max, math.pi, c.phi_max] + [c.sensor_range] * 5 + [200.0, 200.0])
    td = env.reset()
    (x, y), (tx, ty) = td["state", "position"][0].tolist(), td["state", "target"][0].tolist()
    obs = td["observation"][0]
    assert obs[[0, 1, 11, 12]].tolist() == pytest.approx(
        [(x - 200) / 200, (y - 100) / 200, (tx - 200) / 200, (ty - 100) / 200], abs=1e-6)


def test_one_ray_looks_straight_ahead_and_two_look_to_either_side():
    one = UAVWorldEnv(batch_size=1, seed=0, num_rays=1, **SMALL).params
    assert one["ray_offsets"].tolist() == [0.0] and one["front_rays"].tolist() == [True]
    two = UAVWorldEnv(batch_size=1, seed=0, num_rays=2, **SMALL).params
    assert two["ray_offsets"].tolist() == pytest.approx([-math.pi / 4, math.pi / 4])
    assert two["front_rays"].tolist() == [False, False]


def test_set_seed_none_is_seed_0_and_a_seeded_env_repeats_itself():
    def first(env):
        td = env.reset()
        td["action"] = torch.full((2, 2), 0.5)
        return td["state", "position"], env.step(td)["next", "state", "position"]

    zero = first(UAVWorldEnv(batch_size=2, seed=0, sigma_xdot=5.0, **SMALL))
    env = UAVWorldEnv(batch_size=2, seed=3, sigma_xdot=5.0, **SMALL)
    assert env.set_seed(None) is None
    assert all(torch.equal(a, b) for a, b in zip(first(env), zero))
    env.set_seed(1)
    one = first(env)
    assert not torch.equal(one[0], zero[0])


def test_an_env_built_without_a_seed_draws_its_own():
    a, b = (UAVWorldEnv(batch_size=2, **SMALL).reset()["state", "position"] for _ in range(2))
    assert not torch.equal(a, b)
