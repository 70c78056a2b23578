"""`PacedQueue`: datagrams waiting for the send budget, served by topic priority.

Catch-up answers, fragments and re-sent fragments wait here; level 0 is served first, and
within a level datagrams keep their order. `bytes_ahead(level)` is what a new datagram of that
level would wait behind, which is how a replica decides whether an answer can start soon.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from wmds.core.messages import Address

LEVELS = 5  # 0: alerts and operation state ... 4: snapshots


@dataclass(slots=True)
class Queued:
    data: bytes
    dest: Address | None
    answer: tuple[Address, str] | None  # the catch-up answer this datagram belongs to


class PacedQueue:
    def __init__(self) -> None:
        self._levels: list[deque[Queued]] = [deque() for _ in range(LEVELS)]
        self._bytes = [0] * LEVELS

    def push(self, level: int, item: Queued) -> None:
        level = min(max(level, 0), LEVELS - 1)
        self._levels[level].append(item)
        self._bytes[level] += len(item.data)

    def push_many(self, level: int, items: list[Queued]) -> None:
        level = min(max(level, 0), LEVELS - 1)
        self._levels[level].extend(items)
        self._bytes[level] += sum(len(item.data) for item in items)

    def peek(self) -> Queued | None:
        for queue in self._levels:
            if queue:
                return queue[0]
        return None

    def pop(self) -> Queued:
        for level, queue in enumerate(self._levels):
            if queue:
                item = queue.popleft()
                self._bytes[level] -= len(item.data)
                return item
        raise IndexError("pop from an empty PacedQueue")

    def bytes_ahead(self, level: int) -> int:
        """Bytes queued that a new datagram of `level` would wait behind."""
        return sum(self._bytes[: min(max(level, 0), LEVELS - 1) + 1])

    @property
    def bytes(self) -> int:
        return sum(self._bytes)

    def __len__(self) -> int:
        return sum(len(queue) for queue in self._levels)

    def __bool__(self) -> bool:
        return any(self._levels)
