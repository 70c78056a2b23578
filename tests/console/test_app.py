"""Headless pilot tests of `wm-console` (`ConsoleApp.run_test`): every role's actions through
its keys, asserting the record written to the store and what the screen shows; two consoles on
one private group seeing each other's actions; a console attached to a `wmds run` process
over REST. Real nodes on 127.0.0.1 (fixtures of tests/aio), except two tests that use the
fakes of tests/console/fakes.py: the conflict view (concurrent versions made by hand) and the
map's keys and mouse (a fixed map)."""

from __future__ import annotations

import asyncio
import math
import signal
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from PIL import Image
from textual.pilot import Pilot
from textual.widgets import Checkbox, Input, TextArea

from tests.aio.conftest import MakeNode
from tests.console.fakes import (
    FakeStore,
    asking,
    fixed_clock,
    help_shown,
    prompt_field,
    sync,
    team_content,
)
from wm_console.app import ConsoleApp
from wm_console.roles import AnalystScreen, CommanderScreen, OperatorScreen
from wm_console.screens.objects import ConflictView, ObjectEditor
from wm_console.screens.snapshot import SnapshotViewer
from wm_console.services import ConsoleSession
from wm_console.widgets.indicator import OperationIndicator
from wm_console.widgets.status import StatusLine
from wm_console.widgets.tables import NodeList, ObjectsTable, PoiList, SnapshotList
from wmds.services import ontology as o
from wmds.services.snapshots import SnapshotStore
from wmds.services.world import WorldModel

SIZE = (100, 30)


async def until(pilot: Pilot[int], condition: Callable[[], object], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        await pilot.pause(0.05)


def status(app: ConsoleApp) -> str:
    return app.screen.query_one(StatusLine).message


def picture() -> Image.Image:
    return Image.new("RGB", (64, 48), (200, 40, 40))


async def type_text(pilot: Pilot[int], text: str) -> None:
    await pilot.press(*["space" if c == " " else c for c in text])


async def test_commander_actions_write_the_store_and_show(make_node: MakeNode) -> None:
    node = await make_node("commander", role="commander")
    world = WorldModel(node)
    app = ConsoleApp(ConsoleSession(node, node, role="commander", peer_poll=0.2))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        indicator = app.screen.query_one(OperationIndicator)
        assert indicator.has_class("-stopped")

        await pilot.press("o")  # refused: command not held, shown, nothing written
        assert "assume command first" in status(app)
        assert world.operation() is None or not world.operation().running  # type: ignore[union-attr]

        await pilot.press("ctrl+p")  # the command palette lists the role's actions
        await type_text(pilot, "Assume Command")
        await pilot.pause(0.3)
        await pilot.press("enter")
        await until(pilot, lambda: world.command_holder() is not None)
        holder = world.command_holder()
        assert holder is not None and holder.holder == node.node_id
        await pilot.press("o")
        assert world.operation() is not None and world.operation().running  # type: ignore[union-attr]
        assert indicator.has_class("-running")

        await pilot.press("p", "right", "right", "enter")
        assert asking(app) == "poi-label"
        await type_text(pilot, "door")
        await pilot.press("enter")
        (poi,) = world.pois().values()
        assert poi.label == "door" and poi.designated_by == node.node_id
        pois = app.screen.query_one(PoiList)
        assert pois.row_count == 1

        await pilot.press("1", "delete")
        assert world.pois() == {}
        assert pois.row_count == 0

        SnapshotStore(node).store(picture(), x=1.0, y=2.0, heading=0.0, robot=node.node_id)
        shots = app.screen.query_one(SnapshotList)
        await until(pilot, lambda: shots.row_count == 1)
        await pilot.press("2", "v")
        assert isinstance(app.screen, SnapshotViewer)
        await pilot.press("m")
        assert isinstance(app.screen, ObjectEditor)
        editor = app.screen
        editor.query_one("#title", Input).value = "barrel"
        editor.query_one("#notes", TextArea).text = "blue, leaking"
        editor.query_one("#hazard", Checkbox).value = True
        await pilot.press("ctrl+s")
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        (stored,) = app.session.objects()
        assert (stored.title, stored.notes, stored.hazard) == ("barrel", "blue, leaking", True)
        await until(pilot, lambda: app.screen.query_one(ObjectsTable).row_count == 1)

        await pilot.press("r")
        assert asking(app) == "alert-reason"
        await type_text(pilot, "smoke")
        await pilot.press("enter")
        alert = world.alerts().get(node.node_id)
        assert alert is not None and alert.active and alert.reason == "smoke"
        nodes = app.screen.query_one(NodeList)
        assert "ALERT" in str(nodes.get_row_at(0)[1])
        await pilot.press("C")
        assert world.alerts() == {}

        await pilot.press("u", "enter")
        location = world.location(node.node_id)
        assert location is not None and location.source == "manual"
        await pilot.press("x")
        assert not world.operation().running  # type: ignore[union-attr]
        assert indicator.has_class("-stopped")


async def test_operator_actions_command_the_robot(make_node: MakeNode) -> None:
    robot_node = await make_node("surveyor", role="robot")
    robot = WorldModel(robot_node)
    robot.set_info("robot", robot_kind="surveyor")
    robot.set_location(0.0, 0.0, 0.0)
    commander_node = await make_node("commander", role="commander")
    commander = ConsoleSession(commander_node, commander_node, role="commander")
    await commander.start()
    node = await make_node("operator 2", role="operator")
    session = ConsoleSession(node, node, role="operator", robot="surveyor", peer_poll=0.2)
    app = ConsoleApp(session)
    try:
        async with app.run_test(size=SIZE) as pilot:
            assert isinstance(app.screen, OperatorScreen)
            commander.assume_command()
            far = commander.designate_poi(9.0, 0.0, "far")
            await pilot.pause(0.01)  # distinct creation stamps: distinct numbers
            near = commander.designate_poi(1.0, 0.0, "near")
            pois = app.screen.query_one(PoiList)
            await until(pilot, lambda: pois.row_count == 2 and session.robot_view() is not None)
            await until(pilot, lambda: pois.keys[0] == near.poi_id)  # sorted by distance
            assert far.poi_id == pois.keys[1]
            pois.move_cursor(row=0)  # the nearest (the cursor stays on a POI across re-sorts)

            await pilot.press("g")
            rid = robot_node.node_id
            await until(
                pilot, lambda: (c := robot.command(rid)) is not None and c.kind == "goto_poi"
            )
            assert robot.command(rid).poi == near.poi_id  # type: ignore[union-attr]
            assert status(app) == "go to POI 2: sent, waiting for surveyor"  # not "going"
            robot.ack(robot.command(rid).id, "accepted", reason="planned: 9 m")  # type: ignore[union-attr]
            await until(pilot, lambda: "accepted" in status(app))
            assert status(app) == "surveyor: go to POI 2 accepted: planned: 9 m"

            await pilot.press("n")
            await until(pilot, lambda: robot.command(rid).kind == "snapshot")  # type: ignore[union-attr]

            await pilot.press("ctrl+p")  # a parameterised action from the palette
            await type_text(pilot, "Teleop: faster")
            await pilot.pause(0.3)
            await pilot.press("enter")
            await until(pilot, lambda: (v := robot.velocity(rid)) is not None and v.linear > 0)
            first = robot.velocity(rid).seq  # type: ignore[union-attr]
            await pilot.pause(0.6)  # sent at a steady rate while driving
            assert robot.velocity(rid).seq >= first + 2  # type: ignore[union-attr]
            await pilot.press("space")
            await until(pilot, lambda: robot.command(rid).kind == "stop")  # type: ignore[union-attr]
            await until(pilot, lambda: robot.velocity(rid).linear == 0.0)  # type: ignore[union-attr]

            await pilot.press("i", "enter")
            assert asking(app) == "heading"
            prompt_field(app).value = "90"
            await pilot.press("enter")
            await until(pilot, lambda: robot.command(rid).kind == "initial_pose")  # type: ignore[union-attr]
            command = robot.command(rid)
            assert command is not None and command.heading == pytest.approx(math.pi / 2)

            await pilot.press("r")
            await type_text(pilot, "lost sight")
            await pilot.press("enter")
            assert WorldModel(node).alerts()[node.node_id].reason == "lost sight"
            await pilot.press("R")
            assert WorldModel(node).alerts() == {}
    finally:
        await commander.close()


async def test_analyst_edits_an_object_and_two_consoles_see_each_other(
    make_node: MakeNode,
) -> None:
    commander_node = await make_node("commander", role="commander")
    analyst_node = await make_node("analyst", role="analyst")
    commander_app = ConsoleApp(ConsoleSession(commander_node, commander_node, role="commander"))
    analyst_app = ConsoleApp(ConsoleSession(analyst_node, analyst_node, role="analyst"))
    async with commander_app.run_test(size=SIZE) as cp, analyst_app.run_test(size=SIZE) as ap:
        assert isinstance(analyst_app.screen, AnalystScreen)
        await cp.press("a", "o")  # the commander starts the operation: the analyst turns green
        indicator = analyst_app.screen.query_one(OperationIndicator)
        await until(ap, lambda: indicator.has_class("-running"), timeout=2)

        shot = SnapshotStore(commander_node).store(picture(), x=5.0, y=6.0, heading=0.0)
        commander = commander_app.session
        stored = commander.store_object_from_snapshot(shot.snapshot_id, "barrel", notes="blue")
        table = analyst_app.screen.query_one(ObjectsTable)
        await until(ap, lambda: table.row_count == 1)
        await ap.press("enter")
        assert isinstance(analyst_app.screen, ObjectEditor)
        analyst_app.screen.query_one("#notes", TextArea).text = "solvent, not water"
        analyst_app.screen.query_one("#hazard", Checkbox).value = True
        await ap.press("ctrl+s")
        await ap.pause()
        assert isinstance(analyst_app.screen, AnalystScreen)

        def edited() -> bool:
            obj = commander.object(stored.object_id)
            return obj is not None and obj.notes == "solvent, not water" and obj.hazard

        await until(cp, edited)
        objects = commander_app.screen.query_one(ObjectsTable)
        await until(cp, lambda: "solvent" in str(objects.get_row_at(0)[2]))
        await until(ap, lambda: analyst_app.screen.query_one(NodeList).row_count == 2)


async def test_conflict_view_keeps_one_version() -> None:
    commander = FakeStore("cmdr-0001", "commander", "commander")
    analyst = FakeStore("anlst-0001", "analyst", "analyst")
    ids = team_content(commander)
    cs = ConsoleSession(commander, None, role="commander")
    with fixed_clock():
        cs.world.assume_command("commander")
        obj = cs.store_object_from_snapshot(ids["shot"], "barrel", notes="blue")
        sync(commander, analyst)
        ans = ConsoleSession(analyst, None, role="analyst")
        ans.update_object(obj.object_id, notes="leaking")
        cs.update_object(obj.object_id, title="blue barrel")
        sync(commander, analyst)
    app = ConsoleApp(ans)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("c")
        assert isinstance(app.screen, ConflictView)
        authors = {v.author_name for v in app.screen.obj.versions}
        assert authors == {"commander", "analyst"}
        keep = next(i for i, v in enumerate(app.screen.obj.versions) if v.author == "anlst-0001")
        await pilot.press(str(keep + 1))
        await pilot.pause()
        assert isinstance(app.screen, AnalystScreen)
        resolved = ans.object(obj.object_id)
        assert resolved is not None and not resolved.conflict and resolved.notes == "leaking"


async def test_refused_actions_are_notifications_not_tracebacks(make_node: MakeNode) -> None:
    node = await make_node("analyst", role="analyst")
    app = ConsoleApp(ConsoleSession(node, node, role="analyst"))
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("e")  # no object yet
        await pilot.press("question_mark")
        assert help_shown(app) is not None
        await pilot.press("escape", "R")
        assert isinstance(app.screen, AnalystScreen) and help_shown(app) is None


def test_role_keys_are_listed_in_the_palette() -> None:
    for screen in (CommanderScreen, OperatorScreen, AnalystScreen):
        names = {a.action.split("(")[0] for a in screen.ACTIONS}
        for name in names:
            assert hasattr(screen, f"action_{name}"), (screen, name)
    assert o.POIS  # the ontology is importable alongside


async def test_attached_console_acts_through_the_rest_api(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--attach DIR``: the console's session over a `RestStore` of a `wmds run` process,
    found (URL and token) by its data directory; a bare URL without the token is refused."""
    from tests.api.test_client import _env
    from tests.cli.test_cli import NodeProcess, private_net
    from wm_console.cli import parse_args, run_console
    from wmds.api.client import RestStore

    args = ["--name", "cmdr", "--role", "commander", "--data", "cmdr", "--insecure"]
    process = NodeProcess(
        [*args, *private_net(), "--rest", "127.0.0.1:0"], _env(tmp_path / "config"), tmp_path
    )
    try:
        url = await asyncio.to_thread(process.wait_serving)
        monkeypatch.delenv("WMDS_TOKEN", raising=False)
        assert await run_console(parse_args(["--role", "analyst", "--attach", url]), None) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"node at {url} needs its token" in err[0], err
        assert "--attach DIR" in err[0] and "WMDS_TOKEN" in err[0]

        store = RestStore(process.data, timeout=5.0)
        assert store.url == url
        app = ConsoleApp(ConsoleSession(store, None, role="commander"), on_exit=_closer(store))
        async with app.run_test(size=SIZE) as pilot:
            assert isinstance(app.screen, CommanderScreen)
            await pilot.press("a", "o")
            indicator = app.screen.query_one(OperationIndicator)
            await until(pilot, lambda: indicator.has_class("-running"))
        with RestStore(url, token=process.token, timeout=5.0) as other:
            operation = WorldModel(other).operation()
            assert operation is not None and operation.running
    finally:
        process.stop(signal.SIGKILL)


def _closer(store: Any) -> Callable[[], Awaitable[None]]:
    async def close() -> None:
        store.close()

    return close


def test_high_rate_notices_coalesce_into_the_newer_message() -> None:
    from wm_console.services import PoisChanged, PositionsChanged
    from wm_console.widgets.events import WorldChanged

    older = WorldChanged(PositionsChanged(frozenset({"a"})))
    newer = WorldChanged(PositionsChanged(frozenset({"b"})))
    assert older.can_replace(newer)
    assert newer.notice == PositionsChanged(frozenset({"a", "b"}))
    pois = WorldChanged(PoisChanged(frozenset({"p"})))
    assert not pois.can_replace(WorldChanged(PoisChanged(frozenset({"q"}))))
    assert not newer.can_replace(pois)


async def test_map_keys_and_mouse_pick_a_point() -> None:
    from wm_console.rendering.grid import MapMode, char_to_world
    from wm_console.widgets.mapview import MapView

    store = FakeStore("cmdr-0001", "commander", "commander")
    team_content(store)
    app = ConsoleApp(ConsoleSession(store, None, role="commander"))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        view = app.screen.query_one(MapView)
        assert view.has_map and view.has_focus
        zoom = view.zoom
        await pilot.press("minus")
        assert view.zoom == zoom * 2
        await pilot.press("plus", "b")
        assert view.zoom == zoom and view.mode is MapMode.ASCII
        await pilot.press("b", "f")
        assert view.follow == "mapper-01"  # the first robot on the map
        await pilot.press("l")  # moving the cursor stops following
        assert view.follow is None and view.cursor is not None

        await pilot.press("u")
        assert "Update Position" in status(app)
        await pilot.click(MapView, offset=(12, 6))
        vp = view.viewport()
        x, y = char_to_world(vp, view.grid, 12 - 1, 6 - 1)  # the border is 1 cell
        location = WorldModel(store).location(store.node_id)
        assert location is not None and location.source == "manual"
        assert (location.x, location.y) == pytest.approx((x, y), abs=view.grid.resolution)
        assert "position updated" in status(app)
