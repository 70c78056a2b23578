"""Annotations of the map in the console (issue 14, point 6; the Annotated 2D Grid):

- the session: the analyst (any time) and the commander (holding command) annotate a cell or
  a region as hazard, blocked or text, list every version (concurrent siblings shown, marked
  as a conflict) named by its writer (never the typed ``author``), and remove what they were
  shown; real nodes on a private group of 127.0.0.1;
- an annotation written through a node's REST API (real HTTP) reaches a console, its list
  and its map;
- the screens (headless pilots, in-memory stores of tests/console/fakes.py): ``n``, a corner,
  Enter, the opposite corner, Enter, the label and the text typed at once, all landing in the
  dialog; one cell with Enter twice; Esc; the list and Delete; the commander refused without
  command; every role's map drawing them, the operator's included.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from rich.console import Console
from textual.widgets import TabbedContent

from tests.aio.conftest import MakeNode, Net, node_config
from tests.api.conftest import AUTH, TOKEN
from tests.console.fakes import FakeStore, help_shown, sync, team_content
from tests.console.test_app import SIZE, status, until
from tests.console.test_feedback import burst, commander_app, typed
from tests.console.test_session import other_net
from tests.helpers import eventually
from wm_console.app import ConsoleApp
from wm_console.rendering.annotations import AnnotationStyles
from wm_console.rendering.grid import cell_to_char, char_block
from wm_console.roles import AnalystScreen, CommanderScreen, OperatorScreen
from wm_console.screens.annotations import AnnotationDialog
from wm_console.services import (
    ActionFailed,
    ActionRefused,
    AnnotationsChanged,
    ConsoleSession,
)
from wm_console.services.models import AnnotationView
from wm_console.widgets.tables import AnnotationList
from wmds.aio import Node
from wmds.api import RestServer, create_app
from wmds.services import ontology as o
from wmds.services.annotations import Annotation, AnnotationService
from wmds.services.world import WorldModel

CONSOLE = Console(width=200, color_system="truecolor")
RED = AnnotationStyles().hazard.split()[-1]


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


def stored(node: Node | FakeStore) -> dict[str, object]:
    topic = node.topic(o.ANNOTATIONS)
    values = {}
    for key in topic.keys("/annotations"):
        entry = topic.get(key)
        if entry is not None and not entry.deleted:
            values[key] = entry.value
    return values


# -- the session -------------------------------------------------------------------------------


async def test_the_analyst_annotates_and_the_commander_sees_who_did_it(team: Team) -> None:
    analyst_id = team.analyst_node.node_id
    await eventually(lambda: len(team.commander.nodes()) == 2, what="the consoles meeting")
    region = team.analyst.annotate(9, 4, 2, 7, label="blocked", text=" rubble ")
    assert (region.kind, region.x0, region.y0, region.x1, region.y1) == ("region", 2, 4, 9, 7)
    assert (region.label, region.text, region.author, region.author_name) == (
        "blocked", "rubble", analyst_id, "analyst",
    )  # fmt: skip
    cell = team.analyst.annotate(3, 3, label="hazard")
    assert (cell.kind, cell.cells_text) == ("cell", "cell (3, 3)")
    # The typed author is written (the node's own id, for readers of the previous version).
    assert {v["author"] for v in stored(team.analyst_node).values()} == {analyst_id}  # type: ignore[index]

    await eventually(lambda: len(team.commander.annotations()) == 2, what="both on the commander")
    first, second = team.commander.annotations()
    assert (first.label, second.label) == ("blocked", "hazard")  # the order they were made in
    for seen in (first, second):
        assert (seen.author, seen.author_name) == (analyst_id, "analyst")
        assert seen.author_text == "analyst (unverified)" and not seen.conflict


async def test_annotating_is_checked_against_the_role_and_command(team: Team) -> None:
    commander, analyst = team.commander, team.analyst
    with pytest.raises(ActionRefused, match="holding command can annotate the map"):
        commander.annotate(1, 1, label="hazard")
    assert stored(team.commander_node) == {}
    assert not commander.allowed("annotate") and analyst.allowed("annotate")
    operator = ConsoleSession(team.analyst_node, role="operator")
    with pytest.raises(ActionRefused, match="only an analyst or the commander can annotate"):
        operator.annotate(1, 1, label="hazard")
    assert "annotate" not in operator.actions() and "annotate" in analyst.actions()

    commander.assume_command()
    made = commander.annotate(1, 1, 4, 1, label="text", text="door jammed")
    assert made.author == team.commander_node.node_id and made.kind == "region"
    commander.release_command()
    with pytest.raises(ActionRefused, match="holding command can remove an annotation"):
        commander.remove_annotation(made.annotation_id, made.context)
    assert len(stored(team.commander_node)) == 1

    for bad, message in [
        (lambda: analyst.annotate(1, 1, label="graffiti"), "label must be one of"),
        (lambda: analyst.annotate(1, 1, label="text", text="  "), "needs a non-empty text"),
        (lambda: analyst.annotate(1 << 21, 1, label="hazard"), "x0 must be a cell index"),
        (lambda: analyst.remove_annotation("not held"), "annotation id must be"),
        (lambda: analyst.remove_annotation("never-made"), "no annotation 'never-made'"),
    ]:
        with pytest.raises(ActionFailed, match=message):
            bad()


async def test_the_writer_is_shown_never_the_typed_author_and_removal_reaches_all(
    team: Team,
) -> None:
    analyst_id = team.analyst_node.node_id
    forged = {"kind": "cell", "x0": 5, "y0": 5, "x1": 5, "y1": 5, "label": "hazard",
              "text": "gas", "author": analyst_id}  # fmt: skip
    team.commander_node.topic(o.ANNOTATIONS).put("/annotations/forged-1", forged)
    team.commander_node.topic(o.ANNOTATIONS).put("/annotations/junk", {"kind": "blob"})
    await eventually(lambda: len(team.analyst.annotations()) == 1, what="the annotation arriving")
    (seen,) = team.analyst.annotations()
    assert seen.author == team.commander_node.node_id and seen.author_name == "commander"
    assert analyst_id not in seen.author_text
    assert team.analyst.annotations_skipped == 1  # the junk: counted, never shown
    team.analyst.annotations()
    assert team.analyst.annotations_skipped == 1  # counted once

    feed = team.commander.changes()
    try:
        team.analyst.remove_annotation(seen.annotation_id, seen.context)
        assert team.analyst.annotations() == []
        await eventually(lambda: team.commander.annotations() == [], what="the removal")
        notice = await asyncio.wait_for(_next_annotations(feed), 5)
        assert "forged-1" in notice.annotations
    finally:
        feed.close()


async def _next_annotations(feed: object) -> AnnotationsChanged:
    async for notice in feed:  # type: ignore[attr-defined]
        if isinstance(notice, AnnotationsChanged):
            return notice
    raise AssertionError("the feed ended")


async def test_concurrent_annotations_are_all_shown_and_removed_as_shown(
    make_node: MakeNode, net: Net, tmp_path: Path
) -> None:
    analyst_node = await make_node("analyst", role="analyst")
    analyst = ConsoleSession(analyst_node, analyst_node, role="analyst")
    await analyst.start()
    try:
        mine = analyst.annotate(10, 10, 14, 12, label="hazard", text="fumes")
        # The commander, apart (another group), annotates the same id its own way.
        commander_dir = tmp_path / "commander"
        apart = Node(node_config(other_net(net), commander_dir, "commander", role="commander"))
        async with apart:
            theirs = Annotation(mine.annotation_id, "region", 10, 10, 20, 12, "blocked", "",
                                apart.node_id)  # fmt: skip
            AnnotationService(apart.topic(o.ANNOTATIONS)).put(theirs)
        commander_node = await make_node("commander", role="commander", data_dir=commander_dir)
        commander = ConsoleSession(commander_node, commander_node, role="commander")
        await commander.start()
        try:

            def both(session: ConsoleSession) -> bool:  # and who wrote each, by name
                shown = session.annotations()
                return (
                    len(shown) == 2
                    and all(a.conflict and a.versions == 2 for a in shown)
                    and {a.author_name for a in shown} == {"analyst", "commander"}
                )

            await eventually(lambda: both(analyst) and both(commander), timeout=10)
            shown = analyst.annotations()
            assert {(a.label, a.author_name) for a in shown} == {
                ("hazard", "analyst"),
                ("blocked", "commander"),
            }
            assert shown == commander.annotations()  # the same order everywhere

            # The commander changes it after seeing both; the analyst removes what it showed.
            commander.assume_command()
            later = Annotation(mine.annotation_id, "region", 10, 10, 20, 12, "hazard", "keep out",
                               commander_node.node_id)  # fmt: skip
            AnnotationService(commander_node.topic(o.ANNOTATIONS)).put(later)
            analyst.remove_annotation(mine.annotation_id, shown[0].context)

            def only_later(session: ConsoleSession) -> bool:
                return [(a.text, a.conflict) for a in session.annotations()] == [
                    ("keep out", False)
                ]

            await eventually(lambda: only_later(analyst) and only_later(commander), timeout=10)
        finally:
            await commander.close()
    finally:
        await analyst.close()


# -- through REST --------------------------------------------------------------------------------


async def test_an_annotation_written_through_rest_is_listed_and_drawn(
    make_node: MakeNode,
) -> None:
    writer = await make_node("mapping tool", role="analyst")
    console_node = await make_node("analyst", role="analyst")
    app = ConsoleApp(ConsoleSession(console_node, console_node, role="analyst", peer_poll=0.2))
    async with (
        RestServer(create_app(writer, token=TOKEN), "127.0.0.1", 0) as server,
        httpx.AsyncClient(base_url=server.url, headers=AUTH, timeout=5.0) as http,
        app.run_test(size=SIZE) as pilot,
    ):
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, AnalystScreen)
        value = {
            "kind": "region",
            "x0": 100,
            "y0": 100,
            "x1": 103,
            "y1": 107,
            "label": "hazard",
            "author": "someone-else",
        }  # no text: the ontology allows it
        response = await http.put(
            "/api/v1/topics/annotations/items/annotations/from-rest", json=value
        )  # fmt: skip
        assert response.status_code == 200, response.text
        table = screen.query_one(AnnotationList)
        await until(pilot, lambda: table.row_count == 1, timeout=10)
        (shown,) = table.shown.values()
        assert (shown.annotation_id, shown.label, shown.author_name) == (
            "from-rest", "hazard", "mapping tool",
        )  # fmt: skip
        await pilot.press("2")  # the map: the region tinted red where it lies
        view = screen.map_view
        await until(pilot, lambda: bool(view.highlights) and view.size.width > 0)
        vp = view.viewport()
        at = cell_to_char(vp, 101, 104)
        assert at is not None
        line = view.render().split("\n")[at[1]]
        assert str(line.get_style_at_offset(CONSOLE, at[0]).bgcolor.name) == RED  # type: ignore[union-attr]


# -- the screens -------------------------------------------------------------------------------


def analyst_app() -> tuple[ConsoleApp, FakeStore]:
    store = FakeStore("anlst-0001", "analyst", "analyst")
    team_content(store)
    return ConsoleApp(ConsoleSession(store, None, role="analyst")), store


def annotations_of(store: FakeStore) -> list[AnnotationView]:
    return ConsoleSession(store, None, role="analyst").annotations()


async def test_the_analyst_annotates_a_region_with_keys_typed_at_once() -> None:
    app, store = analyst_app()
    world = WorldModel(store)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, AnalystScreen)
        await pilot.press("2")
        await pilot.pause()
        view = screen.map_view
        vp = view.viewport()
        start = char_block(vp, vp.width // 2, vp.height // 2)  # where Enter puts the cursor
        keys = ["n", "enter", "right", "right", "right", "up", "enter", "down", "down",
                *typed("check the east door"), "enter"]  # fmt: skip
        burst(app, keys)
        await until(pilot, lambda: app.screen is screen and annotations_of(store))
        (made,) = annotations_of(store)
        end = char_block(vp, vp.width // 2 + 3, vp.height // 2 - 1)
        assert (made.kind, made.label, made.text) == ("region", "text", "check the east door")
        assert (made.x0, made.y0, made.x1, made.y1) == (start[0], start[1], end[2], end[3])
        assert made.author == store.node_id
        # Nothing typed reached the screen beneath: no editor ("e"), no conflict view ("c"),
        # no alert ("r"), the map's mode unchanged ("b" is not typed, nor moved it).
        assert store.node_id not in world.alerts() and view.mode.value == "braille"
        assert "annotated" in status(app) and view.anchor is None and screen.picking is None
        assert len(view.highlights) == 1
        await pilot.press("3")
        table = screen.query_one(AnnotationList)
        assert table.row_count == 1 and "analyst (unverified)" in str(table.get_row_at(0)[3])


async def test_one_cell_with_enter_twice_and_esc_cancels_either_step() -> None:
    app, store = commander_app()  # holding command
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        view = screen.map_view
        await pilot.press("n", "enter")
        assert screen.picking == "annotate_corner" and view.anchor is not None
        assert "opposite corner" in status(app)
        await pilot.press("escape")  # at the second corner: nothing picked, nothing drawn
        assert screen.picking is None and view.anchor is None
        await pilot.press("n", "enter", "enter")
        assert isinstance(app.screen, AnnotationDialog)
        await pilot.press("escape")
        assert app.screen is screen and "nothing annotated" in status(app)
        assert annotations_of(store) == []

        await pilot.press("n", "right", "enter", "enter", "up", *typed("gas"), "enter")
        (cell,) = annotations_of(store)
        assert (cell.kind, cell.label, cell.text) == ("cell", "text", "gas")
        assert (cell.x0, cell.y0) == view.cursor
        # A text label needs a text: the dialog stays open and says so.
        await pilot.press("n", "enter", "enter", "down", "down", "enter")
        assert isinstance(app.screen, AnnotationDialog)
        await pilot.press("escape")


async def test_the_commander_needs_command_and_removes_from_its_list() -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    ids = team_content(store)
    app = ConsoleApp(ConsoleSession(store, None, role="commander"))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        await pilot.press("n")
        assert screen.picking is None and "assume command first" in status(app)
        await pilot.press("a", "n", "enter", "left", "enter", *typed("rubble"), "enter")
        assert [a.text for a in annotations_of(store)] == ["rubble"]
        await pilot.press("4")
        assert screen.query_one(TabbedContent).active == "annotations"
        table = screen.query_one(AnnotationList)
        assert table.has_focus and table.row_count == 1
        assert "hazard" in str(table.get_row_at(0)[0])
        await pilot.press("A", "delete")  # released: refused, kept
        assert "holding command can remove an annotation" in status(app)
        assert len(annotations_of(store)) == 1
        await pilot.press("a", "delete")
        assert annotations_of(store) == [] and table.row_count == 0
        assert "annotation removed" in status(app)
        await pilot.press("1", "delete")  # on the POIs, Delete still removes a POI
        pois = WorldModel(store).pois()
        assert ids["poi1"] not in pois or ids["poi2"] not in pois


async def test_the_analyst_sees_concurrent_versions_and_removes_them() -> None:
    app, store = analyst_app()
    other = FakeStore("cmdr-0001", "commander", "commander")
    WorldModel(other).set_info("commander", name="commander")
    for writer, label in ((store, "hazard"), (other, "blocked")):
        AnnotationService(writer.topic(o.ANNOTATIONS)).put(
            Annotation("a-1", "region", 20, 20, 30, 30, label, "", writer.node_id)
        )
    sync(other, store)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, AnalystScreen)
        await pilot.press("delete")  # not on the list: it is shown first, nothing removed
        assert screen.query_one(TabbedContent).active == "annotations"
        assert len(annotations_of(store)) == 2
        table = screen.query_one(AnnotationList)
        assert table.row_count == 2
        rows = [str(table.get_row_at(i)[0]) for i in range(2)]
        assert all("⚠" in r and "2 versions" in r for r in rows)
        assert {str(table.get_row_at(i)[3]) for i in range(2)} == {
            "analyst (unverified)",
            "commander (unverified)",
        }
        assert len(screen.map_view.highlights) == 2  # both drawn
        await pilot.press("enter")  # Enter on one: the map, the cursor on it
        assert screen.query_one(TabbedContent).active == "map-tab"
        assert screen.map_view.cursor == (25, 25)
        await pilot.press("3", "delete")
        assert annotations_of(store) == [] and table.row_count == 0
        assert "its 2 versions" in status(app)


async def test_every_roles_map_draws_annotations_and_lists_the_keys() -> None:
    store = FakeStore("op-0002", "operator 2", "operator")
    team_content(store)
    AnnotationService(store.topic(o.ANNOTATIONS)).put(
        Annotation("a-9", "cell", 40, 30, 40, 30, "hazard", "", "analyst-01")
    )
    app = ConsoleApp(ConsoleSession(store, None, role="operator", robot="surveyor"))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, OperatorScreen)
        view = screen.map_view
        vp = view.viewport()
        at = cell_to_char(vp, 40, 30)
        assert at is not None and len(view.highlights) == 1
        line = view.render().split("\n")[at[1]]
        assert str(line.get_style_at_offset(CONSOLE, at[0]).bgcolor.name) == RED  # type: ignore[union-attr]
        assert not hasattr(screen, "action_annotate")  # no annotate key for an operator
    for role_screen in (AnalystScreen, CommanderScreen):
        keys = {a.key: a.action for a in role_screen.ACTIONS}
        assert keys["n"] == "annotate"
    app, _ = analyst_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        await pilot.press("question_mark")
        shown = help_shown(app)
        assert shown is not None
        assert ("n", "Annotate the map: a cell or region: hazard, blocked, text") in shown.keys
