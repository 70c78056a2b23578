"""Micro-benchmark of the storage path (`wmds.storage`): how fast records are saved to SQLite.

``python bench/bench_storage.py [--quick] [--sync FULL|NORMAL]`` prints progress to stderr and,
as its last line, one JSON object of the figures measured (see docs/performance.md, "Storage
path (issue 16)").

Method:

- save: a replica opened on a fresh store (`open_replica`) writes N small records (distinct
  keys, the ingest records of `bench_live.py`) with `put_many` in batches of B, each batch
  saved by `persist`; ``records_per_s_save`` is N over the time spent in `persist` alone (the
  put's own work is not counted). ``records_per_s_save_one`` is the same with one record per
  save, as a local `put` of the live node does (one commit, so one fsync, per record).
- load: the store of the save run reopened (`open_replica`): ``records_per_s_load``.
- layouts: the same rows (`record_row` of the records, each with a 64-byte signature as the
  live nodes' are) written with ``executemany``, one transaction per batch of B, into a fresh
  WAL file of each records-table layout, the layouts taking turns batch by batch, so they
  compare within one run: ``rowid_indexed`` (the table of schema 2: a rowid table with the
  primary key and the ``(topic, key)`` index beside it), ``without_rowid_indexed`` and
  ``without_rowid`` (schema 3: the primary key is the table, no other index);
  ``layout_*_ratio`` is rows/s over ``rowid_indexed``'s.
- encodings: CPU time to make those rows with `packb` per value (schema 2's code) and with
  one reused packer (`record_rows`, when the version measured has it), by turns:
  ``encode_packer_ratio``.
- ``records_per_s_save_cpu``: N over the process's CPU time in `persist`, less sensitive than
  the wall time to other processes on the machine (the fsync's wait is not in it).

The script runs against any version of the code (it is the same script before and after a
change). Every figure is the best of `--repeat` runs (default 3): the machine is shared, and
the best run is the one least disturbed by other processes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sqlite3
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wmds.core import Record, ReplicaConfig
from wmds.storage import open_replica, persist
from wmds.storage import rows as rows_module
from wmds.storage.rows import RecordRow, record_row
from wmds.storage.sqlite import Synchronous

TOPIC = "bench"
COLUMNS = (
    "topic TEXT NOT NULL, origin TEXT NOT NULL, counter INTEGER NOT NULL, key TEXT NOT NULL,"
    " value BLOB, context BLOB NOT NULL, signature BLOB, PRIMARY KEY (topic, origin, counter)"
)
INDEX = "CREATE INDEX records_by_key ON records (topic, key)"
LAYOUTS = {
    "rowid_indexed": (f"CREATE TABLE records ({COLUMNS})", INDEX),
    "without_rowid_indexed": (f"CREATE TABLE records ({COLUMNS}) WITHOUT ROWID", INDEX),
    "without_rowid": (f"CREATE TABLE records ({COLUMNS}) WITHOUT ROWID",),
}


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def items(base: int, count: int) -> list[tuple[str, Any]]:
    return [(f"/ing/{j}", {"i": j, "v": "x" * 16}) for j in range(base, base + count)]


def save_run(
    path: Path, n: int, batch: int, sync: Synchronous
) -> tuple[float, float, list[Record]]:
    """Write `n` records in batches of `batch`, persisting each; return the seconds spent in
    `persist` (wall clock, then CPU) and the records written."""
    config = ReplicaConfig(node_id="bench", topics=frozenset({TOPIC}))
    replica, storage = open_replica(path, config, synchronous=sync)
    written: list[Record] = []
    spent = cpu = 0.0
    with storage:
        for base in range(0, n, batch):
            written.extend(replica.put_many(TOPIC, items(base, min(batch, n - base)), 0.0))
            start, start_cpu = time.perf_counter(), time.process_time()
            persist(replica, storage)
            spent += time.perf_counter() - start
            cpu += time.process_time() - start_cpu
            while replica.next_event() is not None:
                pass  # nobody watches: keep memory flat
    return spent, cpu, written


def load_run(path: Path, n: int) -> float:
    config = ReplicaConfig(node_id="bench", topics=frozenset({TOPIC}))
    start = time.perf_counter()
    replica, storage = open_replica(path, config)
    spent = time.perf_counter() - start
    storage.close()
    if len(replica.store(TOPIC)) != n:
        raise RuntimeError(f"loaded {len(replica.store(TOPIC))} records, not {n}")
    return spent


def layouts_run(tmp: Path, rows: list[RecordRow], batch: int, sync: str) -> dict[str, float]:
    """Seconds each layout took to take `rows` in transactions of `batch` rows, each into a
    fresh file; the layouts take turns at every batch (in a rotating order), so a disturbance
    of the machine falls on all of them alike."""
    conns = {}
    for name, ddl in LAYOUTS.items():
        conn = sqlite3.connect(tmp / f"{name}.db", isolation_level=None)
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute(f"PRAGMA synchronous = {sync}")
        for statement in ddl:
            conn.execute(statement)
        conns[name] = conn
    spent = dict.fromkeys(LAYOUTS, 0.0)
    insert = "INSERT OR REPLACE INTO records VALUES (?, ?, ?, ?, ?, ?, ?)"
    names = list(LAYOUTS)
    try:
        for turn, base in enumerate(range(0, len(rows), batch)):
            chunk = rows[base : base + batch]
            for k in range(len(names)):
                name = names[(turn + k) % len(names)]
                conn = conns[name]
                start = time.perf_counter()
                conn.execute("BEGIN IMMEDIATE")
                conn.executemany(insert, chunk)
                conn.execute("COMMIT")
                spent[name] += time.perf_counter() - start
    finally:
        for conn in conns.values():
            conn.close()
    return spent


def encoding_run(records: list[Record], batch: int) -> dict[str, float]:
    """CPU seconds to turn `records` into rows: `record_row` with `packb` (a packer made per
    value, as schema 2's code did) and, where this version has it, `record_rows` with one
    reused packer; by turns, batch by batch."""
    new = getattr(rows_module, "record_rows", None)
    pack = rows_module.new_packer() if new is not None else None
    spent = {"packb": 0.0, "packer": 0.0}
    for base in range(0, len(records), batch):
        chunk = records[base : base + batch]
        start = time.process_time()
        old_rows = [record_row(r) for r in chunk]
        spent["packb"] += time.process_time() - start
        if new is not None:
            start = time.process_time()
            new_rows = new(chunk, pack)
            spent["packer"] += time.process_time() - start
            if new_rows != old_rows:
                raise RuntimeError("the reused packer's rows differ from packb's")
    if new is None:
        del spent["packer"]
    return spent


def run(args: argparse.Namespace) -> dict[str, Any]:
    n = 20_000 if args.quick else 100_000
    n_one = 1_000 if args.quick else 5_000
    tmp = Path(tempfile.mkdtemp(prefix="wmds-bench-storage-"))
    best: dict[str, float] = {}

    def keep(name: str, count: int, seconds: float) -> None:
        best[name] = max(best.get(name, 0.0), count / seconds)

    try:
        for attempt in range(args.repeat):
            log(f"run {attempt + 1}/{args.repeat}: save {n} in batches of {args.batch}")
            path = tmp / f"save{attempt}.db"
            spent, cpu, written = save_run(path, n, args.batch, args.sync)
            keep("records_per_s_save", n, spent)
            keep("records_per_s_save_cpu", n, cpu)
            keep("records_per_s_load", n, load_run(path, n))
            log(f"run {attempt + 1}/{args.repeat}: save {n_one} one by one")
            spent, _, _ = save_run(tmp / f"one{attempt}.db", n_one, 1, args.sync)
            keep("records_per_s_save_one", n_one, spent)
            log(f"run {attempt + 1}/{args.repeat}: layouts, encodings")
            signature = os.urandom(64)
            signed = [replace(r, signature=signature) for r in written]
            rows = [record_row(r) for r in signed]
            (tmp / f"layouts{attempt}").mkdir()
            for name, seconds in layouts_run(tmp / f"layouts{attempt}", rows, args.batch,
                                             args.sync).items():  # fmt: skip
                keep(f"layout_{name}_rows_per_s", n, seconds)
            for name, seconds in encoding_run(signed, args.batch).items():
                keep(f"encode_{name}_rows_per_cpu_s", n, seconds)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out: dict[str, Any] = {name: round(value) for name, value in best.items()}
    base = best["layout_rowid_indexed_rows_per_s"]
    for name in LAYOUTS:
        out[f"layout_{name}_ratio"] = round(best[f"layout_{name}_rows_per_s"] / base, 2)
    if "encode_packer_rows_per_cpu_s" in best:
        ratio = best["encode_packer_rows_per_cpu_s"] / best["encode_packb_rows_per_cpu_s"]
        out["encode_packer_ratio"] = round(ratio, 2)
    out.update(
        records=n,
        batch=args.batch,
        sync=args.sync,
        repeat=args.repeat,
        sqlite=sqlite3.sqlite_version,
        loadavg=[round(x, 2) for x in os.getloadavg()],
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 000 records, not 100 000")
    parser.add_argument("--batch", type=int, default=500, help="records per save (put_many)")
    parser.add_argument("--sync", choices=("FULL", "NORMAL"), default="FULL")
    parser.add_argument("--repeat", type=int, default=3, help="runs; the best is reported")
    args = parser.parse_args()
    if args.batch < 1 or args.repeat < 1:
        parser.error("--batch and --repeat must be at least 1")
    print(json.dumps(run(args)))


if __name__ == "__main__":
    main()
