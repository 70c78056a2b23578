"""Map tile benchmark of the Annotated 2D Grid; prints one JSON object as its last line.

A robot drives through a synthetic building (a 400x400-cell map at 5 cm: outer walls, a
corridor, rooms with doors, furniture) and maps it with a lidar-like sensor (360 rays, 4 m
range, log-odds occupancy, so cells take graded values 2..98 as in a probabilistic mapper,
-1 where unseen). It updates the map 2 times a second; a `GridPublisher` (2 Hz cap, on a
virtual clock) publishes the tiles that changed into an in-memory topic, which records them.

Figures (all codecs measured in this run, on the same changed tiles; ``codec`` is the one we
publish, the default of `wmds.services.tilecodec`: ``zstdq5``, occupancy floored to multiples
of 5 then zstd level 1 with its shipped dictionary, unless that cannot be loaded):
- ``tile_bytes_ratio_vs_zlib6``: bytes of the tile records we publish (key + msgpack of the
  value, default codec) over the same records with the mapper's cells (before any flooring)
  compressed by zlib level 6, as a lossless zlib-6 publisher would send them;
- ``lossy``: whether the default codec changes cells; then ``tile_bytes_ratio_vs_zlib6_same_cells``
  is the ratio against zlib-6 of the cells we carry (floored, so the difference is the entropy
  coder alone), ``max_cell_loss`` the most occupancy points a cell lost, and ``thresholds_kept``
  whether every test ``cell >= t`` (t = 0, 5, .., 100) answers the same on every decoded tile;
- ``tile_data_ratio_vs_zlib6``: the same for the compressed ``data`` field alone;
- ``encode_cpu_ratio_vs_zlib6``: CPU time of encoding those tiles with the default codec over
  zlib6 (same wrapper, `wmds.services.tilecodec.encode_tile`, which for ``zstd1d`` compresses
  with the dictionary on every tile; best of several rounds, interleaved);
- ``*_zstd1_vs_zlib6``: the same ratios for plain zstd level 1 (no dictionary), for comparison;
- ``dictionary_setup_ms``: CPU once per process and thread to read, check and digest the
  dictionary (not in the per-tile figures);
- ``bytes_per_s_streaming``: tile record bytes per second of exploration at 2 updates/s;
- ``trinary``: the same figures when the map is thresholded to 0 / 100 / -1 (as ROS map
  servers publish it) instead of graded;
- ``wire_bytes_per_s_streaming``: the same tile writes replayed through a real `Node` on
  127.0.0.1 (one node, unsealed), its ``bytes_sent`` over the exploration time: what the
  datagrams cost with replication headers (null if a node cannot start here).

Usage: python bench/bench_grid.py [--quick] [--seed N] [--no-live]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import itertools
import json
import math
import random
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import numpy.typing as npt

from wmds.core.ids import Value
from wmds.services import tilecodec
from wmds.services.grid import GridMeta, GridPublisher, OccupancyGrid
from wmds.services.tilecodec import (
    LOSSLESS,
    ZLIB6,
    ZSTD1,
    ZSTDQ5,
    decode_tile,
    default_codec,
    encode_tile,
    zstd_available,
)

SIZE = 400  # cells a side
RESOLUTION = 0.05  # m per cell
RATE_HZ = 2.0  # map updates and publishes per second
SPEED = 0.5  # m/s
LIDAR_RANGE = 4.0  # m
RAYS = 360
L_FREE, L_OCC, L_MIN, L_MAX = -0.4, 0.85, -4.0, 4.0


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# -- the building and the robot ----------------------------------------------------------------


def building(rng: random.Random) -> npt.NDArray[np.bool_]:
    """Walls (True) of a 20 m x 20 m floor: rooms north and south of an east-west corridor."""
    walls = np.zeros((SIZE, SIZE), dtype=bool)
    t = 3  # wall thickness, cells
    walls[:t, :] = walls[-t:, :] = walls[:, :t] = walls[:, -t:] = True
    north, south = 170, 230  # corridor between rows 170 and 230
    walls[north : north + t, :] = walls[south : south + t, :] = True
    for x in range(100, SIZE - 1, 100):  # room dividers
        walls[:north, x : x + t] = True
        walls[south:, x : x + t] = True
    for x0 in range(0, SIZE, 100):  # a door into each room from the corridor
        door = x0 + 40 + rng.randrange(20)
        walls[north : north + t, door : door + 18] = False
        walls[south : south + t, door : door + 18] = False
    for _ in range(14):  # furniture
        w, h = rng.randrange(8, 30), rng.randrange(8, 25)
        x, y = (
            rng.randrange(10, SIZE - 40),
            rng.choice((rng.randrange(15, 130), rng.randrange(250, 360))),
        )
        walls[y : y + h, x : x + w] = True
    return walls


def route(walls: npt.NDArray[np.bool_]) -> list[tuple[float, float]]:
    """Waypoints (cells): along the corridor, into and out of each room through its door."""
    mid = 200.0
    points = [(20.0, mid)]
    for x0 in range(0, SIZE, 100):
        north_door = _door(walls, 170, x0)
        south_door = _door(walls, 230, x0)
        points += [(north_door, mid), (north_door, 140.0), (x0 + 50.0, 150.0), (north_door, mid)]
        points += [(south_door, mid), (south_door, 262.0), (x0 + 50.0, 252.0), (south_door, mid)]
    points.append((SIZE - 20.0, mid))
    return points


def _door(walls: npt.NDArray[np.bool_], row: int, x0: int) -> float:
    open_cells = np.flatnonzero(~walls[row + 1, x0 : x0 + 100]) + x0
    inner = open_cells[(open_cells > x0 + 5) & (open_cells < x0 + 95)]
    return float(inner.mean()) if inner.size else x0 + 50.0


def poses(points: list[tuple[float, float]], step: float) -> list[tuple[float, float]]:
    """Positions every `step` cells along the polyline through `points`."""
    result = []
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        length = math.hypot(x1 - x0, y1 - y0)
        n = max(1, int(length / step))
        result += [(x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n) for i in range(n)]
    return result


@dataclass
class Mapper:
    """Log-odds occupancy mapping from simulated lidar scans of `walls`."""

    walls: npt.NDArray[np.bool_]
    rng: np.random.Generator
    logodds: npt.NDArray[np.float32] = field(init=False)
    seen: npt.NDArray[np.bool_] = field(init=False)

    def __post_init__(self) -> None:
        self.logodds = np.zeros(self.walls.shape, dtype=np.float32)
        self.seen = np.zeros(self.walls.shape, dtype=bool)
        reach = LIDAR_RANGE / RESOLUTION
        self._steps = np.arange(0.5, reach, 0.5, dtype=np.float32)

    def scan(self, x: float, y: float) -> None:
        angles = np.linspace(0, 2 * math.pi, RAYS, endpoint=False) + self.rng.uniform(0, 0.02)
        xs = x + np.cos(angles)[:, None] * self._steps[None, :]
        ys = y + np.sin(angles)[:, None] * self._steps[None, :]
        cx = np.clip(xs.astype(np.int32), 0, SIZE - 1)
        cy = np.clip(ys.astype(np.int32), 0, SIZE - 1)
        hit = self.walls[cy, cx]
        any_hit = hit.any(axis=1)
        first = np.where(any_hit, hit.argmax(axis=1), hit.shape[1])
        first = first - (self.rng.random(RAYS) < 0.03)  # a few short returns (noise)
        before = np.arange(hit.shape[1])[None, :] < first[:, None]
        free = np.unique(cy[before] * SIZE + cx[before])
        rows = np.flatnonzero(any_hit)
        occ = np.unique(cy[rows, first[rows]] * SIZE + cx[rows, first[rows]])
        free = np.setdiff1d(free, occ, assume_unique=True)
        flat, seen = self.logodds.reshape(-1), self.seen.reshape(-1)
        flat[free] = np.clip(flat[free] + L_FREE, L_MIN, L_MAX)
        flat[occ] = np.clip(flat[occ] + L_OCC, L_MIN, L_MAX)
        seen[free] = seen[occ] = True

    def cells(self, trinary: bool = False) -> npt.NDArray[np.int8]:
        """Graded occupancy 2..98 (-1 unseen); `trinary`: thresholded to 0 / 100 / -1 as
        ROS map servers publish (cells between the thresholds stay unknown)."""
        probability = 1.0 / (1.0 + np.exp(-self.logodds))
        values = np.rint(probability * 100).astype(np.int8)
        if trinary:
            values = np.where(values >= 65, 100, np.where(values <= 25, 0, -1)).astype(np.int8)
        values[~self.seen] = -1
        return values


# -- recording what a publisher writes --------------------------------------------------------


class RecordingTopic:
    """Enough of a `TopicStore` for `GridPublisher`: keeps every write, in order."""

    name = "map"

    def __init__(self) -> None:
        self.writes: list[tuple[str, Value]] = []
        self.batches: list[list[tuple[str, Value]]] = []
        self.data: dict[str, Value] = {}

    def put_many(self, items: list[tuple[str, Value]]) -> list[None]:
        self.batches.append(list(items))
        for key, value in items:
            self.writes.append((key, value))
            self.data[key] = value
        return [None] * len(items)

    def put(self, key: str, value: Value) -> None:
        self.put_many([(key, value)])

    def delete(self, key: str) -> None:
        self.data.pop(key, None)

    def keys(self, prefix: str = "/") -> list[str]:
        return sorted(k for k in self.data if k.startswith(prefix))

    def get(self, key: str) -> None:
        return None

    def watch(self, prefix: str = "/") -> Any:
        raise NotImplementedError


class VirtualClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def record_bytes(key: str, value: Value) -> int:
    return len(key) + len(msgpack.packb(value, use_bin_type=True))


# -- the scenarios -----------------------------------------------------------------------------


def explore(seed: int, quick: bool, trinary: bool = False) -> dict[str, Any]:
    rng = random.Random(seed)
    walls = building(rng)
    mapper = Mapper(walls, np.random.default_rng(seed))
    step = SPEED / RATE_HZ / RESOLUTION  # cells per update
    path = poses(route(walls), step)
    if quick:
        path = path[: max(60, len(path) // 2)]
    meta = GridMeta(RESOLUTION, SIZE, SIZE, origin_x=-10.0, origin_y=-10.0)
    topic, clock = RecordingTopic(), VirtualClock()
    codec = default_codec()
    publisher = GridPublisher(topic, max_rate_hz=RATE_HZ, codec=codec, clock=clock)
    tiles: list[tuple[str, Value, npt.NDArray[np.int8]]] = []
    originals: dict[int, npt.NDArray[np.int8]] = {}  # index in topic.writes: the mapper's cells
    started = time.perf_counter()
    for x, y in path:
        mapper.scan(x, y)
        grid = OccupancyGrid(meta, mapper.cells(trinary))
        before = len(topic.writes)
        publisher.publish(grid)
        for index, (key, value) in enumerate(topic.writes[before:], before):
            if key.startswith("/tiles/"):
                tiles.append((key, value, grid.tile(value["tx"], value["ty"]).copy()))
                originals[index] = tiles[-1][2]
        clock.now += 1.0 / RATE_HZ
    publisher.flush()
    seconds = len(path) / RATE_HZ
    log(
        f"explored {len(path)} updates ({seconds:.0f} s) in {time.perf_counter() - started:.1f} s:"
        f" {len(tiles)} tile records, {int(np.count_nonzero(mapper.seen))} cells seen"
    )
    ours = sum(record_bytes(key, value) for key, value in topic.writes)
    zlib6 = _with_codec(topic.writes, ZLIB6, originals)
    theirs = sum(record_bytes(key, value) for key, value in zlib6)
    same_cells = sum(record_bytes(k, v) for k, v in _with_codec(topic.writes, ZLIB6, {}))
    plain = sum(record_bytes(k, v) for k, v in _with_codec(topic.writes, ZSTD1, originals))
    decoded = [(cells, _decode_ours(value)) for _, value, cells in tiles]
    data_ours = sum(len(value["data"]) for _, value, _ in tiles)
    data_theirs = sum(len(encode_tile(cells, ZLIB6)) for _, _, cells in tiles)
    data_plain = sum(len(encode_tile(cells, ZSTD1)) for _, _, cells in tiles)
    final = OccupancyGrid(meta, mapper.cells(trinary))
    final_tiles = [final.tile(tx, ty) for tx, ty in meta.tile_indices()]
    final_ours = sum(len(encode_tile(t, codec)) for t in final_tiles)
    final_theirs = sum(len(encode_tile(t, ZLIB6)) for t in final_tiles)
    final_plain = sum(len(encode_tile(t, ZSTD1)) for t in final_tiles)
    cpu = cpu_ratio([cells for _, _, cells in tiles], codec, rounds=5 if quick else 9)
    return {
        "codec": codec,
        "updates": len(path),
        "seconds": seconds,
        "tile_records": len(tiles),
        "tiles_per_update": round(len(tiles) / len(path), 2),
        "explored_fraction": round(float(mapper.seen.mean()), 3),
        "record_bytes": ours,
        "record_bytes_zlib6": theirs,
        "tile_bytes_ratio_vs_zlib6": round(ours / theirs, 4),
        "lossy": codec not in LOSSLESS,
        "tile_bytes_ratio_vs_zlib6_same_cells": round(ours / same_cells, 4),
        "max_cell_loss": max(
            int((cells.astype(int) - back)[cells >= 0].max(initial=0)) for cells, back in decoded
        ),
        "thresholds_kept": all(
            np.array_equal(back >= t, cells >= t)
            for cells, back in decoded
            for t in range(0, 101, 5)
        ),
        "tile_data_ratio_vs_zlib6": round(data_ours / data_theirs, 4),
        "tile_bytes_ratio_zstd1_vs_zlib6": round(plain / theirs, 4),
        "tile_data_ratio_zstd1_vs_zlib6": round(data_plain / data_theirs, 4),
        "final_map_bytes": final_ours,
        "final_map_bytes_zlib6": final_theirs,
        "final_map_ratio_vs_zlib6": round(final_ours / final_theirs, 4),
        "final_map_ratio_zstd1_vs_zlib6": round(final_plain / final_theirs, 4),
        "bytes_per_s_streaming": round(ours / seconds, 1),
        **cpu,
        "batches": topic.batches,
    }


def _with_codec(
    writes: list[tuple[str, Value]], codec: str, originals: dict[int, npt.NDArray[np.int8]]
) -> list[tuple[str, Value]]:
    """The same records with tile data re-encoded in `codec` (the baseline): the mapper's cells
    of each write in `originals`, else the cells our record decodes to."""
    result = []
    for index, (key, value) in enumerate(writes):
        if key.startswith("/tiles/"):
            cells = originals[index] if index in originals else _decode_ours(value)
            value = {**value, "codec": codec, "data": encode_tile(cells, codec)}
        result.append((key, value))
    return result


def _decode_ours(value: Value) -> npt.NDArray[np.int8]:
    return decode_tile(value["codec"], value["data"], value["rows"], value["cols"])


def cpu_ratio(tiles: list[npt.NDArray[np.int8]], codec: str, rounds: int) -> dict[str, Any]:
    """Best-of-`rounds` CPU seconds to encode `tiles` with `codec`, plain zstd1 and zlib6,
    interleaved (the codec objects, dictionary included, are built before the first round)."""
    codecs = list(dict.fromkeys((ZLIB6, codec, ZSTD1)))
    for name in codecs:
        encode_tile(tiles[0], name)
    best = dict.fromkeys(codecs, math.inf)
    gc.disable()
    try:
        for _ in range(rounds):
            for name in codecs:
                started = time.process_time()
                for tile in tiles:
                    encode_tile(tile, name)
                best[name] = min(best[name], time.process_time() - started)
    finally:
        gc.enable()
    return {
        **{f"encode_us_per_tile_{n}": round(best[n] / len(tiles) * 1e6, 2) for n in codecs},
        "encode_cpu_ratio_vs_zlib6": round(best[codec] / best[ZLIB6], 4),
        "encode_cpu_ratio_zstd1_vs_zlib6": round(best[ZSTD1] / best[ZLIB6], 4),
    }


def dictionary_setup_ms() -> float | None:
    """CPU ms to read, check and digest the default codec's shipped dictionary once (None: not
    available)."""
    import zstandard

    started = time.process_time()
    if default_codec() == ZSTDQ5:
        raw = tilecodec._load_q5_dictionary()
    else:
        raw = tilecodec._load_dictionary()
    if raw is None:
        return None
    zdict = zstandard.ZstdCompressionDict(raw)
    zdict.precompute_compress(level=1)
    zstandard.ZstdCompressor(level=1, dict_data=zdict).compress(b"x")
    return round((time.process_time() - started) * 1e3, 3)


async def live_bytes(batches: list[list[tuple[str, Value]]], seconds: float) -> float | None:
    """Replay the publisher's batches into a real node; its bytes sent per exploration second."""
    from wmds.aio import Node, NodeConfig

    with tempfile.TemporaryDirectory() as tmp:
        config = NodeConfig(
            name="bench-mapper",
            data_dir=Path(tmp),
            topics=frozenset({"map"}),
            group=f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}",
            port=40000 + random.randrange(20000),
            beacon_interval=1.0,
            synchronous="NORMAL",
        )
        async with Node(config) as node:
            topic = node.topic("map")
            base = node.bytes_sent
            for batch in batches:
                topic.put_many(batch)
                await asyncio.sleep(0.01)  # let the batch go out, as it would at 2 Hz
            await asyncio.sleep(0.05)
            sent = node.bytes_sent - base
    return round(sent / seconds, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="half the route (under a minute)")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--no-live", action="store_true", help="skip the real-node replay")
    args = parser.parse_args()
    if not zstd_available():
        raise SystemExit("zstandard is not installed: nothing to compare against zlib")
    started = time.perf_counter()
    result = explore(args.seed, args.quick)
    batches = result.pop("batches")
    trinary = explore(args.seed, args.quick, trinary=True)
    result["trinary"] = {
        name: trinary[name]
        for name in (
            "tile_bytes_ratio_vs_zlib6",
            "tile_data_ratio_vs_zlib6",
            "encode_cpu_ratio_vs_zlib6",
            "bytes_per_s_streaming",
            "final_map_ratio_vs_zlib6",
            "tile_bytes_ratio_zstd1_vs_zlib6",
            "tile_data_ratio_zstd1_vs_zlib6",
            "encode_cpu_ratio_zstd1_vs_zlib6",
            "tile_bytes_ratio_vs_zlib6_same_cells",
            "thresholds_kept",
        )
    }
    result["dictionary_setup_ms"] = dictionary_setup_ms()
    wire: float | None = None
    if not args.no_live:
        try:
            wire = asyncio.run(live_bytes(batches, result["seconds"]))
        except Exception as exc:  # a machine without multicast: report the rest
            log(f"live replay skipped: {exc}")
    result["wire_bytes_per_s_streaming"] = wire
    result["goals"] = {
        "tile_bytes_ratio_vs_zlib6": result["tile_bytes_ratio_vs_zlib6"] <= 1.05,
        "encode_cpu_ratio_vs_zlib6": result["encode_cpu_ratio_vs_zlib6"] <= 0.35,
    }
    result = {"bench": "grid", "quick": args.quick, "seed": args.seed, **result}
    result["elapsed_s"] = round(time.perf_counter() - started, 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
