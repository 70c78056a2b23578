"""`make_sealer`: the sealer a node runs with, from its resolved key and data directory.

The nonce counter file lives in the node's data directory (`NONCE_FILE_NAME`), beside its
SQLite file, because both belong to one node id: a data directory wiped or copied must not
keep the node id, or its counters would start over and repeat nonces (docs/security.md).
"""

from __future__ import annotations

import os
from pathlib import Path

from wmds.security.keys import ResolvedKey
from wmds.security.nonces import DEFAULT_BLOCK, FileNonceSource
from wmds.security.seal import DatagramSealer, PlainSealer, TeamSealer
from wmds.security.window import DEFAULT_WINDOW

NONCE_FILE_NAME = "seal.counter"


def make_sealer(
    resolved: ResolvedKey,
    sender_id: str,
    data_dir: str | os.PathLike[str],
    *,
    window: int = DEFAULT_WINDOW,
    block: int = DEFAULT_BLOCK,
) -> tuple[DatagramSealer, FileNonceSource | None]:
    """The sealer for `sender_id`, and the nonce source to close when the node stops.

    Insecure keys give a `PlainSealer` and no nonce source. Raises `NonceError` when the
    counter file cannot be used (in use by another process, corrupt, unwritable).
    """
    if resolved.insecure or resolved.key is None:
        return PlainSealer(), None
    nonces = FileNonceSource(Path(data_dir) / NONCE_FILE_NAME, block=block)
    try:
        return TeamSealer(resolved.key, sender_id, nonces, window=window), nonces
    except BaseException:
        nonces.close()
        raise
