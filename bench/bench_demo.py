"""The demonstration under load: both robots, four consoles and N extra WMDS instances.

``python bench/bench_demo.py [--quick] [--extra N] [--no-ui]`` prints progress to stderr and,
as its last line, one JSON object of the figures measured (issue 7, section 3; quick: 20 extra
nodes and a 35 s window, full: 50 and 60 s).

What runs (every process its own child of this script, its own process group; every node a
`wmds.aio.Node` on 127.0.0.1 with a private random multicast group and port, sealed with a
team key made for the run):

- the mapping robot (exploring) and the surveillance robot, one process each, each with its own
  node: `wm_robots.runner.MapperRunner` / `SurveyorRunner` driven by the same code as
  ``python -m wm_robots`` (same world, seed, JAUS address, node role ``robot``); they run
  in-process here so the process can stamp its own writes;
- four consoles, one process each, each with its own node: the commander, operator 1 (the
  mapper), operator 2 (the surveyor) and the analyst. Each is a `ConsoleSession` (the console's
  whole view of the world model) with the real `ConsoleApp` running on it headless (Textual's
  pilot, a 160x48 screen, rendering every change as in a terminal); ``--no-ui`` leaves the bare
  sessions. Each enters a self-location. Lags are taken at the session's change notices,
  which the UI's redraws share the event loop with (the time to paint is not in them);
- N extra simulated instances (role ``sim``), 5 per process, subscribed to every topic, each
  publishing its team info and writing its own position at 1 Hz.

Method (also in the "method" key of the output). All processes share the machine's clock, so
``time.time()`` in one process minus ``time.time()`` in another is a valid one-way delay:

- map: in the mapper's process, the node's ``map`` topic handle is wrapped so that each
  ``put`` / ``put_many`` of `GridPublisher` is stamped with ``time.time()`` just before the
  records are handed to the node, with the dot each record got (the node's save and send are
  thus inside the lag). Each console records ``time.time()`` when its session's `MapChanged`
  notice names the tile, with the dot of the winner it then holds. A tile version (key, dot
  counter) has reached a console at the first time the console held that key at that counter
  or later (the map is winner-only, and one publisher writes it: a newer version makes an
  older one moot).
  `map_lag` = the time until the LAST of the four consoles has it.
- alerts: operator 1's session starts and clears its alert alternately every 2 s; the write is
  stamped before the call; lag until the last console's `AlertsChanged` shows that version or a
  later one (the writer counts as having it at once).
- snapshots: operator 2's session commands the surveyor (``take_snapshot``: the commands topic,
  kind snapshot) every 3 s; the write is stamped as the map's, on the surveyor's ``snapshots``
  topic handle (the `SnapshotStore` put); lag until the last console's `SnapshotsChanged`
  notice for that id finds it readable (the whole reassembled record).
- only writes made inside the window count; each then has `--settle` seconds to arrive; writes
  some console never got are counted apart (``*_unconverged``), not in the percentiles.
- `bytes_per_s_total`: the sum over every node of `counters()["bytes_sent"]` over the window,
  / window seconds (by kind too).
- `max_rss_mb`: ``VmHWM`` (peak resident set) from ``/proc/<pid>/status`` of every child process,
  read at the end; the maximum per kind (robot, console, extra: an extra process holds 5 nodes).

Children are this file run with ``--child KIND``; they talk to the parent in JSON lines on
stdout and read their schedule on stdin (they stop by themselves when stdin closes).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
BENCH = str(Path(__file__).resolve().parent)
if BENCH not in sys.path:
    sys.path.insert(0, BENCH)

from live_nodes import IFACE, ChildProcess, percentile, private_group, run_parent  # noqa: E402

PER_PROCESS = 5  # extra nodes per child process
ALERT_PERIOD_S = 2.0
SNAPSHOT_PERIOD_S = 3.0
POSITION_PERIOD_S = 1.0
CONSOLES = (  # (name, role, robot)
    ("commander", "commander", None),
    ("operator-1", "operator", "mapper"),
    ("operator-2", "operator", "surveyor"),
    ("analyst", "analyst", None),
)
ROBOTS = ("mapper", "surveyor")
JAUS = {"mapper": "1.2", "surveyor": "1.3"}


def log(message: str) -> None:
    print(f"[bench_demo {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def emit(word: str, obj: dict[str, Any]) -> None:
    print(f"{word} " + json.dumps(obj), flush=True)


# -- children: common parts -------------------------------------------------------------------


def make_config(args: argparse.Namespace, name: str, role: str, **extra: Any) -> Any:
    """A NodeConfig on 127.0.0.1 and the run's group, sealed with the run's team key."""
    from wmds.aio import NodeConfig
    from wmds.security import make_sealer, resolve_team_key

    resolved = resolve_team_key(args.team_key, False)

    def sealer(node_id: str, path: Path) -> Any:
        return make_sealer(resolved, node_id, path)

    return NodeConfig(
        name=name,
        role=role,
        data_dir=Path(args.data) / name,
        iface=IFACE,
        group=args.group,
        port=args.port,
        sealer=sealer,
        beacon_interval=1.0,
        **extra,
    )


async def sleep_until(wall: float) -> None:
    await asyncio.sleep(max(0.0, wall - time.time()))


async def discover(nodes: list[Any], total: int, timeout: float) -> list[int]:
    """Wait until every node knows the `total` - 1 others (or `timeout` s); peers per node."""
    deadline = time.monotonic() + timeout
    while not all(len(n.peers()) >= total - 1 for n in nodes):
        if time.monotonic() > deadline:
            break
        await asyncio.sleep(0.1)
    return [len(n.peers()) for n in nodes]


async def read_line() -> str:
    return await asyncio.get_running_loop().run_in_executor(None, sys.stdin.readline)


class Window:
    """The schedule from the parent and the bytes each node sent during its window."""

    def __init__(self, plan: dict[str, Any]) -> None:
        self.start: float = plan["start"]
        self.end: float = plan["end"]
        self.settle_end: float = plan["settle_end"]

    def inside(self, t: float) -> bool:
        return self.start <= t <= self.end

    async def bytes_sent(self, nodes: list[Any]) -> tuple[list[int], float]:
        """Bytes each node sent from the window's start to its end, and the seconds."""
        await sleep_until(self.start)
        before, t0 = [n.counters()["bytes_sent"] for n in nodes], time.time()
        await sleep_until(self.end)
        after, t1 = [n.counters()["bytes_sent"] for n in nodes], time.time()
        return [b - a for a, b in zip(before, after, strict=True)], t1 - t0


async def child_run(args: argparse.Namespace) -> int:
    """Start this child's nodes, wait for discovery and the plan, run, report."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        loop.add_signal_handler(signum, stop.set)
    role = ROLE_OF_CHILD[args.child]
    actor = role(args)
    try:
        await actor.start()
        emit("UP", {"child": args.child, "pid": os.getpid(), "nodes": actor.node_ids()})
        peers = await discover(actor.nodes, args.total, args.timeout)
        emit("DISCOVERED", {"child": args.child, "peers": peers})
        line = await read_line()
        if not line:
            return 0
        window = Window(json.loads(line))

        async def watch_stdin() -> None:  # the parent gone: stop
            await read_line()
            stop.set()

        guard = asyncio.create_task(watch_stdin())
        bytes_task = asyncio.create_task(window.bytes_sent(actor.nodes))
        work = asyncio.create_task(actor.run(window))
        stopped = asyncio.create_task(stop.wait())
        peers_at_end: list[int] = []
        for until in (window.settle_end - 0.5, window.settle_end):
            # counted half a second before the end: every process still runs (a node that
            # stops says so, and its peers drop it at once)
            await asyncio.wait(
                [stopped, asyncio.create_task(sleep_until(until))],
                return_when=asyncio.FIRST_COMPLETED,
            )
            if stop.is_set():
                return 1
            if not peers_at_end:
                peers_at_end = [len(n.peers()) for n in actor.nodes]
        sent, seconds = (await bytes_task) if bytes_task.done() else ([], 0.0)
        work.cancel()
        guard.cancel()
        stopped.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await work
        report = actor.report()
        report.update(
            child=args.child,
            bytes=sent,
            seconds=seconds,
            peers=peers_at_end,
            sealed=all(not n.insecure for n in actor.nodes),
        )
        emit("RESULT", report)
        return 0
    finally:
        with contextlib.suppress(Exception):
            await actor.close()


class Actor:
    """One child's part: its nodes, what it does in the window, what it reports."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.nodes: list[Any] = []

    def node_ids(self) -> list[str]:
        return [n.node_id for n in self.nodes]

    async def start(self) -> None:
        raise NotImplementedError

    async def run(self, window: Window) -> None:
        await asyncio.Event().wait()

    def report(self) -> dict[str, Any]:
        return {}

    async def close(self) -> None:
        for node in self.nodes:
            with contextlib.suppress(Exception):
                await node.stop()


# -- robots --------------------------------------------------------------------------------------


class RobotActor(Actor):
    """A robot as ``python -m wm_robots KIND`` runs it, watching its node for its own writes."""

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args)
        self.kind = args.child
        self.writes: list[list[Any]] = []  # [key, dot counter, time.time()]
        self.sizes: list[int] = []  # bytes of each snapshot JPEG
        self.runner: Any = None
        self.stop_runner = asyncio.Event()
        self.tasks: list[asyncio.Task[None]] = []

    async def start(self) -> None:
        from wm_robots.runner import make_runner
        from wm_robots.world import load_world
        from wmds.aio import Node
        from wmds.services import ontology as o

        config = make_config(self.args, self.kind, "robot", jaus_id=f"{JAUS[self.kind]}.1")
        node = Node(config)
        await node.start()
        self.nodes.append(node)
        self._stamp_writes(node, o.MAP if self.kind == "mapper" else o.SNAPSHOTS)
        extra: dict[str, Any] = {"seed": 1, "jaus_node": JAUS[self.kind]}
        if self.kind == "mapper":
            extra["explore"] = True
        self.runner = make_runner(self.kind, node, load_world(None), **extra)
        await self.runner.start()
        self.tasks.append(asyncio.create_task(self.runner.run(self.stop_runner)))

    def _stamp_writes(self, node: Any, topic: str) -> None:
        """Stamp the robot's writes of `topic`: time.time() just before its code hands the
        records to its node (`node.topic(topic).put` / `put_many`, which is how
        `GridPublisher` and `SnapshotStore` write), with the dots the node gave them."""
        original = node.topic
        writes, sizes = self.writes, self.sizes

        class Stamping:
            def __init__(self, handle: Any) -> None:
                self._handle = handle

            def __getattr__(self, name: str) -> Any:
                return getattr(self._handle, name)

            def put(self, key: str, value: Any) -> Any:
                stamp = time.time()
                record = self._handle.put(key, value)
                writes.append([record.key, record.dot.counter, stamp])
                if isinstance(value, dict) and isinstance(value.get("jpeg"), bytes):
                    sizes.append(len(value["jpeg"]))
                return record

            def put_many(self, items: Any) -> Any:
                stamp = time.time()
                records = self._handle.put_many(items)
                writes.extend([r.key, r.dot.counter, stamp] for r in records)
                return records

        def stamped_topic(name: str) -> Any:
            handle = original(name)
            return Stamping(handle) if name == topic else handle

        node.topic = stamped_topic

    def report(self) -> dict[str, Any]:
        stats = self.runner.stats
        return {
            "writes": self.writes,
            "ticks": stats.ticks,
            "overruns": stats.overruns,
            "skipped": stats.skipped,
            "max_tick_s": stats.max_tick_s,
            "snapshots": stats.snapshots,
            "map_publishes": stats.map_publishes,
            "jpeg_bytes": self.sizes,
        }

    async def close(self) -> None:
        self.stop_runner.set()
        for task in self.tasks:
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        if self.runner is not None:
            with contextlib.suppress(Exception):
                await self.runner.close()
        await super().close()


# -- consoles ------------------------------------------------------------------------------------


class ConsoleActor(Actor):
    """A console: a `ConsoleSession` on its own node, recording when each record arrives."""

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args)
        name, role, robot = next(c for c in CONSOLES if c[0] == args.name)
        self.name, self.role, self.robot = name, role, robot
        self.session: Any = None
        # first time.time() this console held (key -> {dot counter: time})
        self.seen: dict[str, dict[str, dict[int, float]]] = {"map": {}, "alerts": {}}
        self.snapshots: dict[str, float] = {}
        self.writes: list[list[Any]] = []  # this console's own measured writes
        self.refused: list[str] = []
        self.stack = contextlib.AsyncExitStack()
        self.pilot: Any = None

    async def start(self) -> None:
        from wm_console.services import ConsoleSession
        from wmds.aio import Node

        node = Node(make_config(self.args, self.name, self.role))
        await node.start()
        self.nodes.append(node)
        self.session = ConsoleSession(node, node, role=self.role, robot=self.robot, name=self.name)
        self.session.on_change(self._on_notice)
        await self.session.start()
        if self.args.ui:  # the real console on top, headless (Textual's pilot), rendering
            from wm_console.app import ConsoleApp

            app = ConsoleApp(self.session, close_session=False)
            self.pilot = await self.stack.enter_async_context(app.run_test(size=(160, 48)))
        self.session.update_position(random.uniform(1, 5), random.uniform(1, 5))

    def _held(self, table: str, topic: str, key: str, now: float) -> None:
        entry = self.nodes[0].topic(topic).get(key)
        if entry is None:
            return
        self.seen[table].setdefault(key, {}).setdefault(entry.winner.dot.counter, now)

    def _on_notice(self, notice: Any) -> None:
        from wm_console.services.models import AlertsChanged, MapChanged, SnapshotsChanged
        from wmds.services import ontology as o

        now = time.time()
        node = self.nodes[0]
        if isinstance(notice, MapChanged):
            if notice.reloaded:
                keys = node.topic(o.MAP).keys(o.TILES_PREFIX)
            else:
                keys = [o.tile_key(tx, ty) for tx, ty in notice.tiles]
            for key in keys:
                self._held("map", o.MAP, key, now)
        elif isinstance(notice, AlertsChanged):
            for who in notice.nodes:
                self._held("alerts", o.ALERTS, o.alert_key(who), now)
        elif isinstance(notice, SnapshotsChanged):
            for sid in notice.snapshots:
                key = o.snapshot_key(sid)
                if key in self.snapshots:
                    continue
                with contextlib.suppress(Exception):
                    if self.session.shots.get(sid) is not None:
                        self.snapshots[key] = now

    async def run(self, window: Window) -> None:
        from wmds.services import ontology as o

        await sleep_until(window.start)
        if self.name == "operator-1":  # alerts: start / clear every 2 s
            key, k = o.alert_key(self.nodes[0].node_id), 0
            while time.time() < window.end - ALERT_PERIOD_S:
                stamp = time.time()
                if k % 2 == 0:
                    self.session.start_alert(f"stress alert {k // 2}")
                else:
                    self.session.clear_own_alert()
                entry = self.nodes[0].topic(o.ALERTS).get(key)
                self.writes.append([key, entry.winner.dot.counter, stamp])
                k += 1
                await sleep_until(stamp + ALERT_PERIOD_S)
        elif self.name == "operator-2":  # snapshots: command the surveyor every 3 s
            while time.time() < window.end - SNAPSHOT_PERIOD_S:
                stamp = time.time()
                try:
                    self.session.take_snapshot()
                except Exception as exc:  # the surveyor not known yet: try again next time
                    self.refused.append(str(exc))
                await sleep_until(stamp + SNAPSHOT_PERIOD_S)
        await asyncio.Event().wait()

    def report(self) -> dict[str, Any]:
        acks: dict[str, Any] = {}
        if self.robot == "surveyor":
            with contextlib.suppress(Exception):
                view = self.session.robot_view()
                if view is not None and view.ack is not None:
                    acks = {"state": view.ack.state, "reason": view.ack.reason}
        return {
            "name": self.name,
            "seen": self.seen,
            "snapshots": self.snapshots,
            "writes": self.writes,
            "refused": self.refused[:3],
            "last_ack": acks,
            "ui_running": bool(self.pilot is not None and self.pilot.app.is_running),
        }

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            await self.stack.aclose()
        if self.session is not None:
            with contextlib.suppress(Exception):
                await self.session.close()
        await super().close()


# -- extra simulated instances ------------------------------------------------------------------


class ExtraActor(Actor):
    """`args.nodes` simulated WMDS instances: subscribed to everything, positions at 1 Hz."""

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args)
        self.worlds: list[Any] = []
        self.positions = 0
        self.task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        from wmds.aio import Node
        from wmds.services.world import WorldModel

        for i in range(self.args.first, self.args.first + self.args.nodes):
            node = Node(make_config(self.args, f"sim-{i}", "sim"))
            await node.start()
            self.nodes.append(node)
            world = WorldModel(node)
            world.set_info("sim", name=f"sim-{i}")
            self.worlds.append(world)
        self.task = asyncio.create_task(self._positions())

    async def _positions(self) -> None:
        """Each node writes its position once a second (spread over the second)."""
        phase = [random.random() for _ in self.worlds]
        start = time.time()
        tick = 0
        while True:
            for world, offset in sorted(zip(self.worlds, phase, strict=True), key=lambda p: p[1]):
                await sleep_until(start + tick * POSITION_PERIOD_S + offset)
                with contextlib.suppress(Exception):
                    world.set_location(random.uniform(0, 20), random.uniform(0, 20), 0.0)
                    self.positions += 1
            tick += 1

    def report(self) -> dict[str, Any]:
        return {"positions": self.positions}

    async def close(self) -> None:
        if self.task is not None:
            self.task.cancel()
            await asyncio.gather(self.task, return_exceptions=True)
        await super().close()


ROLE_OF_CHILD: dict[str, Callable[[argparse.Namespace], Actor]] = {
    "mapper": RobotActor,
    "surveyor": RobotActor,
    "console": ConsoleActor,
    "extra": ExtraActor,
}


# -- the parent ---------------------------------------------------------------------------------


class Child(ChildProcess):
    """One child process (its own process group)."""

    def __init__(self, kind: str, label: str, command: list[str]) -> None:
        super().__init__(command, cwd=ROOT, label=label, new_session=True)
        self.kind = kind  # robot, console, extra

    def peak_rss_mb(self) -> float | None:
        """VmHWM of the process (its peak resident set), MB; None once it has gone."""
        try:
            status = Path(f"/proc/{self.proc.pid}/status").read_text()
        except OSError:
            return None
        for line in status.splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
        return None

    def signal_group(self, signum: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signum)


def stop_children(children: list[Child]) -> None:
    """SIGTERM each child's process group, wait up to 5 s, SIGKILL what is left."""
    for child in children:
        if child.proc.stdin is not None:
            with contextlib.suppress(OSError):
                child.proc.stdin.close()
        child.signal_group(signal.SIGTERM)
    deadline = time.monotonic() + 5.0
    for child in children:
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        child.signal_group(signal.SIGKILL)  # anything of its group still there
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.proc.wait(timeout=2)
        if child.proc.stdout is not None:
            with contextlib.suppress(OSError):
                child.proc.stdout.close()


def lags(
    writes: list[list[Any]], consoles: list[dict[str, Any]], table: str, window: dict[str, float]
) -> tuple[list[float], int, int]:
    """(lag per write until the last console held it or a later version, writes counted,
    writes some console never got) for writes [key, counter, t] made inside the window."""
    out: list[float] = []
    counted = unconverged = 0
    for key, counter, stamp in writes:
        if not window["start"] <= stamp <= window["end"]:
            continue
        counted += 1
        last = stamp
        for console in consoles:
            held = console["seen"][table].get(key, {})
            times = [t for c, t in held.items() if int(c) >= counter]
            if not times:
                last = -1.0
                break
            last = max(last, min(times))
        if last < 0:
            unconverged += 1
        else:
            out.append(last - stamp)
    return out, counted, unconverged


def summary(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p99": None, "median": None, "max": None}
    return {
        "p99": round(percentile(values, 99), 4),
        "median": round(statistics.median(values), 4),
        "max": round(max(values), 4),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    extra = args.extra or (20 if args.quick else 50)
    window_s = args.window or (35.0 if args.quick else 60.0)
    settle_s = args.settle
    total = len(ROBOTS) + len(CONSOLES) + extra
    tmp = Path(tempfile.mkdtemp(prefix="wm-demo-bench-"))
    children: list[Child] = []
    try:
        from wmds.security import resolve_team_key

        resolved = resolve_team_key(None, False, {"WMDS_CONFIG_DIR": str(tmp / "config")})
        assert resolved.path is not None
        group, port = private_group()
        common = ["--data", str(tmp), "--group", group, "--port", str(port)]
        common += ["--team-key", str(resolved.path), "--total", str(total)]
        common += ["--timeout", str(args.discovery_timeout)]
        script = [sys.executable, str(Path(__file__).resolve())]
        log(
            f"{total} nodes: 2 robots, 4 consoles, {extra} extra ({PER_PROCESS} per process);"
            f" {group}:{port} on {IFACE}, sealed with a team key"
        )
        started = time.monotonic()
        for kind in ROBOTS:
            children.append(Child("robot", kind, [*script, "--child", kind, *common]))
        for name, _, _ in CONSOLES:
            command = [*script, "--child", "console", "--name", name, *common]
            command += ["--ui"] if args.ui else ["--no-ui"]
            children.append(Child("console", name, command))
        for first in range(0, extra, PER_PROCESS):
            count = min(PER_PROCESS, extra - first)
            command = [*script, "--child", "extra", "--first", str(first), "--nodes", str(count)]
            children.append(Child("extra", f"extra-{first}", [*command, *common]))
        for child in children:
            child.expect("UP", 60)
        log(f"{len(children)} processes up in {time.monotonic() - started:.1f} s; discovery...")
        peers = [child.expect("DISCOVERED", args.discovery_timeout + 30) for child in children]
        discovery_s = time.monotonic() - started
        min_peers = min(p for d in peers for p in d["peers"])
        log(f"discovery done in {discovery_s:.1f} s (fewest peers seen {min_peers}/{total - 1})")

        start = time.time() + args.warmup
        plan = {"start": start, "end": start + window_s, "settle_end": start + window_s + settle_s}
        for child in children:
            child.send(plan)
        log(f"warm-up {args.warmup:.0f} s, window {window_s:.0f} s, settle {settle_s:.0f} s")
        results: dict[str, dict[str, Any]] = {}
        for child in children:
            results[child.label] = child.expect("RESULT", plan["settle_end"] - time.time() + 30)
        rss: dict[str, float] = {}
        for child in children:
            peak = child.peak_rss_mb()
            if peak is not None:
                rss[child.kind] = round(max(rss.get(child.kind, 0.0), peak), 1)
        log("all children reported")
    finally:
        stop_children(children)
        shutil.rmtree(tmp, ignore_errors=True)

    consoles = [results[name] for name, _, _ in CONSOLES]
    tile_writes = [w for w in results["mapper"]["writes"] if w[0].startswith("/tiles/")]
    map_lags, map_writes, map_unconverged = lags(tile_writes, consoles, "map", plan)
    alert_writes = results["operator-1"]["writes"]
    alert_lags, alert_count, alert_unconverged = lags(alert_writes, consoles, "alerts", plan)
    snap_lags: list[float] = []
    snap_count = snap_unconverged = 0
    for key, _counter, stamp in results["surveyor"]["writes"]:
        if not plan["start"] <= stamp <= plan["end"]:
            continue
        snap_count += 1
        arrivals = [c["snapshots"].get(key) for c in consoles]
        if any(t is None for t in arrivals):
            snap_unconverged += 1
            continue
        snap_lags.append(max(max(t for t in arrivals if t is not None), stamp) - stamp)
    seconds = results["mapper"]["seconds"]
    by_kind: dict[str, float] = {}
    for child in children:
        r = results[child.label]
        by_kind[child.kind] = by_kind.get(child.kind, 0.0) + sum(r["bytes"]) / r["seconds"]
    map_s, alert_s, snap_s = summary(map_lags), summary(alert_lags), summary(snap_lags)
    sealed = all(r["sealed"] for r in results.values())
    surveyor_console = results["operator-2"]
    out: dict[str, Any] = {
        "nodes": total,
        "extra_nodes": extra,
        "map_lag_p99_s": map_s["p99"],
        "alert_lag_p99_s": alert_s["p99"],
        "snapshot_lag_p99_s": snap_s["p99"],
        "bytes_per_s_total": round(sum(by_kind.values()), 1),
        "max_rss_mb": rss,
        "goals_met": {
            "alert_lag_p99_s<=0.5": alert_s["p99"] is not None and alert_s["p99"] <= 0.5,
            "map_lag_p99_s<=2": map_s["p99"] is not None and map_s["p99"] <= 2.0,
            "snapshot_lag_p99_s<=3": snap_s["p99"] is not None and snap_s["p99"] <= 3.0,
        },
        "map_lag_median_s": map_s["median"],
        "map_lag_max_s": map_s["max"],
        "map_tile_writes": map_writes,
        "map_tile_writes_unconverged": map_unconverged,
        "alert_lag_median_s": alert_s["median"],
        "alert_lag_max_s": alert_s["max"],
        "alert_writes": alert_count,
        "alert_writes_unconverged": alert_unconverged,
        "snapshot_lag_median_s": snap_s["median"],
        "snapshot_lag_max_s": snap_s["max"],
        "snapshots": snap_count,
        "snapshots_unconverged": snap_unconverged,
        "snapshot_jpeg_bytes_mean": (
            round(statistics.mean(jpeg)) if (jpeg := results["surveyor"]["jpeg_bytes"]) else None
        ),
        "snapshot_command_errors": surveyor_console["refused"],
        "surveyor_last_ack": surveyor_console["last_ack"],
        "bytes_per_s_by_kind": {k: round(v, 1) for k, v in by_kind.items()},
        "window_s": round(seconds, 1),
        "discovery_s": round(discovery_s, 1),
        "min_peers": min(p for r in results.values() for p in r["peers"]),
        "processes": len(children),
        "robot_overruns": {k: results[k]["overruns"] for k in ROBOTS},
        "robot_ticks": {k: results[k]["ticks"] for k in ROBOTS},
        "extra_positions": sum(
            results[c.label]["positions"] for c in children if c.kind == "extra"
        ),
        "sealed": sealed,
        "console_ui": args.ui,
        "console_ui_running": [results[name]["ui_running"] for name, _, _ in CONSOLES],
        "quick": args.quick,
        "cpus": os.cpu_count(),
    }
    out["method"] = (
        f"{total} wmds.aio.Node on 127.0.0.1 (private random multicast group), "
        + ("sealed with a team key" if sealed else "NOT all sealed")
        + "; robots: MapperRunner (exploring) and SurveyorRunner in one process each (the code"
        " of python -m wm_robots, run in-process so the process can stamp its own writes);"
        " consoles: commander, operator-1 (mapper), operator-2 (surveyor), analyst, each a"
        " ConsoleSession on its own node in its own process"
        + (
            " with the real ConsoleApp on it, headless (Textual pilot, 160x48), rendering"
            " (lags are taken at the session's notices, before the screen paints);"
            if args.ui
            else " (no Textual UI);"
        )
        + f" {extra} extra nodes (role sim), {PER_PROCESS} per process, subscribed to all topics,"
        f" positions at 1 Hz. Window {window_s:.0f} s after discovery + {args.warmup:.0f} s"
        f" warm-up, {settle_s:.0f} s settle. One machine clock: map_lag = from time.time()"
        " in the mapper process just before GridPublisher hands each tile version (key, dot)"
        " to its node (node.topic('map') wrapped) to the time the LAST console's"
        " session MapChanged notice found that version or a later one held; alert_lag ="
        " operator-1 starts/clears its alert every 2 s (time.time() before the call) to the"
        " last console's AlertsChanged holding it; snapshot_lag = operator-2 commands the"
        " surveyor every 3 s, from time.time() just before the surveyor's"
        " SnapshotStore put (stamped the same way) to the last console's SnapshotsChanged"
        " finding it readable. Only writes inside the window; ones never seen by all"
        " consoles counted apart (*_unconverged). bytes ="
        " counters()['bytes_sent'] of every node over the window; max_rss_mb = VmHWM of each"
        " child process at the end, max per kind (an extra process holds 5 nodes)"
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 extra nodes, under ~90 s")
    parser.add_argument("--extra", type=int, default=0, help="extra nodes (default 20/50)")
    parser.add_argument("--window", type=float, default=0.0, help="window s (default 35/60)")
    parser.add_argument("--warmup", type=float, default=3.0, help="s after discovery (3)")
    parser.add_argument("--settle", type=float, default=5.0, help="s after the window (5)")
    parser.add_argument(
        "--no-ui",
        dest="ui",
        action="store_false",
        help="consoles as bare ConsoleSessions (default: the real ConsoleApp on each session,"
        " headless under Textual's pilot)",
    )
    parser.add_argument("--ui", action="store_true", default=True, help=argparse.SUPPRESS)
    parser.add_argument("--discovery-timeout", type=float, default=45.0, help=argparse.SUPPRESS)
    parser.add_argument("--child", choices=sorted(ROLE_OF_CHILD), help=argparse.SUPPRESS)
    for option in ("--data", "--group", "--team-key", "--name"):
        parser.add_argument(option, help=argparse.SUPPRESS)
    for option in ("--port", "--total", "--first", "--nodes"):
        parser.add_argument(option, type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--timeout", type=float, default=45.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        import logging

        logging.basicConfig(level=logging.WARNING, format=f"{args.child}: %(message)s")
        return asyncio.run(child_run(args))
    return run_parent(run, args, log, (signal.SIGTERM, signal.SIGHUP))


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
