"""Whom a robot obeys (issue 13, point 5): the pure decision (`wm_robots.authority`), its
agreement with the team's rules, and a surveyor on a real node with a credential that refuses
a goto from an operator not bound to it (acked with the reason, it does not move) and obeys its
own operator's."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np
import pytest

from tests.aio.conftest import MakeNode
from wm_robots.authority import may_command, may_teleoperate
from wm_robots.runner import MapperRunner, RunnerConfig, SurveyorRunner
from wm_robots.world import load_world
from wmds.aio import Node
from wmds.security.authority import Credential
from wmds.security.team_dir import add_member, init_team
from wmds.security.team_policy import Member
from wmds.services import ontology as o
from wmds.services.grid import GridMeta, GridPublisher, OccupancyGrid
from wmds.services.rules import team_rules
from wmds.services.world import WorldModel

ROBOT = "surveyor-aa0002"
BOUND = Member("operator-1-aa0003", "operator-1", "operator", ROBOT)
OTHER = Member("operator-2-aa0004", "operator-2", "operator", "mapper-aa0001")
LOOSE = Member("operator-3-aa0005", "operator-3", "operator", "")
COMMANDER = Member("commander-aa0006", "commander", "commander")
ANALYST = Member("analyst-aa0007", "analyst", "analyst")
ITSELF = Member(ROBOT, "surveyor", "robot")
MAPPER = Member("mapper-aa0001", "mapper", "robot")
EVERYONE = (BOUND, OTHER, LOOSE, COMMANDER, ANALYST, ITSELF, MAPPER)


# -- the decision ----------------------------------------------------------------------------


def test_a_command_is_obeyed_from_the_bound_operator_or_the_commander_only() -> None:
    assert may_command(BOUND, ROBOT) is None
    assert may_command(COMMANDER, ROBOT) is None
    assert may_command(OTHER, ROBOT) == (
        "operator-2 (operator) does not command this robot: it is bound to mapper-aa0001"
    )
    assert may_command(LOOSE, ROBOT) == (
        "operator-3 (operator) does not command this robot: it is bound to no robot"
    )
    assert may_command(ANALYST, ROBOT) == (
        "analyst (analyst) does not command this robot: only its operator or the commander does"
    )
    assert may_command(ITSELF, ROBOT) is not None  # not even the robot itself
    assert may_command(MAPPER, ROBOT) == (
        "mapper (robot) does not command this robot: only its operator or the commander does"
    )


def test_teleoperation_is_followed_from_the_bound_operator_only() -> None:
    assert may_teleoperate(BOUND, ROBOT) is None
    assert may_teleoperate(COMMANDER, ROBOT) == (
        "commander (commander) does not teleoperate this robot: only its operator does"
    )
    assert may_teleoperate(OTHER, ROBOT) == (
        "operator-2 (operator) does not teleoperate this robot: it is bound to mapper-aa0001"
    )
    for writer in (LOOSE, ANALYST, ITSELF, MAPPER):
        assert may_teleoperate(writer, ROBOT) is not None


def test_the_development_mode_obeys_everyone_and_a_member_robot_no_unknown_writer() -> None:
    # no credential on the robot's node: no member id, nobody's writer verified
    assert may_command(None, None) is None
    assert may_teleoperate(None, None) is None
    assert may_command(OTHER, None) is None
    # a robot with a credential refuses a writer it cannot name
    assert may_command(None, ROBOT) == "the command's writer is not a verified member of the team"
    assert may_teleoperate(None, ROBOT) is not None


def test_the_robot_s_check_agrees_with_the_team_s_rules() -> None:
    command = {"id": "cmd-1", "kind": "stop", "issued_by": "x"}
    velocity = {"linear": 0.1, "angular": 0.0, "issued_by": "x", "seq": 0}
    for writer in EVERYONE:
        ruled = team_rules(writer, o.COMMANDS, o.command_key(ROBOT), command)
        assert (may_command(writer, ROBOT) is None) == (ruled is None), writer
        ruled = team_rules(writer, o.TELEOP, o.velocity_key(ROBOT), velocity)
        assert (may_teleoperate(writer, ROBOT) is None) == (ruled is None), writer


# -- live: a surveyor with a credential --------------------------------------------------------

WORLD = load_world()
POI = (3.5, 9.8)  # corridor, free, 2 m east of the surveyor's spawn (1.5, 10.2)
RES = 0.05


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Credential]:
    directory = tmp_path_factory.mktemp("team")
    init_team(directory)
    made = {}
    for name, role, member, robot in (
        ("commander", "commander", COMMANDER.id, ""),
        ("mapper", "robot", MAPPER.id, ""),
        ("surveyor", "robot", ROBOT, ""),
        ("operator-1", "operator", BOUND.id, ROBOT),
        ("operator-2", "operator", OTHER.id, MAPPER.id),
    ):
        made[name] = add_member(directory, name, role, member, robot=robot, issued_ms=1)
    return made


def publish_truth_map(node: Node) -> None:
    """The building's ground truth as the map (as if a mapper had finished), so the surveyor
    localises at once and would drive if it obeyed."""
    origin = (WORLD.bounds[0] - 0.5 * RES, WORLD.bounds[1] - 0.5 * RES)
    cells = round((WORLD.bounds[2] - WORLD.bounds[0]) / RES) + 2
    occupied = WORLD.rasterize(RES, origin, (cells, cells))
    meta = GridMeta(RES, cells, cells, origin[0], origin[1], tile_size=64)
    publisher = GridPublisher(node)
    publisher.publish(OccupancyGrid(meta, np.where(occupied, 100, 0).astype(np.int8)))
    publisher.flush()
    publisher.close()


async def until(condition: Callable[[], object], what: str, timeout: float = 5.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not condition():
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.02)


@pytest.fixture
async def surveyor(
    make_node: MakeNode, team: dict[str, Credential]
) -> AsyncIterator[SurveyorRunner]:
    # rules=None: signatures are checked but not the team's rules, so a command from an
    # operator not bound to it reaches the runner, whose own check is the one under test
    node = await make_node("surveyor", role="robot", credential=team["surveyor"], rules=None)
    publish_truth_map(node)
    runner = SurveyorRunner(node, WORLD, seed=4, config=RunnerConfig(poi_wait_s=0.5))
    await runner.start()
    stop = asyncio.Event()
    task = asyncio.create_task(runner.run(stop))
    yield runner
    stop.set()
    await task
    await runner.close()


async def member_world(
    make_node: MakeNode, name: str, credential: Credential, **kw: Any
) -> WorldModel:
    node = await make_node(name, role=credential.role, credential=credential, **kw)
    return WorldModel(node)


async def test_a_robot_refuses_a_goto_from_an_operator_not_bound_to_it(
    make_node: MakeNode,
    team: dict[str, Credential],
    surveyor: SurveyorRunner,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    commander = await member_world(make_node, "commander", team["commander"], rules=team_rules)
    bound = await member_world(make_node, "operator-1", team["operator-1"], rules=team_rules)
    # operator-2's node skips its own rules (else its write would raise UnauthorizedError)
    other = await member_world(make_node, "operator-2", team["operator-2"], rules=None)
    robot = WorldModel(surveyor.node)
    poi_id, _ = commander.add_poi(*POI, "corridor east")
    await until(lambda: surveyor.agent is not None, "the surveyor to localise")
    await until(lambda: robot.poi(poi_id) is not None, "the POI at the surveyor")

    def ack_of(command: o.RobotCommand) -> o.CommandAck | None:
        ack = robot.ack_of(ROBOT)
        return ack if ack is not None and ack.command_id == command.id else None

    refused = other.send_command(ROBOT, "goto_poi", poi=poi_id)
    await until(lambda: ack_of(refused), "the refusal")
    ack = ack_of(refused)
    assert ack is not None and ack.state == "refused"
    assert ack.reason == (
        "operator-2 (operator) does not command this robot: it is bound to mapper-aa0001"
    )
    assert surveyor.stats.unauthorized == 1
    other.teleop(ROBOT, 0.3, 0.0)  # nor does it teleoperate it: the velocity is ignored
    await until(lambda: surveyor.stats.unauthorized == 2, "the velocity to be ignored")
    here, ticks = surveyor.sim.pose, surveyor.stats.ticks
    await until(lambda: surveyor.stats.ticks >= ticks + 5, "five more ticks")
    assert math.dist(surveyor.sim.pose[:2], here[:2]) < 1e-3 and surveyor.v == 0.0
    assert surveyor.output is not None and surveyor.output.goal is None

    # its own operator's goto (concurrent with the refused one: a sibling, which the refused
    # version must not hide) is obeyed: acked accepted (then in_progress, next tick), it drives
    said: list[tuple[str, str, str]] = []
    ack_now = surveyor.ack

    def spy(pending: Any, state: o.AckState, reason: str = "", progress: float = 0.0) -> None:
        said.append((pending.command.id, state, reason))
        ack_now(pending, state, reason, progress)

    monkeypatch.setattr(surveyor, "ack", spy)
    obeyed = bound.send_command(ROBOT, "goto_poi", poi=poi_id)
    await until(lambda: ack_of(obeyed), "the acceptance")
    assert said[0] == (obeyed.id, "accepted", "navigating to corridor east")
    entry = robot.get(o.COMMANDS, o.command_key(ROBOT))
    assert entry is not None and len(entry.versions) == 2  # operator-1 never held the other
    await until(lambda: surveyor.v > 0.0, "the surveyor to drive")
    assert surveyor.output is not None and surveyor.output.poi == poi_id


async def test_the_development_mode_obeys_anyone_and_a_restart_runs_nothing_twice(
    make_node: MakeNode,
) -> None:
    node = await make_node("mapper", role="robot")  # no credential: development mode
    anyone = WorldModel(await make_node("analyst", role="analyst"))
    robot = WorldModel(node)

    async def ticking(runner: MapperRunner, until_done: Callable[[], object]) -> None:
        stop = asyncio.Event()
        await runner.start()
        task = asyncio.create_task(runner.run(stop))
        await until(until_done, "the runner")
        stop.set()
        await task
        await runner.close()

    def ack() -> o.CommandAck | None:
        got = robot.ack_of(node.node_id)
        return got if got is not None and got.command_id == command.id else None

    first = MapperRunner(node, WORLD, seed=3)
    command = anyone.send_command(node.node_id, "stop")  # an analyst: obeyed all the same
    await ticking(first, ack)
    done = ack()
    assert done is not None and (done.state, done.reason) == ("done", "stopped")
    assert first.stats.unauthorized == 0
    again = MapperRunner(node, WORLD, seed=3)  # a restart: the acked command is not run again
    await ticking(again, lambda: again.stats.ticks >= 3)
    assert again.stats.commands == 0
