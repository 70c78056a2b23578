"""`Watch`: one watcher's bounded queue of key changes, read as an async iterator.

The node pushes every `KeyChanged` event of the watched topic and key subtree; the watcher
reads them at its own pace. Memory stays bounded however slow the reader is: changes to a key
already waiting are coalesced (the newer state replaces the older one, so the reader sees each
key's latest state), and when `maxsize` distinct keys are waiting the oldest is dropped and
counted in `dropped`.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict
from collections.abc import Callable
from types import TracebackType

from wmds.core.events import KeyChanged
from wmds.core.ids import key_in_subtree

WATCH_MAXSIZE = 10_000  # distinct keys waiting per watcher


class Watch:
    """``async for change in watch`` yields `KeyChanged` events until the watch is closed.

    Use as ``async with topic.watch("/pois") as changes: async for change in changes: ...``,
    or call `close()`. When the node stops, the changes still waiting are yielded, then the
    iteration ends.
    """

    def __init__(
        self,
        topic: str,
        prefix: str,
        *,
        maxsize: int = WATCH_MAXSIZE,
        on_close: Callable[[Watch], None] | None = None,
    ) -> None:
        if maxsize < 1:
            raise ValueError("a watch holds at least one change")
        self.topic = topic
        self.prefix = prefix
        self.maxsize = maxsize
        self.dropped = 0  # changes lost because `maxsize` keys were waiting
        self.coalesced = 0  # changes replaced by a newer one of the same key
        # An OrderedDict, not a dict: taking the oldest of a dict whose front was popped many
        # times scans the freed slots (measured: 3.5 us a change with 20000 waiting).
        self._pending: OrderedDict[str, KeyChanged] = OrderedDict()
        self._ready = asyncio.Event()
        self._closed = False
        self._on_close = on_close

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        """Changes waiting to be read."""
        return len(self._pending)

    def matches(self, event: KeyChanged) -> bool:
        return event.topic == self.topic and key_in_subtree(event.key, self.prefix)

    def push(self, event: KeyChanged) -> None:
        """Queue a change (called by the node; never blocks)."""
        if self._closed:
            return
        pending = self._pending
        if event.key in pending:
            pending.move_to_end(event.key)  # the newest change goes last
            self.coalesced += 1
        elif len(pending) >= self.maxsize:
            pending.popitem(last=False)
            self.dropped += 1
        pending[event.key] = event
        self._ready.set()

    def get_nowait(self) -> KeyChanged | None:
        """The oldest waiting change, or None."""
        if not self._pending:
            return None
        _, event = self._pending.popitem(last=False)
        if not self._pending and not self._closed:
            self._ready.clear()
        return event

    def close(self) -> None:
        """Stop watching now; changes still waiting are discarded."""
        self._pending.clear()
        self._finish()

    def _finish(self) -> None:
        """End the iteration once the waiting changes are read (the node stopped)."""
        if not self._closed:
            self._closed = True
            self._ready.set()
            if self._on_close is not None:
                self._on_close(self)

    def __aiter__(self) -> Watch:
        return self

    async def __anext__(self) -> KeyChanged:
        while True:
            event = self.get_nowait()
            if event is not None:
                return event
            if self._closed:
                raise StopAsyncIteration
            await self._ready.wait()

    async def aclose(self) -> None:
        self.close()

    async def __aenter__(self) -> Watch:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"{len(self._pending)} waiting"
        return f"Watch({self.topic!r}, {self.prefix!r}, {state})"
