"""The correctness oracle of the replication tests.

After the network heals and goes quiet, every replica holds, for every key of a topic it
subscribes to, exactly the maximal versions of all versions ever written: nothing older and
nothing lost. In a winner-only topic it holds the one winner among them.

The order is the writers' own, not the replicas': a version supersedes exactly what its
writer read (the versions a read returned and everything they had read), as recorded here
when the write is made through `History.put` / `History.delete`. The contexts the replicas
compute and carry are never consulted, so a context that covers a version its writer did not
see (a lost update) shows up as a mismatch.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

from wmds.core import Dot, Entry, Record, Replica, VersionVector
from wmds.core.ids import Value


@dataclass(frozen=True, slots=True)
class Read:
    """What a reader was given: the entry (its `context` goes back with the write) and the
    dots of every version it saw, directly or through what those versions had read."""

    topic: str
    key: str
    entry: Entry | None
    saw: frozenset[Dot]


class History:
    """Every version ever written, by (topic, key), with what its writer had read."""

    def __init__(self) -> None:
        self.versions: dict[tuple[str, str], list[Record]] = defaultdict(list)
        self._saw: dict[tuple[str, Dot], frozenset[Dot]] = {}  # dots are per topic

    # -- recording operations made on replicas ------------------------------------------------

    def read(self, replica: Replica, topic: str, key: str) -> Read:
        """Read `key` at `replica` as a client would, remembering what the read saw."""
        entry = replica.get(topic, key)
        saw: set[Dot] = set()
        for version in entry.versions if entry is not None else ():
            saw.add(version.dot)
            saw |= self._saw.get((topic, version.dot), frozenset())
        return Read(topic, key, entry, frozenset(saw))

    def put(
        self, replica: Replica, topic: str, key: str, value: Value, now: float,
        read: Read | None = None,
    ) -> Record:  # fmt: skip
        """Write through `replica` with the context of `read` (made earlier, perhaps at
        another replica: a read of nothing gives the empty context), or blind without one
        (the writer saw what the replica holds now)."""
        if read is None:
            read = self.read(replica, topic, key)
            record = replica.put(topic, key, value, now)
        else:
            record = replica.put(topic, key, value, now, context=_context(read))
        self._record(record, read)
        return record

    def delete(
        self, replica: Replica, topic: str, key: str, now: float, read: Read | None = None
    ) -> Record | None:
        """A delete, blind or with the context of `read`, as `put`."""
        if read is None:
            read = self.read(replica, topic, key)
            record = replica.delete(topic, key, now)
        else:
            record = replica.delete(topic, key, now, context=_context(read))
        if record is not None:
            self._record(record, read)
        return record

    def _record(self, record: Record, read: Read) -> None:
        assert (record.topic, record.key) == (read.topic, read.key), "a read of another key"
        self._saw[(record.topic, record.dot)] = read.saw
        self.versions[(record.topic, record.key)].append(record)

    # -- what the replicas must hold ----------------------------------------------------------

    def saw(self, topic: str, dot: Dot) -> frozenset[Dot]:
        """What the writer of `dot` had read."""
        return self._saw.get((topic, dot), frozenset())

    def expected(self, topic: str, winner_only: bool) -> dict[str, set[Dot]]:
        out: dict[str, set[Dot]] = {}
        for (t, key), versions in self.versions.items():
            if t != topic:
                continue
            superseded: set[Dot] = set()
            for version in versions:
                superseded |= self._saw[(topic, version.dot)]
            maximal = [v for v in versions if v.dot not in superseded]
            if winner_only:
                maximal = [max(maximal, key=lambda v: v.rank)]
            out[key] = {v.dot for v in maximal}
        return out


def _context(read: Read) -> VersionVector:
    return read.entry.context if read.entry is not None else VersionVector()


def held(replica: Replica, topic: str) -> dict[str, set[Dot]]:
    store = replica.store(topic)
    out: dict[str, set[Dot]] = defaultdict(set)
    for record in store.records():
        out[record.key].add(record.dot)
    return dict(out)


def mismatches(replicas: Iterable[Replica], history: History) -> list[str]:
    """Human-readable differences between what replicas hold and the oracle (empty: correct)."""
    problems = []
    for replica in replicas:
        for topic in replica.topics:
            winner_only = topic in replica.config.winner_only
            want = history.expected(topic, winner_only)
            have = held(replica, topic)
            for key in sorted(set(want) | set(have)):
                if want.get(key, set()) != have.get(key, set()):
                    problems.append(
                        f"{replica.node_id} {topic}{key}: holds {sorted(have.get(key, ()))},"
                        f" expected {sorted(want.get(key, ()))}"
                    )
    return problems


def digests_agree(replicas: list[Replica]) -> bool:
    """True when every pair of replicas sharing a topic has the same knowledge of it."""
    by_topic: dict[str, set[tuple[int, bytes]]] = defaultdict(set)
    for replica in replicas:
        for topic in replica.topics:
            by_topic[topic].add(replica.store(topic).knowledge.digest())
    return all(len(digests) == 1 for digests in by_topic.values())
