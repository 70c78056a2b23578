"""A writer for the storage crash test: puts and persists as fast as it can until killed.

Run as ``python crash_writer.py PATH RUN [FULL|NORMAL]``. It opens a storage-backed replica on
PATH (with that `synchronous` mode, FULL by default) and loops: put a distinct key
``/crash/RUN/I`` with value ``{"run": RUN, "i": I, "b": b"\\x00\\xff"}``, persist, then print
``ORIGIN COUNTER I`` (flushed), so every line printed names a write that is on disk. The parent test
kills it with SIGKILL mid-burst; it stops by itself after `LIMIT` writes as a safety net.
"""

from __future__ import annotations

import sys

from wmds.core.config import ReplicaConfig
from wmds.storage import open_replica, persist
from wmds.storage.sqlite import Synchronous

NODE_ID = "crash-writer"
TOPIC = "burst"
LIMIT = 200_000


def main(path: str, run: int, synchronous: Synchronous) -> None:
    config = ReplicaConfig(node_id=NODE_ID, topics=frozenset({TOPIC}))
    replica, storage = open_replica(path, config, synchronous=synchronous)
    out = sys.stdout
    for i in range(LIMIT):
        record = replica.put(TOPIC, f"/crash/{run}/{i}", {"run": run, "i": i, "b": b"\x00\xff"}, 0)
        persist(replica, storage)
        out.write(f"{record.dot.node} {record.dot.counter} {i}\n")
        out.flush()
        while replica.next_event() is not None:
            pass  # nobody listens here; keep memory flat
    storage.close()


if __name__ == "__main__":
    mode = sys.argv[3] if len(sys.argv) > 3 else "FULL"
    if mode not in ("FULL", "NORMAL"):
        sys.exit(f"synchronous mode must be FULL or NORMAL, not {mode!r}")
    main(sys.argv[1], int(sys.argv[2]), "FULL" if mode == "FULL" else "NORMAL")
