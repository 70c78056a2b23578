"""The ground-truth simulator: collisions are prevented, odometry drifts, sensors see the world."""

from __future__ import annotations

import math

import numpy as np

from wm_robots.kinematics import NO_NOISE
from wm_robots.sim import RobotSim, SimConfig
from wm_robots.world import World, load_world, spawn_pose


def _box_world() -> World:
    walls = np.array([[0, 0, 4, 0], [4, 0, 4, 4], [4, 4, 0, 4], [0, 4, 0, 0]], dtype=float)
    return World(bounds=(0.0, 0.0, 4.0, 4.0), walls=walls)


def test_driving_into_a_wall_stops_at_contact() -> None:
    world = _box_world()
    sim = RobotSim(world, (2.0, 2.0, 0.0), np.random.default_rng(0))
    collided = False
    for _ in range(100):  # 0.5 m/s for 10 s: would go 5 m, the wall is 2 m away
        collided |= sim.step(0.5, 0.0, 0.1).collided
    assert collided
    assert world.is_free(sim.pose.x, sim.pose.y, sim.config.radius)
    assert 4.0 - sim.config.radius - 0.05 < sim.pose.x < 4.0 - sim.config.radius
    # Turning on the spot at the wall is still allowed, and backing away works.
    sim.step(0.0, 1.0, 0.5)
    assert abs(sim.pose.theta - 0.5) < 1e-9
    x = sim.pose.x
    sim.step(-0.3, 0.0, 0.5)
    assert sim.pose.x < x


def test_odometry_drifts_but_is_exact_without_noise() -> None:
    world = load_world()
    start = spawn_pose(world, "mapper")
    noisy = RobotSim(world, start, np.random.default_rng(1))
    exact = RobotSim(world, start, np.random.default_rng(1), SimConfig(odometry_noise=NO_NOISE))
    for _ in range(30):
        noisy.step(0.3, 0.1, 0.1)
        exact.step(0.3, 0.1, 0.1)
    assert math.dist(exact.odometry[:2], exact.pose[:2]) < 1e-9
    assert 0.0 < math.dist(noisy.odometry[:2], noisy.pose[:2]) < 0.2


def test_scan_and_snapshot_come_from_the_true_pose() -> None:
    world = _box_world()
    sim = RobotSim(world, (1.0, 2.0, 0.0), np.random.default_rng(2))
    scan = sim.scan()
    ahead = int(np.argmin(np.abs(scan.angles)))
    assert abs(scan.ranges[ahead] - 3.0) < 0.05
    view = sim.snapshot()
    assert view.image.size == (sim.config.camera.width, sim.config.camera.height)
