"""`make_sealer`: the sealer a node runs with, from its resolved key and data directory.

The nonce counters are kept in the node's store, with its node id (`StoreNonceSource`): the
source made here is attached to the store by the node at start (`wmds.aio.Node`), so a
counter can only be lost together with the node id it belongs to (docs/security.md §3). The
counter file of earlier versions (`NONCE_FILE_NAME`, in the data directory) is adopted then.
"""

from __future__ import annotations

import os
from pathlib import Path

from wmds.security.keys import ResolvedKey
from wmds.security.nonces import DEFAULT_BLOCK, LEGACY_FILE_NAME, StoreNonceSource
from wmds.security.seal import DatagramSealer, PlainSealer, TeamSealer
from wmds.security.window import DEFAULT_WINDOW

NONCE_FILE_NAME = LEGACY_FILE_NAME


def make_sealer(
    resolved: ResolvedKey,
    sender_id: str,
    data_dir: str | os.PathLike[str],
    *,
    window: int = DEFAULT_WINDOW,
    block: int = DEFAULT_BLOCK,
) -> tuple[DatagramSealer, StoreNonceSource | None]:
    """The sealer for `sender_id`, and its nonce source: the node attaches its store to it
    (`StoreNonceSource.attach`) before sealing, and closes it when it stops.

    Insecure keys give a `PlainSealer` and no nonce source.
    """
    if resolved.insecure or resolved.key is None:
        return PlainSealer(), None
    nonces = StoreNonceSource(block=block, legacy_file=Path(data_dir) / NONCE_FILE_NAME)
    return TeamSealer(resolved.key, sender_id, nonces, window=window), nonces
