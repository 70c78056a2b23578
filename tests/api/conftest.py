"""Fixtures of the REST API tests: real nodes on a private multicast group and port per test,
and the app over a node (through `httpx.ASGITransport`, or served by uvicorn on 127.0.0.1)."""

from __future__ import annotations

import random
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from wmds.aio import Node, NodeConfig
from wmds.api import RestServer, create_app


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
    transport = httpx.ASGITransport(app=create_app(node))
    async with httpx.AsyncClient(transport=transport, base_url="http://wmds.test") as http:
        yield http


@pytest.fixture
async def served(node: Node) -> AsyncIterator[RestServer]:
    """The app over `node`, served by uvicorn on 127.0.0.1 (a free port), keep-alive 0.2 s."""
    async with RestServer(create_app(node, keepalive=0.2), "127.0.0.1", 0) as server:
        yield server
