"""Differential-drive kinematics and noisy odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wm_robots.kinematics import (
    NO_NOISE,
    OdometryNoise,
    Pose,
    clamp_twist,
    compose,
    odometry_step,
    relative_pose,
    step,
    step_many,
    twist_to_wheels,
    wheels_to_twist,
    wrap_angle,
)

coord = st.floats(-50, 50)
angle = st.floats(-10, 10)
speed = st.floats(-2, 2)
rate = st.floats(-3, 3)


def close(a: tuple[float, ...], b: tuple[float, ...], tol: float = 1e-9) -> bool:
    return (
        math.isclose(a[0], b[0], abs_tol=tol)
        and math.isclose(a[1], b[1], abs_tol=tol)
        and abs(wrap_angle(a[2] - b[2])) <= tol
    )


def test_straight_line_and_turn_on_the_spot() -> None:
    assert close(step(Pose(1, 2, 0), 0.5, 0.0, 2.0), (2.0, 2.0, 0.0))
    assert close(step(Pose(0, 0, math.pi / 2), 1.0, 0.0, 1.0), (0.0, 1.0, math.pi / 2))
    assert close(step(Pose(3, 4, 0), 0.0, 1.0, math.pi / 2), (3.0, 4.0, math.pi / 2))


def test_full_circle_returns_home_and_arcs_have_radius_v_over_w() -> None:
    pose = Pose(1.0, -2.0, 0.3)
    v, w, n = 0.5, 0.25, 100
    dt = 2 * math.pi / w / n
    centre = (pose.x - v / w * math.sin(pose.theta), pose.y + v / w * math.cos(pose.theta))
    p = pose
    for _ in range(n):
        p = step(p, v, w, dt)
        assert math.isclose(math.hypot(p.x - centre[0], p.y - centre[1]), v / w, rel_tol=1e-9)
    assert close(p, pose, 1e-9)


def test_quarter_turn_is_exact() -> None:
    # radius 1, a quarter circle left from the origin facing +x ends at (1, 1) facing +y
    assert close(step(Pose(0, 0, 0), 1.0, 1.0, math.pi / 2), (1.0, 1.0, math.pi / 2))


@given(coord, coord, angle, speed, rate, st.floats(0.0, 1.0))
def test_step_many_matches_step(
    x: float, y: float, th: float, v: float, w: float, dt: float
) -> None:
    expected = step(Pose(x, y, th), v, w, dt)
    got = step_many(np.array([[x, y, th], [x, y, th]]), v, w, dt)
    for row in got:
        assert close(tuple(row), expected, 1e-7)


@given(coord, coord, angle, coord, coord, angle)
def test_relative_pose_and_compose_are_inverse(
    x: float, y: float, th: float, x2: float, y2: float, th2: float
) -> None:
    a, b = Pose(x, y, th), Pose(x2, y2, th2)
    assert close(compose(a, relative_pose(a, b)), b, 1e-7)


@given(st.floats(-1e4, 1e4))
def test_wrap_angle_range(a: float) -> None:
    wrapped = wrap_angle(a)
    assert -math.pi <= wrapped < math.pi
    assert math.isclose(math.cos(wrapped), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(wrapped), math.sin(a), abs_tol=1e-6)


def test_odometry_without_noise_is_exact_and_seeded_noise_is_deterministic() -> None:
    rng = np.random.default_rng(0)
    assert odometry_step(Pose(0, 0, 0), 0.5, 0.2, 0.1, rng, NO_NOISE) == step(
        Pose(0, 0, 0), 0.5, 0.2, 0.1
    )
    runs = []
    for _ in range(2):
        r = np.random.default_rng(42)
        p = Pose(0, 0, 0)
        for _ in range(50):
            p = odometry_step(p, 0.5, 0.1, 0.1, r)
        runs.append(p)
    assert runs[0] == runs[1]
    # standing still adds no drift: noise is proportional to motion
    assert odometry_step(Pose(1, 1, 1), 0.0, 0.0, 0.1, rng) == Pose(1, 1, 1)


def test_odometry_drift_is_unbiased_and_grows_with_distance() -> None:
    rng = np.random.default_rng(7)
    noise = OdometryNoise()
    finals = {10: [], 40: []}
    for _ in range(200):
        truth = odom = Pose(0.0, 0.0, 0.0)
        for k in range(1, 41):
            truth = step(truth, 0.5, 0.0, 0.1)
            odom = odometry_step(odom, 0.5, 0.0, 0.1, rng, noise)
            if k in finals:
                finals[k].append((odom.x - truth.x, odom.y - truth.y))
    short, long = np.array(finals[10]), np.array(finals[40])
    assert abs(long[:, 0].mean()) < 0.01
    assert np.hypot(*long.T).std() > 1.5 * np.hypot(*short.T).std() > 0
    assert np.hypot(*long.T).mean() < 0.2  # a few cm per metre, not metres


def test_wheels_and_clamp() -> None:
    left, right = twist_to_wheels(0.4, 1.0, 0.3)
    assert (left, right) == pytest.approx((0.25, 0.55))
    assert wheels_to_twist(left, right, 0.3) == pytest.approx((0.4, 1.0))
    assert clamp_twist(3.0, -9.0, 1.0, 2.0) == (1.0, -2.0)
    assert clamp_twist(math.nan, math.inf, 1.0, 2.0) == (0.0, 0.0)
    with pytest.raises(ValueError, match="v_v"):
        OdometryNoise(v_v=-1.0)
