"""Snapshot tests (pytest-textual-snapshot) of each role's main screen, the snapshot viewer,
the object editor and the conflict view, at 80x24 and 120x40; at 80x24 also the commander's
other lists (snapshots, stored objects), the help screen, and the commander's screen with
a TAK user and a POI proposed on TAK (brought in by a gateway). The data is deterministic: fake
stores with fixed node ids and a pinned clock (tests/console/fakes.py): a team of six (this
console and five others), one of them with an alert raised and its reason. Regenerate with
``pytest tests/console/test_snapshots.py --snapshot-update`` after a deliberate change."""

from __future__ import annotations

from typing import Any

import pytest
from textual.pilot import Pilot

from tests.console.fakes import FakeStore, fixed_clock, sync, team_content
from wm_console.app import ConsoleApp
from wm_console.services import ConsoleSession
from wmds.services import ontology as o
from wmds.services.world import WorldModel

SIZES = [(80, 24), (120, 40)]


def app_for(role: str, *, with_object: bool = False, conflict: bool = False) -> ConsoleApp:
    store = FakeStore(f"{role}-0001", role, role)
    ids = team_content(store)
    robot = "surveyor" if role == "operator" else None
    session = ConsoleSession(store, None, role=role, robot=robot)  # type: ignore[arg-type]
    if role == "operator":  # the robot panel shows the last command and the robot's refusal
        with fixed_clock():
            command = session.world.send_command(ids["surveyor"], "goto_poi", poi=ids["poi2"])
            reason = "POI stairs: goal (9.5, 6.0) is in unexplored space"
            session.world.ack(command.id, "refused", reason=reason, robot=ids["surveyor"])
    if with_object or conflict:
        # (for the commander's own console: a second commander, not a second "commander")
        name = "commander 2" if role == "commander" else "commander"
        commander = FakeStore("cmdr-0001", name, "commander")
        team_content(commander)
        cs = ConsoleSession(commander, None, role="commander")
        with fixed_clock():
            cs.world.assume_command("commander")
            obj = cs.store_object_from_snapshot(
                ids["shot"], "barrel", notes="blue drum, leaking", hazard=True
            )
            sync(commander, store)
            if conflict:
                session.update_object(obj.object_id, notes="solvent, not water")
                cs.update_object(obj.object_id, title="blue barrel")
                sync(commander, store)
    return ConsoleApp(session)


def commander_with_tak() -> ConsoleApp:
    """The commander's console, with what a gateway wrote: a TAK user (its callsign, where it
    is, an emergency) and a marker placed on TAK, proposed as a POI. A pinned clock: the TAK
    user's "Heard" is this console's own (seconds since its location changed here)."""
    store = FakeStore("commander-0001", "commander", "commander")
    team_content(store)
    gateway = FakeStore("gw-0001", "gateway", "gateway")
    world = WorldModel(gateway)
    user = "tak-android-0001"
    with fixed_clock():
        world.set_info("gateway", name="gateway")
        world.put(o.TEAM, o.info_key(user), o.NodeInfo(name="Alpha", role="tak", jaus_id="1.9.1"))
        here = o.Location(x=6.0, y=2.0, heading=0.0, source="self-located", stamp_ms=1)
        world.put(o.POSITIONS, o.location_key(user), here)
        world.put(o.ALERTS, o.alert_key(user), o.Alert(active=True, reason="man down"))
        world.propose_poi("mk-1", o.PoiProposal(x=10.0, y=2.5, label="vehicle", callsign="Alpha"))
        sync(gateway, store)
    session = ConsoleSession(store, None, role="commander", clock=lambda: 100.0)  # type: ignore[arg-type]
    return ConsoleApp(session)


def test_commander_with_tak_at_80x24(snap_compare: Any) -> None:
    assert snap_compare(commander_with_tak(), terminal_size=(80, 24), run_before=keys())


async def settle(pilot: Pilot[Any]) -> None:
    await pilot.pause()
    await pilot.pause(0.3)


def steady_cursors(pilot: Pilot[Any]) -> None:
    """Stop the blinking of every text cursor on the screen (a focused one stays shown): a
    blink timer of 0.5 s would otherwise decide what a slow run captures."""
    for editor in pilot.app.screen.query("Input, TextArea"):
        editor.cursor_blink = False  # type: ignore[attr-defined]


def keys(*pressed: str) -> Any:
    async def run_before(pilot: Pilot[Any]) -> None:
        await settle(pilot)
        await pilot.press(*pressed)
        await settle(pilot)
        steady_cursors(pilot)
        await settle(pilot)

    return run_before


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("role", ["commander", "operator", "analyst"])
def test_role_main_screen(snap_compare: Any, role: str, size: tuple[int, int]) -> None:
    assert snap_compare(app_for(role, with_object=True), terminal_size=size, run_before=keys())


@pytest.mark.parametrize("tab", ["2", "3"], ids=["snapshots", "objects"])
def test_commander_lists_at_80x24(snap_compare: Any, tab: str) -> None:
    app = app_for("commander", with_object=True)
    assert snap_compare(app, terminal_size=(80, 24), run_before=keys(tab))


def test_help_at_80x24(snap_compare: Any) -> None:
    app = app_for("operator", with_object=True)
    assert snap_compare(app, terminal_size=(80, 24), run_before=keys("question_mark"))


def test_alert_reason_prompt_at_80x24(snap_compare: Any) -> None:
    """The question over the map (a panel, not a screen): the map and the lists stay as they
    were around it, what is typed is in its field."""
    app = app_for("operator", with_object=True)
    run_before = keys("r", "s", "m", "o", "k", "e")
    assert snap_compare(app, terminal_size=(80, 24), run_before=run_before)


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_snapshot_viewer(snap_compare: Any, size: tuple[int, int]) -> None:
    assert snap_compare(app_for("commander"), terminal_size=size, run_before=keys("2", "v"))


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_object_editor(snap_compare: Any, size: tuple[int, int]) -> None:
    app = app_for("analyst", with_object=True)
    assert snap_compare(app, terminal_size=size, run_before=keys("enter"))


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_conflict_view(snap_compare: Any, size: tuple[int, int]) -> None:
    app = app_for("analyst", conflict=True)
    assert snap_compare(app, terminal_size=size, run_before=keys("c"))
