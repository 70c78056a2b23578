"""Feedback where the person looks, and input where it is meant (issue 14, points 1 and 5, and
the explore key of point 6), through headless pilots:

- keys typed right after the key that opens a dialog land in the dialog's field, never on the
  screen beneath as hotkeys, also when the keys arrive all at once and the dialog is slow to
  mount under load (the label "corridor east" typed right after Enter);
- Esc in the POI label dialog ends the pick; the object editor opens on the title;
- the robot panel says the last command and what the robot's ack says (waiting, accepted, in
  progress, done, failed, refused with the reason in red) and the teleop velocity; the status
  line says "sent, waiting" and then the ack, never "going"; it does not keep a stale
  "alert started" once the alert is cleared;
- ``e`` sends the real mapper exploring, space stops it, and it stays stopped;
- the role's tables agree: every action of the help and palette has its key bound.

In-memory stores (tests/console/fakes.py), except the explore test (a real mapper runner on
real nodes on 127.0.0.1)."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Iterable
from typing import Any

import pytest
from textual import events
from textual.app import App, ComposeResult
from textual.widgets import Input

from tests.aio.conftest import MakeNode
from tests.console.fakes import FakeStore, asking, help_shown, prompt_field, sync, team_content
from tests.console.test_app import status, until
from wm_console.app import ConsoleApp
from wm_console.roles import AnalystScreen, CommanderScreen, OperatorScreen, RoleScreen
from wm_console.screens.objects import ObjectEditor
from wm_console.screens.snapshot import SnapshotViewer
from wm_console.services import (
    PERMISSIONS,
    CommandView,
    ConsoleSession,
    NodesChanged,
    Pose,
    RobotView,
)
from wm_console.services.models import AckView
from wm_console.widgets.events import WorldChanged
from wm_console.widgets.robot import RobotPanel
from wm_console.widgets.status import StatusLine
from wm_console.widgets.tables import PoiList
from wm_robots.agent import MapperMode
from wm_robots.runner import MapperRunner
from wm_robots.world import load_world
from wmds.services.world import WorldModel

SIZE = (100, 30)


def typed(text: str) -> list[str]:
    return ["space" if c == " " else c for c in text]


def burst(app: App[Any], keys: Iterable[str]) -> None:
    """Hand the app every key at once, as a terminal does when the console is busy: none of
    them waits for the previous one to be handled."""
    for key in keys:
        char = " " if key == "space" else (key if len(key) == 1 else None)
        app.post_message(events.Key(key, char))


def commander_app() -> tuple[ConsoleApp, FakeStore]:
    store = FakeStore("cmdr-0001", "commander", "commander")
    team_content(store)
    session = ConsoleSession(store, None, role="commander")
    session.assume_command()
    return ConsoleApp(session), store


def operator_app() -> tuple[ConsoleApp, FakeStore, dict[str, str]]:
    store = FakeStore("op-0002", "operator 2", "operator")
    ids = team_content(store)
    return ConsoleApp(ConsoleSession(store, None, role="operator", robot="surveyor")), store, ids


def kind(app: App[Any]) -> str:
    return app.screen.query_one(StatusLine).kind


def said(screen: RoleScreen) -> str:
    """The status line of `screen` (also while a dialog is over it)."""
    return screen.query_one(StatusLine).message


def field(app: App[Any]) -> str:
    """The text of the question asked (the prompt panel), else of the screen's first field."""
    if asking(app) is not None:
        return str(prompt_field(app).value)
    return app.screen.query_one(Input).value


# -- input goes where it is meant ------------------------------------------------------------


@pytest.mark.parametrize("how", ["press", "burst", "loaded"])
async def test_a_label_typed_right_after_enter_lands_in_the_dialog(
    how: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    app, store = commander_app()
    world = WorldModel(store)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        await pilot.press("p", "right", "right")
        point = screen.map_view.cursor_world
        keys = ["enter", *typed("corridor east")]
        if how == "press":
            await pilot.press(*keys)  # no pause between the keys
        else:
            if how == "loaded":  # the screen is busy: the keys wait behind its work
                handle = CommanderScreen.world_changed

                def busy(self: CommanderScreen, notice: Any) -> None:
                    time.sleep(0.05)
                    handle(self, notice)

                monkeypatch.setattr(CommanderScreen, "world_changed", busy)
                for _ in range(10):
                    screen.post_message(WorldChanged(NodesChanged()))
            burst(app, keys)
        await until(pilot, lambda: asking(app) == "poi-label" and field(app))
        await pilot.pause(0.2)
        assert field(app) == "corridor east"
        operation = world.operation()
        assert operation is None or not operation.running  # "o" did not start it
        assert set(world.alerts()) == {"op-1"}  # "r" raised no alert of this console's
        assert screen.map_view.mode.value == "braille"  # nor did any map key act
        await pilot.press("enter")
        await until(pilot, lambda: asking(app) is None)
        (poi,) = (p for p in world.pois().values() if p.label not in ("door", "stairs"))
        assert poi.label == "corridor east" and (poi.x, poi.y) == pytest.approx(point)
        assert "designated" in status(app)


async def test_a_reason_typed_right_after_r_lands_in_the_alert_dialog() -> None:
    app, store = commander_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        burst(app, ["r", *typed("smoke, no sight"), "enter"])
        await until(pilot, lambda: store.node_id in WorldModel(store).alerts())
        assert WorldModel(store).alerts()[store.node_id].reason == "smoke, no sight"
        assert isinstance(app.screen, CommanderScreen)
        operation = WorldModel(store).operation()
        assert operation is None or not operation.running


async def test_a_title_typed_right_after_m_lands_in_the_object_editor() -> None:
    app, store = commander_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        await pilot.press("2", "v")
        assert isinstance(app.screen, SnapshotViewer)
        burst(app, ["m", *typed("barrel")])
        await until(pilot, lambda: isinstance(app.screen, ObjectEditor) and field(app))
        await pilot.pause(0.2)
        editor = app.screen
        assert isinstance(editor, ObjectEditor)
        assert editor.query_one("#title", Input).value == "barrel"
        assert editor.focused is editor.query_one("#title")
        assert WorldModel(store).operation() is None  # "a", "r", "e", "l" did nothing beneath


async def test_keys_typed_right_after_a_dialog_answers_go_to_the_screen_beneath() -> None:
    app, store = commander_app()
    world = WorldModel(store)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        burst(app, ["p", "enter", *typed("gate"), "enter", "o"])  # "o": Start Operation
        await until(pilot, lambda: (op := world.operation()) is not None and op.running)
        await until(pilot, lambda: len(world.pois()) == 3)
        labels = {p.label for p in world.pois().values()}
        assert labels == {"door", "stairs", "gate"}  # not "gateo": Enter ended the label
        burst(app, ["p", "enter", "escape", "p"])  # Esc, then a new pick at once
        await until(pilot, lambda: screen.picking == "poi" and app.screen is screen)
        await pilot.pause(0.2)
        assert said(screen).startswith("Designate POI: move")


async def test_keys_that_move_the_focus_act_before_the_next_key() -> None:
    app, store, ids = operator_app()
    world = WorldModel(store)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, OperatorScreen)
        # Tab onto the POI list, Down, then "i": the pick puts the focus back on the map
        # before Enter is read (Enter on the list would send the robot to a POI instead)
        burst(app, ["tab", "down", "i", "enter", "9", "0", "enter"])
        await until(pilot, lambda: world.command(ids["surveyor"]) is not None)
        command = world.command(ids["surveyor"])
        assert command is not None and command.kind == "initial_pose"
        assert command.heading == pytest.approx(math.pi / 2)
        assert isinstance(app.screen, OperatorScreen)
        assert status(app) == "initial pose: sent, waiting for surveyor"


async def test_viewers_open_at_once_and_read_their_image_after() -> None:
    app, _ = commander_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        await pilot.press("2")
        burst(app, ["v", "escape", "v", "escape", "v"])  # closed before the image is read
        await until(pilot, lambda: isinstance(app.screen, SnapshotViewer))
        viewer = app.screen
        await until(pilot, lambda: viewer.query_one("#snapshot-image").image is not None)
        await pilot.press("escape")
        await pilot.pause(0.2)
        assert isinstance(app.screen, CommanderScreen) and app.is_running


async def test_esc_in_the_poi_label_dialog_ends_the_pick() -> None:
    app, _ = commander_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        await pilot.press("p")
        assert screen.picking == "poi" and "move the cursor" in said(screen)
        await pilot.press("enter")
        assert asking(app) == "poi-label"
        assert "type its label" in said(screen)  # the pick prompt is gone with the pick
        await pilot.press("escape")
        await pilot.pause(0.1)
        assert asking(app) is None and screen.picking is None
        assert said(screen) == "no POI designated (Esc)"
        await pilot.press("p")
        await pilot.pause(0.2)
        assert screen.picking == "poi" and said(screen).startswith("Designate POI: move")
        await pilot.press("escape")
        assert screen.picking is None and said(screen) == "cancelled: nothing picked"

        # a dialog's answer handled after the next pick began says nothing over its prompt
        await pilot.press("p", "enter")
        assert asking(app) == "poi-label"
        screen.start_pick("poi")  # another pick began before the answer came
        screen.prompt.cancel()
        await pilot.pause(0.2)
        assert screen.picking == "poi" and said(screen).startswith("Designate POI: move")


async def test_the_object_editor_opens_on_the_title_for_new_and_existing_objects() -> None:
    app, _ = commander_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        await pilot.press("2", "m")  # a new object from the selected snapshot
        editor = app.screen
        assert isinstance(editor, ObjectEditor) and editor.creating
        await pilot.pause(0.2)
        assert editor.focused is editor.query_one("#title")
        editor.query_one("#title", Input).value = "barrel"
        await pilot.press("ctrl+s")
        await until(pilot, lambda: isinstance(app.screen, CommanderScreen))
        await pilot.press("3", "enter")  # the existing object
        editor = app.screen
        assert isinstance(editor, ObjectEditor) and not editor.creating
        await pilot.pause(0.2)
        assert editor.focused is editor.query_one("#title")
        await until(pilot, lambda: editor.query_one("#editor-image").image is not None)


# -- the robot panel and the status line -----------------------------------------------------


class PanelApp(App[None]):
    def compose(self) -> ComposeResult:
        yield RobotPanel("surveyor", id="robot")


def robot(command: str | None = "goto_poi", ack: AckView | None = None) -> RobotView:
    return RobotView(
        node_id="surveyor-01", name="surveyor", kind="surveyor",
        pose=Pose(8.0, 5.0, 0.0), mode="navigating", message="on the way",
        goal=Pose(9.5, 6.0), goal_poi="poi-2", path_progress=0.4,
        command=CommandView("cmd-1", command, "poi-2") if command else None, ack=ack,
    )  # fmt: skip


async def test_the_robot_panel_says_the_last_command_and_the_robots_answer() -> None:
    app = PanelApp()
    async with app.run_test(size=(60, 12)) as pilot:
        panel = app.query_one(RobotPanel)
        assert panel.plain == "surveyor: not heard yet"
        numbers = {"poi-2": 2}
        cases = [
            (None, "▸ go to POI 2: sent, waiting for the robot"),
            (AckView("cmd-0", "done"), "▸ go to POI 2: sent, waiting for the robot"),  # older
            (
                AckView("cmd-1", "accepted", "planned: 9 m"),
                "▸ go to POI 2: accepted (planned: 9 m)",
            ),
            (AckView("cmd-1", "in_progress", "", 0.4), "▸ go to POI 2: in progress 40%"),
            (AckView("cmd-1", "done", "arrived", 1.0), "▸ go to POI 2: done (arrived)"),
            (AckView("cmd-1", "failed", "blocked"), "▸ go to POI 2: failed\nblocked"),
            (AckView("cmd-1", "refused", "no path"), "▸ go to POI 2: refused\nno path"),
        ]
        for ack, shown in cases:
            panel.show(robot(ack=ack), numbers)
            assert panel.plain == (
                "surveyor surveyor navigating\n(8.0, 5.0) 0°  goal 40%\non the way\n" + shown
            ), ack
        reason = panel.lines[-1]
        assert "red" in str(reason.style) and "red" in str(panel.lines[-2].spans[-1].style)
        assert "going" not in panel.plain
        panel.show_velocity(0.3, -0.6, True)
        assert panel.plain.endswith("no path\nteleop v=+0.3 m/s w=-0.6 rad/s")
        panel.show_velocity(0.0, 0.0, False)
        assert "teleop" not in panel.plain
        panel.show(robot(command="explore", ack=AckView("cmd-1", "in_progress", "exploring")))
        assert panel.plain.endswith("▸ explore: in progress (exploring)")
        await pilot.pause()


async def test_a_refused_command_is_never_shown_as_going() -> None:
    app, store, ids = operator_app()
    world = WorldModel(store)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, OperatorScreen)
        pois = screen.query_one(PoiList)
        await until(pilot, lambda: pois.row_count == 2)
        pois.move_cursor(row=pois.keys.index(ids["poi1"]))
        await pilot.press("g")
        assert status(app) == "go to POI 1: sent, waiting for surveyor" and kind(app) == "info"
        panel = screen.query_one(RobotPanel)
        assert "go to POI 1: sent, waiting for the robot" in panel.plain
        command = world.command(ids["surveyor"])
        assert command is not None and command.kind == "goto_poi"

        reason = "the mapper does not navigate to POIs: send the surveyor"  # as the robot says
        world.ack(command.id, "refused", reason=reason, robot=ids["surveyor"])
        await until(pilot, lambda: "REFUSED" in status(app))
        assert status(app) == f"surveyor: go to POI 1 REFUSED: {reason}"
        assert kind(app) == "error"
        assert "go to POI 1: refused" in panel.plain and reason in panel.plain
        assert "going" not in status(app) + panel.plain

        await pilot.press("w", "w")
        assert panel.plain.endswith("teleop v=+0.2 m/s w=+0.0 rad/s")
        await pilot.press("space")
        assert not panel.driving and "teleop" not in panel.plain
        assert status(app) == "stop: sent, waiting for surveyor"
        stop = world.command(ids["surveyor"])
        assert stop is not None and stop.kind == "stop"
        world.ack(stop.id, "done", reason="stopped", robot=ids["surveyor"])
        await until(pilot, lambda: status(app) == "surveyor: stop done: stopped")
        assert kind(app) == "ok" and "stop: done (stopped)" in panel.plain


async def test_the_status_line_drops_alert_started_once_the_alert_is_cleared() -> None:
    app, store, _ = operator_app()
    commander = FakeStore("cmdr-0001", "commander", "commander")
    team_content(commander)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        await pilot.press("r", *typed("smoke"), "enter")
        assert status(app) == "alert started: smoke"
        sync(store, commander)
        cleared = ConsoleSession(commander, None, role="commander")
        cleared.assume_command()
        assert store.node_id in cleared.clear_all_alerts()
        sync(commander, store)
        await until(pilot, lambda: "cleared" in status(app))
        assert status(app) == "your alert was cleared by commander (unverified)"

        await pilot.press("r", *typed("lost sight"), "enter")
        assert status(app) == "alert started: lost sight"
        await pilot.press("R")
        await pilot.pause(0.2)
        assert status(app) == "your alert is cleared"
        await pilot.press("r", *typed("smoke again"), "enter", "u")
        await pilot.pause(0.2)  # another message since: a later clear does not replace it
        sync(store, commander)
        cleared.clear_all_alerts()
        sync(commander, store)
        await pilot.pause(0.3)
        assert status(app).startswith("Update Position")


# -- explore -------------------------------------------------------------------------------


async def test_e_sends_the_mapper_exploring_and_space_stops_it(make_node: MakeNode) -> None:
    mapper_node = await make_node("mapper", role="robot")
    mapper = MapperRunner(mapper_node, load_world(), seed=3)
    node = await make_node("operator 1", role="operator")
    app = ConsoleApp(ConsoleSession(node, node, role="operator", robot="mapper"))
    stop = asyncio.Event()
    await mapper.start()
    task = asyncio.create_task(mapper.run(stop))
    try:
        async with app.run_test(size=SIZE) as pilot:
            screen = app.screen
            assert isinstance(screen, OperatorScreen)
            panel = screen.query_one(RobotPanel)
            await until(pilot, lambda: panel.robot is not None and panel.robot.mode, 10)
            assert mapper.agent.mode is MapperMode.TELEOP  # started without --explore

            await pilot.press("e")  # "sent, waiting" until the ack, which may be back already
            assert status(app).startswith(("explore: sent, waiting for mapper", "mapper: explore"))
            await until(pilot, lambda: status(app).startswith("mapper: explore "), 5)
            assert status(app) in (
                "mapper: explore accepted: exploring",
                "mapper: explore in progress: exploring",
            )
            assert mapper.agent.mode is MapperMode.EXPLORE
            await until(pilot, lambda: "exploring" in panel.plain.splitlines()[0], 5)

            await pilot.press("space")
            await until(pilot, lambda: status(app) == "mapper: stop done: stopped", 5)
            assert mapper.agent.mode is MapperMode.STOPPED
            await until(pilot, lambda: panel.plain.startswith("mapper mapper stopped"), 5)
            await pilot.pause(1.5)  # once stopped it stays stopped
            assert mapper.agent.mode is MapperMode.STOPPED
            assert "stop: done (stopped)" in panel.plain

            await pilot.press("e")
            await until(pilot, lambda: mapper.agent.mode is MapperMode.EXPLORE, 5)
    finally:
        stop.set()
        await task
        await mapper.close()


# -- the role's tables agree -----------------------------------------------------------------


def bindings(screen: type[RoleScreen]) -> dict[str, set[str]]:
    """Every key bound on `screen` (its classes' BINDINGS) -> the actions it runs."""
    found: dict[str, set[str]] = {}
    for cls in reversed(screen.__mro__[: screen.__mro__.index(RoleScreen) + 1]):
        for binding in cls.__dict__.get("BINDINGS", []):
            for key in binding.key.split(","):
                found.setdefault(key.strip(), set()).add(binding.action)
    return found


KEY_NAMES = {
    "?": "question_mark", "F1": "f1", "Delete": "delete", "Enter": "enter", "Space": "space",
}  # fmt: skip


@pytest.mark.parametrize("screen", [CommanderScreen, OperatorScreen, AnalystScreen])
def test_every_action_of_the_help_and_palette_has_its_key_bound(screen: type[RoleScreen]) -> None:
    bound = bindings(screen)
    for action in screen.ACTIONS:
        keys = [KEY_NAMES.get(k.strip(), k.strip()) for k in action.key.split("/")]
        ran = {a for k in keys for a in bound.get(k, set())}
        assert action.action in ran or "choose" in ran, (screen, action)
    common = {"update_position", "start_alert", "clear_alert", "help", "cancel", "choose"}
    named = {a.action for a in screen.ACTIONS} | common | {"app.focus_next", "app.focus_previous"}
    for key, actions in bound.items():
        assert actions <= named, (screen, key, actions)


async def test_explore_is_in_the_operators_permissions_help_footer_and_palette() -> None:
    roles, needs_command, _ = PERMISSIONS["explore"]
    assert roles == frozenset({"operator"}) and not needs_command
    assert bindings(OperatorScreen)["e"] == {"explore"}
    app, _, _ = operator_app()
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        footer = "".join(str(widget.render()) for widget in app.screen.query("FooterKey"))
        assert "Explore" in footer
        await pilot.press("question_mark")
        help_screen = help_shown(app)
        assert help_screen is not None
        assert ("e", "Explore: the mapper explores until driven or stopped") in help_screen.keys
        await pilot.press("escape", "ctrl+p")
        await pilot.press(*typed("Explore"))
        await pilot.pause(0.3)
        await pilot.press("enter")
        await pilot.pause(0.2)
        assert status(app) == "explore: sent, waiting for surveyor"


async def test_a_question_keeps_the_keys_and_clicks_and_hands_back_what_follows_enter() -> None:
    """While the alert question is open: Tab and a click on the map leave the focus in its
    field and open nothing; the keys typed after Enter (in the same burst) go to the screen."""
    app, store = commander_app()
    world = WorldModel(store)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        view = screen.map_view
        await pilot.press("r")
        assert asking(app) == "alert-reason" and screen.focused is prompt_field(app)
        await pilot.press("tab", "s", "m")
        assert screen.focused is prompt_field(app) and field(app) == "sm"
        await pilot.click(view, offset=(3, 3))
        await pilot.pause(0.1)
        assert asking(app) == "alert-reason" and screen.focused is prompt_field(app)
        assert screen.picking is None
        assert len(app.screen_stack) == 1  # nothing opened (the map's cursor may move)
        burst(app, [*typed("oke"), "enter", "u"])
        await until(pilot, lambda: asking(app) is None and screen.picking == "position")
        alert = world.alerts().get("cmdr-0001")
        assert alert is not None and alert.active and alert.reason == "smoke"
        assert said(screen).startswith("Update Position: move the cursor")
        assert screen.focused is view  # the focus it had before the question
