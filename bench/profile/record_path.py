"""Where one record's one-way time goes: a put on a pinger until the watcher of an echo sees it.

``python bench/profile/record_path.py [--samples N] [--rate HZ] [--loop asyncio|uvloop]
[--unsigned] [--insecure] [--sync full|normal]`` runs two of our nodes in two processes as
bench_live does (sealed with a team key, members of a signed team, a private group on
127.0.0.1, pings one at a time at `--rate`), with the node's steps wrapped by timers in each
process (class attributes replaced in these processes only; nothing of the node is changed).
Every stamp is `time.monotonic_ns()` (one clock for the machine's processes). Per ping, in us:

- pinger: ``put_core`` (`Replica.put`: the write, its signature), ``sign`` (of it),
  ``to_sendto`` (the stamp until `sendto` is called: core, encode, seal), ``sendto`` (the call);
- the wire: ``sendto_to_reader`` (`sendto` called until the echo's `_on_readable` runs);
- echo: ``open`` (unseal), ``decode``, ``verify`` (the signature check), ``core`` (all of
  `receive_datagram`), ``pump`` (the node's send, dispatch, timer after it), ``reader`` (the
  whole callback), ``reader_to_watch`` (the callback's start until the watcher's `async for`
  returns the change), ``after_reader`` (the callback's end until then: the loop's own work
  and the task switch), ``save_in_window`` (time in `Node._save` in that window: the grouped
  save of earlier receptions, due `SAVE_DELAY` after them), ``gc_in_window`` (collections
  between the reader and the watcher);
- ``one_way``: the stamp until the watcher sees it (bench_live's latency).

The last line of stdout is one JSON object of medians and 90th percentiles.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import gc
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
for path in (ROOT, ROOT / "bench"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from live_nodes import make_node, make_team, private_group  # noqa: E402

from wmds.aio.loop import loop_name  # noqa: E402
from wmds.aio.loop import run as run_loop  # noqa: E402

# per process: the time spent in each wrapped step since the last reset, and its last end
spent: dict[str, int] = defaultdict(int)
ends: dict[str, int] = {}
starts: dict[str, int] = {}


def timed(owner: Any, name: str, label: str, *, restart: bool = False) -> None:
    """Replace `owner.name` by a wrapper that adds its time to `spent[label]`; `restart`: each
    call starts the stamps anew (the echo's reader: the ping is in its last call before the
    watcher sees it, earlier calls read the echo's own looped-back datagrams)."""
    original = getattr(owner, name)

    @functools.wraps(original)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        begin = time.monotonic_ns()
        if restart:
            reset()
        starts.setdefault(label, begin)
        try:
            return original(*args, **kwargs)
        finally:
            end = time.monotonic_ns()
            spent[label] += end - begin
            ends[label] = end

    setattr(owner, name, wrapper)


def reset() -> None:
    spent.clear()
    ends.clear()
    starts.clear()


class TimedSealer:
    """The node's sealer, its `open` and `seal` timed."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.overhead = inner.overhead
        timed(self, "open", "open")
        timed(self, "seal", "seal")

    def open(self, *args: Any, **kwargs: Any) -> bytes:
        return self._inner.open(*args, **kwargs)

    def seal(self, *args: Any, **kwargs: Any) -> bytes:
        return self._inner.seal(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def instrument_classes() -> None:
    """Before the node starts: its reader callback is bound when it starts."""
    import wmds.core.replica as replica_module
    import wmds.security.team_policy as policy_module
    from wmds.aio.node import Node
    from wmds.core.replica import Replica

    timed(Node, "_on_readable", "reader", restart=True)
    timed(Node, "_pump", "pump")
    timed(Node, "_dispatch", "dispatch")
    timed(Node, "_save", "save")
    timed(Replica, "receive_datagram", "core")
    timed(Replica, "put", "put_core")
    timed(replica_module, "decode", "decode")
    if hasattr(policy_module, "_signed_by"):
        timed(policy_module, "_signed_by", "verify")
    if hasattr(Replica, "_sign"):
        timed(Replica, "_sign", "sign")


def instrument(node: Any) -> None:
    """After the node started: its sockets and sealer."""
    sockets = node._sockets
    sockets.unicast = TimedSocket(sockets.unicast)
    node._sealer = TimedSealer(node._sealer)


class TimedSocket:
    """The unicast socket, its `sendto` stamped (when it was called) and timed."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def sendto(self, *args: Any) -> int:
        starts.setdefault("sendto", time.monotonic_ns())
        begin = time.monotonic_ns()
        try:
            return self._inner.sendto(*args)
        finally:
            spent["sendto"] += time.monotonic_ns() - begin

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def us(ns: float) -> float:
    return round(ns / 1000.0, 1)


async def child_echo(args: argparse.Namespace) -> int:
    node = make_node(args, "echo", Path(args.data) / "echo")
    instrument_classes()
    await node.start()
    instrument(node)
    collections = [0]
    gc.callbacks.append(lambda phase, info: collections.__setitem__(0, collections[0] + 1))
    rows: list[dict[str, Any]] = []
    try:
        topic = node.topic("bench")
        print("READY", flush=True)
        async with topic.watch("/ping") as changes:
            reset()
            collections[0] = 0
            async for change in changes:
                seen = time.monotonic_ns()
                value = change.entry.value if change.entry is not None else None
                if change.local or value is None:
                    continue
                if value.get("stop"):
                    break
                if value.get("measured") and "reader" in starts:
                    rows.append(
                        {
                            "i": value["i"],
                            "reader_at": starts["reader"],
                            "one_way": us(seen - value["t"]),
                            "reader_to_watch": us(seen - starts["reader"]),
                            "after_reader": us(seen - ends["reader"]),
                            "gc_in_window": collections[0],
                            **{k: us(spent[k]) for k in ("open", "decode", "verify", "core")},
                            **{k: us(spent[k]) for k in ("pump", "dispatch", "reader")},
                            "save_in_window": us(spent["save"]),
                        }
                    )
                topic.put("/pong", {"i": value["i"]})
                reset()
                collections[0] = 0
    finally:
        await node.stop()
    print("RESULT " + json.dumps(rows), flush=True)
    return 0


async def child_ping(args: argparse.Namespace) -> int:
    node = make_node(args, "ping", Path(args.data) / "ping")
    instrument_classes()
    await node.start()
    instrument(node)
    rows: list[dict[str, Any]] = []
    try:
        topic = node.topic("bench")
        pongs = topic.watch("/pong")
        deadline = time.monotonic() + 15
        while not node.peers() and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        interval = 1.0 / args.rate
        for i in range(args.samples + 30):
            reset()
            measured = i >= 30  # after a warm-up
            stamp = time.monotonic_ns()
            topic.put("/ping", {"i": i, "t": stamp, "measured": measured})
            put_done = time.monotonic_ns()
            if measured and "sendto" in starts:
                rows.append(
                    {
                        "i": i,
                        "sendto_at": starts["sendto"],
                        "put_core": us(spent["put_core"]),
                        "sign": us(spent["sign"]),
                        "seal": us(spent["seal"]),
                        "to_sendto": us(starts["sendto"] - stamp),
                        "sendto": us(spent["sendto"]),
                        "save": us(spent["save"]),
                        "put_call": us(put_done - stamp),
                    }
                )
            with_timeout = asyncio.wait_for(pongs.__anext__(), 2.0)
            try:
                while True:
                    change = await with_timeout
                    value = change.entry.value if change.entry is not None else None
                    if value is not None and value.get("i") == i:
                        break
                    with_timeout = asyncio.wait_for(pongs.__anext__(), 2.0)
            except TimeoutError:
                pass
            await asyncio.sleep(interval)
        topic.put("/ping", {"stop": True, "i": -1, "t": 0})
        await asyncio.sleep(0.5)
        pongs.close()
    finally:
        await node.stop()
    print("RESULT " + json.dumps(rows), flush=True)
    return 0


def summary(values: list[float]) -> dict[str, float]:
    ordered = sorted(values)
    return {
        "median": round(statistics.median(ordered), 1),
        "p90": round(ordered[int(0.9 * (len(ordered) - 1))], 1),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="wmds-record-path-"))
    procs: list[subprocess.Popen[str]] = []
    try:
        group, port = private_group()
        common = ["--data", str(tmp), "--group", group, "--port", str(port)]
        common += ["--sync", args.sync, "--loop", loop_name(args.loop)]
        common += ["--samples", str(args.samples), "--rate", str(args.rate)]
        if not args.insecure:
            from wmds.security import resolve_team_key

            resolved = resolve_team_key(None, False, {"WMDS_CONFIG_DIR": str(tmp / "config")})
            common += ["--team-key", str(resolved.path)]
        if not args.unsigned:
            make_team(tmp / "team", ["echo", "ping"])
            common += ["--team-dir", str(tmp / "team")]

        def spawn(role: str) -> subprocess.Popen[str]:
            command = [sys.executable, __file__, "--child", role, *common]
            proc = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, cwd=ROOT)
            procs.append(proc)
            return proc

        def result(proc: subprocess.Popen[str], word: str) -> Any:
            assert proc.stdout is not None
            for line in proc.stdout:
                if line.startswith(word):
                    return json.loads(line[len(word) :].strip() or "null")
            raise RuntimeError(f"a child exited (rc {proc.wait()}) before {word.strip()}")

        echo = spawn("echo")
        result(echo, "READY")
        ping = spawn("ping")
        sent = {row["i"]: row for row in result(ping, "RESULT ")}
        seen = {row["i"]: row for row in result(echo, "RESULT ")}
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
            proc.wait()
        shutil.rmtree(tmp, ignore_errors=True)
    both = [(sent[i], seen[i]) for i in sorted(sent.keys() & seen.keys())]
    if not both:
        raise RuntimeError("no ping was both sent and seen")
    for s, r in both:
        r["sendto_to_reader"] = us(r["reader_at"] - s["sendto_at"])
    out: dict[str, Any] = {"samples": len(both), "loop": loop_name(args.loop), "sync": args.sync}
    out["signed"], out["sealed"] = not args.unsigned, not args.insecure
    keys_sent = ["put_core", "sign", "seal", "to_sendto", "sendto", "save", "put_call"]
    out["pinger"] = {k: summary([s[k] for s, _ in both]) for k in keys_sent}
    out["wire"] = {"sendto_to_reader": summary([r["sendto_to_reader"] for _, r in both])}
    keys_seen = ["open", "decode", "verify", "core", "pump", "dispatch", "reader"]
    keys_seen += ["after_reader", "save_in_window", "reader_to_watch", "one_way", "gc_in_window"]
    out["echo"] = {k: summary([r[k] for _, r in both]) for k in keys_seen}
    out["load_average_1m"] = round(os.getloadavg()[0], 2)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--rate", type=float, default=20.0)
    parser.add_argument("--loop", choices=("asyncio", "uvloop"), default=None)
    parser.add_argument("--sync", choices=("full", "normal"), default="full")
    parser.add_argument("--unsigned", action="store_true")
    parser.add_argument("--insecure", action="store_true")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    for option in ("--data", "--group", "--team-key", "--team-dir"):
        parser.add_argument(option, help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        role = child_echo if args.child == "echo" else child_ping
        return run_loop(role(args), loop=args.loop)
    try:
        out = run(args)
    except RuntimeError as exc:
        print(f"record_path: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
