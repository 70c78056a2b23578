"""The console's first screen imports only what it needs (issue 14, point 2: start-up): no
numpy; the app imports it in a thread once that screen is up (`PRELOAD_S` later), before any
map comes. A real console process (the commander's `ConsoleApp`, headless, over a node on a
private group) reports what it has imported once its first screen is up, once numpy is
imported, then once the map a node of this test publishes is on its screen."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

from tests.aio.conftest import MakeNode, Net
from wmds.services.grid import GridMeta, GridPublisher, OccupancyGrid

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 30.0

# Writes one JSON line when the first screen is up, one when numpy is imported, waits for a
# line on stdin, then writes one when the map is on the screen, and exits.
CONSOLE = """
import asyncio, json, sys
from pathlib import Path

async def main(data: str, group: str, port: int) -> None:
    import wm_console.app
    from wm_console.app import ConsoleApp
    from wm_console.roles import CommanderScreen
    from wm_console.services import ConsoleSession
    from wm_console.widgets.mapview import MapView
    from wmds.aio import Node, NodeConfig

    node = Node(NodeConfig(
        name="commander", data_dir=Path(data), group=group, port=port, beacon_interval=0.2,
    ))
    await node.start()
    wm_console.app.PRELOAD_S = 1.0  # (a margin for the first report on a busy machine)
    app = ConsoleApp(ConsoleSession(node, node, role="commander"), on_exit=node.stop)
    async with app.run_test(size=(120, 40)) as pilot:
        while not isinstance(app.screen, CommanderScreen):
            await pilot.pause(0.01)
        await pilot.pause()
        view = app.screen.query_one(MapView)
        text = "".join(view.render_line(y).text for y in range(view.size.height))
        report = {"numpy": "numpy" in sys.modules, "hint": "no map yet" in text}
        print(json.dumps(report), flush=True)
        while "numpy" not in sys.modules:
            await pilot.pause(0.05)
        print(json.dumps({"numpy": True, "has_map": view.has_map}), flush=True)
        await asyncio.to_thread(sys.stdin.readline)  # the map is published
        while not view.has_map:
            await pilot.pause(0.05)
        await pilot.pause()
        text = "".join(view.render_line(y).text for y in range(view.size.height))
        walls = sum(0x2801 <= ord(c) <= 0x28FF for c in text)
        print(json.dumps({"numpy": "numpy" in sys.modules, "walls": walls}), flush=True)

asyncio.run(main(sys.argv[1], sys.argv[2], int(sys.argv[3])))
"""


async def read_report(process: asyncio.subprocess.Process) -> dict[str, object]:
    assert process.stdout is not None
    line = await asyncio.wait_for(process.stdout.readline(), TIMEOUT_S)
    assert line, "the console ended without a report"
    report: dict[str, object] = json.loads(line)
    return report


async def test_the_first_screen_does_without_numpy_imported_after_it_before_a_map(
    tmp_path: Path, net: Net, make_node: MakeNode
) -> None:
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-c", CONSOLE, str(tmp_path / "console"), net.group, str(net.port),
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
    )  # fmt: skip
    try:
        first = await read_report(process)
        assert first == {"numpy": False, "hint": True}
        assert await read_report(process) == {"numpy": True, "has_map": False}  # preloaded

        mapper = await make_node("mapper", role="robot")
        grid = OccupancyGrid(GridMeta(0.1, 40, 30, tile_size=16))
        grid.data[5:10, 5:20] = 100
        GridPublisher(mapper).publish(grid)
        assert process.stdin is not None
        process.stdin.write(b"published\n")
        await process.stdin.drain()
        drawn = await read_report(process)
        assert drawn["numpy"] is True
        assert isinstance(drawn["walls"], int) and drawn["walls"] > 0
        assert await asyncio.wait_for(process.wait(), TIMEOUT_S) == 0
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()
