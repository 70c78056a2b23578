"""Issue 11 at the console: an edit saved from what the editor showed keeps an edit made
meanwhile, on every console, and says so; a conflict view resolves exactly the versions it
showed and keeps (and names) a version that arrived while it was open. Two real nodes on a
private group, two `ConsoleApp`s driven by their keys."""

from __future__ import annotations

from textual.widgets import Checkbox, Input, TextArea

from tests.aio.conftest import MakeNode
from tests.console.test_app import SIZE, picture, status, until
from wm_console.app import ConsoleApp
from wm_console.roles import AnalystScreen, CommanderScreen
from wm_console.screens.objects import ConflictView, ObjectEditor
from wm_console.services import ConsoleSession
from wm_console.widgets.tables import ObjectsTable
from wmds.aio import Node
from wmds.services.snapshots import SnapshotStore


async def sessions(make_node: MakeNode) -> tuple[Node, ConsoleSession, ConsoleSession]:
    """The commander's node and session, and the analyst's session, on one private group."""
    commander_node = await make_node("commander", role="commander")
    analyst_node = await make_node("analyst", role="analyst")
    commander = ConsoleSession(commander_node, commander_node, role="commander", peer_poll=0.2)
    analyst = ConsoleSession(analyst_node, analyst_node, role="analyst", peer_poll=0.2)
    return commander_node, commander, analyst


async def test_an_edit_made_while_the_editor_was_open_is_kept_on_every_console(
    make_node: MakeNode,
) -> None:
    commander_node, commander, analyst = await sessions(make_node)
    commander_app, analyst_app = ConsoleApp(commander), ConsoleApp(analyst)
    async with commander_app.run_test(size=SIZE) as cp, analyst_app.run_test(size=SIZE) as ap:
        commander.assume_command()
        shot = SnapshotStore(commander_node).store(picture(), x=5.0, y=6.0, heading=0.0)
        stored = commander.store_object_from_snapshot(shot.snapshot_id, "barrel", notes="blue")
        oid = stored.object_id
        analyst_table = analyst_app.screen.query_one(ObjectsTable)
        await until(ap, lambda: analyst_table.row_count == 1)

        # The analyst opens the object in the editor ...
        await ap.press("enter")
        assert isinstance(analyst_app.screen, ObjectEditor)
        analyst_editor = analyst_app.screen

        # ... meanwhile the commander edits the same object and saves ...
        await cp.press("3")
        commander_table = commander_app.screen.query_one(ObjectsTable)
        await until(cp, lambda: commander_table.row_count == 1)
        await cp.press("enter")
        assert isinstance(commander_app.screen, ObjectEditor)
        commander_app.screen.query_one("#title", Input).value = "blue barrel"
        await cp.press("ctrl+s")
        await cp.pause()
        assert isinstance(commander_app.screen, CommanderScreen)
        assert "saved “blue barrel”" in status(commander_app)
        # (the commander's edit reaches the analyst's node)
        await until(
            ap, lambda: (obj := analyst.object(oid)) is not None and obj.title == "blue barrel"
        )

        # ... then the analyst, whose editor still shows the old version, saves.
        assert analyst_app.screen is analyst_editor
        analyst_editor.query_one("#notes", TextArea).text = "leaking, smells of fuel"
        analyst_editor.query_one("#hazard", Checkbox).value = True
        await ap.press("ctrl+s")
        await ap.pause()
        assert isinstance(analyst_app.screen, AnalystScreen)
        said = status(analyst_app)
        assert said == (
            "saved; commander (unverified) changed it meanwhile: 2 versions, press c to compare"
        )

        # Both edits are kept, on both consoles, and shown as a conflict.
        def both_kept(session: ConsoleSession) -> bool:
            obj = session.object(oid)
            return obj is not None and obj.conflict and len(obj.versions) == 2

        await until(ap, lambda: both_kept(analyst))
        await until(cp, lambda: both_kept(commander), timeout=5)
        await until(cp, lambda: "2 versions" in str(commander_table.get_row_at(0)[0]))
        await until(ap, lambda: "2 versions" in str(analyst_table.get_row_at(0)[0]))
        versions = {
            (v.author_name, v.title, v.notes, v.hazard) for v in analyst.object(oid).versions
        }  # type: ignore[union-attr]
        assert versions == {
            ("commander", "blue barrel", "blue", False),
            ("analyst", "barrel", "leaking, smells of fuel", True),  # its form, as it was read
        }

        # "press c to compare": the object is selected, c opens both versions.
        await ap.press("c")
        assert isinstance(analyst_app.screen, ConflictView)
        assert len(analyst_app.screen.obj.versions) == 2


async def test_a_conflict_view_keeps_a_version_that_arrived_while_it_was_open(
    make_node: MakeNode,
) -> None:
    commander_node, commander, analyst = await sessions(make_node)
    app = ConsoleApp(analyst)
    async with commander, app.run_test(size=SIZE) as pilot:  # the commander publishes its name
        commander.assume_command()
        shot = SnapshotStore(commander_node).store(picture(), x=5.0, y=6.0, heading=0.0)
        oid = commander.store_object_from_snapshot(shot.snapshot_id, "crate").object_id
        await until(pilot, lambda: analyst.object(oid) is not None)
        read_c, read_a = commander.object(oid), analyst.object(oid)
        assert read_c is not None and read_a is not None
        commander.update_object(oid, title="crate C", context=read_c.context)
        analyst.update_object(oid, title="crate A", context=read_a.context)

        def versions(session: ConsoleSession) -> int:
            obj = session.object(oid)
            return 0 if obj is None else len(obj.versions)

        await until(pilot, lambda: versions(analyst) == 2 and versions(commander) == 2)
        await pilot.press("c")
        view = app.screen
        assert isinstance(view, ConflictView) and len(view.obj.versions) == 2
        arrived = view.query_one("#conflict-arrived")
        assert not arrived.display

        # While the analyst looks, the commander saves a third version, from his old read.
        third = commander.update_object(oid, title="crate, checked", context=read_c.context)
        assert third.written and len(third.versions) == 3
        await until(pilot, lambda: third.written in {v.dot for v in analyst.object(oid).versions})  # type: ignore[union-attr]
        await until(pilot, lambda: arrived.display)
        assert "commander (unverified) changed it after this view opened" in str(arrived.render())

        keep = next(i for i, v in enumerate(view.obj.versions) if v.title == "crate A")
        await pilot.press(str(keep + 1))
        await pilot.pause()
        assert isinstance(app.screen, AnalystScreen)
        # The two versions shown are one now; the commander's third version is kept beside it.
        now = analyst.object(oid)
        assert now is not None and len(now.versions) == 2
        assert {v.title for v in now.versions} == {"crate A", "crate, checked"}
        assert "crate C" not in {v.title for v in now.versions}
        assert third.written in {v.dot for v in now.versions}
        assert status(app) == (
            "saved; commander (unverified) changed it meanwhile: 2 versions, press c to compare"
        )
