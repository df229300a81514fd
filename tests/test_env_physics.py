"""UAV and threat motion against closed forms (paper eqs. (1)-(2))."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from uav_torchrl.envs import Scenario, UAVWorldEnv
from uav_torchrl.envs.dynamics import integrate_uav, low_pass, move_threats, wrap_angle

G = 9.81
F64 = torch.float64


def _integrate(position, heading, speed, roll, steps, *, dt=0.1, substeps=4, min_turn_speed=5.0,
               eta_xy=None, eta_psi=None):
    """Run ``integrate_uav`` for ``steps`` periods; return the positions [steps+1, ..., 2]."""
    eta_xy = torch.zeros_like(position) if eta_xy is None else eta_xy
    eta_psi = torch.zeros_like(heading) if eta_psi is None else eta_psi
    traj, headings, path = [position], [heading], torch.zeros_like(speed)
    for _ in range(steps):
        position, heading, inc, _ = integrate_uav(position, heading, speed, roll, eta_xy, eta_psi,
                                                  g=G, dt=dt, substeps=substeps,
                                                  min_turn_speed=min_turn_speed)
        traj.append(position)
        headings.append(heading)
        path = path + inc
    return torch.stack(traj), torch.stack(headings), path


def _fit_circle(xy: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Algebraic (Kasa) least-squares circle fit of points ``[N, 2]``: (centre [2], radius)."""
    xy = xy.to(F64)
    x, y = xy[:, 0], xy[:, 1]
    a = torch.stack((x, y, torch.ones_like(x)), dim=-1)
    rhs = -(x * x + y * y).unsqueeze(-1)
    sol = torch.linalg.lstsq(a, rhs).solution.squeeze(-1)
    centre = -0.5 * sol[:2]
    radius = math.sqrt(float(centre @ centre - sol[2]))
    return centre, radius


def _open_env(start=(0.0, -150.0), target=(0.0, 180.0), heading=None, batch_size=1, seed=0,
              threats=(), radii=(), velocities=None, **overrides) -> UAVWorldEnv:
    scenario = Scenario(threat_centers=[list(c) for c in threats], threat_radii=list(radii),
                        start=list(start), target=list(target), start_heading=heading,
                        threat_velocities=velocities)
    return UAVWorldEnv(batch_size=batch_size, seed=seed, scenario=scenario, **overrides)


def _act(env: UAVWorldEnv, a_v: float, a_phi: float) -> TensorDict:
    b = env.num_worlds
    action = torch.tensor([a_v, a_phi], dtype=torch.float32).expand(b, 2).clone()
    return TensorDict({"action": action}, batch_size=[b])


def _fly(env: UAVWorldEnv, a_v: float, a_phi: float, steps: int) -> list[TensorDict]:
    """Reset, then hold one action for ``steps`` steps; return [reset_out, next_1, ...]."""
    outs = [env.reset()]
    for _ in range(steps):
        outs.append(env.step(outs[-1].update(_act(env, a_v, a_phi)))["next"])
    return outs


# -- straight flight ----------------------------------------------------------------------------
def test_straight_flight_integrate_uav_matches_v_times_t():
    headings = torch.tensor([0.0, 0.7, -2.0, math.pi / 2, 3.0], dtype=F64)
    speed = torch.full_like(headings, 23.0)
    pos0 = torch.tensor([[1.0, -2.0]], dtype=F64).expand(5, 2)
    steps, dt = 40, 0.1
    traj, hdg, path = _integrate(pos0, headings, speed, torch.zeros_like(headings), steps, dt=dt)
    dist = 23.0 * steps * dt
    expected = pos0 + dist * torch.stack((torch.cos(headings), torch.sin(headings)), -1)
    torch.testing.assert_close(traj[-1], expected, rtol=0, atol=1e-9)
    torch.testing.assert_close(hdg[-1], wrap_angle(headings), rtol=0, atol=1e-12)
    torch.testing.assert_close(path, torch.full_like(path, dist), rtol=0, atol=1e-9)


def test_straight_flight_in_env_at_equilibrium_speed():
    a_v = 0.6
    v = (1 - a_v) * 45.0  # commanded speed = equilibrium
    env = _open_env(initial_speed=v)
    steps = 60
    outs = _fly(env, a_v, 0.0, steps)
    start = outs[0]["position"][0].to(F64)
    assert outs[0]["heading"].item() == pytest.approx(math.pi / 2, abs=1e-6)
    for k, out in enumerate(outs[1:], start=1):
        assert out["speed"].item() == pytest.approx(v, rel=1e-5)
        assert out["roll"].item() == 0.0
        assert out["heading"].item() == pytest.approx(math.pi / 2, abs=1e-6)
        assert out["outcome"].item() == 0
    final = outs[-1]
    travelled = torch.linalg.vector_norm(final["position"][0].to(F64) - start).item()
    assert travelled == pytest.approx(v * steps * 0.1, rel=1e-5)
    assert final["position"][0, 1].item() == pytest.approx(-150.0 + v * steps * 0.1, abs=2e-3)
    assert final["position"][0, 0].item() == pytest.approx(0.0, abs=1e-4)
    assert final["path_length"].item() == pytest.approx(v * steps * 0.1, rel=1e-5)
    assert final["flight_time"].item() == pytest.approx(steps * 0.1, rel=1e-6)
    # velocity output = speed * (cos psi, sin psi)
    assert final["velocity"][0, 1].item() == pytest.approx(v, rel=1e-5)


# -- coordinated turn ---------------------------------------------------------------------------
@pytest.mark.parametrize("speed,roll_deg", [(15.0, 10.0), (20.0, 30.0), (30.0, 45.0), (40.0, 60.0)])
def test_coordinated_turn_radius_integrate_uav(speed, roll_deg):
    phi = math.radians(roll_deg)
    radius = speed**2 / (G * math.tan(phi))
    omega = speed / radius
    steps = int(math.ceil(2 * math.pi / omega / 0.1)) + 5  # a bit more than one lap
    t = lambda v: torch.tensor([v], dtype=F64)  # noqa: E731
    traj, hdg, path = _integrate(torch.zeros(1, 2, dtype=F64), t(0.3), t(speed), t(phi), steps)
    centre, fitted = _fit_circle(traj[:, 0])
    assert fitted == pytest.approx(radius, rel=1e-3)
    # all points on the circle, not only on average
    r_pts = torch.linalg.vector_norm(traj[:, 0] - centre, dim=-1)
    assert float((r_pts - radius).abs().max()) < 1e-3 * radius
    # positive roll turns clockwise: heading decreases at rate g tan(phi) / v
    dpsi = wrap_angle(hdg[1] - hdg[0]).item()
    assert dpsi == pytest.approx(-omega * 0.1, rel=1e-9)
    # centre lies on the right-hand side of the initial heading (clockwise turn)
    right = torch.tensor([math.sin(0.3), -math.cos(0.3)], dtype=F64)
    torch.testing.assert_close(centre, radius * right, rtol=0, atol=1e-3 * radius)
    # the arc length is v * T
    assert path.item() == pytest.approx(speed * steps * 0.1, rel=1e-12)


def test_coordinated_turn_radius_in_env():
    a_v, v = 0.6, 18.0
    a_phi = 1.0 / 3.0  # phi_max = pi / 2 -> 30 deg commanded roll
    phi = math.radians(30.0)
    radius = v**2 / (G * math.tan(phi))
    env = _open_env(start=(0.0, 0.0), target=(0.0, 180.0), heading=0.0, initial_speed=v)
    settle = 80  # (1 - 0.3)^80 ~ 4e-13: roll converged
    lap = int(math.ceil(2 * math.pi * radius / v / 0.1))
    outs = _fly(env, a_v, a_phi, settle + lap)
    assert outs[-1]["outcome"].item() == 0
    assert outs[settle]["roll"].item() == pytest.approx(phi, rel=1e-5)
    xy = torch.cat([o["position"] for o in outs[settle:]])
    centre, fitted = _fit_circle(xy)
    assert fitted == pytest.approx(radius, rel=1e-3)
    # clockwise: heading decreases
    h0, h1 = outs[settle]["heading"].item(), outs[settle + 1]["heading"].item()
    assert (h1 - h0) == pytest.approx(-v / radius * 0.1, rel=1e-3)


# -- low-pass filters of eq. (2) ----------------------------------------------------------------
@pytest.mark.parametrize("lam", [0.05, 0.2, 0.3, 1.0])
def test_low_pass_closed_form(lam):
    v0, cmd = torch.tensor(3.0, dtype=F64), torch.tensor(40.0, dtype=F64)
    v = v0
    for k in range(1, 41):
        v = low_pass(v, cmd, lam)
        assert v.item() == pytest.approx(40.0 + (3.0 - 40.0) * (1 - lam) ** k, rel=1e-12, abs=1e-12)


def test_env_speed_and_roll_converge_geometrically():
    lam_v, lam_phi = 0.2, 0.3
    a_v, a_phi = 0.2, 0.5
    v0, v_cmd = 20.0, (1 - a_v) * 45.0
    phi_cmd = a_phi * math.pi / 2
    env = _open_env(start=(-60.0, -100.0), target=(-100.0, 180.0), heading=math.pi / 2,
                    lambda_v=lam_v, lambda_phi=lam_phi)
    outs = _fly(env, a_v, a_phi, 30)
    assert outs[0]["speed"].item() == v0 and outs[0]["roll"].item() == 0.0
    for k, out in enumerate(outs[1:], start=1):
        assert out["outcome"].item() == 0
        assert out["speed"].item() == pytest.approx(v_cmd + (v0 - v_cmd) * (1 - lam_v) ** k, rel=1e-5)
        assert out["roll"].item() == pytest.approx(phi_cmd * (1 - (1 - lam_phi) ** k), rel=1e-5)


# -- numerical guards -----------------------------------------------------------------------------
@pytest.mark.parametrize("a_phi", [1.0, -1.0])
@pytest.mark.parametrize("limit_deg", [80.0, 60.0])
def test_roll_clamped_at_roll_limit(a_phi, limit_deg):
    env = _open_env(start=(0.0, 0.0), target=(0.0, 180.0), roll_limit_deg=limit_deg)
    assert env.config.phi_max == pytest.approx(math.pi / 2)
    outs = _fly(env, 0.5, a_phi, 60)
    limit = math.radians(limit_deg)
    rolls = torch.cat([o["roll"] for o in outs])
    assert float(rolls.abs().max()) <= env.params["roll_limit"].item()
    assert outs[-1]["roll"].item() == pytest.approx(a_phi * limit, rel=1e-6)
    for o in outs:
        for key in ("observation", "position", "heading", "roll", "speed", "ranges"):
            assert torch.isfinite(o[key]).all(), key
        assert env.observation_spec["roll"].is_in(o["roll"])


def test_speed_to_zero_keeps_heading_rate_finite():
    env = _open_env(start=(0.0, 0.0), target=(0.0, 180.0), heading=0.0)
    outs = _fly(env, 1.0, 1.0, 400)
    speeds = torch.cat([o["speed"] for o in outs]).squeeze(-1)
    assert torch.all(speeds[1:] <= speeds[:-1])  # monotone slow-down
    assert speeds[-1].item() < 1e-30
    for o in outs:
        for key in ("observation", "position", "velocity", "heading", "roll", "speed", "ranges"):
            assert torch.isfinite(o[key]).all(), key
    # heading rate is bounded by g / min_turn_speed * tan(roll_limit)
    limit = math.radians(80.0)
    max_rate = G / 5.0 * math.tan(limit)
    h_prev, h_last = outs[-2]["heading"].item(), outs[-1]["heading"].item()
    dpsi = math.remainder(h_last - h_prev, 2 * math.pi)
    assert dpsi == pytest.approx(math.remainder(-max_rate * 0.1, 2 * math.pi), rel=1e-4)
    # practically no motion once stopped
    d = torch.linalg.vector_norm(outs[-1]["position"] - outs[-2]["position"]).item()
    assert d < 1e-6


def test_integrate_uav_at_zero_speed_uses_min_turn_speed():
    t = lambda v: torch.tensor([v], dtype=F64)  # noqa: E731
    pos, hdg, path, vel = integrate_uav(torch.zeros(1, 2, dtype=F64), t(0.0), t(0.0), t(0.5),
                                        torch.zeros(1, 2, dtype=F64), t(0.0), g=G, dt=0.1,
                                        substeps=4, min_turn_speed=5.0)
    assert hdg.item() == pytest.approx(-(G / 5.0) * math.tan(0.5) * 0.1, rel=1e-12)
    assert torch.equal(pos, torch.zeros(1, 2, dtype=F64))
    assert path.item() == 0.0 and torch.equal(vel, torch.zeros(1, 2, dtype=F64))


# -- disturbances ---------------------------------------------------------------------------------
def test_disturbances_change_the_trajectory():
    outs = {}
    for sigma in (0.0, 2.0):
        env = _open_env(start=(0.0, 0.0), target=(0.0, 180.0), heading=0.0, batch_size=4, seed=3,
                        sigma_xdot=sigma, sigma_ydot=sigma, sigma_psidot_deg=sigma)
        outs[sigma] = _fly(env, 0.5, 0.2, 10)
    for k in range(1, 11):
        assert not torch.equal(outs[0.0][k]["position"], outs[2.0][k]["position"])
    # undisturbed worlds of one batch are identical; disturbed ones are not
    p0, p2 = outs[0.0][-1]["position"], outs[2.0][-1]["position"]
    assert torch.equal(p0, p0[:1].expand_as(p0))
    assert not torch.equal(p2, p2[:1].expand_as(p2))


@pytest.mark.parametrize("sx,sy", [(3.0, 1.5), (10.0, 10.0)])
def test_position_noise_std_is_sigma_dt(sx, sy):
    a_v, v, dt, b, steps = 0.6, 18.0, 0.1, 4096, 3
    env = _open_env(start=(0.0, 0.0), target=(0.0, 180.0), heading=0.4, batch_size=b, seed=11,
                    initial_speed=v, sigma_xdot=sx, sigma_ydot=sy)
    outs = _fly(env, a_v, 0.0, steps)
    noise, vel_noise = [], []
    for prev, out in zip(outs[:-1], outs[1:]):
        torch.testing.assert_close(out["heading"], prev["heading"])  # no heading noise
        h = prev["heading"].squeeze(-1).to(F64)
        nominal = out["speed"].squeeze(-1).to(F64).unsqueeze(-1) * dt * torch.stack(
            (torch.cos(h), torch.sin(h)), -1)
        noise.append(out["position"].to(F64) - prev["position"].to(F64) - nominal)
        sp = out["speed"].to(F64)
        vel_noise.append(out["velocity"].to(F64) - sp * torch.stack((torch.cos(h), torch.sin(h)), -1))
    noise = torch.cat(noise)  # [b * steps, 2]
    n = noise.shape[0]
    tol = 4 * math.sqrt(1 / (2 * n))  # 4 standard errors of an empirical std
    std = noise.std(0)
    assert std[0].item() == pytest.approx(sx * dt, rel=tol)
    assert std[1].item() == pytest.approx(sy * dt, rel=tol)
    assert noise.mean(0).abs().max().item() < 4 * max(sx, sy) * dt / math.sqrt(n)
    # the noise is independent across axes
    corr = torch.corrcoef(noise.T)[0, 1].item()
    assert abs(corr) < 4 / math.sqrt(n)
    # the reported velocity carries the same disturbance (held over the period)
    vel_std = torch.cat(vel_noise).std(0)
    assert vel_std[0].item() == pytest.approx(sx, rel=tol)
    assert vel_std[1].item() == pytest.approx(sy, rel=tol)


def test_heading_noise_std_is_sigma_dt():
    sigma_deg, b = 5.0, 4096
    env = _open_env(start=(0.0, 0.0), target=(0.0, 180.0), heading=0.0, batch_size=b, seed=5,
                    initial_speed=18.0, sigma_psidot_deg=sigma_deg)
    outs = _fly(env, 0.6, 0.0, 2)
    dpsi = torch.cat([wrap_angle(o["heading"] - p["heading"]) for p, o in zip(outs[:-1], outs[1:])])
    tol = 4 * math.sqrt(1 / (2 * dpsi.numel()))
    assert dpsi.std().item() == pytest.approx(math.radians(sigma_deg) * 0.1, rel=tol)
    assert dpsi.mean().abs().item() < 4 * math.radians(sigma_deg) * 0.1 / math.sqrt(dpsi.numel())


def test_zero_sigma_means_no_randomness_in_step():
    runs = []
    for seed in (0, 1):
        env = _open_env(start=(0.0, 0.0), target=(0.0, 180.0), heading=0.3, batch_size=3, seed=seed)
        td = env.reset()
        state = env.deploy_rng.get_state().clone()
        outs = []
        for _ in range(20):
            td = env.step(td.update(_act(env, 0.3, -0.4)))["next"]
            outs.append(td)
        assert torch.equal(env.deploy_rng.get_state(), state), "a step drew from the deployment stream"
        runs.append(torch.stack([o["observation"] for o in outs]))
    assert torch.equal(runs[0], runs[1])


# -- threats --------------------------------------------------------------------------------------
def _reflect_closed_form(x0: torch.Tensor, v: torch.Tensor, t: float, low, high) -> torch.Tensor:
    """Position of a point bouncing specularly between ``low`` and ``high`` (triangle wave)."""
    span = high - low
    u = torch.remainder(x0 + v * t - low, 2 * span)
    return low + torch.where(u <= span, u, 2 * span - u)


def test_move_threats_single_reflection():
    low = torch.tensor([-150.0, -200.0], dtype=F64)
    high = torch.tensor([150.0, 200.0], dtype=F64)
    c = torch.tensor([[[140.0, 0.0], [0.0, -195.0], [145.0, 195.0], [0.0, 0.0]]], dtype=F64)
    v = torch.tensor([[[50.0, 3.0], [1.0, -20.0], [20.0, 20.0], [-4.0, 5.0]]], dtype=F64)
    c1, v1 = move_threats(c, v, low, high, 0.5)
    expected_c = torch.tensor([[[135.0, 1.5], [0.5, -195.0], [145.0, 195.0], [-2.0, 2.5]]], dtype=F64)
    expected_v = torch.tensor([[[-50.0, 3.0], [1.0, 20.0], [-20.0, -20.0], [-4.0, 5.0]]], dtype=F64)
    torch.testing.assert_close(c1, expected_c, rtol=0, atol=1e-12)
    torch.testing.assert_close(v1, expected_v, rtol=0, atol=0)


def test_move_threats_long_run_matches_triangle_wave():
    gen = torch.Generator().manual_seed(0)
    low = torch.tensor([-150.0, -200.0], dtype=F64)
    high = torch.tensor([150.0, 200.0], dtype=F64)
    c0 = low + (high - low) * torch.rand(8, 16, 2, generator=gen, dtype=F64)
    v0 = 30 * (torch.rand(8, 16, 2, generator=gen, dtype=F64) - 0.5)
    c, v = c0, v0
    dt, steps = 0.1, 700
    for _ in range(steps):
        c, v = move_threats(c, v, low, high, dt)
        assert bool(((c >= low) & (c <= high)).all())
    torch.testing.assert_close(c, _reflect_closed_form(c0, v0, dt * steps, low, high), rtol=0,
                               atol=1e-8)
    torch.testing.assert_close(v.abs(), v0.abs(), rtol=0, atol=0)


def test_threats_reflect_at_border_in_env():
    # threat 0 heads for the right border, threat 1 for the bottom one; threat 2 is static
    env = _open_env(start=(-100.0, 100.0), target=(-100.0, 180.0), heading=math.pi / 2,
                    threats=[(140.0, 0.0), (50.0, -190.0), (0.0, 50.0)], radii=[10.0, 5.0, 8.0],
                    velocities=[(6.0, 0.0), (0.0, -4.0), (0.0, 0.0)])
    outs = _fly(env, 0.7, 0.0, 40)  # 4 s
    assert outs[-1]["outcome"].item() == 0
    c = outs[-1]["state", "threat_centres"][0].to(F64)
    v = outs[-1]["state", "threat_velocities"][0].to(F64)
    # 140 + 24 = 164 -> mirrored to 136; -190 - 16 = -206 -> mirrored to -194
    torch.testing.assert_close(c, torch.tensor([[136.0, 0.0], [50.0, -194.0], [0.0, 50.0]], dtype=F64),
                               rtol=0, atol=1e-3)
    torch.testing.assert_close(v, torch.tensor([[-6.0, 0.0], [0.0, 4.0], [0.0, 0.0]], dtype=F64))
    torch.testing.assert_close(outs[-1]["state", "threat_radii"][0], torch.tensor([10.0, 5.0, 8.0]))


@pytest.mark.parametrize("fraction", [0.2, 0.5])
def test_moving_fraction_and_threat_speeds(fraction):
    b = 256
    env = UAVWorldEnv(batch_size=b, seed=2, moving_fraction=fraction, threat_speed_range=(1.0, 6.0))
    td = env.reset()
    speed0 = torch.linalg.vector_norm(td["state", "threat_velocities"], dim=-1)  # [b, 24]
    moving = speed0 > 0
    n = moving.numel()
    assert moving.float().mean().item() == pytest.approx(fraction,
                                                         abs=4 * math.sqrt(fraction * (1 - fraction) / n))
    assert float(speed0[moving].min()) >= 1.0 and float(speed0[moving].max()) <= 6.0
    # speeds are spread over the range (uniform): mean ~ 3.5
    assert speed0[moving].mean().item() == pytest.approx(3.5, abs=0.1)
    # reflections keep speeds in range while the threats move
    c_prev = td["state", "threat_centres"].clone()
    for _ in range(5):
        td = env.step(td.set("action", torch.tensor([[0.5, 0.0]]).expand(b, 2)))["next"]
    state = td["state"]
    speed = torch.linalg.vector_norm(state["threat_velocities"], dim=-1)
    # auto-reset does not happen in plain step(): same threats, same speeds
    torch.testing.assert_close(speed, speed0)
    static = ~moving
    assert torch.equal(state["threat_centres"][static], c_prev[static])
    assert not torch.equal(state["threat_centres"][moving], c_prev[moving])
    lo = env.params["bounds"][0::2]
    hi = env.params["bounds"][1::2]
    assert bool(((state["threat_centres"] >= lo) & (state["threat_centres"] <= hi)).all())


def test_moving_fraction_extremes():
    for fraction, expect in ((0.0, False), (1.0, True)):
        env = UAVWorldEnv(batch_size=16, seed=0, moving_fraction=fraction)
        speed = torch.linalg.vector_norm(env.reset()["state", "threat_velocities"], dim=-1)
        assert bool((speed > 0).all()) is expect
        assert bool((speed > 0).any()) is expect


def test_min_speed_floors_the_flight_speed_but_defaults_to_the_paper():
    """min_speed (a stall speed) keeps a_v = 1 from stopping the UAV; default 0 lets it stop."""
    import torch

    from uav_torchrl.envs import Scenario, UAVWorldEnv

    scenario = Scenario(threat_centers=[], threat_radii=[], start=[0.0, 0.0], target=[0.0, -150.0],
                        start_heading=math.pi / 2)
    for floor, expected in ((0.0, 0.0), (10.0, 10.0)):
        env = UAVWorldEnv(batch_size=2, seed=0, scenario=scenario, min_speed=floor)
        td = env.reset()
        for _ in range(80):
            td = env.step_and_maybe_reset(td.set("action", torch.tensor([[1.0, 0.0]] * 2)))[1]
        assert td["state", "speed"] == pytest.approx(torch.full((2,), expected), abs=1e-3)


def test_min_speed_is_validated():
    from uav_torchrl.envs import UAVWorldConfig

    with pytest.raises(ValueError, match="min_speed"):
        UAVWorldConfig(min_speed=50.0)
    with pytest.raises(ValueError, match="min_speed"):
        UAVWorldConfig(min_speed=-1.0)
