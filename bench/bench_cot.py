"""CoT gateway benchmark: how fast the team reaches a TAK client and back, and what it costs.

``python bench/bench_cot.py [--quick]`` prints progress on stderr and, as its last line, one
JSON object (issue 15, point 7):

- ``cot_lag_p99_s`` (goal <= 0.5): a POI written at a team member's node until a TAK client
  connected to the gateway's streaming port has its event (p50 and max beside it); and
  ``cot_lag_busy_p99_s``, the same for POIs written while the 20 entities below move;
- ``cot_bytes_per_s``: what the gateway sends one TAK client while 20 entities (team members)
  move at 1 Hz, over a window of W s; beside it ``tak_pli_bytes_per_s``, what the same 20
  entities cost as TAK's own PLIs at 1 Hz (the size of a typical ATAK PLI, below, times 20),
  and their ratio; and ``gateway_cpu_fraction``, the gateway process's CPU meanwhile (of one
  core);
- ``tak_in_lag_p99_s`` (goal <= 0.5): a PLI sent by a TAK client until a team member's node
  (not the gateway's) holds the TAK user's new position.

Method: the gateway is a real `wm-cot` process (``python -m wm_cot``) with its own node; the
team member is a `wmds.aio.Node` in this process, on a private multicast group on 127.0.0.1,
sealed with a team key of this run (the development mode: no authority, so one node can play
20 members; the gateway's code path is the same). The TAK client is a plain TCP connection of
this process, its events split with `wm_cot.framing`. All on one machine: times are
`time.time()` of the same clock.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from live_nodes import percentile, private_group  # noqa: E402

ORIGIN = "52.0907,5.1214,0"
ENTITIES = 20

# A PLI as ATAK 4.x sends one (a representative event; its detail varies a little by device).
ATAK_PLI = (
    '<?xml version="1.0" encoding="UTF-8" standalone="yes"?><event version="2.0"'
    ' uid="ANDROID-0123456789abcdef" type="a-f-G-U-C" time="2026-12-18T08:00:00.000Z"'
    ' start="2026-12-18T08:00:00.000Z" stale="2026-12-18T08:06:00.000Z" how="h-e">'
    '<point lat="52.0907000" lon="5.1214000" hae="9999999.0" ce="9999999.0" le="9999999.0"/>'
    '<detail><takv os="34" version="4.10.0.7 (a0c6c1ca).1700000000-CIV" device="SAMSUNG SM-G991B"'
    ' platform="ATAK-CIV"/><contact endpoint="*:-1:stcp" callsign="VIPER"/>'
    '<uid Droid="VIPER"/><precisionlocation altsrc="???" geopointsrc="USER"/>'
    '<__group role="Team Member" name="Cyan"/><status battery="87"/>'
    '<track course="123.4" speed="0.0"/></detail></event>'
)


def log(message: str) -> None:
    print(f"[bench_cot {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


class TakClient:
    """A TAK client of the gateway's streaming port: events received, with their times."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        from wm_cot.framing import StreamDecoder

        self.reader, self.writer = reader, writer
        self.decoder = StreamDecoder()
        self.bytes = 0
        self.seen: dict[str, float] = {}  # uid -> when first received
        self.task = asyncio.create_task(self._read())

    async def _read(self) -> None:
        from wm_cot.cot import CotEvent

        while data := await self.reader.read(65536):
            now = time.time()
            self.bytes += len(data)
            for item in self.decoder.feed(data):
                if isinstance(item, CotEvent):
                    self.seen.setdefault(item.uid, now)

    def close(self) -> None:
        self.task.cancel()
        self.writer.close()


def cpu_s(pid: int) -> float:
    """User and system CPU seconds process `pid` has used (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def summary(lags: list[float]) -> dict[str, float]:
    return {
        "p50": round(statistics.median(lags), 4),
        "p99": round(percentile(lags, 99), 4),
        "max": round(max(lags), 4),
    }


async def run(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    from wm_cot.cot import CotEvent
    from wm_cot.framing import encode_stream
    from wm_cot.geo import MapOrigin, to_geo
    from wm_cot.intake import tak_id
    from wmds.aio import Node, NodeConfig
    from wmds.security import make_sealer, resolve_team_key
    from wmds.security.keys import generate_key_file
    from wmds.services import ontology as o
    from wmds.services.world import WorldModel

    group, port = private_group()
    key = work / "team.key"
    generate_key_file(key)
    resolved = resolve_team_key(str(key), False)
    gateway_log = (work / "gateway.log").open("wb")
    gateway = subprocess.Popen(
        [sys.executable, "-m", "wm_cot", "--name", "cot", "--team-key", str(key),
         "--data", str(work / "cot"), "--group", group, "--port", str(port),
         "--iface", "127.0.0.1", "--origin", ORIGIN, "--listen", "tcp://127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=gateway_log,
    )  # fmt: skip
    client: TakClient | None = None
    try:
        assert gateway.stdout is not None
        line = await asyncio.to_thread(gateway.stdout.readline)
        found = re.search(rb"listening tcp://([\d.]+):(\d+)", line)
        if found is None:
            raise SystemExit(f"the gateway did not start: {line!r} (log {work}/gateway.log)")
        tak_port = int(found.group(2))
        log(f"gateway up on port {tak_port}")
        config = NodeConfig(
            name="member", role="commander", data_dir=work / "member", group=group, port=port,
            iface="127.0.0.1",
            sealer=lambda node_id, path: make_sealer(resolved, node_id, path),
        )  # fmt: skip
        async with Node(config) as node:
            world = WorldModel(node)
            world.set_info("commander")
            reader, writer = await asyncio.open_connection("127.0.0.1", tak_port)
            client = TakClient(reader, writer)
            await asyncio.sleep(2.0)  # the gateway hears the member

            # 1. a POI written until the TAK client has it
            count = 20 if args.quick else 60
            written: dict[str, float] = {}
            for index in range(count):
                poi_id = o.new_id("poi")
                uid = f"wm.{group.replace('.', '-')}-{port}.poi.{poi_id}"
                written[uid] = time.time()  # before: the team has it before the fsync returns
                world.add_poi(float(index), 5.0, f"poi {index}", poi_id=poi_id)
                await asyncio.sleep(0.2)
            await asyncio.sleep(2.0)
            lags = [client.seen[uid] - t for uid, t in written.items() if uid in client.seen]
            missing = count - len(lags)
            log(f"POIs: {len(lags)} of {count} arrived")

            # 2. 20 entities moving at 1 Hz: what one TAK client is sent
            window = 20.0 if args.quick else 60.0
            ids = [f"robot-{index:02d}" for index in range(ENTITIES)]
            for node_id in ids:
                world.put(o.TEAM, o.info_key(node_id),
                          o.NodeInfo(name=node_id, role="robot", jaus_id="1.9.1"))  # fmt: skip
            await asyncio.sleep(3.0)  # their first events
            start_bytes, start = client.bytes, time.monotonic()
            start_cpu = cpu_s(gateway.pid)
            tick = 0
            busy: dict[str, float] = {}  # POIs written while the 20 move (every 2 s)
            while time.monotonic() - start < window:
                if tick % 2 == 0:
                    poi_id = o.new_id("poi")
                    busy[f"wm.{group.replace('.', '-')}-{port}.poi.{poi_id}"] = time.time()
                    world.add_poi(-5.0, float(tick), f"busy {tick}", poi_id=poi_id)
                for index, node_id in enumerate(ids):
                    angle = 0.1 * tick + index
                    world.set_location(20 * math.cos(angle), 20 * math.sin(angle), angle % math.tau,
                                       node=node_id)  # fmt: skip
                tick += 1
                await asyncio.sleep(max(0.0, start + tick - time.monotonic()))
            elapsed = time.monotonic() - start
            cot_bytes_per_s = (client.bytes - start_bytes) / elapsed
            gateway_cpu = (cpu_s(gateway.pid) - start_cpu) / elapsed
            await asyncio.sleep(1.0)
            busy_lags = [client.seen[uid] - t for uid, t in busy.items() if uid in client.seen]
            busy_missing = len(busy) - len(busy_lags)
            pli_bytes = len(ATAK_PLI.encode())
            log(f"20 entities at 1 Hz: {cot_bytes_per_s:.0f} B/s to one TAK client")

            # 3. a TAK user's PLI until the member's node holds its new position
            origin = MapOrigin.parse(ORIGIN)
            rounds = 5 if args.quick else 15
            sent: dict[tuple[str, int], float] = {}
            got: dict[tuple[str, int], float] = {}
            watch = node.topic(o.POSITIONS).watch("/nodes/")

            async def seen() -> None:
                async for change in watch:
                    value = change.entry.value if change.entry is not None else None
                    if not isinstance(value, dict) or o.TAK_PREFIX not in change.key:
                        continue
                    step = round(float(value["x"]))
                    member = change.key.split("/")[2]
                    got.setdefault((member, step), time.time())

            watcher = asyncio.create_task(seen())
            for step in range(1, rounds + 1):
                for index in range(ENTITIES):
                    uid = f"ANDROID-bench-{index:02d}"
                    lat, lon = to_geo(origin, float(step), float(index))
                    now = time.time()
                    event = CotEvent(uid, "a-f-G-U-C", now, now, now + 60, lat, lon,
                                     callsign=f"TAK{index:02d}", role="Team Member")  # fmt: skip
                    sent[(tak_id(uid), step)] = now
                    writer.write(encode_stream(event, "xml"))
                await writer.drain()
                await asyncio.sleep(1.05)  # TAK's PLIs come at most once a second per user
            await asyncio.sleep(2.0)
            watcher.cancel()
            watch.close()
            in_lags = [got[k] - t for k, t in sent.items() if k in got]
            in_missing = len(sent) - len(in_lags)
            log(f"PLIs: {len(in_lags)} of {len(sent)} reached the member")
    finally:
        if client is not None:
            client.close()
        gateway.terminate()
        try:
            gateway.wait(10)
        except subprocess.TimeoutExpired:
            gateway.kill()
        gateway_log.close()
    out = summary(lags) if lags else {"p50": math.nan, "p99": math.nan, "max": math.nan}
    back = summary(in_lags) if in_lags else {"p50": math.nan, "p99": math.nan, "max": math.nan}
    tak_pli = ENTITIES * pli_bytes
    return {
        "cot_lag_p99_s": out["p99"],
        "cot_lag_p50_s": out["p50"],
        "cot_lag_max_s": out["max"],
        "cot_pois_missing": missing,
        "cot_lag_busy_p99_s": summary(busy_lags)["p99"] if busy_lags else math.nan,
        "cot_busy_pois_missing": busy_missing,
        "cot_bytes_per_s": round(cot_bytes_per_s, 1),
        "tak_pli_bytes_per_s": tak_pli,
        "cot_bytes_ratio_vs_tak_pli": round(cot_bytes_per_s / tak_pli, 3),
        "tak_pli_bytes": pli_bytes,
        "gateway_cpu_fraction": round(gateway_cpu, 3),
        "tak_in_lag_p99_s": back["p99"],
        "tak_in_lag_p50_s": back["p50"],
        "tak_in_lag_max_s": back["max"],
        "tak_in_missing": in_missing,
        "entities": ENTITIES,
        "window_s": window,
        "goals": {"cot_lag_p99_s": 0.5, "tak_in_lag_p99_s": 0.5},
        "method": "real wm-cot process, a member node in this process, a TCP TAK client;"
        " one machine, one clock (see the module docstring)",
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples, about 60 s")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_cot.") as tmp:
        result = asyncio.run(run(args, Path(tmp)))
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
