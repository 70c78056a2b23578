"""A nonce drawer for the SIGKILL test: draws counters as fast as it can until killed.

Run as ``python nonce_drawer.py PATH BLOCK``. It opens a `FileNonceSource` on PATH with blocks
of BLOCK counters and prints every counter it draws (flushed), so each printed line is a counter
that may have sealed a datagram. It stops by itself after `LIMIT` counters as a safety net.
"""

from __future__ import annotations

import sys

from wmds.security import FileNonceSource

LIMIT = 2_000_000


def main(path: str, block: int) -> None:
    out = sys.stdout
    with FileNonceSource(path, block=block) as nonces:
        for _ in range(LIMIT):
            out.write(f"{nonces.next()}\n")
            out.flush()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
