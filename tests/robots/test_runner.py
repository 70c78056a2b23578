"""The robot runners on real nodes on 127.0.0.1, in one process: what they publish (team info,
status, self-location, map), teleoperation and its timeout, goto_poi to a POI with an ack and a
snapshot, refusals of bad commands, a command that arrives by catch-up after a partition, and
the fixed-rate loop."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.aio.conftest import MakeNode, Net, node_config
from wm_robots.runner import MapperRunner, RobotRunner, RunnerConfig, SurveyorRunner
from wm_robots.world import load_world
from wmds.aio import Node
from wmds.services.grid import GridSubscriber
from wmds.services.snapshots import SnapshotStore
from wmds.services.world import WorldModel

WORLD = load_world()
NEAR_SURVEYOR = (3.5, 9.8)  # corridor, free, 2 m east of the surveyor's spawn (1.5, 10.2)


async def wait_for(condition: Callable[[], object], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.05)


@dataclass
class Team:
    mapper: MapperRunner
    surveyor: SurveyorRunner
    op: WorldModel
    op_node: Node


@contextlib.asynccontextmanager
async def running(*runners: RobotRunner) -> AsyncIterator[asyncio.Event]:
    stop = asyncio.Event()
    for runner in runners:
        await runner.start()
    tasks = [asyncio.create_task(runner.run(stop)) for runner in runners]
    try:
        yield stop
    finally:
        stop.set()
        await asyncio.gather(*tasks)
        for runner in runners:
            await runner.close()


@pytest.fixture
async def team(make_node: MakeNode) -> AsyncIterator[Team]:
    config = RunnerConfig(poi_wait_s=0.5)
    mapper_node = await make_node("mapper", role="robot")
    surveyor_node = await make_node("surveyor", role="robot")
    op_node = await make_node("op", role="operator")
    mapper = MapperRunner(mapper_node, WORLD, seed=3, config=config)
    surveyor = SurveyorRunner(surveyor_node, WORLD, seed=4, config=config)
    async with running(mapper, surveyor):
        yield Team(mapper, surveyor, WorldModel(op_node), op_node)


async def test_mapper_publishes_info_status_location_and_map(team: Team) -> None:
    op, mapper_id = team.op, team.mapper.node.node_id
    async with GridSubscriber(team.op_node) as sub:
        await wait_for(lambda: sub.grid is not None and (sub.grid.data >= 0).sum() > 1000, 5,
                       "the map")  # fmt: skip
        await wait_for(lambda: op.location(mapper_id) is not None, 3, "the mapper's location")
        await wait_for(lambda: op.status_of(mapper_id) is not None, 3, "the mapper's status")
    info = op.info(mapper_id)
    assert info is not None
    assert (info.role, info.robot_kind, info.jaus_id) == ("robot", "mapper", "1.2.1")
    surveyor_info = op.info(team.surveyor.node.node_id)
    assert surveyor_info is not None and surveyor_info.jaus_id == "1.3.1"
    location = op.location(mapper_id)
    assert location is not None and location.source == "self-located"
    assert math.dist((location.x, location.y), (1.5, 9.5)) < 0.2
    status = op.status_of(mapper_id)
    assert status is not None and status.mode == "teleop"  # no --explore: waits for an operator
    # the map is in the mapper's (global) frame: the corridor ahead of its spawn is known free
    assert sub.grid is not None
    free_ahead = sub.grid.cell_at(2.5, 9.5)
    assert free_ahead is not None and 0 <= free_ahead < 50  # free: under 50 %
    assert team.mapper.stats.map_publishes >= 1


async def test_teleop_drives_the_mapper_and_it_stops_when_commands_stop(team: Team) -> None:
    mapper = team.mapper
    start = mapper.sim.pose
    for _ in range(15):  # 1.5 s of commands at 10 Hz, forward along the corridor
        team.op.teleop(mapper.node.node_id, 0.3, 0.0)
        await asyncio.sleep(0.1)
    moved = math.dist((mapper.sim.pose.x, mapper.sim.pose.y), (start.x, start.y))
    assert moved > 0.2
    await asyncio.sleep(1.0)  # no more commands: past the 0.5 s timeout it stands still
    here = mapper.sim.pose
    await asyncio.sleep(0.5)
    assert math.dist((mapper.sim.pose.x, mapper.sim.pose.y), (here.x, here.y)) < 0.01
    assert mapper.v == 0.0


async def test_surveyor_goes_to_a_poi_acks_arrival_and_sends_a_snapshot(team: Team) -> None:
    op, surveyor_id = team.op, team.surveyor.node.node_id
    await wait_for(lambda: team.surveyor.agent is not None, 5, "the surveyor to localise")
    shots = SnapshotStore(op)
    await wait_for(lambda: op.info(surveyor_id) is not None, 3, "the surveyor's info")
    poi_id, _ = op.add_poi(*NEAR_SURVEYOR, "corridor east")
    command = op.send_command(surveyor_id, "goto_poi", poi=poi_id)
    await wait_for(
        lambda: (
            (ack := op.ack_of(surveyor_id)) is not None
            and ack.command_id == command.id
            and ack.state in ("done", "refused", "failed")
        ),
        15,
        "the goto_poi to finish",
    )
    ack = op.ack_of(surveyor_id)
    assert ack is not None and (ack.state, ack.reason, ack.progress) == ("done", "arrived", 1.0)
    truth = team.surveyor.sim.pose
    assert math.dist((truth.x, truth.y), NEAR_SURVEYOR) < 0.35
    await wait_for(lambda: shots.ids(), 5, "the arrival snapshot")
    shot = shots.list()[0]
    assert shot.value.robot == surveyor_id and shot.value.poi == poi_id
    assert shot.image().size == (shot.value.width, shot.value.height)
    # and a snapshot on command, acked with its id
    command = op.send_command(surveyor_id, "snapshot", poi=poi_id)
    await wait_for(
        lambda: (
            (a := op.ack_of(surveyor_id)) is not None
            and a.command_id == command.id
            and a.state == "done"
        ),
        5,
        "the snapshot command",
    )
    ack = op.ack_of(surveyor_id)
    assert ack is not None and ack.reason.startswith("snapshot snap-")
    await wait_for(lambda: len(shots.ids()) >= 2, 5, "the commanded snapshot")


async def test_bad_commands_are_refused_with_a_reason(team: Team) -> None:
    op, surveyor_id, mapper_id = team.op, team.surveyor.node.node_id, team.mapper.node.node_id
    await wait_for(lambda: team.surveyor.agent is not None, 5, "the surveyor to localise")

    async def answer(robot: str, kind: str, **fields: object) -> tuple[str, str]:
        command = op.send_command(robot, kind, **fields)  # type: ignore[arg-type]
        await wait_for(
            lambda: (
                (a := op.ack_of(robot)) is not None
                and a.command_id == command.id
                and a.state not in ("accepted", "in_progress")
            ),
            4,
            f"an answer to {kind}",
        )
        ack = op.ack_of(robot)
        assert ack is not None
        return ack.state, ack.reason

    state, reason = await answer(surveyor_id, "goto_poi", poi="poi-nowhere")
    assert (state, reason) == ("refused", "unknown POI 'poi-nowhere'")
    wall_poi, _ = op.add_poi(10.0, 30.0, "outside the building")  # not in the map
    state, reason = await answer(surveyor_id, "goto_poi", poi=wall_poi)
    assert state == "refused" and "goal_outside_map" in reason
    state, reason = await answer(surveyor_id, "initial_pose", x=50.0, y=50.0, heading=0.0)
    assert state == "refused" and "outside the map" in reason
    state, reason = await answer(surveyor_id, "explore")
    assert state == "refused" and "does not explore" in reason
    state, reason = await answer(mapper_id, "goto_poi", poi=wall_poi)
    assert state == "refused" and "surveyor" in reason
    # the surveyor still works after all that
    state, _ = await answer(surveyor_id, "stop")
    assert state == "done"
    assert team.surveyor.stats.refused >= 4


async def test_the_loop_keeps_its_rate_alone_on_the_network(make_node: MakeNode) -> None:
    node = await make_node("lonely", role="robot")  # nobody else: it just hears no one
    runner = MapperRunner(node, WORLD, explore=True)
    loop = asyncio.get_running_loop()
    await runner.start()
    begin = loop.time()
    await runner.run(duration=2.0)
    elapsed = loop.time() - begin
    await runner.close()
    assert 1.9 <= elapsed <= 2.3
    assert 18 <= runner.stats.ticks + runner.stats.skipped <= 21
    assert runner.stats.overruns <= 3
    status = WorldModel(node).status_of(node.node_id)
    assert status is not None and status.mode == "exploring"


async def test_a_command_written_while_apart_arrives_by_catch_up(
    team: Team, tmp_path: Path, net: Net
) -> None:
    """An operator cut off from the robots (another group) designates a POI and commands the
    surveyor; when it is back on the team's network, catch-up brings both and the robot, which
    kept running meanwhile, carries the command out."""
    surveyor, surveyor_id = team.surveyor, team.surveyor.node.node_id
    await wait_for(lambda: surveyor.agent is not None, 5, "the surveyor to localise")
    ticks = surveyor.stats.ticks
    apart = Net(f"239.254.{net.group.split('.')[2]}.7", net.port + 1 if net.port < 65535 else 40001)
    data = tmp_path / "op2"
    async with Node(node_config(apart, data, "op2", role="operator")) as node:
        world = WorldModel(node)
        poi_id, _ = world.add_poi(*NEAR_SURVEYOR, "written while apart")
        command = world.send_command(surveyor_id, "goto_poi", poi=poi_id)
        await asyncio.sleep(0.5)
    assert team.op.command(surveyor_id) is None  # nobody on the team heard it
    assert surveyor.stats.ticks > ticks  # the robot kept running
    async with Node(node_config(net, data, "op2", role="operator")):  # back on the network
        await wait_for(
            lambda: (
                (a := team.op.ack_of(surveyor_id)) is not None
                and a.command_id == command.id
                and a.state == "done"
            ),
            15,
            "the command written while apart to be carried out",
        )
