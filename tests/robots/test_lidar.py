"""Lidar simulation: exact ray casting against known geometry, noise, limits, grid casting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wm_robots.lidar import LidarSpec, Scan, cast_rays, cast_rays_grid, simulate_scan
from wm_robots.world import World, load_world, world_from_dict

SIDE = 10.0
SQUARE = np.array(
    [[0, 0, SIDE, 0], [SIDE, 0, SIDE, SIDE], [SIDE, SIDE, 0, SIDE], [0, SIDE, 0, 0]], dtype=float
)


def square_ranges(x: float, y: float, angles: np.ndarray) -> np.ndarray:
    """Analytic distance from (x, y) inside the square room to its walls."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        tx = np.where(c > 0, (SIDE - x) / c, np.where(c < 0, -x / c, np.inf))
        ty = np.where(s > 0, (SIDE - y) / s, np.where(s < 0, -y / s, np.inf))
    return np.minimum(tx, ty)


def square_world() -> World:
    return world_from_dict({"bounds": [0, 0, SIDE, SIDE], "walls": SQUARE.tolist()})


def test_four_beams_from_the_centre_read_half_the_side() -> None:
    spec = LidarSpec(n_beams=4, max_range=20.0)
    scan = simulate_scan(square_world(), (5.0, 5.0, 0.0), spec)
    assert spec.angles().tolist() == pytest.approx([-math.pi, -math.pi / 2, 0.0, math.pi / 2])
    assert scan.ranges.tolist() == pytest.approx([5.0] * 4, abs=1e-12)
    assert scan.hits.all()


def test_exact_ranges_in_a_square_room() -> None:
    spec = LidarSpec(n_beams=360, max_range=50.0)
    x, y, th = 2.0, 3.0, 0.3
    scan = simulate_scan(square_world(), (x, y, th), spec)
    expected = square_ranges(x, y, th + spec.angles())
    np.testing.assert_allclose(scan.ranges, expected, atol=1e-9)
    # a corner: the beam towards (10, 10)
    corner = math.atan2(SIDE - y, SIDE - x)
    r = cast_rays(x, y, [corner], SQUARE, max_range=50.0)
    assert r[0] == pytest.approx(math.hypot(SIDE - x, SIDE - y), abs=1e-9)


@settings(max_examples=80)
@given(st.floats(0.01, SIDE - 0.01), st.floats(0.01, SIDE - 0.01), st.floats(-4, 4))
def test_exact_ranges_anywhere_in_the_room(x: float, y: float, th: float) -> None:
    angles = th + LidarSpec(n_beams=64).angles()
    got = cast_rays(x, y, angles, SQUARE, max_range=100.0)
    np.testing.assert_allclose(got, square_ranges(x, y, angles), rtol=1e-9, atol=1e-9)


def test_max_range_and_min_range() -> None:
    spec = LidarSpec(n_beams=4, max_range=4.0, min_range=0.5)
    scan = simulate_scan(square_world(), (3.0, 5.0, 0.0), spec)  # walls at 3, 5, 7, 5
    # beams: -pi -> 3 m (hit), -pi/2 -> 5 m (beyond: no return), 0 -> 7 m (none), pi/2 -> 5 m
    assert scan.ranges.tolist() == pytest.approx([3.0, 4.0, 4.0, 4.0])
    assert scan.hits.tolist() == [True, False, False, False]
    near = simulate_scan(square_world(), (0.2, 5.0, 0.0), spec)  # wall 0.2 m behind
    assert near.ranges[0] == 4.0 and not near.hits[0]
    with pytest.raises(ValueError):
        LidarSpec(max_range=0.0)
    with pytest.raises(ValueError):
        LidarSpec(n_beams=0)


def test_circles_segments_ends_and_parallel_rays() -> None:
    circles = np.array([[5.0, 0.0, 1.0]])
    grazing = math.asin(1.0 / 5.0) - 1e-9
    r = cast_rays(0.0, 0.0, [0.0, math.pi / 2, grazing], np.zeros((0, 4)), circles, 9)
    assert r[0] == pytest.approx(4.0)
    assert r[1] == 9.0  # misses
    assert r[2] == pytest.approx(math.sqrt(24.0), abs=1e-3)  # grazing
    seg = np.array([[2.0, -1.0, 2.0, 1.0]])
    beams = [math.atan2(1.0, 2.0), math.atan2(1.01, 2.0), 0.0, math.pi]
    r = cast_rays(0.0, 0.0, beams, seg, None, 9)
    assert r[0] == pytest.approx(math.hypot(2.0, 1.0))  # through the end point
    assert r[1] == 9.0 and r[2] == pytest.approx(2.0) and r[3] == 9.0  # past the end, behind
    along = np.array([[1.0, 0.0, 3.0, 0.0]])  # collinear with the ray: no crossing counted
    assert cast_rays(0.0, 0.0, [0.0], along, None, 9)[0] == 9.0
    # from inside a circle the ray meets its far side
    assert cast_rays(5.0, 0.0, [0.0], np.zeros((0, 4)), circles, 9)[0] == pytest.approx(1.0)


def test_range_noise_is_seeded_and_of_the_right_size() -> None:
    spec = LidarSpec(n_beams=360, max_range=20.0, range_sigma=0.02)
    world = square_world()
    exact = simulate_scan(world, (4.0, 6.0, 1.0), spec)
    a = simulate_scan(world, (4.0, 6.0, 1.0), spec, np.random.default_rng(5))
    b = simulate_scan(world, (4.0, 6.0, 1.0), spec, np.random.default_rng(5))
    np.testing.assert_array_equal(a.ranges, b.ranges)
    err = a.ranges - exact.ranges
    assert 0.015 < err.std() < 0.025 and abs(err.mean()) < 0.005


def test_scan_in_the_building_sees_clutter_and_objects() -> None:
    world = load_world()
    spec = LidarSpec(n_beams=720, max_range=8.0)
    obj = world.object("red-barrel")
    x, y = obj.x - 2.0, obj.y  # the barrel 2 m ahead, radius 0.3
    scan = simulate_scan(world, (x, y, 0.0), spec)
    ahead = int(np.argmin(np.abs(spec.angles())))
    assert scan.ranges[ahead] == pytest.approx(2.0 - obj.radius, abs=1e-9)
    ex, ey = scan.endpoints((x, y, 0.0))
    assert (ex[ahead], ey[ahead]) == pytest.approx((obj.x - obj.radius, obj.y))
    assert scan.subsample(30).ranges.size in range(30, 40)
    with pytest.raises(ValueError):
        Scan(np.zeros(3), np.zeros(4), 1.0)


def test_grid_caster_agrees_with_exact_casting() -> None:
    res = 0.05
    world = square_world()
    grid = world.rasterize(res, origin=(-0.5, -0.5), shape=(220, 220))
    rng = np.random.default_rng(1)
    xs = rng.uniform(0.5, 9.5, 300)
    ys = rng.uniform(0.5, 9.5, 300)
    angles = rng.uniform(-math.pi, math.pi, 300)
    got = cast_rays_grid(grid, res, (-0.5, -0.5), xs, ys, angles, 8.0)
    exact = np.minimum(square_ranges(xs, ys, angles), 8.0)
    # never beyond the wall by more than a step; the end point lies in the wall's cells
    assert np.all(got - exact <= 0.5 * res + 1e-9)
    hit = got < 8.0
    px, py = xs + got * np.cos(angles), ys + got * np.sin(angles)
    to_wall = np.minimum(np.minimum(np.abs(px), np.abs(SIDE - px)),
                         np.minimum(np.abs(py), np.abs(SIDE - py)))  # fmt: skip
    assert np.all(to_wall[hit] <= 1.5 * res)
    assert np.all(got[~hit] == exact[~hit])
    assert np.median(np.abs(got - exact)) < res
    # shape is kept, and a ray leaving the grid reads max range
    out = cast_rays_grid(grid, res, (-0.5, -0.5), np.full((2, 3), 5.0), np.full((2, 3), 5.0),
                         np.zeros((2, 3)), 20.0)  # fmt: skip
    assert out.shape == (2, 3) and out[0, 0] == pytest.approx(5.0, abs=res)
    empty = np.zeros((10, 10), dtype=bool)
    assert cast_rays_grid(empty, 1.0, (0.0, 0.0), [5.0], [5.0], [0.0], 3.0)[0] == 3.0
