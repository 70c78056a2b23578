"""`Record`: one version of one key, and `Entry`: the versions a replica holds for a key.

A record is (topic, key, value, dot, context); a tombstone is a record whose value is None.
Record r2 *supersedes* r1 (same key) when r2's context covers r1's dot. Versions of a key that
supersede none of each other are siblings, all kept until a later write supersedes them.
"""

from __future__ import annotations

from dataclasses import dataclass

from wmds.core.dot import Dot
from wmds.core.ids import Value
from wmds.core.vclock import VersionVector

Rank = tuple[int, str, int]


@dataclass(frozen=True, slots=True)
class Record:
    topic: str
    key: str
    value: Value | None
    dot: Dot
    context: VersionVector

    @property
    def tombstone(self) -> bool:
        return self.value is None

    @property
    def rank(self) -> Rank:
        """A total order that grows strictly along supersession, used to pick a winner.

        The first component is the size of the version's causal history for its key
        (context plus own dot), so a version that supersedes another always outranks it;
        ties between concurrent versions are broken by the dot. No wall clock is involved.
        """
        history = self.context.total() - self.context.get(self.dot.node) + self.dot.counter
        return history, self.dot.node, self.dot.counter

    def supersedes(self, other: Record) -> bool:
        return self.context.covers(other.dot)


@dataclass(frozen=True, slots=True)
class Entry:
    """What a replica holds for one key: the winner first, then the other siblings."""

    topic: str
    key: str
    versions: tuple[Record, ...]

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
        """What a write superseding every version held would carry as its context."""
        context = VersionVector()
        for version in self.versions:
            context = context.merge(version.context).with_dot(version.dot)
        return context
