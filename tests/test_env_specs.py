"""TorchRL specs, action handling (errors, clipping), discrete (DQN) mode and devices."""

from __future__ import annotations

import math
import re

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from uav_torchrl.envs import OBS_LAYOUT, Outcome, Scenario, UAVWorldEnv

_SCENARIO = Scenario(threat_centers=[[0.0, 40.0]], threat_radii=[10.0], start=[0.0, 0.0],
                     target=[0.0, 150.0], start_heading=0.0)


# -- specs ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("b", [1, 5])
def test_check_env_specs(discrete, b):
    env = UAVWorldEnv(batch_size=b, seed=0, discrete_actions=discrete)
    check_env_specs(env, seed=0)
    assert env.batch_size == torch.Size([b])
    if discrete:
        assert env.action_spec.shape == (b,) and env.action_spec_unbatched.shape == ()
        assert env.action_spec.space.n == 3
    else:
        assert env.action_spec.shape == (b, 2) and env.action_spec_unbatched.shape == (2,)
        torch.testing.assert_close(env.action_spec_unbatched.space.low, torch.tensor([0.0, -1.0]))
        torch.testing.assert_close(env.action_spec_unbatched.space.high, torch.tensor([1.0, 1.0]))


@pytest.mark.parametrize("kw", [dict(sigma_xdot=10.0, sigma_ydot=10.0, sigma_psidot_deg=5.0),
                                dict(scenario=_SCENARIO), dict(threat_density=0.4, num_rays=12),
                                dict(num_threats=5, output_threats=True, output_front_distance=True,
                                     output_reward_terms=True),
                                dict(observation_encoding="relative")])
def test_check_env_specs_variants(kw):
    check_env_specs(UAVWorldEnv(batch_size=3, seed=0, **kw), seed=1)


def test_output_keys_shapes_and_observation_layout():
    env = UAVWorldEnv(batch_size=2, seed=0)
    td = env.reset()
    shapes = {"observation": 38, "position": 2, "velocity": 2, "heading": 1, "roll": 1, "speed": 1,
              "ranges": 30, "target": 2, "outcome": 1, "path_length": 1, "flight_time": 1}
    for key, n in shapes.items():
        assert td[key].shape == (2, n), key
    td["action"] = torch.tensor([[0.3, 0.2], [0.7, -0.4]])
    nxt = env.step(td)["next"]
    for key in ("reward", "done", "terminated", "truncated"):
        assert nxt[key].shape == (2, 1), key
    obs = nxt["observation"]
    c = env.config
    torch.testing.assert_close(obs[:, OBS_LAYOUT["x"]], nxt["position"][:, 0] / 150.0)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["y"]], nxt["position"][:, 1] / 200.0)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["xdot"]], nxt["velocity"][:, 0] / c.v_max)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["ydot"]], nxt["velocity"][:, 1] / c.v_max)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["psi"]], nxt["heading"][:, 0] / math.pi)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["phi"]], nxt["roll"][:, 0] / c.phi_max)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["rays"]], nxt["ranges"] / c.sensor_range)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["x_target"]], nxt["target"][:, 0] / 150.0)
    torch.testing.assert_close(obs[:, OBS_LAYOUT["y_target"]], nxt["target"][:, 1] / 200.0)
    for key in ("heading", "roll", "speed", "ranges", "outcome"):
        assert env.observation_spec[key].is_in(nxt[key]), key


def test_the_bounded_specs_by_hand():
    env = UAVWorldEnv(batch_size=2, seed=0)
    c, spec = env.config, env.observation_spec

    def bounds(key):
        space = spec[key].space
        return space.low.unique().tolist(), space.high.unique().tolist()

    assert bounds("heading") == ([pytest.approx(-math.pi)], [pytest.approx(math.pi)])
    assert bounds("roll") == ([pytest.approx(-c.roll_limit)], [pytest.approx(c.roll_limit)])
    assert bounds("speed") == ([0.0], [c.v_max])
    assert bounds("ranges") == ([0.0], [c.sensor_range])
    for key in ("done", "terminated", "truncated"):
        done = env.full_done_spec[key]
        assert done.space.n == 2 and done.dtype == torch.bool and done.shape == (2, 1), key


def test_one_world_by_default():
    assert UAVWorldEnv(seed=0).batch_size == (1,)


def test_the_optional_outputs_are_specified_with_their_shapes_and_bounds():
    env = UAVWorldEnv(batch_size=2, seed=0, num_threats=5, output_threats=True,
                      output_front_distance=True, output_reward_terms=True)
    spec = env.observation_spec
    shapes = {"threat_centres": (2, 5, 2), "threat_velocities": (2, 5, 2), "threat_radii": (2, 5),
              "front_distance": (2, 1), "reward_terms": (2, 4)}
    assert {k: tuple(spec[k].shape) for k in shapes} == shapes
    front = spec["front_distance"].space
    assert (front.low.unique().tolist(), front.high.unique().tolist()) == ([0.0], [env.config.sensor_range])
    td = env.reset()
    td["action"] = torch.tensor([[0.3, 0.2], [0.7, -0.4]])
    nxt = env.step(td)["next"]
    for key, shape in shapes.items():
        assert nxt[key].shape == shape and spec[key].is_in(nxt[key]), key


KINEMATIC_KEYS = ("position", "velocity", "heading", "roll", "speed", "ranges", "target")


@pytest.mark.parametrize("compile_step", [False, True])
def test_output_kinematics_off_drops_the_copies_and_changes_nothing_else(compile_step):
    on = UAVWorldEnv(batch_size=3, seed=4, compile_step=compile_step)
    off = UAVWorldEnv(batch_size=3, seed=4, compile_step=compile_step, output_kinematics=False)
    check_env_specs(UAVWorldEnv(batch_size=3, compile_step=compile_step, output_kinematics=False),
                    seed=1)
    assert not set(KINEMATIC_KEYS) & set(off.observation_spec.keys())
    assert set(KINEMATIC_KEYS) <= set(on.observation_spec.keys())
    a, b = on.reset(), off.reset()
    actions = torch.tensor([[0.9, 0.3], [0.5, -0.8], [1.0, 0.0]])
    for _ in range(40):  # through resets (auto-reset path as a collector steps)
        a["action"], b["action"] = actions, actions
        (a_out, a), (b_out, b) = on.step_and_maybe_reset(a), off.step_and_maybe_reset(b)
        assert not set(KINEMATIC_KEYS) & (set(b_out["next"].keys()) | set(b.keys()))
        for key in b_out.keys(True, True):
            torch.testing.assert_close(b_out[key], a_out[key], rtol=0, atol=0, msg=str(key))
    # the copies equal the world-state entries they are made of
    torch.testing.assert_close(a["position"], a["state", "position"])
    torch.testing.assert_close(a["speed"][:, 0], a["state", "speed"])
    # a picture of an env without the copies (its rays are sensed again)
    assert (off.render(b, 1) == on.render(a, 1)).all()


def test_step_before_reset_raises():
    env = UAVWorldEnv(batch_size=1, seed=0)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(TensorDict({"action": torch.zeros(1, 2)}, batch_size=[1]))


# -- action checks ------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_action_raises_naming_the_value(bad):
    env = UAVWorldEnv(batch_size=2, seed=0)
    td = env.reset()
    td["action"] = torch.tensor([[0.5, 0.0], [bad, 0.1]])
    with pytest.raises(ValueError, match=f"non-finite values \\[{bad}\\]"):
        env.step(td)


def test_non_finite_check_can_be_disabled():
    env = UAVWorldEnv(batch_size=1, seed=0, check_actions=False)
    td = env.reset()
    td["action"] = torch.tensor([[0.5, float("nan")]])
    env.step(td)  # no host synchronisation, no error


@pytest.mark.parametrize("shape", [(2,), (2, 3), (3, 2), (2, 1), (1, 2, 2)])
def test_wrong_action_shape_raises_naming_the_shape(shape):
    env = UAVWorldEnv(batch_size=2, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=re_shape(shape)):
        env._step(TensorDict({"action": torch.zeros(shape)}, batch_size=[]))


def re_shape(shape):
    return r"action of shape " + re.escape(str(tuple(shape))) + r", expected \(2, 2\)"


def test_missing_action_raises():
    env = UAVWorldEnv(batch_size=1, seed=0)
    env.reset()
    with pytest.raises(KeyError, match="action"):
        env._step(TensorDict({}, batch_size=[1]))


def test_out_of_range_actions_are_clipped():
    outs = {}
    for name, act in (("raw", [[2.0, -5.0], [-3.0, 7.0], [0.5, 0.25]]),
                      ("clipped", [[1.0, -1.0], [0.0, 1.0], [0.5, 0.25]])):
        env = UAVWorldEnv(batch_size=3, seed=9, sigma_xdot=2.0, sigma_ydot=2.0)
        td = env.reset()
        seq = []
        for _ in range(5):
            td["action"] = torch.tensor(act)
            td = env.step(td)
            seq.append(td["next"].exclude("action"))
            td = td["next"].clone()
        outs[name] = seq
    for a, b in zip(outs["raw"], outs["clipped"]):
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), key


def test_float64_action_accepted():
    env = UAVWorldEnv(batch_size=1, seed=0)
    td = env.reset()
    td["action"] = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    nxt = env.step(td)["next"]
    assert nxt["observation"].dtype == torch.float32


# -- discrete (DQN) mode --------------------------------------------------------------------------------
def _discrete_env(**kw):
    return UAVWorldEnv(batch_size=3, seed=0, discrete_actions=True, scenario=Scenario(
        threat_centers=[], threat_radii=[], start=[0.0, 0.0], target=[0.0, 150.0],
        start_heading=0.0), **kw)


def test_discrete_actions_map_to_roll_commands_at_constant_speed():
    env = _discrete_env()
    td = env.reset()
    lam, phi_max = env.config.lambda_phi, env.config.phi_max
    roll = torch.zeros(3)
    prev_heading = td["heading"].squeeze(-1)
    for k in range(1, 8):
        td["action"] = torch.tensor([0, 1, 2])
        td = env.step(td)["next"]
        roll = roll + lam * (torch.tensor([-1.0, 0.0, 1.0]) * phi_max - roll)
        roll = roll.clamp(-math.radians(80.0), math.radians(80.0))  # the roll guard
        torch.testing.assert_close(td["roll"].squeeze(-1), roll)
        torch.testing.assert_close(td["speed"], torch.full((3, 1), 20.0))
        heading = td["heading"].squeeze(-1)
        dpsi = torch.remainder(heading - prev_heading + math.pi, 2 * math.pi) - math.pi
        assert dpsi[0] > 0  # action 0: a_phi = -1, negative roll, counter-clockwise
        assert dpsi[1] == 0  # action 1: straight
        assert dpsi[2] < 0  # action 2: a_phi = +1, positive roll turns clockwise
        torch.testing.assert_close(dpsi[0], -dpsi[2])
        prev_heading = heading
        step = torch.linalg.vector_norm(td["velocity"], dim=-1)
        torch.testing.assert_close(step, torch.full((3,), 20.0))
    assert td["path_length"][1].item() == pytest.approx(20.0 * 0.7, rel=1e-5)


def test_discrete_mode_ignores_initial_speed_after_first_step():
    env = _discrete_env(initial_speed=35.0)
    td = env.reset()
    assert td["speed"][0].item() == 35.0
    td["action"] = torch.tensor([1, 1, 1])
    assert torch.equal(env.step(td)["next", "speed"], torch.full((3, 1), 20.0))
    env = _discrete_env(discrete_speed=12.5)
    td = env.reset()
    td["action"] = torch.tensor([[1], [1], [1]])  # [B, 1] is accepted too
    assert torch.equal(env.step(td)["next", "speed"], torch.full((3, 1), 12.5))


def test_discrete_bad_actions():
    env = _discrete_env()
    td = env.reset()
    td["action"] = torch.tensor([0.0, 1.0, 2.0])
    with pytest.raises(TypeError, match="integer tensor"):
        env.step(td)
    with pytest.raises(ValueError, match=r"action of shape \(3, 2\), expected \(3,\)"):
        env._step(TensorDict({"action": torch.zeros(3, 2, dtype=torch.int64)}, batch_size=[]))
    # out-of-range integers are clipped to {0, 2}
    a = _discrete_env()
    b = _discrete_env()
    ta, tb = a.reset(), b.reset()
    ta["action"], tb["action"] = torch.tensor([-4, 1, 9]), torch.tensor([0, 1, 2])
    assert torch.equal(a.step(ta)["next", "observation"], b.step(tb)["next", "observation"])


def test_discrete_rollout_random_policy():
    env = UAVWorldEnv(batch_size=4, seed=0, discrete_actions=True, max_steps=30)
    data = env.rollout(40, break_when_any_done=False)
    assert data.shape == (4, 40)
    assert data["action"].dtype == torch.int64
    assert bool(((data["action"] >= 0) & (data["action"] <= 2)).all())
    assert torch.isfinite(data["next", "reward"]).all()
    assert bool((data["next", "speed"] == 20.0).all())


# -- devices ---------------------------------------------------------------------------------------------
def _smoke(device):
    env = UAVWorldEnv(batch_size=8, seed=0, device=device, sigma_xdot=5.0, sigma_ydot=5.0,
                      sigma_psidot_deg=2.0, max_steps=20)
    check_env_specs(env, seed=0)
    data = env.rollout(30, break_when_any_done=False)
    assert data.device == torch.device(device)
    for key in ("observation", "reward"):
        assert data["next", key].device.type == torch.device(device).type
        assert torch.isfinite(data["next", key]).all()
    assert bool((data["next", "outcome"] != Outcome.RUNNING).any())
    return data


def test_cpu_smoke():
    _smoke("cpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")
def test_cuda_smoke_and_matches_cpu_dynamics():
    _smoke("cuda")
    # same scenario, no randomness: CUDA and CPU agree to float32 precision
    outs = {}
    for dev in ("cpu", "cuda"):
        env = UAVWorldEnv(batch_size=2, seed=0, device=dev, scenario=_SCENARIO)
        td = env.reset()
        for _ in range(10):
            td["action"] = torch.tensor([[0.3, 0.2], [0.6, -0.5]], device=dev)
            td = env.step(td)["next"]
        outs[dev] = td
    for key in ("observation", "reward", "position"):
        torch.testing.assert_close(outs["cuda"][key].cpu(), outs["cpu"][key], rtol=1e-4, atol=1e-4)



# -- property: any finite action sequence keeps every output finite and inside its spec -------------
_finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
_edge = st.sampled_from([0.0, 1.0, -1.0, 0.5])


@settings(max_examples=15, deadline=None)
@given(actions=st.lists(st.tuples(st.one_of(_finite, _edge), st.one_of(_finite, _edge)),
                        min_size=1, max_size=15),
       disturbed=st.booleans(), seed=st.integers(0, 2**31 - 1))
def test_outputs_stay_in_spec_for_any_finite_actions(actions, disturbed, seed):
    kw = dict(sigma_xdot=10.0, sigma_ydot=10.0, sigma_psidot_deg=5.0) if disturbed else {}
    env = UAVWorldEnv(batch_size=3, seed=seed, **kw)
    td = env.reset()
    spec = env.observation_spec
    for a_v, a_phi in actions:
        td["action"] = torch.tensor([[a_v, a_phi], [a_phi, a_v], [1.0, a_phi]])
        nxt = env.step(td)["next"]
        for key in spec.keys():
            assert torch.isfinite(nxt[key].float()).all(), key
            if key in ("heading", "roll", "speed", "ranges", "outcome"):
                assert spec[key].is_in(nxt[key]), key
        assert torch.isfinite(nxt["reward"]).all()
        if nxt["done"].any():
            break
        td = nxt
