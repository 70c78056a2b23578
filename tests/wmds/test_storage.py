"""Tests of the SQLite persistence layer (wmds.storage) on real files.

A replica reopened from its file must have exactly the state it had (records with siblings and
tombstones, knowledge, counters), superseded versions must leave the file, and a counter must
never be reused, even when the writer is killed with SIGKILL in the middle of a burst.
"""

from __future__ import annotations

import logging
import random
import sqlite3
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.helpers import run_and_kill
from tests.wmds.strategies import small_keys, values
from wmds.core import Dot, Knowledge, Record, Replica, ReplicaConfig, VersionVector
from wmds.core.ids import origin_of
from wmds.storage import (
    APPLICATION_ID,
    SCHEMA_VERSION,
    SqliteStorage,
    StorageError,
    open_replica,
    persist,
)
from wmds.storage.rows import (
    knowledge_from_rows,
    knowledge_rows,
    new_packer,
    record_from_row,
    record_row,
    record_rows,
)

TOPICS = frozenset({"objects", "poses", "alerts"})
WINNER_ONLY = frozenset({"poses"})


def config(node_id: str = "a", topics: frozenset[str] = TOPICS, **kw: Any) -> ReplicaConfig:
    return ReplicaConfig(node_id=node_id, topics=topics, winner_only=WINNER_ONLY, **kw)


def snapshot(replica: Replica) -> dict[str, dict[str, object]]:
    """Everything observable of a replica's stores."""
    out: dict[str, dict[str, object]] = {}
    for topic in replica.topics:
        store = replica.store(topic)
        every_key = store.keys(include_deleted=True)
        out[topic] = {
            "records": sorted(store.records(), key=lambda r: r.dot),
            "knowledge": list(store.knowledge.entries()),
            "counter": store.counter,
            "keys": replica.keys(topic),
            "every_key": every_key,
            "entries": {key: replica.get(topic, key) for key in every_key},
        }
    return out


def reopen(path: Path, cfg: ReplicaConfig) -> dict[str, dict[str, object]]:
    replica, storage = open_replica(path, cfg)
    storage.close()
    return snapshot(replica)


def rows(path: Path, sql: str, *args: object) -> list[tuple[Any, ...]]:
    """Query a closed store file directly."""
    conn = sqlite3.connect(path)
    try:
        return conn.execute(sql, args).fetchall()
    finally:
        conn.close()


def record_count(path: Path, topic: str) -> int:
    return rows(path, "SELECT count(*) FROM records WHERE topic = ?", topic)[0][0]


# -- round trips -------------------------------------------------------------------------


def test_round_trip_of_puts_deletes_siblings_and_tombstones(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    b = Replica(config("b"))

    a.put("objects", "/o/1", {"name": "crate", "size": 3}, 0)
    a.put("objects", "/o/2", {}, 0)  # an empty object is a value, not a tombstone
    a.put("objects", "/o/bin", {"jpeg": b"\xff\xd8\x00\x01", "nested": [{"b": b""}, 1.5]}, 0)
    persist(a, storage)
    a.put("objects", "/o/1", {"name": "crate", "size": 4}, 0)  # supersedes the first
    a.delete("objects", "/o/2", 0)
    # b writes the same keys without having seen a's versions: siblings.
    for record in (
        b.put("objects", "/o/1", {"name": "box"}, 0),
        b.put("objects", "/o/3", {"by": "b"}, 0),
        b.put("poses", "/robot/r1", {"x": 1.0}, 0),
    ):
        a.store(record.topic).apply(record)
    persist(a, storage)
    a.put("poses", "/robot/r1", {"x": 2.0}, 0)
    a.put("alerts", "/alert/1", {"text": "low battery", "level": 2**64 - 1}, 0)
    b.store("alerts").apply(a.get("alerts", "/alert/1").winner)  # b learns a's alert...
    a.store("alerts").apply(b.delete("alerts", "/alert/1", 0))  # ...and deletes it
    persist(a, storage)
    storage.close()

    assert len(a.get("objects", "/o/1").versions) == 2
    assert a.get("objects", "/o/2").deleted
    assert a.get("alerts", "/alert/1").deleted
    before = snapshot(a)
    after = reopen(path, config("a"))
    assert after == before
    assert after["objects"]["entries"]["/o/2"].winner.value is None
    assert reopen(path, config("a")) == before  # loading does not change the file


def test_knowledge_with_exceptions_and_counters_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    b = Replica(config("b"))
    written = [b.put("objects", f"/b/{i}", {"i": i}, 0) for i in range(10)]
    for record in written[5:]:  # out of order: b:6..10 are exceptions above base 0
        a.store("objects").apply(record)
    a.store("objects").merge_knowledge(Knowledge.of_dots([Dot("c", 1), Dot("c", 7)]))
    for _ in range(3):
        a.put("objects", "/mine", {"n": 1}, 0)
    persist(a, storage)
    storage.close()

    replica, storage = open_replica(path, config("a"))
    with storage:
        store = replica.store("objects")
        assert store.knowledge == a.store("objects").knowledge
        assert store.knowledge.exceptions("b") == (6, 7, 8, 9, 10)
        assert store.knowledge.exceptions("c") == (7,)
        assert store.counter == 3
        assert replica.put("objects", "/mine", {"n": 2}, 0).dot == Dot("a", 4)


def test_superseded_versions_leave_the_file(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    b = Replica(config("b"))
    for i in range(20):
        a.put("objects", "/o/1", {"i": i}, 0)
        a.put("poses", f"/p/{i % 3}", {"i": i}, 0)
        if i % 4 == 0:
            persist(a, storage)
    a.store("objects").apply(b.put("objects", "/o/1", {"by": "b"}, 0))  # a sibling
    persist(a, storage)
    assert len(a.store("objects")) == 2
    a.put("objects", "/o/1", {"resolved": True}, 0)  # supersedes both siblings
    a.delete("poses", "/p/0", 0)
    persist(a, storage)
    storage.close()
    for topic in ("objects", "poses"):
        assert record_count(path, topic) == len(a.store(topic))
    assert record_count(path, "objects") == 1
    assert rows(path, "SELECT count(*) FROM records WHERE value IS NULL") == [(1,)]


def test_save_is_one_row_per_change_for_a_small_write(tmp_path: Path) -> None:
    """The common case writes the record, the counter and the one knowledge row that moved."""
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    b = Replica(config("b"))
    a.store("objects").apply(b.put("objects", "/b", {"v": 1}, 0))
    a.put("objects", "/a", {"v": 1}, 0)
    persist(a, storage)
    statements: list[str] = []
    storage._conn.set_trace_callback(statements.append)  # type: ignore[union-attr]
    a.put("objects", "/a", {"v": 2}, 0)
    persist(a, storage)
    storage._conn.set_trace_callback(None)  # type: ignore[union-attr]
    storage.close()
    writes = [s for s in statements if s.split()[0] in ("INSERT", "DELETE", "UPDATE")]
    assert len(writes) == 4, writes  # delete old version, insert new, counter, knowledge of a
    assert not any("knowledge" in s and "'b'" in s for s in writes)


def test_persist_reports_whether_anything_was_written(tmp_path: Path) -> None:
    a, storage = open_replica(tmp_path / "a.db", config("a"))
    with storage:
        assert not persist(a, storage)
        a.put("objects", "/x", {"v": 1}, 0)
        assert persist(a, storage)
        assert not persist(a, storage)


def test_a_failed_save_keeps_its_changes_for_the_next(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    a.put("objects", "/x", {"v": 1}, 0)
    persist(a, storage)
    a.put("objects", "/x", {"v": 2}, 0)
    a.put("alerts", "/y", {"v": 1}, 0)

    def broken(*args: object) -> None:
        raise sqlite3.OperationalError("disk I/O error")

    monkeypatch.setattr(storage, "_save_dirty", broken)
    with pytest.raises(StorageError, match=r"a\.db.*disk I/O error"):
        persist(a, storage)
    assert storage.has_pending
    monkeypatch.undo()
    a.put("objects", "/z", {"v": 1}, 0)
    assert persist(a, storage)
    assert not storage.has_pending
    storage.close()
    assert reopen(path, config("a")) == snapshot(a)


# -- property test -----------------------------------------------------------------------

PROPERTY_TOPICS = frozenset({"t", "w"})  # "w" is winner-only

ops = st.lists(
    st.one_of(
        st.tuples(st.just("put"), st.sampled_from(sorted(PROPERTY_TOPICS)), small_keys, values),
        st.tuples(st.just("delete"), st.sampled_from(sorted(PROPERTY_TOPICS)), small_keys),
        st.tuples(st.just("remote"), st.sampled_from(sorted(PROPERTY_TOPICS)), small_keys, values),
        st.tuples(st.just("learn"), st.sampled_from(sorted(PROPERTY_TOPICS)), small_keys),
        st.tuples(st.just("deliver"), st.integers(0, 1000)),
        st.tuples(st.just("save")),
        st.tuples(st.just("reopen")),
    ),
    max_size=40,
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops)
def test_reopened_replica_equals_saved_one(operations: list[tuple[Any, ...]]) -> None:
    cfg = ReplicaConfig(node_id="a", topics=PROPERTY_TOPICS, winner_only=frozenset({"w"}))
    b = Replica(ReplicaConfig(node_id="b", topics=PROPERTY_TOPICS, winner_only=frozenset({"w"})))
    in_flight: list[Record] = []  # b's writes not yet delivered to a
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "a.db"
        a, storage = open_replica(path, cfg, synchronous="NORMAL")  # fast; not a crash test
        try:
            for op in operations:
                kind = op[0]
                if kind == "put":
                    a.put(op[1], op[2], op[3], 0)
                elif kind == "delete":
                    a.delete(op[1], op[2], 0)
                elif kind == "remote":
                    in_flight.append(b.put(op[1], op[2], op[3], 0))
                elif kind == "learn":  # b learns a's versions, so its next write supersedes
                    entry = a.get(op[1], op[2])
                    for version in entry.versions if entry else ():
                        b.store(op[1]).apply(version)
                elif kind == "deliver" and in_flight:
                    record = in_flight.pop(op[1] % len(in_flight))
                    a.store(record.topic).apply(record)
                elif kind == "save":
                    persist(a, storage)
                elif kind == "reopen":
                    persist(a, storage)
                    storage.close()
                    expected = snapshot(a)
                    a, storage = open_replica(path, cfg, synchronous="NORMAL")
                    assert snapshot(a) == expected
            persist(a, storage)
        finally:
            storage.close()
        assert reopen(path, cfg) == snapshot(a)
        for topic in PROPERTY_TOPICS:
            assert record_count(path, topic) == len(a.store(topic))


# -- rows --------------------------------------------------------------------------------


def test_row_encoding_round_trips() -> None:
    b = Replica(config("b"))
    b.put("objects", "/k", {"v": 1}, 0)
    record = b.put("objects", "/k", {"blob": b"\x00", "list": [1, "x", None]}, 0)
    assert record_from_row(*record_row(record)) == record
    tombstone = b.delete("objects", "/k", 0)
    assert tombstone is not None
    row = record_row(tombstone)
    assert row[4] is None
    assert record_from_row(*row) == tombstone
    # A context read while a dot below was unknown keeps that dot beyond its counter.
    stale = VersionVector({"a": 2}, [Dot("a", 7), Dot("c", 4)])
    written = b.put("objects", "/k", {"v": 3}, 0, context=stale)
    assert written.context.dots == {Dot("a", 7), Dot("c", 4)}
    assert record_from_row(*record_row(written)) == written
    # One reused packer gives the bytes `packb` gives, after a value it refused too.
    pack = new_packer()
    with pytest.raises(TypeError):
        pack({"x": object()})
    batch = [record, tombstone, written]
    assert record_rows(batch, pack) == [record_row(r) for r in batch]
    knowledge = Knowledge.of_dots([Dot("a", 1), Dot("a", 2), Dot("a", 5), Dot("a", 6), Dot("b", 9)])
    encoded = knowledge_rows(knowledge)
    assert knowledge_from_rows((o, base, blob) for o, (base, blob) in encoded.items()) == knowledge


# -- identity, subscriptions, dropped topics ---------------------------------------------


def test_node_id_is_claimed_and_checked(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    with SqliteStorage(path) as storage:
        assert storage.node_id is None
        storage.claim_node_id("alpha")
        assert storage.node_id == "alpha"
        storage.claim_node_id("alpha")  # the same id again is fine
        with pytest.raises(StorageError, match=r"'alpha'.*'beta'"):
            storage.claim_node_id("beta")
    with SqliteStorage(path) as storage:
        assert storage.node_id == "alpha"
    with pytest.raises(StorageError, match=r"a\.db.*'alpha'.*'beta'"):
        open_replica(path, config("beta"))
    with pytest.raises(StorageError, match="'alpha'"):
        SqliteStorage(path, node_id="gamma")
    with SqliteStorage(path) as storage, pytest.raises(StorageError, match="'alpha'"):
        storage.load_into(Replica(config("beta")))
    _, storage = open_replica(path, config("alpha"))  # the owner may open it
    storage.close()


def test_unsubscribed_topics_are_not_loaded_and_their_rows_are_kept(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    a.put("objects", "/o", {"v": 1}, 0)
    a.put("alerts", "/al", {"v": 1}, 0)
    a.put("alerts", "/al2", {"v": 1}, 0)
    persist(a, storage)
    storage.close()
    full = snapshot(a)

    narrow = config("a", topics=frozenset({"objects"}))
    a2, storage = open_replica(path, narrow)
    assert a2.topics == ["objects"]
    assert storage.skipped_topics == {"alerts"}
    a2.put("objects", "/o", {"v": 2}, 0)
    persist(a2, storage)
    storage.load_topic(a2, "alerts")  # a topic subscribed at run time, loaded on demand
    assert snapshot(a2)["alerts"] == full["alerts"]
    assert storage.skipped_topics == set()
    storage.close()
    assert record_count(path, "alerts") == 2

    a3, storage = open_replica(path, ReplicaConfig(node_id="a", subscribe_all=True))
    storage.close()
    assert a3.topics == ["alerts", "objects"]
    assert a3.get("objects", "/o").value == {"v": 2}
    assert snapshot(a3)["alerts"] == full["alerts"]


def test_fresh_store_for_a_skipped_topic_replaces_its_rows(tmp_path: Path) -> None:
    """A store the storage did not load (here: subscribed at run time) is saved whole, and
    the topic's counter row is never lowered."""
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    for i in range(3):
        a.put("alerts", f"/old/{i}", {"i": i}, 0)
    persist(a, storage)
    storage.close()
    a2, storage = open_replica(path, config("a", topics=frozenset({"objects"})))
    a2.subscribe("alerts")
    b = Replica(config("b"))
    a2.store("alerts").apply(b.put("alerts", "/from-b", {"v": 1}, 0))
    persist(a2, storage)
    storage.close()
    after = reopen(path, config("a"))["alerts"]
    fresh = snapshot(a2)["alerts"]
    assert after["records"] == fresh["records"]
    assert after["knowledge"] == fresh["knowledge"]
    assert after["counter"] == 3


def test_dropped_topic_rows_are_deleted_but_its_counter_is_kept(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    for i in range(5):
        a.put("alerts", f"/al/{i}", {"i": i}, 0)
    a.put("objects", "/o", {"v": 1}, 0)
    persist(a, storage)
    a.unsubscribe("alerts")
    persist(a, storage)
    storage.close()
    assert record_count(path, "alerts") == 0
    assert rows(path, "SELECT count(*) FROM knowledge WHERE topic = 'alerts'") == [(0,)]
    assert rows(path, "SELECT counter FROM counters WHERE topic = 'alerts'") == [(5,)]
    assert record_count(path, "objects") == 1

    a2, storage = open_replica(path, config("a"))
    with storage:
        assert a2.keys("alerts") == []
        assert a2.put("alerts", "/al/again", {"v": 1}, 0).dot == Dot("a", 6)  # never reused


def test_topic_dropped_and_resubscribed_between_saves_loses_its_old_rows(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    a.put("alerts", "/old", {"v": 1}, 0)
    persist(a, storage)
    a.unsubscribe("alerts")
    a.subscribe("alerts")  # take_changes will report neither the drop nor the clean new store
    assert persist(a, storage)
    storage.close()
    assert record_count(path, "alerts") == 0
    assert reopen(path, config("a"))["alerts"]["keys"] == []


# -- bad files ---------------------------------------------------------------------------


def test_wal_mode_and_one_process_per_file(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    with (
        SqliteStorage(path, node_id="a"),
        pytest.raises(StorageError, match="in use by another process"),
    ):
        SqliteStorage(path, timeout=0)
    assert rows(path, "PRAGMA journal_mode") == [("wal",)]
    with SqliteStorage(path, synchronous="NORMAL", exclusive=False) as storage:
        assert storage.node_id == "a"
    with pytest.raises(ValueError, match="synchronous"):
        SqliteStorage(path, synchronous="OFF")  # type: ignore[arg-type]


def test_garbage_file_is_a_storage_error(tmp_path: Path) -> None:
    path = tmp_path / "garbage.db"
    path.write_bytes(b"this is not a database, just some text\n" * 200)
    with pytest.raises(StorageError, match=r"garbage\.db is not a WMDS store"):
        open_replica(path, config("a"))
    assert path.read_bytes().startswith(b"this is not")  # left as it was


def test_foreign_sqlite_file_is_refused_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "other.db"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE songs (title TEXT)")
    conn.commit()
    conn.close()
    with pytest.raises(StorageError, match=r"other\.db is an SQLite database but not a WMDS"):
        SqliteStorage(path)
    assert rows(path, "PRAGMA journal_mode") == [("delete",)]


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    SqliteStorage(path, node_id="a").close()
    conn = sqlite3.connect(path)
    conn.execute("UPDATE meta SET value = ? WHERE name = 'schema'", (SCHEMA_VERSION + 1,))
    conn.commit()
    conn.close()
    newer = SCHEMA_VERSION + 1
    with pytest.raises(
        StorageError, match=rf"a\.db has schema version {newer}, written by a newer"
    ):
        SqliteStorage(path)


def test_a_store_of_schema_1_is_upgraded_and_keeps_its_records(tmp_path: Path) -> None:
    """Schema 1 had no signature column: opening adds it (NULL: unsigned records)."""
    path = tmp_path / "a.db"
    replica, storage = open_replica(path, config("a"))
    record = replica.put("objects", "/k", {"v": 1}, 0)
    persist(replica, storage)
    storage.close()
    conn = sqlite3.connect(path)
    conn.execute(
        "CREATE TABLE old AS SELECT topic, origin, counter, key, value, context FROM records"
    )
    conn.execute("DROP TABLE records")
    conn.execute("ALTER TABLE old RENAME TO records")
    conn.execute("UPDATE meta SET value = 1 WHERE name = 'schema'")
    conn.commit()
    conn.close()
    replica, storage = open_replica(path, config("a"))
    assert replica.get("objects", "/k").versions == (record,)  # type: ignore[union-attr]
    signed = replica.put("objects", "/s", {"v": 2}, 0)
    persist(replica, storage)
    storage.close()
    assert rows(path, "SELECT value FROM meta WHERE name = 'schema'") == [(SCHEMA_VERSION,)]
    assert rows(path, "SELECT count(*) FROM records WHERE signature IS NULL") == [(2,)]
    assert signed.signature is None


# The store as schema 2 made it (the DDL of that version, verbatim): a rowid records table,
# with its key and an index on (topic, key) beside it.
SCHEMA_2 = (
    "CREATE TABLE meta (name TEXT PRIMARY KEY, value NOT NULL)",
    "CREATE TABLE counters (topic TEXT PRIMARY KEY, counter INTEGER NOT NULL)",
    "CREATE TABLE records ("
    " topic TEXT NOT NULL, origin TEXT NOT NULL, counter INTEGER NOT NULL, key TEXT NOT NULL,"
    " value BLOB, context BLOB NOT NULL, signature BLOB, PRIMARY KEY (topic, origin, counter))",
    "CREATE INDEX records_by_key ON records (topic, key)",
    "CREATE TABLE knowledge ("
    " topic TEXT NOT NULL, origin TEXT NOT NULL, base INTEGER NOT NULL, exceptions BLOB,"
    " PRIMARY KEY (topic, origin))",
)
ALL_RECORDS = "SELECT * FROM records ORDER BY topic, origin, counter"


def schema_2_store(path: Path, many: int = 0) -> dict[str, dict[str, object]]:
    """Make at `path` a store of schema 2 holding puts, siblings, tombstones and `many` more
    records; return the snapshot of the replica that wrote it."""
    source = path.with_name("source.db")
    a, storage = open_replica(source, config("a"))
    b = Replica(config("b"))
    a.put("objects", "/o/1", {"name": "crate"}, 0)
    a.put("objects", "/o/2", {"bin": b"\x00\xff"}, 0)
    a.delete("objects", "/o/2", 0)
    a.store("objects").apply(b.put("objects", "/o/1", {"name": "box"}, 0))
    a.put("alerts", "/alert/1", {"text": "low battery"}, 0)
    a.put_many("poses", [(f"/robot/{i}", {"x": float(i)}) for i in range(many)], 0)
    persist(a, storage)
    storage.close()
    conn = sqlite3.connect(path)
    for statement in SCHEMA_2:
        conn.execute(statement)
    conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    conn.execute("ATTACH DATABASE ? AS source", (str(source),))
    for table in ("meta", "counters", "records", "knowledge"):
        conn.execute(f"INSERT INTO {table} SELECT * FROM source.{table}")
    conn.execute("UPDATE meta SET value = 2 WHERE name = 'schema'")
    conn.commit()
    conn.execute("DETACH DATABASE source")
    conn.close()
    source.unlink()
    return snapshot(a)


def layout(path: Path) -> tuple[int, bool, list[str]]:
    """The schema version of a closed store, whether its records table is WITHOUT ROWID, and
    the indexes of that table and tables other than the store's four."""
    (schema,) = rows(path, "SELECT value FROM meta WHERE name = 'schema'")[0]
    ((sql,),) = rows(path, "SELECT sql FROM sqlite_master WHERE name = 'records'")
    others = rows(
        path,
        "SELECT name FROM sqlite_master WHERE tbl_name = 'records' AND type = 'index'"
        " OR type = 'table' AND name NOT IN ('meta', 'counters', 'records', 'knowledge')",
    )
    return schema, sql.endswith("WITHOUT ROWID"), sorted(name for (name,) in others)


OLD_LAYOUT = (2, False, ["records_by_key", "sqlite_autoindex_records_1"])
NEW_LAYOUT = (SCHEMA_VERSION, True, [])


def test_a_store_of_schema_2_is_upgraded_once_and_keeps_every_record(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Opening a store of schema 2 rebuilds its records table WITHOUT ROWID (no index left),
    logging one line; the rows are the same, the replica loaded from it the same."""
    path = tmp_path / "a.db"
    before = schema_2_store(path)
    signature = bytes(range(64))
    conn = sqlite3.connect(path)
    conn.execute("UPDATE records SET signature = ? WHERE key = '/alert/1'", (signature,))
    conn.commit()
    conn.close()
    old_rows = rows(path, ALL_RECORDS)
    assert layout(path) == OLD_LAYOUT
    with caplog.at_level(logging.INFO, logger="wmds.storage"):
        after = reopen(path, config("a"))
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}: upgrading the store from schema 2 to {SCHEMA_VERSION} (once)"
    ]
    assert layout(path) == NEW_LAYOUT
    assert rows(path, ALL_RECORDS) == old_rows
    assert after["objects"] == before["objects"] and after["poses"] == before["poses"]
    (alert,) = after["alerts"]["records"]  # type: ignore[misc]
    assert alert.signature == signature
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="wmds.storage"):
        assert reopen(path, config("a")) == after  # once: nothing more to do, nothing said
    assert not caplog.records
    with SqliteStorage(path) as storage:
        storage.check()
        assert storage.topics() == ["alerts", "objects"]


MIGRATING = Path(__file__).with_name("migrating_opener.py")


@pytest.mark.parametrize("stop", ["CREATE", "INSERT", "DROP", "ALTER", "UPDATE", "begin"])
def test_a_kill_during_the_upgrade_leaves_the_old_store_or_the_new(
    tmp_path: Path, stop: str
) -> None:
    """SIGKILL the opener of a schema-2 store inside each statement of its upgrade (blocked
    there), or at a random moment after the upgrade began: the file is then the old store
    or the new one, never a mix, with every record; the next opening upgrades it."""
    path = tmp_path / "a.db"
    before = schema_2_store(path, many=3000)
    old_rows = rows(path, ALL_RECORDS)
    delay = random.Random(stop).uniform(0.0, 0.03) if stop == "begin" else 0.0
    lines = run_and_kill([str(MIGRATING), str(path), stop], 1, delay)
    if stop != "begin":
        assert lines == [f"in {stop}\n"]  # killed inside the statement, before the commit
        assert layout(path) == OLD_LAYOUT
    assert layout(path) in (OLD_LAYOUT, NEW_LAYOUT)
    assert rows(path, ALL_RECORDS) == old_rows
    assert reopen(path, config("a")) == before
    assert layout(path) == NEW_LAYOUT
    assert rows(path, ALL_RECORDS) == old_rows


def test_a_batch_saved_at_once_is_the_file_of_the_same_writes_saved_one_by_one(
    tmp_path: Path,
) -> None:
    """The same writes (puts, overwrites, deletes, received records) saved in one save or
    one save each leave the same rows; the batch is one transaction."""
    b = Replica(config("b"))
    received = [b.put("objects", f"/b/{i}", {"i": i}, 0) for i in range(5)]

    def write(replica: Replica, save: Any) -> None:
        for i in range(40):
            replica.put("objects", f"/o/{i % 25}", {"i": i, "b": bytes([i])}, 0)
            save()
        replica.put_many("poses", [(f"/p/{i}", {"x": i}) for i in range(30)], 0)
        save()
        for i in range(0, 25, 3):
            replica.delete("objects", f"/o/{i}", 0)
            save()
        for record in received:
            replica.store("objects").apply(record)
            save()

    one, storage_one = open_replica(tmp_path / "one.db", config("a"))
    with storage_one:
        write(one, lambda: persist(one, storage_one))
    batch, storage_batch = open_replica(tmp_path / "batch.db", config("a"))
    statements: list[str] = []
    with storage_batch:
        write(batch, lambda: None)
        storage_batch._conn.set_trace_callback(statements.append)  # type: ignore[union-attr]
        persist(batch, storage_batch)
        storage_batch._conn.set_trace_callback(None)  # type: ignore[union-attr]
    assert statements.count("BEGIN IMMEDIATE") == 1 and statements[-1] == "COMMIT"
    for query in (
        ALL_RECORDS,
        "SELECT * FROM counters ORDER BY topic",
        "SELECT * FROM knowledge ORDER BY topic, origin",
    ):
        assert rows(tmp_path / "one.db", query) == rows(tmp_path / "batch.db", query), query
    assert record_count(tmp_path / "batch.db", "poses") == 30
    assert reopen(tmp_path / "one.db", config("a")) == reopen(tmp_path / "batch.db", config("a"))


def test_corrupt_pages_are_a_storage_error(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    for i in range(300):
        a.put("objects", f"/o/{i}", {"text": "x" * 200, "i": i}, 0)
    persist(a, storage)
    storage.close()
    page_size = rows(path, "PRAGMA page_size")[0][0]
    data = bytearray(path.read_bytes())
    for page in range(1, len(data) // page_size):  # every b-tree page header but the first
        data[page * page_size : page * page_size + 12] = b"\xee" * 12
    path.write_bytes(bytes(data))
    with pytest.raises(StorageError, match=r"a\.db"):
        _, storage = open_replica(path, config("a"))
        with storage:
            storage.check()


def test_corrupt_row_is_a_storage_error(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    a.put("objects", "/o", {"v": 1}, 0)
    persist(a, storage)
    storage.close()
    conn = sqlite3.connect(path)
    conn.execute("UPDATE records SET value = x'c1'")
    conn.commit()
    conn.close()
    with pytest.raises(
        StorageError, match=r"a\.db is corrupt: record row \('a', 1\) of topic 'objects'"
    ):
        open_replica(path, config("a"))


def test_inconsistent_counter_is_lifted_on_load(tmp_path: Path) -> None:
    """Even a file whose counter row fell behind its records cannot make us reuse a counter."""
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    for i in range(4):
        a.put("objects", f"/o/{i}", {"i": i}, 0)
    persist(a, storage)
    storage.close()
    conn = sqlite3.connect(path)
    conn.execute("UPDATE counters SET counter = 1")
    conn.execute("DELETE FROM knowledge")
    conn.commit()
    conn.close()
    a2, storage = open_replica(path, config("a"))
    with storage:
        assert a2.store("objects").counter == 4
        assert Dot("a", 4) in a2.store("objects").knowledge
        assert a2.put("objects", "/o/new", {}, 0).dot == Dot("a", 5)


def test_stores_of_another_node_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    b = Replica(config("b"))
    b.put("objects", "/x", {"v": 1}, 0)
    with SqliteStorage(path, node_id="a") as storage:
        with pytest.raises(StorageError, match=r"'a', not 'b'"):
            persist(b, storage)
        assert not storage.has_pending  # refused, not kept for later
    with SqliteStorage(tmp_path / "new.db") as storage:
        b.put("objects", "/y", {"v": 1}, 0)
        persist(b, storage)  # an unclaimed file is claimed by the first node saving to it
        assert storage.node_id == "b"


def test_closed_storage_refuses_use(tmp_path: Path) -> None:
    storage = SqliteStorage(tmp_path / "a.db")
    storage.close()
    storage.close()  # twice is fine
    with pytest.raises(StorageError, match="closed"):
        storage.topics()


# -- crash test --------------------------------------------------------------------------

WRITER = Path(__file__).with_name("crash_writer.py")
WRITER_NODE = "crash-writer"
WRITER_TOPIC = "burst"


def _run_and_kill(
    path: Path, run: int, kill_after: int, delay: float, synchronous: str
) -> list[tuple[Dot, int]]:
    """Start the writer, read `kill_after` lines, wait `delay` s and SIGKILL it (mid-burst);
    return every (dot, i) it printed."""
    lines = run_and_kill([str(WRITER), str(path), str(run), synchronous], kill_after, delay)
    printed = []
    for line in lines:
        if line.endswith("\n"):  # a line cut by the kill names nothing
            origin, counter, i = line.split()
            printed.append((Dot(origin, int(counter)), int(i)))
    return printed


def test_counter_is_never_reused_after_sigkill(tmp_path: Path) -> None:
    """Kill a writer mid-burst three times; after each, reopen and check nothing is lost.

    The kill lands anywhere: between writes, inside a transaction, during the commit's fsync.
    A SIGKILL leaves the OS page cache intact, so ``synchronous=NORMAL`` must survive it as
    well as ``FULL`` (which only adds safety against power loss); both are run.
    """
    path = tmp_path / "crash.db"
    cfg = ReplicaConfig(node_id=WRITER_NODE, topics=frozenset({WRITER_TOPIC}))
    rng = random.Random(7)
    everything: dict[Dot, tuple[int, int]] = {}  # dot -> (run, i) of every printed write
    for run, (kill_after, synchronous) in enumerate(
        ((200, "FULL"), (333, "NORMAL"), (257, "NORMAL"))
    ):
        delay = rng.uniform(0, 0.006)
        printed = _run_and_kill(path, run, kill_after + rng.randrange(20), delay, synchronous)
        dots = [dot for dot, _ in printed]
        # one origin a run: the previous run closed cleanly (the check below), so it goes on
        assert {dot.node for dot in dots} == {origin_of(WRITER_NODE, run)}
        assert [dot.counter for dot in dots] == sorted({dot.counter for dot in dots})
        assert not everything.keys() & set(dots)  # no dot of an earlier run was reused
        everything.update((dot, (run, i)) for dot, i in printed)

        replica, storage = open_replica(path, cfg)  # after a kill: a new origin
        with storage:
            storage.check()
            assert replica.origin == origin_of(WRITER_NODE, run + 1)
            store = replica.store(WRITER_TOPIC)
            for dot, (r, i) in everything.items():
                assert dot in store.knowledge
                record = store.record(dot)
                assert record is not None, dot
                assert record.key == f"/crash/{r}/{i}"
                assert record.value == {"run": r, "i": i, "b": b"\x00\xff"}
            nxt = replica.put(WRITER_TOPIC, f"/check/{run}", {"run": run}, 0)
            assert nxt.dot.node == replica.origin and nxt.dot not in everything
            persist(replica, storage)


def test_each_opening_is_a_new_incarnation_so_message_ids_never_repeat(tmp_path) -> None:
    from wmds.core.codec import decode
    from wmds.core.messages import Fragment, Request

    path = tmp_path / "node.db"
    fragment_ids: set[int] = set()
    request_ids: set[int] = set()
    for run in range(3):
        replica, storage = open_replica(path, ReplicaConfig(node_id="n1", topics=frozenset({"t"})))
        with storage:
            assert replica.config.incarnation == run
            replica.handle_timer(0.0)
            replica.put("t", f"/big/{run}", {"b": bytes(5000)}, 0.0)  # fragmented when sent
            replica._schedule_request("t", "peer", ("peer", 1), 0.0)
            replica.handle_timer(1.0)
            sent = [decode(d, 65507) for d, _ in replica.datagrams_to_send(1.0)]
            fragments = {m.msg_id for m in sent if isinstance(m, Fragment)}
            requests = {m.req_id for m in sent if isinstance(m, Request)}
            assert fragments and requests
            assert not fragments & fragment_ids and not requests & request_ids
            fragment_ids |= fragments
            request_ids |= requests


def test_a_skipped_topic_keeps_its_counter_floor(tmp_path) -> None:
    path = tmp_path / "node.db"
    both = ReplicaConfig(node_id="n1", topics=frozenset({"a", "b"}))
    replica, storage = open_replica(path, both)
    with storage:
        for i in range(5):
            replica.put("b", f"/k/{i}", {"i": i}, 0.0)
        persist(replica, storage)
    only_a = ReplicaConfig(node_id="n1", topics=frozenset({"a"}))
    replica, storage = open_replica(path, only_a)
    with storage:
        assert storage.skipped_topics == {"b"}
        replica.subscribe("b")  # a fresh store, but it must not start at counter 1 again
        assert replica.put("b", "/new", {}, 0.0).dot.counter == 6


# -- unclean stops: a new origin ----------------------------------------------------------


def crash(storage: SqliteStorage) -> None:
    """Drop the file as a killed process would: no last save, no end of the run."""
    conn = storage._conn
    assert conn is not None
    storage._conn = None
    conn.close()


def value_at(replica: Replica, key: str) -> object:
    entry = replica.get("objects", key)
    return None if entry is None else entry.value


def test_a_clean_close_keeps_the_origin_an_unclean_stop_starts_a_new_one(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    assert a.origin == "a"
    a.put("objects", "/o", {"v": 1}, 0)
    persist(a, storage)
    storage.close()
    a, storage = open_replica(path, config("a"))
    assert a.origin == "a"  # closed cleanly: the same origin goes on
    assert a.put("objects", "/o", {"v": 2}, 0).dot == Dot("a", 2)
    persist(a, storage)
    crash(storage)

    a, storage = open_replica(path, config("a"))
    assert a.origin == "a.1" == origin_of("a", 1)
    assert a.store("objects").counter == 0  # the new origin starts from 1
    assert a.get("objects", "/o").winner.dot == Dot("a", 2)  # type: ignore[union-attr]
    record = a.put("objects", "/o", {"v": 3}, 0)
    assert record.dot == Dot("a.1", 1) and record.context.get("a") == 2
    persist(a, storage)
    crash(storage)
    a, storage = open_replica(path, config("a"))
    with storage:
        assert a.origin == "a.2"
        assert a.get("objects", "/o").winner.dot == Dot("a.1", 1)  # type: ignore[union-attr]
    assert open_replica(path, config("a"))[0].origin == "a.2"


def test_a_write_sent_but_not_saved_before_a_crash_comes_back_and_is_never_shadowed(
    tmp_path: Path,
) -> None:
    """The live node multicasts a write before its commit. A crash in between leaves a dot
    that the peer holds and the file lacks: the restarted node must not write another record
    under that dot (the peer would ignore it), and gets the lost write back from the peer."""
    from wmds.testing import LinkProfile, SimNetwork

    path = tmp_path / "a.db"
    net = SimNetwork(seed=3, link=LinkProfile(delay=0.002))
    a, storage = open_replica(path, config("a", address=("addr-a", 1)))
    b = Replica(config("b", address=("addr-b", 1)))
    net.add(a)
    net.add(b)
    assert net.run_until_true(lambda: bool(a.peers() and b.peers()), 10.0)
    a.put("objects", "/k", {"v": 1}, net.now)
    persist(a, storage)
    a.put("objects", "/k", {"v": 2}, net.now)  # multicast below, then the process dies
    net.kick("a")
    assert net.run_until_true(lambda: value_at(b, "/k") == {"v": 2}, 5.0)
    crash(storage)
    net.remove("a")

    a, storage = open_replica(path, config("a", address=("addr-a", 1)))
    with storage:
        assert a.get("objects", "/k").value == {"v": 1}  # type: ignore[union-attr]
        fresh = a.put("objects", "/other", {"v": 0}, 0)
        assert fresh.dot == Dot("a.1", 1)  # not ("a", 2): that dot is b's record
        net.add(a)
        assert net.run_until_true(lambda: value_at(a, "/k") == {"v": 2}, 10.0)
        a.put("objects", "/k", {"v": 3}, net.now)
        net.kick("a")
        for replica in (a, b):
            assert net.run_until_true(
                lambda r=replica: (
                    [v.value for v in r.get("objects", "/k").versions]  # type: ignore[union-attr]
                    == [{"v": 3}]
                ),
                5.0,
            ), replica.node_id
        assert a.store("objects").knowledge == b.store("objects").knowledge


def test_the_write_ahead_log_is_reserved_once_so_commits_overwrite_it(tmp_path: Path) -> None:
    from wmds.storage.sqlite import WAL_RESERVE

    path = tmp_path / "a.db"
    wal = Path(f"{path}-wal")
    a, storage = open_replica(path, config("a"))
    assert wal.stat().st_size >= WAL_RESERVE
    for i in range(200):
        a.put("objects", f"/o/{i % 20}", {"i": i, "pad": "x" * 200}, 0)
        persist(a, storage)
    assert wal.stat().st_size < WAL_RESERVE * 1.25  # checkpoints rewind it: it barely grows
    storage.close()
    assert rows(path, "SELECT count(*) FROM meta WHERE name = 'wal-reserve'") == [(0,)]
    assert reopen(path, config("a"))["objects"]["keys"] == [
        f"/o/{i}" for i in sorted(range(20), key=str)
    ]
    with SqliteStorage(tmp_path / "b.db", synchronous="NORMAL"):
        assert Path(f"{tmp_path / 'b.db'}-wal").stat().st_size < WAL_RESERVE  # no fsync to spare


# -- private files, the nonce mark, a new node id --------------------------------------------


def test_a_new_store_is_private_whatever_the_umask(tmp_path: Path) -> None:
    import os
    import stat

    old = os.umask(0o022)
    try:
        a, storage = open_replica(tmp_path / "a.db", config("a"))
        a.put("objects", "/o", {"v": 1}, 0)
        persist(a, storage)
        files = sorted(tmp_path.iterdir())
        assert [p.name for p in files] == ["a.db", "a.db-wal"]
        assert {stat.S_IMODE(p.stat().st_mode) for p in files} == {0o600}
        storage.close()
    finally:
        os.umask(old)


def test_the_nonce_mark_is_born_with_the_node_id_and_only_rises(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    with SqliteStorage(path) as storage:
        assert storage.seal_mark() is None  # no node id, no mark
        with pytest.raises(StorageError, match="no node id"):
            storage.reserve_seal_mark(5)
        storage.claim_node_id("a")
        assert storage.seal_mark() == 1
        storage.reserve_seal_mark(65537)
        storage.reserve_seal_mark(10)  # never lowered
        assert storage.seal_mark() == 65537
        for bad in (0, 2**64 + 1, "7"):
            with pytest.raises(ValueError, match="nonce mark"):
                storage.reserve_seal_mark(bad)  # type: ignore[arg-type]
    with SqliteStorage(path) as storage:
        assert storage.seal_mark() == 65537
        storage.reserve_seal_mark(2**64)  # every counter used: beyond SQLite's integers
        assert storage.seal_mark() == 2**64
    assert rows(path, "SELECT value FROM meta WHERE name = 'seal_mark'") == [(str(2**64),)]
    conn = sqlite3.connect(path)
    with conn:
        conn.execute("DELETE FROM meta WHERE name = 'node_id'")  # by hand
    conn.close()
    with SqliteStorage(path, node_id="a") as storage:
        assert storage.seal_mark() == 2**64  # claimed again: the mark left is kept


def test_a_reservation_is_synced_in_normal_mode_too(tmp_path: Path) -> None:
    """With --sync normal a commit may be lost on power loss; a lost reservation would let
    the next run reuse the counters of its block, so the reservation's commit is synced."""
    with SqliteStorage(tmp_path / "a.db", node_id="a", synchronous="NORMAL") as storage:
        statements: list[str] = []
        conn = storage._open_conn()
        conn.set_trace_callback(statements.append)
        storage.reserve_seal_mark(100)
        conn.set_trace_callback(None)
        full = statements.index("PRAGMA synchronous = FULL")
        commit = statements.index("COMMIT")
        assert full < commit < statements.index("PRAGMA synchronous = NORMAL")
        assert conn.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL again


def test_a_store_given_a_new_node_id_keeps_its_data_and_starts_the_id_afresh(
    tmp_path: Path,
) -> None:
    from wmds.storage import start_replica

    path = tmp_path / "a.db"
    a, storage = open_replica(path, config("a"))
    for i in range(3):
        a.put("objects", f"/o{i}", {"i": i}, 0)
    persist(a, storage)
    crash(storage)  # an unclean stop too: the new id still starts in epoch 0
    with SqliteStorage(path) as storage:
        storage.reserve_seal_mark(999)
        with pytest.raises(StorageError, match="already belongs"):
            storage.take_new_node_id("a")
        storage.take_new_node_id("b")
        assert storage.node_id == "b" and storage.seal_mark() == 1
        b = start_replica(storage, config("b"))
        assert b.origin == "b"
        assert {r.dot for r in b.store("objects").records()} == {Dot("a", n) for n in (1, 2, 3)}
        assert b.put("objects", "/o0", {"i": 9}, 0).dot == Dot("b", 1)
        with pytest.raises(StorageError, match="during a run"):
            storage.take_new_node_id("c")
        persist(b, storage)
    with pytest.raises(StorageError, match="holds the data of node 'b'"):
        SqliteStorage(path, node_id="a")
