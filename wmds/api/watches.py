"""The watch streams of the REST API: one node watch per topic, fanned out to every stream.

`WatchHub` owns every open stream (`EventQueue`) of one app. For each topic watched it holds
one `wmds.aio.Watch` of the whole topic (a `TopicFeed`), read by one task: each change is
serialised **once** into its server-sent-event bytes, and the same bytes object is queued on
every stream whose prefix holds the key. So 100 streams cost one serialisation and one copy
of the event, whatever the value's size.

Bounds:

* at most `WATCH_STREAMS_MAX` streams per app (`TooManyStreams`: the route answers 429);
* values that encode to more than `VALUE_INLINE_MAX` bytes (every version's, counted
  once) are not sent: the event is a notice (``"value_omitted": true``, the dot, siblings'
  dots and the context; values null) and the client GETs the item;
* each stream's queue coalesces per key (the newest change of a key replaces the one not yet
  sent) and is bounded (`STREAM_PENDING_MAX` keys, `STREAM_BYTES_MAX` bytes): a client that
  falls further behind is closed with a final ``event: closed`` whose data says why
  (``{"closed": "the client read too slowly: N changes pending"}``), and the changes waiting
  for it are dropped at once. A client that does not take even that final event within
  `CLOSE_GRACE_S` has its connection aborted. The node stopping, and a topic's feed losing
  changes (its own bounded queue overflowed), close the streams the same way.

`stream_events` is the ASGI body of one stream (the route wraps it in a response).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections import Counter, OrderedDict
from collections.abc import Awaitable, Callable
from typing import Any

from wmds.aio import Node, Watch
from wmds.api.convert import Writers, change_json, encoded_size_over, unknown_writer
from wmds.api.paths import VALUE_INLINE_MAX
from wmds.core.events import KeyChanged
from wmds.core.ids import key_in_subtree

log = logging.getLogger("wmds.api")

WATCH_STREAMS_MAX = 64  # open watch streams per node
STREAM_PENDING_MAX = 4096  # distinct keys waiting for one stream before it is closed
STREAM_BYTES_MAX = 8 * 1024 * 1024  # bytes waiting for one stream before it is closed
CLOSE_GRACE_S = 5.0  # s a closed stream's client has to take the final event
FEED_MAXSIZE = 65536  # keys the node may queue for one topic's feed between two reads

SLOW = "slow"
LOST = "lost"
STOPPING = "stopping"


class TooManyStreams(Exception):
    """The node serves `WATCH_STREAMS_MAX` watch streams already (one line)."""


def encode_event(
    change: KeyChanged, inline_max: int = VALUE_INLINE_MAX, writers: Writers = unknown_writer
) -> tuple[bytes, bool]:
    """The SSE bytes of a change (``data: JSON`` and a blank line), and whether its values
    were left out because they (every version's, counted once) encode to more than
    `inline_max` bytes. A quick walk decides for large values without encoding them."""
    entry = change.entry
    values = [v.value for v in entry.versions if v.value is not None] if entry is not None else []
    omit = encoded_size_over(values, inline_max)
    body = change_json(change, omit_values=omit, writers=writers)
    if not omit and values:
        size = len(json.dumps([sibling["value"] for sibling in body["siblings"]]))
        if size > inline_max:
            omit = True
            body = change_json(change, omit_values=True, writers=writers)
    text = json.dumps(body, separators=(",", ":"))
    return b"data: " + text.encode("utf-8") + b"\n\n", omit


def closed_event(message: str) -> bytes:
    """The final event of a stream the node closes: ``event: closed`` and why."""
    return b"event: closed\ndata: " + json.dumps({"closed": message}).encode("utf-8") + b"\n\n"


class EventQueue:
    """The events waiting for one stream, coalesced per key; closed with a reason."""

    def __init__(
        self, hub: WatchHub, topic: str, prefix: str, *, pending_max: int, bytes_max: int
    ) -> None:
        self.hub = hub
        self.topic = topic
        self.prefix = prefix
        self.pending_max = pending_max
        self.bytes_max = bytes_max
        self.pending: OrderedDict[str, bytes] = OrderedDict()
        self.size = 0
        self.closed: str | None = None  # why the node closed the stream (the final event)
        self.ready = asyncio.Event()  # something to send (events, or the final one)
        self.closed_signal = asyncio.Event()  # set once `closed` is
        self.sent = 0

    def push(self, key: str, data: bytes) -> None:
        if self.closed is not None:
            return
        old = self.pending.pop(key, None)
        if old is not None:
            self.size -= len(old)
        self.pending[key] = data
        self.size += len(data)
        if len(self.pending) > self.pending_max or self.size > self.bytes_max:
            self.close(f"the client read too slowly: {len(self.pending)} changes pending", SLOW)
        self.ready.set()

    def take(self) -> list[bytes]:
        """Every event waiting, oldest first (the queue is then empty)."""
        events = list(self.pending.values())
        self.pending.clear()
        self.size = 0
        self.ready.clear()
        return events

    def close(self, message: str, reason: str) -> None:
        """Close the stream: drop what waits, and send `message` as its final event."""
        if self.closed is not None:
            return
        self.closed = message
        self.pending.clear()
        self.size = 0
        self.hub.closed[reason] += 1
        self.ready.set()
        self.closed_signal.set()


class TopicFeed:
    """One node watch of a whole topic, read by one task that serialises each change once and
    queues it on every stream whose prefix holds its key."""

    def __init__(self, hub: WatchHub, topic: str, watch: Watch) -> None:
        self.hub = hub
        self.topic = topic
        self.watch = watch
        self.streams: set[EventQueue] = set()
        self.task = asyncio.create_task(self._run(), name=f"wmds-rest-feed {topic}")

    async def _run(self) -> None:
        watch = self.watch
        dropped = watch.dropped
        try:
            while True:
                change: KeyChanged | None = await anext(watch)
                while change is not None:
                    try:
                        self._deliver(change)
                    except Exception:  # a bug: the other changes must still go out
                        log.exception("cannot send the change of %s %s", self.topic, change.key)
                    change = watch.get_nowait()
                if watch.dropped != dropped:
                    lost = watch.dropped - dropped
                    dropped = watch.dropped
                    for stream in list(self.streams):
                        stream.close(f"the node was too busy: {lost} changes were lost", LOST)
        except StopAsyncIteration:  # the node stopped
            for stream in list(self.streams):
                stream.close("the node is stopping", STOPPING)

    def _deliver(self, change: KeyChanged) -> None:
        streams = [s for s in self.streams if key_in_subtree(change.key, s.prefix)]
        if not streams:
            return
        data, omitted = self.hub.encode(change)
        self.hub.serialised += 1
        self.hub.omitted += omitted
        for stream in streams:
            stream.push(change.key, data)

    def close(self) -> None:
        self.watch.close()
        self.task.cancel()


class WatchHub:
    """Every watch stream of one app (see the module's text)."""

    def __init__(
        self,
        node: Node,
        *,
        streams_max: int = WATCH_STREAMS_MAX,
        pending_max: int = STREAM_PENDING_MAX,
        bytes_max: int = STREAM_BYTES_MAX,
        inline_max: int = VALUE_INLINE_MAX,
        close_grace: float = CLOSE_GRACE_S,
        writers: Writers = unknown_writer,
    ) -> None:
        self.node = node
        self.writers = writers
        self.streams_max = streams_max
        self.pending_max = pending_max
        self.bytes_max = bytes_max
        self.inline_max = inline_max
        self.close_grace = close_grace
        self.feeds: dict[str, TopicFeed] = {}
        self.streams: set[EventQueue] = set()
        self.closed: Counter[str] = Counter()  # streams the node closed, by reason
        self.serialised = 0  # changes serialised (once each, whatever the streams)
        self.omitted = 0  # events sent as notices without their values
        self.stopping = False
        # Set by `wmds.api.server.RestServer`: abort the connection of a request (its scope).
        self.abort_connection: Callable[[dict[str, Any]], bool] | None = None

    def encode(self, change: KeyChanged) -> tuple[bytes, bool]:
        return encode_event(change, self.inline_max, self.writers)

    def open(self, topic: str, prefix: str) -> EventQueue:
        """A new stream of `topic`'s keys under `prefix` (`TooManyStreams` past the cap; the
        node's own errors for a topic not held)."""
        if self.stopping:
            raise TooManyStreams("the node is stopping: it opens no watch stream")
        if len(self.streams) >= self.streams_max:
            raise TooManyStreams(
                f"this node serves {self.streams_max} watch streams already (the most it"
                " serves): close one, or share one stream between several readers"
            )
        feed = self.feeds.get(topic)
        if feed is None:
            watch = self.node.topic(topic).watch("/", maxsize=FEED_MAXSIZE)
            feed = self.feeds[topic] = TopicFeed(self, topic, watch)
        stream = EventQueue(
            self, topic, prefix, pending_max=self.pending_max, bytes_max=self.bytes_max
        )
        feed.streams.add(stream)
        self.streams.add(stream)
        return stream

    def release(self, stream: EventQueue) -> None:
        """The stream ended; its topic's feed stops with its last stream."""
        self.streams.discard(stream)
        feed = self.feeds.get(stream.topic)
        if feed is None:
            return
        feed.streams.discard(stream)
        if not feed.streams:
            del self.feeds[stream.topic]
            feed.close()

    def close_all(self, message: str = "the node is stopping") -> None:
        """Close every stream (each sends `message` as its final event); open no more."""
        self.stopping = True
        for stream in list(self.streams):
            stream.close(message, STOPPING)

    def status(self) -> dict[str, Any]:
        return {
            "watch_streams": len(self.streams),
            "watch_streams_max": self.streams_max,
            "watch_events_serialised": self.serialised,
            "watch_events_omitted": self.omitted,
            "watch_streams_closed": dict(self.closed),
        }


Send = Callable[[dict[str, Any]], Awaitable[None]]
Receive = Callable[[], Awaitable[dict[str, Any]]]


async def stream_events(
    hub: WatchHub,
    stream: EventQueue,
    scope: dict[str, Any],
    receive: Receive,
    send: Send,
    *,
    headers: list[tuple[bytes, bytes]],
    keepalive: float,
) -> None:
    """Serve one watch stream (ASGI): a first comment, then the events, keep-alive comments
    while idle, and the final ``closed`` event if the node closes it."""

    async def write() -> None:
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        await send({"type": "http.response.body", "body": b": watching\n\n", "more_body": True})
        while True:
            if stream.closed is None and not stream.pending:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stream.ready.wait(), keepalive)
            if stream.closed is not None:
                final = closed_event(stream.closed)
                await send({"type": "http.response.body", "body": final, "more_body": False})
                return
            events = stream.take()
            if not events:
                events = [b": keep-alive\n\n"]
            for data in events:
                await send({"type": "http.response.body", "body": data, "more_body": True})
                stream.sent += 1

    async def listen() -> None:
        while (await receive())["type"] != "http.disconnect":
            pass

    writer = asyncio.ensure_future(write())
    listener = asyncio.ensure_future(listen())
    closed = asyncio.ensure_future(stream.closed_signal.wait())
    try:
        done, _ = await asyncio.wait(
            {writer, listener, closed}, return_when=asyncio.FIRST_COMPLETED
        )
        if closed in done and not writer.done() and not listener.done():
            # Closed by the node: the client has `close_grace` s to take the final event.
            await asyncio.wait(
                {writer, listener}, timeout=hub.close_grace, return_when=asyncio.FIRST_COMPLETED
            )
        if writer.done() and not writer.cancelled():
            writer.result()  # a failure of the writer is the server's to log
    finally:
        if not writer.done() and not listener.done():
            # Closed and not read: drop the connection rather than wait on its buffer.
            abort = hub.abort_connection
            if abort is not None:
                abort(scope)
        for task in (writer, listener, closed):
            task.cancel()
        await asyncio.gather(writer, listener, closed, return_exceptions=True)
        hub.release(stream)
