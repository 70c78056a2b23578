"""Frontier detection, clustering, target choice, and a small closed-loop exploration run."""

from __future__ import annotations

import numpy as np
import pytest

from wm_robots.exploration import (
    UNKNOWN,
    choose_frontier,
    explored_fraction,
    find_frontiers,
    frontier_mask,
    label_components,
)
from wm_robots.planner import GridFrame, Plan, PlannerConfig, cost_map, distance_field, plan

U = UNKNOWN


def test_frontier_mask_on_hand_made_grid() -> None:
    g = np.array(
        [
            [100, 100, 100, 100, 100, U],
            [100, 0, 0, 0, U, U],
            [100, 0, 0, 0, U, U],
            [100, 0, 100, 0, 0, U],
            [100, 100, 100, 100, 100, U],
        ],
        dtype=np.int8,
    )
    expect = np.zeros_like(g, dtype=bool)
    expect[1, 3] = expect[2, 3] = expect[3, 4] = True
    np.testing.assert_array_equal(frontier_mask(g), expect)
    # 8-connectivity also counts the diagonal contact of (gx=3, gy=3) with the unknown (4, 2)
    expect8 = expect.copy()
    expect8[3, 3] = True
    np.testing.assert_array_equal(frontier_mask(g, connectivity=8), expect8)
    # occupied cells and unknown cells are never frontiers; a fully known grid has none
    assert not frontier_mask(np.zeros((4, 4), np.int8)).any()
    with pytest.raises(ValueError):
        frontier_mask(g, connectivity=6)


def test_label_components_4_and_8() -> None:
    m = np.zeros((6, 6), dtype=bool)
    m[0, 0] = m[1, 1] = m[2, 2] = True  # a diagonal line
    m[5, 3:6] = True  # a row
    labels, n = label_components(m, connectivity=8)
    assert n == 2
    assert labels[0, 0] == labels[2, 2] == 1 and labels[5, 4] == 2
    labels4, n4 = label_components(m, connectivity=4)
    assert n4 == 4
    assert set(np.unique(labels4[m]).tolist()) == {1, 2, 3, 4}
    assert label_components(np.zeros((3, 3), bool)) == (pytest.approx(np.zeros((3, 3))), 0)


def two_frontier_grid() -> np.ndarray:
    """A known 20 x 40 room (walls round) open to the unknown on the left (a narrow strip of
    unknown beyond) and on the right (a wide one)."""
    g = np.full((30, 60), U, dtype=np.int8)
    g[5:25, 5:45] = 0
    g[5, 5:45] = g[24, 5:45] = 100
    g[5:25, 5] = 100
    g[5:25, 44] = 100
    g[10:14, 5] = 0  # small opening on the left (4 cells)
    g[10:20, 44] = 0  # big opening on the right (10 cells)
    return g


def test_find_frontiers_groups_and_targets() -> None:
    g = two_frontier_grid()
    fs = find_frontiers(g, 0.1, 0.0, 0.0, min_size=2, sensor_range_m=1.0)
    assert len(fs) == 2
    big, small = fs  # largest first
    assert big.size == 10 and small.size == 4
    assert set(big.cells[:, 0].tolist()) == {44} and set(small.cells[:, 0].tolist()) == {5}
    assert big.target_cell in {tuple(c) for c in big.cells.tolist()}
    assert big.target == pytest.approx(((44 + 0.5) * 0.1, (big.target_cell[1] + 0.5) * 0.1))
    assert big.gain > 0 and small.gain > 0
    # min_size drops the small one
    assert [f.size for f in find_frontiers(g, 0.1, 0.0, 0.0, min_size=5)] == [10]


def test_choose_frontier_nearest_gain_reachable_and_exclude() -> None:
    g = two_frontier_grid()
    res = 0.1
    fs = find_frontiers(g, res, 0.0, 0.0, min_size=2, sensor_range_m=1.0)
    assert fs[0].gain > fs[1].gain  # more unknown beyond the right opening
    near_left = (1.2, 1.2)
    c = choose_frontier(fs, near_left, res, 0.0, 0.0)
    assert c is not None and c.frontier.size == 4
    # weighting information gain heavily prefers the big opening
    c = choose_frontier(fs, near_left, res, 0.0, 0.0, gain_weight=10.0)
    assert c is not None and c.frontier.size == 10
    # a failed target is excluded
    c = choose_frontier(fs, near_left, res, 0.0, 0.0, exclude=[fs[1].target], exclude_radius_m=1)
    assert c is not None and c.frontier.size == 10
    # with a distance field, an unreachable frontier is skipped: wall off the left opening
    g2 = g.copy()
    g2[6:24, 10] = 100
    costs = cost_map(g2, res, PlannerConfig(robot_radius_m=0.1, clearance_m=0.0))
    fr = GridFrame.for_grid(g2, res, 0.0, 0.0)
    field = distance_field(costs, fr.world_to_grid(3.0, 1.5), res)
    c = choose_frontier(fs, (3.0, 1.5), res, 0.0, 0.0, distance_field=field)
    assert c is not None and c.frontier.size == 10
    assert np.isfinite(c.distance_m) and c.distance_m >= 1.3
    # nothing left
    assert choose_frontier([], (0.0, 0.0), res, 0.0, 0.0) is None


def test_closed_room_has_no_frontiers() -> None:
    g = np.zeros((20, 20), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[5, 5] = U  # an unknown cell inside is still a frontier...
    assert len(find_frontiers(g, 0.1, 0, 0, min_size=1)) == 1
    g[5, 5] = 0
    assert find_frontiers(g, 0.1, 0, 0, min_size=1) == []
    assert explored_fraction(g) == 1.0


def test_closed_loop_exploration_uncovers_the_building() -> None:
    """A perfect disc sensor (no occlusion) and a robot that jumps along its plans: frontier
    exploration must reveal every reachable free cell of a three-room building."""
    res = 0.1
    truth = np.zeros((50, 80), dtype=np.int8)
    truth[0, :] = truth[-1, :] = truth[:, 0] = truth[:, -1] = 100
    truth[:, 30] = 100
    truth[20:26, 30] = 0
    truth[25, 30:] = 100
    truth[25, 50:56] = 0
    truth[10:14, 10:14] = 100  # clutter
    known = np.full_like(truth, U)
    fr = GridFrame.for_grid(truth, res, 0.0, 0.0)
    yy, xx = np.mgrid[0:50, 0:80]
    cfg = PlannerConfig(robot_radius_m=0.15, clearance_m=0.0)
    rng = np.random.default_rng(3)

    def sense(x: float, y: float) -> None:
        near = np.hypot((xx + 0.5) * res - x, (yy + 0.5) * res - y) <= 1.5
        known[near] = truth[near]

    pos = (1.5, 1.5)
    sense(*pos)
    failed: list[tuple[float, float]] = []
    for _ in range(60):
        fs = find_frontiers(known, res, 0.0, 0.0, min_size=2)
        costs = cost_map(known, res, cfg)
        field = distance_field(costs, fr.world_to_grid(*pos), res)
        choice = choose_frontier(fs, pos, res, 0.0, 0.0, distance_field=field, exclude=failed)
        if choice is None:
            break
        p = plan(known, fr, pos, choice.target, cfg, costs=costs)
        if not isinstance(p, Plan):
            failed.append(choice.target)
            continue
        for a, b in zip(p.path, p.path[1:], strict=False):
            n = max(1, int(np.hypot(b[0] - a[0], b[1] - a[1]) / 0.5))
            for t in np.linspace(0.0, 1.0, n + 1)[1:]:
                sense(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
        pos = (p.path[-1][0] + rng.normal(0, 0.01), p.path[-1][1] + rng.normal(0, 0.01))
    # every truly free cell the robot can stand in, or see from there, is known
    free_truth = truth == 0
    inner = free_truth.copy()
    inner[:2, :] = inner[-2:, :] = inner[:, :2] = inner[:, -2:] = False
    assert np.all(known[inner] != U), f"{np.count_nonzero(known[inner] == U)} cells unexplored"
    assert np.all(known[known != U] == truth[known != U])
