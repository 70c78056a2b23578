"""`VersionVector`: a causal context. Per origin node a counter (every dot of that origin up to
it), plus the *dots beyond*: single dots above their origin's counter; compare and merge.

In a record the vector is its *context*: the versions of that key its writer had read. Counters
are per origin and topic, so a counter also covers the origin's dots of other keys; that is
harmless (coverage is only ever asked of versions of the same key). What must never happen is
covering a version of the same key that the writer did not read. When a read saw an origin's
dot but lacks knowledge of dots below it (one of them could be an unseen sibling), the read
keeps that dot *beyond* the counter instead of raising the counter over the gap
(`fold`, with the reader's `Knowledge`). The dots beyond are empty in the common case, and the
vector is then the plain version vector of the dotted version vectors literature.

A vector is kept canonical: a dot beyond sits at least two above its origin's counter (one
above folds into the counter), so equal sets of dots give equal vectors.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Iterator, Mapping
from typing import Protocol

from wmds.core.dot import Dot


class Ordering(enum.Enum):
    EQUAL = "equal"
    BEFORE = "before"  # self < other: other dominates self
    AFTER = "after"  # self > other: self dominates other
    CONCURRENT = "concurrent"


class KnownDots(Protocol):
    """What `fold` needs of a `wmds.core.knowledge.Knowledge`."""

    def contains_range(self, node: str, first: int, last: int) -> bool: ...


class VersionVector(Mapping[str, int]):
    """An immutable map node id -> counter (> 0), absent nodes counting as 0, plus the dots
    beyond the counters (`dots`). As a mapping it shows the counters only."""

    __slots__ = ("_dots", "_entries", "_hash")

    def __init__(self, entries: Mapping[str, int] | None = None, dots: Iterable[Dot] = ()) -> None:
        self._entries: dict[str, int] = {n: c for n, c in (entries or {}).items() if c > 0}
        self._dots: frozenset[Dot] = _canonical(self._entries, dots) if dots else frozenset()
        self._hash: int | None = None

    def __getitem__(self, node: str) -> int:
        return self._entries[node]

    def get(self, node: str, default: int = 0) -> int:  # type: ignore[override]
        return self._entries.get(node, default)

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, VersionVector):
            return self._entries == other._entries and self._dots == other._dots
        return NotImplemented

    def __hash__(self) -> int:
        if self._hash is None:
            self._hash = hash((frozenset(self._entries.items()), self._dots))
        return self._hash

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}:{c}" for n, c in sorted(self._entries.items()))
        beyond = "".join(f" +{d}" for d in sorted(self._dots))
        return f"VersionVector({{{inner}}}{beyond})"

    @property
    def dots(self) -> frozenset[Dot]:
        """The dots covered beyond the counters (each at least two above its origin's)."""
        return self._dots

    def counters(self) -> dict[str, int]:
        """The counters as a new dict (the dots beyond left out)."""
        return dict(self._entries)

    def covers(self, dot: Dot) -> bool:
        return self._entries.get(dot.node, 0) >= dot.counter or dot in self._dots

    def max_counter(self, node: str) -> int:
        """The highest counter of `node` covered (a dot beyond included)."""
        beyond = [d.counter for d in self._dots if d.node == node]
        return max(beyond) if beyond else self._entries.get(node, 0)

    def with_dot(self, dot: Dot) -> VersionVector:
        """This vector with `dot` covered (beyond its origin's counter, unless adjacent)."""
        if self.covers(dot):
            return self
        return VersionVector(self._entries, self._dots | {dot})

    def merge(self, other: Mapping[str, int]) -> VersionVector:
        """The least upper bound: pointwise maximum of the counters, union of the dots."""
        entries = dict(self._entries)
        for node, counter in other.items():
            if counter > entries.get(node, 0):
                entries[node] = counter
        theirs = other._dots if isinstance(other, VersionVector) else frozenset()
        if not theirs and not self._dots:
            return VersionVector(entries)
        return VersionVector(entries, self._dots | theirs)

    def fold(self, known: KnownDots) -> VersionVector:
        """Raise each origin's counter over its dots beyond when `known` holds every dot in
        between (so none of them can be a version of the key that the reader did not see)."""
        if not self._dots:
            return self
        entries = dict(self._entries)
        kept = []
        for dot in sorted(self._dots):
            base = entries.get(dot.node, 0)
            if dot.counter <= base:
                continue
            if known.contains_range(dot.node, base + 1, dot.counter - 1):
                entries[dot.node] = dot.counter
            else:
                kept.append(dot)
        return VersionVector(entries, kept)

    def dominates(self, other: VersionVector) -> bool:
        """True when self covers every dot other covers (equal vectors dominate each other)."""
        if not all(self._entries.get(n, 0) >= c for n, c in other._entries.items()):
            return False
        return all(self.covers(dot) for dot in other._dots)

    def compare(self, other: VersionVector) -> Ordering:
        ge = self.dominates(other)
        le = other.dominates(self)
        if ge and le:
            return Ordering.EQUAL
        if ge:
            return Ordering.AFTER
        if le:
            return Ordering.BEFORE
        return Ordering.CONCURRENT

    def total(self) -> int:
        """The number of dots covered: grows strictly along the causal order of one key's
        versions."""
        return sum(self._entries.values()) + len(self._dots)


def _canonical(entries: dict[str, int], dots: Iterable[Dot]) -> frozenset[Dot]:
    """The dots beyond `entries` (mutated: dots adjacent to a counter fold into it)."""
    by_node: dict[str, set[int]] = {}
    for node, counter in dots:
        if counter > entries.get(node, 0):
            by_node.setdefault(node, set()).add(counter)
    out = []
    for node, counters in by_node.items():
        base = entries.get(node, 0)
        while base + 1 in counters:
            base += 1
            counters.discard(base)
        if base:
            entries[node] = base
        out.extend(Dot(node, c) for c in counters if c > base)
    return frozenset(out)


EMPTY = VersionVector()
