"""Regenerates the zstd dictionary of map tiles shipped with the code (codec ``"zstd1d"``).

What it is trained on: the robot simulator's own map only, never bench/bench_grid.py's synthetic
building. A `wm_robots.agent.MapperAgent` explores the building shipped with the simulator
(``wm_robots/worlds/building.json``) with its simulated lidar, odometry noise and log-odds mapper
(`wm_robots.mapping`), seeds 1 and 2, 200 simulated seconds each, with its default inverse
sensor model under four log-odds clamps (`CLAMPS`: the default and three others; not the
benchmark's). About once a second (as `wm_robots.runner` does) its map goes through the real
path: ``OccupancyGrid(GridMeta(**map.meta()), map.to_occupancy())`` into a
`wmds.services.grid.GridPublisher` writing to an in-memory topic; the changed 64x64 tiles the
publisher writes (int8 cells, -1 unknown, 0..100) are the training samples, together with the
same tiles thresholded as ROS map_saver does (100 at >= 65, 0 at <= 25, else -1). The
dictionary is trained from them with zstd's fast-cover trainer (`zstandard.train_dictionary`,
fixed parameters, one thread) and a fixed dictionary ID; the result is deterministic for a given
zstandard version and seeds.

How the parameters were chosen, on robot tiles only (bench/bench_grid.py was run once, on the
result): with the training runs of seeds 1-2 and the held-out seed 3 (bytes against zlib 6 of
the same tiles; plain zstd 1 is 1.12x graded, 1.36x trinary there), 2 KB beat 4, 8 and 16 KB
(0.99x graded, 1.00x trinary; 1 KB was poor, 1.33x, in a first trial on the default clamp
alone), k=1000, d=8 beat k=200 or d=6; leaving each clamp out of training in turn, its
held-out tiles came to 0.97-1.04x graded, 0.99-1.02x trinary. A first dictionary, trained
on the default clamp alone, fitted it (0.97x) but not the benchmark's map (1.28x, worse than
plain zstd 1): its entropy tables are those of one mapper's values, hence the spread of clamps.

    python bench/train_tile_dict.py            # writes wmds/services/tile_dict.zstd
    python bench/train_tile_dict.py --check    # retrains and compares with the shipped file
    python bench/train_tile_dict.py --validate # retrains, sizes on the held-out seed 3
    python bench/train_tile_dict.py --q5 [--check | --validate]  # the same for "zstdq5"

``--q5``: the dictionary of the lossy codec ``"zstdq5"`` (wmds/services/tile_dict_q5.zstd, ID
0x9D1F), trained the same way on the same tiles with their cells floored to multiples of 5 as
that codec stores them (`wmds.services.tilecodec.Q5_TABLE`); --validate compares its sizes with
zlib 6 of the tiles before flooring.

Changing the dictionary changes what ``"zstd1d"`` means: tiles stored with the old one would no
longer decode. A new dictionary needs a new codec name (and the old one kept for decoding).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import multiprocessing
import sys
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wm_robots.agent import MapperAgent, MapperConfig, MapperMode
from wm_robots.sim import RobotSim
from wm_robots.world import load_world, spawn_pose
from wmds.services.grid import GridMeta, GridPublisher, OccupancyGrid
from wmds.services.tilecodec import Q5_TABLE, ZLIB6, decode_tile

OUT = Path(__file__).resolve().parents[1] / "wmds" / "services" / "tile_dict.zstd"
SEEDS = (1, 2)  # training runs per clamp; seed 3 is held out (--validate)
VALIDATION_SEED = 3
EXPLORE_S = 200.0  # simulated seconds of exploration per run
# Log-odds clamps (l_min, l_max) of the mapper, the simulator's default first: mappers differ
# in them, and they set the values saturated cells take (free 12 and occupied 97 with the
# default; free 5 / 2 / 1 with -3 / -4 / -5). The clamp (-4, 4) of bench/bench_grid.py's mapper is
# deliberately left out, so the benchmark measures a clamp the dictionary was not trained on.
CLAMPS = ((-2.0, 3.5), (-3.0, 3.0), (-5.0, 5.0), (-6.0, 6.0))
TRINARY = (65, 25)  # occupied / free thresholds (percent) of ROS map_saver's trinary maps
MAP_HZ = 1.0  # map publishes per simulated second (wm_robots.runner's default)
DICT_SIZE = 2048  # bytes
DICT_ID = 0x9D1E  # fixed, in zstd's unreserved range (32768 .. 2**31 - 1)
OUT_Q5 = OUT.with_name("tile_dict_q5.zstd")
DICT_ID_Q5 = 0x9D1F
LEVEL = 1


class RecordingTopic:
    """Enough of a `TopicStore` for `GridPublisher`: keeps the tile records written."""

    name = "map"

    def __init__(self) -> None:
        self.tiles: list[bytes] = []

    def put_many(self, items: list[tuple[str, Any]]) -> list[None]:
        for key, value in items:
            if key.startswith("/tiles/"):
                cells = decode_tile(value["codec"], value["data"], value["rows"], value["cols"])
                self.tiles.append(cells.tobytes())
        return [None] * len(items)

    def put(self, key: str, value: Any) -> None:
        self.put_many([(key, value)])

    def delete(self, key: str) -> None:
        pass

    def keys(self, prefix: str = "/") -> list[str]:
        return []

    def get(self, key: str) -> None:
        return None


def mapper_tiles(seed: int, clamp: tuple[float, float], seconds: float) -> list[bytes]:
    """The changed tiles a mapper exploring the shipped building publishes (seeded, virtual
    clock), with log-odds clamped to `clamp`."""
    world = load_world()
    rng = np.random.default_rng(seed)
    start = spawn_pose(world, "mapper")
    sim = RobotSim(world, start, np.random.default_rng(rng.integers(1 << 32)))
    config = MapperConfig()
    log_odds = dataclasses.replace(config.log_odds, l_min=clamp[0], l_max=clamp[1])
    config = dataclasses.replace(config, log_odds=log_odds)
    agent = MapperAgent(
        start, np.random.default_rng(rng.integers(1 << 32)), config, mode=MapperMode.EXPLORE
    )
    dt = agent.config.dt
    topic = RecordingTopic()
    now = [0.0]
    publisher = GridPublisher(topic, max_rate_hz=MAP_HZ * 1.25, codec=ZLIB6, clock=lambda: now[0])
    every = round(1.0 / MAP_HZ / dt)
    for k in range(round(seconds / dt)):
        now[0] = k * dt
        out = agent.tick(now[0], sim.odometry, sim.scan())
        sim.step(out.v, out.w, dt)
        if k % every == 0 or out.exploration_done:
            m = agent.map
            publisher.publish(OccupancyGrid(GridMeta(**m.meta()), m.to_occupancy()))
        if out.exploration_done:
            break
    publisher.flush()
    return topic.tiles


def trinary(tile: bytes) -> bytes:
    """A graded tile thresholded as ROS map_saver does: 100, 0, else -1."""
    cells = np.frombuffer(tile, np.int8)
    occupied, free = TRINARY
    known = cells >= 0
    values = np.where(cells >= occupied, 100, np.where(known & (cells <= free), 0, -1))
    return values.astype(np.int8).tobytes()


def _run(job: tuple[int, tuple[float, float], float]) -> list[bytes]:
    seed, clamp, seconds = job
    started = time.perf_counter()
    tiles = mapper_tiles(seed, clamp, seconds)
    print(
        f"seed {seed}, clamp {clamp}: {len(tiles)} tiles in {time.perf_counter() - started:.0f} s",
        file=sys.stderr,
    )
    return tiles


def samples(seeds: tuple[int, ...] = SEEDS, seconds: float = EXPLORE_S) -> list[bytes]:
    """Graded tiles of every seed and clamp, in a fixed order, then the same thresholded."""
    jobs = [(seed, clamp, seconds) for clamp in CLAMPS for seed in seeds]
    with multiprocessing.Pool(2) as pool:
        graded = [tile for tiles in pool.map(_run, jobs) for tile in tiles]
    return graded + [trinary(tile) for tile in graded]


def train(tiles: list[bytes], size: int = DICT_SIZE, dict_id: int = DICT_ID) -> bytes:
    # Single-threaded, fixed k/d: the fast-cover trainer is then deterministic.
    trained = zstandard.train_dictionary(
        size, tiles, k=1000, d=8, f=20, steps=0, threads=1, level=LEVEL, dict_id=dict_id
    )
    return trained.as_bytes()


def validate(data: bytes, table: bytes | None = None) -> None:
    """Bytes of the held-out seed's tiles with the dictionary (and plain zstd 1) over zlib 6."""
    zdict = zstandard.ZstdCompressionDict(data)
    ours = zstandard.ZstdCompressor(
        level=LEVEL, dict_data=zdict, write_content_size=True, write_dict_id=False
    )
    plain = zstandard.ZstdCompressor(level=LEVEL, write_content_size=True)
    for clamp in CLAMPS:
        graded = mapper_tiles(VALIDATION_SEED, clamp, EXPLORE_S)
        for name, tiles in (("graded", graded), ("trinary", [trinary(t) for t in graded])):
            base = sum(len(zlib.compress(t, 6)) for t in tiles)
            ours_bytes = sum(len(ours.compress(t.translate(table))) for t in tiles)
            print(
                f"held-out seed {VALIDATION_SEED}, clamp {clamp}, {name}: {len(tiles)} tiles,"
                f" dictionary {ours_bytes / base:.4f},"
                f" plain {sum(len(plain.compress(t)) for t in tiles) / base:.4f} x zlib 6"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--check", action="store_true", help="compare with the shipped file")
    parser.add_argument(
        "--validate", action="store_true", help="size against zlib 6 on the held-out seed"
    )
    parser.add_argument("--q5", action="store_true", help='the dictionary of "zstdq5"')
    args = parser.parse_args()
    table = Q5_TABLE if args.q5 else None
    if args.q5 and args.out == OUT:
        args.out = OUT_Q5
    data = train(
        [t.translate(table) for t in samples()], dict_id=DICT_ID_Q5 if args.q5 else DICT_ID
    )
    if args.validate:
        validate(data, table)
        return
    digest = hashlib.sha256(data).hexdigest()[:16]
    if args.check:
        same = args.out.read_bytes() == data
        print(f"retrained {len(data)} bytes, sha256 {digest}: {'same' if same else 'DIFFERENT'}")
        raise SystemExit(0 if same else 1)
    args.out.write_bytes(data)
    print(f"wrote {args.out} ({len(data)} bytes, sha256 {digest})")


if __name__ == "__main__":
    main()
