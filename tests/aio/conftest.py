"""Fixtures of the live node tests: a private multicast group and port per test, a factory
of started nodes (stopped at teardown)."""

from __future__ import annotations

import random
from collections.abc import AsyncIterator, Awaitable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import pytest

from wmds.aio import Node, NodeConfig

# Fast beacons and requests keep the tests short; the protocol is the same.
FAST: dict[str, Any] = {"beacon_interval": 0.2}
FAST_REPLICA: dict[str, Any] = {"request_jitter": 0.05, "request_min_interval": 0.2}


@dataclass(frozen=True)
class Net:
    group: str
    port: int


@pytest.fixture
def net() -> Net:
    """A multicast group and port of this test only, so parallel runs never cross."""
    return Net(f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}", random_port())


def random_port() -> int:
    return 40000 + random.randrange(20000)


class MakeNode(Protocol):
    def __call__(
        self, name: str, *, start: bool = ..., data_dir: Path | None = ..., **kw: Any
    ) -> Awaitable[Node]: ...


def node_config(net: Net, data_dir: Path, name: str, **kw: Any) -> NodeConfig:
    options = {**FAST, **kw}
    options["replica_options"] = {**FAST_REPLICA, **kw.get("replica_options", {})}
    return NodeConfig(name=name, data_dir=data_dir, group=net.group, port=net.port, **options)


@pytest.fixture
async def make_node(tmp_path: Path, net: Net) -> AsyncIterator[MakeNode]:
    """``node = await make_node("alpha", topics=frozenset({"pois"}))``: started, on `net`."""
    nodes: list[Node] = []

    async def make(
        name: str, *, start: bool = True, data_dir: Path | None = None, **kw: Any
    ) -> Node:
        node = Node(node_config(net, data_dir or tmp_path / name, name, **kw))
        nodes.append(node)
        if start:
            await node.start()
        return node

    yield make
    for node in nodes:
        await node.stop()
