"""Live benchmarks of WMDS nodes against eclipse-zenoh, between real processes on 127.0.0.1.

``python bench/bench_live.py [--quick] [--insecure]`` prints progress to stderr and, as its
last line, one JSON object of the figures measured (see docs/performance.md and issue 3, §7).

Method (also stated in the "method" key of the output):

- latency: a pinger process puts a ping holding `time.monotonic_ns()` taken just before the
  put; the watcher (subscriber) of an echo process that sees it reads the same clock (on
  Linux CLOCK_MONOTONIC is one clock for every process of the machine): latency = the
  difference, a put on A until a watch on B sees it. The echo then puts a pong that the
  pinger waits for before the next ping, so pings go out one at a time at a low rate; half
  that round trip is reported too (``rtt_half_*``): it also holds the pinger's own work after
  its send (our put's fsync, in particular, which the team does not wait for).
- ingest: a burst of N small records (distinct keys) from one process to another; the time is
  from the first put until the sender sees the receiver's acknowledgement that it has seen
  all N (so it includes one extra one-way hop). Ours writes with `put_many` in batches.
- idle: 10 of our nodes in 2 processes, after they all discovered each other, bytes sent per
  node per second from `node.counters()["bytes_sent"]`, beacon interval 1 s.

Our nodes are sealed with the real team key (TeamSealer, ChaCha20-Poly1305) unless
``--insecure``; they use the defaults of `NodeConfig` but for a private multicast group and
port on 127.0.0.1. Child processes are this file run with ``--child ROLE``. ``--loop uvloop``
runs our children on uvloop (`wmds.aio.loop`; the default is asyncio's loop, as `wmds run`);
``--profile DIR`` runs them under ``py-spy record`` (bench/profile/top_frames.py reads it).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from live_nodes import (  # noqa: E402
    ChildProcess,
    make_node,
    make_team,
    percentile,
    private_group,
    run_parent,
)

from wmds.aio.loop import CHOICES, LoopChoiceError, loop_name  # noqa: E402
from wmds.aio.loop import run as run_loop  # noqa: E402

TOPIC = "bench"


def log(message: str) -> None:
    print(f"[bench_live {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def emit(obj: dict[str, Any]) -> None:
    """A child's result: one JSON line on stdout, prefixed so the parent can find it."""
    print("RESULT " + json.dumps(obj), flush=True)


# -- our nodes (children) -------------------------------------------------------------------


async def wait_peers(nodes: list[Any], count: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(len(node.peers()) >= count for node in nodes):
            return True
        await asyncio.sleep(0.05)
    return False


async def child_ours_echo(args: argparse.Namespace) -> int:
    """Node B: echoes every /ping as /pong; counts /ing/* and acknowledges all N on /ingack."""
    node = make_node(args, "echo", Path(args.data) / "echo")
    await node.start()
    try:
        topic = node.topic(TOPIC)
        seen: set[str] = set()
        one_way_us: list[float] = []
        done = asyncio.Event()

        async def echo() -> None:
            async with topic.watch("/ping") as changes:
                async for change in changes:
                    seen_ns = time.monotonic_ns()
                    if change.local or change.entry is None or change.entry.value is None:
                        continue
                    ping = change.entry.value
                    if ping.get("measured"):
                        one_way_us.append((seen_ns - ping["t"]) / 1000.0)
                    topic.put("/pong", dict(ping))  # at once: the echo

        async def ingest() -> None:
            # One timeout for the whole burst, not one per change (`wait_for` makes a task per
            # call, which would cost the receiver more than the node's own work).
            async with topic.watch("/ing", maxsize=args.count + 100) as changes:
                first = await anext(changes, None)
                if first is not None:
                    seen.add(first.key)
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(args.timeout):
                            async for change in changes:
                                seen.add(change.key)
                                if len(seen) >= args.count:
                                    break
            topic.put("/ingack", {"seen": len(seen)})
            done.set()

        tasks = [asyncio.create_task(echo()), asyncio.create_task(ingest())]
        print("READY {}", flush=True)
        await done.wait()
        await asyncio.sleep(1.0)  # let the ack go out (and be re-sent on request if lost)
        emit({"seen": len(seen), "one_way_us": one_way_us, "counters": node.counters()})
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    finally:
        await node.stop()
    return 0


async def child_ours_ping(args: argparse.Namespace) -> int:
    """Node A: pings at a low rate (latency = RTT / 2), then the ingest burst."""
    node = make_node(args, "ping", Path(args.data) / "ping")
    await node.start()
    try:
        topic = node.topic(TOPIC)
        if not await wait_peers([node], 1, 15.0):
            emit({"error": "the echo node was not discovered"})
            return 1
        pongs = topic.watch("/pong")
        acks = topic.watch("/ingack")

        put_ns: list[int] = []

        async def ping(i: int, timeout: float, measured: bool = False) -> float | None:
            start = time.perf_counter_ns()
            topic.put("/ping", {"i": i, "t": time.monotonic_ns(), "measured": measured})
            put_ns.append(time.perf_counter_ns() - start)  # the put's own time (sent, saved)
            deadline = time.monotonic() + timeout
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                try:
                    change = await asyncio.wait_for(pongs.__anext__(), left)
                except TimeoutError:
                    return None
                value = change.entry.value if change.entry is not None else None
                if value is not None and value.get("i") == i:
                    return (time.perf_counter_ns() - start) / 1000.0

        # warm up until the echo answers (its watch is set, both sides know each other)
        i = 0
        for _ in range(100):
            i += 1
            if await ping(i, 0.3) is not None:
                break
        else:
            emit({"error": "no echo within the warm-up"})
            return 1
        for _ in range(10):
            i += 1
            await ping(i, 1.0)
        rtts: list[float] = []
        timeouts = 0
        interval = 1.0 / args.rate
        next_at = time.monotonic()
        put_ns.clear()
        for _ in range(args.samples):
            i += 1
            rtt = await ping(i, 2.0, measured=True)
            if rtt is None:
                timeouts += 1
            else:
                rtts.append(rtt)
            next_at += interval
            await asyncio.sleep(max(0.0, next_at - time.monotonic()))
        log(f"ours: {len(rtts)} round trips, {timeouts} timed out")

        # ingest: N records in put_many batches; done when the ack arrives
        n, batch = args.count, args.batch
        start = time.perf_counter()
        for base in range(0, n, batch):
            topic.put_many(
                (f"/ing/{j}", {"i": j, "v": "x" * 16}) for j in range(base, min(n, base + batch))
            )
            await asyncio.sleep(0)  # let the node read datagrams between batches
        put_s = time.perf_counter() - start
        ack = None
        try:
            change = await asyncio.wait_for(acks.__anext__(), args.timeout + 10.0)
            ack = change.entry.value if change.entry is not None else None
        except TimeoutError:
            pass
        elapsed = time.perf_counter() - start
        emit(
            {
                "rtt_us": rtts,
                "timeouts": timeouts,
                "put_us": statistics.median(put_ns) / 1000.0 if put_ns else None,
                "ingest_s": elapsed if ack is not None else None,
                "ingest_put_s": put_s,
                "ingest_seen": ack["seen"] if ack is not None else None,
                "sealed": not node.insecure,
                "counters": node.counters(),
            }
        )
        pongs.close()
        acks.close()
    finally:
        await node.stop()
    return 0


async def child_idle(args: argparse.Namespace) -> int:
    """`--nodes` idle nodes in this process; bytes sent per node per s once all peers known."""
    names = [f"idle{args.index}-{k}" for k in range(args.nodes)]
    nodes = [make_node(args, name, Path(args.data) / name) for name in names]
    try:
        for node in nodes:
            await node.start()
        ok = await wait_peers(nodes, args.total - 1, 30.0)
        if not ok:
            emit({"error": f"not all {args.total} nodes discovered each other"})
            return 1
        print("discovered", flush=True)
        await asyncio.sleep(1.5)  # past the joins' extra traffic
        before = [node.counters()["bytes_sent"] for node in nodes]
        t0 = time.monotonic()
        await asyncio.sleep(args.duration)
        after = [node.counters()["bytes_sent"] for node in nodes]
        seconds = time.monotonic() - t0
        peers = [len(node.peers()) for node in nodes]
        emit(
            {
                "bytes_per_s": [(b - a) / seconds for a, b in zip(before, after, strict=True)],
                "seconds": seconds,
                "peers": peers,
                "sealed": not nodes[0].insecure,
            }
        )
    finally:
        for node in nodes:
            await node.stop()
    return 0


# -- zenoh (children) -----------------------------------------------------------------------


def zenoh_session(listen: str | None, connect: str | None) -> Any:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(config)


def child_zenoh_echo(args: argparse.Namespace) -> int:
    import zenoh

    session = zenoh_session(f"tcp/127.0.0.1:{args.zport}", None)
    try:
        pong = session.declare_publisher(
            "bench/pong", congestion_control=zenoh.CongestionControl.BLOCK
        )
        ack = session.declare_publisher(
            "bench/ingack", congestion_control=zenoh.CongestionControl.BLOCK
        )
        seen: set[bytes] = set()
        one_way_us: list[float] = []
        lock = threading.Lock()
        done = threading.Event()
        first: list[float] = []

        def on_ping(sample: Any) -> None:
            seen_ns = time.monotonic_ns()
            payload = sample.payload.to_bytes()
            _, sent_ns, measured = payload.split()
            if measured == b"1":
                with lock:
                    one_way_us.append((seen_ns - int(sent_ns)) / 1000.0)
            pong.put(payload)  # at once: the echo

        def on_ing(sample: Any) -> None:
            with lock:
                if not first:
                    first.append(time.monotonic())
                seen.add(sample.payload.to_bytes())
                if len(seen) >= args.count:
                    done.set()

        subs = [
            session.declare_subscriber("bench/ping", on_ping),
            session.declare_subscriber("bench/ing", on_ing),
        ]
        print("READY {}", flush=True)
        while not done.wait(0.1):
            if first and time.monotonic() > first[0] + args.timeout:
                break
        with lock:
            count = len(seen)
        ack.put(json.dumps({"seen": count}).encode())
        time.sleep(1.0)
        with lock:
            emit({"seen": count, "one_way_us": list(one_way_us)})
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    return 0


def child_zenoh_ping(args: argparse.Namespace) -> int:
    import zenoh

    session = zenoh_session(None, f"tcp/127.0.0.1:{args.zport}")
    try:
        block = zenoh.CongestionControl.BLOCK
        ping_pub = session.declare_publisher("bench/ping", congestion_control=block)
        ing_pub = session.declare_publisher("bench/ing", congestion_control=block)
        latest: list[bytes] = [b""]
        got = threading.Event()

        def on_pong(sample: Any) -> None:
            latest[0] = sample.payload.to_bytes()
            got.set()

        pongs = session.declare_subscriber("bench/pong", on_pong)
        acks = session.declare_subscriber("bench/ingack")

        def ping(i: int, timeout: float, measured: bool = False) -> float | None:
            got.clear()
            start = time.perf_counter_ns()
            want = f"{i} {time.monotonic_ns()} {int(measured)}".encode()
            ping_pub.put(want)
            deadline = time.monotonic() + timeout
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not got.wait(left):
                    return None
                end = time.perf_counter_ns()
                if latest[0] == want:
                    return (end - start) / 1000.0
                got.clear()

        i = 0
        for _ in range(100):
            i += 1
            if ping(i, 0.3) is not None:
                break
        else:
            emit({"error": "no zenoh echo within the warm-up"})
            return 1
        for _ in range(10):
            i += 1
            ping(i, 1.0)
        rtts: list[float] = []
        timeouts = 0
        interval = 1.0 / args.rate
        next_at = time.monotonic()
        for _ in range(args.samples):
            i += 1
            rtt = ping(i, 2.0, measured=True)
            if rtt is None:
                timeouts += 1
            else:
                rtts.append(rtt)
            next_at += interval
            time.sleep(max(0.0, next_at - time.monotonic()))
        log(f"zenoh: {len(rtts)} round trips, {timeouts} timed out")

        n = args.count
        start = time.perf_counter()
        for j in range(n):
            ing_pub.put(json.dumps({"i": j, "v": "x" * 16}).encode())
        put_s = time.perf_counter() - start
        ack = None
        deadline = time.monotonic() + args.timeout + 10.0
        while time.monotonic() < deadline:
            sample = acks.try_recv()
            if sample is not None:
                ack = json.loads(sample.payload.to_bytes())
                break
            time.sleep(0.0002)
        elapsed = time.perf_counter() - start
        emit(
            {
                "rtt_us": rtts,
                "timeouts": timeouts,
                "ingest_s": elapsed if ack is not None else None,
                "ingest_put_s": put_s,
                "ingest_seen": ack["seen"] if ack is not None else None,
            }
        )
        for obj in (pongs, acks, ping_pub, ing_pub):
            obj.undeclare()
    finally:
        session.close()
    return 0


# -- the parent -----------------------------------------------------------------------------


PROFILE_DIR: Path | None = None  # --profile: our children run under `py-spy record`


@contextlib.contextmanager
def children(common: list[str]) -> Iterator[Callable[..., ChildProcess]]:
    """``spawn(role, *args)`` starts this file as ``--child role``; all are closed at exit."""
    spawned: list[ChildProcess] = []

    def spawn(role: str, *extra: str) -> ChildProcess:
        command = [sys.executable, str(Path(__file__).resolve()), "--child", role]
        if PROFILE_DIR is not None and role.startswith("ours-"):
            # --nonblocking: py-spy reads the stacks without stopping the child, so the
            # profile does not add its own pauses to the latencies it explains.
            out = PROFILE_DIR / f"{role}.txt"
            spy = [str(Path(sys.executable).with_name("py-spy")), "record", "--nonblocking"]
            command = [*spy, "--format", "raw", "--rate", "500", "-o", str(out), "--", *command]
        child = ChildProcess([*command, *common, *extra], cwd=ROOT, label=f"child {role}")
        spawned.append(child)
        return child

    try:
        yield spawn
    finally:
        for child in spawned:
            if PROFILE_DIR is not None:  # let py-spy write its file (a SIGTERM loses it)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.proc.wait(timeout=30)
            child.close()


def result_of(child: ChildProcess, timeout: float) -> dict[str, Any]:
    out = child.expect("RESULT", timeout)
    if "error" in out:
        raise RuntimeError(f"{child.label}: {out['error']}")
    return out


def ping_pong(
    common: list[str], side: str, net: list[str], load: list[str], timeout: float, *extra: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run `side`'s echo and ping children ("ours" or "zenoh"); their results."""
    with children(common) as spawn:
        echo = spawn(f"{side}-echo", *net, *load)
        echo.expect("READY", 20)
        ping = spawn(f"{side}-ping", *net, *load, *extra)
        return result_of(ping, timeout), result_of(echo, 30)


def signature_costs(credential_file: Path, rounds: int = 2000) -> dict[str, float]:
    """The median cost of signing and of checking one record as the nodes do it: a ping's
    `signing_bytes`, the member's Ed25519 key (`cryptography`)."""
    from wmds.core.codec import signing_bytes
    from wmds.core.dot import Dot
    from wmds.core.record import Record
    from wmds.core.vclock import VersionVector
    from wmds.security.authority import verify_signature
    from wmds.security.team_dir import load_credential

    credential = load_credential(credential_file)
    record = Record(
        TOPIC,
        "/ping",
        {"i": 1, "t": time.monotonic_ns()},
        Dot(credential.member, 1),
        VersionVector(),
    )
    payload = signing_bytes(record)
    sign, verify = [], []
    signature = b""
    for _ in range(rounds):
        t0 = time.perf_counter_ns()
        signature = credential.sign(signing_bytes(record))
        t1 = time.perf_counter_ns()
        ok = verify_signature(credential.public_key, signing_bytes(record), signature)
        t2 = time.perf_counter_ns()
        assert ok
        sign.append((t1 - t0) / 1000)
        verify.append((t2 - t1) / 1000)
    assert len(signature) == 64 and payload
    return {
        "sign_us_per_record": round(statistics.median(sign), 1),
        "verify_us_per_record": round(statistics.median(verify), 1),
    }


def private_net() -> list[str]:
    group, port = private_group()
    return ["--group", group, "--port", str(port)]


def run(args: argparse.Namespace) -> dict[str, Any]:
    global PROFILE_DIR
    if args.profile:
        PROFILE_DIR = Path(args.profile).resolve()
        PROFILE_DIR.mkdir(parents=True, exist_ok=True)
    loop = loop_name(args.loop)
    quick = args.quick
    samples = 200 if quick else 1000
    rate = 20.0
    count = 20_000 if quick else 100_000
    idle_s = 10.0 if quick else 30.0
    tmp = Path(tempfile.mkdtemp(prefix="wmds-bench-"))
    try:
        common = ["--data", str(tmp), "--timeout", "20", "--sync", args.sync, "--loop", loop]
        sealed = not args.insecure
        if sealed:
            from wmds.security import resolve_team_key

            config_dir = tmp / "config"
            resolved = resolve_team_key(None, False, {"WMDS_CONFIG_DIR": str(config_dir)})
            assert resolved.path is not None
            common += ["--team-key", str(resolved.path)]
        signed = not args.unsigned
        if signed:  # every node a member of a team with an authority: signed, checked
            names = ["echo", "ping", *(f"idle{i}-{k}" for i in range(2) for k in range(5))]
            make_team(tmp / "team", names)
            common += ["--team-dir", str(tmp / "team")]
            costs = signature_costs(tmp / "team" / "members" / "ping.cred")
        load = ["--samples", str(samples), "--rate", str(rate), "--count", str(count)]

        log(f"ours: latency ({samples} pings at {rate:.0f}/s), then ingest of {count}")
        timeout = samples / rate + 90
        batch = ("--batch", str(args.batch))
        ours, ours_echo = ping_pong(common, "ours", private_net(), load, timeout, *batch)

        log(f"zenoh: latency ({samples} pings at {rate:.0f}/s), then ingest of {count}")
        zport = ["--zport", str(20000 + random.randrange(20000))]
        zen, zen_echo = ping_pong(common, "zenoh", zport, load, timeout)

        log(f"ours: 10 idle nodes in 2 processes, {idle_s:.0f} s after discovery")
        with children(common) as spawn:
            net = private_net()
            idle = ["--total", "10", "--nodes", "5", "--duration", str(idle_s)]
            procs = [spawn("idle", *net, *idle, "--index", str(k)) for k in range(2)]
            idles = [result_of(proc, idle_s + 60) for proc in procs]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    lat, zlat = ours_echo["one_way_us"], zen_echo["one_way_us"]
    if not lat or not zlat or not ours["rtt_us"] or not zen["rtt_us"]:
        raise RuntimeError("no latency measured")
    half = [r / 2 for r in ours["rtt_us"]]
    zhalf = [r / 2 for r in zen["rtt_us"]]
    per_node = [b for r in idles for b in r["bytes_per_s"]]
    out: dict[str, Any] = {
        "latency_median_us": round(statistics.median(lat), 1),
        "latency_p99_us": round(percentile(lat, 99), 1),
        "zenoh_latency_median_us": round(statistics.median(zlat), 1),
        "zenoh_latency_p99_us": round(percentile(zlat, 99), 1),
        "latency_ratio": round(statistics.median(lat) / statistics.median(zlat), 2),
        # half the ping-pong round trip: also holds the pinger's work after its send
        "rtt_half_median_us": round(statistics.median(half), 1),
        "zenoh_rtt_half_median_us": round(statistics.median(zhalf), 1),
        "rtt_half_ratio": round(statistics.median(half) / statistics.median(zhalf), 2),
        # how long our `put` call itself took (seal, send, save with fsync), median
        "put_call_median_us": round(ours["put_us"], 1) if ours["put_us"] is not None else None,
        "latency_samples": len(lat),
        "latency_timeouts": ours["timeouts"],
        "zenoh_latency_samples": len(zlat),
        "zenoh_latency_timeouts": zen["timeouts"],
    }
    ingest = zingest = None
    if ours["ingest_s"] is not None and ours["ingest_seen"] == count:
        ingest = count / ours["ingest_s"]
    if zen["ingest_s"] is not None and zen["ingest_seen"] == count:
        zingest = count / zen["ingest_s"]
    out["ingest_items_per_s"] = round(ingest) if ingest is not None else None
    out["zenoh_ingest_items_per_s"] = round(zingest) if zingest is not None else None
    out["ingest_ratio"] = round(ingest / zingest, 3) if ingest and zingest else None
    out["ingest_count"] = count
    # the receiver's own count, reported at the end (also when the ack was lost)
    out["lost"] = count - ours_echo["seen"]
    out["zenoh_lost"] = count - zen["ingest_seen"] if zen["ingest_seen"] is not None else None
    # how long the sender's put_many calls took (of the ingest time)
    out["ingest_put_s"] = round(ours["ingest_put_s"], 3)
    out["idle_bytes_per_s_per_node"] = round(statistics.mean(per_node), 1)
    out["idle_bytes_per_s_max_node"] = round(max(per_node), 1)
    out["idle_nodes"] = len(per_node)
    out["idle_seconds"] = round(idles[0]["seconds"], 1)
    out["sealed"] = bool(ours["sealed"]) and all(r["sealed"] for r in idles)
    out["signed"] = signed
    if signed:
        out.update(costs)
    out["quick"] = quick
    out["sync"] = args.sync
    out["loop"] = loop
    out["method"] = (
        "latency = from just before a put until the watcher (subscriber) of another process"
        " sees it, both read time.monotonic_ns() (CLOCK_MONOTONIC: one clock for the"
        f" machine's processes), {samples} sequential pings at {rate:.0f}/s after a warm-up,"
        " each answered by a put from that watcher (rtt_half = half that round trip);"
        f" ingest = {count} records of distinct keys, ours with put_many in batches of"
        f" {args.batch}, zenoh with one publisher put each (congestion control BLOCK), from"
        " the first put until the sender sees the receiver's ack of all (one extra hop);"
        " lost = records the receiver had not seen 20 s after its first;"
        " idle = mean bytes_sent/s of 10 nodes in 2 processes, beacon 1 s, after discovery;"
        " ours on 127.0.0.1 with a private multicast group, "
        + ("sealed with TeamSealer (team key)" if out["sealed"] else "INSECURE (PlainSealer)")
        + (
            "; every record signed (Ed25519) and checked by its receiver (members of a team"
            " with an authority); sign_us/verify_us_per_record: the median of 2000 signatures"
            " and checks of a ping record's signing bytes in this process"
            if signed
            else "; records unsigned (--unsigned: the development mode)"
        )
        + "; zenoh peer mode, tcp/127.0.0.1, scouting off"
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small samples, under 60 s")
    parser.add_argument("--insecure", action="store_true", help="our nodes without sealing")
    parser.add_argument(
        "--sync",
        choices=("full", "normal"),
        default="full",
        help="our nodes' SQLite durability (as `wmds run --sync`; default full: fsync per write)",
    )
    parser.add_argument(
        "--unsigned",
        action="store_true",
        help="our nodes without member credentials (the development mode: no signatures)",
    )
    parser.add_argument("--batch", type=int, default=500, help="put_many batch size (ours)")
    parser.add_argument(
        "--loop",
        choices=CHOICES,
        default=None,
        help="our nodes' event loop (as WMDS_LOOP; default asyncio, as `wmds run`)",
    )
    parser.add_argument(
        "--profile",
        metavar="DIR",
        help="run our children under `py-spy record` (raw stacks in DIR/ours-*.txt)",
    )
    parser.add_argument("--child", help=argparse.SUPPRESS)
    for option in ("--data", "--group", "--team-key", "--team-dir"):
        parser.add_argument(option, help=argparse.SUPPRESS)
    for option in ("--port", "--zport", "--samples", "--count", "--nodes", "--total", "--index"):
        parser.add_argument(option, type=int, default=0, help=argparse.SUPPRESS)
    for option in ("--rate", "--timeout", "--duration"):
        parser.add_argument(option, type=float, default=0.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        loop_name(args.loop)
    except LoopChoiceError as exc:
        parser.error(str(exc))
    if args.profile and not Path(sys.executable).with_name("py-spy").exists():
        parser.error("--profile needs py-spy beside this Python (pip install py-spy)")
    if args.child:
        roles = {
            "ours-echo": child_ours_echo,
            "ours-ping": child_ours_ping,
            "idle": child_idle,
        }
        if args.child in roles:
            return run_loop(roles[args.child](args), loop=args.loop)
        if args.child == "zenoh-echo":
            return child_zenoh_echo(args)
        if args.child == "zenoh-ping":
            return child_zenoh_ping(args)
        parser.error(f"unknown child role {args.child!r}")
    return run_parent(run, args, log)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
