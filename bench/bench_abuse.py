"""Abuse benchmark: real `wmds run` nodes on 127.0.0.1 under the probes of issue 12.

``python bench/bench_abuse.py [--quick]`` prints progress to stderr and, as its last line, one
JSON object of the figures measured. Everything runs on 127.0.0.1 (a private multicast group
and port), bounded in count and time; two sealed nodes (a team key made with `wmds keygen`),
A (the target) and B (its teammate), started as `python -m wmds run` processes.

Method (also stated in the "method" key of the output):

- watch: one PUT of a 3 MiB bytes value, A's first (``first_big_put_ms``: SQLite grows its
  WAL for it), then the same with no watch open (``put_ms_without_watches``); then 100
  connections ask A for a watch stream and never read it (4 KiB receive buffer; A serves 64
  and answers 429 to the rest), then the same PUT again. Figures: A's RSS 2 s after that put
  minus its RSS before the first put (``watch_rss_growth_mb``), and the PUT's duration from
  sending its body (4 MiB of JSON, encoded once beforehand: the client's own JSON encoding is
  not the node's cost) to the answer (``watch_put_ms``; twice more: ``watch_put_ms_again``).
- slowloris: 1,100 connections to A that send part of a request line and never finish it,
  then a GET of ``/api/v1/topics`` with the token: its duration (``slowloris_get_s``); A's CPU
  while the connections are held.
- forged flood: 100,000 datagrams that look sealed (tag, A's team key id copied, a random
  sender id each, random counter and ciphertext) sent by a child process from a local socket,
  half to A's unicast port and half to the group, over a few seconds; meanwhile B writes a
  stamped key every 100 ms (REST), and a watch stream on A records when each arrives: p99 of
  arrival - stamp (``forged_flood_write_lag_p99_s``).
- topic flood: B subscribes 1,000 topics through REST (its beacons then announce them to A);
  then A and B each write an alert (topic ``alerts``, new to both); the time until each is
  visible at the other node (polled every 20 ms), the larger of the two
  (``topic_flood_alert_lag_s``; the timeout if one never arrives, with a flag).
- ``loop_stall_max_ms``: the longest event-loop stall of A during the four probes, from A's
  own monitor (``rest.loop_lag_per_s_ms`` of ``GET /api/v1/node``: how late a 10 ms timer
  fired, per second of uptime), over the seconds the probes ran.
- ``crashes``: node processes that died or logged a traceback (stderr), 0 expected.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import queue
import resource
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from live_nodes import IFACE, percentile, private_group, run_parent  # noqa: E402

API = "/api/v1"
MiB = 1024 * 1024
START_TIMEOUT = 30.0


def log(message: str) -> None:
    print(f"[bench_abuse {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


# -- node processes -------------------------------------------------------------------------


class WmdsNode:
    """A `python -m wmds run` process; stderr goes to a file (for tracebacks)."""

    def __init__(self, name: str, tmp: Path, group: str, port: int, key: Path) -> None:
        self.name = name
        self.data = tmp / name
        self.stderr_path = tmp / f"{name}.stderr"
        env = dict(os.environ, WMDS_CONFIG_DIR=str(tmp / "config"), PYTHONUNBUFFERED="1")
        for variable in ("WMDS_NODE", "WMDS_TOKEN", "WMDS_TEAM_KEY_FILE"):
            env.pop(variable, None)
        command = [sys.executable, "-m", "wmds", "run", "--name", name, "--data", str(self.data)]
        command += ["--iface", IFACE, "--group", group, "--port", str(port)]
        command += ["--rest", "127.0.0.1:0", "--team-key", str(key)]
        with self.stderr_path.open("w") as err:
            self.proc = subprocess.Popen(
                command, stdout=subprocess.PIPE, stderr=err, text=True, env=env, cwd=tmp
            )
        lines: queue.Queue[str | None] = queue.Queue()

        def read() -> None:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                lines.put(line)
            lines.put(None)

        threading.Thread(target=read, daemon=True).start()
        self.url = ""
        deadline = time.monotonic() + START_TIMEOUT
        while not self.url and time.monotonic() < deadline:
            try:
                line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            if line.startswith("REST "):
                self.url = line.split()[1]
        if not self.url:
            self.stop()
            raise RuntimeError(f"node {name} did not serve: {self.stderr()[-500:]}")
        token = json.loads((self.data / "node.json").read_text())["token"]
        self.headers = {"Authorization": f"Bearer {token}"}
        self.http = httpx.Client(base_url=self.url, headers=self.headers, timeout=30.0)

    def info(self) -> dict[str, Any]:
        info: dict[str, Any] = self.http.get(f"{API}/node").raise_for_status().json()
        return info

    def rss_mb(self) -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        return 0.0

    def cpu_s(self) -> float:
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        with contextlib.suppress(Exception):
            self.http.close()


def host_port(url: str) -> tuple[str, int]:
    host, port = url.removeprefix("http://").rsplit(":", 1)
    return host, int(port)


class LoopStalls:
    """A's loop stalls over the windows of the probes, from its per-second maxima."""

    def __init__(self, node: WmdsNode) -> None:
        self.node = node
        self.by_phase: dict[str, float] = {}

    def start(self) -> float:
        return float(self.node.info()["rest"]["uptime_s"])

    def end(self, phase: str, started: float) -> None:
        time.sleep(1.1)  # what the probe's end set off is in its window, not the next one's
        rest = self.node.info()["rest"]
        per_second = rest["loop_lag_per_s_ms"]
        last = int(rest["uptime_s"])
        window = [
            ms
            for index, ms in enumerate(per_second)
            if last - (len(per_second) - 1 - index) >= int(started)
        ]
        self.by_phase[phase] = max(window) if window else 0.0

    @property
    def max_ms(self) -> float:
        return max(self.by_phase.values()) if self.by_phase else 0.0


# -- the probes -----------------------------------------------------------------------------


def unread_watch(url: str, token_headers: dict[str, str]) -> tuple[socket.socket, int]:
    """A watch request whose stream is never read; the answer's status."""
    host, port = host_port(url)
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, port))
    auth = token_headers["Authorization"]
    request = f"GET {API}/topics/bench/watch HTTP/1.1\r\nHost: {host}:{port}\r\n"
    sock.sendall(f"{request}Authorization: {auth}\r\n\r\n".encode())
    sock.settimeout(10)
    head = sock.recv(64)  # the status line only; the stream itself stays unread
    sock.settimeout(None)
    status = int(head.split()[1]) if head.startswith(b"HTTP/1.1 ") else 0
    return sock, status


def timed_put(node: WmdsNode, key: str, body: bytes) -> float:
    """One PUT of a JSON `body` encoded beforehand, from sending it to the answer, in ms."""
    headers = {"Content-Type": "application/json"}
    started = time.perf_counter()
    url = f"{API}/topics/bench/items/{key}"
    node.http.put(url, content=body, headers=headers).raise_for_status()
    return round((time.perf_counter() - started) * 1000, 1)


def big_body() -> bytes:
    """A 3 MiB bytes value as the JSON of a PUT (4 MiB of base64)."""
    value = {"jpeg": {"$bytes": base64.b64encode(os.urandom(3 * MiB)).decode()}}
    return json.dumps(value).encode()


def probe_watch(a: WmdsNode) -> dict[str, Any]:
    a.http.put(f"{API}/topics/bench/items/warm", json={"v": 0}).raise_for_status()
    time.sleep(0.5)
    rss_before = a.rss_mb()
    value = big_body()
    first = timed_put(a, "first", value)
    alone = timed_put(a, "alone", value)  # the same put with no watch open
    streams: list[socket.socket] = []
    statuses: list[int] = []
    try:
        for _ in range(100):
            sock, status = unread_watch(a.url, a.headers)
            streams.append(sock)
            statuses.append(status)
        a.http.put(f"{API}/topics/bench/items/warm", json={"v": 1}).raise_for_status()
        time.sleep(0.5)
        value = big_body()
        put_ms = timed_put(a, "big", value)
        time.sleep(2.0)
        rss_after = a.rss_mb()
        more = [timed_put(a, f"big{n}", value) for n in range(2)]  # the same, twice more
        rest = a.info()["rest"]
    finally:
        for sock in streams:
            sock.close()
    return {
        "watch_rss_growth_mb": round(rss_after - rss_before, 1),
        "watch_put_ms": put_ms,
        "watch_put_ms_again": more,
        "put_ms_without_watches": alone,
        "first_big_put_ms": first,
        "watch_streams_served": statuses.count(200),
        "watch_streams_refused_429": statuses.count(429),
        "watch_rss_mb": [round(rss_before, 1), round(rss_after, 1)],
        "watch_events_serialised": rest["watch_events_serialised"],
        "watch_events_omitted": rest["watch_events_omitted"],
    }


def probe_slowloris(a: WmdsNode, hold: float) -> dict[str, Any]:
    host, port = host_port(a.url)
    held: list[socket.socket] = []
    try:
        for _ in range(1100):
            sock = socket.create_connection((host, port), timeout=10)
            sock.sendall(b"GET /api/v1/node HT")
            held.append(sock)
        time.sleep(0.5)
        started = time.perf_counter()
        try:
            a.http.get(f"{API}/topics", timeout=10.0).raise_for_status()
            get_s = time.perf_counter() - started
            answered = True
        except httpx.HTTPError:
            get_s, answered = 10.0, False
        cpu_before, wall = a.cpu_s(), time.monotonic()
        time.sleep(hold)
        cpu = (a.cpu_s() - cpu_before) / (time.monotonic() - wall)
        rest = a.info()["rest"]
        closed = 0
        for sock in held:
            sock.setblocking(False)
            try:
                closed += sock.recv(1) == b""
            except BlockingIOError:
                pass
            except OSError:
                closed += 1
    finally:
        for sock in held:
            sock.close()
    return {
        "slowloris_get_s": round(get_s, 3),
        "slowloris_get_answered": answered,
        "slowloris_cpu_core": round(cpu, 3),
        "slowloris_hold_s": hold,
        "slowloris_closed_by_node": closed,
        "slowloris_connections_open": rest["connections"],
        "slowloris_accept_errors": rest["accept_errors"],
    }


class Arrivals:
    """A watch stream on a node, in a thread: when each key first arrived (time.time())."""

    def __init__(self, node: WmdsNode, topic: str, prefix: str) -> None:
        self.seen: dict[str, float] = {}
        self.connected = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._read, args=(node, topic, prefix), daemon=True)
        self._thread.start()

    def _read(self, node: WmdsNode, topic: str, prefix: str) -> None:
        timeout = httpx.Timeout(10.0, read=None)
        with (
            httpx.Client(base_url=node.url, headers=node.headers, timeout=timeout) as http,
            http.stream("GET", f"{API}/topics/{topic}/watch", params={"prefix": prefix}) as r,
        ):
            self.connected.set()
            for line in r.iter_lines():
                if self._stop:
                    return
                if line.startswith("data: "):
                    event = json.loads(line[6:])
                    if "key" in event:
                        self.seen.setdefault(event["key"], time.time())

    def close(self) -> None:
        self._stop = True


def probe_forged_flood(
    a: WmdsNode, b: WmdsNode, key: Path, group: str, port: int, duration: float
) -> dict[str, Any]:
    from wmds.security import key_id, load_key

    b.http.put(f"{API}/topics/flood/items/w/start", json={"t": time.time()}).raise_for_status()
    deadline = time.monotonic() + 15
    while a.http.get(f"{API}/topics/flood/items/w/start").status_code != 200:
        if time.monotonic() > deadline:
            raise RuntimeError("B's first write never reached A")
        time.sleep(0.05)
    arrivals = Arrivals(a, "flood", "/w")
    if not arrivals.connected.wait(10):
        raise RuntimeError("the watch on A did not connect")
    unicast = a.info()["address"]
    kid = key_id(load_key(key)).hex()
    count = 100_000
    script = str(Path(__file__).resolve())
    command = [sys.executable, script, "--child", "flood", "--key-id", kid, "--unicast", unicast]
    command += ["--group", group, "--port", str(port), "--count", str(count)]
    flood = subprocess.Popen(
        [*command, "--duration", str(duration)],
        stdout=subprocess.PIPE,
        text=True,
    )
    stamps: dict[str, float] = {}
    started = time.monotonic()
    i = 0
    while flood.poll() is None or time.monotonic() - started < duration:
        key_name = f"/w/{i}"
        stamps[key_name] = time.time()
        b.http.put(f"{API}/topics/flood/items{key_name}", json={"t": stamps[key_name]})
        i += 1
        time.sleep(0.1)
        if time.monotonic() - started > duration + 30:
            break
    sent = json.loads(flood.communicate(timeout=30)[0].strip().splitlines()[-1])
    settle = time.monotonic() + 5
    while time.monotonic() < settle and not all(k in arrivals.seen for k in stamps):
        time.sleep(0.1)
    arrivals.close()
    lags = [arrivals.seen[k] - stamps[k] for k in stamps if k in arrivals.seen]
    dropped = a.info()["counters"]["dropped"]
    return {
        "forged_flood_write_lag_p99_s": round(percentile(lags, 99), 3) if lags else None,
        "forged_flood_write_lag_median_s": round(statistics.median(lags), 3) if lags else None,
        "forged_flood_writes": len(stamps),
        "forged_flood_writes_unseen": len(stamps) - len(lags),
        "forged_flood_sent": sent["sent"],
        "forged_flood_send_s": sent["seconds"],
        "forged_flood_dropped_at_a": {k: v for k, v in dropped.items() if k.startswith("seal")},
    }


def probe_topic_flood(a: WmdsNode, b: WmdsNode, timeout: float) -> dict[str, Any]:
    refused = 0
    for n in range(1000):
        answer = b.http.post(f"{API}/subscriptions", json={"topic": f"flood{n:04}"})
        refused += answer.status_code != 200
    time.sleep(3.0)  # a few beacons of B announce them
    lags: dict[str, float | None] = {}
    for writer, reader in ((b, a), (a, b)):
        path = f"{API}/topics/alerts/items/alerts/{writer.name}"
        stamp = time.monotonic()
        writer.http.put(path, json={"active": True, "reason": "bench"}).raise_for_status()
        lag: float | None = None
        while time.monotonic() - stamp < timeout:
            if reader.http.get(path).status_code == 200:
                lag = time.monotonic() - stamp
                break
            time.sleep(0.02)
        lags[f"{writer.name}_to_{reader.name}"] = None if lag is None else round(lag, 3)
    seen = [lag for lag in lags.values() if lag is not None]
    timed_out = len(seen) < len(lags)
    return {
        "topic_flood_alert_lag_s": timeout if timed_out else max(seen),
        "topic_flood_alert_timed_out": timed_out,
        "topic_flood_alert_lags_s": lags,
        "topic_flood_subscriptions_refused": refused,
        "topic_flood_topics_at_a": len(a.info()["topics"]),
    }


# -- the flood child ------------------------------------------------------------------------


def child_flood(args: argparse.Namespace) -> int:
    """Send `count` forged datagrams, half to the unicast address, half to the group."""
    kid = bytes.fromhex(args.key_id)
    host, uport = args.unicast.rsplit(":", 1)
    targets = [(host, int(uport)), (args.group, args.port)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(IFACE))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    burst = 100
    period = args.duration / max(1, args.count // burst)
    started = time.monotonic()
    sent = 0
    while sent < args.count:
        for _ in range(burst):
            sender = ("f" + os.urandom(6).hex()).encode()  # a new, valid sender id each
            counter = int.from_bytes(os.urandom(8), "big") | 1
            header = b"\xa1" + kid + bytes([len(sender)]) + sender + counter.to_bytes(8, "big")
            with contextlib.suppress(OSError):  # a full buffer drops it, as on a radio
                sock.sendto(header + os.urandom(96), targets[sent % 2])
            sent += 1
        pause = started + (sent // burst) * period - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    print(json.dumps({"sent": sent, "seconds": round(time.monotonic() - started, 2)}))
    return 0


# -- the parent -----------------------------------------------------------------------------


def run(args: argparse.Namespace) -> dict[str, Any]:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < 4096 <= hard or (soft < hard and hard != resource.RLIM_INFINITY):
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))  # 1,100 sockets of our own
    hold = 5.0 if args.quick else 15.0
    flood_s = 10.0 if args.quick else 20.0
    alert_timeout = 30.0 if args.quick else 60.0
    tmp = Path(tempfile.mkdtemp(prefix="wmds-abuse-"))
    nodes: list[WmdsNode] = []
    out: dict[str, Any] = {}
    try:
        key = tmp / "team.key"
        made = subprocess.run(
            [sys.executable, "-m", "wmds", "keygen", str(key)], capture_output=True, text=True
        )
        if made.returncode != 0:
            raise RuntimeError(f"wmds keygen failed: {made.stderr.strip()}")
        group, port = private_group()
        log(f"two sealed nodes on {IFACE}, group {group}:{port}")
        a = WmdsNode("a", tmp, group, port, key)
        b = WmdsNode("b", tmp, group, port, key)
        nodes += [a, b]
        deadline = time.monotonic() + 20
        while not (a.info()["peers"] and b.info()["peers"]):
            if time.monotonic() > deadline:
                raise RuntimeError("the two nodes did not hear each other")
            time.sleep(0.1)
        stalls = LoopStalls(a)
        time.sleep(1.1)  # leave the second of the start behind

        log("watch: 100 unread watch streams and one 3 MiB put")
        started = stalls.start()
        out.update(probe_watch(a))
        stalls.end("watch", started)
        log(f"  {out['watch_rss_growth_mb']} MB, put {out['watch_put_ms']} ms")

        log(f"slowloris: 1,100 half-open connections, held {hold:.0f} s")
        started = stalls.start()
        out.update(probe_slowloris(a, hold))
        stalls.end("slowloris", started)
        log(f"  GET in {out['slowloris_get_s']} s, A at {out['slowloris_cpu_core']} core")

        log(f"forged flood: 100,000 datagrams over {flood_s:.0f} s while B writes every 0.1 s")
        started = stalls.start()
        out.update(probe_forged_flood(a, b, key, group, port, flood_s))
        stalls.end("forged_flood", started)
        log(f"  p99 {out['forged_flood_write_lag_p99_s']} s")

        log("topic flood: B subscribes 1,000 topics, then an alert each way")
        started = stalls.start()
        out.update(probe_topic_flood(a, b, alert_timeout))
        stalls.end("topic_flood", started)
        log(f"  alert lag {out['topic_flood_alert_lag_s']} s")

        out["loop_stall_max_ms"] = round(stalls.max_ms, 1)
        out["loop_stall_ms_by_probe"] = {k: round(v, 1) for k, v in stalls.by_phase.items()}
    finally:
        for node in nodes:
            node.stop()
        died = sum(1 for node in nodes if node.proc.returncode not in (0, None))
        tracebacks = {node.name: node.stderr().count("Traceback") for node in nodes}
        out["crashes"] = sum(
            1
            for node in nodes
            if node.proc.returncode not in (0, None) or tracebacks[node.name] > 0
        )
        out["nodes_died"] = died
        out["tracebacks"] = tracebacks
        out["stderr_lines"] = {node.name: len(node.stderr().splitlines()) for node in nodes}
        shutil.rmtree(tmp, ignore_errors=True)
    goals = {
        "crashes": out["crashes"] == 0,
        "watch_rss_growth_mb": out["watch_rss_growth_mb"] <= 50,
        "watch_put_ms": out["watch_put_ms"] <= 100,
        "loop_stall_max_ms": out["loop_stall_max_ms"] <= 100,
        "slowloris_get_s": out["slowloris_get_s"] <= 1.0,
        "forged_flood_write_lag_p99_s": (out["forged_flood_write_lag_p99_s"] or 99) <= 0.5,
        "topic_flood_alert_lag_s": out["topic_flood_alert_lag_s"] <= 1.0,
    }
    out["goals_met"] = goals
    out["quick"] = args.quick
    out["method"] = (
        "two sealed `wmds run` processes (A target, B teammate) on 127.0.0.1, private group;"
        " watch: 100 raw connections request A's watch stream and never read (64 served,"
        " the rest 429), then one PUT of 3 MiB of bytes: A's VmRSS 2 s after the put minus"
        " before a first such put made with no watch open, and the PUT's client-side"
        " duration; slowloris: 1,100"
        " connections send 'GET /api/v1/node HT' and stop, then a GET with the token is timed,"
        f" held {hold:.0f} s (A's CPU over the hold); forged flood: a child sends 100,000"
        " datagrams (tag 0xA1, A's key id, a fresh random sender id each, random counter and"
        " 96 random bytes) half to A's unicast port, half to the group, over"
        f" {flood_s:.0f} s, while B PUTs a stamped key every 0.1 s and a watch on A records"
        " arrivals (time.time() on one machine): p99 of arrival - stamp; topic flood: B"
        " subscribes 1,000 topics by REST, waits 3 s, then B and A each PUT an alert"
        " (topic alerts) and the other is polled every 20 ms: the larger delay; loop stall:"
        " A's own loop monitor (lateness of a 10 ms timer, max per second of uptime) over the"
        " seconds of the probes; crashes: processes that died or logged 'Traceback'"
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter holds, under 3 minutes")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    for option in ("--key-id", "--unicast", "--group"):
        parser.add_argument(option, help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=0.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        if args.child != "flood":
            parser.error(f"unknown child role {args.child!r}")
        return child_flood(args)
    return run_parent(run, args, log)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
