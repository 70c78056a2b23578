"""The live node layer: a thin asyncio shell around the sans-IO `wmds.core.Replica`.

`sockets` sets up the multicast and unicast sockets (and nothing else); `node` has `Node`,
which owns those sockets, the replica, its SQLite file and one timer, and offers the local
API (topics, watches, subscriptions, peers, counters); `config` has `NodeConfig`::

    async with Node(NodeConfig(name="operator-1", data_dir=Path("data/op1"))) as node:
        pois = node.topic("pois")
        pois.put("/pois/p1", {"label": "door"})
        async for change in pois.watch("/pois"):
            ...
"""

from wmds.aio.config import NodeConfig, new_node_id
from wmds.aio.errors import NodeError, SocketSetupError
from wmds.aio.node import Node, PeerStatus, SyncStatus, TopicHandle
from wmds.aio.sealing import DatagramSealer, PlainSealer, SealerFactory
from wmds.aio.sockets import SocketOptions, open_sockets
from wmds.aio.watch import Watch

__all__ = [
    "DatagramSealer",
    "Node",
    "NodeConfig",
    "NodeError",
    "PeerStatus",
    "PlainSealer",
    "SealerFactory",
    "SocketOptions",
    "SocketSetupError",
    "SyncStatus",
    "TopicHandle",
    "Watch",
    "new_node_id",
    "open_sockets",
]
