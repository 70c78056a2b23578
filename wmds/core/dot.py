"""`Dot`: the identity of one write event, (origin node id, counter).

Counters are per origin node and per topic, start at 1 and are never reused.
"""

from __future__ import annotations

from typing import NamedTuple


class Dot(NamedTuple):
    node: str
    counter: int

    def __str__(self) -> str:
        return f"{self.node}:{self.counter}"
