"""`TopicStore`: the versions of every key of one topic, with the topic's knowledge.

Local writes (`put`, `delete`) produce records that supersede every version held for the key;
remote records are merged by `apply`, keeping concurrent versions as siblings (dotted version
vectors) or, for a winner-only topic, only the highest-ranked one. Superseded versions are
dropped at once but their dots stay in the knowledge, so they are never fetched again.

Changes since the last `take_dirty()` are tracked for the storage layer.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

from wmds.core.dot import Dot
from wmds.core.ids import (
    Value,
    check_key,
    check_prefix,
    check_size,
    check_topic,
    check_value,
    key_in_subtree,
)
from wmds.core.knowledge import Knowledge
from wmds.core.record import Entry, Record
from wmds.core.vclock import VersionVector


@dataclass
class Dirty:
    """What changed in a store since the last `take_dirty()`."""

    added: dict[Dot, Record] = field(default_factory=dict)
    removed: set[Dot] = field(default_factory=set)
    knowledge: bool = False
    counter: bool = False

    def __bool__(self) -> bool:
        return bool(self.added or self.removed or self.knowledge or self.counter)


class TopicStore:
    def __init__(
        self,
        topic: str,
        node_id: str,
        *,
        origin: str | None = None,
        winner_only: bool = False,
        max_value_bytes: int = 4 * 1024 * 1024,
        value_size: Callable[[Value], int] | None = None,
    ) -> None:
        self.topic = check_topic(topic)
        self.node_id = node_id
        # The node of this store writes its dots as `origin` (its node id, or after an
        # unclean stop a new epoch of it: see `wmds.core.ids.origin_of`).
        self.origin = node_id if origin is None else origin
        self.winner_only = winner_only
        self.max_value_bytes = max_value_bytes
        self.knowledge = Knowledge()
        self.counter = 0  # the last counter this node used in this topic
        self._value_size = value_size
        self._versions: dict[str, list[Record]] = {}
        self._sorted_keys: list[str] = []
        self._by_dot: dict[Dot, Record] = {}
        self._dirty = Dirty()

    # -- local writes --------------------------------------------------------------------

    def put(self, key: str, value: Value) -> Record:
        check_key(key)
        check_value(value)
        if self._value_size is not None:
            check_size(self._value_size(value), self.max_value_bytes, f"value of {key}")
        return self._write(key, value)

    def put_many(self, items: list[tuple[str, Value]]) -> list[Record]:
        """Write several values; all are checked first, so a bad one writes nothing."""
        for key, value in items:
            check_key(key)
            check_value(value)
            if self._value_size is not None:
                check_size(self._value_size(value), self.max_value_bytes, f"value of {key}")
        return [self._write(key, value) for key, value in items]

    def delete(self, key: str) -> Record | None:
        """Write a tombstone superseding every version held; None when the key is unknown."""
        check_key(key)
        if key not in self._versions:
            return None
        return self._write(key, None)

    def _write(self, key: str, value: Value | None) -> Record:
        held = self._versions.get(key, [])
        context = VersionVector()
        for version in held:
            context = context.merge(version.context).with_dot(version.dot)
        self.counter += 1
        self._dirty.counter = True
        record = Record(self.topic, key, value, Dot(self.origin, self.counter), context)
        self.knowledge.add(record.dot)
        self._dirty.knowledge = True
        for version in held:
            self._forget(version)
        self._hold(record, [])
        return record

    # -- remote records ------------------------------------------------------------------

    def apply(self, record: Record) -> bool:
        """Merge a record from elsewhere; True when the versions of its key changed."""
        # Our own writes that we no longer remember (state lost), as the record itself or in
        # its context: never reuse their counters.
        if record.dot.node == self.origin:
            self.raise_counter(record.dot.counter)
        self.raise_counter(record.context.get(self.origin))
        if not self.knowledge.add(record.dot):
            return False
        self._dirty.knowledge = True
        held = self._versions.get(record.key, [])
        if any(version.supersedes(record) for version in held):
            return False
        if self.winner_only and held:
            best = max(held, key=lambda v: v.rank)
            if best.rank > record.rank and not record.supersedes(best):
                return False
            for version in held:
                self._forget(version)
            self._hold(record, [])
            return True
        kept = [version for version in held if not record.supersedes(version)]
        for version in held:
            if record.supersedes(version):
                self._forget(version)
        self._hold(record, kept)
        return True

    def merge_knowledge(self, knowledge: Knowledge) -> bool:
        """Learn dots whose versions are held elsewhere or superseded (after a full catch-up)."""
        grew = self.knowledge.union(knowledge)
        if grew:
            self._dirty.knowledge = True
            self.raise_counter(self.knowledge.max_counter(self.origin))
        return grew

    def raise_counter(self, counter: int) -> None:
        """Make sure the next local write uses a counter above `counter`."""
        if counter > self.counter:
            self.counter = counter
            self._dirty.counter = True

    # -- reads ---------------------------------------------------------------------------

    def get(self, key: str) -> Entry | None:
        held = self._versions.get(key)
        if not held:
            return None
        return Entry(self.topic, key, tuple(held))

    def keys(self, prefix: str = "/", *, include_deleted: bool = False) -> list[str]:
        prefix = check_prefix(prefix)
        start = 0 if prefix == "/" else bisect.bisect_left(self._sorted_keys, prefix)
        found = []
        for key in self._sorted_keys[start:]:
            if not key_in_subtree(key, prefix):
                if prefix != "/" and not key.startswith(prefix):
                    break
                continue
            if include_deleted or not all(v.tombstone for v in self._versions[key]):
                found.append(key)
        return found

    def records(self) -> Iterator[Record]:
        """Every version held (siblings and tombstones included)."""
        for versions in self._versions.values():
            yield from versions

    def record(self, dot: Dot) -> Record | None:
        return self._by_dot.get(dot)

    def __len__(self) -> int:
        return len(self._by_dot)

    def missing_for(self, knowledge: Knowledge) -> list[Record]:
        """The versions held whose dots `knowledge` lacks, in origin then counter order."""
        found = [r for dot, r in self._by_dot.items() if not knowledge.contains(dot)]
        found.sort(key=lambda r: r.dot)
        return found

    # -- persistence seam ----------------------------------------------------------------

    def take_dirty(self) -> Dirty:
        dirty, self._dirty = self._dirty, Dirty()
        return dirty

    def load(self, records: Iterable[Record], knowledge: Knowledge, counter: int) -> None:
        """Restore a saved state (records held, knowledge, last own counter)."""
        self.knowledge = knowledge
        self.counter = max(counter, knowledge.max_counter(self.origin))
        for record in records:
            self._hold(record, self._versions.get(record.key, []))
        self._dirty = Dirty()

    # -- internals -----------------------------------------------------------------------

    def _hold(self, record: Record, others: list[Record]) -> None:
        if others:
            versions = [*others, record]
            versions.sort(key=lambda v: v.rank, reverse=True)
        else:
            versions = [record]
        if record.key not in self._versions:
            bisect.insort(self._sorted_keys, record.key)
        self._versions[record.key] = versions
        self._by_dot[record.dot] = record
        self._dirty.removed.discard(record.dot)
        self._dirty.added[record.dot] = record

    def _forget(self, record: Record) -> None:
        self._by_dot.pop(record.dot, None)
        if self._dirty.added.pop(record.dot, None) is None:
            self._dirty.removed.add(record.dot)
