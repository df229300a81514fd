"""Cross-check of the batched torch world step against the independent NumPy reference.

The reference (``uav_torchrl.envs.reference_numpy``) flies the exact circular arc of eq. (1)
over the control period; the torch step integrates it in ``substeps`` mid-heading chords.
So the two are compared in two parts, each with its own tolerance:

* **kinematics** (position, heading, speed, roll, velocity, path length) within the error of
  the torch scheme: a chord of a sub-step ``h = dt / n`` along its mid heading is shorter
  than the arc by ``v h (1 - sinc(w h / 2)) <= v h (w h)^2 / 24`` and has the arc chord's
  direction, so positions agree to ``v dt (w h)^2 / 24`` (``chord_error_bound``; up to
  ~2 mm for a hard turn at the 5 m/s turn-speed floor, ~0.2 mm at 45 m/s); the path length,
  the composite midpoint rule of ``|v u(psi) + eta|`` in torch, Gauss-Legendre in the
  reference, to ``dt h^2 max|f''| / 24`` (``f'' `` evaluated on a fine grid, x 2). Speed,
  roll and heading are exact in both schemes. On top: 1e-5 (float64 runs: the env's
  parameters are float32 constants, e.g. lambda_v) or 1e-4 relative / 1e-3 m absolute
  (the float32 env).
* **sensing, reward, outcome, observation** by the reference *at the torch step's own
  next state*: these share no integration error, so they agree to float rounding (1e-5;
  float32 env: 1e-4), except that a ray grazing a circle may flip between hit and miss
  in float32 (counted, at most 3 rays in 320 world-steps).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from uav_torchrl.envs import Outcome, UAVWorldConfig, UAVWorldEnv
from uav_torchrl.envs.deploy import deploy_random
from uav_torchrl.envs.reference_numpy import (
    chord_error_bound,
    front_ray_mask,
    reference_fly,
    reference_judge,
    reference_observe,
    reference_sense,
    reference_step,
    world_from_state,
    worlds_from_state,
)
from uav_torchrl.envs.world_step import sense, world_step


def _f64(td):
    return td.apply(lambda t: t.double() if t.is_floating_point() else t)


def _random_states(config: UAVWorldConfig, n: int, seed: int):
    """Deployed worlds with perturbed UAV states so that every outcome branch is exercised."""
    g = torch.Generator().manual_seed(seed)
    st = deploy_random(n, config, g, "cpu")
    r = np.random.default_rng(seed)
    (x0, x1), (y0, y1) = config.x_range, config.y_range
    pos = st["position"].numpy()
    # a quarter of the UAVs anywhere, some of them just inside the border
    k = n // 4
    pos[:k] = r.uniform([x0 - 1, y0 - 1], [x1 + 1, y1 + 1], (k, 2))
    pos[k:2 * k, 0] = r.choice([x0 + 0.5, x1 - 0.5], k)
    st["position"] = torch.as_tensor(pos)
    st["heading"] = torch.as_tensor(r.uniform(-math.pi, math.pi, n), dtype=torch.float32)
    st["speed"] = torch.as_tensor(r.uniform(0, config.v_max, n), dtype=torch.float32)
    st["roll"] = torch.as_tensor(r.uniform(-config.roll_limit, config.roll_limit, n),
                                 dtype=torch.float32)
    # some targets within reach, some episodes at the step limit
    tgt = st["target"].numpy()
    near = r.random(n) < 0.25
    tgt[near] = pos[near] + r.normal(0, 8, (near.sum(), 2))
    st["target"] = torch.as_tensor(tgt)
    st["dist_target"] = torch.linalg.vector_norm(st["target"] - st["position"], dim=-1)
    steps = r.integers(0, config.max_steps, n)
    steps[r.random(n) < 0.2] = config.max_steps - 1
    st["steps"] = torch.as_tensor(steps)
    return st


KINEMATIC_KEYS = ("position", "speed", "roll", "velocity", "threat_centres", "threat_velocities")


def _path_error_bound(world: dict, ref: dict, eta_xy, eta_psi, config) -> float:
    """Composite-midpoint error bound ``dt h^2 max|f''| / 24`` of the path length (m)."""
    v, psi0 = float(ref["speed"]), float(world["heading"])
    w = -(config.g / max(v, config.min_turn_speed)) * math.tan(float(ref["roll"])) + eta_psi
    s = np.linspace(0.0, config.dt, 65)
    psi = psi0 + w * s
    vel = np.stack((v * np.cos(psi) + eta_xy[0], v * np.sin(psi) + eta_xy[1]), -1)
    acc = w * v * np.stack((-np.sin(psi), np.cos(psi)), -1)  # d vel / ds
    jerk = -w * w * v * np.stack((np.cos(psi), np.sin(psi)), -1)
    f = np.maximum(np.linalg.norm(vel, axis=-1), 1e-9)
    # f = |vel|: f' = vel.acc / f, f'' = (|acc|^2 + vel.jerk - f'^2) / f
    f1 = (vel * acc).sum(-1) / f
    f2 = ((acc * acc).sum(-1) + (vel * jerk).sum(-1) - f1 * f1) / f
    h = config.dt / config.substeps
    return 2.0 * config.dt * h * h * float(np.abs(f2).max()) / 24.0


def _assert_kinematics_close(world: dict, ref: dict, got: dict, eta_xy, eta_psi, config, *,
                             rtol: float, atol: float) -> None:
    bound = chord_error_bound(float(ref["speed"]), float(ref["roll"]), float(eta_psi), config)
    tol = 1.5 * bound + atol
    for key in KINEMATIC_KEYS:
        np.testing.assert_allclose(got[key], ref[key], rtol=rtol, atol=tol, err_msg=key)
    path = _path_error_bound(world, ref, eta_xy, eta_psi, config)
    np.testing.assert_allclose(got["path_length"], ref["path_length"], rtol=rtol,
                               atol=path + atol, err_msg="path_length")
    # headings wrap at +-pi: compare on the circle
    dh = (got["heading"] - ref["heading"] + math.pi) % (2 * math.pi) - math.pi
    assert abs(dh) <= atol + rtol * math.pi


@pytest.mark.parametrize("discrete, min_speed", [(False, 0.0), (True, 0.0), (False, 12.0)])
def test_world_step_matches_reference_float64(discrete: bool, min_speed: float) -> None:
    """Pure world_step in float64 vs the reference over 320 random world-steps (with noise)."""
    config = UAVWorldConfig(num_threats=40, discrete_actions=discrete, max_steps=50,
                            min_speed=min_speed)
    env = UAVWorldEnv(config, seed=0)  # only for its params
    params = _f64(env.params)
    n, rng = 32, np.random.default_rng(1 + discrete)
    state = _f64(_random_states(config, n, seed=3 + discrete))
    counts = np.zeros(len(Outcome), dtype=int)
    worst = 0.0
    for _ in range(10):
        if discrete:
            action = rng.integers(0, 3, n)
            a_v = torch.zeros(n, dtype=torch.float64)
            a_phi = torch.as_tensor(action - 1.0)
        else:
            action = rng.uniform([-0.2, -1.2], [1.2, 1.2], (n, 2))  # also out of bounds
            a_v = torch.as_tensor(action[:, 0]).clamp(0, 1)
            a_phi = torch.as_tensor(action[:, 1]).clamp(-1, 1)
        eta_xy = rng.normal(0, 5, (n, 2))
        eta_psi = rng.normal(0, 0.1, n)
        nxt, ranges, reward, _ = world_step(
            state, a_v, a_phi, torch.as_tensor(eta_xy), torch.as_tensor(eta_psi), params,
            dt=config.dt, substeps=config.substeps, fixed_speed=discrete,
            sense_border=config.sense_border)
        got_worlds = worlds_from_state(nxt)
        for i, world in enumerate(worlds_from_state(state)):
            got = got_worlds[i]
            flown = reference_fly(world, action[i], eta_xy[i], eta_psi[i], config)
            _assert_kinematics_close(world, flown, got, eta_xy[i], eta_psi[i], config,
                                     rtol=1e-5, atol=1e-5)
            worst = max(worst, float(np.abs(got["position"] - flown["position"]).max()))
            # sensing, reward and outcome of the torch step's own next state
            ref_ranges = reference_sense(got, config)
            np.testing.assert_allclose(ranges[i].numpy(), ref_ranges, rtol=1e-5, atol=1e-4)
            judged, ref_reward = reference_judge(world, got, ref_ranges, config)
            assert float(reward[i]) == pytest.approx(ref_reward, rel=1e-5, abs=1e-5)
            assert int(got["outcome"]) == int(judged["outcome"])
            assert int(got["steps"]) == int(judged["steps"])
            assert float(got["dist_target"]) == pytest.approx(float(judged["dist_target"]), abs=1e-9)
            counts[int(judged["outcome"])] += 1
        # keep stepping from the torch state; refresh finished worlds to keep variety
        done = nxt["outcome"] != Outcome.RUNNING
        fresh = _f64(_random_states(config, n, seed=int(rng.integers(1 << 30))))
        state = fresh.apply(lambda new, old: torch.where(
            done.view(-1, *([1] * (new.ndim - 1))), new, old), nxt)
    assert (counts > 0).all(), f"every outcome should occur, got {counts}"
    assert worst > 1e-7, "the two integration schemes agree too well to be different"


def test_env_step_matches_reference_float32() -> None:
    """The TorchRL step path (float32) vs the reference, ~1e-4 relative, 320 world-steps."""
    n = 32
    env = UAVWorldEnv(batch_size=n, seed=7, num_threats=40, max_steps=60)
    config = env.config
    td = env.reset()
    rng = np.random.default_rng(0)
    mismatched, outcomes = 0, set()
    zero = np.zeros(2)
    for _ in range(10):
        action = rng.uniform([0, -1], [1, 1], (n, 2)).astype(np.float32)
        worlds = worlds_from_state(td["state"])
        td["action"] = torch.as_tensor(action)
        td = env.step(td)
        nxt = td["next"]
        got = worlds_from_state(nxt["state"])
        for i, world in enumerate(worlds):
            flown = reference_fly(world, action[i], zero, 0.0, config)
            _assert_kinematics_close(world, flown, got[i], zero, 0.0, config, rtol=1e-4,
                                     atol=1e-3)
            ref_ranges = reference_sense(got[i], config)
            ranges = nxt["ranges"][i].numpy()
            close = np.isclose(ranges, ref_ranges, rtol=1e-4, atol=1e-3)
            if not close.all():  # a ray grazing a circle may flip between hit and miss
                mismatched += int((~close).sum())
                continue
            judged, ref_reward = reference_judge(world, got[i], ref_ranges, config)
            assert float(nxt["reward"][i]) == pytest.approx(ref_reward, rel=1e-4, abs=1e-4)
            assert int(nxt["outcome"][i]) == int(judged["outcome"])
            np.testing.assert_allclose(nxt["observation"][i].numpy(),
                                       reference_observe(got[i], ref_ranges, config),
                                       rtol=1e-4, atol=1e-4)
        td = step_mdp(td)
        if nxt["done"].any():  # partial reset of the finished worlds, as in a collector
            td = env.reset(td.set("_reset", nxt["done"].clone()))
        outcomes.update(int(o) for o in nxt["outcome"].reshape(-1))
    assert mismatched <= 3
    assert {int(Outcome.RUNNING), int(Outcome.CRASH)} <= outcomes


def test_reset_sensing_and_observation_match_reference() -> None:
    env = UAVWorldEnv(batch_size=8, seed=3)
    td = env.reset()
    for i in range(8):
        world = world_from_state(td["state"], i)
        ref_ranges = reference_sense(world, env.config)
        np.testing.assert_allclose(td["ranges"][i].numpy(), ref_ranges, rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(td["observation"][i].numpy(),
                                   reference_observe(world, ref_ranges, env.config),
                                   rtol=1e-4, atol=1e-4)


def test_reference_hand_cases() -> None:
    """Closed-form checks of the reference itself (straight flight, ray hitting a wall/threat)."""
    config = UAVWorldConfig(num_threats=1, substeps=4)
    world = {
        "position": np.array([0.0, 0.0]), "heading": np.array(0.0), "roll": np.array(0.0),
        "speed": np.array(config.v_max), "velocity": np.array([config.v_max, 0.0]),
        "target": np.array([100.0, 0.0]), "threat_centres": np.array([[30.0, 0.0]]),
        "threat_velocities": np.zeros((1, 2)), "threat_radii": np.array([5.0]),
        "dist_target": np.array(100.0), "steps": np.array(0), "path_length": np.array(0.0),
        "outcome": np.array(0),
    }
    new, ranges, reward = reference_step(world, [0.0, 0.0], [0.0, 0.0], 0.0, config)
    dx = config.v_max * config.dt
    np.testing.assert_allclose(new["position"], [dx, 0.0])
    assert float(new["path_length"]) == pytest.approx(dx)
    mid = config.num_rays // 2  # 30 rays: the two middle rays are +-1.55 deg off the heading
    # middle rays hit the threat's front near 30 - 5 - dx
    assert ranges[mid] == pytest.approx(25.0 - dx, abs=0.05)
    # reward: r_A = dx, r_B = 1, r_C = 0, r_D = (D_f / D_s - 1)
    mu = config.reward_weights
    d_f = ranges[mid - 1:mid + 1].min()
    assert reward == pytest.approx(mu[0] * dx + mu[1] + mu[3] * (d_f / 40 - 1), rel=1e-9)
    # torch agrees on sensing of the same world
    td = TensorDict({k: torch.as_tensor(v).unsqueeze(0) for k, v in new.items()}, [1])
    env = UAVWorldEnv(config)
    assert torch.allclose(sense(_f64(td), _f64(env.params), True)[0].float(),
                          torch.as_tensor(ranges, dtype=torch.float32), atol=1e-4)


def test_reference_outside_world_reads_zero() -> None:
    config = UAVWorldConfig(num_threats=0)
    world = {"position": np.array([config.x_range[1] + 1.0, 0.0]), "heading": np.array(math.pi),
             "threat_centres": np.zeros((0, 2)), "threat_radii": np.zeros(0)}
    assert (reference_sense(world, config) == 0).all()


def _straight_world(config, heading=0.0, speed=20.0):
    return {
        "position": np.array([0.0, 0.0]), "heading": np.array(heading), "roll": np.array(0.0),
        "speed": np.array(speed), "velocity": np.array([speed * math.cos(heading),
                                                         speed * math.sin(heading)]),
        "target": np.array([100.0, 100.0]), "threat_centres": np.zeros((0, 2)),
        "threat_velocities": np.zeros((0, 2)), "threat_radii": np.zeros(0),
        "dist_target": np.array(math.hypot(100.0, 100.0)), "steps": np.array(0),
        "path_length": np.array(0.0), "outcome": np.array(0),
    }


def test_reference_flies_the_exact_circle_of_a_coordinated_turn():
    """Roll 45 deg at 20 m/s held (filters off): the UAV stays on the circle of radius
    v / |w| = v^2 / g around the centre right of its start heading, psi = psi_0 + w t, and
    the path is v t, to float64 rounding, over 30 periods (one and a half turns)."""
    config = UAVWorldConfig(num_threats=0, lambda_v=1.0, lambda_phi=1.0, max_steps=10_000)
    v = 20.0
    action = [1.0 - v / config.v_max, 0.5]  # speed v, roll 0.5 * 90 deg
    w = -config.g / v  # tan(45 deg) = 1; positive roll turns clockwise
    radius = v / abs(w)
    world = _straight_world(config, heading=0.3, speed=v)
    centre = np.array([radius * math.sin(0.3), -radius * math.cos(0.3)])  # right of heading
    for k in range(1, 31):
        world = reference_fly(world, action, [0.0, 0.0], 0.0, config)
        assert math.dist(world["position"], centre) == pytest.approx(radius, abs=1e-9)
        dh = math.remainder(float(world["heading"]) - (0.3 + w * k * config.dt), 2 * math.pi)
        assert dh == pytest.approx(0.0, abs=1e-12)
        assert float(world["path_length"]) == pytest.approx(v * k * config.dt, rel=1e-12)
        expected_v = v * np.array([math.cos(world["heading"]), math.sin(world["heading"])])
        np.testing.assert_allclose(world["velocity"], expected_v, atol=1e-12)


def test_reference_adds_the_held_disturbance_exactly():
    config = UAVWorldConfig(num_threats=0, lambda_v=1.0, lambda_phi=1.0)
    still = reference_fly(_straight_world(config), [1.0, 0.0], [3.0, -4.0], 0.0, config)
    # the UAV stopped (a_v = 1): it drifts with eta, path |eta| dt
    np.testing.assert_allclose(still["position"], [0.3, -0.4], atol=1e-15)
    assert float(still["path_length"]) == pytest.approx(0.5, rel=1e-14)


@pytest.mark.parametrize("speed, a_phi", [(5.0, 1.0), (20.0, -0.7), (45.0, 1.0)])
def test_torch_chords_converge_to_the_exact_arc(speed, a_phi):
    """The torch sub-step error shrinks as 1/n^2 towards the reference and stays within
    chord_error_bound: the reference is the limit, not a copy, of the torch scheme."""
    base = UAVWorldConfig(num_threats=0, lambda_v=1.0, lambda_phi=1.0,
                          min_turn_speed=5.0)
    world = _straight_world(base, heading=1.0, speed=speed)
    action = [1.0 - speed / base.v_max, a_phi]
    errors = {}
    for n in (4, 16):
        config = UAVWorldConfig.from_overrides(base, substeps=n)
        exact = reference_fly(world, action, [0.0, 0.0], 0.0, config)
        env = UAVWorldEnv(config, seed=0)
        state = TensorDict({k: torch.as_tensor(v).unsqueeze(0) for k, v in world.items()}, [1])
        nxt, *_ = world_step(_f64(state), torch.tensor([action[0]], dtype=torch.float64),
                             torch.tensor([action[1]], dtype=torch.float64),
                             torch.zeros(1, 2, dtype=torch.float64),
                             torch.zeros(1, dtype=torch.float64), _f64(env.params),
                             dt=config.dt, substeps=n, fixed_speed=False, sense_border=True)
        errors[n] = float(np.linalg.norm(nxt["position"][0].numpy() - exact["position"]))
        bound = chord_error_bound(float(exact["speed"]), float(exact["roll"]), 0.0, config)
        assert errors[n] <= bound * (1 + 1e-6) + 1e-7
        assert errors[n] >= 0.5 * bound - 1e-7  # the bound is the error's size, not slack
    assert errors[4] / errors[16] == pytest.approx(16.0, rel=0.05)


def test_front_cone_is_chosen_exactly():
    assert front_ray_mask(UAVWorldConfig()).sum() == 10  # |offset| <= 15 deg of 30 rays
    assert front_ray_mask(UAVWorldConfig(front_half_angle_deg=45.0)).all()
    assert not front_ray_mask(UAVWorldConfig(front_half_angle_deg=0.0)).any()  # no ray at 0
    odd = front_ray_mask(UAVWorldConfig(num_rays=31, front_half_angle_deg=0.0))
    assert odd.sum() == 1 and odd[15]
    # 7 rays over +-45 deg are 15 deg apart: the cone edge at 15 deg holds rays 2 and 4
    edge = front_ray_mask(UAVWorldConfig(num_rays=7, front_half_angle_deg=15.0))
    assert edge.tolist() == [False, False, True, True, True, False, False]


def test_reference_border_seen_from_an_edge():
    config = UAVWorldConfig(num_threats=0, num_rays=1)
    world = {"position": np.array([config.x_range[1], 0.0]), "threat_centres": np.zeros((0, 2)),
             "threat_radii": np.zeros(0)}
    inward = reference_sense({**world, "heading": np.array(math.pi)}, config)
    outward = reference_sense({**world, "heading": np.array(0.0)}, config)
    assert inward[0] == pytest.approx(config.sensor_range) and outward[0] == 0.0
