"""What the world model services need of a data store: `WorldStore` and `TopicStore` protocols.

A live `wmds.aio.Node` satisfies them (``node.topic(name)`` gives a `TopicHandle`); so can a
client of a node's REST API. Services are written against these protocols only, so robots and
consoles use the same services whether they embed a node or attach to one.

Reads and writes act on the local store; `watch(prefix)` yields `KeyChanged` events (``key``,
``entry`` with the winner and siblings, ``local``) as an async iterator with ``close()``.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Protocol

from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.core.record import Entry, Record


class ChangeStream(Protocol):
    """An async iterator of changes that can be closed (a `wmds.aio.Watch`)."""

    def __aiter__(self) -> AsyncIterator[KeyChanged]: ...

    async def __anext__(self) -> KeyChanged: ...

    def close(self) -> None: ...


class TopicStore(Protocol):
    """One topic of the local store."""

    name: str

    def put(self, key: str, value: Value) -> Record: ...

    def delete(self, key: str) -> Record | None: ...

    def get(self, key: str) -> Entry | None: ...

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
