"""A robot started again resumes where it stopped: its stored pose (checked against the world)
and, for the mapper, the map the team holds, merged and never replaced by one with fewer known
cells. The merge rule on its own, then runners on real nodes on 127.0.0.1 that stop and start
again on the same data directory (ticked by the test, faster than real time)."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.aio.conftest import MakeNode
from wm_robots.agent import MapperAgent
from wm_robots.mapping import LogOddsParams, OccupancyMap
from wm_robots.resume import HEAR_TEAM, choose_start, stored_pose
from wm_robots.runner import MapperRunner, RobotRunner, RunnerConfig, SurveyorRunner
from wm_robots.world import load_world, spawn_pose
from wmds.aio import Node
from wmds.security.team_dir import add_member, init_team
from wmds.services import ontology as o
from wmds.services.grid import (
    TILES_PREFIX,
    GridSubscriber,
    OccupancyGrid,
    decode_tile_value,
)
from wmds.services.world import WorldModel

WORLD = load_world()
RES = 0.05
FAST = RunnerConfig(map_wait_s=5.0)


# -- the merge rule ------------------------------------------------------------------------


def lattice(v: float) -> int:
    """The global index of an origin on the maps' lattice (multiples of RES less half a cell)."""
    return math.floor(v / RES + 1e-6)


def known_cells(cells: np.ndarray, origin: tuple[float, float]) -> set[tuple[int, int]]:
    """Known cells as global lattice indices (gx, gy): comparable across origins."""
    ox, oy = lattice(origin[0]), lattice(origin[1])
    return {(int(gx) + ox, int(gy) + oy) for gy, gx in np.argwhere(cells >= 0)}


grids = st.tuples(
    st.integers(0, 2**32 - 1),  # the cells' seed
    st.integers(4, 40),  # width, height
    st.integers(4, 40),
    st.integers(-30, 30),  # origin, in cells
    st.integers(-30, 30),
    st.floats(0.0, 1.0),  # how many are known
)


def random_grid(seed: int, w: int, h: int, cx: int, cy: int, fill: float) -> tuple:
    rng = np.random.default_rng(seed)
    cells = np.where(rng.random((h, w)) < fill, rng.integers(12, 98, (h, w)), -1)
    return cells.astype(np.int8), (cx * RES - RES / 2, cy * RES - RES / 2)


@settings(max_examples=60)
@given(ours=grids, held=grids)
def test_a_merge_never_loses_known_cells_and_keeps_its_own(ours: tuple, held: tuple) -> None:
    (mine, my_origin), (theirs, their_origin) = random_grid(*ours), random_grid(*held)
    m = OccupancyMap(RES, 64, 64, *my_origin, tile_size=16)
    m.merge_known(mine, *my_origin, RES)
    before_known = known_cells(m.to_occupancy(), m.origin)
    m.take_changed_tiles()
    taken = m.merge_known(theirs, *their_origin, RES)
    after = m.to_occupancy()
    after_known = known_cells(after, m.origin)
    assert before_known | known_cells(theirs, their_origin) == after_known  # none lost
    assert taken == len(after_known) - len(before_known)
    # cells known before keep their values; the others take the held grid's values
    ox, oy = lattice(m.origin_x), lattice(m.origin_y)
    bx, by = lattice(my_origin[0]), lattice(my_origin[1])
    tx, ty = lattice(their_origin[0]), lattice(their_origin[1])
    for gx, gy in after_known:
        value = after[gy - oy, gx - ox]
        if (gx, gy) in before_known:
            assert value == mine[gy - by, gx - bx]
        else:
            assert value == theirs[gy - ty, gx - tx]
    assert bool(m.take_changed_tiles()) == bool(taken)


def test_exported_cells_come_back_unchanged() -> None:
    """Every value a log-odds map exports (its clamp keeps them in 12..97) survives a
    merge into an empty map; values beyond the clamp come back clamped, still known."""
    params = LogOddsParams()
    values = np.arange(-1, 101, dtype=np.int8).reshape(6, 17)
    m = OccupancyMap(RES, 17, 6, 0.0, 0.0, tile_size=16, params=params)
    assert m.merge_known(values, 0.0, 0.0, RES) == 101
    out = m.to_occupancy()
    inside = (values >= 12) & (values <= 97)
    assert np.array_equal(out[inside], values[inside])
    assert (out[values >= 0] >= 0).all() and out[0, 0] == -1
    assert out[values == 0].item() == 12 and out[values == 100].item() == 97


def test_a_merge_refuses_a_grid_it_cannot_place() -> None:
    m = OccupancyMap(RES, 32, 32, 0.0, 0.0, tile_size=16)
    cells = np.zeros((4, 4), dtype=np.int8)
    with pytest.raises(ValueError, match="not this map's"):
        m.merge_known(cells, 0.0, 0.0, 0.1)
    with pytest.raises(ValueError, match="cell lattice"):
        m.merge_known(cells, 0.02, 0.0, RES)
    with pytest.raises(ValueError, match=r"-1 \(unknown\) or 0\.\.100"):
        m.merge_known(np.full((2, 2), 101, dtype=np.int16), 0.0, 0.0, RES)
    assert not m.known.any()


def test_the_mapper_agent_takes_the_held_geometry() -> None:
    agent = MapperAgent((1.5, 9.5, 0.0), np.random.default_rng(1))
    cells = np.full((128, 192), -1, dtype=np.int8)
    cells[10:20, 30:60] = 20
    meta = {"resolution": RES, "width": 192, "height": 128, "origin_x": -3.225,
            "origin_y": 3.175, "tile_size": 64}  # fmt: skip
    assert agent.resume_map(cells, meta) == 300
    m = agent.map
    assert (m.width, m.height, m.origin_x, m.origin_y, m.tile_size) == (192, 128, -3.225, 3.175, 64)
    assert np.array_equal(m.to_occupancy(), cells)
    with pytest.raises(ValueError, match="do not match"):
        agent.resume_map(cells[:10], meta)


# -- the stored pose -----------------------------------------------------------------------


async def test_a_robot_resumes_its_own_stored_pose(make_node: MakeNode) -> None:
    node = await make_node("surveyor", role="robot")
    WorldModel(node).set_location(4.0, 9.6, -2.5)
    runner = SurveyorRunner(node, WORLD, seed=2)
    assert runner.start_at.resumed and runner.start_at.note.startswith("resumed at")
    assert tuple(runner.sim.pose) == pytest.approx((4.0, 9.6, -2.5))
    assert runner.initial_pose == pytest.approx((4.0, 9.6, -2.5))  # localises from there too
    told = SurveyorRunner(node, WORLD, start_pose=(2.0, 9.0, 0.0))
    assert tuple(told.sim.pose) == (2.0, 9.0, 0.0) and not told.start_at.resumed
    fresh = SurveyorRunner(node, WORLD, resume=False)
    assert tuple(fresh.sim.pose) == spawn_pose(WORLD, "surveyor")


@pytest.mark.parametrize(
    ("pose", "says"),
    [((1.5, 8.0, 0.0), "inside a wall"), ((25.0, 5.0, 0.0), "outside the world's bounds")],
)
async def test_a_stored_pose_the_world_does_not_allow_gives_the_spawn_pose(
    make_node: MakeNode, caplog: pytest.LogCaptureFixture, pose: tuple, says: str
) -> None:
    node = await make_node("mapper", role="robot")
    WorldModel(node).set_location(*pose)
    with caplog.at_level(logging.WARNING, "wm_robots.runner"):
        runner = MapperRunner(node, WORLD)
    assert tuple(runner.sim.pose) == spawn_pose(WORLD, "mapper")
    assert not runner.start_at.resumed and says in runner.start_at.note
    assert any(says in r.getMessage() and "spawn pose" in r.getMessage() for r in caplog.records)


async def test_a_member_robot_resumes_the_pose_its_store_wrote(
    make_node: MakeNode, tmp_path: Path
) -> None:
    """With a credential a store writes under an epoch origin (``<member>.<epoch>``): still
    the robot's own location."""
    init_team(tmp_path / "team")
    credential = add_member(tmp_path / "team", "surveyor", "robot", "surveyor-aa0002", issued_ms=1)
    node = await make_node("surveyor", role="robot", credential=credential)
    WorldModel(node).set_location(4.0, 9.6, 0.5)
    entry = node.topic(o.POSITIONS).get(o.location_key(node.node_id))
    assert entry is not None and entry.winner.dot.node != node.node_id  # the epoch's origin
    runner = SurveyorRunner(node, WORLD)
    assert runner.start_at.resumed and tuple(runner.sim.pose) == pytest.approx((4.0, 9.6, 0.5))


async def test_a_location_written_by_another_node_is_not_resumed(make_node: MakeNode) -> None:
    node = await make_node("op", role="operator")
    WorldModel(node).set_location(4.0, 9.6, 0.0, source="estimate", node="mapper-1")
    entry = node.topic(o.POSITIONS).get(o.location_key("mapper-1"))
    pose, why = stored_pose(entry, "mapper-1")
    assert pose is None and "another node" in why
    start = choose_start(WORLD, entry, "mapper-1", (1.5, 9.5, 0.0), 0.18)
    assert start.pose == (1.5, 9.5, 0.0) and "another node" in start.note
    assert stored_pose(None, "mapper-1") == (None, "")


# -- a mapper stopped and started again ----------------------------------------------------


async def drive(runner: RobotRunner, ticks: int) -> None:
    """`ticks` control periods as fast as the machine runs them (the loop's time advancing by
    a period each), letting the node's I/O run between them."""
    base = asyncio.get_running_loop().time()
    for n in range(ticks):
        runner.tick(base + n * runner.dt)
        await asyncio.sleep(0)


def held_tiles(node: Node) -> dict[tuple[int, int], int]:
    """Known cells of each map tile the node's store holds, by tile index."""
    sub = GridSubscriber(node)
    sub.load()
    if sub.grid is None:
        return {}
    meta, topic, counts = sub.grid.meta, node.topic(o.MAP), {}
    for key in topic.keys(TILES_PREFIX):
        entry = topic.get(key)
        if entry is not None and entry.value is not None:
            index, cells = decode_tile_value(meta, key, entry.value)
            counts[index] = int(np.count_nonzero(cells >= 0))
    return counts


def held_grid(node: Node) -> OccupancyGrid:
    sub = GridSubscriber(node)
    sub.load()
    assert sub.grid is not None
    return sub.grid


async def wait_for(condition: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.05)


async def test_a_restarted_mapper_resumes_its_pose_and_grows_its_map(
    make_node: MakeNode, tmp_path: Path
) -> None:
    op = await make_node("op", role="operator")  # the team: it holds the map too
    data = tmp_path / "mapper"
    node = await make_node("mapper", role="robot", data_dir=data)
    first = MapperRunner(node, WORLD, explore=True, config=FAST)
    await first.start()
    await drive(first, 80)
    await first.close()
    stopped_at, truth = first.agent.pose, first.sim.pose
    before = held_tiles(node)
    before_grid = held_grid(node)
    mapper_id = node.node_id
    await wait_for(lambda: held_tiles(op) == before, 10, "the team to hold the mapper's map")
    await node.stop()

    node = await make_node("mapper", role="robot", data_dir=data)
    assert node.node_id == mapper_id
    again = MapperRunner(node, WORLD, explore=True, config=FAST)
    assert again.start_at.resumed
    assert math.dist(again.sim.pose[:2], stopped_at[:2]) < 1e-6
    assert again.sim.pose.theta == pytest.approx(math.remainder(stopped_at.theta, math.tau))
    assert math.dist(again.sim.pose[:2], truth[:2]) < 0.1  # where the robot truly was
    await again.start()
    assert again.resumed_cells == sum(before.values())
    assert again.agent.map.meta() == {
        k: v for k, v in before_grid.meta.to_value().items() if k != "frame"
    }
    await drive(again, 1)  # its first publication: the held geometry, every tile rewritten
    first_publish = held_tiles(node)
    assert held_grid(node).meta == before_grid.meta
    assert all(first_publish.get(i, 0) >= n for i, n in before.items()), (before, first_publish)
    await drive(again, 30)
    await again.close()
    after = held_tiles(node)
    assert len(after) >= len(before)
    assert all(after.get(i, 0) >= n for i, n in before.items())
    assert sum(after.values()) >= sum(before.values())
    await wait_for(lambda: held_tiles(op) == after, 10, "the team to hold the grown map")


async def test_a_mapper_that_lost_its_store_starts_from_the_team_map(
    make_node: MakeNode, tmp_path: Path
) -> None:
    op = await make_node("op", role="operator")
    node = await make_node("mapper", role="robot", data_dir=tmp_path / "old")
    first = MapperRunner(node, WORLD, explore=True, config=FAST)
    await first.start()
    await drive(first, 40)
    await first.close()
    before = held_tiles(node)
    await wait_for(lambda: held_tiles(op) == before, 10, "the team to hold the map")
    await node.stop()

    node = await make_node("mapper", role="robot", data_dir=tmp_path / "new")  # empty store
    again = MapperRunner(node, WORLD, explore=True, config=FAST)
    assert not again.start_at.resumed
    began = time.monotonic()
    await again.start()  # waits for the team's map, by catch-up, and ends once caught up
    waited = time.monotonic() - began
    assert again.resumed_cells == sum(before.values())
    assert waited < FAST.map_wait_s
    await drive(again, 1)
    after = held_tiles(node)
    assert all(after.get(i, 0) >= n for i, n in before.items())
    await again.close()


async def test_a_mapper_alone_waits_briefly_for_a_map(make_node: MakeNode) -> None:
    """No peer, no map: the wait ends once the team had the time to be heard (2.5 beacon
    intervals, 0.5 s here), not at the configured maximum."""
    node = await make_node("mapper", role="robot")
    runner = MapperRunner(node, WORLD, config=FAST)
    began = time.monotonic()
    await runner.start()
    waited = time.monotonic() - began
    await runner.close()
    assert runner.resumed_cells == 0
    assert HEAR_TEAM * node.config.beacon_interval <= waited < 2.0
