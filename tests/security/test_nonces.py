"""Nonce counters: unique, persisted in blocks, never repeated after a crash, never past 2**64-1."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.helpers import run_and_kill
from wmds.security import COUNTER_MAX, FileNonceSource, MemoryNonceSource, NonceError

DRAWER = Path(__file__).with_name("nonce_drawer.py")


def test_memory_source_counts_from_one_and_stops_at_the_top() -> None:
    nonces = MemoryNonceSource()
    assert nonces.start == 1 and [nonces.next() for _ in range(3)] == [1, 2, 3]
    top = MemoryNonceSource(COUNTER_MAX)
    assert top.next() == COUNTER_MAX
    with pytest.raises(NonceError, match="exhausted"):
        top.next()
    with pytest.raises(ValueError):
        MemoryNonceSource(0)


def test_file_source_reserves_blocks_before_use(tmp_path: Path) -> None:
    path = tmp_path / "seal.counter"
    with FileNonceSource(path, block=10) as nonces:
        assert nonces.start == 1 and not path.exists()  # nothing reserved until first use
        assert nonces.next() == 1
        assert path.read_text() == "11\n"  # on disk before counter 1 was handed out
        assert [nonces.next() for _ in range(9)] == list(range(2, 11))
        assert path.read_text() == "11\n"  # no write inside a block
        assert nonces.next() == 11 and path.read_text() == "21\n"
    assert oct(path.stat().st_mode & 0o777) == "0o600"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seal.counter", "seal.counter.lock"]


def _die(nonces: FileNonceSource) -> None:
    """Drop the source as a SIGKILL would: the lock goes, nothing else is written."""
    assert nonces._lock_fd is not None
    os.close(nonces._lock_fd)
    nonces._lock_fd = None


def test_restart_after_a_simulated_crash_starts_above_every_earlier_counter(
    tmp_path: Path,
) -> None:
    path = tmp_path / "seal.counter"
    used: list[int] = []
    for run in range(5):
        nonces = FileNonceSource(path, block=100)
        drawn = [nonces.next() for _ in range(37 * run + 1)]
        assert not used or drawn[0] > max(used)
        used.extend(drawn)
        _die(nonces)
    assert len(used) == len(set(used))


def test_restart_without_drawing_keeps_the_mark(tmp_path: Path) -> None:
    path = tmp_path / "seal.counter"
    with FileNonceSource(path, block=5) as nonces:
        nonces.next()
    with FileNonceSource(path, block=5) as nonces:
        assert nonces.start == 6  # opened and closed without use: nothing skipped
    with FileNonceSource(path, block=5) as nonces:
        assert nonces.next() == 6


def test_one_process_per_file(tmp_path: Path) -> None:
    path = tmp_path / "seal.counter"
    with FileNonceSource(path), pytest.raises(NonceError, match="in use"):
        FileNonceSource(path)
    FileNonceSource(path).close()  # free again once closed


def test_file_source_stops_at_the_top(tmp_path: Path) -> None:
    path = tmp_path / "seal.counter"
    path.write_text(f"{COUNTER_MAX - 1}\n")
    with FileNonceSource(path, block=65536) as nonces:
        assert nonces.next() == COUNTER_MAX - 1
        assert path.read_text() == f"{COUNTER_MAX + 1}\n"  # the reservation is capped
        assert nonces.next() == COUNTER_MAX
        with pytest.raises(NonceError, match="exhausted"):
            nonces.next()
    with FileNonceSource(path) as nonces, pytest.raises(NonceError, match="exhausted"):
        nonces.next()


@pytest.mark.parametrize("content", ["", "abc\n", "0\n", "-5\n", f"{COUNTER_MAX + 2}\n", "1 2\n"])
def test_corrupt_file_is_refused_not_restarted(tmp_path: Path, content: str) -> None:
    path = tmp_path / "seal.counter"
    path.write_text(content)
    with pytest.raises(NonceError, match="corrupt"):
        FileNonceSource(path)
    FileNonceSource(path.with_name("other")).close()  # the failed open released its lock
    path.write_text("7\n")
    with FileNonceSource(path) as nonces:
        assert nonces.next() == 7


def test_failed_reservation_is_a_clear_error_and_hands_out_nothing(tmp_path: Path) -> None:
    path = tmp_path / "seal.counter"
    (tmp_path / ".seal.counter.tmp").mkdir()  # the temporary file cannot be written (even as root)
    with FileNonceSource(path) as nonces:
        with pytest.raises(NonceError, match="cannot reserve"):
            nonces.next()
        (tmp_path / ".seal.counter.tmp").rmdir()
        assert nonces.next() == 1 and path.read_text() == f"{1 + 65536}\n"


def test_closed_file_source_refuses(tmp_path: Path) -> None:
    nonces = FileNonceSource(tmp_path / "seal.counter")
    nonces.close()
    nonces.close()
    with pytest.raises(NonceError, match="closed"):
        nonces.next()


def _draw_and_kill(path: Path, block: int, kill_after: int) -> list[int]:
    lines = run_and_kill([str(DRAWER), str(path), str(block)], kill_after, 0.002, timeout=20.0)
    return [int(line) for line in lines if line.endswith("\n")]


def test_counters_are_never_reused_after_sigkill(tmp_path: Path) -> None:
    """Kill a drawer mid-loop (in a block, or while it reserves the next) three times."""
    path = tmp_path / "seal.counter"
    everything: list[int] = []
    for kill_after in (150, 333, 257):
        drawn = _draw_and_kill(path, 64, kill_after)
        assert drawn == sorted(set(drawn)) and len(drawn) >= kill_after
        assert not everything or drawn[0] > max(everything)
        everything.extend(drawn)
    with FileNonceSource(path) as nonces:
        assert nonces.next() > max(everything)
