"""What the world model services need of a data store: `WorldStore` and `TopicStore` protocols.

A live `wmds.aio.Node` satisfies them (``node.topic(name)`` gives a `TopicHandle`); so can a
client of a node's REST API. Services are written against these protocols only, so robots and
consoles use the same services whether they embed a node or attach to one.

Reads and writes act on the local store; `watch(prefix)` yields `KeyChanged` events (``key``,
``entry`` with the winner and siblings, ``local``) as an async iterator with ``close()``.

A read-modify-write hands the `context` of the entry it read back to `put` or `delete`: the
write then supersedes exactly the versions that read returned, and a version written
meanwhile stays as a sibling (a conflict to show, never a lost edit). Without a context the
write is blind and supersedes every version the node holds: only for values that depend on
nothing read (a position, a status, a new key).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Protocol

from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.core.record import Entry, Record
from wmds.core.vclock import VersionVector


class ChangeStream(Protocol):
    """An async iterator of changes that can be closed (a `wmds.aio.Watch`)."""

    def __aiter__(self) -> AsyncIterator[KeyChanged]: ...

    async def __anext__(self) -> KeyChanged: ...

    def close(self) -> None: ...


class TopicStore(Protocol):
    """One topic of the local store."""

    name: str

    def put(self, key: str, value: Value, context: VersionVector | None = None) -> Record: ...

    def delete(self, key: str, context: VersionVector | None = None) -> Record | None: ...

    def get(self, key: str) -> Entry | None:
        """Every version held, winner first, with the `context` of this read."""
        ...

    def keys(self, prefix: str = "/") -> list[str]: ...

    def watch(self, prefix: str = "/") -> ChangeStream: ...


class WorldStore(Protocol):
    """A node's local store: its identity and its topics."""

    @property
    def node_id(self) -> str: ...

    @property
    def name(self) -> str: ...

    @property
    def role(self) -> str: ...

    def topic(self, name: str) -> TopicStore: ...

    def subscribe(self, topic: str) -> None: ...

    def unsubscribe(self, topic: str) -> None: ...
