"""Scale benchmark: N real WMDS nodes on 127.0.0.1, convergence time of writes and bytes sent.

``python bench/bench_scale.py [--quick] [--insecure]`` prints progress to stderr and, as its
last line, one JSON object of the figures measured (see issue 3, §7; quick: 20 nodes, full: 50).

Method (also stated in the "method" key of the output):

- N nodes (`wmds.aio.Node`, the defaults of `NodeConfig` but a private multicast group and
  port on 127.0.0.1, beacon interval 1 s), several per child process (each node its own
  `Node` with its own sockets and data dir), to keep the CPU load reasonable on few cores.
- once every node knows the N - 1 others, the parent sends each child one schedule (a wall
  clock start time): an idle window, then W writes at ~2/s, each from a random node, then a
  settle time. The writer stamps `time.time()` in the value; every node's watcher records
  `time.time()` when it first sees each write key. All processes share the machine's clock,
  so seen - stamp is a valid one-way delay; a write's convergence time is the delay until the
  LAST of the N nodes saw it (its writer counts as seeing it at once).
- bytes per s per node: the nodes' `counters()["bytes_sent"]` over the idle window and over
  the write phase (first write until the end of the settle time), / nodes / seconds.

Child processes are this file run with ``--child nodes``; they report as JSON lines on stdout.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from live_nodes import ChildProcess, make_node, percentile, private_group, run_parent  # noqa: E402

TOPIC = "bench"
PREFIX = "/w"


def log(message: str) -> None:
    print(f"[bench_scale {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def emit(word: str, obj: dict[str, Any]) -> None:
    print(f"{word} " + json.dumps(obj), flush=True)


# -- the child: several nodes in one process ------------------------------------------------


async def sleep_until(wall: float) -> None:
    await asyncio.sleep(max(0.0, wall - time.time()))


async def child_nodes(args: argparse.Namespace) -> int:
    """Nodes `args.first` .. `args.first + args.nodes - 1` of `args.total`."""
    indexes = list(range(args.first, args.first + args.nodes))
    nodes = {i: make_node(args, f"n{i}", Path(args.data) / f"n{i}") for i in indexes}
    seen: dict[int, dict[str, float]] = {i: {} for i in indexes}
    tasks: list[asyncio.Task[None]] = []

    async def watcher(i: int, node: Any) -> None:
        async with node.topic(TOPIC).watch(PREFIX) as changes:
            async for change in changes:
                if change.entry is not None and change.key not in seen[i]:
                    seen[i][change.key] = time.time()

    try:
        for i, node in nodes.items():
            await node.start()
            tasks.append(asyncio.create_task(watcher(i, node)))
        deadline = time.monotonic() + args.timeout
        while not all(len(n.peers()) >= args.total - 1 for n in nodes.values()):
            if time.monotonic() > deadline:
                peers = [len(n.peers()) for n in nodes.values()]
                emit("RESULT", {"error": f"discovery incomplete after {args.timeout} s: {peers}"})
                return 1
            await asyncio.sleep(0.05)
        emit("DISCOVERED", {"first": args.first})

        line = await asyncio.get_running_loop().run_in_executor(None, sys.stdin.readline)
        plan = json.loads(line)

        def sent() -> list[int]:
            return [nodes[i].counters()["bytes_sent"] for i in indexes]

        await sleep_until(plan["idle_start"])
        idle_before, idle_t0 = sent(), time.time()
        await sleep_until(plan["idle_end"])
        idle_after, idle_t1 = sent(), time.time()

        stamps: dict[str, float] = {}
        for key, writer, at in plan["writes"]:
            if writer not in nodes:
                continue
            await sleep_until(at)
            stamp = time.time()
            nodes[writer].topic(TOPIC).put(key, {"t": stamp, "from": writer})
            stamps[key] = stamp
            seen[writer].setdefault(key, stamp)  # the writer has it at once
        peers = [len(nodes[i].peers()) for i in indexes]  # before any process stops (Leave)
        await sleep_until(plan["end"])
        run_after, run_t1 = sent(), time.time()
        emit(
            "RESULT",
            {
                "first": args.first,
                "idle_bytes": [b - a for a, b in zip(idle_before, idle_after, strict=True)],
                "idle_seconds": idle_t1 - idle_t0,
                "run_bytes": [b - a for a, b in zip(idle_after, run_after, strict=True)],
                "run_seconds": run_t1 - idle_t1,
                "stamps": stamps,
                "seen": {str(i): seen[i] for i in indexes},
                "peers": peers,
                "sealed": not nodes[indexes[0]].insecure,
            },
        )
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for node in nodes.values():
            await node.stop()
    return 0


# -- the parent -----------------------------------------------------------------------------


class Child(ChildProcess):
    """One child process of nodes."""

    def __init__(self, command: list[str]) -> None:
        super().__init__(command, cwd=ROOT)

    def expect(self, word: str, timeout: float, *, also: tuple[str, ...] = ("RESULT",)) -> Any:
        out = super().expect(word, timeout, also=also)
        if "error" in out:
            raise RuntimeError(f"a child: {out['error']}")
        return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    total = args.nodes or (20 if args.quick else 50)
    per_proc = args.per_process
    n_writes = 30 if args.quick else 100
    interval = 0.5  # ~2 writes/s
    idle_s = 10.0
    settle_s = 3.0
    tmp = Path(tempfile.mkdtemp(prefix="wmds-scale-"))
    children: list[Child] = []
    try:
        group, port = private_group()
        common = ["--data", str(tmp), "--group", group, "--port", str(port)]
        common += ["--total", str(total), "--timeout", "60"]
        if not args.insecure:
            from wmds.security import resolve_team_key

            env = {"WMDS_CONFIG_DIR": str(tmp / "config")}
            resolved = resolve_team_key(None, False, env)
            assert resolved.path is not None
            common += ["--team-key", str(resolved.path)]
        firsts = list(range(0, total, per_proc))
        log(f"{total} nodes in {len(firsts)} processes ({per_proc} per process), {group}:{port}")
        started = time.monotonic()
        script = str(Path(__file__).resolve())
        for first in firsts:
            count = min(per_proc, total - first)
            command = [sys.executable, script, "--child", "nodes", *common]
            command += ["--first", str(first), "--nodes", str(count)]
            children.append(Child(command))
        for child in children:
            child.expect("DISCOVERED", 90)
        discovery_s = time.monotonic() - started
        log(f"all {total} nodes discovered each other in {discovery_s:.1f} s; idle {idle_s:.0f} s")

        t0 = time.time() + 1.0
        writes = []
        at = t0 + idle_s + 0.5
        for k in range(n_writes):
            writes.append([f"{PREFIX}/{k}", random.randrange(total), at])
            at += interval * random.uniform(0.8, 1.2)
        end = at + settle_s
        plan = {"idle_start": t0, "idle_end": t0 + idle_s, "writes": writes, "end": end}
        for child in children:
            child.send(plan)
        results = [child.expect("RESULT", end - time.time() + 30) for child in children]
        log("all children reported")
    finally:
        for child in children:
            child.close()
        shutil.rmtree(tmp, ignore_errors=True)

    stamps: dict[str, float] = {}
    seen: dict[str, dict[str, float]] = {}
    for r in results:
        stamps.update(r["stamps"])
        seen.update(r["seen"])
    converge: list[float] = []
    missed = 0  # (write, node) pairs never seen by the end
    unconverged = 0  # writes some node never saw
    for key, stamp in stamps.items():
        times = [node_seen.get(key) for node_seen in seen.values()]
        missing = sum(1 for t in times if t is None)
        if missing:
            missed += missing
            unconverged += 1
            continue
        converge.append(max(t for t in times if t is not None) - stamp)
    idle_rates = [b / r["idle_seconds"] for r in results for b in r["idle_bytes"]]
    run_rates = [b / r["run_seconds"] for r in results for b in r["run_bytes"]]
    sealed = all(r["sealed"] for r in results)
    out: dict[str, Any] = {
        "nodes": total,
        "converge_p99_s": round(percentile(converge, 99), 4) if converge else None,
        "converge_median_s": round(statistics.median(converge), 4) if converge else None,
        "converge_max_s": round(max(converge), 4) if converge else None,
        "writes": len(stamps),
        "writes_converged": len(converge),
        "writes_unconverged": unconverged,
        "missed_node_writes": missed,
        "bytes_per_s_per_node": round(statistics.mean(run_rates), 1),
        "idle_bytes_per_s_per_node": round(statistics.mean(idle_rates), 1),
        "idle_bytes_per_s_max_node": round(max(idle_rates), 1),
        "idle_seconds": round(results[0]["idle_seconds"], 1),
        "run_seconds": round(results[0]["run_seconds"], 1),
        "discovery_s": round(discovery_s, 1),
        "min_peers": min(p for r in results for p in r["peers"]),
        "processes": len(results),
        "sealed": sealed,
        "quick": args.quick,
    }
    out["method"] = (
        f"{total} wmds.aio.Node on 127.0.0.1 (private multicast group), {per_proc} nodes per"
        f" child process (each its own Node, sockets, data dir), beacon 1 s, "
        + ("sealed with TeamSealer (team key)" if sealed else "INSECURE (PlainSealer)")
        + f"; after all discovered: {idle_s:.0f} s idle, then {n_writes} writes at ~2/s from"
        " random nodes, then {:.0f} s settle; a write's convergence = time.time() when the LAST"
        " node's watcher saw it - time.time() stamped by the writer (same machine clock), p99"
        " and median over writes (writes not seen by all are counted apart, not in p99);"
        " bytes_per_s_per_node = sum of counters()['bytes_sent'] over the write phase (first"
        " write to end of settle) / nodes / s; idle figure over the idle window".format(settle_s)
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 nodes, under ~90 s")
    parser.add_argument("--insecure", action="store_true", help="nodes without sealing")
    parser.add_argument("--nodes", type=int, default=0, help="number of nodes (default 20/50)")
    parser.add_argument("--per-process", type=int, default=5, help="nodes per child process")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    for option in ("--data", "--group", "--team-key"):
        parser.add_argument(option, help=argparse.SUPPRESS)
    for option in ("--port", "--total", "--first"):
        parser.add_argument(option, type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--timeout", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        if args.child != "nodes":
            parser.error(f"unknown child role {args.child!r}")
        return asyncio.run(child_nodes(args))
    return run_parent(run, args, log)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
