"""A nonce drawer for the SIGKILL test: seals datagrams as fast as it can until killed.

Run as ``python nonce_drawer.py STORE BLOCK``. It opens the node store STORE (node id ``r1``),
attaches a `StoreNonceSource` with blocks of BLOCK counters to it, and prints the counter of
every datagram it seals (flushed), so each printed line is a counter that went out. It stops by
itself after `LIMIT` datagrams as a safety net.
"""

from __future__ import annotations

import sys

from wmds.security import StoreNonceSource, TeamSealer
from wmds.storage import SqliteStorage

LIMIT = 2_000_000
KEY = bytes(range(32))


def main(path: str, block: int) -> None:
    out = sys.stdout
    with SqliteStorage(path, node_id="r1") as storage:
        nonces = StoreNonceSource(block=block)
        assert nonces.attach(storage)
        sealer = TeamSealer(KEY, "r1", nonces)
        for _ in range(LIMIT):
            sealed = sealer.seal(b"x")
            out.write(f"{int.from_bytes(sealed[8:16], 'big')}\n")
            out.flush()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
