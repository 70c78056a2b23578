"""The sans-IO replication core of the WMDS: stdlib and msgpack only, `now` is an argument.

The public names are re-exported here; see docs/replication.md for how they fit together.
"""

from wmds.core.config import ReplicaConfig
from wmds.core.dot import Dot
from wmds.core.errors import (
    ContextError,
    DecodeError,
    LimitError,
    NotSubscribedError,
    UnauthorizedError,
    ValidationError,
    WmdsError,
)
from wmds.core.events import Event, KeyChanged, PeerJoined, PeerLost, SyncFinished, TopicSubscribed
from wmds.core.knowledge import Knowledge
from wmds.core.record import Entry, Record
from wmds.core.replica import Changes, Replica, ReplicaStats
from wmds.core.store import TopicStore
from wmds.core.vclock import Ordering, VersionVector

__all__ = [
    "Changes",
    "ContextError",
    "DecodeError",
    "Dot",
    "Entry",
    "Event",
    "KeyChanged",
    "Knowledge",
    "LimitError",
    "NotSubscribedError",
    "Ordering",
    "PeerJoined",
    "PeerLost",
    "Record",
    "Replica",
    "ReplicaConfig",
    "ReplicaStats",
    "SyncFinished",
    "TopicStore",
    "TopicSubscribed",
    "UnauthorizedError",
    "ValidationError",
    "VersionVector",
    "WmdsError",
]
