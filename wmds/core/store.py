"""`TopicStore`: the versions of every key of one topic, with the topic's knowledge.

Local writes (`put`, `delete`) produce records that supersede the versions their context covers
(the context of the writer's read; every version held for a blind write); remote records are
merged by `apply`, keeping concurrent versions as siblings (dotted version vectors) or, for a
winner-only topic, only the highest-ranked one. Superseded versions are
dropped at once but their dots stay in the knowledge, so they are never fetched again.

A record the replica's policy withdraws after taking it (a revocation learned late) is taken
out by `purge`, its dot kept known. Changes since the last `take_dirty()` are tracked for the
storage layer.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace

from wmds.core.dot import Dot
from wmds.core.errors import ContextError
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
from wmds.core.record import Entry, Record, seen_by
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
        sign: Callable[[Record], bytes] | None = None,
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
        self._sign = sign  # a local write's signature (see `wmds.core.policy`)
        self._versions: dict[str, list[Record]] = {}
        self._sorted_keys: list[str] = []
        self._by_dot: dict[Dot, Record] = {}
        self._dirty = Dirty()

    # -- local writes --------------------------------------------------------------------

    def put(self, key: str, value: Value, context: VersionVector | None = None) -> Record:
        """Write `value` at `key`. With a `context` (an `Entry.context` the writer read) the
        write supersedes exactly the versions it covers; without one it is *blind* and
        supersedes every version held here."""
        check_key(key)
        check_value(value)
        if self._value_size is not None:
            check_size(self._value_size(value), self.max_value_bytes, f"value of {key}")
        self._check_context(context)
        return self._write(key, value, context)

    def put_many(
        self, items: list[tuple[str, Value]], contexts: Mapping[str, VersionVector] | None = None
    ) -> list[Record]:
        """Write several values, each with the context of its key in `contexts` (blind for a
        key not in it); all are checked first, so a bad one writes nothing. A key written
        twice: the second write supersedes the first."""
        contexts = contexts or {}
        for key, value in items:
            check_key(key)
            check_value(value)
            if self._value_size is not None:
                check_size(self._value_size(value), self.max_value_bytes, f"value of {key}")
        for context in contexts.values():
            self._check_context(context)
        records: list[Record] = []
        written: dict[str, Record] = {}
        for key, value in items:
            context = contexts.get(key)
            before = written.get(key)
            if context is not None and before is not None:
                context = context.merge(before.context).with_dot(before.dot)
            written[key] = self._write(key, value, context)
            records.append(written[key])
        return records

    def delete(self, key: str, context: VersionVector | None = None) -> Record | None:
        """Write a tombstone superseding the versions `context` covers (every version held,
        when blind). Blind, for a key not held: nothing is written and None returned."""
        check_key(key)
        self._check_context(context)
        if context is None and key not in self._versions:
            return None
        return self._write(key, None, context)

    def read_context(self, key: str) -> VersionVector:
        """The context of a read of `key` now: every version held and what they had read,
        compacted where this store's knowledge leaves no room for an unseen sibling."""
        return seen_by(self._versions.get(key, ())).fold(self.knowledge)

    def _check_context(self, context: VersionVector | None) -> None:
        if context is not None and context.max_counter(self.origin) > self.counter:
            raise ContextError(
                f"the context names write {self.origin}:{context.max_counter(self.origin)},"
                f" which this node never made (its last is {self.origin}:{self.counter}):"
                " a context must come from a read"
            )

    def _write(self, key: str, value: Value | None, context: VersionVector | None) -> Record:
        held = self._versions.get(key, [])
        if context is None:
            context = self.read_context(key)
        else:
            # What a superseded version had read is read too, even when a context was cut
            # short: supersession stays transitive, so every replica drops the same versions.
            for version in held:
                if context.covers(version.dot):
                    context = context.merge(version.context)
        self.counter += 1
        self._dirty.counter = True
        record = Record(self.topic, key, value, Dot(self.origin, self.counter), context)
        if self._sign is not None:
            record = replace(record, signature=self._sign(record))
        self.knowledge.add(record.dot)
        self._dirty.knowledge = True
        self._merge(record, held)
        return record

    # -- remote records ------------------------------------------------------------------

    def apply(self, record: Record) -> bool:
        """Merge a record from elsewhere; True when the versions of its key changed."""
        # Our own writes that we no longer remember (state lost), as the record itself or in
        # its context: never reuse their counters.
        if record.dot.node == self.origin:
            self.raise_counter(record.dot.counter)
        self.raise_counter(record.context.max_counter(self.origin))
        held = self._versions.get(record.key, [])
        if not self.knowledge.add(record.dot):
            # Known already. Normally it is held, or something held supersedes (or, winner
            # only, outranks) it. If not, the dot was learned from a responder's knowledge
            # alone (an End) that claimed more than it held: the record itself explains it.
            if record.dot in self._by_dot or not self._unexplained(record, held):
                return False
        else:
            self._dirty.knowledge = True
        if any(version.supersedes(record) for version in held):
            return False
        return self._merge(record, held)

    def _unexplained(self, record: Record, held: list[Record]) -> bool:
        if any(version.supersedes(record) for version in held):
            return False
        return not (self.winner_only and held and max(v.rank for v in held) > record.rank)

    def purge(
        self, origins: Callable[[str], bool], refuses: Callable[[Record], str | None]
    ) -> list[tuple[Record, str]]:
        """Remove the versions held of the origins `origins` names that `refuses` gives a
        reason for (records a policy accepted and now refuses: `wmds.core.policy.Withdrawal`);
        return them with their reasons. Their dots stay in the knowledge, so they are never
        fetched again; the storage layer deletes them with the next save (`Dirty.removed`).
        Only the records of the origins named are looked at, and nothing at all when this
        topic knows none of them. The versions a removed record had superseded here are not
        brought back: they were dropped when it arrived (docs/replication.md, *Revocations
        learned late*)."""
        suspects = {origin for origin in self.knowledge.nodes() if origins(origin)}
        if not suspects:
            return []
        removed = []
        for record in [r for dot, r in self._by_dot.items() if dot.node in suspects]:
            reason = refuses(record)
            if reason is not None:
                self._remove(record)
                removed.append((record, reason))
        return removed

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
        return Entry(self.topic, key, tuple(held), seen_by(held).fold(self.knowledge))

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

    def _merge(self, record: Record, held: list[Record]) -> bool:
        """Hold `record` (superseded by none of `held`), dropping what it supersedes; in a
        winner-only topic only the highest-ranked version stays. True when `record` is held."""
        kept = []
        for version in held:
            if record.supersedes(version):
                self._forget(version)
            else:
                kept.append(version)
        if self.winner_only and kept:
            best = max(kept, key=lambda v: v.rank)
            if best.rank > record.rank:
                for version in kept:
                    if version is not best:
                        self._forget(version)
                self._versions[record.key] = [best]
                return False
            for version in kept:
                self._forget(version)
            kept = []
        self._hold(record, kept)
        return True

    def _hold(self, record: Record, others: list[Record]) -> None:
        if others:
            versions = [*others, record]
            versions.sort(key=lambda v: v.precedence, reverse=True)
        else:
            versions = [record]
        if record.key not in self._versions:
            bisect.insort(self._sorted_keys, record.key)
        self._versions[record.key] = versions
        self._by_dot[record.dot] = record
        self._dirty.removed.discard(record.dot)
        self._dirty.added[record.dot] = record

    def _remove(self, record: Record) -> None:
        """Take one held version out (its key goes when nothing else is held of it)."""
        kept = [v for v in self._versions.get(record.key, []) if v.dot != record.dot]
        if kept:
            self._versions[record.key] = kept
        else:
            self._versions.pop(record.key, None)
            index = bisect.bisect_left(self._sorted_keys, record.key)
            if index < len(self._sorted_keys) and self._sorted_keys[index] == record.key:
                del self._sorted_keys[index]
        self._forget(record)

    def _forget(self, record: Record) -> None:
        self._by_dot.pop(record.dot, None)
        if self._dirty.added.pop(record.dot, None) is None:
            self._dirty.removed.add(record.dot)
