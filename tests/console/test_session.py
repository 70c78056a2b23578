"""The console's services layer against real nodes on 127.0.0.1: two consoles (a commander's
and an analyst's, each on its own node) see each other's actions; roles are enforced; the
change feed reports what changed, coalesced."""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from PIL import Image

from tests.aio.conftest import MakeNode, Net, node_config, random_port
from tests.helpers import eventually
from wm_console.services import (
    ActionFailed,
    ActionRefused,
    AlertsChanged,
    ChangeFeed,
    ConsoleSession,
    MapChanged,
    NodesChanged,
    Notice,
    ObjectInConflict,
    ObjectsChanged,
    OperationChanged,
    PoisChanged,
    SnapshotsChanged,
)
from wmds.aio import Node
from wmds.services.grid import GridMeta, GridPublisher, OccupancyGrid
from wmds.services.snapshots import SnapshotStore
from wmds.services.world import WorldModel


@dataclass
class Team:
    commander: ConsoleSession
    analyst: ConsoleSession
    commander_node: Node
    analyst_node: Node


@pytest.fixture
async def team(make_node: MakeNode) -> AsyncIterator[Team]:
    commander_node = await make_node("commander", role="commander")
    analyst_node = await make_node("analyst", role="analyst")
    commander = ConsoleSession(commander_node, commander_node, role="commander", peer_poll=0.1)
    analyst = ConsoleSession(analyst_node, analyst_node, role="analyst", peer_poll=0.1)
    await commander.start()
    await analyst.start()
    yield Team(commander, analyst, commander_node, analyst_node)
    await analyst.close()
    await commander.close()


async def next_of(feed: ChangeFeed, kind: type[Notice], timeout: float = 5.0) -> Notice:
    """The next notice of `kind` from `feed` (others are skipped)."""

    async def wait() -> Notice:
        async for notice in feed:
            if isinstance(notice, kind):
                return notice
        raise AssertionError("the feed ended")

    return await asyncio.wait_for(wait(), timeout)


def jpeg_image() -> Image.Image:
    return Image.new("RGB", (64, 48), (200, 40, 40))


async def test_node_view_shows_both_consoles_caught_up(team: Team) -> None:
    def both_known() -> bool:
        nodes = team.analyst.nodes()
        return len(nodes) == 2 and all(
            n.role and n.caught_up and n.last_heard_s is not None for n in nodes
        )

    await eventually(both_known, what="the analyst's node view showing both consoles")
    mine, other = team.analyst.nodes()
    assert mine.is_self and mine.node_id == team.analyst_node.node_id
    assert mine.role == "analyst" and mine.last_heard_s == 0.0 and mine.sync_text == "-"
    assert not other.is_self and other.role == "commander" and other.name == "commander"
    assert other.last_heard_s is not None and other.last_heard_s < 5.0
    assert other.sync_text == "caught up"


async def test_alert_raised_by_one_shows_on_the_other_and_commander_clears_all(
    team: Team,
) -> None:
    team.analyst.start_alert("lost the link to the robot")
    analyst_id = team.analyst_node.node_id
    await eventually(lambda: len(team.commander.alerts()) == 1, what="the alert on the commander")
    (alert,) = team.commander.alerts()
    assert alert.node_id == analyst_id and alert.reason == "lost the link to the robot"
    assert alert.node_name == "analyst"
    await eventually(
        lambda: any(n.alert_active for n in team.commander.nodes() if n.node_id == analyst_id)
    )
    with pytest.raises(ActionFailed, match="needs a reason"):
        team.analyst.start_alert("  ")
    with pytest.raises(ActionRefused, match="only the commander holding command can clear all"):
        team.commander.clear_all_alerts()
    with pytest.raises(ActionRefused, match="only the commander can clear all alerts"):
        team.analyst.clear_all_alerts()
    team.commander.assume_command()
    assert team.commander.clear_all_alerts() == [analyst_id]
    await eventually(lambda: team.analyst.alerts() == [], what="the alert cleared on the analyst")
    team.analyst.start_alert("again")
    team.analyst.clear_own_alert()
    assert team.analyst.alerts() == []


async def test_operation_started_by_commander_shows_on_analyst_within_a_second(
    team: Team,
) -> None:
    await eventually(lambda: len(team.analyst.nodes()) == 2, what="the consoles meeting")
    assert not team.analyst.operation().running
    with pytest.raises(
        ActionRefused, match="only the commander holding command can start the operation"
    ):
        team.commander.start_operation()
    view = team.commander.assume_command()
    assert view.holds_command and view.command_holder_name == "commander"
    await eventually(lambda: team.analyst.operation().command_holder == team.commander_node.node_id)
    assert not team.analyst.operation().holds_command
    started = time.monotonic()
    assert team.commander.start_operation().running
    await eventually(lambda: team.analyst.operation().running, timeout=1.0)
    assert time.monotonic() - started < 1.0
    seen = team.analyst.operation()
    assert seen.changed_by == team.commander_node.node_id and seen.changed_by_name == "commander"
    team.commander.stop_operation()
    await eventually(lambda: not team.analyst.operation().running, timeout=1.0)


async def test_roles_are_enforced_with_clear_messages(team: Team) -> None:
    analyst, commander = team.analyst, team.commander
    refusals = [
        (lambda: analyst.start_operation(), "only the commander can start the operation"),
        (lambda: analyst.assume_command(), "only the commander can assume command"),
        (lambda: analyst.designate_poi(1, 2, "door"), "only the commander can designate a POI"),
        (lambda: analyst.teleop("r", 0.2, 0.0), "only an operator can teleoperate a robot"),
        (lambda: commander.goto_poi("r", "p"), "only an operator can send a robot to a POI"),
        (lambda: analyst.explore("r"), "only an operator can send a robot exploring"),
        (lambda: commander.designate_poi(1, 2, "x"), "holding command can designate a POI"),
    ]
    for action, message in refusals:
        with pytest.raises(ActionRefused, match=message):
            action()
    assert "start_operation" in commander.actions()
    assert "start_operation" not in analyst.actions()
    assert "update_object" in analyst.actions() and "teleop" not in analyst.actions()
    assert not commander.allowed("start_operation")
    commander.assume_command()
    assert commander.allowed("start_operation")
    assert not analyst.allowed("start_operation")
    analyst.update_position(3.0, 4.0)
    pose = next(n.pose for n in analyst.nodes() if n.is_self)
    assert pose is not None and (pose.x, pose.y, pose.source) == (3.0, 4.0, "manual")


async def test_pois_appear_numbered_and_sorted_by_distance_for_the_operator(
    team: Team, make_node: MakeNode
) -> None:
    robot_node = await make_node("surveyor", role="robot")
    robot = WorldModel(robot_node)
    robot.set_info("robot", robot_kind="surveyor")
    robot.set_location(10.0, 0.0, 0.0)
    operator_node = await make_node("operator 2", role="operator")
    operator = ConsoleSession(operator_node, operator_node, role="operator", robot="surveyor")
    await operator.start()
    try:
        team.commander.assume_command()
        near_start = team.commander.designate_poi(0.0, 0.0, "far from the robot")
        await asyncio.sleep(0.002)  # distinct creation stamps
        second = team.commander.designate_poi(9.0, 0.0, "next to the robot")
        assert (near_start.number, second.number) == (1, 2)
        assert near_start.designated_by_name == "commander"

        await eventually(lambda: len(team.analyst.pois()) == 2, what="POIs on the analyst")
        assert {(p.label, p.number) for p in team.analyst.pois()} == {
            ("far from the robot", 1),
            ("next to the robot", 2),
        }
        await eventually(
            lambda: len(operator.pois()) == 2 and operator.pois()[0].distance is not None,
            what="POIs and the robot's position on the operator",
        )
        first, last = operator.pois()
        assert first.label == "next to the robot" and first.distance == pytest.approx(1.0)
        assert last.distance == pytest.approx(10.0)

        command = operator.goto_poi(None, second.poi_id)
        assert command.kind == "goto_poi" and command.poi == second.poi_id
        await eventually(
            lambda: (c := robot.command(robot_node.node_id)) is not None and c.poi == second.poi_id,
            what="the goto command on the robot",
        )
        robot.ack(command.command_id, "accepted")
        await eventually(lambda: (r := operator.robot_view()) is not None and r.acked)
        assert [r.name for r in operator.robots()] == ["surveyor"]
        operator.teleop(None, 0.3, 0.1)
        await eventually(lambda: robot.velocity(robot_node.node_id) is not None)
        assert operator.take_snapshot().kind == "snapshot"
        assert operator.explore().kind == "explore"
        await eventually(
            lambda: (c := robot.command(robot_node.node_id)) is not None and c.kind == "explore",
            what="the explore command on the robot",
        )
        assert operator.set_initial_pose("surveyor", 1.0, 2.0, 0.5).kind == "initial_pose"
        with pytest.raises(ActionRefused, match="commands surveyor only"):
            operator.teleop(team.commander_node.node_id, 0.1, 0.0)
        with pytest.raises(ActionFailed, match="no POI"):
            operator.goto_poi(None, "poi-missing")

        team.commander.remove_poi(near_start.poi_id)
        await eventually(lambda: len(team.analyst.pois()) == 1, what="the removal on the analyst")
        assert team.analyst.pois()[0].number == 2  # numbers never shift
    finally:
        await operator.close()


async def test_object_stored_from_a_snapshot_reaches_the_analyst_and_edits_come_back(
    team: Team,
) -> None:
    shot = SnapshotStore(team.commander_node).store(
        jpeg_image(), x=5.0, y=6.0, heading=0.0, robot="surveyor-abc123"
    )  # written beside the session (as a robot would): its read model learns it from the watch
    await eventually(lambda: team.commander.snapshots(), what="the snapshot in the read model")
    (view,) = team.commander.snapshots()
    assert view.snapshot_id == shot.snapshot_id and view.thumbnail.startswith(b"\xff\xd8")
    assert team.commander.snapshot_jpeg(shot.snapshot_id) == shot.jpeg
    with pytest.raises(ActionRefused):
        team.commander.store_object_from_snapshot(shot.snapshot_id, "barrel")
    team.commander.assume_command()
    stored = team.commander.store_object_from_snapshot(
        shot.snapshot_id, "barrel", notes="blue, leaking", hazard=True
    )
    assert (stored.x, stored.y, stored.snapshot_id) == (5.0, 6.0, shot.snapshot_id)
    assert stored.seen_ms == shot.value.taken_ms and not stored.conflict

    await eventually(lambda: len(team.analyst.objects()) == 1, what="the object on the analyst")
    (seen,) = team.analyst.objects()
    assert (seen.title, seen.hazard, seen.notes_excerpt) == ("barrel", True, "blue, leaking")
    assert seen.edited_by_name == "commander"

    team.analyst.update_object(stored.object_id, notes="solvent, not water", hazard=False)

    def edited() -> bool:
        obj = team.commander.object(stored.object_id)
        return obj is not None and obj.edited_by == team.analyst_node.node_id

    await eventually(edited, what="the analyst's edit on the commander")
    obj = team.commander.object(stored.object_id)
    assert obj is not None
    assert (obj.notes, obj.hazard, obj.edited_by_name) == ("solvent, not water", False, "analyst")
    # the writer of the version shown, unverified (no credential here), by its announced name
    assert obj.edited_by_writer is not None and not obj.edited_by_writer.verified
    assert obj.edited_by_text == "analyst (unverified)"
    with pytest.raises(ActionFailed, match="needs a title"):
        team.analyst.update_object(stored.object_id, title=" ")


async def test_changes_yields_the_right_notices(team: Team) -> None:
    await eventually(lambda: len(team.analyst.nodes()) == 2, what="the consoles meeting")
    feed = team.analyst.changes()
    team.commander.assume_command()
    assert isinstance(await next_of(feed, OperationChanged), OperationChanged)
    poi = team.commander.designate_poi(1.0, 1.0, "door")
    notice = await next_of(feed, PoisChanged)
    assert isinstance(notice, PoisChanged) and poi.poi_id in notice.pois
    team.commander.start_alert("smoke")
    alert = await next_of(feed, AlertsChanged)
    assert isinstance(alert, AlertsChanged) and team.commander_node.node_id in alert.nodes
    shot = SnapshotStore(team.commander_node).store(jpeg_image(), x=1.0, y=1.0, heading=0.0)
    snap = await next_of(feed, SnapshotsChanged)
    assert isinstance(snap, SnapshotsChanged) and shot.snapshot_id in snap.snapshots
    obj = team.commander.store_object_from_snapshot(shot.snapshot_id, "door sign")
    objs = await next_of(feed, ObjectsChanged)
    assert isinstance(objs, ObjectsChanged) and obj.object_id in objs.objects
    assert not objs.conflicts

    grid = OccupancyGrid(GridMeta(0.1, 40, 30, tile_size=16))
    grid.data[5:10, 5:20] = 100
    GridPublisher(team.commander_node).publish(grid)
    seen = await next_of(feed, MapChanged)
    assert isinstance(seen, MapChanged)
    await eventually(lambda: (g := team.analyst.grid()) is not None and g.grid[7, 10] == 100)
    view = team.analyst.grid()
    assert view is not None and (view.width, view.height, view.resolution) == (40, 30, 0.1)
    assert not view.grid.flags.writeable

    # the peer leaves: the node view changes (once the session's poll has seen it come)
    await eventually(lambda: len(team.analyst_node.peers()) == 1, what="the commander's beacon")
    await asyncio.sleep(0.3)  # three polls of the session
    peers_feed = team.analyst.changes()
    await team.commander_node.stop()
    assert isinstance(await next_of(peers_feed, NodesChanged, timeout=2.0), NodesChanged)
    assert team.analyst_node.peers() == []  # it said it leaves: not after 4 silent beacons
    feed.close()
    peers_feed.close()


async def test_feed_coalesces_notices_of_one_kind() -> None:
    feed = ChangeFeed(lambda _: None)
    feed.push(PoisChanged(frozenset({"a"})))
    feed.push(OperationChanged())
    feed.push(PoisChanged(frozenset({"b"})))
    feed.push(MapChanged(frozenset({(0, 0)})))
    feed.push(MapChanged(frozenset({(1, 0)}), reloaded=True))
    assert await anext(feed) == PoisChanged(frozenset({"a", "b"}))
    assert await anext(feed) == OperationChanged()
    assert await anext(feed) == MapChanged(frozenset({(0, 0), (1, 0)}), reloaded=True)
    feed.close()
    with pytest.raises(StopAsyncIteration):
        await anext(feed)


def other_net(net: Net) -> Net:
    while True:
        found = Net(f"239.254.{random.randrange(256)}.{random.randrange(1, 255)}", random_port())
        if found != net:
            return found


async def test_concurrent_edits_show_both_versions_and_resolve_everywhere(
    make_node: MakeNode, net: Net, tmp_path: Path
) -> None:
    commander_node = await make_node("commander", role="commander")
    analyst_dir = tmp_path / "analyst"
    analyst_node = await make_node("analyst", role="analyst", data_dir=analyst_dir)
    commander = ConsoleSession(commander_node, commander_node, role="commander")
    analyst = ConsoleSession(analyst_node, analyst_node, role="analyst")
    await commander.start()
    await analyst.start()
    commander.assume_command()
    shot = SnapshotStore(commander_node).store(jpeg_image(), x=1.0, y=2.0, heading=0.0)
    oid = commander.store_object_from_snapshot(shot.snapshot_id, "barrel").object_id
    await eventually(lambda: analyst.object(oid) is not None, what="the object on the analyst")

    # The analyst goes apart (another group), keeping its identity and data; both edit.
    analyst_id = analyst_node.node_id
    await analyst.close()
    await analyst_node.stop()
    apart = Node(node_config(other_net(net), analyst_dir, "analyst", role="analyst"))
    await apart.start()
    try:
        analyst = ConsoleSession(apart, apart, role="analyst")
        await analyst.start()
        analyst.update_object(oid, notes="leaking", hazard=True)
        commander.update_object(oid, title="blue barrel")
        await asyncio.sleep(0.3)
        await analyst.close()
    finally:
        await apart.stop()
    feed = commander.changes()
    back = await make_node("analyst", role="analyst", data_dir=analyst_dir)
    assert back.node_id == analyst_id
    analyst = ConsoleSession(back, back, role="analyst")
    await analyst.start()
    try:

        def conflicted(session: ConsoleSession) -> bool:
            obj = session.object(oid)
            return obj is not None and obj.conflict

        await eventually(lambda: conflicted(commander) and conflicted(analyst), timeout=10)
        notice = await next_of(feed, ObjectsChanged)
        assert isinstance(notice, ObjectsChanged)
        while oid not in notice.conflicts:
            notice = await next_of(feed, ObjectsChanged)
            assert isinstance(notice, ObjectsChanged)
        obj = analyst.object(oid)
        assert obj is not None and len(obj.versions) == 2
        by_author = {v.author_name: v for v in obj.versions}
        assert by_author["commander"].title == "blue barrel"
        assert (by_author["analyst"].notes, by_author["analyst"].hazard) == ("leaking", True)
        with pytest.raises(ObjectInConflict, match="2 concurrent versions") as refused:
            analyst.update_object(oid, notes="overwrite")
        assert refused.value.obj is not None and refused.value.obj.conflict

        merged = analyst.resolve_object(
            oid, merge={"title": "blue barrel", "notes": "leaking", "hazard": True}
        )
        assert not merged.conflict and merged.edited_by == analyst_id

        def resolved_on_commander() -> bool:
            seen = commander.object(oid)
            return seen is not None and not seen.conflict and seen.title == "blue barrel"

        await eventually(resolved_on_commander, what="the resolution on the commander")
        seen = commander.object(oid)
        assert seen is not None and (seen.notes, seen.hazard) == ("leaking", True)
    finally:
        feed.close()
        await analyst.close()
        await commander.close()
