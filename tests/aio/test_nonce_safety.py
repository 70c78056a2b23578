"""No (sender id, counter) pair is ever sealed twice under one team key, whatever happens to
the files of a node's data directory around its store (docs/security.md §3).

Each test runs live nodes on one data directory with the real team-key sealer, records every
(sender id, counter) pair they seal, tampers with the directory between runs as a user might,
and checks that no pair was sealed twice.
"""

from __future__ import annotations

import asyncio
import shutil
import sqlite3
from collections.abc import Callable, Hashable
from pathlib import Path

import pytest

from tests.aio.conftest import MakeNode
from wmds.aio import Node
from wmds.aio.sealing import DatagramSealer, SealerFactory
from wmds.security import ResolvedKey, StoreNonceSource, make_sealer

KEY = bytes(range(7, 39))
RESOLVED = ResolvedKey(KEY, None, False, False, "test key")
BLOCK = 4  # small blocks: several reservations per run
Pair = tuple[str, int]


class Recording:
    """A sealer that records the (sender id, counter) of every datagram it seals."""

    insecure = False

    def __init__(self, inner: DatagramSealer, pairs: list[Pair]) -> None:
        self._inner = inner
        self._pairs = pairs
        self.overhead = inner.overhead

    def seal(self, plaintext: bytes) -> bytes:
        wire = self._inner.seal(plaintext)
        n = wire[5]
        self._pairs.append((wire[6 : 6 + n].decode(), int.from_bytes(wire[6 + n : 14 + n], "big")))
        return wire

    def open(self, datagram: bytes, source: Hashable = None, now: float | None = None) -> bytes:
        return self._inner.open(datagram, source, now)


def recorded(pairs: list[Pair]) -> SealerFactory:
    def make(node_id: str, data_dir: Path) -> tuple[DatagramSealer, StoreNonceSource | None]:
        sealer, nonces = make_sealer(RESOLVED, node_id, data_dir, block=BLOCK)
        return Recording(sealer, pairs), nonces

    return make


async def run(
    make_node: MakeNode, data: Path, pairs: list[Pair], writes: int = 6, prefix: str = "/p"
) -> Node:
    """Start a node on `data`, write (each write is sealed and sent), stop it."""
    before = len(pairs)
    node = await make_node("alpha", data_dir=data, sealer=recorded(pairs))
    for i in range(writes):
        node.topic("pois").put(f"{prefix}{i}", {"i": i})
        await asyncio.sleep(0.01)
    await node.stop()
    assert len(pairs) - before > BLOCK  # more than one block was drawn
    return node


def no_pair_twice(pairs: list[Pair]) -> None:
    repeated = sorted({pair for pair in pairs if pairs.count(pair) > 1})
    assert not repeated, f"nonces reused: {repeated[:5]}"


def outside_the_store(data: Path) -> list[Path]:
    """Every file of the data directory that is not the store (node.db and its WAL)."""
    return [p for p in data.iterdir() if p.is_file() and not p.name.startswith("node.db")]


def tamper_each(data: Path, action: Callable[[Path], object]) -> None:
    for path in outside_the_store(data):
        action(path)


async def test_files_beside_the_store_deleted(make_node: MakeNode, tmp_path: Path) -> None:
    """Deleting the counter file (the obvious reaction to "it is corrupt") reused nonces."""
    data, pairs = tmp_path / "a", list[Pair]()
    first = await run(make_node, data, pairs)
    tamper_each(data, lambda path: path.unlink())
    again = await run(make_node, data, pairs)
    assert again.node_id == first.node_id  # the node keeps its identity
    no_pair_twice(pairs)


@pytest.mark.parametrize("content", [b"", b"garbage\n", b"1\n"])
async def test_files_beside_the_store_truncated_or_overwritten(
    make_node: MakeNode, tmp_path: Path, content: bytes
) -> None:
    data, pairs = tmp_path / "a", list[Pair]()
    first = await run(make_node, data, pairs)
    tamper_each(data, lambda path: path.write_bytes(content))
    again = await run(make_node, data, pairs)
    assert again.node_id == first.node_id
    no_pair_twice(pairs)


async def test_files_beside_the_store_replaced_by_older_copies(
    make_node: MakeNode, tmp_path: Path
) -> None:
    data, copies, pairs = tmp_path / "a", tmp_path / "copies", list[Pair]()
    await run(make_node, data, pairs)
    copies.mkdir()
    for path in outside_the_store(data):
        shutil.copy2(path, copies / path.name)
    await run(make_node, data, pairs)
    for path in copies.iterdir():
        shutil.copy2(path, data / path.name)
    await run(make_node, data, pairs)
    no_pair_twice(pairs)


async def test_store_deleted_but_the_rest_kept(make_node: MakeNode, tmp_path: Path) -> None:
    data, pairs = tmp_path / "a", list[Pair]()
    first = await run(make_node, data, pairs)
    for path in data.glob("node.db*"):
        path.unlink()
    again = await run(make_node, data, pairs)
    assert again.node_id != first.node_id  # a new store is a new node
    no_pair_twice(pairs)


def make_legacy(data: Path) -> None:
    """Make the store look like one written before the nonce mark moved into it."""
    conn = sqlite3.connect(data / "node.db")
    with conn:
        conn.execute("DELETE FROM meta WHERE name = 'seal_mark'")
    conn.close()


@pytest.mark.parametrize("counter_file", ["missing", "corrupt"])
async def test_a_store_whose_mark_is_lost_continues_under_a_new_node_id(
    make_node: MakeNode, tmp_path: Path, caplog: pytest.LogCaptureFixture, counter_file: str
) -> None:
    """A store that holds a node id but no nonce mark (nor a usable old counter file): the
    counters its node used are unknown, so it continues as a new node id, keeping its data."""
    data, pairs = tmp_path / "a", list[Pair]()
    first = await run(make_node, data, pairs)
    make_legacy(data)
    if counter_file == "missing":
        (data / "seal.counter").unlink(missing_ok=True)
    else:
        (data / "seal.counter").write_text("garbage\n")
    caplog.set_level("WARNING", logger="wmds.aio")
    again = await run(make_node, data, pairs, prefix="/q")
    assert again.node_id != first.node_id and again.node_id.startswith("alpha-")
    warned = [r.getMessage() for r in caplog.records if "nonce" in r.getMessage()]
    assert len(warned) == 1 and first.node_id in warned[0] and again.node_id in warned[0]
    no_pair_twice(pairs)
    held = await make_node("alpha", data_dir=data)  # and its data is still there
    assert held.node_id == again.node_id
    assert held.topic("pois").get("/p0") is not None and held.topic("pois").get("/q0")
    origins = {r.dot.node for r in held.replica.store("pois").records()}
    assert first.node_id in origins and again.node_id in origins


async def test_an_old_counter_file_is_adopted_into_the_store(
    make_node: MakeNode, tmp_path: Path
) -> None:
    """A store from before the mark moved into it keeps its node id when its counter file is
    there: the counters go on above the file's mark, and the file is gone afterwards."""
    data, pairs = tmp_path / "a", list[Pair]()
    first = await run(make_node, data, pairs)
    make_legacy(data)
    mark, before = max(counter for _, counter in pairs) + 1000, len(pairs)
    (data / "seal.counter").write_text(f"{mark}\n")
    again = await run(make_node, data, pairs)
    assert again.node_id == first.node_id
    assert min(counter for _, counter in pairs[before:]) == mark
    assert not (data / "seal.counter").exists()
    no_pair_twice(pairs)


async def test_a_restored_backup_run_as_security_md_says_reuses_no_nonce(
    make_node: MakeNode, tmp_path: Path
) -> None:
    """A backup restored as is would reuse nonces (not covered); deleting its mark before its
    first start, as docs/security.md §3 says, makes it continue under a new node id."""
    data, backup, pairs = tmp_path / "a", tmp_path / "backup", list[Pair]()
    first = await run(make_node, data, pairs)
    shutil.copytree(data, backup)
    await run(make_node, data, pairs)  # the original goes on sealing above the backup's mark
    shutil.rmtree(data)
    shutil.copytree(backup, data)
    conn = sqlite3.connect(data / "node.db")  # the command of docs/security.md §3
    with conn:
        conn.execute("DELETE FROM meta WHERE name = 'seal_mark'")
    conn.close()
    restored = await run(make_node, data, pairs)
    assert restored.node_id != first.node_id
    no_pair_twice(pairs)
