"""What a forged datagram costs a receiver: a timing script, not a test.

Run as ``python -m tests.security.forgery_cost [--live]``. It prints the microseconds
`TeamSealer.open` spends per datagram (the best of 5 rounds of N) for junk, for forgeries
(the team's key id copied from the air, a new sender id each) with and without the budget of
failed decryptions, and for a teammate's genuine datagrams alone and amid a flood. ``--live``
also floods a live node on 127.0.0.1 with 100k forgeries from another process, as fast as it
can send them, while a teammate writes every 10 ms, and prints how late the writes arrive
(p50, p99, max). It runs on versions without the budget
too (their ``open`` takes the datagram only), for before/after figures.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import inspect
import os
import socket
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from wmds.security import MemoryNonceSource, SealError, TeamSealer, key_id
from wmds.security.seal import FORMAT_TAG

KEY = bytes(range(32))
N = 20_000
ROUNDS = 5


def forged(n: int, team: bytes, size: int = 100) -> bytes:
    sender = f"forger-{n:07d}".encode()
    header = bytes([FORMAT_TAG]) + team + bytes([len(sender)]) + sender + (1).to_bytes(8, "big")
    return header + os.urandom(size)


def best_us(run: Callable[[], int]) -> float:
    """Microseconds per datagram of `run` (which returns how many it opened), best round."""
    times = []
    for _ in range(ROUNDS):
        start = time.perf_counter()
        count = run()
        times.append((time.perf_counter() - start) / count * 1e6)
    return min(times)


def micro() -> dict[str, float]:
    with_time = "now" in inspect.signature(TeamSealer.open).parameters
    results: dict[str, float] = {}

    def opener() -> TeamSealer:
        return TeamSealer(KEY, "rx", MemoryNonceSource())

    def drop_all(rx: TeamSealer, data: list[bytes], timed: bool, source: Any) -> int:
        open_: Any = rx.open
        for n, datagram in enumerate(data):
            try:
                if timed:
                    open_(datagram, source(n), n * 1e-5)
                else:
                    open_(datagram)
            except SealError:
                pass
        return len(data)

    team = key_id(KEY)
    junk = [os.urandom(120) for _ in range(N)]
    fakes = [forged(n, team) for n in range(N)]
    rx = opener()
    results["junk"] = best_us(lambda: drop_all(rx, junk, False, None))
    results["forged, no budget"] = best_us(lambda: drop_all(opener(), fakes, False, None))
    if with_time:
        results["forged, one source, budget"] = best_us(
            lambda: drop_all(opener(), fakes, True, lambda n: ("10.0.0.66", 4000))
        )
        results["forged, a new source each, budget"] = best_us(
            lambda: drop_all(opener(), fakes, True, lambda n: (f"10.9.{n >> 8 & 255}.{n & 255}", n))
        )
    tx = TeamSealer(KEY, "tx", MemoryNonceSource())

    def genuine(flood: bool) -> int:
        rx = opener()
        good = [tx.seal(b"x" * 100) for _ in range(N // 10)]
        open_: Any = rx.open
        open_(good[0])
        for n, datagram in enumerate(good[1:]):
            if flood:
                drop_all(rx, fakes[n * 9 : n * 9 + 9], with_time, lambda n: ("10.0.0.66", 4000))
            start = time.perf_counter()
            if with_time:
                open_(datagram, ("10.0.0.1", 47070), n * 1e-4)
            else:
                open_(datagram)
            timings.append(time.perf_counter() - start)
        return len(good) - 1

    for flood in (False, True):
        timings: list[float] = []
        genuine(flood)
        name = "teammate amid a flood" if flood else "teammate"
        results[name] = statistics.median(timings) * 1e6
    return results


def flood(host: str, port: int, count: int) -> None:
    """Send `count` forgeries to (host, port) as fast as the socket takes them."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    team = key_id(KEY)
    fakes = [forged(n, team) for n in range(count)]
    print("ready", flush=True)
    sys.stdin.readline()
    for datagram in fakes:
        sock.sendto(datagram, (host, port))
    sock.close()


async def live(flood_size: int = 100_000) -> dict[str, Any]:
    """A teammate writes every 10 ms while another process floods the receiver with
    `flood_size` forgeries as fast as it can."""
    from wmds.aio import Node, NodeConfig
    from wmds.security import ResolvedKey, make_sealer

    resolved = ResolvedKey(KEY, None, False, False, "timing")

    def factory(node_id: str, data_dir: Path) -> Any:
        return make_sealer(resolved, node_id, data_dir)

    with tempfile.TemporaryDirectory() as tmp:
        port = 40000 + os.getpid() % 20000
        group = f"239.255.{os.getpid() % 250}.{os.getpid() % 200 + 1}"

        def config(name: str) -> NodeConfig:
            return NodeConfig(
                name=name, data_dir=Path(tmp) / name, group=group, port=port, sealer=factory
            )

        async with Node(config("writer")) as writer, Node(config("reader")) as reader:
            while not (writer.peers() and reader.peers()):
                await asyncio.sleep(0.05)
            loop = asyncio.get_running_loop()
            written: dict[str, float] = {}
            lags: list[float] = []
            watch = reader.topic("pois").watch("/lag/")

            async def consume() -> None:
                async for change in watch:
                    lags.append(loop.time() - written[change.key])

            consumer = asyncio.create_task(consume())
            host, fport = reader.unicast_address
            child = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "tests.security.forgery_cost",
                "--flood",
                f"{host}:{fport}:{flood_size}",
                stdin=asyncio.subprocess.PIPE,
                stdout=asyncio.subprocess.PIPE,
            )
            assert child.stdin is not None and child.stdout is not None
            await child.stdout.readline()  # its forgeries are made
            child.stdin.write(b"go\n")
            await child.stdin.drain()
            started = loop.time()
            n = 0
            while child.returncode is None or n < 10:
                key = f"/lag/{n}"
                written[key] = loop.time()
                writer.topic("pois").put(key, {"n": n})
                n += 1
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(child.wait(), 0.01)
            flood_s = loop.time() - started
            deadline = loop.time() + 10
            while len(lags) < len(written) and loop.time() < deadline:
                await asyncio.sleep(0.05)
            consumer.cancel()
            counters = reader.counters()
    lags.sort()
    return {
        "flood s (sender side)": flood_s,
        "datagrams received": counters["datagrams_received"],
        "writes": len(written),
        "arrived": len(lags),
        "lag p50 s": lags[len(lags) // 2],
        "lag p99 s": lags[min(len(lags) - 1, int(len(lags) * 0.99))],
        "lag max s": lags[-1],
        **{f"dropped {k}": v for k, v in sorted(counters["dropped"].items()) if "seal" in k},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--live", action="store_true", help="also flood a live node")
    parser.add_argument("--flood", metavar="HOST:PORT:COUNT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.flood:
        host, port, count = args.flood.split(":")
        flood(host, int(port), int(count))
        return
    for name, value in micro().items():
        print(f"{name:38} {value:8.2f} us/datagram")
    if args.live:
        for name, value in asyncio.run(live()).items():
            print(f"{name:38} {value:8.3f}" if isinstance(value, float) else f"{name:38} {value}")


if __name__ == "__main__":
    main()
