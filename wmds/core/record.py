"""`Record`: one version of one key, and `Entry`: the versions a replica holds for a key.

A record is (topic, key, value, dot, context); a tombstone is a record whose value is None.
Record r2 *supersedes* r1 (same key) when r2's context covers r1's dot. Versions of a key that
supersede none of each other are siblings, all kept until a later write supersedes them.
An entry's `context` is what a read of it saw: handed back with a write, the write supersedes
exactly those versions (`wmds.core.store.TopicStore.put`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from wmds.core.dot import Dot
from wmds.core.ids import Value
from wmds.core.vclock import VersionVector

Rank = tuple[int, str, int]


SIGNATURE_SIZE = 64  # bytes of an Ed25519 signature


@dataclass(frozen=True, slots=True)
class Record:
    """`signature`, when set, is the writer's over `wmds.core.codec.signing_bytes` of the
    record (its topic, key, value, dot and context): checked by the policy a node runs with
    (`wmds.core.policy`), carried unchanged by every node that relays the record."""

    topic: str
    key: str
    value: Value | None
    dot: Dot
    context: VersionVector
    signature: bytes | None = None

    @property
    def tombstone(self) -> bool:
        return self.value is None

    @property
    def rank(self) -> Rank:
        """A total order that grows strictly along supersession, used to pick a winner.

        The first component is the size of the version's causal history (the dots its
        context covers, plus its own): a version that supersedes another has read it and
        everything it had read, so it always outranks it; ties between concurrent versions
        are broken by the dot. No wall clock is involved.
        """
        return self.context.total() + 1, self.dot.node, self.dot.counter

    def supersedes(self, other: Record) -> bool:
        return self.context.covers(other.dot)

    @property
    def precedence(self) -> tuple[bool, Rank]:
        """The order of siblings in an `Entry`, winner first: live versions before
        tombstones, each by rank. A delete never hides a concurrent edit it did not see; the
        key still reads as in conflict until a write that read both settles it."""
        return self.value is not None, self.rank


@dataclass(frozen=True, slots=True)
class Entry:
    """What a replica holds for one key: the winner first, then the other siblings (in
    `Record.precedence` order).

    `read_context` is set by the store that made the entry (`TopicStore.get`), compacted
    with what that store knows; without it `context` is computed from the versions.
    """

    topic: str
    key: str
    versions: tuple[Record, ...]
    read_context: VersionVector | None = field(default=None, compare=False, repr=False)

    @property
    def winner(self) -> Record:
        return self.versions[0]

    @property
    def value(self) -> Value | None:
        """The winner's value; None when the winner is a tombstone."""
        return self.versions[0].value

    @property
    def siblings(self) -> tuple[Record, ...]:
        """Every version held, winner included."""
        return self.versions

    @property
    def conflict(self) -> bool:
        """True when concurrent versions are kept (the key needs a resolving write)."""
        return len(self.versions) > 1

    @property
    def deleted(self) -> bool:
        return all(v.tombstone for v in self.versions)

    @property
    def context(self) -> VersionVector:
        """What this read saw: every version here and all they had seen. A write that
        carries it supersedes exactly these versions (and keeps any other as a sibling)."""
        if self.read_context is not None:
            return self.read_context
        return seen_by(self.versions)


def seen_by(versions: Iterable[Record]) -> VersionVector:
    """The context of a read that returned `versions`: their dots and their contexts (exact,
    each dot that does not extend its origin's counter kept beyond it)."""
    context = VersionVector()
    for version in versions:
        context = context.merge(version.context).with_dot(version.dot)
    return context
