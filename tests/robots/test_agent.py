"""The per-tick agents, driven by the simulator in one process (no network, no clock)."""

from __future__ import annotations

import math

import numpy as np

from wm_robots.agent import (
    MapperAgent,
    MapperMode,
    SurveyorAgent,
    SurveyorState,
)
from wm_robots.exploration import explored_fraction
from wm_robots.sim import RobotSim
from wm_robots.world import World, load_world, spawn_pose

DT = 0.1
RES = 0.05


def _truth_map(world: World) -> tuple[np.ndarray, dict[str, float | int]]:
    """A known map: the ground truth rasterised (occupied 100, free 0), half-cell offset."""
    origin = (world.bounds[0] - 0.5 * RES, world.bounds[1] - 0.5 * RES)
    cells = round((world.bounds[2] - world.bounds[0]) / RES) + 2
    occ = world.rasterize(RES, origin, (cells, cells))
    grid = np.where(occ, 100, 0).astype(np.int8)
    meta = {"resolution": RES, "origin_x": origin[0], "origin_y": origin[1],
            "width": cells, "height": cells, "tile_size": 64}  # fmt: skip
    return grid, meta


def test_mapper_explores_a_growing_fraction_with_small_pose_error() -> None:
    world = load_world()
    start = spawn_pose(world, "mapper")
    sim = RobotSim(world, start, np.random.default_rng(10))
    agent = MapperAgent(start, np.random.default_rng(11), mode=MapperMode.EXPLORE)
    fractions, errors, tiles = [], [], set()
    for k in range(400):  # 40 simulated seconds
        out = agent.tick(k * DT, sim.odometry, sim.scan())
        tiles |= out.changed_tiles
        errors.append(math.dist(out.pose[:2], sim.pose[:2]))
        sim.step(out.v, out.w, DT)
        if k % 100 == 99:
            known = agent.map.known
            fractions.append(float(known.sum()))
    assert fractions == sorted(fractions) and fractions[-1] > 1.3 * fractions[0]
    assert explored_fraction(agent.map.to_occupancy()) > 0.1
    assert max(errors) < 0.15 and float(np.sqrt(np.mean(np.square(errors)))) < 0.08
    assert tiles and sim.collisions == 0
    assert math.dist(sim.pose[:2], start[:2]) > 1.0  # it actually went somewhere


def test_teleop_timeout_stops_the_mapper() -> None:
    world = load_world()
    start = spawn_pose(world, "mapper")
    sim = RobotSim(world, start, np.random.default_rng(3))
    agent = MapperAgent(start, np.random.default_rng(4), mode=MapperMode.TELEOP)
    sent_at = 0.0
    out = agent.tick(0.0, sim.odometry, sim.scan(), (0.3, 0.0), 0.0)
    assert out.v > 0
    for k in range(1, 12):
        now = k * DT
        out = agent.tick(now, sim.odometry, sim.scan(), (0.3, 0.0), now - sent_at)
        sim.step(out.v, out.w, DT)
        if now - sent_at > agent.config.teleop_timeout_s + 1e-9:
            assert (out.v, out.w) == (0.0, 0.0)
            assert "stopped" in out.status
    out = agent.tick(2.0, sim.odometry, sim.scan(), None)
    assert (out.v, out.w) == (0.0, 0.0)
    agent.set_mode("stopped")
    assert agent.tick(2.1, sim.odometry, sim.scan(), (0.3, 0.0), 0.0).v == 0.0


def test_surveyor_refuses_unreachable_goal_and_bad_pose() -> None:
    world = load_world()
    grid, meta = _truth_map(world)
    start = spawn_pose(world, "surveyor")
    agent = SurveyorAgent(grid, meta, start, np.random.default_rng(5))
    # Inside a solid box (clutter), outside the map, and a sealed-off pocket.
    assert not agent.goto_poi(0.0, 1.5, 1.4).accepted
    outside = agent.goto_poi(0.0, 50.0, 50.0)
    assert not outside.accepted and "outside" in outside.reason
    sealed = grid.copy()
    col = round((16.0 - meta["origin_x"]) / RES)
    sealed[:, col] = 100  # a wall across the whole building at x = 16
    agent.set_map(sealed, meta)
    refused = agent.goto_poi(0.0, 18.5, 9.5)
    assert not refused.accepted and "unreachable" in refused.reason
    assert agent.state is SurveyorState.IDLE
    assert not agent.set_pose_estimate((-5.0, 3.0, 0.0)).accepted


def test_surveyor_reaches_a_reachable_goal_and_requests_a_snapshot() -> None:
    world = load_world()
    grid, meta = _truth_map(world)
    start = spawn_pose(world, "surveyor")
    sim = RobotSim(world, start, np.random.default_rng(6))
    agent = SurveyorAgent(grid, meta, start, np.random.default_rng(7))
    goal = (6.0, 9.5)
    assert agent.goto_poi(0.0, *goal, poi="door").accepted
    snapshots, arrived = [], False
    for k in range(600):
        out = agent.tick(k * DT, sim.odometry, sim.scan())
        if out.snapshot is not None:
            snapshots.append(out.snapshot)
        if "arrived" in out.events:
            arrived = True
        sim.step(out.v, out.w, DT)
        if arrived and snapshots:
            break
    assert arrived and agent.state is SurveyorState.ARRIVED
    assert math.dist(sim.pose[:2], goal) < 0.3
    assert snapshots and snapshots[0].poi == "door"
    # An explicit snapshot command: emitted once, on the next tick.
    agent.snapshot(100.0, poi="door")
    first = agent.tick(100.0, sim.odometry, sim.scan())
    second = agent.tick(100.1, sim.odometry, sim.scan())
    assert first.snapshot is not None and second.snapshot is None
    assert math.dist(first.snapshot.pose[:2], sim.pose[:2]) < 0.15


def test_surveyor_teleop_overrides_then_times_out() -> None:
    world = load_world()
    grid, meta = _truth_map(world)
    start = spawn_pose(world, "surveyor")
    sim = RobotSim(world, start, np.random.default_rng(8))
    agent = SurveyorAgent(grid, meta, start, np.random.default_rng(9))
    agent.teleop(0.0, 0.2, 0.0)
    out = agent.tick(0.0, sim.odometry, sim.scan())
    assert out.state is SurveyorState.TELEOP and out.v > 0
    out = agent.tick(1.0, sim.odometry, sim.scan())
    assert (out.v, out.w) == (0.0, 0.0) and out.state is SurveyorState.IDLE


def test_mapper_retries_failed_frontiers_before_declaring_done() -> None:
    """Frontiers that failed earlier (all of them here) are excluded, but before exploration
    is declared done they get another chance: the failed list is cleared and a target chosen."""
    world = load_world()
    start = spawn_pose(world, "mapper")
    sim = RobotSim(world, start, np.random.default_rng(3))
    agent = MapperAgent(start, np.random.default_rng(4), mode=MapperMode.EXPLORE)
    for k in range(3):
        agent.tick(k * DT, sim.odometry, sim.scan())
    agent._choose_target(1.0)
    assert agent._target is not None
    # Pretend every frontier failed: exclude a dense lattice of points over the map.
    xs = np.arange(-5.0, 25.0, 0.4)
    agent._failed = [(float(x), float(y)) for x in xs for y in xs]
    agent._force_replan = True
    agent._choose_target(2.0)
    assert agent._target is not None and not agent.exploration_done
    assert len(agent._failed) == 0
    # A second time within `retry_failed_s`: no retry, it looks for frontiers and then is done.
    agent._failed = [(float(x), float(y)) for x in xs for y in xs]
    agent._force_replan = True
    agent._choose_target(3.0)
    assert agent._target is None and agent._failed
    agent._choose_target(3.0 + agent.config.done_after_s)
    assert agent.exploration_done


def test_mapper_gives_up_a_target_it_is_wedged_against_and_backs_off() -> None:
    """Blocked by the safety layer for `blocked_fail_s` (a wall 0.07 m ahead of the body, the
    path going through it): the target joins the failed list and the mapper reverses a bit."""
    from wm_robots.control import PathFollower
    from wm_robots.world import world_from_dict

    world = world_from_dict(
        {"bounds": [0, 0, 4, 4], "walls": [[0, 0, 4, 0], [4, 0, 4, 4], [4, 4, 0, 4], [0, 4, 0, 0],
                                           [2.25, 0, 2.25, 4]]}
    )  # fmt: skip
    start = (2.0, 2.0, 0.0)
    sim = RobotSim(world, start, np.random.default_rng(1))
    agent = MapperAgent(start, np.random.default_rng(2), mode=MapperMode.EXPLORE)
    agent.tick(0.0, sim.odometry, sim.scan())
    target = (3.2, 2.0)
    agent._target = target
    agent._follower = PathFollower(((2.0, 2.0), target), agent.config.follower)
    agent._plan_t = agent._progress_t = 0.1
    # The replans while blocked would pick the same target in a real map; keep it here.
    agent._choose_target = lambda now: None  # type: ignore[method-assign]
    statuses = []
    for k in range(1, 40):
        now = 0.1 * k
        agent._explore(now, sim.scan())
        statuses.append(agent.status)
        if target in agent._failed:
            break
    assert target in agent._failed, statuses
    assert any("blocked" in s for s in statuses)
    v, _ = agent._explore(now + 0.1, sim.scan())
    assert v < 0.0  # backing off
