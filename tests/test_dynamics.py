"""envs/dynamics.py against hand values and a scalar (``math``) reference, element by element.

Fast: pure functions on small float64 tensors, no env.
"""
from __future__ import annotations

import math

import pytest
import torch

from uav_torchrl.envs.dynamics import integrate_uav, low_pass, move_threats, wrap_angle

F64 = torch.float64
PI = math.pi


def _scalar_integrate(x, y, psi, v, phi, ex, ey, epsi, *, g, dt, substeps, min_turn_speed):
    """Eq. (1) for one UAV with plain floats: mid-step heading chords, then the end velocity."""
    h = dt / substeps
    rate = -(g / max(v, min_turn_speed)) * math.tan(phi) + epsi
    path = 0.0
    for _ in range(substeps):
        mid = psi + h * rate / 2
        vx, vy = v * math.cos(mid) + ex, v * math.sin(mid) + ey
        x, y = x + h * vx, y + h * vy
        path += h * math.hypot(vx, vy)
        psi += h * rate
    psi = (psi + PI) % (2 * PI) - PI
    return x, y, psi, path, v * math.cos(psi) + ex, v * math.sin(psi) + ey


def test_wrap_angle_hand_values_and_half_open_interval():
    a = torch.tensor([0.0, 1.0, -1.0, PI, -PI, 3 * PI, 2 * PI + 0.5, -2 * PI - 0.5, 7.0], dtype=F64)
    want = torch.tensor([0.0, 1.0, -1.0, -PI, -PI, -PI, 0.5, -0.5, 7.0 - 2 * PI], dtype=F64)
    torch.testing.assert_close(wrap_angle(a), want, rtol=0, atol=1e-12)
    w = wrap_angle(torch.linspace(-20, 20, 401, dtype=F64))
    assert bool((w >= -PI).all() and (w < PI).all())


def test_low_pass_hand_values():
    prev = torch.tensor([2.0, -1.0, 4.0], dtype=F64)
    cmd = torch.tensor([6.0, 3.0, 4.0], dtype=F64)
    torch.testing.assert_close(low_pass(prev, cmd, 0.25), torch.tensor([3.0, 0.0, 4.0], dtype=F64))
    assert torch.equal(low_pass(prev, cmd, 0.0), prev)
    assert torch.equal(low_pass(prev, cmd, 1.0), cmd)
    # a per-element factor broadcasts
    torch.testing.assert_close(low_pass(prev, cmd, torch.tensor([0.5, 0.75, 0.1], dtype=F64)),
                               torch.tensor([4.0, 2.0, 4.0], dtype=F64))


def test_straight_flight_by_hand():
    pos, psi, path, vel = integrate_uav(
        torch.tensor([[1.0, 2.0]], dtype=F64), torch.tensor([PI / 2], dtype=F64),
        torch.tensor([10.0], dtype=F64), torch.zeros(1, dtype=F64), torch.zeros(1, 2, dtype=F64),
        torch.zeros(1, dtype=F64), g=9.81, dt=0.5, substeps=3, min_turn_speed=5.0)
    torch.testing.assert_close(pos, torch.tensor([[1.0, 7.0]], dtype=F64), rtol=0, atol=1e-12)
    torch.testing.assert_close(psi, torch.tensor([PI / 2], dtype=F64), rtol=0, atol=1e-12)
    torch.testing.assert_close(path, torch.tensor([5.0], dtype=F64), rtol=0, atol=1e-12)
    torch.testing.assert_close(vel, torch.tensor([[0.0, 10.0]], dtype=F64), rtol=0, atol=1e-12)


def test_one_substep_turn_by_hand():
    # one sub-step: the chord at the mid heading psi0 + rate * dt / 2
    g, v, phi, dt = 10.0, 20.0, math.atan(0.4), 0.5
    rate = -(g / v) * 0.4  # -0.2 rad/s: a positive roll turns clockwise
    mid, end = rate * dt / 2, rate * dt
    pos, psi, path, vel = integrate_uav(
        torch.zeros(2, dtype=F64), torch.tensor(0.0, dtype=F64), torch.tensor(v, dtype=F64),
        torch.tensor(phi, dtype=F64), torch.zeros(2, dtype=F64), torch.tensor(0.0, dtype=F64),
        g=g, dt=dt, substeps=1, min_turn_speed=1.0)
    torch.testing.assert_close(pos, torch.tensor([dt * v * math.cos(mid), dt * v * math.sin(mid)],
                                                 dtype=F64), rtol=0, atol=1e-12)
    assert psi.item() == pytest.approx(end, abs=1e-12) and psi.item() < 0
    assert path.item() == pytest.approx(dt * v, abs=1e-12)
    torch.testing.assert_close(vel, torch.tensor([v * math.cos(end), v * math.sin(end)], dtype=F64),
                               rtol=0, atol=1e-12)


CASES = [  # x, y, psi, v, phi, eta_x, eta_y, eta_psi
    (0.0, 0.0, 0.3, 12.0, 0.4, 0.0, 0.0, 0.0),
    (5.0, -3.0, -2.9, 8.0, -0.6, 1.5, -0.5, 0.2),
    (-40.0, 10.0, 3.1, 2.0, 0.5, 0.0, 0.3, -0.1),  # below min_turn_speed, wraps past pi
    (1.0, 1.0, 1.0, 0.0, 0.2, 0.7, 0.2, 0.05),    # at rest, pushed by the disturbance
    (0.0, 0.0, -1.2, 30.0, 0.0, -2.0, 1.0, 0.5),  # no roll, heading-rate disturbance only
    (3.0, 4.0, 0.0, 15.0, 0.7, -15.0, 0.0, 0.0),  # the disturbance cancels the first chord's x
]


@pytest.mark.parametrize("substeps", [1, 3])
def test_batched_integration_matches_the_scalar_reference(substeps):
    kw = dict(g=9.81, dt=0.4, substeps=substeps, min_turn_speed=5.0)
    c = torch.tensor(CASES, dtype=F64).reshape(2, 3, 8)  # a [2, 3] batch
    pos, psi, path, vel = integrate_uav(c[..., 0:2], c[..., 2], c[..., 3], c[..., 4], c[..., 5:7],
                                        c[..., 7], **kw)
    assert pos.shape == (2, 3, 2) and psi.shape == (2, 3) and path.shape == (2, 3)
    assert vel.shape == (2, 3, 2)
    for i, case in enumerate(CASES):
        x, y, p, d, vx, vy = _scalar_integrate(*case, **kw)
        b, w = divmod(i, 3)
        torch.testing.assert_close(pos[b, w], torch.tensor([x, y], dtype=F64), rtol=0, atol=1e-10)
        assert psi[b, w].item() == pytest.approx(p, abs=1e-10)
        assert path[b, w].item() == pytest.approx(d, abs=1e-10)
        torch.testing.assert_close(vel[b, w], torch.tensor([vx, vy], dtype=F64), rtol=0, atol=1e-10)


def test_min_turn_speed_floors_only_the_turn_rate():
    kw = dict(g=9.81, dt=1.0, substeps=2, min_turn_speed=4.0)
    args = [torch.tensor(a, dtype=F64) for a in ([0.0, 0.0], 0.0, 3.0, 0.3, [0.0, 0.0], 0.0)]
    pos, psi, path, vel = integrate_uav(*args, **kw)
    assert psi.item() == pytest.approx(-(9.81 / 4.0) * math.tan(0.3), abs=1e-12)
    assert path.item() == pytest.approx(3.0, abs=1e-12)  # flown at 3 m/s, not 4
    assert torch.linalg.vector_norm(vel).item() == pytest.approx(3.0, abs=1e-12)
    # at exactly the floor and above it the speed itself divides g
    args[2] = torch.tensor(6.0, dtype=F64)
    _, psi6, _, _ = integrate_uav(*args, **kw)
    assert psi6.item() == pytest.approx(-(9.81 / 6.0) * math.tan(0.3), abs=1e-12)


def test_move_threats_by_hand_including_the_border_itself():
    low = torch.tensor([0.0, -10.0], dtype=F64)
    high = torch.tensor([100.0, 10.0], dtype=F64)
    c = torch.tensor([[98.0, 0.0], [1.0, 9.0], [95.0, 5.0], [0.0, -10.0], [50.0, 0.0]], dtype=F64)
    v = torch.tensor([[4.0, 0.0], [-4.0, 4.0], [10.0, 10.0], [0.0, 0.0], [-3.0, 1.0]], dtype=F64)
    c1, v1 = move_threats(c, v, low, high, 1.0)
    # 98 + 4 = 102 -> 98 (x flips); 1 - 4 = -3 -> 3 and 9 + 4 = 13 -> 7 (both flip);
    # 95 + 10 = 105 -> 95 and 5 + 10 = 15 -> 5 (both flip);
    # a threat on the border, not crossing it, keeps its velocity; one inside moves freely
    want_c = torch.tensor([[98.0, 0.0], [3.0, 7.0], [95.0, 5.0], [0.0, -10.0], [47.0, 1.0]],
                          dtype=F64)
    want_v = torch.tensor([[-4.0, 0.0], [4.0, -4.0], [-10.0, -10.0], [0.0, 0.0], [-3.0, 1.0]],
                          dtype=F64)
    torch.testing.assert_close(c1, want_c, rtol=0, atol=1e-12)
    assert torch.equal(v1, want_v)
    # landing exactly on a border is not a crossing: no flip
    c2, v2 = move_threats(torch.tensor([[96.0, 8.0]], dtype=F64),
                          torch.tensor([[2.0, 1.0]], dtype=F64), low, high, 2.0)
    assert c2.tolist() == [[100.0, 10.0]] and v2.tolist() == [[2.0, 1.0]]
    c3, v3 = move_threats(torch.tensor([[4.0, -6.0]], dtype=F64),
                          torch.tensor([[-2.0, -2.0]], dtype=F64), low, high, 2.0)
    assert c3.tolist() == [[0.0, -10.0]] and v3.tolist() == [[-2.0, -2.0]]
