"""The robots as separate processes (`python -m wm_robots`), with a headless node in the test on
127.0.0.1: the mapper explores, its map reaches the surveyor and the test's node, the test
designates a POI near the surveyor and sends it there, the surveyor drives there (ack done,
arrived) and its snapshot arrives on the test's node. Both robots stop cleanly on SIGTERM.
Started again on their data directories, the surveyor resumes at the POI and the mapper its
pose and its map (the team's keeps every known cell); `--spawn` starts at the spawn pose."""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import numpy as np
import pytest

from tests.aio.conftest import MakeNode, Net, node_config
from wmds.aio import Node
from wmds.services.grid import GridSubscriber, OccupancyGrid, tiles_where
from wmds.services.snapshots import SnapshotStore
from wmds.services.world import WorldModel

ROOT = Path(__file__).resolve().parents[2]
# Free corridor floor 2 m east of the surveyor's spawn (1.5, 10.2) in the shipped building
# (corridor y 8..11), in view of the mapper's first scans from its spawn (1.5, 9.5).
POI = (3.5, 9.8)
UP_TIMEOUT = 20.0


async def spawn(
    kind: str, name: str, data: Path, net: Net, *extra: str
) -> asyncio.subprocess.Process:
    """A robot process; its stderr goes to DATA.stderr (read at the end, never blocks it)."""
    data.parent.mkdir(parents=True, exist_ok=True)
    with open(data.with_suffix(".stderr"), "wb") as err:
        return await asyncio.create_subprocess_exec(
            sys.executable, "-m", "wm_robots", kind, "--name", name, "--data", str(data),
            "--group", net.group, "--port", str(net.port), "--insecure", "--sync", "normal",
            *extra, cwd=ROOT, stdout=asyncio.subprocess.PIPE, stderr=err,
        )  # fmt: skip


def stderr_of(data: Path) -> str:
    return data.with_suffix(".stderr").read_text(errors="replace")


async def up_line(proc: asyncio.subprocess.Process, data: Path) -> str:
    """The line a robot prints once it is up (fails with its stderr if it exits first)."""
    assert proc.stdout is not None
    line = await asyncio.wait_for(proc.stdout.readline(), UP_TIMEOUT)
    if not line:
        await proc.wait()
        raise AssertionError(f"robot exited before it was up: {stderr_of(data)}")
    return line.decode().strip()


async def wait_for(condition: Callable[[], object], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.1)


@contextlib.asynccontextmanager
async def robots(*procs: asyncio.subprocess.Process) -> AsyncIterator[None]:
    try:
        yield
    finally:
        for proc in procs:
            if proc.returncode is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
        for proc in procs:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(proc.communicate(), 10)


async def stop_cleanly(proc: asyncio.subprocess.Process, data: Path) -> tuple[int | None, str]:
    proc.send_signal(signal.SIGTERM)
    await asyncio.wait_for(proc.communicate(), 10)
    return proc.returncode, stderr_of(data)


@pytest.mark.filterwarnings("ignore::ResourceWarning")
async def test_map_poi_navigation_and_snapshot_across_processes(
    tmp_path: Path, net: Net, make_node: MakeNode
) -> None:
    began = time.monotonic()
    node = await make_node("headless", role="operator")
    world = WorldModel(node)
    data = {"mapper": tmp_path / "robots" / "mapper", "surveyor": tmp_path / "robots" / "surveyor"}
    mapper = await spawn("mapper", "mapper", data["mapper"], net, "--explore", "-v")
    surveyor = await spawn("surveyor", "surveyor", data["surveyor"], net, "--seed", "2", "-v")
    async with robots(mapper, surveyor):
        lines = [await up_line(mapper, data["mapper"]), await up_line(surveyor, data["surveyor"])]
        assert lines[0].startswith("wm-robot mapper: node mapper-"), lines
        assert "role robot (surveyor)" in lines[1], lines
        ids = {
            kind: line.split()[3] for kind, line in zip(("mapper", "surveyor"), lines, strict=True)
        }

        # both robots' team info reaches the headless node
        def kinds() -> dict[str, str]:
            return {info.robot_kind: nid for nid, info in world.team().items() if info.robot_kind}

        await wait_for(lambda: len(kinds()) == 2, 15, "both robots' team info")
        assert kinds() == ids

        # the mapper explores and its map reaches the headless node ...
        async with GridSubscriber(node) as sub:
            await wait_for(
                lambda: sub.grid is not None and int(np.count_nonzero(sub.grid.data >= 0)) > 5000,
                20,
                "the map on the headless node",
            )
            status = world.status_of(ids["mapper"])
            await wait_for(
                lambda: (s := world.status_of(ids["mapper"])) is not None and s.mode == "exploring",
                10,
                f"the mapper to explore (status {status})",
            )
            # ... and the surveyor: it localised in it from its initial pose estimate
            await wait_for(
                lambda: world.location(ids["surveyor"]) is not None, 20, "the surveyor to localise"
            )
            assert sub.grid is not None
            poi_cell = sub.grid.cell_at(*POI)
            assert poi_cell is not None and 0 <= poi_cell < 50, poi_cell  # known free here too
        start = world.location(ids["surveyor"])
        assert start is not None and start.source == "self-located"
        assert math.dist((start.x, start.y), (1.5, 10.2)) < 0.3

        # the headless node designates a POI and sends the surveyor there
        shots = SnapshotStore(world)
        poi_id, _ = world.add_poi(*POI, "corridor, east of the surveyor")
        command = world.send_command(ids["surveyor"], "goto_poi", poi=poi_id)
        await wait_for(
            lambda: (
                (a := world.ack_of(ids["surveyor"])) is not None
                and a.command_id == command.id
                and a.state in ("done", "refused", "failed")
            ),
            30,
            f"the surveyor to reach the POI (ack {world.ack_of(ids['surveyor'])})",
        )
        ack = world.ack_of(ids["surveyor"])
        assert ack is not None and (ack.state, ack.reason) == ("done", "arrived"), ack
        await wait_for(lambda: world.location(ids["surveyor"]) is not None, 1, "location")
        here = world.location(ids["surveyor"])
        assert here is not None and math.dist((here.x, here.y), POI) < 0.4

        # its arrival snapshot arrives on the headless node, whole
        await wait_for(
            lambda: any(s.value.robot == ids["surveyor"] for s in shots.list()), 15, "a snapshot"
        )
        shot = next(s for s in shots.list() if s.value.robot == ids["surveyor"])
        assert shot.value.poi == poi_id
        assert shot.image().size == (shot.value.width, shot.value.height)
        assert shot.thumbnail().width <= 160

        # SIGTERM stops both robots cleanly
        for kind, proc in (("mapper", mapper), ("surveyor", surveyor)):
            code, err = await stop_cleanly(proc, data[kind])
            assert code == 0, err
            assert "Traceback" not in err, err
        stopped = world.location(ids["surveyor"])
        assert stopped is not None

    # started again, the surveyor resumes at the POI and localises there in the map it holds
    surveyor = await spawn("surveyor", "surveyor", data["surveyor"], net, "--seed", "2")
    async with robots(surveyor):
        line = await up_line(surveyor, data["surveyor"])
        assert f"resumed at its stored pose ({stopped.x:.2f}, {stopped.y:.2f}" in line, line
        await wait_for(  # a robot writes its location once localised
            lambda: (loc := world.location(ids["surveyor"])) and loc.stamp_ms > stopped.stamp_ms,
            15,
            "the restarted surveyor to localise",
        )
        here = world.location(ids["surveyor"])
        assert here is not None and math.dist((here.x, here.y), POI) < 0.4
        code, err = await stop_cleanly(surveyor, data["surveyor"])
        assert code == 0 and "Traceback" not in err, err
    assert time.monotonic() - began < 90


def known_world_cells(grid: OccupancyGrid) -> set[tuple[int, int]]:
    """A grid's known cells as indices of the cell lattice shared by every layout of the map."""
    meta = grid.meta
    # floor, not round: the mapper's origins lie half a cell off the lattice
    ox = math.floor(meta.origin_x / meta.resolution + 1e-6)
    oy = math.floor(meta.origin_y / meta.resolution + 1e-6)
    return {(int(gx) + ox, int(gy) + oy) for gy, gx in np.argwhere(grid.data >= 0)}


@pytest.mark.filterwarnings("ignore::ResourceWarning")
async def test_a_restarted_mapper_resumes_its_pose_and_its_map(
    tmp_path: Path, net: Net, make_node: MakeNode
) -> None:
    """The mapper stopped and started again on its data directory (as `make demo` does):
    it says it resumed at the pose it stopped at, and the team's map keeps every cell it
    knew (the tile count does not drop) and grows."""
    node = await make_node("headless", role="operator")
    world = WorldModel(node)
    data = tmp_path / "robots" / "mapper"
    mapper = await spawn("mapper", "mapper", data, net, "--explore")
    async with robots(mapper), GridSubscriber(node) as sub:
        line = await up_line(mapper, data)
        assert line.endswith("at its spawn pose (1.50, 9.50, 0.00)"), line
        mapper_id = line.split()[3]
        await wait_for(
            lambda: sub.grid is not None and int(np.count_nonzero(sub.grid.data >= 0)) > 8000,
            20,
            "the map on the headless node",
        )
        code, err = await stop_cleanly(mapper, data)
        assert code == 0 and "Traceback" not in err, err
    before = world.location(mapper_id)  # written once more as it stopped
    assert before is not None
    async with GridSubscriber(node) as sub:  # what the team holds now
        assert sub.grid is not None
        known, tiles = (
            known_world_cells(sub.grid),
            len(tiles_where(sub.grid.meta, sub.grid.data >= 0)),
        )

    mapper = await spawn("mapper", "mapper", data, net, "--explore")
    async with robots(mapper), GridSubscriber(node) as sub:
        line = await up_line(mapper, data)
        assert f"resumed at its stored pose ({before.x:.2f}, {before.y:.2f}," in line, (
            line,
            before,
        )

        def grown() -> bool:
            grid = sub.grid
            return grid is not None and known < known_world_cells(grid)

        await wait_for(grown, 20, "the restarted mapper's map to grow from the team's")
        assert sub.grid is not None
        assert len(tiles_where(sub.grid.meta, sub.grid.data >= 0)) >= tiles
        now = world.location(mapper_id)
        assert now is not None and math.dist((now.x, now.y), (before.x, before.y)) < 1.5
        code, err = await stop_cleanly(mapper, data)
        assert code == 0 and "Traceback" not in err, err


@pytest.mark.filterwarnings("ignore::ResourceWarning")
async def test_spawn_starts_at_the_spawn_pose_whatever_is_stored(tmp_path: Path, net: Net) -> None:
    data = tmp_path / "surveyor"
    async with Node(node_config(net, data, "surveyor", role="robot")) as node:
        WorldModel(node).set_location(3.5, 9.8, 1.0)  # as if it had stopped there
    runs = [
        ((), "resumed at its stored pose (3.50, 9.80, 1.00)"),
        (("--spawn",), "at its spawn pose (not resuming its stored one)"),
    ]
    for extra, says in runs:
        proc = await spawn("surveyor", "surveyor", data, net, *extra)
        async with robots(proc):
            line = await up_line(proc, data)
            assert line.endswith(says), line
            code, err = await stop_cleanly(proc, data)
            assert code == 0 and "Traceback" not in err, err


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "wm_robots", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=30,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "says"),
    [
        ((), "the following arguments are required: KIND"),
        (("flyer", "--name", "x"), "invalid choice: 'flyer'"),
        (("mapper",), "give the node's --name (or a --credential that names it)"),
        (("mapper", "--name", "m", "--seed", "minus"), "'minus' is not an integer seed"),
        (("surveyor", "--name", "s", "--initial-pose", "1,x"), "is not X,Y[,HEADING]"),
        (("mapper", "--name", "m", "--world", "/nonexistent.json"), "cannot load the world"),
        (("mapper", "--name", "m", "--start", "0,0"), "collides with the world"),
        (("mapper", "--name", "m", "--port", "0"), "port 0 is not in 1..65535"),
        (("mapper", "--name", "m", "--jaus-id", "1"), "JAUS address"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(
    tmp_path: Path, args: tuple[str, ...], says: str
) -> None:
    data = ("--data", str(tmp_path / "d"), "--insecure") if len(args) > 2 else ()
    result = run_cli(*args, *data)
    assert result.returncode == 2, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], result.stderr
    assert lines[0].startswith("wm-robot")


def test_help_texts() -> None:
    for args in ((), ("mapper",), ("surveyor",)):
        result = run_cli(*args, "--help")
        assert result.returncode == 0, result
        assert "usage: wm-robot" in result.stdout
    mapper = run_cli("mapper", "--help").stdout
    assert "--explore" in mapper and "--world" in mapper and "--team-key" in mapper
    assert "--initial-pose" in run_cli("surveyor", "--help").stdout


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGHUP])
def test_signals_stop_a_robot_cleanly(tmp_path: Path, net: Net, signum: int) -> None:
    command = [sys.executable, "-m", "wm_robots", "surveyor", "--name", "s", "--insecure"]
    command += ["--data", str(tmp_path / "s"), "--group", net.group, "--port", str(net.port)]
    proc = subprocess.Popen(
        command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert "up, role robot (surveyor)" in line
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and err.rstrip().endswith("wm-robot surveyor: stopped"), err
