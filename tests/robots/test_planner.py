"""A* planner: frames, inflation, scenario grids (corridor, room with a door) and no-path cases."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from wm_robots.planner import (
    UNKNOWN,
    GridFrame,
    NoPath,
    NoPathReason,
    Plan,
    PlannerConfig,
    cost_map,
    disk_offsets,
    distance_field,
    grid_to_world,
    inflate,
    line_is_clear,
    plan,
    world_to_grid,
)

RES = 0.05


def boxed(h: int, w: int) -> np.ndarray:
    """A free h x w grid with a one-cell wall all round."""
    g = np.zeros((h, w), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    return g


def frame(g: np.ndarray, ox: float = 0.0, oy: float = 0.0) -> GridFrame:
    return GridFrame.for_grid(g, RES, ox, oy)


def min_clearance(p: Plan, g: np.ndarray, fr: GridFrame) -> float:
    """Smallest distance (m) from any point along the plan to the centre of an occupied cell."""
    ys, xs = np.nonzero(g >= 50)
    occ = np.stack([fr.origin_x + (xs + 0.5) * RES, fr.origin_y + (ys + 0.5) * RES], axis=1)
    best = math.inf
    for a, b in zip(p.path, p.path[1:], strict=False):
        for t in np.linspace(0.0, 1.0, 50):
            q = np.array(a) + t * (np.array(b) - np.array(a))
            best = min(best, float(np.min(np.hypot(*(occ - q).T))))
    return best


def test_world_grid_round_trip() -> None:
    assert world_to_grid(0.0, 0.0, 0.1, -1.0, -2.0) == (10, 20)
    assert world_to_grid(-1.0, -2.0, 0.1, -1.0, -2.0) == (0, 0)
    assert world_to_grid(-1.01, -2.0, 0.1, -1.0, -2.0) == (-1, 0)
    x, y = grid_to_world(3, 4, 0.1, -1.0, -2.0)
    assert (x, y) == pytest.approx((-0.65, -1.55))
    fr = GridFrame(0.1, -1.0, -2.0, 10, 20)
    assert fr.world_to_grid(x, y) == (3, 4)
    assert fr.contains_point(-0.99, -1.99) and not fr.contains_point(0.01, 0.0)
    assert not fr.contains_point(math.nan, 0.0)
    with pytest.raises(ValueError):
        GridFrame(0.0, 0, 0, 1, 1)


@pytest.mark.parametrize("radius", [0.0, 1.0, 1.5, 2.9, 4.0, 7.0])
def test_inflate_matches_brute_force(radius: float) -> None:
    rng = np.random.default_rng(7)
    mask = rng.random((40, 33)) < 0.03
    expect = np.zeros_like(mask)
    ys, xs = np.nonzero(mask)
    for y, x in zip(ys, xs, strict=True):
        for dx, dy in disk_offsets(radius):
            if 0 <= y + dy < 40 and 0 <= x + dx < 33:
                expect[y + dy, x + dx] = True
    np.testing.assert_array_equal(inflate(mask, radius), expect)


def test_corridor_path_stays_off_the_walls() -> None:
    # a 4 m x 1 m corridor (80 x 20 cells), robot radius 0.2 m
    g = boxed(20, 80)
    fr = frame(g)
    cfg = PlannerConfig(robot_radius_m=0.2, clearance_m=0.0)
    p = plan(g, fr, (0.4, 0.5), (3.6, 0.5), cfg)
    assert isinstance(p, Plan), p
    assert p.path[0] == (0.4, 0.5) and p.path[-1] == (3.6, 0.5)
    assert p.length == pytest.approx(3.2, abs=0.01)
    assert len(p.path) == 2  # pruned to a straight line
    assert min_clearance(p, g, fr) >= 0.2


def test_room_with_door() -> None:
    # two 3 m x 3 m rooms side by side, a 0.8 m door in the wall between them at y in [1.1, 1.9)
    g = boxed(60, 121)
    g[:, 60] = 100
    g[22:38, 60] = 0
    fr = frame(g)
    cfg = PlannerConfig(robot_radius_m=0.2)
    p = plan(g, fr, (0.5, 2.5), (5.5, 2.5), cfg)
    assert isinstance(p, Plan), p
    # it crosses the wall plane through the door
    xs = [c[0] for c in p.cells]
    crossing = [c for c in p.cells if c[0] == 60]
    assert crossing and all(22 <= gy < 38 for _, gy in crossing)
    assert min(xs) >= 0 and max(xs) <= 120
    assert min_clearance(p, g, fr) >= 0.2 - 1e-9
    # every pruned segment is clear of blocked cells
    costs = cost_map(g, RES, cfg)
    for a, b in zip(p.path, p.path[1:], strict=False):
        assert line_is_clear(costs, fr.world_to_grid(*a), fr.world_to_grid(*b), math.inf)
    # longer than straight, shorter than absurd
    assert 5.0 < p.length < 6.5
    assert p.cost >= p.length - 1e-6


def test_door_too_narrow_for_the_robot_is_unreachable() -> None:
    g = boxed(60, 121)
    g[:, 60] = 100
    g[28:33, 60] = 0  # a 0.25 m gap: a robot of radius 0.2 m does not fit
    p = plan(g, frame(g), (0.5, 1.5), (5.5, 1.5), PlannerConfig(robot_radius_m=0.2))
    assert isinstance(p, NoPath) and p.reason is NoPathReason.UNREACHABLE
    assert not p
    # a small robot does
    small = plan(g, frame(g), (0.5, 1.5), (5.5, 1.5), PlannerConfig(robot_radius_m=0.05))
    assert isinstance(small, Plan)


def test_walled_off_goal_is_unreachable() -> None:
    g = boxed(60, 60)
    g[30:45, 30] = g[30:45, 44] = 100
    g[30, 30:45] = g[44, 30:45] = 100
    p = plan(g, frame(g), (0.5, 0.5), (1.85, 1.85), PlannerConfig(robot_radius_m=0.1))
    assert isinstance(p, NoPath)
    assert p.reason == NoPathReason.UNREACHABLE == "unreachable"
    assert "no path" in p.detail


def test_goal_in_obstacle_and_start_in_obstacle() -> None:
    g = boxed(40, 40)
    g[10:20, 10:20] = 100
    fr = frame(g)
    p = plan(g, fr, (0.2, 0.2), (0.75, 0.75), PlannerConfig(robot_radius_m=0.1))
    assert isinstance(p, NoPath) and p.reason is NoPathReason.GOAL_BLOCKED
    p = plan(g, fr, (0.75, 0.75), (0.2, 0.2), PlannerConfig(robot_radius_m=0.1))
    assert isinstance(p, NoPath) and p.reason is NoPathReason.START_BLOCKED


def test_start_or_goal_outside_the_map() -> None:
    g = boxed(40, 40)
    fr = frame(g, ox=-1.0, oy=-1.0)  # covers [-1, 1) x [-1, 1)
    p = plan(g, fr, (5.0, 0.0), (0.0, 0.0))
    assert isinstance(p, NoPath) and p.reason is NoPathReason.START_OUTSIDE
    p = plan(g, fr, (0.0, 0.0), (0.0, -1.2))
    assert isinstance(p, NoPath) and p.reason is NoPathReason.GOAL_OUTSIDE
    p = plan(g, fr, (0.0, 0.0), (math.inf, 0.0))
    assert isinstance(p, NoPath) and p.reason is NoPathReason.GOAL_OUTSIDE
    assert isinstance(plan(g, fr, (0.0, 0.0), (0.5, 0.5)), Plan)


def test_goal_close_to_wall_moves_into_free_space_and_start_in_band_escapes() -> None:
    g = boxed(40, 40)
    fr = frame(g)
    cfg = PlannerConfig(robot_radius_m=0.2, goal_tolerance_m=0.3)
    p = plan(g, fr, (1.0, 1.0), (1.0, 0.1), cfg)  # goal 0.05 m from the wall cells' edge
    assert isinstance(p, Plan), p
    assert p.goal is not None and p.goal[1] >= 0.2 and math.dist(p.goal, (1.0, 0.1)) <= 0.3
    # a robot standing 0.1 m from a wall (inside its inflated band) can still leave
    p = plan(g, fr, (1.0, 0.15), (1.0, 1.5), cfg)
    assert isinstance(p, Plan), p
    # but a goal far inside the band with a small tolerance is refused
    cfg2 = PlannerConfig(robot_radius_m=0.3, goal_tolerance_m=0.05)
    p = plan(g, fr, (1.0, 1.0), (1.0, 0.1), cfg2)
    assert isinstance(p, NoPath) and p.reason is NoPathReason.GOAL_BLOCKED


def test_unknown_cells_blocked_or_costly() -> None:
    # a wall with a short way through unknown space and a long way round through known space
    g = boxed(60, 60)
    g[1:59, 30] = 100
    g[2:20, 30] = UNKNOWN  # unknown gap near the bottom
    g[50:58, 30] = 0  # known door at the top
    fr = frame(g)
    start, goal = (0.5, 0.5), (2.5, 0.5)
    blocked = plan(g, fr, start, goal, PlannerConfig(robot_radius_m=0.1, unknown="blocked"))
    costly = plan(
        g, fr, start, goal, PlannerConfig(robot_radius_m=0.1, unknown="costly", unknown_cost=3)
    )
    assert isinstance(blocked, Plan) and isinstance(costly, Plan)
    assert all(gy >= 50 for gx, gy in blocked.cells if gx == 30)  # through the known door
    assert any(gy < 20 for gx, gy in costly.cells if gx == 30)  # through the unknown gap
    assert costly.length < blocked.length
    # an unknown goal is refused only when unknown is blocked
    g2 = boxed(40, 40)
    g2[20:30, 20:30] = UNKNOWN
    r = plan(g2, frame(g2), (0.2, 0.2), (1.2, 1.2), PlannerConfig(unknown="blocked"))
    assert isinstance(r, NoPath) and r.reason is NoPathReason.GOAL_BLOCKED
    assert isinstance(plan(g2, frame(g2), (0.2, 0.2), (1.2, 1.2)), Plan)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_astar_is_optimal_against_dijkstra(seed: int) -> None:
    rng = np.random.default_rng(seed)
    g = np.where(rng.random((50, 50)) < 0.25, 100, 0).astype(np.int8)
    g[rng.random((50, 50)) < 0.1] = UNKNOWN
    g[2, 2] = g[47, 47] = 0
    fr = frame(g)
    cfg = PlannerConfig(robot_radius_m=0.0, clearance_m=0.0, prune=False)
    costs = cost_map(g, RES, cfg)
    field = distance_field(costs, (2, 2), RES)
    p = plan(g, fr, fr.grid_to_world(2, 2), fr.grid_to_world(47, 47), cfg, costs=costs)
    if math.isfinite(field[47, 47]):
        assert isinstance(p, Plan)
        assert p.cost == pytest.approx(field[47, 47], rel=1e-9)
        # consecutive cells are 8-neighbours and none is blocked
        for (ax, ay), (bx, by) in zip(p.cells, p.cells[1:], strict=False):
            assert max(abs(ax - bx), abs(ay - by)) == 1
            assert np.isfinite(costs[by, bx])
    else:
        assert isinstance(p, NoPath) and p.reason is NoPathReason.UNREACHABLE


def test_open_grid_cost_is_octile_distance() -> None:
    g = np.zeros((100, 100), dtype=np.int8)
    fr = frame(g)
    cfg = PlannerConfig(clearance_m=0.0, prune=False)
    p = plan(g, fr, fr.grid_to_world(5, 5), fr.grid_to_world(85, 45), cfg)
    assert isinstance(p, Plan)
    octile = (80 - 40) + math.sqrt(2) * 40
    assert p.cost == pytest.approx(octile * RES)


def building(n: int = 400) -> np.ndarray:
    """n x n cells of 5 cm: a grid of rooms (every 4 m), doors between them, some clutter."""
    g = boxed(n, n)
    for k in range(80, n, 80):
        g[:, k] = 100
        g[k, :] = 100
        for d in range(40, n, 80):
            g[d - 8 : d + 8, k] = 0
            g[k, d - 8 : d + 8] = 0
    rng = np.random.default_rng(11)
    for _ in range(60):
        y, x = rng.integers(5, n - 10, size=2)
        g[y : y + 4, x : x + 4] = 100
    g[:12, :12] = 0
    g[-12:, -12:] = 0
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    return g


def test_plans_across_400x400_fast() -> None:
    g = building()
    fr = frame(g)
    best = math.inf
    result = None
    for _ in range(2):
        t0 = time.perf_counter()
        result = plan(g, fr, (0.3, 0.3), (19.7, 19.7))
        best = min(best, time.perf_counter() - t0)
    assert isinstance(result, Plan), result
    assert best < 0.5, f"planning took {best:.3f} s"
    # and an unreachable goal is found out quickly too (the whole map is searched)
    g2 = g.copy()
    g2[360:, 360] = 100
    g2[360, 360:] = 100
    t0 = time.perf_counter()
    r = plan(g2, fr, (0.3, 0.3), (19.7, 19.7))
    assert isinstance(r, NoPath) and r.reason is NoPathReason.UNREACHABLE
    assert time.perf_counter() - t0 < 1.0


def test_no_corner_cutting_between_diagonal_obstacles() -> None:
    # two obstacle cells touching at a corner form a wall a diagonal move must not slip through
    g = np.zeros((10, 10), dtype=np.int8)
    for i in range(10):
        g[i, 9 - i] = 100  # an anti-diagonal line of single cells
    fr = frame(g)
    cfg = PlannerConfig(robot_radius_m=0.0, clearance_m=0.0, prune=False)
    p = plan(g, fr, fr.grid_to_world(1, 1), fr.grid_to_world(8, 8), cfg)
    assert isinstance(p, NoPath) and p.reason is NoPathReason.UNREACHABLE
