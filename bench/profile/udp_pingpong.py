"""A raw UDP ping-pong between two processes on our nodes' sockets: the floor under our latency.

``python bench/profile/udp_pingpong.py [--samples N] [--gap S] [--loops asyncio,uvloop,blocking]
[--fsync]`` opens the sockets a node opens (`wmds.aio.sockets.open_sockets`: a private
multicast group on 127.0.0.1, loopback on) in a pinger (this process) and an echo (a child),
and for each loop sends N pings one at a time, `--gap` seconds apart (0.05: the 20/s of
bench_live, so the echo's loop is idle when a ping arrives; 0: back to back). It reports, in us:

- ``one_way``: the pinger's `time.monotonic_ns()` just before `sendto` until the echo's reader
  callback runs (CLOCK_MONOTONIC is one clock for the machine's processes): kernel, wake-up of
  the echo's loop, the loop's own work before the callback;
- ``reader_to_task``: the reader callback sets an `asyncio.Event` that a task waits on (as a
  node's reader wakes a `Watch`) until that task runs;
- ``rtt_half``: half the pinger's round trip (the echo answers from that task).

``blocking`` is no event loop at all (blocking `recvfrom`): the kernel's own floor. ``--fsync``
makes the pinger fsync a file right after each `sendto`, as our writer commits after sending.
The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from wmds.aio.loop import run as run_loop  # noqa: E402
from wmds.aio.sockets import NodeSockets, SocketOptions, open_sockets  # noqa: E402


def stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    ordered = sorted(values)
    return {
        "median": round(statistics.median(ordered), 1),
        "p90": round(ordered[int(0.9 * (len(ordered) - 1))], 1),
        "min": round(ordered[0], 1),
    }


def sockets_for(group: str, port: int) -> NodeSockets:
    return open_sockets(SocketOptions(group=group, port=port))


# -- the echo (child) -----------------------------------------------------------------------


async def echo_async(group: str, port: int) -> dict[str, Any]:
    socks = sockets_for(group, port)
    loop = asyncio.get_running_loop()
    own = socks.unicast_address
    one_way: list[float] = []
    to_task: list[float] = []
    ready = asyncio.Event()
    inbox: list[tuple[int, bytes, Any]] = []

    def on_read(sock: socket.socket) -> None:
        seen = time.monotonic_ns()
        while True:
            try:
                data, addr = sock.recvfrom(2048)
            except BlockingIOError:
                return
            if addr == own:
                continue
            inbox.append((seen, data, addr))
            ready.set()

    loop.add_reader(socks.multicast, on_read, socks.multicast)
    print("READY", flush=True)
    try:
        while True:
            await ready.wait()
            woke = time.monotonic_ns()
            ready.clear()
            batch, inbox[:] = list(inbox), []
            for seen, data, addr in batch:
                if data == b"stop":
                    return {"one_way": one_way, "reader_to_task": to_task}
                i, sent, measured = data.split()
                if measured == b"1":
                    one_way.append((seen - int(sent)) / 1000)
                    to_task.append((woke - seen) / 1000)
                socks.unicast.sendto(i, addr)
    finally:
        loop.remove_reader(socks.multicast)
        socks.close()


def echo_blocking(group: str, port: int) -> dict[str, Any]:
    socks = sockets_for(group, port)
    socks.multicast.setblocking(True)
    own = socks.unicast_address
    one_way: list[float] = []
    print("READY", flush=True)
    try:
        while True:
            data, addr = socks.multicast.recvfrom(2048)
            seen = time.monotonic_ns()
            if addr == own:
                continue
            if data == b"stop":
                return {"one_way": one_way, "reader_to_task": []}
            i, sent, measured = data.split()
            if measured == b"1":
                one_way.append((seen - int(sent)) / 1000)
            socks.unicast.sendto(i, addr)
    finally:
        socks.close()


# -- the pinger (this process) --------------------------------------------------------------


def fsync_after(path: Path | None) -> None:
    if path is not None:
        with path.open("ab") as file:
            file.write(b"x" * 64)
            file.flush()
            os.fsync(file.fileno())


async def ping_async(group: str, port: int, args: argparse.Namespace, sync: Path | None) -> list:
    socks = sockets_for(group, port)
    loop = asyncio.get_running_loop()
    waiting: list[asyncio.Future[bytes]] = []

    def on_reply(sock: socket.socket) -> None:
        while True:
            try:
                data, _ = sock.recvfrom(2048)
            except BlockingIOError:
                return
            if waiting and not waiting[0].done():
                waiting[0].set_result(data)

    loop.add_reader(socks.unicast, on_reply, socks.unicast)
    rtts: list[float] = []
    try:
        for i in range(args.samples + 20):
            future = loop.create_future()
            waiting[:] = [future]
            start = time.monotonic_ns()
            wire = f"{i} {start} {int(i >= 20)}".encode()
            socks.unicast.sendto(wire, socks.group_address)
            fsync_after(sync)
            try:
                await asyncio.wait_for(future, 1.0)
            except TimeoutError:
                continue
            if i >= 20:
                rtts.append((time.monotonic_ns() - start) / 2000)
            await asyncio.sleep(args.gap)
        socks.unicast.sendto(b"stop", socks.group_address)
    finally:
        loop.remove_reader(socks.unicast)
        socks.close()
    return rtts


def ping_blocking(group: str, port: int, args: argparse.Namespace, sync: Path | None) -> list:
    socks = sockets_for(group, port)
    socks.unicast.settimeout(1.0)
    rtts: list[float] = []
    try:
        for i in range(args.samples + 20):
            start = time.monotonic_ns()
            socks.unicast.sendto(f"{i} {start} {int(i >= 20)}".encode(), socks.group_address)
            fsync_after(sync)
            try:
                socks.unicast.recvfrom(2048)
            except TimeoutError:
                continue
            if i >= 20:
                rtts.append((time.monotonic_ns() - start) / 2000)
            if args.gap:
                time.sleep(args.gap)
        socks.unicast.sendto(b"stop", socks.group_address)
    finally:
        socks.close()
    return rtts


def one_loop(name: str, args: argparse.Namespace, sync: Path | None) -> dict[str, Any]:
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    port = 40000 + random.randrange(20000)
    command = [sys.executable, __file__, "--child", name, "--group", group, "--port", str(port)]
    child = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != "READY":
            raise RuntimeError(f"the {name} echo did not start")
        if name == "blocking":
            rtts = ping_blocking(group, port, args, sync)
        else:
            rtts = run_loop(ping_async(group, port, args, sync), loop=name)
        echo = json.loads(child.stdout.readline())
    finally:
        if child.poll() is None:
            child.terminate()
        child.wait()
    return {
        "one_way": stats(echo["one_way"]),
        "reader_to_task": stats(echo["reader_to_task"]),
        "rtt_half": stats(rtts),
        "samples": len(echo["one_way"]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--gap", type=float, default=0.05, help="s between pings (0.05: 20/s)")
    parser.add_argument("--loops", default="blocking,asyncio,uvloop")
    parser.add_argument("--fsync", action="store_true", help="the pinger fsyncs after sendto")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--group", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        if args.child == "blocking":
            result = echo_blocking(args.group, args.port)
        else:
            result = run_loop(echo_async(args.group, args.port), loop=args.child)
        print(json.dumps(result), flush=True)
        return 0
    out: dict[str, Any] = {"gap_s": args.gap, "fsync_after_send": args.fsync}
    with tempfile.TemporaryDirectory(prefix="udp-pingpong-") as tmp:
        sync = Path(tmp) / "fsync" if args.fsync else None
        for name in args.loops.split(","):
            out[name] = one_loop(name, args, sync)
            print(f"{name}: {out[name]}", file=sys.stderr, flush=True)
    out["load_average_1m"] = os.getloadavg()[0]
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
