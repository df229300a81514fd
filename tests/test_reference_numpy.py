"""Cross-check of the batched torch world step against the per-world NumPy reference."""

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


def _assert_world_close(ref: dict, got: dict, *, rtol: float, atol: float) -> None:
    for key in ("position", "speed", "roll", "velocity", "threat_centres", "threat_velocities",
                "path_length", "dist_target"):
        np.testing.assert_allclose(got[key], ref[key], rtol=rtol, atol=atol, err_msg=key)
    # headings wrap at +-pi: compare on the circle
    dh = (got["heading"] - ref["heading"] + math.pi) % (2 * math.pi) - math.pi
    assert abs(dh) <= atol + rtol * math.pi
    assert int(got["steps"]) == int(ref["steps"])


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
            ref, ref_ranges, ref_reward = reference_step(world, action[i], eta_xy[i],
                                                         eta_psi[i], config)
            # params hold float32 constants (e.g. lambda_v): agreement to ~1e-6
            _assert_world_close(ref, got_worlds[i], rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(ranges[i].numpy(), ref_ranges, rtol=1e-5, atol=1e-4)
            assert float(reward[i]) == pytest.approx(ref_reward, rel=1e-5, abs=1e-5)
            assert int(got_worlds[i]["outcome"]) == int(ref["outcome"])
            counts[int(ref["outcome"])] += 1
        # keep stepping from the torch state; refresh finished worlds to keep variety
        done = nxt["outcome"] != Outcome.RUNNING
        fresh = _f64(_random_states(config, n, seed=int(rng.integers(1 << 30))))
        state = fresh.apply(lambda new, old: torch.where(
            done.view(-1, *([1] * (new.ndim - 1))), new, old), nxt)
    assert (counts > 0).all(), f"every outcome should occur, got {counts}"


def test_env_step_matches_reference_float32() -> None:
    """The TorchRL step path (float32) vs the reference, ~1e-4 relative, 320 world-steps."""
    n = 32
    env = UAVWorldEnv(batch_size=n, seed=7, num_threats=40, max_steps=60)
    config = env.config
    td = env.reset()
    rng = np.random.default_rng(0)
    mismatched, outcomes = 0, set()
    for _ in range(10):
        action = rng.uniform([0, -1], [1, 1], (n, 2)).astype(np.float32)
        worlds = worlds_from_state(td["state"])
        td["action"] = torch.as_tensor(action)
        td = env.step(td)
        nxt = td["next"]
        got = worlds_from_state(nxt["state"])
        for i, world in enumerate(worlds):
            ref, ref_ranges, ref_reward = reference_step(world, action[i], np.zeros(2), 0.0,
                                                         config)
            _assert_world_close(ref, got[i], rtol=1e-4, atol=1e-3)
            ranges = nxt["ranges"][i].numpy()
            close = np.isclose(ranges, ref_ranges, rtol=1e-4, atol=1e-3)
            if not close.all():  # a ray grazing a circle may flip between hit and miss
                mismatched += int((~close).sum())
                continue
            assert float(nxt["reward"][i]) == pytest.approx(ref_reward, rel=1e-4, abs=1e-4)
            assert int(nxt["outcome"][i]) == int(ref["outcome"])
            np.testing.assert_allclose(nxt["observation"][i].numpy(),
                                       reference_observe(ref, ref_ranges, config),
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
