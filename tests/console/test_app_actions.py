"""Headless pilot tests of the console's actions not covered by test_app.py: the commander's
Release command and Stored Objects tab (resolving a conflict there), the conflict view's merge
path (commander and analyst), the analyst's Map tab, the map's pan / follow / fit keys, and the
command palette running an action of each role. Each asserts the record written to the store
and what the screen shows. In-memory stores (tests/console/fakes.py): fast and deterministic."""

from __future__ import annotations

from textual.widgets import Checkbox, Input, TabbedContent, TextArea

from tests.console.fakes import FakeStore, fixed_clock, sync, team_content
from tests.console.test_app import SIZE, status, type_text, until
from wm_console.app import ConsoleApp
from wm_console.rendering.grid import world_to_cell
from wm_console.roles import AnalystScreen, CommanderScreen, OperatorScreen
from wm_console.screens.objects import ConflictView
from wm_console.services import ConsoleSession, StoredObject
from wm_console.widgets.mapview import MapView
from wm_console.widgets.tables import ObjectsTable
from wmds.core.record import Entry
from wmds.services import ontology as o
from wmds.services.world import WorldModel


def conflicted(role: str) -> tuple[ConsoleSession, FakeStore, StoredObject]:
    """A session of `role` (commander or analyst) over a store holding an object edited
    concurrently: the analyst's notes "leaking", the commander's title "blue barrel"."""
    commander = FakeStore("cmdr-0001", "commander", "commander")
    analyst = FakeStore("anlst-0001", "analyst", "analyst")
    ids = team_content(commander)
    cs = ConsoleSession(commander, None, role="commander")
    with fixed_clock():
        cs.world.assume_command("commander")
        obj = cs.store_object_from_snapshot(ids["shot"], "barrel", notes="blue")
        WorldModel(analyst).set_info("analyst", name="analyst")  # as its console publishes
        sync(commander, analyst)
        ans = ConsoleSession(analyst, None, role="analyst")
        ans.update_object(obj.object_id, notes="leaking")
        cs.update_object(obj.object_id, title="blue barrel")
        sync(commander, analyst)
        sync(analyst, commander)
    session, store = (cs, commander) if role == "commander" else (ans, analyst)
    held = session.object(obj.object_id)
    assert held is not None and held.conflict and len(held.versions) == 2
    return session, store, held


def object_entry(store: FakeStore, object_id: str) -> Entry:
    entry = store.topic(o.OBJECTS).get(o.object_key(object_id))
    assert entry is not None
    return entry


def row_title(table: ObjectsTable) -> str:
    return str(table.get_row_at(0)[0])


async def test_commander_releases_command_by_key_and_palette() -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    team_content(store)
    world = WorldModel(store)
    app = ConsoleApp(ConsoleSession(store, None, role="commander"))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        identity = app.screen.query_one("#identity")

        await pilot.press("a")
        holder = world.command_holder()
        assert holder is not None and holder.holder == store.node_id
        assert "COMMAND HELD" in str(identity.render())

        await pilot.press("A")
        holder = world.command_holder()
        assert holder is not None and (holder.holder, holder.holder_name) == ("", "")
        assert "command released" in status(app)
        assert "a: assume command" in str(identity.render())
        await pilot.press("o")  # the commander's actions are refused again
        assert "assume command first (nobody holds it)" in status(app)
        assert world.operation() is None

        await pilot.press("a")
        assert world.command_holder().holder == store.node_id  # type: ignore[union-attr]
        await pilot.press("ctrl+p")
        await type_text(pilot, "Release command")
        await pilot.pause(0.3)
        await pilot.press("enter")
        await until(pilot, lambda: world.command_holder().holder == "")  # type: ignore[union-attr]
        assert isinstance(app.screen, CommanderScreen)
        assert "command released" in status(app)
        assert "a: assume command" in str(identity.render())


async def test_commander_objects_tab_resolves_a_conflict_by_merging() -> None:
    session, store, obj = conflicted("commander")
    app = ConsoleApp(session)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        await pilot.press("3")
        assert app.screen.query_one(TabbedContent).active == "objects"
        table = app.screen.query_one(ObjectsTable)
        assert table.has_focus and table.row_count == 1
        assert "⚠ blue barrel (2 versions)" in row_title(table)

        await pilot.press("c")
        view = app.screen
        assert isinstance(view, ConflictView)
        authors = {v.author_name for v in view.obj.versions}
        assert authors == {"commander", "analyst"}
        heads = " ".join(str(s.render()) for s in view.query(".version Static"))
        assert "by commander" in heads and "by analyst" in heads and "leaking" in heads
        notes = view.query_one("#merge-notes", TextArea)
        assert set(notes.text.splitlines()) == {"blue", "leaking"}  # a first merge: both notes
        assert view.query_one("#merge-title", Input).value == "blue barrel"
        notes.text = "leaking blue barrel\nchecked by commander"
        await pilot.press("ctrl+s")
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        assert "conflict resolved" in status(app)

        entry = object_entry(store, obj.object_id)
        assert len(entry.versions) == 1  # one version supersedes both
        resolved = session.object(obj.object_id)
        assert resolved is not None and not resolved.conflict
        assert resolved.title == "blue barrel"  # the commander's edit
        assert resolved.notes == "leaking blue barrel\nchecked by commander"  # the analyst's
        assert resolved.edited_by == store.node_id
        await until(pilot, lambda: row_title(table) == "blue barrel")
        assert "leaking" in str(table.get_row_at(0)[2])

        await pilot.press("c")  # nothing left to resolve: said, no screen
        assert isinstance(app.screen, CommanderScreen)


async def test_analyst_merges_from_the_palette_with_the_button() -> None:
    session, store, obj = conflicted("analyst")
    app = ConsoleApp(session)
    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, AnalystScreen)
        table = app.screen.query_one(ObjectsTable)
        assert "(2 versions)" in row_title(table)
        await pilot.press("ctrl+p")
        await type_text(pilot, "Resolve conflict")
        await pilot.pause(0.3)
        await pilot.press("enter")
        await until(pilot, lambda: isinstance(app.screen, ConflictView))
        view = app.screen
        assert isinstance(view, ConflictView)
        view.query_one("#merge-title", Input).value = "solvent drum"
        view.query_one("#merge-hazard", Checkbox).value = True
        await pilot.click("#merge")
        await pilot.pause()
        assert isinstance(app.screen, AnalystScreen)

        assert len(object_entry(store, obj.object_id).versions) == 1
        resolved = session.object(obj.object_id)
        assert resolved is not None and not resolved.conflict
        assert (resolved.title, resolved.hazard) == ("solvent drum", True)
        assert set(resolved.notes.splitlines()) == {"blue", "leaking"}  # both edits kept
        assert resolved.edited_by == store.node_id
        await until(pilot, lambda: row_title(table) == "solvent drum")
        assert "HAZARD" in str(table.get_row_at(0)[1])


async def test_analyst_map_tab_position_and_map_keys() -> None:
    store = FakeStore("anlst-0001", "analyst", "analyst")
    team_content(store)
    app = ConsoleApp(ConsoleSession(store, None, role="analyst"))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, AnalystScreen)
        tabs = app.screen.query_one(TabbedContent)
        assert tabs.active == "objects"
        await pilot.press("2")
        assert tabs.active == "map-tab"
        view = app.screen.query_one(MapView)
        await pilot.pause()
        assert view.has_focus and view.has_map and view.size.width > 0
        vp = view.viewport()
        fitted = view.center
        assert fitted is not None

        await pilot.press("L")  # pan east 4 characters
        assert view.center == (fitted[0] + 4 * vp.cell_w, fitted[1])
        await pilot.press("H", "H")  # west
        assert view.center == (fitted[0] - 4 * vp.cell_w, fitted[1])
        await pilot.press("K")  # north: up the map, larger y
        assert view.center == (fitted[0] - 4 * vp.cell_w, fitted[1] + 2 * vp.cell_h)
        await pilot.press("J", "J", "shift+right")
        assert view.center == (fitted[0], fitted[1] - 2 * vp.cell_h)
        await pilot.press("0")  # fit the whole map again (recomputed at the next render)
        await pilot.pause()
        assert view.center == fitted and view.follow is None

        await pilot.press("f")
        assert view.follow == "mapper-01"
        mapper = next(m for m in view.markers if m.key == "mapper-01")
        assert view.center == world_to_cell(view.grid, mapper.x, mapper.y)
        await pilot.press("f")
        assert view.follow == "surveyor-01"
        await pilot.press("K")  # panning stops following
        assert view.follow is None
        await pilot.press("f")
        assert view.follow == "mapper-01"  # not following: the first robot
        await pilot.press("0")  # fitting stops following too
        await pilot.pause()
        assert view.follow is None and view.center == fitted

        await pilot.press("1")
        assert tabs.active == "objects" and app.screen.query_one(ObjectsTable).has_focus
        await pilot.press("u")  # the pick switches to the map
        assert tabs.active == "map-tab" and view.has_focus
        assert "Update Position" in status(app)
        await pilot.press("enter")
        x, y = view.cursor_world
        location = WorldModel(store).location(store.node_id)
        assert location is not None and location.source == "manual"
        assert (location.x, location.y) == (x, y)
        assert "position updated" in status(app)

        await pilot.press("ctrl+p")  # the palette switches tabs too
        await type_text(pilot, "Stored objects")
        await pilot.pause(0.3)
        await pilot.press("enter")
        await until(pilot, lambda: tabs.active == "objects")


async def test_operator_palette_takes_a_snapshot() -> None:
    store = FakeStore("op-0002", "operator 2", "operator")
    team_content(store)
    session = ConsoleSession(store, None, role="operator", robot="surveyor")
    app = ConsoleApp(session)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, OperatorScreen)
        await pilot.press("ctrl+p")
        await type_text(pilot, "Take snapshot")
        await pilot.pause(0.3)
        await pilot.press("enter")
        world = WorldModel(store)
        await until(pilot, lambda: world.command("surveyor-01") is not None)
        command = world.command("surveyor-01")
        assert command is not None and command.kind == "snapshot"
        assert "snapshot" in status(app)
