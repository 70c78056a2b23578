"""Fixtures of the REST API tests: real nodes on a private multicast group and port per test,
and the app over a node (through `httpx.ASGITransport`, or served by uvicorn on 127.0.0.1),
with the token `TOKEN` (requests send `AUTH`)."""

from __future__ import annotations

import asyncio
import random
import threading
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from wmds.aio import Node, NodeConfig
from wmds.api import RestServer, create_app
from wmds.api.auth import auth_headers, new_token

TOKEN = new_token()
AUTH = auth_headers(TOKEN)  # the header every request of these tests sends


@dataclass(frozen=True)
class Net:
    group: str
    port: int


def random_net() -> Net:
    """A multicast group and port of one test only, so parallel runs never cross."""
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    return Net(group, 40000 + random.randrange(20000))


@pytest.fixture
def net() -> Net:
    return random_net()


def node_config(net: Net, data_dir: Path, name: str, **kw: Any) -> NodeConfig:
    kw.setdefault("beacon_interval", 0.2)
    kw.setdefault("replica_options", {"request_jitter": 0.05, "request_min_interval": 0.2})
    return NodeConfig(name=name, data_dir=data_dir, group=net.group, port=net.port, **kw)


MakeNode = Callable[..., Awaitable[Node]]


@pytest.fixture
async def make_node(tmp_path: Path, net: Net) -> AsyncIterator[MakeNode]:
    """``node = await make_node("alpha", topics=frozenset({"team"}))``: started, on `net`."""
    nodes: list[Node] = []

    async def make(name: str, **kw: Any) -> Node:
        node = Node(node_config(net, tmp_path / name, name, **kw))
        await node.start()
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        await node.stop()


@pytest.fixture
async def node(make_node: MakeNode) -> Node:
    """One node holding topics 'team' and 'pois' only."""
    return await make_node("alpha", topics=frozenset({"team", "pois"}))


@pytest.fixture
async def client(node: Node) -> AsyncIterator[httpx.AsyncClient]:
    """Requests to the app over `node`, in the test's own event loop (no socket)."""
    transport = httpx.ASGITransport(app=create_app(node, token=TOKEN))
    async with httpx.AsyncClient(
        transport=transport, base_url="http://wmds.test", headers=AUTH
    ) as http:
        yield http


@pytest.fixture
async def served(node: Node) -> AsyncIterator[RestServer]:
    """The app over `node`, served by uvicorn on 127.0.0.1 (a free port), keep-alive 0.2 s."""
    async with RestServer(create_app(node, token=TOKEN, keepalive=0.2), "127.0.0.1", 0) as server:
        yield server


@pytest.fixture
async def http(served: RestServer) -> AsyncIterator[httpx.AsyncClient]:
    """Requests to `served` over HTTP, with the token."""
    async with httpx.AsyncClient(base_url=served.url, timeout=5, headers=AUTH) as client:
        yield client


class ServedNode:
    """A node and its REST server (token `TOKEN`) running in a background thread's event
    loop, for clients that block (schemathesis, a `RestStore` in the test's own loop).
    `call(fn)` runs `fn()` in that loop and returns its result; `app` is the app."""

    def __init__(
        self, data_dir: Path, *, topics: frozenset[str] = frozenset({"team"}), **app_kw: Any
    ):
        self.data_dir = data_dir
        self.topics = topics
        self.app_kw = app_kw
        self.url = ""
        self.app: Any = None
        self.node: Node | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="served-node", daemon=True)

    def start(self, setup: Callable[[Node], None] | None = None) -> ServedNode:
        self._setup = setup
        self._thread.start()
        if not self._ready.wait(15):
            raise RuntimeError("the node did not start within 15 s")
        if self._error is not None:
            raise self._error
        return self

    def call(self, fn: Callable[[], Any], timeout: float = 30.0) -> Any:
        """`fn()` in the node's loop (the caller's thread waits, whatever loop it runs)."""
        assert self._loop is not None

        async def run() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout)

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(15)

    def _main(self) -> None:
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            config = node_config(random_net(), self.data_dir, "served", topics=self.topics)
            async with Node(config) as node:
                self.node = node
                if self._setup is not None:
                    self._setup(node)
                self.app = create_app(node, token=TOKEN, **self.app_kw)
                async with RestServer(self.app, "127.0.0.1", 0) as server:
                    self.url = server.url
                    self._ready.set()
                    await self._stop.wait()
        except BaseException as exc:
            self._error = exc
            self._ready.set()
