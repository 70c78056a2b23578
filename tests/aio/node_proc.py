"""A node in its own process, for the multi-process tests (until `wmds run` exists).

``python -m tests.aio.node_proc team --name a --team a,b,c ...`` writes ``/from/<name>``, waits
until it holds the key of every team member, prints ``converged``, lingers so late members can
catch up from it, and exits 0 (1 after `--timeout` s). ``... writer ...`` puts ``/k/<i>`` for
i = 0, 1, 2, ... and prints ``put <i>`` after each put has returned, until it is killed.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

from wmds.aio import Node, NodeConfig


async def team(node: Node, names: list[str], timeout: float, linger: float) -> int:
    topic = node.topic("team")
    topic.put(f"/from/{node.name}", {"name": node.name, "id": node.node_id})
    wanted = sorted(f"/from/{name}" for name in names)
    deadline = time.monotonic() + timeout
    while topic.keys("/from") != wanted:
        if time.monotonic() > deadline:
            print(f"timeout: holds {topic.keys('/from')}", flush=True)
            return 1
        await asyncio.sleep(0.02)
    print("converged", flush=True)
    await asyncio.sleep(linger)
    return 0


async def writer(node: Node) -> int:
    topic = node.topic("log")
    i = 0
    while True:
        topic.put(f"/k/{i}", {"i": i})
        print(f"put {i}", flush=True)
        i += 1
        await asyncio.sleep(0)


async def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("mode", choices=["team", "writer"])
    parser.add_argument("--name", required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--group", required=True)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--team", default="")
    parser.add_argument("--timeout", type=float, default=10.0)
    parser.add_argument("--linger", type=float, default=1.5)
    args = parser.parse_args(argv)
    config = NodeConfig(
        name=args.name,
        data_dir=args.data,
        group=args.group,
        port=args.port,
        beacon_interval=0.2,
        replica_options={"request_jitter": 0.05, "request_min_interval": 0.2},
    )
    async with Node(config) as node:
        if args.mode == "writer":
            return await writer(node)
        return await team(node, args.team.split(","), args.timeout, args.linger)


if __name__ == "__main__":
    sys.exit(asyncio.run(main(sys.argv[1:])))
