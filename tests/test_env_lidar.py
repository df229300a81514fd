"""LiDAR ray casting against analytic ray-circle and ray-rectangle geometry."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from uav_torchrl.envs import Scenario, UAVWorldEnv
from uav_torchrl.envs.lidar import cast_rays, ray_directions

F64 = torch.float64
BOUNDS = (-150.0, 150.0, -200.0, 200.0)


def ref_ray_circle(ox, oy, ux, uy, cx, cy, r, max_range) -> float:
    """Scalar reference (geometric method, Python floats): distance to the circle or range."""
    wx, wy = cx - ox, cy - oy
    if wx * wx + wy * wy <= r * r:
        return 0.0  # origin inside (or on) the circle
    tc = wx * ux + wy * uy  # closest approach along the ray
    if tc < 0:
        return max_range  # circle behind the ray (origin outside)
    d2 = (wx * wx + wy * wy) - tc * tc  # squared perpendicular distance
    if d2 > r * r:
        return max_range
    t0 = tc - math.sqrt(r * r - d2)
    return min(max(t0, 0.0), max_range)


def ref_ray_box(ox, oy, ux, uy, bounds, max_range) -> float:
    """Scalar reference: distance to leaving the rectangle ``bounds`` (0 if outside)."""
    x0, x1, y0, y1 = bounds
    if not (x0 <= ox <= x1 and y0 <= oy <= y1):
        return 0.0
    ts = [max_range]
    if ux > 0:
        ts.append((x1 - ox) / ux)
    elif ux < 0:
        ts.append((x0 - ox) / ux)
    if uy > 0:
        ts.append((y1 - oy) / uy)
    elif uy < 0:
        ts.append((y0 - oy) / uy)
    return min(ts)


def _cast1(o, u, circles, max_range, bounds=None, dtype=F64) -> float:
    """cast_rays for a single origin, direction and a list of (cx, cy, r)."""
    origin = torch.tensor([o], dtype=dtype)
    dirs = torch.tensor([[u]], dtype=dtype)
    centres = torch.tensor([[c[:2] for c in circles]], dtype=dtype).reshape(1, len(circles), 2)
    radii = torch.tensor([[c[2] for c in circles]], dtype=dtype).reshape(1, len(circles))
    b = None if bounds is None else torch.tensor(bounds, dtype=dtype)
    return cast_rays(origin, dirs, centres, radii, max_range, b).item()


# -- hand-made cases ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "o,u,circle,rng,expected",
    [
        ((0, 0), (1, 0), (10, 0, 2), 40, 8.0),  # head-on
        ((0, 0), (1, 0), (10, 1, 2), 40, 10 - math.sqrt(3)),  # off-axis chord
        ((0, 0), (1, 0), (10, 2, 2), 40, 10.0),  # tangent
        ((0, 0), (1, 0), (10, 2.5, 2), 40, 40.0),  # miss
        ((0, 0), (1, 0), (-10, 0, 2), 40, 40.0),  # behind
        ((0, 0), (1, 0), (0.5, 0.5, 2), 40, 0.0),  # origin inside
        ((0, 0), (-1, 0), (2, 0, 2), 40, 0.0),  # origin on the circle, facing away: 0 too
        ((0, 0), (1, 0), (50, 0, 2), 40, 40.0),  # beyond range
        ((0, 0), (1, 0), (41, 0, 2), 40, 39.0),  # just within range
        ((3, 4), (0, -1), (3, -10, 4), 40, 10.0),  # vertical ray
        ((0, 0), (math.sqrt(0.5), math.sqrt(0.5)), (20, 20, 5), 40, math.hypot(20, 20) - 5),
    ],
)
def test_cast_rays_hand_cases(o, u, circle, rng, expected):
    assert _cast1(o, u, [circle], rng) == pytest.approx(expected, abs=1e-9)
    assert _cast1(o, u, [circle], rng, dtype=torch.float32) == pytest.approx(expected, abs=1e-4)


def test_cast_rays_nearest_of_several_circles_and_no_circles():
    circles = [(30, 0, 3), (12, 0.5, 2), (20, -1, 5)]
    assert _cast1((0, 0), (1, 0), circles, 40) == pytest.approx(12 - math.sqrt(4 - 0.25), abs=1e-9)
    empty = cast_rays(torch.zeros(2, 2), ray_directions(torch.zeros(2), torch.zeros(3)),
                      torch.zeros(2, 0, 2), torch.zeros(2, 0), 40.0)
    assert torch.equal(empty, torch.full((2, 3), 40.0))


# -- property-based comparison with the scalar reference ----------------------------------------
coord = st.floats(-60, 60, allow_nan=False, allow_infinity=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False, allow_infinity=False)
radius = st.floats(0.5, 30, allow_nan=False, allow_infinity=False)
rng_st = st.floats(1.0, 100.0, allow_nan=False, allow_infinity=False)
rng_st32 = st.floats(1.0, 100.0, width=32)  # exactly representable in float32


def _well_posed(ox, oy, ux, uy, cx, cy, r, margin) -> bool:
    """Away from the discontinuities (tangency, origin on the circle), where rounding decides."""
    wx, wy = cx - ox, cy - oy
    dist = math.hypot(wx, wy)
    perp = abs(wx * uy - wy * ux)
    return abs(dist - r) > margin and abs(perp - r) > margin


@settings(max_examples=300, deadline=None)
@given(ox=coord, oy=coord, a=angle, cx=coord, cy=coord, r=radius, rng=rng_st)
def test_cast_rays_matches_scalar_reference_float64(ox, oy, a, cx, cy, r, rng):
    ux, uy = math.cos(a), math.sin(a)
    assume(_well_posed(ox, oy, ux, uy, cx, cy, r, 1e-6))
    got = _cast1((ox, oy), (ux, uy), [(cx, cy, r)], rng)
    expected = ref_ray_circle(ox, oy, ux, uy, cx, cy, r, rng)
    assert got == pytest.approx(expected, abs=1e-7)
    assert 0.0 <= got <= rng
    inside = math.hypot(cx - ox, cy - oy) < r
    if inside:
        assert got == 0.0
    elif (cx - ox) * ux + (cy - oy) * uy < 0:
        assert got == rng  # circle behind the ray
    if 0.0 < got < rng:
        hx, hy = ox + got * ux, oy + got * uy
        assert math.hypot(hx - cx, hy - cy) == pytest.approx(r, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(ox=coord, oy=coord, a=angle, cx=coord, cy=coord, r=radius, rng=rng_st32)
def test_cast_rays_matches_scalar_reference_float32(ox, oy, a, cx, cy, r, rng):
    ux, uy = math.cos(a), math.sin(a)
    assume(_well_posed(ox, oy, ux, uy, cx, cy, r, 0.05))
    got = _cast1((ox, oy), (ux, uy), [(cx, cy, r)], rng, dtype=torch.float32)
    expected = ref_ray_circle(ox, oy, ux, uy, cx, cy, r, rng)
    assert got == pytest.approx(expected, abs=1e-2)
    assert 0.0 <= got <= rng


@settings(max_examples=100, deadline=None)
@given(o=st.tuples(coord, coord), a=angle,
       circles=st.lists(st.tuples(coord, coord, radius), min_size=1, max_size=5), rng=rng_st)
def test_cast_rays_several_circles_is_min_of_single(o, a, circles, rng):
    u = (math.cos(a), math.sin(a))
    for cx, cy, r in circles:
        assume(_well_posed(o[0], o[1], u[0], u[1], cx, cy, r, 1e-6))
    got = _cast1(o, u, circles, rng)
    expected = min(ref_ray_circle(o[0], o[1], u[0], u[1], cx, cy, r, rng) for cx, cy, r in circles)
    assert got == pytest.approx(expected, abs=1e-7)


@settings(max_examples=200, deadline=None)
@given(ox=st.floats(-170, 170), oy=st.floats(-220, 220), a=angle, rng=st.floats(1.0, 600.0))
def test_border_sensing_matches_scalar_reference(ox, oy, a, rng):
    x0, x1, y0, y1 = BOUNDS
    assume(min(abs(ox - x0), abs(ox - x1), abs(oy - y0), abs(oy - y1)) > 1e-6)
    ux, uy = math.cos(a), math.sin(a)
    got = _cast1((ox, oy), (ux, uy), [], rng, bounds=BOUNDS)
    assert got == pytest.approx(ref_ray_box(ox, oy, ux, uy, BOUNDS, rng), abs=1e-7)
    assert 0.0 <= got <= rng


# -- border sensing, by hand --------------------------------------------------------------------
S = math.sqrt(0.5)


@pytest.mark.parametrize(
    "o,u,rng,expected",
    [
        ((0, 0), (1, 0), 200, 150.0),
        ((0, 0), (1, 0), 40, 40.0),
        ((140, 0), (1, 0), 40, 10.0),
        ((140, 0), (S, S), 40, 10 / S),
        ((140, 0), (-1, 0), 400, 290.0),
        ((140, 190), (S, S), 40, 10 / S),
        ((100, -195), (0, -1), 40, 5.0),
        ((-145, 0), (-S, -S), 40, 5 / S),
        ((0, 180), (0, 1), 40, 20.0),  # exact zero x-component
        ((-120, 0), (-1, 0), 40, 30.0),  # exact zero y-component
        ((150, 0), (1, 0), 40, 0.0),  # on the border, facing out
        ((150, 0), (-1, 0), 40, 40.0),  # on the border (inside the world), facing in
        ((-150, 0), (1, 0), 40, 40.0),
        ((0, -200), (0, 1), 40, 40.0),
        ((160, 0), (-1, 0), 40, 0.0),  # outside, facing in
        ((160, 0), (0, 1), 40, 0.0),  # outside, parallel to the border
        ((0, -210), (0, 1), 40, 0.0),
    ],
)
def test_border_sensing_hand_cases(o, u, rng, expected):
    assert _cast1(o, u, [], rng, bounds=BOUNDS) == pytest.approx(expected, abs=1e-9)
    assert _cast1(o, u, [], rng, bounds=BOUNDS, dtype=torch.float32) == pytest.approx(expected, abs=1e-4)


def test_border_and_threat_take_the_nearest():
    # threat at 20 m ahead, border at 10 m: the border wins; and the other way round
    assert _cast1((140, 0), (1, 0), [(-120, 0, 5)], 40, bounds=BOUNDS) == pytest.approx(10.0)
    assert _cast1((100, 0), (1, 0), [(120, 0, 5)], 40, bounds=BOUNDS) == pytest.approx(15.0)


# -- the env's sensor -----------------------------------------------------------------------------
def test_ray_angles_span_45_deg_with_30_rays():
    env = UAVWorldEnv(batch_size=1, seed=0)
    offsets = env.params["ray_offsets"].to(F64)
    assert offsets.shape == (30,)
    assert offsets[0].item() == pytest.approx(-math.pi / 4, abs=1e-6)
    assert offsets[-1].item() == pytest.approx(math.pi / 4, abs=1e-6)
    spacing = offsets.diff()
    torch.testing.assert_close(spacing, torch.full_like(spacing, math.radians(90.0 / 29)), rtol=0,
                               atol=1e-6)
    torch.testing.assert_close(offsets, -offsets.flip(0), rtol=0, atol=1e-6)
    heading = torch.tensor([0.5])
    dirs = ray_directions(heading, env.params["ray_offsets"])
    assert dirs.shape == (1, 30, 2)
    torch.testing.assert_close(torch.linalg.vector_norm(dirs, dim=-1), torch.ones(1, 30))
    ang = torch.atan2(dirs[..., 1], dirs[..., 0])
    torch.testing.assert_close(ang, 0.5 + env.params["ray_offsets"].unsqueeze(0), rtol=0, atol=1e-6)
    out = env.reset()
    assert out["ranges"].shape == (1, 30)
    assert out["observation"].shape == (1, 38)


@pytest.mark.parametrize("sense_border", [True, False])
def test_env_ranges_match_reference_per_ray(sense_border):
    threats = [(25.0, 130.0, 6.0), (-15.0, 160.0, 8.0), (60.0, 150.0, 10.0)]
    start, heading = (10.0, 150.0), 0.6
    scenario = Scenario(threat_centers=[t[:2] for t in threats], threat_radii=[t[2] for t in threats],
                        start=list(start), target=[-100.0, -150.0], start_heading=heading)
    env = UAVWorldEnv(batch_size=2, seed=0, scenario=scenario, sense_border=sense_border,
                      sensor_range=60.0)
    out = env.reset()
    ranges = out["ranges"][0]
    offsets = env.params["ray_offsets"].tolist()
    hits = 0
    for k, off in enumerate(offsets):
        ux, uy = math.cos(heading + off), math.sin(heading + off)
        exp = min(ref_ray_circle(*start, ux, uy, *t, 60.0) for t in threats)
        if sense_border:
            exp = min(exp, ref_ray_box(*start, ux, uy, BOUNDS, 60.0))
        hits += exp < 60.0
        assert ranges[k].item() == pytest.approx(exp, abs=2e-3), k
    assert hits >= 5  # the scenario really tests something
    assert torch.equal(out["ranges"][0], out["ranges"][1])
    # observation carries the ranges normalised by D_s
    torch.testing.assert_close(out["observation"][0, 6:36], ranges / 60.0)


def test_env_without_threats_or_border_reads_full_range():
    env = UAVWorldEnv(batch_size=3, seed=0, num_threats=0, sense_border=False)
    out = env.reset()
    assert torch.equal(out["ranges"], torch.full((3, 30), 40.0))


# -- the two casting paths: culled (eager) and every pair (under torch.compile) -------------------
def _random_worlds(n_worlds=64, n_threats=6, n_rays=9, seed=0, dtype=F64):
    """Worlds crowded around the sensor's reach: many circles just inside / outside it."""
    g = torch.Generator().manual_seed(seed)
    origin = (torch.rand(n_worlds, 2, generator=g, dtype=dtype) - 0.5) * 20
    heading = (torch.rand(n_worlds, generator=g, dtype=dtype) - 0.5) * 2 * math.pi
    offsets = torch.linspace(-math.pi / 4, math.pi / 4, n_rays, dtype=dtype)
    dirs = ray_directions(heading, offsets)
    radii = 2 + 18 * torch.rand(n_worlds, n_threats, generator=g, dtype=dtype)
    # the circle's nearest point from 2 m behind the origin to 8 m beyond the 40 m range
    dist = radii - 2 + 50 * torch.rand(n_worlds, n_threats, generator=g, dtype=dtype)
    angle = (torch.rand(n_worlds, n_threats, generator=g, dtype=dtype) - 0.5) * 2 * math.pi
    centres = origin.unsqueeze(1) + dist.unsqueeze(-1) * torch.stack((angle.cos(), angle.sin()), -1)
    return origin, dirs, centres, radii


def _reference_ranges(origin, dirs, centres, radii, rng):
    return torch.tensor([[min([rng] + [ref_ray_circle(*origin[b].tolist(), *dirs[b, k].tolist(),
                                                      *centres[b, m].tolist(), radii[b, m].item(), rng)
                                       for m in range(centres.shape[1])])
                          for k in range(dirs.shape[1])] for b in range(origin.shape[0])],
                        dtype=origin.dtype)


@pytest.mark.parametrize("compiling", [False, True], ids=["culled", "every_pair"])
def test_both_casting_paths_match_the_scalar_reference(compiling, monkeypatch):
    """The eager path casts only the pairs within reach; the path ``torch.compile`` traces casts
    every pair one threat at a time (run here without compiling, by answering
    ``is_compiling()`` with True). Both equal the scalar reference, on worlds whose circles
    sit around the reach boundary (``|w| - r`` near 40 m) and some around the origin."""
    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: compiling)
    origin, dirs, centres, radii = _random_worlds()
    got = cast_rays(origin, dirs, centres, radii, 40.0)
    expected = _reference_ranges(origin, dirs, centres, radii, 40.0)
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-9)
    assert (got == 0).any() and ((got > 0) & (got < 40)).sum() > 50 and (got == 40).any()


def test_culling_keeps_circles_whose_centre_is_beyond_the_range():
    """A circle of radius 15 m centred 50 m ahead is hit at 35 m, inside the 40 m range: the
    culling must test the circle's nearest point, not its centre."""
    assert _cast1((0, 0), (1, 0), [(50, 0, 15)], 40.0) == pytest.approx(35.0)
    assert _cast1((0, 0), (1, 0), [(55.5, 0, 15)], 40.0) == 40.0


def test_ray_directions_broadcast_over_any_batch_shape():
    heading = torch.tensor([[0.0, 0.5], [1.0, -2.0]], dtype=F64)
    offsets = torch.tensor([-0.3, 0.0, 0.3], dtype=F64)
    dirs = ray_directions(heading, offsets)
    assert dirs.shape == (2, 2, 3, 2)
    expected = torch.stack(((heading.unsqueeze(-1) + offsets).cos(),
                            (heading.unsqueeze(-1) + offsets).sin()), -1)
    torch.testing.assert_close(dirs, expected)


def test_cast_rays_over_a_two_dimensional_batch_equals_the_flat_batch():
    origin, dirs, centres, radii = _random_worlds(n_worlds=12)
    flat = cast_rays(origin, dirs, centres, radii, 40.0)
    shaped = cast_rays(origin.view(3, 4, 2), dirs.view(3, 4, *dirs.shape[1:]),
                       centres.view(3, 4, *centres.shape[1:]), radii.view(3, 4, -1), 40.0)
    torch.testing.assert_close(shaped.reshape(12, -1), flat, rtol=0, atol=0)
