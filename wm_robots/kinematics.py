"""Differential-drive kinematics: owns the `Pose` type, exact (arc) integration of a velocity
command (`step`, `step_many`), noisy odometry (`odometry_step`), pose algebra (`relative_pose`,
`compose`, `wrap_angle`) and wheel/twist conversions.

Units: metres, seconds, radians; `theta` is the heading, counter-clockwise from +x, kept in
[-pi, pi). Pure functions; randomness only from a `numpy.random.Generator` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_STRAIGHT = 1e-9  # |w * dt| below this: integrate as a straight line


class Pose(NamedTuple):
    """A planar pose: position (m) and heading (rad)."""

    x: float
    y: float
    theta: float


def wrap_angle(angle: float) -> float:
    """`angle` wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def wrap_angles(angles: npt.ArrayLike) -> FloatArray:
    """Vectorised `wrap_angle`."""
    return (np.asarray(angles, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def step(pose: Pose | tuple[float, float, float], v: float, w: float, dt: float) -> Pose:
    """The pose after driving at linear speed `v` (m/s) and turn rate `w` (rad/s) for `dt` s,
    integrated exactly (a circular arc, or a straight line when `w` is ~0)."""
    x, y, theta = pose
    dtheta = w * dt
    if abs(dtheta) < _STRAIGHT:
        return Pose(x + v * dt * math.cos(theta), y + v * dt * math.sin(theta), wrap_angle(theta))
    radius = v / w
    new_theta = theta + dtheta
    return Pose(
        x + radius * (math.sin(new_theta) - math.sin(theta)),
        y - radius * (math.cos(new_theta) - math.cos(theta)),
        wrap_angle(new_theta),
    )


def step_many(poses: npt.ArrayLike, v: npt.ArrayLike, w: npt.ArrayLike, dt: float) -> FloatArray:
    """Vectorised `step`: `poses` (N, 3), `v` and `w` scalars or (N,); returns a new (N, 3)."""
    p = np.asarray(poses, dtype=np.float64)
    v = np.broadcast_to(np.asarray(v, dtype=np.float64), p.shape[:1])
    w = np.broadcast_to(np.asarray(w, dtype=np.float64), p.shape[:1])
    x, y, theta = p[:, 0], p[:, 1], p[:, 2]
    dtheta = w * dt
    straight = np.abs(dtheta) < _STRAIGHT
    safe_w = np.where(straight, 1.0, w)
    new_theta = theta + dtheta
    radius = v / safe_w
    arc_x = x + radius * (np.sin(new_theta) - np.sin(theta))
    arc_y = y - radius * (np.cos(new_theta) - np.cos(theta))
    line_x = x + v * dt * np.cos(theta)
    line_y = y + v * dt * np.sin(theta)
    out = np.empty_like(p)
    out[:, 0] = np.where(straight, line_x, arc_x)
    out[:, 1] = np.where(straight, line_y, arc_y)
    out[:, 2] = wrap_angles(new_theta)
    return out


@dataclass(frozen=True)
class OdometryNoise:
    """Standard deviations of the speed errors odometry makes, proportional to the motion:
    the measured v gets N(0, (v_v*|v| + v_w*|w|)^2), the measured w N(0, (w_v*|v| + w_w*|w|)^2).
    The defaults give a few centimetres of drift per metre and ~2 degrees per turn."""

    v_v: float = 0.03
    v_w: float = 0.01
    w_v: float = 0.02
    w_w: float = 0.05

    def __post_init__(self) -> None:
        for name in ("v_v", "v_w", "w_v", "w_w"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"OdometryNoise.{name} must be a finite number >= 0, got {value}")


NO_NOISE = OdometryNoise(0.0, 0.0, 0.0, 0.0)


def odometry_step(
    pose: Pose | tuple[float, float, float],
    v: float,
    w: float,
    dt: float,
    rng: np.random.Generator,
    noise: OdometryNoise = OdometryNoise(),
) -> Pose:
    """The odometry's pose estimate after a step: `step` with the wheels' measured speeds,
    which differ from the true `v`, `w` by noise drawn from `rng` (see `OdometryNoise`).
    Feed it the previous odometry pose; the gap to the true pose then grows as a random walk."""
    sigma_v = noise.v_v * abs(v) + noise.v_w * abs(w)
    sigma_w = noise.w_v * abs(v) + noise.w_w * abs(w)
    ev, ew = rng.normal(0.0, 1.0, size=2)
    return step(pose, v + sigma_v * ev, w + sigma_w * ew, dt)


def relative_pose(
    a: Pose | tuple[float, float, float], b: Pose | tuple[float, float, float]
) -> Pose:
    """Pose `b` seen from pose `a` (the motion from `a` to `b` in `a`'s frame)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return Pose(c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2]))


def compose(a: Pose | tuple[float, float, float], delta: Pose | tuple[float, float, float]) -> Pose:
    """Pose `a` moved by `delta` given in `a`'s frame (inverse of `relative_pose`)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return Pose(
        a[0] + c * delta[0] - s * delta[1],
        a[1] + s * delta[0] + c * delta[1],
        wrap_angle(a[2] + delta[2]),
    )


def twist_to_wheels(v: float, w: float, wheel_base: float) -> tuple[float, float]:
    """Left and right wheel rim speeds (m/s) for body speeds `v`, `w`."""
    half = 0.5 * wheel_base
    return v - w * half, v + w * half


def wheels_to_twist(left: float, right: float, wheel_base: float) -> tuple[float, float]:
    """Body speeds (v, w) from left and right wheel rim speeds."""
    return 0.5 * (left + right), (right - left) / wheel_base


def clamp_twist(v: float, w: float, max_v: float, max_w: float) -> tuple[float, float]:
    """`v`, `w` clipped to +-`max_v`, +-`max_w` (non-finite values become 0: stop)."""
    v = 0.0 if not math.isfinite(v) else max(-max_v, min(max_v, v))
    w = 0.0 if not math.isfinite(w) else max(-max_w, min(max_w, w))
    return v, w
