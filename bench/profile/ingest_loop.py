"""Ingest between two of our nodes in one process, on asyncio's loop and on uvloop.

``python bench/profile/ingest_loop.py [--count N] [--batch B] [--loops asyncio,uvloop]`` puts N
records (`put_many` in batches of B, as bench_live) on one node and waits until a watcher of
the other has seen all of them (unsealed, unsigned, `--sync normal`: the loop's part is what is
looked at). For each loop: records/s, the sender's timer callbacks, and the node counters that
say whether the pacer's timer spun (``timer_spin``: a timer due at once, again and again). The
last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
for path in (ROOT, ROOT / "bench"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from live_nodes import make_node, private_group  # noqa: E402

from wmds.aio.loop import run as run_loop  # noqa: E402


async def ingest(args: argparse.Namespace, data: Path) -> dict[str, Any]:
    from wmds.aio.node import Node

    group, port = private_group()
    net = argparse.Namespace(group=group, port=port, team_key=None, team_dir=None, sync="normal")
    timers = [0]
    on_timer = Node._on_timer

    def counted(self: Node) -> None:
        if self.name == "sender":
            timers[0] += 1
        on_timer(self)

    Node._on_timer = counted  # type: ignore[method-assign]
    sender = make_node(net, "sender", data / "sender")
    receiver = make_node(net, "receiver", data / "receiver")
    await sender.start()
    await receiver.start()
    try:
        while not (sender.peers() and receiver.peers()):
            await asyncio.sleep(0.02)
        seen: set[str] = set()
        async with receiver.topic("bench").watch("/ing", maxsize=args.count + 100) as changes:
            topic = sender.topic("bench")
            timers[0] = 0
            start = time.perf_counter()
            for base in range(0, args.count, args.batch):
                topic.put_many(
                    (f"/ing/{j}", {"i": j, "v": "x" * 16})
                    for j in range(base, min(args.count, base + args.batch))
                )
                await asyncio.sleep(0)
            put_s = time.perf_counter() - start
            async with asyncio.timeout(60):
                async for change in changes:
                    seen.add(change.key)
                    if len(seen) >= args.count:
                        break
            elapsed = time.perf_counter() - start
        errors = sender.counters().get("errors", {})
        return {
            "items_per_s": round(args.count / elapsed),
            "put_s": round(put_s, 3),
            "seconds": round(elapsed, 3),
            "sender_timer_callbacks": timers[0],
            "sender_errors": errors,
        }
    finally:
        Node._on_timer = on_timer  # type: ignore[method-assign]
        await receiver.stop()
        await sender.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=20_000)
    parser.add_argument("--batch", type=int, default=500)
    parser.add_argument("--loops", default="asyncio,uvloop")
    args = parser.parse_args(argv)
    out: dict[str, Any] = {"count": args.count, "batch": args.batch}
    for k, name in enumerate(args.loops.split(",")):
        label = name if name not in out else f"{name}_{k}"  # a loop may be named twice
        with tempfile.TemporaryDirectory(prefix="wmds-ingest-loop-") as tmp:
            try:
                out[label] = run_loop(ingest(args, Path(tmp)), loop=name)
            except TimeoutError:
                out[label] = {"error": "not all records seen within 60 s"}
        print(f"{label}: {out[label]}", file=sys.stderr, flush=True)
    out["load_average_1m"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
