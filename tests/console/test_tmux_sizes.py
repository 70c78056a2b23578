"""Every role's console is whole at 120x40 and at 80x24 (issue 14, point 4), in a real terminal.

A six-member team on a private multicast group of 127.0.0.1: the console under test
(``python -m wm_console --role ROLE --insecure``, the only process of a private tmux server's
pane) and five real nodes run by this test (the rest of the demo's team: commander,
operator-1, operator-2, mapper, surveyor, analyst; operator-2 has raised an alert with a
reason). One console process per role: it starts at 120x40, is read back (``capture-pane``),
then its window is resized to 80x24 (as a terminal resized) and read again. On each screen:

- every column header of every table of the role, in order, on one line (the commander's four
  tabs, the analyst's objects and annotations);
- the alert: ``ALERT`` and its reason on the raiser's row;
- the nodes: all six at 120x40; at 80x24 the node view scrolls (the last node is out of sight,
  then in sight after ctrl+end on the focused list), this node and the alert first;
- the top bar whole (the operation state; the role, the name and, for the commander, "a:
  assume command"); the node view's title;
- every key of the footer (the screen's shown bindings) and ``^p palette``, so nothing is cut;
- the analyst's conflict view (an object with two concurrent versions): both versions, their
  Keep buttons, the merged title and notes, the Hazard box and the Save merge button, at both
  sizes.

Bounded: about 6-12 s per role on a loaded 2-core machine.
"""

from __future__ import annotations

import asyncio
import re
import sys
from pathlib import Path

import pytest
from textual.binding import Binding

from tests.aio.conftest import MakeNode, Net
from tests.console.conftest import REPO, Tmux, child_pid, wait_for_async
from wm_console.app import ConsoleApp
from wm_console.roles import AnalystScreen, CommanderScreen, OperatorScreen
from wm_console.roles.base import RoleScreen
from wm_console.widgets.tables import (
    AnnotationList,
    ModelTable,
    NodeList,
    ObjectsTable,
    PoiList,
    SnapshotList,
)
from wmds.services.objects import ObjectDatabase
from wmds.services.world import WorldModel

WIDE, SMALL = (120, 40), (80, 24)
READY_S = 30.0  # the team on the first screen (a loaded machine: imports, node start, sync)
STEP_S = 8.0  # a key's or a resize's effect
SETTLE_S = STEP_S  # the whole screen once the window has its size
REASON = "robot stuck at the door"
TEAM = {  # name: role, robot kind (the demo's team)
    "commander": ("commander", ""),
    "operator-1": ("operator", ""),
    "operator-2": ("operator", ""),
    "mapper": ("robot", "mapper"),
    "surveyor": ("robot", "surveyor"),
    "analyst": ("analyst", ""),
}
RAISER = "operator-2"  # raises the alert; never a console under test
LAST = "surveyor"  # the last row of every console's node view (self, the alert, then by name)
CONSOLES = {  # role: its name, its screen, its tables by the key that shows each
    "commander": ("commander", CommanderScreen,
                  {"1": PoiList, "2": SnapshotList, "3": ObjectsTable, "4": AnnotationList}),
    "operator": ("operator-1", OperatorScreen, {"": PoiList}),
    "analyst": ("analyst", AnalystScreen, {"1": ObjectsTable, "3": AnnotationList}),
}  # fmt: skip


def header_shown(screen: str, headers: tuple[str, ...]) -> bool:
    """Some line shows `headers` whole, in order, each a word of its own."""
    words = r"\s+".join(rf"(?<!\S){re.escape(h)}(?!\S)" for h in headers)
    return any(re.search(words, line) for line in screen.splitlines())


def node_rows(screen: str) -> list[str]:
    """The node view's rows: the lines between its header and the status line."""
    lines = screen.splitlines()
    at = next(i for i, line in enumerate(lines) if header_shown(line, NodeList.headers()))
    return [line for line in lines[at + 1 : -2] if line.strip()]


def footer_keys(screen_class: type[RoleScreen]) -> list[str]:
    """The descriptions of the keys the footer shows (the bindings with ``show``)."""
    shown: dict[str, str] = {}
    for klass in reversed((*screen_class.__mro__, ConsoleApp)):
        for binding in vars(klass).get("BINDINGS", []):
            if isinstance(binding, Binding):
                shown[binding.action] = binding.description if binding.show else ""
    return [description for description in shown.values() if description]


async def start_team(make_node: MakeNode, console: str, with_conflict: bool) -> None:
    """The five other members, with their team info; the alert; the object in conflict."""
    for name, (role, kind) in TEAM.items():
        if name == console:
            continue
        node = await make_node(name, role=role)
        world = WorldModel(node)
        world.set_info(role, name=name, robot_kind=kind)  # type: ignore[arg-type]
        if name == RAISER:
            world.start_alert(REASON)
        if name == "commander" and with_conflict:
            db = ObjectDatabase(world)
            obj = db.create("barrel", notes="blue drum", hazard=True)
            # two edits of the same version read: concurrent versions (a conflict)
            db.update(obj.object_id, title="blue barrel", context=obj.context)
            db.update(obj.object_id, notes="solvent, not water", context=obj.context)


def console_command(role: str, name: str, net: Net, data: Path) -> list[str]:
    robot = ["--robot", "surveyor"] if role == "operator" else []
    return [
        sys.executable, "-m", "wm_console", "--role", role, "--name", name, *robot,
        "--insecure", "--data", str(data), "--group", net.group, "--port", str(net.port),
        "--iface", "127.0.0.1",
    ]  # fmt: skip


def screen_problems(screen: str, role: str, size: tuple[int, int]) -> list[str]:
    """What the role screen at `size` lacks (nothing: it is whole)."""
    name, screen_class, _ = CONSOLES[role]
    lines = screen.splitlines()
    if len(lines) != size[1] or not header_shown(screen, NodeList.headers()):
        return [f"the node view's headers {NodeList.headers()} at {size}"]
    problems = []
    rows = node_rows(screen)
    if not rows or f"{name} *" not in rows[0]:
        problems.append(f"this node ({name} *) first in the node view")
    alert = rows[1] if len(rows) > 1 else ""  # then the alert, with its reason
    if not (RAISER in alert and "ALERT" in alert and REASON in alert):
        problems.append(f"{RAISER}'s ALERT and its reason {REASON!r} second")
    if "INSECURE: writers not verified" not in screen:
        problems.append("the node view's title")
    top = "\n".join(lines[:2])
    if "OPERATION STOPPED" not in top:
        problems.append("the operation indicator")
    if not re.search(rf"{screen_class.ROLE_TITLE}\s+{re.escape(name)}", top):
        problems.append(f"who this console is ({screen_class.ROLE_TITLE} {name})")
    if role == "commander" and "a: assume command" not in top:
        problems.append("a: assume command")
    footer = lines[-1]
    for description in [*footer_keys(screen_class), "^p palette", "? Help"]:
        if description not in footer:
            problems.append(f"{description!r} in the footer")
    return problems


async def check_screen(
    tmux: Tmux, role: str, size: tuple[int, int], tables: dict[str, type[ModelTable]]
) -> None:
    """The role screen's texts at `size` (the window has that size already): every table's
    headers (shown by its key), then the rest (`screen_problems`), until the screen has
    settled on them (a capture can catch a frame half drawn)."""
    where = f"{role} at {size[0]}x{size[1]}"
    for key, table in tables.items():
        if key:
            await asyncio.to_thread(tmux.keys, key)
        await wait_for_async(
            tmux, f"the {table.__name__} headers {table.headers()} ({where})",
            lambda s, t=table: header_shown(s, t.headers()), STEP_S,
        )  # fmt: skip
    problems: list[str] = []

    def whole(screen: str) -> bool:
        problems[:] = screen_problems(screen, role, size)
        return not problems

    try:
        await wait_for_async(tmux, f"the whole screen ({where})", whole, SETTLE_S)
    except AssertionError as failed:
        raise AssertionError(f"missing: {problems}\n{failed}") from None


async def check_nodes(tmux: Tmux, size: tuple[int, int]) -> None:
    """Six nodes at 120x40; at 80x24, fewer in sight, the last one after scrolling."""
    screen = await asyncio.to_thread(tmux.screen)
    rows = node_rows(screen)
    if size == WIDE:
        for name in TEAM:
            assert any(name in row for row in rows), (name, rows)
        return
    assert not any(LAST in row for row in rows), rows  # it scrolls: not all in sight
    for _ in range(4):  # focus the node view (the last panel) with shift+tab, then scroll
        await asyncio.to_thread(tmux.keys, "BTab")
        await asyncio.to_thread(tmux.keys, "C-End")
        await asyncio.sleep(0.3)
        screen = await asyncio.to_thread(tmux.screen)
        if any(LAST in row for row in node_rows(screen)):
            return
    raise AssertionError(f"the node view did not scroll to {LAST}:\n{screen}")


async def check_conflict_view(tmux: Tmux, size: tuple[int, int]) -> None:
    where = f"the conflict view at {size[0]}x{size[1]}"
    screen = await wait_for_async(
        tmux, where, lambda s: "edited concurrently" in s and "Save merge" in s, STEP_S
    )
    body = screen.splitlines()[:-1]  # not the footer (it names "Save merge" too)
    texts = "\n".join(body)
    for text in ("Keep 1", "Keep 2", "Merged title", "Merged notes", "Hazard", "Save merge",
                 "blue barrel", "solvent, not water"):  # fmt: skip
        assert text in texts, (where, text, screen)


@pytest.mark.parametrize("role", list(CONSOLES))
async def test_role_screen_is_whole_at_120x40_and_80x24(
    tmux: Tmux, make_node: MakeNode, net: Net, tmp_path: Path, role: str
) -> None:
    name, _, tables = CONSOLES[role]
    await start_team(make_node, name, with_conflict=role == "analyst")
    await asyncio.to_thread(
        tmux.start, console_command(role, name, net, tmp_path / "console"), REPO, WIDE
    )
    pane = int(await asyncio.to_thread(tmux.fmt, "pane_pid"))
    tmux.pids.append(await asyncio.to_thread(child_pid, pane))

    def team_in_sight(screen: str) -> bool:
        try:
            rows = node_rows(screen)
        except StopIteration:
            return False
        return all(any(n in row for row in rows) for n in TEAM) and REASON in screen

    await wait_for_async(tmux, f"the {role}'s six nodes and the alert", team_in_sight, READY_S)
    await check_screen(tmux, role, WIDE, tables)
    await check_nodes(tmux, WIDE)
    if role == "analyst":
        await asyncio.to_thread(tmux.keys, "1")  # the stored objects
        await wait_for_async(tmux, "the conflict", lambda s: "⚠ blue barrel" in s, STEP_S)
        # Its arrival raised a notification over the node view's corner: once it has
        # expired, the resize below redraws the whole screen. (A toast that expires is not
        # always wiped from the screen until that part is drawn again: seen before this
        # change too; the wait is for that, not for the console.)
        await asyncio.sleep(ConsoleApp.NOTIFICATION_TIMEOUT)

    await asyncio.to_thread(tmux.resize, *SMALL)
    await wait_for_async(tmux, "the resize", lambda s: len(s.splitlines()) == SMALL[1], STEP_S)
    await check_screen(tmux, role, SMALL, tables)
    await check_nodes(tmux, SMALL)

    if role == "analyst":
        await asyncio.to_thread(tmux.keys, "1", "c")  # the objects' list, focused; conflict
        await check_conflict_view(tmux, SMALL)
        await asyncio.to_thread(tmux.resize, *WIDE)
        await check_conflict_view(tmux, WIDE)
