"""Path following for a differential-drive robot: pure pursuit to (v, w) velocity commands.

This module owns: path geometry helpers (arc lengths, projection of the robot onto the path,
the point at an arc length), the pure-pursuit law (`pure_pursuit`), the stateful follower
(`PathFollower`: monotonic progress 0..1 along the path, arrival detection, slowing down near the
goal, turning in place when the path is behind the robot) and the blocked check that tells the
caller to replan (`first_blocked`, `PathFollower.blocked`). No I/O, no clocks: the caller passes
poses and reads commands.

Conventions: a pose is (x, y, heading) in metres and radians, heading counter-clockwise from +x;
`v` is forward speed in m/s, `w` the turn rate in rad/s (positive = counter-clockwise).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Point = tuple[float, float]
Pose = tuple[float, float, float]
Cell = tuple[int, int]


def wrap_angle(a: float) -> float:
    """`a` wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# -------------------------------------------------------------------------------- path geometry
def as_path_array(path: Sequence[Point]) -> npt.NDArray[np.float64]:
    """The path as an (n, 2) float array, consecutive duplicate points dropped."""
    arr = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if arr.shape[0] == 0:
        raise ValueError("a path needs at least one point")
    if not np.all(np.isfinite(arr)):
        raise ValueError("path points must be finite")
    keep = np.ones(arr.shape[0], dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(arr, axis=0)) > 1e-12, axis=1)
    return arr[keep]


def cumulative_lengths(path: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Arc length at each vertex of the path (first 0, last the total length)."""
    seg = np.hypot(*np.diff(path, axis=0).T) if len(path) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def path_length(path: Sequence[Point]) -> float:
    return float(cumulative_lengths(as_path_array(path))[-1])


def point_at(path: npt.NDArray[np.float64], cum: npt.NDArray[np.float64], s: float) -> Point:
    """The point at arc length `s` along the path (clamped to its ends)."""
    if len(path) == 1 or s <= 0:
        return (float(path[0, 0]), float(path[0, 1]))
    if s >= cum[-1]:
        return (float(path[-1, 0]), float(path[-1, 1]))
    i = int(np.searchsorted(cum, s, side="right")) - 1
    i = min(max(i, 0), len(path) - 2)
    seg = cum[i + 1] - cum[i]
    t = 0.0 if seg <= 0 else (s - cum[i]) / seg
    p = path[i] + t * (path[i + 1] - path[i])
    return (float(p[0]), float(p[1]))


def project(
    path: npt.NDArray[np.float64],
    cum: npt.NDArray[np.float64],
    point: Point,
    s_min: float = 0.0,
    s_max: float = math.inf,
) -> tuple[float, float]:
    """The arc length of the point of the path nearest to `point`, looking only at the part of the
    path between arc lengths `s_min` and `s_max`, and the distance to it: (s, distance)."""
    p = np.asarray(point, dtype=np.float64)
    if len(path) == 1:
        return 0.0, float(np.hypot(*(p - path[0])))
    a = path[:-1]
    d = path[1:] - a
    seg_len = cum[1:] - cum[:-1]
    L2 = np.maximum(seg_len**2, 1e-18)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / L2, 0.0, 1.0)
    s = cum[:-1] + t * seg_len
    lo, hi = max(0.0, s_min), min(float(cum[-1]), s_max)
    if hi < lo:
        lo = hi
    # Restrict to the window: clamp each segment's candidate into [lo, hi], recompute positions.
    s = np.clip(s, np.maximum(cum[:-1], lo), np.minimum(cum[1:], hi))
    valid = (cum[1:] >= lo) & (cum[:-1] <= hi)
    t = np.where(seg_len > 0, (s - cum[:-1]) / np.maximum(seg_len, 1e-18), 0.0)
    q = a + t[:, None] * d
    dist = np.hypot(*(q - p).T)
    dist = np.where(valid, dist, np.inf)
    i = int(np.argmin(dist))
    return float(s[i]), float(dist[i])


# -------------------------------------------------------------------------------- pure pursuit
@dataclass(frozen=True, slots=True)
class FollowerConfig:
    """Tuning of the follower. `lookahead_m`: pure-pursuit look-ahead distance. `max_speed` (m/s),
    `max_turn_rate` (rad/s): command limits. `goal_tolerance_m`: arrival distance. `slowdown_m`:
    speed falls linearly to `min_speed` over this last stretch. `turn_in_place_rad`: when the
    target is further off the heading than this, the robot turns on the spot. `window_m`: how far
    ahead of its last progress the robot may be projected (keeps progress monotonic on paths that
    double back)."""

    lookahead_m: float = 0.4
    max_speed: float = 0.5
    max_turn_rate: float = 1.5
    goal_tolerance_m: float = 0.1
    slowdown_m: float = 0.5
    min_speed: float = 0.05
    turn_in_place_rad: float = math.radians(60.0)
    window_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("lookahead_m", "max_speed", "max_turn_rate", "goal_tolerance_m", "window_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if self.min_speed < 0 or self.min_speed > self.max_speed:
            raise ValueError("min_speed must be in [0, max_speed]")


def pure_pursuit(
    pose: Pose, target: Point, config: FollowerConfig | None = None, speed: float | None = None
) -> tuple[float, float]:
    """(v, w) that steer the robot at `pose` along the circular arc through `target`.

    The arc's curvature is 2 sin(alpha) / d (alpha the bearing of the target from the heading, d
    its distance). The forward speed is `speed` (default `config.max_speed`), reduced on tight
    arcs so the turn rate stays within `max_turn_rate`; when the target is more than
    `turn_in_place_rad` off the heading the robot turns on the spot towards it.
    """
    cfg = config or FollowerConfig()
    x, y, th = pose
    dx, dy = target[0] - x, target[1] - y
    d = math.hypot(dx, dy)
    if d < 1e-9:
        return 0.0, 0.0
    alpha = wrap_angle(math.atan2(dy, dx) - th)
    if abs(alpha) > cfg.turn_in_place_rad:
        w = math.copysign(cfg.max_turn_rate, alpha)
        # gentler near alignment so the robot does not overshoot with a coarse time step
        w *= min(1.0, abs(alpha) / max(cfg.turn_in_place_rad, 1e-6))
        return 0.0, w
    v = cfg.max_speed if speed is None else max(0.0, min(speed, cfg.max_speed))
    k = 2.0 * math.sin(alpha) / d
    w = k * v
    if abs(w) > cfg.max_turn_rate:
        w = math.copysign(cfg.max_turn_rate, w)
        v = abs(w / k) if k else v
    return v, w


# ------------------------------------------------------------------------------------ follower
@dataclass(frozen=True, slots=True)
class FollowCommand:
    """One step of the follower: the command (`v`, `w`), whether the robot has `arrived`, its
    `progress` (0..1 of the path's length), the metres `remaining`, the look-ahead `target` and
    the robot's distance from the path (`cross_track_m`)."""

    v: float
    w: float
    arrived: bool
    progress: float
    remaining: float
    target: Point
    cross_track_m: float


class PathFollower:
    """Follows one path; make a new one on a new plan. Call `step(pose)` at the control rate."""

    def __init__(self, path: Sequence[Point], config: FollowerConfig | None = None) -> None:
        self.config = config or FollowerConfig()
        self.path = as_path_array(path)
        self.cum = cumulative_lengths(self.path)
        self.length = float(self.cum[-1])
        self.goal: Point = (float(self.path[-1, 0]), float(self.path[-1, 1]))
        self._s = 0.0
        self._arrived = False

    @property
    def s(self) -> float:
        """Arc length reached along the path (never decreases)."""
        return self._s

    @property
    def progress(self) -> float:
        if self._arrived:
            return 1.0
        if self.length <= 0:
            return 0.0
        return min(1.0, self._s / self.length)

    @property
    def arrived(self) -> bool:
        return self._arrived

    def step(self, pose: Pose) -> FollowCommand:
        cfg = self.config
        x, y, _ = pose
        dist_goal = math.hypot(self.goal[0] - x, self.goal[1] - y)
        if self._arrived or dist_goal <= cfg.goal_tolerance_m:
            self._arrived = True
            self._s = self.length
            return FollowCommand(0.0, 0.0, True, 1.0, 0.0, self.goal, dist_goal)
        s, cross = project(self.path, self.cum, (x, y), self._s, self._s + cfg.window_m)
        self._s = max(self._s, s)
        remaining_path = self.length - self._s
        # Look further ahead when off the path, so the robot rejoins it smoothly.
        look = max(cfg.lookahead_m, cross)
        target = point_at(self.path, self.cum, self._s + look)
        if remaining_path <= look:
            target = self.goal
        remaining = max(remaining_path, 0.0) + cross
        speed = cfg.max_speed
        if cfg.slowdown_m > 0:
            speed = cfg.min_speed + (cfg.max_speed - cfg.min_speed) * min(
                1.0, dist_goal / cfg.slowdown_m
            )
        v, w = pure_pursuit(pose, target, cfg, speed)
        return FollowCommand(v, w, False, self.progress, remaining, target, cross)

    def blocked(
        self,
        blocked_mask: npt.NDArray[np.bool_],
        resolution: float,
        origin_x: float,
        origin_y: float,
        horizon_m: float = 1.5,
    ) -> bool:
        """True when the path within `horizon_m` ahead of the robot's progress crosses a True cell
        of `blocked_mask` (e.g. newly occupied cells): the caller should replan."""
        hit = first_blocked(
            self.path, blocked_mask, resolution, origin_x, origin_y, self._s, horizon_m
        )
        return hit is not None


def first_blocked(
    path: Sequence[Point] | npt.NDArray[np.float64],
    blocked_mask: npt.NDArray[np.bool_],
    resolution: float,
    origin_x: float,
    origin_y: float,
    s_from: float = 0.0,
    horizon_m: float = math.inf,
) -> float | None:
    """The arc length of the first point of the path, between `s_from` and `s_from + horizon_m`,
    that lies in a True cell of `blocked_mask` (indexed ``[gy, gx]``), or None. The path is
    sampled every half cell; samples outside the grid do not count as blocked."""
    arr = as_path_array(path) if not isinstance(path, np.ndarray) else path
    cum = cumulative_lengths(arr)
    s0 = max(0.0, s_from)
    s1 = min(float(cum[-1]), s_from + horizon_m)
    if s1 < s0:
        return None
    n = math.ceil((s1 - s0) / (resolution * 0.5)) + 1
    ss = np.linspace(s0, s1, n)
    if len(arr) == 1:
        pts = np.repeat(arr, n, axis=0)
    else:
        xs = np.interp(ss, cum, arr[:, 0])
        ys = np.interp(ss, cum, arr[:, 1])
        pts = np.stack([xs, ys], axis=1)
    gx = np.floor((pts[:, 0] - origin_x) / resolution).astype(np.int64)
    gy = np.floor((pts[:, 1] - origin_y) / resolution).astype(np.int64)
    h, w = blocked_mask.shape
    inside = (gx >= 0) & (gy >= 0) & (gx < w) & (gy < h)
    hits = np.zeros(n, dtype=bool)
    hits[inside] = np.asarray(blocked_mask, dtype=bool)[gy[inside], gx[inside]]
    idx = np.flatnonzero(hits)
    return float(ss[idx[0]]) if idx.size else None
