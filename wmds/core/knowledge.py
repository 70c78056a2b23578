"""`Knowledge`: the set of dots a replica has seen for one topic, kept concisely.

Per origin node: a contiguous counter `base` (every counter 1..base is known) plus the
*exceptions*, counters above `base` learned out of order (the "concise version vectors" of
Malkhi and Terry, as in WinFS). When the gap below the exceptions fills, they fold into
`base` (compaction). Knowledge only grows.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator

from wmds.core.dot import Dot

Entry = tuple[str, int, tuple[int, ...]]  # (origin, base, sorted exceptions)


class Knowledge:
    __slots__ = ("_bases", "_digest", "_exceptions")

    def __init__(self) -> None:
        self._bases: dict[str, int] = {}
        self._exceptions: dict[str, set[int]] = {}
        self._digest: tuple[int, bytes] | None = None

    @classmethod
    def from_entries(cls, entries: Iterable[Entry]) -> Knowledge:
        knowledge = cls()
        for node, base, exceptions in entries:
            if base > 0:
                knowledge._bases[node] = max(base, knowledge._bases.get(node, 0))
            for counter in exceptions:
                knowledge._add(node, counter)
            knowledge._compact(node)
        return knowledge

    @classmethod
    def of_dots(cls, dots: Iterable[Dot]) -> Knowledge:
        knowledge = cls()
        for dot in dots:
            knowledge.add(dot)
        return knowledge

    def copy(self) -> Knowledge:
        other = Knowledge()
        other._bases = dict(self._bases)
        other._exceptions = {n: set(e) for n, e in self._exceptions.items()}
        other._digest = self._digest
        return other

    # -- queries -------------------------------------------------------------------------

    def contains(self, dot: Dot) -> bool:
        if dot.counter <= self._bases.get(dot.node, 0):
            return True
        exceptions = self._exceptions.get(dot.node)
        return exceptions is not None and dot.counter in exceptions

    __contains__ = contains

    def contains_range(self, node: str, first: int, last: int) -> bool:
        """True when every counter first..last of `node` is known (an empty range is)."""
        if last <= self._bases.get(node, 0) or first > last:
            return True
        exceptions = self._exceptions.get(node)
        if exceptions is None:
            return False
        start = max(first, self._bases.get(node, 0) + 1)
        if last - start + 1 > len(exceptions):
            return False
        return all(counter in exceptions for counter in range(start, last + 1))

    def base(self, node: str) -> int:
        return self._bases.get(node, 0)

    def exceptions(self, node: str) -> tuple[int, ...]:
        return tuple(sorted(self._exceptions.get(node, ())))

    def nodes(self) -> list[str]:
        return sorted(set(self._bases) | set(self._exceptions))

    def entries(self) -> Iterator[Entry]:
        """(origin, base, sorted exceptions) for every origin, in origin order."""
        for node in self.nodes():
            yield node, self._bases.get(node, 0), self.exceptions(node)

    def max_counter(self, node: str) -> int:
        exceptions = self._exceptions.get(node)
        return max(exceptions) if exceptions else self._bases.get(node, 0)

    def count(self) -> int:
        """The number of dots known."""
        return sum(self._bases.values()) + sum(len(e) for e in self._exceptions.values())

    def has_gaps(self, node: str | None = None) -> bool:
        """True when some dot below a known one is missing (for `node`, or for any origin)."""
        if node is None:
            return bool(self._exceptions)
        return node in self._exceptions

    def covers(self, other: Knowledge) -> bool:
        """True when every dot of `other` is in self."""
        return not any(True for _ in self.missing(other))

    def missing(self, other: Knowledge) -> Iterator[tuple[str, int, int]]:
        """The dots `other` knows and self does not, as inclusive ranges (origin, first, last)."""
        for node in other.nodes():
            mine_base = self._bases.get(node, 0)
            mine_exc = self._exceptions.get(node, set())
            theirs = _runs(other._bases.get(node, 0), other._exceptions.get(node, set()))
            holes = sorted(c for c in mine_exc) if mine_exc else []
            for first, last in theirs:
                start = max(first, mine_base + 1)
                for counter in holes:
                    if counter < start:
                        continue
                    if counter > last:
                        break
                    if counter > start:
                        yield node, start, counter - 1
                    start = counter + 1
                if start <= last:
                    yield node, start, last

    def digest(self) -> tuple[int, bytes]:
        """(dot count, 8-byte hash): equal knowledge gives equal digests, whatever its size."""
        if self._digest is None:
            h = hashlib.blake2b(digest_size=8)
            for node, base, exceptions in self.entries():
                h.update(node.encode())
                h.update(b"\0")
                h.update(str(base).encode())
                for counter in exceptions:
                    h.update(b",")
                    h.update(str(counter).encode())
                h.update(b";")
            self._digest = (self.count(), h.digest())
        return self._digest

    # -- updates -------------------------------------------------------------------------

    def add(self, dot: Dot) -> bool:
        """Add one dot; returns False when it was already known."""
        if self.contains(dot):
            return False
        self._add(dot.node, dot.counter)
        self._compact(dot.node)
        return True

    def add_range(self, node: str, first: int, last: int) -> None:
        for counter in range(max(first, self._bases.get(node, 0) + 1), last + 1):
            self._add(node, counter)
        self._compact(node)

    def union(self, other: Knowledge) -> bool:
        """Add every dot of `other`; returns True when self grew."""
        grew = False
        for node in other.nodes():
            theirs_base = other._bases.get(node, 0)
            if theirs_base > self._bases.get(node, 0):
                self._bases[node] = theirs_base
                grew = True
            for counter in other._exceptions.get(node, ()):
                if not self.contains(Dot(node, counter)):
                    self._add(node, counter)
                    grew = True
            self._compact(node)
        if grew:
            self._digest = None
        return grew

    def _add(self, node: str, counter: int) -> None:
        self._digest = None
        if counter == self._bases.get(node, 0) + 1:
            self._bases[node] = counter
        else:
            self._exceptions.setdefault(node, set()).add(counter)

    def _compact(self, node: str) -> None:
        exceptions = self._exceptions.get(node)
        if exceptions is None:
            return
        base = self._bases.get(node, 0)
        stale = {c for c in exceptions if c <= base}
        exceptions -= stale
        while base + 1 in exceptions:
            base += 1
            exceptions.discard(base)
        if base:
            self._bases[node] = base
        if not exceptions:
            del self._exceptions[node]

    # -- comparison ----------------------------------------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Knowledge):
            return NotImplemented
        return list(self.entries()) == list(other.entries())

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        parts = []
        for node, base, exceptions in self.entries():
            extra = f"+{list(exceptions)}" if exceptions else ""
            parts.append(f"{node}:{base}{extra}")
        return f"Knowledge({', '.join(parts)})"


def _runs(base: int, exceptions: set[int]) -> Iterator[tuple[int, int]]:
    """Inclusive runs of the counters 1..base plus the exceptions."""
    if base:
        yield 1, base
    run: list[int] = []
    for counter in sorted(exceptions):
        if counter <= base:
            continue
        if run and counter == run[1] + 1:
            run[1] = counter
        else:
            if run:
                yield run[0], run[1]
            run = [counter, counter]
    if run:
        yield run[0], run[1]
