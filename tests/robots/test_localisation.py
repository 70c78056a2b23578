"""Particle filter: distance field, motion model, resampling, estimate, convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wm_robots.kinematics import OdometryNoise, Pose, compose, odometry_step, relative_pose, step
from wm_robots.lidar import LidarSpec, simulate_scan
from wm_robots.localisation import (
    LikelihoodField,
    MotionNoise,
    ParticleFilter,
    distance_field,
    wrap_angle,
)
from wm_robots.mapping import OccupancyMap
from wm_robots.world import World, load_world

RES = 0.05
ORIGIN = (-0.5, -0.5)
QUIET = MotionNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def building() -> World:
    return load_world()


@pytest.fixture(scope="module")
def field(building: World) -> LikelihoodField:
    grid = building.rasterize(RES, origin=ORIGIN, shape=(420, 420))
    return LikelihoodField(grid, RES, ORIGIN, max_dist=0.5)


@settings(max_examples=60)
@given(arrays(np.bool_, st.tuples(st.integers(1, 12), st.integers(1, 12))), st.integers(1, 6))
def test_distance_field_is_exact_up_to_the_cap(occ: np.ndarray, cap: int) -> None:
    got = distance_field(occ, cap)
    rows, cols = occ.shape
    pts = np.argwhere(occ)
    yy, xx = np.mgrid[0:rows, 0:cols]
    if len(pts):
        d = np.hypot(yy[..., None] - pts[:, 0], xx[..., None] - pts[:, 1]).min(axis=-1)
    else:
        d = np.full(occ.shape, np.inf)
    np.testing.assert_allclose(got, np.minimum(d, cap), atol=1e-5)


def test_likelihood_field_lookups() -> None:
    occ = np.zeros((20, 20), dtype=bool)
    occ[:, 10] = True  # a wall: cells x in [1.0, 1.1)
    f = LikelihoodField(occ, 0.1, (0.0, 0.0), max_dist=0.5)
    assert f.distances([1.05], [1.0])[0] == pytest.approx(0.0)
    assert f.distances([0.75], [1.05])[0] == pytest.approx(0.3)
    assert f.distances([0.8], [1.05])[0] == pytest.approx(0.25)  # interpolated between centres
    assert f.distances([0.05], [1.05])[0] == pytest.approx(0.5)  # capped
    assert f.distances([-3.0], [1.0])[0] == 0.5  # outside
    cells = np.where(occ, 90, 10).astype(np.int8)
    cells[0, 0] = -1
    g = LikelihoodField.from_occupancy(cells, 0.1, (0.0, 0.0))
    np.testing.assert_array_equal(g.occupied, occ)


def test_seed_draws_from_the_given_gaussian() -> None:
    pf = ParticleFilter(4000, np.random.default_rng(1))
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    pf.seed((2.0, 3.0, 0.5), cov)
    assert pf.particles.mean(axis=0) == pytest.approx([2.0, 3.0, 0.5], abs=0.02)
    np.testing.assert_allclose(np.cov(pf.particles.T), cov, atol=0.006)
    est = pf.estimate()
    assert est.spread_xy == pytest.approx(math.sqrt(0.13), rel=0.05)
    assert not est.is_confident()
    pf.seed((0.0, 0.0, math.pi), (0.01, 0.01, 0.01))  # standard deviations
    assert pf.estimate().is_confident() and abs(wrap_angle(pf.estimate().theta - math.pi)) < 0.01
    with pytest.raises(ValueError):
        pf.seed((0, 0, 0), np.eye(2))


@settings(max_examples=50)
@given(
    st.floats(-5, 5), st.floats(-5, 5), st.floats(-3, 3),
    st.floats(-0.5, 0.5), st.floats(-0.2, 0.2), st.floats(-1, 1),
)  # fmt: skip
def test_noiseless_motion_model_applies_the_odometry_delta(
    x: float, y: float, th: float, dx: float, dy: float, dth: float
) -> None:
    pf = ParticleFilter(5, np.random.default_rng(0), motion=QUIET)
    pf.seed((x, y, th), (0.5, 0.5, 1.0))
    start = pf.particles.copy()
    # odometry frame differs from the particles' frame: only the relative motion counts
    odom_prev = Pose(10.0, -4.0, 2.0)
    odom_now = compose(odom_prev, (dx, dy, dth))
    pf.predict(odom_prev, odom_now)
    delta = relative_pose(odom_prev, odom_now)
    for before, after in zip(start, pf.particles, strict=True):
        expected = compose(tuple(before), delta)
        # the model moves along a straight chord: exact for any delta (rot1, trans, rot2),
        # except that a motion under 1e-6 m keeps the heading's direction
        assert after[0] == pytest.approx(expected.x, abs=2e-6)
        assert after[1] == pytest.approx(expected.y, abs=2e-6)
        assert abs(wrap_angle(after[2] - expected.theta)) < 1e-9


def test_motion_noise_spreads_particles_and_backwards_driving_is_not_a_half_turn() -> None:
    pf = ParticleFilter(2000, np.random.default_rng(2))
    pf.seed((0.0, 0.0, 0.0), np.zeros((3, 3)))
    pf.predict((0.0, 0.0, 0.0), (-0.5, 0.0, 0.0))  # half a metre backwards
    est = pf.estimate()
    assert est.x == pytest.approx(-0.5, abs=0.01)
    assert 0.01 < est.spread_xy < 0.2 and est.spread_theta < 0.1


def test_low_variance_resampling() -> None:
    pf = ParticleFilter(8, np.random.default_rng(3), roughen=(0.0, 0.0))
    pf.particles = np.arange(24, dtype=float).reshape(8, 3)
    pf.weights = np.full(8, 1 / 8)
    pf.resample()
    np.testing.assert_array_equal(pf.particles[:, 0], np.arange(0, 24, 3))  # each kept once
    pf.particles = np.arange(24, dtype=float).reshape(8, 3)
    pf.weights = np.array([0, 0, 0.5, 0, 0.25, 0, 0.25, 0])
    pf.resample()
    counts = {v: int(np.sum(pf.particles[:, 0] == v)) for v in (6.0, 12.0, 18.0)}
    assert counts == {6.0: 4, 12.0: 2, 18.0: 2}  # systematic: exactly N * w
    assert pf.weights == pytest.approx(np.full(8, 1 / 8))
    # roughening jitters the copies apart, so they do not stay identical
    rough = ParticleFilter(1000, np.random.default_rng(4), roughen=(0.01, 0.005))
    rough.particles = np.zeros((1000, 3))
    rough.resample()
    assert rough.particles.std(axis=0) == pytest.approx([0.01, 0.01, 0.005], rel=0.1)


def test_circular_mean_heading() -> None:
    pf = ParticleFilter(4, np.random.default_rng(0))
    pf.particles = np.array([[0, 0, math.pi - 0.1], [0, 0, -math.pi + 0.1]] * 2, dtype=float)
    est = pf.estimate()
    assert abs(wrap_angle(est.theta - math.pi)) < 1e-9  # not 0, as a plain mean would say
    assert est.spread_theta == pytest.approx(0.1, abs=0.002)


def test_update_without_a_map_is_refused() -> None:
    pf = ParticleFilter(10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="no map"):
        pf.update([1.0], [0.0], 8.0)


def run_filter(
    world: World, field: LikelihoodField, seed: int, steps: int = 40, use_scans: bool = True
) -> list[tuple[float, float, float]]:
    """Drive along the corridor from the mapper's spawn; return (pos error, heading error,
    spread) after seeding, then after each step."""
    spec = LidarSpec(n_beams=360, max_range=8.0, range_sigma=0.01)
    truth = odom = Pose(*world.spawn["mapper"])
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(300, np.random.default_rng(seed + 100), field)
    # the operator's initial guess is 30 cm and 0.15 rad off, with a matching covariance
    pf.seed((truth.x + 0.25, truth.y - 0.15, truth.theta + 0.15), (0.3, 0.3, 0.15))
    seeded = pf.estimate()
    out = [(math.hypot(seeded.x - truth.x, seeded.y - truth.y), 0.15, seeded.spread_xy)]
    for k in range(steps):
        v, w = 0.5, 0.4 * math.sin(k / 5)
        new_truth = step(truth, v, w, 0.2)
        new_odom = odometry_step(odom, v, w, 0.2, rng, OdometryNoise())
        pf.predict(odom, new_odom)
        truth, odom = new_truth, new_odom
        if use_scans:
            scan = simulate_scan(world, truth, spec, rng)
            pf.update(scan.ranges, scan.angles, scan.max_range)
        est = pf.estimate()
        out.append(
            (
                math.hypot(est.x - truth.x, est.y - truth.y),
                abs(wrap_angle(est.theta - truth.theta)),
                est.spread_xy,
            )
        )
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_converges_from_a_known_start_in_the_building(
    building: World, field: LikelihoodField, seed: int
) -> None:
    errors = np.array(run_filter(building, field, seed))
    assert errors[0, 2] > 0.3 and errors[0, 0] > 0.2  # it starts uncertain and off
    late = errors[16:]
    assert late[:, 0].max() < 0.05 and late[:, 1].max() < 0.03
    assert np.sqrt(np.mean(late[:, 0] ** 2)) < 0.02
    assert late[:, 2].max() < 0.06  # and becomes confident
    # the spread is honest: the error is within a few spreads
    assert np.all(late[:, 0] < 4 * late[:, 2] + 0.02)


def test_without_scans_it_does_not_converge(building: World, field: LikelihoodField) -> None:
    errors = np.array(run_filter(building, field, 1, steps=20, use_scans=False))
    assert errors[:, 2].min() > 0.3  # never confident
    assert errors[5:, 0].mean() > 0.05  # and stays off


def test_same_seeds_same_particles(building: World, field: LikelihoodField) -> None:
    assert run_filter(building, field, 5, steps=5) == run_filter(building, field, 5, steps=5)


def test_localises_in_a_map_built_from_scans(building: World) -> None:
    """The surveyor's case: the map comes from the mapper (grid-service cells), not truth."""
    spec = LidarSpec(n_beams=360, max_range=8.0)
    rng = np.random.default_rng(11)
    m = OccupancyMap.centred(5.0, 9.5, size=12.8)
    pose = Pose(*building.spawn["mapper"])
    for _ in range(40):  # the mapper drives the corridor with a perfect pose
        scan = simulate_scan(building, pose, spec, rng)
        m.integrate_scan(pose, scan.ranges, scan.angles, scan.max_range)
        pose = step(pose, 0.5, 0.0, 0.2)
    field = LikelihoodField.from_occupancy(m.to_occupancy(), m.resolution, m.origin)
    truth = Pose(3.0, 9.3, 0.1)
    pf = ParticleFilter(300, np.random.default_rng(12), field)
    pf.seed((truth.x - 0.3, truth.y + 0.2, truth.theta - 0.1), (0.3, 0.3, 0.15))
    for _ in range(15):  # standing still, a scan each step (motion model floors only)
        pf.predict(truth, truth)
        scan = simulate_scan(building, truth, spec, rng)
        pf.update(scan.ranges, scan.angles, scan.max_range)
    est = pf.estimate()
    assert math.hypot(est.x - truth.x, est.y - truth.y) < 0.05
    assert abs(wrap_angle(est.theta - truth.theta)) < 0.03
