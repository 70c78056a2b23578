"""Persistence of a replica's state: records, knowledge, counters and the node id.

The core (`wmds.core`) keeps its state in memory and reports what changed through
`Replica.take_changes()`; this package writes those changes to disk and restores them with
`Replica.load_topic()`. `SqliteStorage` is the one backend (one SQLite file in WAL mode per
node); `open_replica` and `persist` are the two calls a node needs::

    replica, storage = open_replica(path, config)
    replica.put(topic, key, value, now)
    persist(replica, storage)  # the put is on disk when this returns
"""

from wmds.storage.errors import StorageError
from wmds.storage.sqlite import (
    APPLICATION_ID,
    SCHEMA_VERSION,
    SqliteStorage,
    open_replica,
    persist,
    start_replica,
)

__all__ = [
    "APPLICATION_ID",
    "SCHEMA_VERSION",
    "SqliteStorage",
    "StorageError",
    "open_replica",
    "persist",
    "start_replica",
]
