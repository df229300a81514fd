"""Property-based fuzzing of ``UAVWorldEnv`` with extreme and malformed inputs (hypothesis).

Properties, for every generated case:

* **actions** (any shape, dtype and value: huge, tiny, subnormal, -0.0, NaN, inf): the step
  is valid -- the same as the step with the action clipped to [0, 1] x [-1, 1], finite
  observations and ranges in [0, D_s] -- or raises ``ValueError`` / ``TypeError`` whose
  message names the action;
* **configs** (any field, in or far out of range, wrong types): ``UAVWorldConfig`` raises
  ``ValueError`` / ``TypeError`` naming the field, or the env it builds resets and steps
  with finite observations;
* **scenarios** (threats anywhere, of any size, starts and targets inside or outside the
  world, NaN): ``ValueError`` naming the ``Scenario`` field, or finite episodes;
* **no leaks between the worlds of a batch**: changing world j's action, or resetting world
  j, never changes another world's next state (bit for bit), disturbances on.

Time is bounded: each test has a fixed ``max_examples`` and the whole module runs in about
20 s on a 2-core machine (``derandomize=True``: the same cases in every run, no example
database written).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from tensordict import TensorDict

from uav_torchrl.envs import Scenario, UAVWorldConfig, UAVWorldEnv

_BASE = settings(deadline=None, derandomize=True, database=None, print_blob=True,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def fuzz(max_examples: int) -> settings:
    return settings(_BASE, max_examples=max_examples)
B = 3

extreme_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    # float32 values exactly (1e30 or 1e-45 as Python floats do not round-trip, and newer
    # hypothesis releases refuse array elements that change when stored)
    st.sampled_from([float(np.float32(v)) for v in
                     (0.0, -0.0, 1.0, -1.0, 0.5, 1e-45, -1e-45, 1e30, -1e30, 3.4e38, -3.4e38)]),
)


def _finite_outputs(out, config: UAVWorldConfig) -> None:
    assert torch.isfinite(out["observation"]).all(), out["observation"]
    ranges = out["ranges"]
    assert ((ranges >= 0) & (ranges <= config.sensor_range)).all(), ranges
    for key in ("position", "velocity", "heading", "roll", "speed", "path_length"):
        assert torch.isfinite(out[key]).all(), key
    if "reward" in out.keys():
        assert torch.isfinite(out["reward"]).all()


def _step(env: UAVWorldEnv, td, action) -> TensorDict:
    return env.step(td.clone().set("action", action))["next"]


# -- actions ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def env():
    env = UAVWorldEnv(batch_size=B, seed=0, num_threats=6)
    return env, env.reset()


@fuzz(60)
@given(value=hnp.arrays(np.float32, (B, 2), elements=extreme_floats))
def test_any_float_action_is_a_clipped_step_or_names_the_bad_value(env, value):
    env, td = env
    action = torch.as_tensor(value)
    if not np.isfinite(value).all():
        with pytest.raises(ValueError, match="action.*non-finite"):
            _step(env, td, action)
        return
    out = _step(env, td, action)
    _finite_outputs(out, env.config)
    clipped = torch.stack((action[:, 0].clamp(0, 1), action[:, 1].clamp(-1, 1)), -1)
    same = _step(env, td, clipped)
    for key in ("position", "heading", "speed", "roll", "observation", "reward"):
        torch.testing.assert_close(out[key], same[key], rtol=0, atol=0, msg=key)


@fuzz(40)
@given(lead=st.sampled_from([B, B, B, 0, 1, B + 1]),
       rest=st.lists(st.integers(0, 4), min_size=0, max_size=2).map(tuple),
       dtype=st.sampled_from([torch.float16, torch.bfloat16, torch.float32, torch.float64,
                              torch.int64, torch.int32, torch.uint8, torch.bool]))
def test_malformed_action_shape_or_dtype(env, lead, rest, dtype):
    env, td = env
    action = torch.zeros((lead, *rest), dtype=dtype)
    if lead != B:  # the tensordict itself refuses an entry that does not fit the B worlds
        with pytest.raises(RuntimeError, match="'action'"):
            _step(env, td, action)
        return
    if rest != (2,):
        with pytest.raises(ValueError, match=r"action of shape \(3"):
            _step(env, td, action)
        return
    try:
        out = _step(env, td, action)
    except (ValueError, TypeError) as err:
        assert "action" in str(err) and str(dtype).split(".")[-1] in str(err)
        return
    _finite_outputs(out, env.config)
    # a zero action of any dtype is the float action (0, 0)
    same = _step(env, td, torch.zeros(B, 2))
    torch.testing.assert_close(out["position"], same["position"], rtol=0, atol=0)


@fuzz(30)
@given(value=hnp.arrays(np.int64, (B,), elements=st.integers(-(2**62), 2**62)))
def test_discrete_actions_any_integer_is_a_roll_command(value):
    env = _discrete_env()
    td = env.reset()
    out = _step(env, td, torch.as_tensor(value))
    _finite_outputs(out, env.config)
    clipped = _step(env, td, torch.as_tensor(np.clip(value, 0, 2)))
    torch.testing.assert_close(out["roll"], clipped["roll"], rtol=0, atol=0)


_DISCRETE: list[UAVWorldEnv] = []


def _discrete_env() -> UAVWorldEnv:
    if not _DISCRETE:
        _DISCRETE.append(UAVWorldEnv(batch_size=B, seed=1, num_threats=3, discrete_actions=True))
    return _DISCRETE[0]


def test_discrete_env_refuses_float_actions():
    env = _discrete_env()
    with pytest.raises(TypeError, match="action.*float32"):
        _step(env, env.reset(), torch.ones(B))


# -- no leaks between worlds ------------------------------------------------------------------
@pytest.fixture(scope="module")
def disturbed():
    env = UAVWorldEnv(batch_size=B, seed=2, num_threats=10, sigma_xdot=10.0, sigma_ydot=10.0,
                      sigma_psidot_deg=5.0)
    return env, env.reset()


@fuzz(40)
@given(base=hnp.arrays(np.float32, (B, 2), elements=st.floats(-2, 2, width=32)),
       other=hnp.arrays(np.float32, (2,), elements=extreme_floats.filter(math.isfinite)),
       j=st.integers(0, B - 1), steps=st.integers(0, 3))
def test_world_j_action_never_changes_other_worlds(disturbed, base, other, j, steps):
    env, td = disturbed
    td = td.clone()
    for _ in range(steps):  # somewhere into the episodes
        td = _step(env, td, torch.as_tensor(base))
    changed = base.copy()
    changed[j] = other
    noise = env.noise_rng.get_state()
    a = _step(env, td, torch.as_tensor(base))
    env.noise_rng.set_state(noise)  # the same disturbance draws for both
    b = _step(env, td, torch.as_tensor(changed))
    keep = [i for i in range(B) if i != j]
    for key, value in a.items(True, True):
        torch.testing.assert_close(b[key][keep], value[keep], rtol=0, atol=0, msg=str(key))


@fuzz(15)
@given(mask=st.lists(st.booleans(), min_size=B, max_size=B), steps=st.integers(1, 3))
def test_partial_reset_leaves_other_worlds_untouched(disturbed, mask, steps):
    env, td = disturbed
    td = td.clone()
    for _ in range(steps):
        td = _step(env, td, torch.full((B, 2), 0.3))
    reset = torch.tensor(mask).unsqueeze(-1)
    out = env.reset(td.clone().set("_reset", reset))
    keep = ~reset.squeeze(-1)
    for key in ("state", "observation", "ranges", "position"):
        got, before = out[key], td[key]
        if isinstance(got, torch.Tensor):
            torch.testing.assert_close(got[keep], before[keep], rtol=0, atol=0, msg=key)
        else:
            for k, v in got.items(True, True):
                torch.testing.assert_close(v[keep], before[k][keep], rtol=0, atol=0, msg=str(k))
    _finite_outputs(out, env.config)


# -- configs ------------------------------------------------------------------------------------
FIELDS = {f.name: f for f in dataclasses.fields(UAVWorldConfig)}
SKIP = {"compile_step", "check_actions", "output_kinematics", "output_threats", "output_front_distance",
        "output_reward_terms", "discrete_actions", "sense_border"}
weird = st.one_of(extreme_floats, st.integers(-3, 5), st.sampled_from(["3", None, True, [], (1,)]))


def _value_for(name: str):
    """Half of the time near the default (scaled by 0..3: mostly valid worlds), else weird."""
    default = getattr(UAVWorldConfig(), name)
    if isinstance(default, tuple):
        scaled = st.tuples(*[st.floats(0, 3).map(lambda k, d=d: k * d) for d in default])
        return st.one_of(scaled, st.tuples(*[weird] * len(default)), st.tuples(weird),
                         st.just(()))
    if isinstance(default, int):
        return st.one_of(st.integers(0, 3 * default), weird)
    if isinstance(default, float):
        return st.one_of(st.floats(0, 3).map(lambda k: k * default), weird)
    return st.one_of(st.floats(0, 1), weird)  # threat_density


@st.composite
def _overrides(draw):
    names = draw(st.lists(st.sampled_from(sorted(set(FIELDS) - SKIP)), min_size=1, max_size=3,
                          unique=True))
    return {n: draw(_value_for(n)) for n in names}


@fuzz(60)
@given(overrides=_overrides())
def test_any_config_is_a_clear_error_or_a_working_world(overrides):
    try:
        config = UAVWorldConfig(**{"num_threats": 3, **overrides})
    except (ValueError, TypeError) as err:
        assert any(name in str(err) for name in overrides), (overrides, err)
        event("config refused")
        return
    event("world built")
    if config.threat_count > 60:
        return  # a valid but huge world: too slow to step here
    env = UAVWorldEnv(config, batch_size=2, seed=0, compile_step=False)
    td = env.reset()
    _finite_outputs(td, config)
    for _ in range(3):
        action = (torch.ones(2, dtype=torch.int64) if config.discrete_actions
                  else torch.tensor([[0.2, 0.9], [1.0, -1.0]]))
        td = _step(env, td, action)
        _finite_outputs(td, config)


# -- scenarios ----------------------------------------------------------------------------------
inside_x, inside_y = st.floats(-149, 149), st.floats(-199, 199)
bad_number = st.sampled_from([math.nan, math.inf, -math.inf, 1e39, -1e39])


@st.composite
def _scenario(draw):
    """A scenario inside the world, then (most of the time) one field made bad: outside the
    world, not a number, beyond float32, of the wrong length, or physically impossible."""
    n = draw(st.integers(0, 4))
    kw = dict(
        threat_centers=[[draw(inside_x), draw(inside_y)] for _ in range(n)],
        threat_radii=[draw(st.floats(0, 30)) for _ in range(n)],
        threat_velocities=draw(st.one_of(st.none(), st.just(
            [[draw(st.floats(-10, 10)), draw(st.floats(-10, 10))] for _ in range(n)]))),
        start=[draw(inside_x), draw(inside_y)], target=[draw(inside_x), draw(inside_y)],
        start_heading=draw(st.one_of(st.none(), st.floats(-10, 10), st.floats(-1e300, 1e300),
                                     st.sampled_from([3.5e38, -1e39, 1e300]))),  # > float32
        start_speed=draw(st.one_of(st.none(), st.floats(0, 45))),
    )
    broken = draw(st.sampled_from([None, None, None, "start", "target", "threat_centers",
                                   "threat_radii", "threat_velocities", "start_heading",
                                   "start_speed", "shape"]))
    if broken in ("start", "target"):
        kw[broken][draw(st.integers(0, 1))] = draw(st.one_of(bad_number, st.floats(150, 1e6),
                                                            st.floats(-1e6, -200)))
    elif broken in ("threat_centers", "threat_velocities") and n:
        if kw[broken] is None:
            kw[broken] = [[0.0, 0.0] for _ in range(n)]
        kw[broken][draw(st.integers(0, n - 1))][draw(st.integers(0, 1))] = draw(bad_number)
    elif broken == "threat_radii" and n:
        kw[broken][draw(st.integers(0, n - 1))] = draw(st.one_of(bad_number, st.floats(-1e6, -1e-9)))
    elif broken == "start_heading":
        kw[broken] = draw(bad_number.filter(lambda v: not math.isfinite(v)))
    elif broken == "start_speed":
        kw[broken] = draw(st.one_of(bad_number, st.floats(45.001, 1e6), st.floats(-1e6, -1e-9)))
    elif broken == "shape" and n:
        kw["threat_radii"] = kw["threat_radii"][:-1]
    return Scenario(**kw)


@fuzz(80)
@given(scenario=_scenario())
def test_any_scenario_is_a_clear_error_or_finite_episodes(scenario):
    try:
        env = UAVWorldEnv(batch_size=2, seed=0, scenario=scenario, compile_step=False)
    except ValueError as err:
        assert "Scenario." in str(err), err
        event("scenario refused")
        return
    event("scenario flown")
    numbers = [*scenario.start, *scenario.target, *scenario.threat_radii,
               *(x for c in scenario.threat_centers for x in c),
               *(x for v in scenario.threat_velocities or () for x in v)]
    assert all(math.isfinite(x) for x in numbers), f"accepted a non-finite scenario {scenario}"
    td = env.reset()
    _finite_outputs(td, env.config)
    for _ in range(3):
        td = _step(env, td, torch.tensor([[0.0, 1.0], [1.0, -0.5]]))
        _finite_outputs(td, env.config)
