"""The watch streams under load, over real HTTP (uvicorn on 127.0.0.1): the cap of open streams,
one serialisation shared by every stream, large values as notices (and `RestStore`'s GET of
them), readers that fall behind closed with a final event (and `RestStore` reconnecting), and
the server's connection guard against half-open connections (slowloris).

Unread streams are raw sockets that send their request and never read (a small receive
buffer, so the server's send blocks soon).
"""

from __future__ import annotations

import asyncio
import errno
import json
import logging
import os
import socket
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.api.conftest import AUTH, TOKEN, ServedNode
from tests.helpers import eventually
from wmds.aio import Node
from wmds.api import RestServer, create_app
from wmds.api.client import RestStore
from wmds.api.watches import WATCH_STREAMS_MAX, WatchHub

API = "/api/v1"
ITEM = f"{API}/topics/team/items"
MiB = 1024 * 1024


def rss_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


async def unread_watch(url: str, path: str = f"{API}/topics/team/watch") -> socket.socket:
    """A connection that asks for a watch stream and never reads it (4 KiB receive buffer)."""
    host, port = url.removeprefix("http://").rsplit(":", 1)
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.setblocking(False)
    loop = asyncio.get_running_loop()
    await loop.sock_connect(sock, (host, int(port)))
    request = f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nAuthorization: Bearer {TOKEN}\r\n\r\n"
    await loop.sock_sendall(sock, request.encode())
    return sock


async def read_all(sock: socket.socket, timeout: float = 20.0) -> bytes:
    """Everything the server sends until it ends the response (or closes the connection)."""
    loop = asyncio.get_running_loop()
    chunks = []
    deadline = loop.time() + timeout
    while loop.time() < deadline:
        try:
            chunk = await asyncio.wait_for(loop.sock_recv(sock, 1 << 20), deadline - loop.time())
        except (ConnectionResetError, TimeoutError):
            break
        if not chunk:
            break
        chunks.append(chunk)
        if b"".join(chunks[-2:]).endswith(b"\r\n0\r\n\r\n"):  # the last chunk
            break
    return b"".join(chunks)


def hub_of(server: RestServer) -> WatchHub:
    hub = server.app.state.watches
    assert isinstance(hub, WatchHub)
    return hub


@pytest.fixture
async def sockets() -> AsyncIterator[list[socket.socket]]:
    opened: list[socket.socket] = []
    yield opened
    for sock in opened:
        sock.close()


# -- the cap ------------------------------------------------------------------------------------


async def test_a_node_serves_at_most_64_watch_streams(
    served: RestServer, http: httpx.AsyncClient, sockets: list[socket.socket]
) -> None:
    hub = hub_of(served)
    assert WATCH_STREAMS_MAX == 64
    for _ in range(WATCH_STREAMS_MAX):
        sockets.append(await unread_watch(served.url))
    await eventually(lambda: len(hub.streams) == WATCH_STREAMS_MAX, what="64 streams open")
    refused = await http.get(f"{API}/topics/team/watch")
    assert refused.status_code == 429, refused.text
    assert list(refused.json()) == ["error"] and "64 watch streams" in refused.json()["error"]
    assert (await http.get(f"{API}/topics")).status_code == 200  # the rest still works
    sockets.pop().close()
    await eventually(lambda: len(hub.streams) == WATCH_STREAMS_MAX - 1, what="one closed")
    async with http.stream("GET", f"{API}/topics/team/watch") as again:
        assert again.status_code == 200


# -- one serialisation, large values --------------------------------------------------------------


@pytest.fixture
async def roomy(node: Node) -> AsyncIterator[RestServer]:
    """A server that serves 128 watch streams (the probe opens 100)."""
    async with RestServer(create_app(node, token=TOKEN, watch_streams_max=128)) as server:
        yield server


async def test_100_unread_watches_and_a_3_mib_put_stay_small_and_fast(
    roomy: RestServer, node: Node, sockets: list[socket.socket]
) -> None:
    """Issue 12's probe: it took 2.18 GB and 17.5 s (each stream serialised the change, with
    its value twice); now one small notice is shared by every stream."""
    served = roomy
    http = httpx.AsyncClient(base_url=served.url, headers=AUTH, timeout=30)
    hub = hub_of(served)
    for _ in range(100):
        sockets.append(await unread_watch(served.url))
    await eventually(lambda: len(hub.streams) == 100, what="100 streams open")
    node.topic("team").put("/warm", {"v": 1})  # every stream has started sending
    await eventually(lambda: all(s.sent for s in hub.streams), what="the streams send")
    serialised = hub.serialised
    before = rss_bytes()
    started = time.monotonic()
    raw = os.urandom(3 * MiB)
    put = await http.put(f"{ITEM}/big", json={"jpeg": {"$bytes": _b64(raw)}})
    assert put.status_code == 200, put.text
    await eventually(lambda: all(s.sent >= 2 for s in hub.streams), timeout=30, what="sent")
    assert (await http.get(f"{API}/topics")).status_code == 200
    elapsed = time.monotonic() - started
    growth = rss_bytes() - before
    assert hub.serialised == serialised + 1  # once, for the 100 streams
    assert hub.omitted >= 1
    assert elapsed < 5.0, f"{elapsed:.1f} s"  # generous: 17.5 s before, ~0.1 s now
    assert growth < 200 * MiB, f"{growth / MiB:.0f} MiB"  # generous: 2.18 GB before
    await http.aclose()
    notice = (await read_all_events(sockets[0], 2))[-1]
    assert notice["key"] == "/big" and notice["value_omitted"] is True
    assert notice["value"] is None and notice["siblings"][0]["value"] is None
    assert notice["dot"] == f"{node.node_id}:2" and notice["context"]


def _b64(raw: bytes) -> str:
    import base64

    return base64.b64encode(raw).decode("ascii")


async def read_all_events(sock: socket.socket, count: int) -> list[dict[str, Any]]:
    """The first `count` `data:` events of a raw stream (read now)."""
    loop = asyncio.get_running_loop()
    buffer = b""
    events: list[dict[str, Any]] = []
    while len(events) < count:
        chunk = await asyncio.wait_for(loop.sock_recv(sock, 1 << 16), 10)
        assert chunk, "the stream ended"
        buffer += chunk
        events = [
            json.loads(line[len(b"data: ") :])
            for line in buffer.split(b"\n")
            if line.startswith(b"data: ")
        ]
    return events


async def test_a_large_value_comes_as_a_notice_and_a_small_one_whole(
    served: RestServer, http: httpx.AsyncClient, node: Node
) -> None:
    events: asyncio.Queue[dict[str, Any]] = asyncio.Queue()

    async def read(response: httpx.Response) -> None:
        async for line in response.aiter_lines():
            if line.startswith("data: "):
                await events.put(json.loads(line[len("data: ") :]))

    async with http.stream("GET", f"{API}/topics/team/watch", params={"prefix": "/v"}) as stream:
        reader = asyncio.ensure_future(read(stream))
        try:
            await eventually(lambda: hub_of(served).streams, what="the stream is open")
            node.topic("team").put("/v/small", {"s": "x" * 1000})
            small = await asyncio.wait_for(events.get(), 5)
            assert small["value_omitted"] is False and small["value"] == {"s": "x" * 1000}
            node.topic("team").put("/v/large", {"raw": b"\x07" * (100 * 1024)})
            large = await asyncio.wait_for(events.get(), 5)
            assert large["key"] == "/v/large" and large["value_omitted"] is True
            assert large["value"] is None and large["deleted"] is False
            assert large["siblings"] == [
                {"value": None, "dot": large["dot"], "tombstone": False, "writer": large["writer"]}
            ]
            got = (await http.get(f"{ITEM}/v/large")).json()
            assert got["dot"] == large["dot"] and got["context"] == large["context"]
            node.topic("team").put("/v/text", {"s": "\u0001" * 20000})  # 6 bytes each in JSON
            assert (await asyncio.wait_for(events.get(), 5))["value_omitted"] is True
        finally:
            reader.cancel()
    schema = (await http.get("/openapi.json")).json()["components"]["schemas"]["WatchEvent"]
    assert "value_omitted" in schema["required"]


# -- slow readers -------------------------------------------------------------------------------


@pytest.fixture
async def strict(node: Node) -> AsyncIterator[RestServer]:
    """A server whose streams close when 16 changes wait for them (and wait 30 s for the
    final event to be read)."""
    app = create_app(node, token=TOKEN, watch_pending_max=16, close_grace=30.0)
    async with RestServer(app, "127.0.0.1", 0) as server:
        yield server


async def fill(node: Node, hub: WatchHub, reason: str = "slow", limit: int = 600) -> int:
    """Write distinct keys (60 KiB each: under the notice limit) until a stream is closed."""
    for i in range(limit):
        node.topic("team").put(f"/fill/k{i}", {"pad": "p" * (60 * 1024)})
        await asyncio.sleep(0)
        if hub.closed[reason]:
            return i + 1
    raise AssertionError(f"no stream closed after {limit} writes: {hub.status()}")


async def test_a_reader_that_falls_behind_is_closed_with_a_final_event(
    strict: RestServer, node: Node, sockets: list[socket.socket]
) -> None:
    hub = hub_of(strict)
    sockets.append(await unread_watch(strict.url))
    await eventually(lambda: hub.streams, what="the stream is open")
    await fill(node, hub)
    assert not next(iter(hub.streams)).pending  # what waited for it is dropped at once
    data = await read_all(sockets[0])  # the reader wakes up and reads to the end
    assert b"event: closed\ndata: " in data, data[-300:]
    final = json.loads(data.rsplit(b"event: closed\ndata: ", 1)[1].split(b"\n", 1)[0])
    assert final == {"closed": "the client read too slowly: 17 changes pending"}
    await eventually(lambda: not hub.streams, what="the stream is released")
    assert hub.status()["watch_streams_closed"] == {"slow": 1}


async def test_a_reader_that_never_reads_is_dropped_after_the_grace(
    node: Node, sockets: list[socket.socket]
) -> None:
    app = create_app(node, token=TOKEN, watch_pending_max=16, close_grace=0.3)
    async with RestServer(app, "127.0.0.1", 0) as server:
        hub = hub_of(server)
        sockets.append(await unread_watch(server.url))
        await eventually(lambda: hub.streams, what="the stream is open")
        await fill(node, hub)
        await eventually(lambda: not hub.streams, what="the stream is dropped")
        await eventually(lambda: server.stats is not None and server.stats.connections == 0)
        async with (
            httpx.AsyncClient(base_url=server.url, headers=AUTH) as http,
            http.stream("GET", f"{API}/topics/team/watch") as again,
        ):
            assert again.status_code == 200  # its slot is free again


# -- RestStore: notices and closed streams ------------------------------------------------------


@pytest.fixture
def threaded(tmp_path: Path) -> Iterator[ServedNode]:
    """A node served from a thread of its own (a `RestStore` blocks the test's loop)."""
    served = ServedNode(tmp_path / "node", watch_pending_max=8).start()
    yield served
    served.stop()


async def test_rest_store_watch_gets_a_large_value_whole(threaded: ServedNode) -> None:
    value = {"image": os.urandom(200 * 1024), "label": "big"}
    with RestStore(threaded.url, token=TOKEN) as store:
        watch = store.topic("team").watch("/img")
        assert await watch.wait_connected(10)
        record = await asyncio.to_thread(store.topic("team").put, "/img/a", value)
        change = await asyncio.wait_for(anext(watch), 10)
        assert change.key == "/img/a" and change.entry is not None
        assert change.entry.value == value and change.entry.winner.dot == record.dot
        assert threaded.app.state.watches.omitted >= 1  # it did come as a notice
        watch.close()


async def test_rest_store_watch_reconnects_and_catches_up_when_it_reads_too_slowly(
    threaded: ServedNode, caplog: pytest.LogCaptureFixture
) -> None:
    with RestStore(threaded.url, token=TOKEN, backoff=(0.05, 0.2)) as store:
        watch = store.topic("team").watch("/slow")
        assert await watch.wait_connected(10)
        hub = threaded.app.state.watches

        def write_while_the_reader_sleeps() -> int:
            # Runs in the node's loop while this test's loop (the watch's reader) waits.
            async def writes() -> int:
                assert threaded.node is not None
                for i in range(2000):
                    threaded.node.topic("team").put(f"/slow/k{i:04}", {"pad": "p" * 60000})
                    await asyncio.sleep(0)
                    if hub.closed["slow"]:
                        return i + 1
                return -1

            return asyncio.run_coroutine_threadsafe(writes(), threaded._loop).result(120)  # type: ignore[arg-type]

        written = write_while_the_reader_sleeps()  # blocks this loop: the reader falls behind
        assert written > 0, hub.status()
        seen: set[str] = set()
        deadline = time.monotonic() + 60
        while len(seen) < written and time.monotonic() < deadline:
            change = await asyncio.wait_for(anext(watch), 30)
            if change.entry is not None and change.entry.value == {"pad": "p" * 60000}:
                seen.add(change.key)
        assert len(seen) == written  # everything written, through the stream or the catch-up
        assert watch.reconnects >= 1 and "read too slowly" in watch.last_error
        watch.close()
    messages = [record.getMessage() for record in caplog.records]
    assert any("the node closed the stream: the client read too slowly" in m for m in messages)


# -- connections ----------------------------------------------------------------------------------


async def half_open(url: str, count: int) -> list[socket.socket]:
    """`count` connections that send part of a request line and never finish it."""
    host, port = url.removeprefix("http://").rsplit(":", 1)
    loop = asyncio.get_running_loop()
    opened = []
    for _ in range(count):
        sock = socket.socket()
        sock.setblocking(False)
        await loop.sock_connect(sock, (host, int(port)))
        await loop.sock_sendall(sock, b"GET /api/v1/topics HT")
        opened.append(sock)
    return opened


def closed_by_peer(sock: socket.socket) -> bool:
    try:
        return sock.recv(1) == b""
    except BlockingIOError:
        return False
    except ConnectionResetError:
        return True


async def test_half_open_connections_are_shed_and_timed_out(
    node: Node, sockets: list[socket.socket]
) -> None:
    """Slowloris: the oldest unfinished connections make room for new ones, a GET is answered
    at once, and connections that never finish their request head are closed."""
    app = create_app(node, token=TOKEN)
    async with RestServer(app, "127.0.0.1", 0, connections_max=50, header_timeout=1.0) as server:
        stats = server.stats
        assert stats is not None
        sockets.extend(await half_open(server.url, 120))
        await eventually(lambda: stats.shed.count >= 70, what="shed")
        started = time.monotonic()
        async with httpx.AsyncClient(base_url=server.url, headers=AUTH, timeout=5) as http:
            assert (await http.get(f"{API}/topics")).status_code == 200
            assert time.monotonic() - started < 1.0
        assert stats.connections <= 50
        # The oldest were shed. A transport closes its socket on the loop's next turn after
        # the server counts it gone, so the client sees each close a moment later.
        oldest = sockets[:70]
        await eventually(lambda: all(closed_by_peer(s) for s in oldest), timeout=5, what="shed")
        await eventually(lambda: stats.connections == 0, timeout=5, what="all timed out")
        assert stats.header_timeouts >= 49
        await eventually(lambda: all(closed_by_peer(s) for s in sockets), timeout=5, what="closed")
        info = await _node_info(server.url)
        assert info["rest"]["connections_shed"] >= 70 and info["rest"]["header_timeouts"] >= 49


async def _node_info(url: str) -> dict[str, Any]:
    async with httpx.AsyncClient(base_url=url, headers=AUTH, timeout=5) as http:
        info: dict[str, Any] = (await http.get(f"{API}/node")).json()
        return info


async def test_an_idle_keep_alive_connection_is_closed(node: Node) -> None:
    app = create_app(node, token=TOKEN)
    async with RestServer(app, "127.0.0.1", 0, keepalive_idle=1) as server:
        stats = server.stats
        assert stats is not None
        async with httpx.AsyncClient(base_url=server.url, headers=AUTH, timeout=5) as http:
            assert (await http.get(f"{API}/topics")).status_code == 200
            assert stats.connections == 1
            await eventually(lambda: stats.connections == 0, timeout=4, what="closed when idle")


async def test_accept_errors_are_counted_and_logged_at_most_once_a_second(
    node: Node, caplog: pytest.LogCaptureFixture
) -> None:
    """What asyncio reports when accept() runs out of descriptors: once per attempt, with a
    traceback each (thousands a second under slowloris before)."""
    caplog.set_level(logging.WARNING, logger="wmds.api")
    loop = asyncio.get_running_loop()
    seen: list[dict[str, Any]] = []
    loop.set_exception_handler(lambda _, context: seen.append(context))
    try:
        async with RestServer(create_app(node, token=TOKEN), "127.0.0.1", 0) as server:
            assert server.stats is not None
            error = OSError(errno.EMFILE, "Too many open files")
            for _ in range(2000):
                loop.call_exception_handler(
                    {"message": "socket.accept() out of system resource", "exception": error}
                )
            loop.call_exception_handler({"message": "something else"})
            assert server.stats.accept.count == 2000
            info = await _node_info(server.url)
            assert info["rest"]["accept_errors"] == 2000
        assert [context["message"] for context in seen] == ["something else"]  # passed on
        lines = [r.getMessage() for r in caplog.records if "cannot accept" in r.getMessage()]
        assert len(lines) == 1 and "Too many open files" in lines[0], lines
        assert all(record.exc_info is None for record in caplog.records)
        assert loop.get_exception_handler() is not None  # ours is gone, the test's is back
        loop.call_exception_handler({"message": "after"})
        assert seen[-1]["message"] == "after"
    finally:
        loop.set_exception_handler(None)
