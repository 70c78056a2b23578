"""`VersionVector`: per origin node, the highest counter seen; compare and merge.

In a record the vector is its *context*: the versions of that key its writer had seen. Because
an origin's writes to one key are totally ordered by its counters, "the context covers dot
(n, c)" is simply ``context[n] >= c``.
"""

from __future__ import annotations

import enum
from collections.abc import Iterator, Mapping

from wmds.core.dot import Dot


class Ordering(enum.Enum):
    EQUAL = "equal"
    BEFORE = "before"  # self < other: other dominates self
    AFTER = "after"  # self > other: self dominates other
    CONCURRENT = "concurrent"


class VersionVector(Mapping[str, int]):
    """An immutable map node id -> counter (> 0); absent nodes count as 0."""

    __slots__ = ("_entries", "_hash")

    def __init__(self, entries: Mapping[str, int] | None = None) -> None:
        self._entries: dict[str, int] = {n: c for n, c in (entries or {}).items() if c > 0}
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
            return self._entries == other._entries
        return NotImplemented

    def __hash__(self) -> int:
        if self._hash is None:
            self._hash = hash(frozenset(self._entries.items()))
        return self._hash

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}:{c}" for n, c in sorted(self._entries.items()))
        return f"VersionVector({{{inner}}})"

    def covers(self, dot: Dot) -> bool:
        return self._entries.get(dot.node, 0) >= dot.counter

    def with_dot(self, dot: Dot) -> VersionVector:
        """This vector advanced to include `dot`."""
        if self.covers(dot):
            return self
        entries = dict(self._entries)
        entries[dot.node] = dot.counter
        return VersionVector(entries)

    def merge(self, other: Mapping[str, int]) -> VersionVector:
        """The pointwise maximum (least upper bound)."""
        entries = dict(self._entries)
        for node, counter in other.items():
            if counter > entries.get(node, 0):
                entries[node] = counter
        return VersionVector(entries)

    def dominates(self, other: VersionVector) -> bool:
        """True when self >= other pointwise (equal vectors dominate each other)."""
        return all(self._entries.get(n, 0) >= c for n, c in other._entries.items())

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
        """Sum of the counters: grows strictly along the causal order of one key's versions."""
        return sum(self._entries.values())


EMPTY = VersionVector()
