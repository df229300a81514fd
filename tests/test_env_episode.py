"""Episode logic: crash / border / hit / lost with exact geometry, bookkeeping, resets, seeding."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from uav_torchrl.envs import Outcome, Scenario, UAVWorldConfig, UAVWorldEnv

A_V, V = 0.6, 18.0  # (1 - 0.6) * 45 = 18 m/s: the speed is at equilibrium from the start
STEP = V * 0.1  # 1.8 m per control period


def _env(threats=(), radii=(), start=(0.0, -100.0), target=(0.0, 150.0), heading=None, b=1,
         seed=0, velocities=None, **kw):
    scenario = Scenario(threat_centers=[list(c) for c in threats], threat_radii=list(radii),
                        start=list(start), target=list(target), start_heading=heading,
                        threat_velocities=velocities)
    kw.setdefault("initial_speed", V)
    return UAVWorldEnv(batch_size=b, seed=seed, scenario=scenario, **kw)


def _action(b, a_v=A_V, a_phi=0.0):
    return TensorDict({"action": torch.tensor([a_v, a_phi]).expand(b, 2).clone()}, batch_size=[b])


def _run_until_done(env, max_steps=2000, a_v=A_V, a_phi=0.0):
    out = env.reset()
    outs = []
    for _ in range(max_steps):
        out = env.step(out.update(_action(env.num_worlds, a_v, a_phi)))["next"]
        outs.append(out)
        if out["done"].any():
            break
    return outs


def _check_final(out, outcome, terminated):
    assert out["outcome"].item() == outcome
    assert out["done"].item()
    assert out["terminated"].item() is terminated
    assert out["truncated"].item() is (not terminated)


# -- outcomes with exact geometry -----------------------------------------------------------------
@pytest.mark.parametrize("radius", [10.9, 6.3, 15.05])
def test_straight_into_threat_crashes_at_predicted_step(radius):
    # threat centred at the origin, UAV from (0, -100) flying +y: crash once y >= -radius
    expected = math.ceil((100.0 - radius) / STEP)
    margin = min(abs(-100 + k * STEP + radius) for k in (expected - 1, expected))
    assert margin > 0.05, "choose a radius away from the step boundary"
    env = _env(threats=[(0.0, 0.0)], radii=[radius], heading=math.pi / 2)
    outs = _run_until_done(env)
    assert len(outs) == expected
    _check_final(outs[-1], Outcome.CRASH, True)
    assert all(o["outcome"].item() == Outcome.RUNNING and not o["done"].item() for o in outs[:-1])
    assert outs[-1]["position"][0, 1].item() == pytest.approx(-100 + expected * STEP, abs=1e-3)


def test_crash_into_moving_threat():
    # the threat comes at the UAV head-on at 5 m/s: closing speed 23 m/s
    radius = 10.0
    closing = (V + 5.0) * 0.1
    expected = math.ceil((100.0 - radius - 0.0) / closing)
    env = _env(threats=[(0.0, 0.0)], radii=[radius], heading=math.pi / 2, velocities=[(0.0, -5.0)])
    outs = _run_until_done(env)
    assert len(outs) == expected
    _check_final(outs[-1], Outcome.CRASH, True)


@pytest.mark.parametrize(
    "start,heading,border_dist",
    [((0.0, 150.0), math.pi / 2, 50.0), ((0.0, -170.0), -math.pi / 2, 30.0),
     ((100.0, 0.0), 0.0, 50.0), ((-120.5, 30.0), math.pi, 29.5)],
)
def test_flying_out_of_the_world_crashes(start, heading, border_dist):
    target = (0.0, -150.0) if start[1] > 0 else (0.0, 150.0)
    if abs(start[0]) > 50:
        target = (-start[0], 100.0)
    expected = math.floor(border_dist / STEP) + 1  # first step strictly beyond the border
    env = _env(start=start, target=target, heading=heading)
    outs = _run_until_done(env)
    assert len(outs) == expected
    _check_final(outs[-1], Outcome.CRASH, True)
    lo, hi = env.params["bounds"][0::2], env.params["bounds"][1::2]
    p = outs[-1]["position"][0]
    assert bool(((p < lo) | (p > hi)).any())
    p = outs[-2]["position"][0]
    assert bool(((p >= lo) & (p <= hi)).all())
    assert torch.equal(outs[-1]["ranges"], torch.zeros(1, 30))  # outside the world: zero ranges


def test_reaching_the_target_is_a_hit():
    # target 150 m ahead, target radius 10: hit once 140 m are flown
    expected = math.ceil(140.0 / STEP)
    env = _env(start=(0.0, -100.0), target=(0.0, 50.0))  # start heading: towards the target
    outs = _run_until_done(env)
    assert len(outs) == expected
    _check_final(outs[-1], Outcome.HIT, True)
    dist = math.dist(outs[-1]["position"][0].tolist(), (0.0, 50.0))
    assert dist <= 10.0 < math.dist(outs[-2]["position"][0].tolist(), (0.0, 50.0))


@pytest.mark.parametrize("target_radius", [5.0, 20.0])
def test_target_radius_is_configurable(target_radius):
    expected = math.ceil((150.0 - target_radius) / STEP)
    env = _env(start=(0.0, -100.0), target=(0.0, 50.0), target_radius=target_radius)
    outs = _run_until_done(env)
    assert len(outs) == expected
    _check_final(outs[-1], Outcome.HIT, True)


def test_max_steps_is_lost_truncated_not_terminated():
    env = _env(start=(0.0, -150.0), target=(0.0, 150.0), max_steps=25)
    outs = _run_until_done(env)
    assert len(outs) == 25
    _check_final(outs[-1], Outcome.LOST, False)
    assert outs[-1]["flight_time"].item() == pytest.approx(2.5)


def test_crash_beats_lost_and_hit_on_the_same_step():
    # crash and T on the same step: crash
    env = _env(threats=[(0.0, 0.0)], radii=[10.9], heading=math.pi / 2,
               max_steps=math.ceil((100.0 - 10.9) / STEP))
    outs = _run_until_done(env)
    _check_final(outs[-1], Outcome.CRASH, True)
    # hit and T on the same step: hit
    env = _env(start=(0.0, -100.0), target=(0.0, 50.0), max_steps=math.ceil(140.0 / STEP))
    outs = _run_until_done(env)
    _check_final(outs[-1], Outcome.HIT, True)


def test_exactly_one_outcome_per_finished_episode_in_rollouts():
    env = UAVWorldEnv(batch_size=32, seed=4, max_steps=50, threat_density=0.3)
    gen = torch.Generator().manual_seed(0)

    def policy(td):
        b = td.batch_size[0]
        a = torch.rand(b, 2, generator=gen)
        td["action"] = torch.stack((a[:, 0] * 0.5, 2 * a[:, 1] - 1), -1)
        return td

    data = env.rollout(120, policy, break_when_any_done=False)
    nxt = data["next"]
    outcome = nxt["outcome"].squeeze(-1)
    done, term, trunc = (nxt[k].squeeze(-1) for k in ("done", "terminated", "truncated"))
    assert torch.equal(done, term | trunc)
    assert not bool((term & trunc).any())
    assert torch.equal(term, (outcome == Outcome.HIT) | (outcome == Outcome.CRASH))
    assert torch.equal(trunc, outcome == Outcome.LOST)
    assert torch.equal(done, outcome != Outcome.RUNNING)
    counts = {o: int((outcome == o).sum()) for o in Outcome if o != Outcome.RUNNING}
    assert counts[Outcome.CRASH] > 0 and counts[Outcome.LOST] > 0
    # per world: number of finished episodes == number of auto-resets (steps count restarts)
    flight = nxt["flight_time"].squeeze(-1)
    steps = torch.round(flight / 0.1).long()
    torch.testing.assert_close(flight, steps.float() * 0.1)
    assert bool((steps <= 50).all()) and bool((steps >= 1).all())
    assert torch.equal(done, (outcome != Outcome.RUNNING))
    # after a done step the next step starts a new episode at step 1
    follow = done[:, :-1]
    assert bool((steps[:, 1:][follow] == 1).all())
    assert bool((steps[:, 1:][~follow] == steps[:, :-1][~follow] + 1).all())
    # root (post-reset) outcome is always RUNNING
    assert bool((data["outcome"] == Outcome.RUNNING).all())


def test_bookkeeping_path_length_and_flight_time():
    env = _env(start=(0.0, -150.0), target=(0.0, 150.0), b=2)
    out = env.reset()
    for k in range(1, 41):
        out = env.step(out.update(_action(2)))["next"]
        assert out["flight_time"][0].item() == pytest.approx(k * 0.1, rel=1e-6)
        assert out["path_length"][0].item() == pytest.approx(V * k * 0.1, rel=1e-5)
    # a turning flight: path length is still v * t (arc length), not the chord
    env = _env(start=(0.0, 0.0), target=(0.0, 150.0), heading=0.0)
    out = env.reset()
    for _ in range(40):
        out = env.step(out.update(_action(1, A_V, 0.5)))["next"]
    assert out["path_length"].item() == pytest.approx(V * 4.0, rel=1e-5)
    chord = math.dist(out["position"][0].tolist(), (0.0, 0.0))
    assert chord < 0.9 * V * 4.0
    # reset zeroes the bookkeeping
    r = env.reset()
    assert r["path_length"].item() == 0.0 and r["flight_time"].item() == 0.0
    assert r["outcome"].item() == Outcome.RUNNING


# -- partial reset -----------------------------------------------------------------------------------
def _advance(env, steps, seed=0):
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    for _ in range(steps):
        a = torch.rand(env.num_worlds, 2, generator=gen)
        td["action"] = torch.stack((0.3 + 0.3 * a[:, 0], 0.4 * a[:, 1] - 0.2), -1)
        td = step_mdp(env.step(td))
    return td


@pytest.mark.parametrize("mask_shape", ["flat", "column"])
def test_partial_reset_leaves_other_worlds_untouched(mask_shape):
    b = 6
    env = UAVWorldEnv(batch_size=b, seed=7, max_steps=500)
    td = _advance(env, 5)
    before = td.clone()
    mask = torch.tensor([True, False, False, True, False, True])
    reset_mask = mask if mask_shape == "flat" else mask.unsqueeze(-1)
    keep = ~mask

    # through the public API, carrying the previous outputs (the world state included)
    out = env.reset(td.set("_reset", reset_mask))
    for key in before.keys(True, True):
        assert torch.equal(out[key][keep], before[key][keep]), key
    for key in ("position", "target", "threat_centres", "threat_radii"):
        assert not torch.equal(out["state", key][mask], before["state", key][mask]), key
    assert bool((out["state", "steps"][mask] == 0).all())
    assert bool((out["state", "steps"][keep] == 5).all())
    assert not out["done"].any()

    # the auto-reset path (only the mask reaches _reset) gives the same worlds
    env2 = UAVWorldEnv(batch_size=b, seed=7, max_steps=500)
    td2 = _advance(env2, 5)
    out2 = env2.reset(td2.set("_reset", reset_mask), select_reset_only=True)
    assert (out2 == out).all()

    # stepping on: the untouched worlds continue exactly as without the reset
    env4 = UAVWorldEnv(batch_size=b, seed=7, max_steps=500)
    td4 = _advance(env4, 5)
    act = torch.tensor([[0.4, 0.1]]).expand(b, 2).clone()
    td4["action"] = act
    ref = env4.step(td4)["next"]
    out["action"] = act
    got = env.step(out)["next"]
    for key in ("observation", "reward", "position", "ranges"):
        assert torch.equal(got[key][keep], ref[key][keep]), key


def test_partial_reset_takes_the_next_deployments_of_the_pool():
    """Resetting k worlds consumes exactly k pre-drawn deployments, in world order."""
    b = 6
    partial = UAVWorldEnv(batch_size=b, seed=3)
    full = UAVWorldEnv(batch_size=b, seed=3)
    td = partial.reset()
    full.reset()
    mask = torch.tensor([False, True, False, False, True, False])
    got = partial.reset(td.set("_reset", mask))
    expected = full.reset()  # deployments b .. 2b-1: the masked worlds took b and b + 1
    for key in ("position", "target", "threat_centres", "threat_velocities", "threat_radii"):
        assert torch.equal(got["state", key][mask], expected["state", key][:2]), key
    # ... and the pool goes on from there: the next full reset starts at deployment b + 2
    nxt = partial.reset()
    assert torch.equal(nxt["state", "position"][: b - 2], expected["state", "position"][2:])


def test_pool_refills_and_stays_reproducible():
    """Many resets run through several refills of the ring pool, identically for one seed."""
    def positions(env, n):
        return torch.stack([env.reset()["state", "position"] for _ in range(n)])

    a = UAVWorldEnv(batch_size=300, seed=11, num_threats=2)  # chunk 300, pool 1200 worlds
    first = positions(a, 12)  # 3600 deployments: refills happen
    b = UAVWorldEnv(batch_size=300, seed=11, num_threats=2)
    assert torch.equal(positions(b, 12), first)
    assert len({tuple(p) for p in first.reshape(-1, 2).tolist()}) == 3600  # never re-served


def test_rollout_auto_reset_only_resets_done_worlds():
    b = 8
    # worlds with a threat on the path crash quickly; the others fly on
    env = UAVWorldEnv(batch_size=b, seed=1, max_steps=1000, num_threats=0,
                      min_start_target_distance=200.0, initial_speed=V)
    action = torch.tensor([[A_V, 0.0]]).expand(b, 2).clone()

    def policy(td):
        td["action"] = action
        return td

    data = env.rollout(120, policy, break_when_any_done=False)
    done = data["next", "done"].squeeze(-1)  # [b, T]
    assert done.any(), "some world should leave the world or hit the target"
    assert not done.all(-1).all()
    for w in range(b):
        for t in range(data.shape[1] - 1):
            if done[w, t]:
                # a fresh world: root of t+1 differs from next of t, step count restarts
                assert data["flight_time"][w, t + 1].item() == 0.0
                assert data["path_length"][w, t + 1].item() == 0.0
                assert not torch.equal(data["position"][w, t + 1], data["next", "position"][w, t])
                assert not torch.equal(data["target"][w, t + 1], data["next", "target"][w, t])
                assert data["outcome"][w, t + 1].item() == Outcome.RUNNING
            else:
                for key in ("observation", "position", "target", "path_length"):
                    assert torch.equal(data[key][w, t + 1], data["next", key][w, t]), key


# -- seeding -----------------------------------------------------------------------------------------
def _trajectory(env, steps=40):
    gen = torch.Generator().manual_seed(123)
    td = env.reset()
    obs = [td["observation"]]
    for _ in range(steps):
        a = torch.rand(env.num_worlds, 2, generator=gen)
        td["action"] = torch.stack((0.5 * a[:, 0], 2 * a[:, 1] - 1), -1)
        td = env.step(td)
        obs.append(td["next", "observation"])
        obs.append(td["next", "reward"])
        td = step_mdp(td)
    return torch.cat([o.flatten() for o in obs])


@pytest.mark.parametrize("disturbed", [False, True])
def test_same_seed_bit_identical(disturbed):
    kw = dict(sigma_xdot=10.0, sigma_ydot=10.0, sigma_psidot_deg=5.0) if disturbed else {}
    a = _trajectory(UAVWorldEnv(batch_size=4, seed=42, **kw))
    b = _trajectory(UAVWorldEnv(batch_size=4, seed=42, **kw))
    assert torch.equal(a, b)
    c = _trajectory(UAVWorldEnv(batch_size=4, seed=43, **kw))
    assert not torch.equal(a, c)


def test_disturbed_scenario_seeds():
    kw = dict(sigma_xdot=10.0, sigma_ydot=10.0, sigma_psidot_deg=5.0)
    a = _trajectory(_env(seed=5, b=2, **kw))
    assert torch.equal(a, _trajectory(_env(seed=5, b=2, **kw)))
    assert not torch.equal(a, _trajectory(_env(seed=6, b=2, **kw)))
    assert torch.equal(_trajectory(_env(seed=5, b=2)), _trajectory(_env(seed=6, b=2)))


def test_set_seed_reproducibility():
    env = UAVWorldEnv(batch_size=3, seed=0, sigma_xdot=5.0, sigma_ydot=5.0, sigma_psidot_deg=2.0)
    env.set_seed(99)
    a = _trajectory(env)
    b = _trajectory(env)  # RNG moved on: a different sample
    assert not torch.equal(a, b)
    env.set_seed(99)
    assert torch.equal(_trajectory(env), a)
    other = UAVWorldEnv(batch_size=3, seed=1234, sigma_xdot=5.0, sigma_ydot=5.0, sigma_psidot_deg=2.0)
    other.set_seed(99)
    assert torch.equal(_trajectory(other), a)
    # the returned "next seed" follows torchrl's convention (an int, different from the input)
    nxt = env.set_seed(99)
    assert isinstance(nxt, int)


def test_seed_is_local_to_the_env():
    torch.manual_seed(0)
    a = _trajectory(UAVWorldEnv(batch_size=2, seed=8))
    torch.manual_seed(1)
    torch.rand(100)
    b = _trajectory(UAVWorldEnv(batch_size=2, seed=8))
    assert torch.equal(a, b)


def test_state_dict_round_trip_continues_bit_identically():
    """The env's state_dict (generators, pool, disturbances) + the last tensordict resume a run."""
    import copy

    import torch

    from uav_torchrl.envs import UAVWorldEnv

    kw = dict(batch_size=4, num_threats=6, sigma_xdot=3.0, sigma_psidot_deg=2.0)
    env = UAVWorldEnv(seed=3, **kw)
    actions = torch.rand(40, 4, 2) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0])
    td = env.reset()
    for a in actions[:6]:
        td = env.step_and_maybe_reset(td.set("action", a))[1]
    saved = copy.deepcopy(env.state_dict())
    saved_td = td.clone()
    rest = []
    for a in actions[6:]:
        out, td = env.step_and_maybe_reset(td.set("action", a))
        rest.append(out["next"].clone())
    assert any(r["done"].any() for r in rest)  # the comparison crosses auto-resets
    other = UAVWorldEnv(seed=99, **kw)
    other.load_state_dict(saved)
    td2 = saved_td
    for a, expected in zip(actions[6:], rest):
        out, td2 = other.step_and_maybe_reset(td2.set("action", a))
        assert (out["next"] == expected).all()


@pytest.mark.parametrize("fixed", [False, True])
def test_fused_step_and_maybe_reset_equals_torchrl_generic_path(fixed):
    """UAVWorldEnv's one-call step_and_maybe_reset gives what EnvBase's step + maybe_reset
    (masked reset from the pool) gives, bit for bit, auto-resets included."""
    from torchrl.envs import EnvBase

    from uav_torchrl.envs.deploy import deploy_from_seeds

    kw = dict(batch_size=5, num_threats=9, max_steps=12, sigma_xdot=1.0,
              output_reward_terms=True, output_front_distance=True)
    if fixed:
        kw["scenarios"] = deploy_from_seeds(range(5), UAVWorldConfig(num_threats=9))
    fused, generic = UAVWorldEnv(seed=4, **kw), UAVWorldEnv(seed=4, **kw)
    gen = torch.Generator().manual_seed(0)
    ta, tb = fused.reset(), generic.reset()
    resets = 0
    for _ in range(30):
        a = torch.rand(5, 2, generator=gen) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0])
        oa, ta = fused.step_and_maybe_reset(ta.set("action", a))
        ob, tb = EnvBase._step_and_maybe_reset(generic, tb.set("action", a.clone()))
        # the generic path pads the root's stale "action" of reset worlds with 0 (TorchRL's
        # _update_during_reset); the policy writes a new one anyway
        assert (oa == ob).all() and (ta.exclude("action") == tb.exclude("action")).all()
        assert set(ta.keys(True, True)) == set(tb.keys(True, True))
        resets += int(oa["next", "done"].sum())
    assert resets >= 5
