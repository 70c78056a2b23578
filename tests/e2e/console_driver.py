"""A real `wm-console` driven headless through its own UI, one JSON line at a time.

``python -m tests.e2e.console_driver --role R [--robot NAME] [--name NAME] [node options]``
takes exactly the options of `wm-console` (`wm_console.cli`), builds its embedded node and
`ConsoleApp` the same way `wm_console.cli.run_console` does, and runs the app under
``app.run_test()`` (Textual's headless pilot) instead of a terminal. Extra option:
``--size COLSxROWS`` (default 140x45).

Protocol: one JSON object per line on stdin, one JSON answer per line on stdout
(``{"ok": true, "result": ...}`` or ``{"ok": false, "error": "..."}``). The first line written
is ``{"ready": true, "node_id": ..., "name": ..., "role": ...}`` once the app is mounted.

Actions go through the UI only (keys, clicks, the map cursor):

- ``{"press": ["a", "o"]}``: key presses (Textual key names);
- ``{"type": "some text"}``: one key press per character (spaces as ``space``);
- ``{"cursor_to": [x, y]}``: put the map cursor on world point (x, y), as the arrow keys or
  a list highlight do (then ``enter`` selects it);
- ``{"click_map": [x, y]}``: a mouse click on the map character showing world point (x, y);
- ``{"click": "#selector"}``: a mouse click on a widget of the current screen;
- ``{"select_row": ["#table", key]}``: move a table's row cursor to the row of `key` (as the
  arrow keys would);
- ``{"pause": seconds}``: let the app run.

Queries read what the screen shows (the role screen's widgets, and the session behind them):
``{"query": Q}`` with Q one of ``indicator``, ``nodes``, ``markers``, ``pois``, ``objects``,
``snapshots``, ``map_known_cells``, ``robot``, ``screen`` (the current screen's class and the
status line), ``editor`` (the open object editor's fields), ``conflict`` (the open conflict
view's versions), ``screen_text`` (the whole screen as plain text).

Anything else the process prints (Textual, the node) goes to stderr: stdout carries only the
protocol. EOF on stdin, or ``{"quit": true}``, exits the app and stops the node.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import traceback
from collections.abc import Sequence
from typing import Any, TextIO

from rich.text import Text
from textual.pilot import Pilot
from textual.widgets import Checkbox, Input, TextArea

from wm_console.app import ConsoleApp
from wm_console.cli import UsageError, parse_args
from wm_console.rendering.grid import cell_to_char, world_to_cell
from wm_console.roles.base import RoleScreen
from wm_console.screens.objects import ConflictView, ObjectEditor
from wm_console.services import ConsoleSession
from wm_console.widgets.indicator import OperationIndicator
from wm_console.widgets.mapview import MapView
from wm_console.widgets.status import StatusLine
from wm_console.widgets.tables import ModelTable, NodeList, ObjectsTable, PoiList, SnapshotList
from wmds.aio import Node
from wmds.node_options import node_config, sealed


def plain(cell: object) -> str:
    return cell.plain if isinstance(cell, Text) else str(cell)


def table_rows(table: ModelTable) -> list[dict[str, Any]]:
    rows = []
    for index, key in enumerate(table.keys):
        cells = [plain(c) for c in table.get_row_at(index)]
        rows.append({"key": key, "cells": cells})
    return rows


class Driver:
    """Runs the commands of one line against the app under its pilot."""

    def __init__(self, app: ConsoleApp, pilot: Pilot[int]) -> None:
        self.app = app
        self.pilot = pilot

    @property
    def role_screen(self) -> RoleScreen:
        for screen in reversed(self.app.screen_stack):
            if isinstance(screen, RoleScreen):
                return screen
        raise RuntimeError("no role screen on the stack")

    @property
    def map_view(self) -> MapView:
        return self.role_screen.query_one(MapView)

    # -- actions -----------------------------------------------------------------------------

    async def run(self, command: dict[str, Any]) -> Any:
        if "press" in command:
            await self.pilot.press(*command["press"])
            await self.pilot.pause()
            return None
        if "type" in command:
            keys = ["space" if c == " " else c for c in str(command["type"])]
            await self.pilot.press(*keys)
            await self.pilot.pause()
            return None
        if "cursor_to" in command:
            x, y = command["cursor_to"]
            view = self.map_view
            view.move_cursor_to(float(x), float(y))
            await self.pilot.pause()
            return list(view.cursor_world)
        if "click_map" in command:
            return await self.click_map(*command["click_map"])
        if "click" in command:
            await self.pilot.click(command["click"])
            await self.pilot.pause()
            return None
        if "select_row" in command:
            selector, key = command["select_row"]
            table = self.app.screen.query_one(selector, ModelTable)
            if key not in table.keys:
                raise KeyError(f"{selector} has no row {key!r} (rows {table.keys})")
            table.select_key(key)
            await self.pilot.pause()
            return table.selected
        if "pause" in command:
            await self.pilot.pause(float(command["pause"]))
            return None
        if "query" in command:
            return self.query(str(command["query"]))
        raise ValueError(f"unknown command {command!r}")

    async def click_map(self, x: float, y: float) -> list[float]:
        view = self.map_view
        vp = view.viewport()
        at = cell_to_char(vp, *world_to_cell(view.grid, float(x), float(y)))
        if at is None:
            view.move_cursor_to(float(x), float(y))  # scroll it into view first
            vp = view.viewport()
            at = cell_to_char(vp, *world_to_cell(view.grid, float(x), float(y)))
        if at is None:
            raise ValueError(f"({x}, {y}) is not on the map's view")
        await self.pilot.click(view, offset=at)
        await self.pilot.pause()
        return list(view.cursor_world)

    # -- queries -----------------------------------------------------------------------------

    def query(self, what: str) -> Any:
        screen = self.role_screen
        session: ConsoleSession = self.app.session
        if what == "indicator":
            indicator = screen.query_one(OperationIndicator)
            return {
                "running": indicator.has_class("-running"),
                "stopped": indicator.has_class("-stopped"),
                "text": plain(indicator.render()),
                "holder": indicator.operation.command_holder_name,
            }
        if what == "nodes":
            shown = {r["key"]: r["cells"] for r in table_rows(screen.query_one(NodeList))}
            out = []
            for n in session.nodes():
                cells = shown.get(n.node_id)
                out.append(
                    {
                        "node_id": n.node_id,
                        "name": n.name,
                        "role": n.role,
                        "shown": cells is not None,
                        "alert": cells[1] == "ALERT" if cells else n.alert_active,
                        "reason": cells[5] if cells else n.alert_reason,
                        "pose": None if n.pose is None else [n.pose.x, n.pose.y, n.pose.source],
                    }
                )
            return out
        if what == "markers":
            return [
                {"kind": str(m.kind), "x": m.x, "y": m.y, "label": m.label, "key": m.key}
                for m in self.map_view.markers
            ]
        if what == "pois":
            lists = screen.query(PoiList)
            rows = table_rows(lists.first()) if lists else []
            return {
                "rows": rows,
                "pois": [
                    {"id": p.poi_id, "number": p.number, "label": p.label, "x": p.x, "y": p.y}
                    for p in session.pois()
                ],
            }
        if what == "snapshots":
            lists = screen.query(SnapshotList)
            return {
                "rows": table_rows(lists.first()) if lists else [],
                "thumbnails": [m.key for m in self.map_view.markers if m.kind == "snapshot"],
                "ids": [s.snapshot_id for s in session.snapshots()],
            }
        if what == "objects":
            tables = screen.query(ObjectsTable)
            return {
                "rows": table_rows(tables.first()) if tables else [],
                "objects": [
                    {
                        "id": o.object_id,
                        "title": o.title,
                        "notes": o.notes,
                        "hazard": o.hazard,
                        "conflict": o.conflict,
                        "snapshot": o.snapshot_id,
                        "versions": [
                            {"author": v.author_name, "notes": v.notes, "title": v.title}
                            for v in o.versions
                        ],
                    }
                    for o in session.objects()
                ],
            }
        if what == "map_known_cells":
            grid = self.map_view.grid.grid
            return int((grid >= 0).sum()) if self.map_view.has_map else 0
        if what == "robot":
            robot = session.robot_view()
            if robot is None:
                return None
            return {
                "node_id": robot.node_id,
                "name": robot.name,
                "mode": robot.mode,
                "message": robot.message,
                "pose": None if robot.pose is None else [robot.pose.x, robot.pose.y],
                "command": None
                if robot.command is None
                else {"id": robot.command.command_id, "kind": robot.command.kind},
                "ack": None
                if robot.ack is None
                else {
                    "command_id": robot.ack.command_id,
                    "state": robot.ack.state,
                    "reason": robot.ack.reason,
                },
            }
        if what == "screen":
            status = screen.query_one(StatusLine)
            asking = screen.prompt.prompt
            return {
                "screen": type(self.app.screen).__name__,
                "prompt": None if asking is None else asking.kind,  # a question open on it
                "status": status.message,
            }
        if what == "editor":
            editor = self.app.screen
            if not isinstance(editor, ObjectEditor):
                return None
            return {
                "title": editor.query_one("#title", Input).value,
                "notes": editor.query_one("#notes", TextArea).text,
                "hazard": editor.query_one("#hazard", Checkbox).value,
                "focused": getattr(self.app.focused, "id", None),
            }
        if what == "conflict":
            view = self.app.screen
            if not isinstance(view, ConflictView):
                return None
            return {
                "versions": [
                    {"author": v.author_name, "notes": v.notes, "title": v.title}
                    for v in view.obj.versions
                ],
                "merge_notes": view.query_one("#merge-notes", TextArea).text,
            }
        if what == "screen_text":
            return screen_text(self.app)
        if what == "focused":
            focused = self.app.focused
            return None if focused is None else type(focused).__name__
        raise ValueError(f"unknown query {what!r}")


def screen_text(app: ConsoleApp) -> str:
    """The whole screen as plain text (what a person would read)."""
    lines = []
    for strip in app.screen._compositor.render_update(full=True).strips:  # type: ignore[attr-defined]
        lines.append("".join(segment.text for segment in strip))
    return "\n".join(lines)


async def read_lines(queue: asyncio.Queue[str | None]) -> None:
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while True:
        line = await reader.readline()
        if not line:
            await queue.put(None)
            return
        await queue.put(line.decode())


def answer(out: TextIO, message: dict[str, Any]) -> None:
    out.write(json.dumps(message, default=str) + "\n")
    out.flush()


async def drive(args: argparse.Namespace, size: tuple[int, int], out: TextIO) -> int:
    config = node_config(args, args.name, args.role)
    config, message, _warning = sealed(config, args)
    node = Node(config)
    await node.start()
    print(f"console_driver: {message}", file=sys.stderr, flush=True)
    session = ConsoleSession(node, node, role=args.role, robot=args.robot, name=args.name)

    async def stop() -> None:
        await node.stop()

    app = ConsoleApp(session, on_exit=stop)
    lines: asyncio.Queue[str | None] = asyncio.Queue()
    reader = asyncio.create_task(read_lines(lines))
    try:
        async with app.run_test(size=size) as pilot:
            await pilot.pause()
            answer(out, {"ready": True, "node_id": node.node_id, "name": args.name,
                         "role": args.role})  # fmt: skip
            driver = Driver(app, pilot)
            while True:
                line = await lines.get()
                if line is None:
                    break
                if not line.strip():
                    continue
                try:
                    command = json.loads(line)
                    if command.get("quit"):
                        answer(out, {"ok": True, "result": None})
                        break
                    result = await driver.run(command)
                except Exception as exc:
                    traceback.print_exc(file=sys.stderr)
                    answer(out, {"ok": False, "error": f"{type(exc).__name__}: {exc}"})
                else:
                    answer(out, {"ok": True, "result": result})
    finally:
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await reader
        await app.shutdown()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--size", default="140x45")
    known, rest = extra.parse_known_args(argv)
    cols, _, rows = known.size.partition("x")
    try:
        args = parse_args(rest)
    except UsageError as exc:
        print(f"console_driver: error: {exc}", file=sys.stderr, flush=True)
        return 2
    # stdout is the protocol's: everything else printed goes to stderr.
    out = os.fdopen(os.dup(sys.stdout.fileno()), "w", buffering=1)
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    try:
        return asyncio.run(drive(args, (int(cols), int(rows)), out))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
