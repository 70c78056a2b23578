"""Pure-pursuit path follower: commands, arrival, progress, blocked detection, closed loop."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from wm_robots.control import (
    FollowerConfig,
    PathFollower,
    cumulative_lengths,
    first_blocked,
    path_length,
    point_at,
    project,
    pure_pursuit,
    wrap_angle,
)
from wm_robots.planner import GridFrame, Plan, PlannerConfig, plan

DT = 0.05


def simulate(
    follower: PathFollower,
    pose: tuple[float, float, float],
    steps: int = 2000,
    rng: np.random.Generator | None = None,
) -> tuple[list[tuple[float, float, float]], list[float]]:
    """Unicycle kinematics, optional noise on the executed command; returns poses and progress."""
    poses = [pose]
    progress = []
    x, y, th = pose
    cfg = follower.config
    for _ in range(steps):
        cmd = follower.step((x, y, th))
        assert 0.0 <= cmd.v <= cfg.max_speed + 1e-9
        assert abs(cmd.w) <= cfg.max_turn_rate + 1e-9
        progress.append(cmd.progress)
        if cmd.arrived:
            break
        v, w = cmd.v, cmd.w
        if rng is not None:
            v *= 1.0 + rng.normal(0.0, 0.05)
            w += rng.normal(0.0, 0.05)
        x += v * math.cos(th) * DT
        y += v * math.sin(th) * DT
        th = wrap_angle(th + w * DT)
        poses.append((x, y, th))
    return poses, progress


def test_path_geometry() -> None:
    path = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    cum = cumulative_lengths(path)
    assert cum.tolist() == [0.0, 3.0, 7.0]
    assert path_length([(0, 0), (0, 0), (3, 4)]) == 5.0
    assert point_at(path, cum, 5.0) == pytest.approx((3.0, 2.0))
    assert point_at(path, cum, 99.0) == (3.0, 4.0)
    s, d = project(path, cum, (1.0, 0.5))
    assert (s, d) == pytest.approx((1.0, 0.5))
    # a window keeps the projection ahead of where the robot already is
    s, _ = project(path, cum, (1.0, 0.5), s_min=4.0)
    assert s == pytest.approx(4.0)


def test_pure_pursuit_law() -> None:
    cfg = FollowerConfig(max_speed=0.5, max_turn_rate=1.0)
    v, w = pure_pursuit((0, 0, 0), (1.0, 0.0), cfg)
    assert v == pytest.approx(0.5) and w == pytest.approx(0.0)
    v, w = pure_pursuit((0, 0, 0), (1.0, 0.3), cfg)
    assert v > 0 and w > 0  # target on the left: turn counter-clockwise
    v, w = pure_pursuit((0, 0, 0), (1.0, -0.3), cfg)
    assert w < 0
    v, w = pure_pursuit((0, 0, 0), (-1.0, 0.1), cfg)  # behind: turn in place
    assert v == 0.0 and abs(w) > 0
    v, w = pure_pursuit((0, 0, 0), (0.3, 0.25), cfg)  # tight arc: speed drops to respect max w
    assert abs(w) <= 1.0 + 1e-12 and v < 0.5
    assert pure_pursuit((1, 1, 0), (1, 1), cfg) == (0.0, 0.0)


@pytest.mark.parametrize("heading", [0.0, math.pi / 2, math.pi, -2.5])
def test_follower_reaches_goal_of_l_path(heading: float) -> None:
    path = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.0)]
    f = PathFollower(path, FollowerConfig(goal_tolerance_m=0.08))
    poses, progress = simulate(f, (0.0, 0.0, heading))
    assert f.arrived, f"stopped at {poses[-1]}"
    assert math.dist(poses[-1][:2], (3.0, 2.0)) <= 0.08
    assert progress[-1] == 1.0
    assert all(b >= a for a, b in itertools.pairwise(progress)), "progress went back"
    # it followed the path: never far from it
    arr = np.array(path)
    cum = cumulative_lengths(arr)
    worst = max(project(arr, cum, p[:2])[1] for p in poses)
    assert worst < 0.35
    # and the time is about length / speed, not much more
    assert len(poses) * DT < 5.0 / 0.5 * 1.8 + 4.0


def test_follower_with_noisy_actuation_still_arrives() -> None:
    rng = np.random.default_rng(42)
    path = [(0.0, 0.0), (2.0, 1.0), (4.0, 0.0), (4.0, 3.0), (1.0, 3.0)]
    f = PathFollower(path)
    poses, progress = simulate(f, (0.0, 0.0, 0.3), rng=rng)
    assert f.arrived
    assert math.dist(poses[-1][:2], (1.0, 3.0)) <= f.config.goal_tolerance_m
    assert min(progress) >= 0.0 and max(progress) == 1.0


def test_arrival_latches_and_degenerate_path() -> None:
    f = PathFollower([(1.0, 1.0)])
    cmd = f.step((1.05, 1.0, 0.0))
    assert cmd.arrived and cmd.v == 0 and cmd.w == 0 and f.progress == 1.0
    assert f.step((5.0, 5.0, 0.0)).arrived  # stays arrived
    g = PathFollower([(0.0, 0.0), (2.0, 0.0)])
    c = g.step((0.0, 0.0, 0.0))
    assert not c.arrived and c.progress == 0.0 and c.remaining == pytest.approx(2.0)
    with pytest.raises(ValueError):
        PathFollower([])


def test_blocked_detection_looks_ahead_only() -> None:
    res, ox, oy = 0.1, 0.0, 0.0
    mask = np.zeros((20, 50), dtype=bool)
    path = [(0.5, 1.0), (4.5, 1.0)]
    f = PathFollower(path)
    assert not f.blocked(mask, res, ox, oy)
    mask[10, 20] = True  # a new obstacle on the path at x = 2.0..2.1
    s = first_blocked(path, mask, res, ox, oy)
    assert s == pytest.approx(1.5, abs=0.06)
    assert f.blocked(mask, res, ox, oy, horizon_m=2.0)
    assert not f.blocked(mask, res, ox, oy, horizon_m=1.0)  # beyond the horizon
    # once the robot has passed it, it no longer matters
    for x in np.arange(0.5, 3.0, 0.05):
        f.step((float(x), 1.0, 0.0))
    assert f.s > 2.2
    assert not f.blocked(mask, res, ox, oy)
    # samples off the grid never count as blocked
    assert first_blocked([(-5.0, -5.0), (-4.0, -5.0)], mask, res, ox, oy) is None


def test_plan_then_follow_through_a_door_never_touches_a_wall() -> None:
    res = 0.05
    g = np.zeros((60, 121), dtype=np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[:, 60] = 100
    g[22:38, 60] = 0
    fr = GridFrame.for_grid(g, res, 0.0, 0.0)
    p = plan(g, fr, (0.5, 2.5), (5.5, 0.5), PlannerConfig(robot_radius_m=0.2))
    assert isinstance(p, Plan)
    f = PathFollower(p.path, FollowerConfig(lookahead_m=0.3))
    poses, _ = simulate(f, (0.5, 2.5, -math.pi / 2))
    assert f.arrived
    occ = g >= 50
    for x, y, _ in poses:
        gx, gy = fr.world_to_grid(x, y)
        assert not occ[gy, gx], f"robot centre entered a wall at {(x, y)}"
    ys, xs = np.nonzero(occ)
    centres = np.stack([(xs + 0.5) * res, (ys + 0.5) * res], axis=1)
    clearance = min(float(np.min(np.hypot(*(centres - np.array(p_[:2])).T))) for p_ in poses)
    assert clearance > 0.1
