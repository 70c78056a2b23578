"""`SqliteStorage`: one node's replicated state in one SQLite file (WAL), and the glue to use it.

The file holds the node id, and per topic the records held (every version: siblings and
tombstones), the knowledge and the last counter this node used. `save(changes)` writes what
`Replica.take_changes()` reports in one transaction; `load_into(replica)` restores it, so a
replica reopened from its file has exactly the state it had when its last save returned.

Rules this module keeps:

- **A dot is never reused.** A dot is (origin, counter); the node writes as origin
  `Replica.origin`. Within a run, the counter row is written in the same transaction as the
  records that use it; counter rows are never lowered (an upsert keeps the maximum) and are
  kept when a topic is dropped, so re-subscribing later cannot restart at 1. On load the
  counter is the maximum of the stored counter, the highest counter of the origin in the
  records and in the knowledge, so even an inconsistent file cannot make the node reuse one.
- **A run that did not end cleanly ends its origin.** The live node multicasts a local write
  before its commit returns (the fsync is then off the path to the team), so a crash, a kill
  or a power loss between the two can leave a dot that peers hold and this file does not.
  `begin_run` marks the file as in use and `close` unmarks it after its last save; a file
  found still marked was left uncleanly, so its next run gets a new epoch: the origin becomes
  ``<node id>.<epoch>`` (`wmds.core.ids.origin_of`) with counters from 1, and the old origin
  is never written again (its records, a lost one included, come back from peers as anyone
  else's).
- **A save that returned is on disk** with the default ``synchronous="FULL"`` (the WAL is
  fsynced at every commit); ``"NORMAL"`` survives process crashes but may lose the last
  commits on power loss. A save that failed raises `StorageError` and keeps its changes: the
  next `save` (or `close`) writes them too, so nothing reported by `take_changes` is lost.
- **One node per file.** The node id is claimed on first use; opening the file for another
  node id raises. By default the file is locked for as long as it is open
  (``locking_mode=EXCLUSIVE``), so a second process cannot write the same node's counters.
- **The nonce mark lives with the node id.** ``meta.seal_mark`` is the first sealing counter
  (`wmds.security.nonces`) the node may still use, written with the node id when it is
  claimed and raised by `reserve_seal_mark` in a commit synced in any mode and copied into
  the database file at once (a checkpoint, as for `begin_run`'s mark: deleting ``-wal`` after
  a crash never takes them back). It cannot be lost apart from the node id: a store whose
  mark is missing (from before it was kept here) has its node id replaced by
  `take_new_node_id` before its node seals again.
- **Private.** A new file is created with mode 0600 (its WAL inherits the mode), whatever the
  umask.
- **Topics the replica does not subscribe to are not loaded, and their rows are left alone**
  (see `skipped_topics`, and `load_topic` to load one later). If the replica then creates a
  fresh store for such a topic (e.g. `Replica.subscribe`), the first save of that store
  replaces the topic's rows with the store's state: the file never mixes two stores of a topic.
  The same holds for any store `save` has not loaded or saved before.

Schema (version 3): ``meta(name, value)`` holds ``format='wmds'``, ``schema``, ``node_id``,
``seal_mark`` (decimal text: it may reach 2**64), ``seal_sender`` (a member's, see
`claim_node_id`), ``epoch``, ``running`` and ``incarnation``;
``counters(topic, counter)``; ``records(topic, origin, counter, key, value, context,
signature)``, a ``WITHOUT ROWID`` table clustered on its key ``(topic, origin, counter)`` (the
topic and the dot), with no other index; ``knowledge(topic, origin, base, exceptions)``. A store
of an older schema is upgraded when it is opened, in one transaction (a crash in the middle
leaves it as it was), logging one line: schema 1 had no ``signature``, schema 2 a rowid
``records`` table with an index on ``(topic, key)``.
"""

from __future__ import annotations

import logging
import os
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import Literal

from wmds.core.config import ReplicaConfig
from wmds.core.errors import ValidationError
from wmds.core.ids import check_node_id, origin_of
from wmds.core.knowledge import Knowledge
from wmds.core.record import Record
from wmds.core.replica import Changes, Replica
from wmds.core.store import Dirty, TopicStore
from wmds.storage.errors import StorageError
from wmds.storage.rows import (
    KnowledgeRow,
    RowError,
    knowledge_from_rows,
    knowledge_rows,
    new_packer,
    record_from_row,
    record_rows,
)

# 2: records carry their writer's signature (NULL for unsigned ones); 3: the records table is
# clustered on its primary key (WITHOUT ROWID), with no other index.
SCHEMA_VERSION = 3
FORMAT = "wmds"
APPLICATION_ID = 0x574D4453  # "WMDS", in the SQLite header: `file` and tools can tell it is ours

Synchronous = Literal["FULL", "NORMAL"]

# With synchronous=FULL every commit fsyncs the write-ahead log. An fsync that grows the file
# also commits the file system's metadata journal, so a fresh (growing) log is measured here
# at 300-400 us a commit and one that is overwritten at about 200 us, with less variance. The
# log is grown to WAL_RESERVE once at opening, then rewound; checkpoints every
# WAL_CHECKPOINT_PAGES keep it from growing again (each costs one fsync of the database).
WAL_RESERVE = 2 << 20  # bytes
SEAL_MARK_MAX = 2**64  # a mark is the next counter to use: 2**64 when all are used
WAL_CHECKPOINT_PAGES = 400  # of the 4 KiB pages: 1.6 MiB, under WAL_RESERVE

_TABLES = ("meta", "counters", "records", "knowledge")


def _records_table(name: str) -> str:
    # Rows are found by their dot or their topic only: the primary key is the table (one
    # b-tree to write per row, not a rowid table plus the key's index).
    return (
        f"CREATE TABLE {name} ("
        " topic TEXT NOT NULL, origin TEXT NOT NULL, counter INTEGER NOT NULL, key TEXT NOT NULL,"
        " value BLOB, context BLOB NOT NULL, signature BLOB, PRIMARY KEY (topic, origin, counter))"
        " WITHOUT ROWID"
    )


_SCHEMA = (
    "CREATE TABLE meta (name TEXT PRIMARY KEY, value NOT NULL)",
    "CREATE TABLE counters (topic TEXT PRIMARY KEY, counter INTEGER NOT NULL)",
    _records_table("records"),
    "CREATE TABLE knowledge ("
    " topic TEXT NOT NULL, origin TEXT NOT NULL, base INTEGER NOT NULL, exceptions BLOB,"
    " PRIMARY KEY (topic, origin))",
)

_INSERT_RECORD = "INSERT OR REPLACE INTO records VALUES (?, ?, ?, ?, ?, ?, ?)"
# Schema upgrades, applied in order to a store of an older schema, all in the one transaction
# that also sets the new version: a crash leaves the old store or the new one, never neither.
_MIGRATIONS = {
    1: ("ALTER TABLE records ADD COLUMN signature BLOB",),
    2: (  # a table cannot change its storage in place: copied (the index goes with the old)
        _records_table("records_v3"),
        "INSERT INTO records_v3 SELECT topic, origin, counter, key, value, context, signature"
        " FROM records",
        "DROP TABLE records",
        "ALTER TABLE records_v3 RENAME TO records",
    ),
}
# The topics of the records by a seek per topic (not a scan of every row), then those of the
# other tables.
_TOPICS = (
    "WITH RECURSIVE record_topics(topic) AS ("
    " SELECT min(topic) FROM records UNION ALL"
    " SELECT (SELECT min(topic) FROM records WHERE topic > record_topics.topic)"
    " FROM record_topics WHERE topic IS NOT NULL)"
    " SELECT topic FROM record_topics WHERE topic IS NOT NULL"
    " UNION SELECT topic FROM counters UNION SELECT topic FROM knowledge ORDER BY 1"
)
_DELETE_RECORD = "DELETE FROM records WHERE topic = ? AND origin = ? AND counter = ?"
_UPSERT_KNOWLEDGE = "INSERT OR REPLACE INTO knowledge VALUES (?, ?, ?, ?)"
_DELETE_KNOWLEDGE = "DELETE FROM knowledge WHERE topic = ? AND origin = ?"
_UPSERT_COUNTER = (
    "INSERT INTO counters VALUES (?, ?)"
    " ON CONFLICT (topic) DO UPDATE SET counter = max(counter, excluded.counter)"
)


log = logging.getLogger("wmds.storage")


class SqliteStorage:
    """The SQLite file of one node. Use as a context manager, or call `close()`."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        node_id: str | None = None,
        synchronous: Synchronous = "FULL",
        exclusive: bool = True,
        timeout: float = 1.0,
    ) -> None:
        """Open (creating if needed) the store at `path`.

        `node_id`, when given, is claimed as by `claim_node_id`. `exclusive` keeps the file
        locked while open; `timeout` is how long to wait for a lock held elsewhere.
        """
        if synchronous not in ("FULL", "NORMAL"):
            raise ValueError(f"synchronous must be 'FULL' or 'NORMAL', not {synchronous!r}")
        self.path = Path(path)
        self.synchronous: Synchronous = synchronous
        self.skipped_topics: set[str] = set()
        """Stored topics `load_into` left alone because the replica does not subscribe them."""
        self._node_id: str | None = None
        self._stores: dict[str, TopicStore] = {}  # the store object whose state each topic holds
        self._knowledge: dict[str, dict[str, KnowledgeRow]] = {}  # knowledge rows as on disk
        self._pending: Changes | None = None  # changes of a failed save, written by the next one
        self._run_begun = False  # `begin_run` marked the file in use: `close` unmarks it
        self._pack = new_packer()
        self._conn: sqlite3.Connection | None = None
        self._schema = SCHEMA_VERSION  # of the file, once `_check_format` has read it
        _create_private(self.path)
        with self._errors("opening"):
            conn = sqlite3.connect(self.path, timeout=timeout, isolation_level=None)
        self._conn = conn
        try:
            with self._errors("opening"):
                if exclusive:
                    conn.execute("PRAGMA locking_mode = EXCLUSIVE")
                self._check_format()
                mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                if str(mode).lower() != "wal":
                    raise StorageError(f"{self.path}: cannot use write-ahead logging (got {mode})")
                conn.execute(f"PRAGMA synchronous = {synchronous}")
                self._init_schema()
                if synchronous == "FULL":
                    self._reserve_wal(conn)
            if node_id is not None:
                self.claim_node_id(node_id)
        except BaseException:
            self._conn = None
            conn.close()
            raise

    # -- identity ------------------------------------------------------------------------

    @property
    def node_id(self) -> str | None:
        """The node this file belongs to; None for a file no node has claimed yet."""
        return self._node_id

    def claim_node_id(
        self, node_id: str, *, epoch: int = 0, seal_sender: str | None = None
    ) -> None:
        """Record `node_id` as this file's owner; raise if another node owns it.

        A new owner starts in `epoch` (its origin ``<node id>.<epoch>``, or the node id for
        0) and seals as `seal_sender` (default: the node id). A node id that is not new to
        the team, such as a member's on a new data directory, must neither write the dots
        nor seal with the nonces it used from another file: it gives an `epoch` and a
        `seal_sender` no file of that id has used (both ignored when the file has an owner
        already)."""
        check_node_id(node_id)
        if not 0 <= epoch < 2**30:
            raise ValueError(f"epoch must be in 0..2**30, got {epoch!r}")
        if seal_sender is not None:
            check_node_id(seal_sender)
        if self._node_id == node_id:
            return
        if self._node_id is not None:
            raise StorageError(
                f"{self.path} holds the data of node {self._node_id!r}, not {node_id!r}:"
                f" a data directory belongs to one node; give {node_id!r} its own"
            )
        conn = self._open_conn()
        with self._errors("claiming the node id"), self._transaction(conn):
            conn.execute("INSERT INTO meta VALUES ('node_id', ?)", (node_id,))
            # A new node id has used no counter: its mark is born with it (a mark left in a
            # file whose node id was removed by hand is kept: higher is always safe).
            conn.execute("INSERT OR IGNORE INTO meta VALUES ('seal_mark', '1')")
            if epoch:
                conn.execute("INSERT OR REPLACE INTO meta VALUES ('epoch', ?)", (epoch,))
            conn.execute("DELETE FROM meta WHERE name = 'seal_sender'")
            if seal_sender is not None:
                conn.execute("INSERT INTO meta VALUES ('seal_sender', ?)", (seal_sender,))
        self._node_id = node_id

    @property
    def seal_sender(self) -> str | None:
        """The sender id this file's node seals datagrams as (`claim_node_id`): its node
        id unless the claim gave another; None for a file no node has claimed yet."""
        if self._node_id is None:
            return None
        conn = self._open_conn()
        with self._errors("reading the seal sender"):
            row = conn.execute("SELECT value FROM meta WHERE name = 'seal_sender'").fetchone()
        if row is None:
            return self._node_id
        try:
            return check_node_id(row[0])
        except ValidationError as exc:
            raise self._corrupt("seal_sender", exc) from None

    def take_new_node_id(self, node_id: str) -> None:
        """Give the file to a new node id, keeping every record and all knowledge.

        For a store whose nonce mark is lost: its node id must not seal again, so the node
        continues as `node_id`. The old id's records stay as any other node's; the new id
        starts with no counters (from 1, in epoch 0) and a fresh nonce mark. Call before
        `begin_run`.
        """
        check_node_id(node_id)
        if self._run_begun:
            raise StorageError(f"{self.path}: the node id cannot change during a run")
        if node_id == self._node_id:
            raise StorageError(f"{self.path} already belongs to {node_id!r}")
        conn = self._open_conn()
        with self._errors("changing the node id"), self._transaction(conn):
            conn.execute("DELETE FROM counters")
            conn.executemany(
                "INSERT OR REPLACE INTO meta VALUES (?, ?)",
                [("node_id", node_id), ("seal_mark", "1"), ("epoch", 0), ("running", 0)],
            )
            conn.execute("DELETE FROM meta WHERE name = 'seal_sender'")
        self._node_id = node_id

    # -- the nonce mark ------------------------------------------------------------------

    def seal_mark(self) -> int | None:
        """The first sealing counter the node may still use; None when the file holds none
        (or an unreadable one) for its node id: which counters that id used is unknown."""
        conn = self._open_conn()
        with self._errors("reading the nonce mark"):
            row = conn.execute("SELECT value FROM meta WHERE name = 'seal_mark'").fetchone()
        if row is None or self._node_id is None:
            return None
        text = row[0]
        if type(text) is not str or not (text.isascii() and text.isdigit()):
            return None
        mark = int(text)
        return mark if 1 <= mark <= SEAL_MARK_MAX else None

    def reserve_seal_mark(self, mark: int) -> None:
        """Raise the nonce mark to `mark` (never lowering it), on disk when this returns:
        the commit is synced whatever `synchronous` says (one fsync per reserved block)."""
        if type(mark) is not int or not 1 <= mark <= SEAL_MARK_MAX:
            raise ValueError(f"a nonce mark is in 1..2**64, not {mark!r}")
        conn = self._open_conn()
        if self._node_id is None:
            raise StorageError(f"{self.path}: no node id claimed, so no nonce mark to raise")
        with self._errors("reserving nonce counters"):
            conn.execute("PRAGMA synchronous = FULL")
        try:
            with self._errors("reserving nonce counters"), self._transaction(conn):
                current = self.seal_mark() or 0
                if mark > current:
                    conn.execute(
                        "INSERT OR REPLACE INTO meta VALUES ('seal_mark', ?)", (str(mark),)
                    )
            with self._errors("reserving nonce counters"):
                self._checkpoint(conn)
        finally:
            with self._errors("reserving nonce counters"):
                conn.execute(f"PRAGMA synchronous = {self.synchronous}")

    # -- loading -------------------------------------------------------------------------

    def topics(self) -> list[str]:
        """Every topic the file holds rows of (records, knowledge or a counter)."""
        conn = self._open_conn()
        with self._errors("reading"):
            rows = conn.execute(_TOPICS).fetchall()
        return [topic for (topic,) in rows]

    def load_into(self, replica: Replica) -> list[str]:
        """Restore every stored topic `replica.config` subscribes to; return those topics.

        The replica must be fresh (nothing held in the topics loaded). Stored topics it does
        not subscribe to are not loaded and their rows are kept (see `skipped_topics`). The
        file is claimed for the replica's node id if no node owns it yet.
        """
        self.claim_node_id(replica.node_id)
        loaded = []
        self.skipped_topics = set()
        for topic in self.topics():
            if replica.config.subscribes(topic):
                self.load_topic(replica, topic)
                loaded.append(topic)
            else:
                self.skipped_topics.add(topic)
                replica.set_counter_floor(topic, self._stored_counter(topic))
        return loaded

    def _stored_counter(self, topic: str) -> int:
        conn = self._open_conn()
        with self._errors(f"reading the counter of topic {topic!r}"):
            row = conn.execute("SELECT counter FROM counters WHERE topic = ?", (topic,)).fetchone()
        return row[0] if row is not None and type(row[0]) is int else 0

    def next_incarnation(self) -> int:
        """How many times the file was opened for a replica before; counts this opening.

        A replica started with it as `ReplicaConfig.incarnation` never repeats the message
        and request ids of its earlier runs.
        """
        conn = self._open_conn()
        with self._errors("counting the opening"), self._transaction(conn):
            row = conn.execute("SELECT value FROM meta WHERE name = 'incarnation'").fetchone()
            incarnation = row[0] if row is not None and type(row[0]) is int else 0
            conn.execute(
                "INSERT OR REPLACE INTO meta VALUES ('incarnation', ?)", (incarnation + 1,)
            )
        return incarnation

    def begin_run(self) -> int:
        """Mark the file as used by a running node and return the node's epoch (see the
        module docstring): the stored one, or one more when the last run did not end with
        `close` (its counter rows are then deleted: the new origin starts from 1)."""
        conn = self._open_conn()
        # Synced in any mode: with synchronous=NORMAL a power loss may take the last commits,
        # never this one, so a run whose writes could be lost is always known as unclean.
        with self._errors("starting a run"):
            conn.execute("PRAGMA synchronous = FULL")
        try:
            epoch = self._mark_running(conn)
            with self._errors("starting a run"):
                self._checkpoint(conn)
        finally:
            with self._errors("starting a run"):
                conn.execute(f"PRAGMA synchronous = {self.synchronous}")
        self._run_begun = True
        return epoch

    def _mark_running(self, conn: sqlite3.Connection) -> int:
        with self._errors("starting a run"), self._transaction(conn):
            query = "SELECT name, value FROM meta WHERE name IN ('epoch', 'running')"
            rows = dict(conn.execute(query).fetchall())
            epoch = rows.get("epoch", 0)
            if type(epoch) is not int or not 0 <= epoch < 2**30:
                raise self._corrupt("epoch", ValueError(repr(epoch)))
            if rows.get("running", 0):
                epoch += 1
                if epoch >= 2**30:
                    raise StorageError(f"{self.path}: too many unclean stops (epoch {epoch})")
                conn.execute("DELETE FROM counters")
            conn.executemany(
                "INSERT OR REPLACE INTO meta VALUES (?, ?)", [("epoch", epoch), ("running", 1)]
            )
        return epoch

    def load_topic(self, replica: Replica, topic: str) -> None:
        """Restore one stored topic into `replica` (subscribing it), e.g. when it subscribes
        to a topic at run time that `load_into` skipped."""
        self.claim_node_id(replica.node_id)
        if topic in replica.topics:
            store = replica.store(topic)
            if len(store) or store.counter or store.knowledge.count():
                raise StorageError(
                    f"{self.path}: cannot load topic {topic!r} into a replica that already holds"
                    " data in it (load before writing)"
                )
        records, knowledge, counter, rows = self._read_topic(topic, replica.origin)
        replica.load_topic(topic, records, knowledge, counter)
        self._stores[topic] = replica.store(topic)
        self._knowledge[topic] = rows
        self.skipped_topics.discard(topic)

    def _read_topic(
        self, topic: str, origin: str
    ) -> tuple[list[Record], Knowledge, int, dict[str, KnowledgeRow]]:
        conn = self._open_conn()
        with self._errors(f"loading topic {topic!r}"), self._transaction(conn, "BEGIN"):
            records = []
            for row in conn.execute(
                "SELECT origin, counter, key, value, context, signature FROM records"
                " WHERE topic = ?",
                (topic,),
            ):
                try:
                    records.append(record_from_row(topic, *row))
                except RowError as exc:
                    where = f"record row ({row[0]!r}, {row[1]!r}) of topic {topic!r}"
                    raise self._corrupt(where, exc) from None
            stored = conn.execute(
                "SELECT origin, base, exceptions FROM knowledge WHERE topic = ?", (topic,)
            ).fetchall()
            try:
                knowledge = knowledge_from_rows(stored)
            except RowError as exc:
                raise self._corrupt(f"knowledge of topic {topic!r}", exc) from None
            row = conn.execute("SELECT counter FROM counters WHERE topic = ?", (topic,)).fetchone()
        counter = row[0] if row is not None else 0
        if type(counter) is not int or counter < 0:
            raise self._corrupt(f"counter of topic {topic!r}", ValueError(repr(counter)))
        for record in records:
            knowledge.add(record.dot)  # holding a record means knowing its dot
        # Never below a counter the file shows we used, whatever row is stale.
        counter = max(counter, knowledge.max_counter(origin))
        disk_rows = {origin: (base, blob) for origin, base, blob in stored}
        return records, knowledge, counter, disk_rows

    # -- saving --------------------------------------------------------------------------

    def save(self, changes: Changes) -> None:
        """Write `changes` (from `Replica.take_changes()`) in one transaction.

        On failure nothing is written, `StorageError` is raised and the changes are kept:
        the next `save` writes them together with its own. Stores of another node than the
        file's are refused; an unclaimed file is claimed for theirs.
        """
        conn = self._open_conn()
        if self._pending is not None:
            changes = _merge(self._pending, changes)
        if not changes:
            return
        for node_id in {store.node_id for _, store in changes.topics.values()}:
            self.claim_node_id(node_id)  # raises for another node's stores
        stores = dict(self._stores)
        knowledge = dict(self._knowledge)
        try:
            with self._errors("saving"), self._transaction(conn):
                for topic in sorted(changes.dropped_topics):
                    # The counter row stays: a counter used once is never used again.
                    conn.execute("DELETE FROM records WHERE topic = ?", (topic,))
                    conn.execute("DELETE FROM knowledge WHERE topic = ?", (topic,))
                    stores.pop(topic, None)
                    knowledge.pop(topic, None)
                for topic, (dirty, store) in changes.topics.items():
                    if stores.get(topic) is not store:
                        knowledge[topic] = self._replace_topic(conn, topic, store)
                        stores[topic] = store
                    else:
                        rows = self._save_dirty(conn, topic, dirty, store, knowledge.get(topic))
                        if rows is not None:
                            knowledge[topic] = rows
        except BaseException:
            self._pending = changes
            raise
        self._pending = None
        self._stores = stores
        self._knowledge = knowledge
        self.skipped_topics -= changes.topics.keys() | changes.dropped_topics

    def _save_dirty(
        self,
        conn: sqlite3.Connection,
        topic: str,
        dirty: Dirty,
        store: TopicStore,
        disk: dict[str, KnowledgeRow] | None,
    ) -> dict[str, KnowledgeRow] | None:
        """Write one topic's changes; return its knowledge rows when they were rewritten."""
        if dirty.removed:
            conn.executemany(
                _DELETE_RECORD, [(topic, dot.node, dot.counter) for dot in dirty.removed]
            )
        if dirty.added:
            conn.executemany(_INSERT_RECORD, record_rows(dirty.added.values(), self._pack))
        if dirty.counter:
            conn.execute(_UPSERT_COUNTER, (topic, store.counter))
        if dirty.knowledge or disk is None:
            return self._write_knowledge(conn, topic, store.knowledge, disk)
        return None

    def _replace_topic(
        self, conn: sqlite3.Connection, topic: str, store: TopicStore
    ) -> dict[str, KnowledgeRow]:
        """Make the topic's rows hold exactly `store`'s state (a store not seen before)."""
        conn.execute("DELETE FROM records WHERE topic = ?", (topic,))
        conn.executemany(_INSERT_RECORD, record_rows(store.records(), self._pack))
        conn.execute(_UPSERT_COUNTER, (topic, store.counter))
        return self._write_knowledge(conn, topic, store.knowledge, None)

    @staticmethod
    def _write_knowledge(
        conn: sqlite3.Connection,
        topic: str,
        knowledge: Knowledge,
        disk: dict[str, KnowledgeRow] | None,
    ) -> dict[str, KnowledgeRow]:
        """Write the rows that differ from `disk` (all of them, when `disk` is unknown)."""
        rows = knowledge_rows(knowledge)
        if disk is None:
            conn.execute("DELETE FROM knowledge WHERE topic = ?", (topic,))
            disk = {}
        changed = [(topic, o, *row) for o, row in rows.items() if disk.get(o) != row]
        if changed:
            conn.executemany(_UPSERT_KNOWLEDGE, changed)
        gone = [(topic, o) for o in disk if o not in rows]
        if gone:
            conn.executemany(_DELETE_KNOWLEDGE, gone)
        return rows

    def holds_other_store(self, topic: str, store: TopicStore) -> bool:
        """True when the file holds the state of another store object of `topic` (the one
        loaded or saved last): saving `store` will replace the topic's rows."""
        known = self._stores.get(topic)
        return known is not None and known is not store

    # -- maintenance ---------------------------------------------------------------------

    def check(self) -> None:
        """Run SQLite's integrity check; raise `StorageError` listing what it found."""
        conn = self._open_conn()
        with self._errors("checking"):
            problems = [row[0] for row in conn.execute("PRAGMA integrity_check")]
        if problems != ["ok"]:
            raise StorageError(f"{self.path} is corrupt: " + "; ".join(problems[:5]))

    @property
    def closed(self) -> bool:
        return self._conn is None

    @property
    def has_pending(self) -> bool:
        """True when a failed save left changes that the next `save` or `close` writes."""
        return self._pending is not None

    def close(self) -> None:
        """Write the changes of a failed save if any, then close the file."""
        conn = self._conn
        if conn is None:
            return
        try:
            if self._pending is not None:
                self.save(Changes({}, set()))
            if self._run_begun:
                with self._errors("ending the run"), self._transaction(conn):
                    conn.execute("INSERT OR REPLACE INTO meta VALUES ('running', 0)")
                self._run_begun = False
        finally:
            self._conn = None
            conn.close()

    def __enter__(self) -> SqliteStorage:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else f"node {self._node_id!r}"
        return f"SqliteStorage({str(self.path)!r}, {state})"

    # -- internals -----------------------------------------------------------------------

    def _open_conn(self) -> sqlite3.Connection:
        if self._conn is None:
            raise StorageError(f"{self.path} is closed")
        return self._conn

    def _reserve_wal(self, conn: sqlite3.Connection) -> None:
        """Grow the write-ahead log to `WAL_RESERVE` and rewind it (see `WAL_RESERVE`)."""
        conn.execute(f"PRAGMA wal_autocheckpoint = {WAL_CHECKPOINT_PAGES}")
        wal = Path(f"{self.path}-wal")
        with suppress(OSError):
            if wal.stat().st_size >= WAL_RESERVE:
                return
        with self._transaction(conn):  # one transaction, its pages freed again at once
            conn.execute("INSERT INTO meta VALUES ('wal-reserve', zeroblob(?))", (WAL_RESERVE,))
            conn.execute("DELETE FROM meta WHERE name = 'wal-reserve'")
        conn.execute("PRAGMA wal_checkpoint(RESTART)")

    @staticmethod
    def _checkpoint(conn: sqlite3.Connection) -> None:
        """Copy the write-ahead log into the database file, synced (`_reserve_wal` keeps the
        log's size). For the commits that must survive a user deleting ``node.db-wal`` after
        a crash (it looks disposable): the run mark and the nonce mark, once a run and once a
        block of counters, so a store rolled back that way is still never below them."""
        conn.execute("PRAGMA wal_checkpoint(PASSIVE)")

    def _check_format(self) -> None:
        """Tell a new file from ours; refuse anything else, before changing the file."""
        conn = self._open_conn()
        tables = {
            name for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")
        }
        app_id = conn.execute("PRAGMA application_id").fetchone()[0]
        if not tables and app_id in (0, APPLICATION_ID):
            return  # a new (or empty) file: `_init_schema` creates the tables
        if app_id != APPLICATION_ID or "meta" not in tables:
            raise StorageError(
                f"{self.path} is an SQLite database but not a WMDS store; "
                "point the node at its own data file"
            )
        meta = dict(conn.execute("SELECT name, value FROM meta").fetchall())
        schema = meta.get("schema")
        if meta.get("format") != FORMAT or type(schema) is not int:
            raise StorageError(f"{self.path} is not a WMDS store (its meta table is not ours)")
        if schema > SCHEMA_VERSION:
            raise StorageError(
                f"{self.path} has schema version {schema}, written by a newer WMDS; this"
                f" version reads schema {SCHEMA_VERSION}: upgrade WMDS to open it"
            )
        if schema < 1:
            raise StorageError(f"{self.path} has an unknown schema version {schema}")
        self._schema = schema
        missing = [table for table in _TABLES if table not in tables]
        if missing:
            raise StorageError(f"{self.path} is corrupt: table(s) {', '.join(missing)} missing")
        node_id = meta.get("node_id")
        if node_id is not None:
            try:
                self._node_id = check_node_id(node_id)
            except ValidationError as exc:
                raise StorageError(f"{self.path} is corrupt: stored {exc}") from None

    def _init_schema(self) -> None:
        conn = self._open_conn()
        with self._transaction(conn):
            if conn.execute("SELECT count(*) FROM sqlite_master WHERE type='table'").fetchone()[0]:
                # Ours, checked by `_check_format`: brought up to this schema.
                old = self._schema
                if old < SCHEMA_VERSION:
                    log.info(
                        "%s: upgrading the store from schema %d to %d (once)",
                        self.path, old, SCHEMA_VERSION,
                    )  # fmt: skip
                for version in range(old, SCHEMA_VERSION):
                    for statement in _MIGRATIONS[version]:
                        conn.execute(statement)
                if old < SCHEMA_VERSION:
                    conn.execute(
                        "UPDATE meta SET value = ? WHERE name = 'schema'", (SCHEMA_VERSION,)
                    )
                    self._schema = SCHEMA_VERSION
                return
            for statement in _SCHEMA:
                conn.execute(statement)
            conn.executemany(
                "INSERT INTO meta VALUES (?, ?)", [("format", FORMAT), ("schema", SCHEMA_VERSION)]
            )
            conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")

    @contextmanager
    def _transaction(
        self, conn: sqlite3.Connection, begin: str = "BEGIN IMMEDIATE"
    ) -> Iterator[None]:
        conn.execute(begin)
        try:
            yield
        except BaseException:
            if conn.in_transaction:
                # The original error says more; SQLite rolls back on close anyway.
                with suppress(sqlite3.Error):
                    conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    @contextmanager
    def _errors(self, action: str) -> Iterator[None]:
        """Turn sqlite3's errors into a `StorageError` that names the file."""
        try:
            yield
        except sqlite3.Error as exc:
            raise self._storage_error(action, exc) from exc

    def _storage_error(self, action: str, exc: sqlite3.Error) -> StorageError:
        text = str(exc)
        if "file is not a database" in text:
            return StorageError(f"{self.path} is not a WMDS store (not an SQLite database)")
        if "malformed" in text or "corrupt" in text:
            return StorageError(f"{self.path} is corrupt ({text}); restore it from a copy")
        if "locked" in text or "busy" in text:
            return StorageError(
                f"{self.path} is in use by another process (a data file belongs to one running"
                " node)"
            )
        return StorageError(f"{self.path}: {action} failed: {text}")

    def _corrupt(self, what: str, exc: Exception) -> StorageError:
        return StorageError(f"{self.path} is corrupt: {what}: {exc}")


def _create_private(path: Path) -> None:
    """Create an empty file at `path` with mode 0600 (SQLite takes an empty file for a new
    database and gives its WAL the same mode); an existing file is left as it is."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return
    except OSError:
        return  # SQLite's own error names the file and the cause
    try:
        os.fchmod(fd, 0o600)  # whatever the umask says
    except OSError:
        pass
    finally:
        os.close(fd)


def _merge(old: Changes, new: Changes) -> Changes:
    """The changes of a failed save followed by newer ones, as one set of changes."""
    topics: dict[str, tuple[Dirty, TopicStore]] = {
        topic: item for topic, item in old.topics.items() if topic not in new.dropped_topics
    }
    for topic, (dirty, store) in new.topics.items():
        previous = topics.get(topic)
        if previous is not None and previous[1] is store:
            topics[topic] = (_merge_dirty(previous[0], dirty), store)
        else:
            topics[topic] = (dirty, store)
    return Changes(topics, old.dropped_topics | new.dropped_topics)


def _merge_dirty(old: Dirty, new: Dirty) -> Dirty:
    added = {dot: r for dot, r in old.added.items() if dot not in new.removed}
    added.update(new.added)
    removed = (old.removed | new.removed) - added.keys()
    return Dirty(added, removed, old.knowledge or new.knowledge, old.counter or new.counter)


# -- glue ------------------------------------------------------------------------------------


def open_replica(
    path: str | os.PathLike[str],
    config: ReplicaConfig,
    *,
    synchronous: Synchronous = "FULL",
    exclusive: bool = True,
    timeout: float = 1.0,
) -> tuple[Replica, SqliteStorage]:
    """Open the file at `path` for `config.node_id` and return a replica restored from it.

    The run is begun (`SqliteStorage.begin_run`): the replica writes as the origin of the
    file's epoch. The options are those of `SqliteStorage`; the caller closes the storage
    (which ends the run) when done.
    """
    storage = SqliteStorage(
        path,
        node_id=config.node_id,
        synchronous=synchronous,
        exclusive=exclusive,
        timeout=timeout,
    )
    try:
        replica = start_replica(storage, config)
    except BaseException:
        storage.close()
        raise
    return replica, storage


def start_replica(storage: SqliteStorage, config: ReplicaConfig) -> Replica:
    """Begin a run of the open `storage` for `config.node_id` (as `open_replica` does) and
    return the replica restored from it; the caller closes the storage when done."""
    storage.claim_node_id(config.node_id)
    origin = origin_of(config.node_id, storage.begin_run())
    incarnation = storage.next_incarnation() % 2**30
    replica = Replica(replace(config, incarnation=incarnation, origin=origin))
    storage.load_into(replica)
    return replica


def persist(replica: Replica, storage: SqliteStorage) -> bool:
    """Save what changed in `replica` since the last call; True when something was written.

    Also saves a topic whose store the replica replaced without reporting it (unsubscribed
    and subscribed again between two calls: `take_changes` then names neither the drop nor
    the new, still clean, store), so the old rows cannot come back on the next load.
    """
    changes = replica.take_changes()
    for topic in replica.topics:
        store = replica.store(topic)
        if topic not in changes.topics and storage.holds_other_store(topic, store):
            changes.topics[topic] = (Dirty(), store)
    if not changes and not storage.has_pending:
        return False
    storage.save(changes)
    return True
