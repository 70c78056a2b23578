"""Nonce counters: unique, reserved in blocks in the node's store, never repeated after a
crash, never past 2**64-1; the counter file of earlier versions adopted once."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from tests.helpers import run_and_kill
from wmds.security import (
    COUNTER_MAX,
    MemoryNonceSource,
    NonceError,
    StoreNonceSource,
    read_counter_file,
)
from wmds.storage import SqliteStorage, StorageError

DRAWER = Path(__file__).with_name("nonce_drawer.py")


def store(tmp_path: Path, node_id: str = "r1") -> SqliteStorage:
    return SqliteStorage(tmp_path / "node.db", node_id=node_id)


def attached(storage: SqliteStorage, block: int = 65536, **kw: Path) -> StoreNonceSource:
    nonces = StoreNonceSource(block=block, **kw)
    assert nonces.attach(storage)
    return nonces


def test_memory_source_counts_from_one_and_stops_at_the_top() -> None:
    nonces = MemoryNonceSource()
    assert nonces.start == 1 and [nonces.next() for _ in range(3)] == [1, 2, 3]
    top = MemoryNonceSource(COUNTER_MAX)
    assert top.next() == COUNTER_MAX
    with pytest.raises(NonceError, match="exhausted"):
        top.next()
    with pytest.raises(ValueError):
        MemoryNonceSource(0)


def test_store_source_reserves_blocks_before_use(tmp_path: Path) -> None:
    with store(tmp_path) as storage:
        assert storage.seal_mark() == 1  # born with the node id
        nonces = attached(storage, block=10)
        assert nonces.start == 1 and storage.seal_mark() == 1  # nothing reserved until used
        assert nonces.next() == 1
        assert storage.seal_mark() == 11  # in the store before counter 1 was handed out
        assert [nonces.next() for _ in range(9)] == list(range(2, 11))
        assert storage.seal_mark() == 11  # no write inside a block
        assert nonces.next() == 11 and storage.seal_mark() == 21
        assert [p.name for p in tmp_path.iterdir() if "counter" in p.name] == []  # no file


def test_restart_after_a_crash_starts_above_every_earlier_counter(tmp_path: Path) -> None:
    used: list[int] = []
    for run in range(5):
        with store(tmp_path) as storage:  # the source is never closed: as if killed
            nonces = attached(storage, block=100)
            drawn = [nonces.next() for _ in range(37 * run + 1)]
            assert not used or drawn[0] > max(used)
            used.extend(drawn)
    assert len(used) == len(set(used))


def test_restart_without_drawing_keeps_the_mark(tmp_path: Path) -> None:
    with store(tmp_path) as storage:
        attached(storage, block=5).next()
    with store(tmp_path) as storage:
        assert attached(storage, block=5).start == 6  # opened without use: nothing skipped
    with store(tmp_path) as storage:
        assert attached(storage, block=5).next() == 6


def test_store_source_stops_at_the_top(tmp_path: Path) -> None:
    with store(tmp_path) as storage:
        storage.reserve_seal_mark(COUNTER_MAX - 1)
        nonces = attached(storage)
        assert nonces.next() == COUNTER_MAX - 1
        assert storage.seal_mark() == COUNTER_MAX + 1  # the reservation is capped
        assert nonces.next() == COUNTER_MAX
        with pytest.raises(NonceError, match="exhausted"):
            nonces.next()
    with store(tmp_path) as storage, pytest.raises(NonceError, match="exhausted"):
        attached(storage).next()


@pytest.mark.parametrize("value", [None, "", "abc", "0", "-5", str(COUNTER_MAX + 2), 7])
def test_a_missing_or_corrupt_mark_is_lost_not_restarted(tmp_path: Path, value: object) -> None:
    with store(tmp_path):
        pass
    conn = sqlite3.connect(tmp_path / "node.db")
    with conn:
        conn.execute("DELETE FROM meta WHERE name = 'seal_mark'")
        if value is not None:
            conn.execute("INSERT INTO meta VALUES ('seal_mark', ?)", (value,))
    conn.close()
    with store(tmp_path) as storage:
        assert storage.seal_mark() is None
        nonces = StoreNonceSource()
        assert not nonces.attach(storage)  # the node must take a new node id
        with pytest.raises(NonceError, match="not attached"):
            nonces.next()


def legacy(tmp_path: Path, content: str) -> Path:
    path = tmp_path / "seal.counter"
    path.write_text(content)
    (tmp_path / "seal.counter.lock").touch()
    return path


@pytest.mark.parametrize(("content", "mark", "start"), [("500\n", 1, 500), ("5\n", 40, 40)])
def test_an_old_counter_file_is_adopted_once(
    tmp_path: Path, content: str, mark: int, start: int
) -> None:
    path = legacy(tmp_path, content)
    with store(tmp_path) as storage:
        storage.reserve_seal_mark(mark)
        nonces = attached(storage, block=10, legacy_file=path)
        assert nonces.start == start and storage.seal_mark() == start  # the higher, kept
        assert not path.exists() and not path.with_name("seal.counter.lock").exists()
        assert nonces.next() == start


def test_an_old_counter_file_is_all_a_markless_store_can_go_on_from(tmp_path: Path) -> None:
    path = tmp_path / "seal.counter"
    with store(tmp_path) as storage:
        storage._open_conn().execute("DELETE FROM meta WHERE name = 'seal_mark'")
        assert not StoreNonceSource(legacy_file=path).attach(storage)  # no file: lost
        legacy(tmp_path, "garbage\n")
        assert not StoreNonceSource(legacy_file=path).attach(storage)  # corrupt: lost
        legacy(tmp_path, "77\n")
        assert attached(storage, legacy_file=path).start == 77
        assert storage.seal_mark() == 77 and not path.exists()


def test_read_counter_file(tmp_path: Path) -> None:
    path = tmp_path / "seal.counter"
    assert read_counter_file(path) is None
    for content in ["", "abc\n", "0\n", f"{COUNTER_MAX + 2}\n", "1 2\n"]:
        path.write_text(content)
        with pytest.raises(NonceError, match="corrupt"):
            read_counter_file(path)
    path.write_text("7\n")
    assert read_counter_file(path) == 7


def test_a_failed_reservation_hands_out_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with store(tmp_path) as storage:
        nonces = attached(storage)
        reserve = storage.reserve_seal_mark

        def full(mark: int) -> None:
            raise StorageError("disk full (simulated)")

        monkeypatch.setattr(storage, "reserve_seal_mark", full)
        with pytest.raises(StorageError, match="disk full"):
            nonces.next()
        monkeypatch.setattr(storage, "reserve_seal_mark", reserve)
        assert nonces.next() == 1 and storage.seal_mark() == 1 + 65536


def test_unattached_and_closed_sources_refuse(tmp_path: Path) -> None:
    nonces = StoreNonceSource()
    with pytest.raises(NonceError, match="not attached"):
        nonces.next()
    with pytest.raises(NonceError, match="not attached"):
        _ = nonces.start
    with store(tmp_path) as storage:
        nonces = attached(storage)
        nonces.close()
        nonces.close()
        with pytest.raises(NonceError, match="closed"):
            nonces.next()
        with pytest.raises(NonceError, match="closed"):
            nonces.attach(storage)
    with pytest.raises(ValueError, match="block"):
        StoreNonceSource(block=0)


def _draw_and_kill(path: Path, block: int, kill_after: int) -> list[int]:
    lines = run_and_kill([str(DRAWER), str(path), str(block)], kill_after, 0.002, timeout=20.0)
    return [int(line) for line in lines if line.endswith("\n")]


def test_counters_are_never_reused_after_sigkill(tmp_path: Path) -> None:
    """Kill a sealing process mid-loop (in a block, or while it reserves the next) three
    times."""
    path = tmp_path / "node.db"
    everything: list[int] = []
    for kill_after in (150, 333, 257):
        drawn = _draw_and_kill(path, 64, kill_after)
        assert drawn == sorted(set(drawn)) and len(drawn) >= kill_after
        assert not everything or drawn[0] > max(everything)
        everything.extend(drawn)
    with SqliteStorage(path, node_id="r1") as storage:
        assert attached(storage).next() > max(everything)


def test_counters_are_never_reused_when_the_log_is_deleted_after_a_sigkill(tmp_path: Path) -> None:
    """After a crash the store's write-ahead log (node.db-wal) holds its last commits; a user
    deleting it rolls the store back, but never below its last reservation. (A kill during a
    checkpoint leaves some of the log's pages in the store already: without the log the store
    is then corrupt, and refuses to open, saying so: no counter is reused either.)"""
    path = tmp_path / "node.db"
    wal = Path(f"{path}-wal")
    everything: list[int] = []
    for kill_after in (150, 333):
        drawn = _draw_and_kill(path, 64, kill_after)
        assert not everything or drawn[0] > max(everything)
        everything.extend(drawn)
        assert wal.exists()
        wal.unlink()
        try:
            storage = SqliteStorage(path, node_id="r1")
        except StorageError as exc:
            assert "is corrupt" in str(exc)
            return
        with storage:
            assert attached(storage).next() > max(everything)
