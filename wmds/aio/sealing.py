"""The datagram sealer interface the node uses, and `PlainSealer` (no protection).

A sealer wraps every datagram the node sends and unwraps every datagram it receives, before
the core sees it. The team-key implementation lives in `wmds.security` (ChaCha20-Poly1305);
this module only states the interface, so the node layer does not depend on it.

A team-key sealer seals as one sender (the node id) with nonce counters kept in the data
directory, and the node id is only known once the node has opened its data file. So a
`NodeConfig` takes either a ready sealer or a `SealerFactory`, called at start with the node
id and the data directory; it returns the sealer, or ``(sealer, resource)`` where the resource
(e.g. the nonce counter file) is closed when the node stops, as `wmds.security.make_sealer`
does.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Protocol, TypeAlias, runtime_checkable


@runtime_checkable
class DatagramSealer(Protocol):
    """Seal and open datagrams. `open` raises an exception with a short `reason` string
    (``SealError`` in `wmds.security`) for a datagram that must be dropped."""

    @property
    def insecure(self) -> bool:
        """True when datagrams are neither encrypted nor authenticated."""
        ...

    @property
    def overhead(self) -> int:
        """Bytes `seal` adds to a datagram (the core's datagram limit is reduced by it)."""
        ...

    def seal(self, plaintext: bytes) -> bytes: ...

    def open(self, datagram: bytes) -> bytes: ...


class Closeable(Protocol):
    def close(self) -> None: ...


SealerFactory: TypeAlias = Callable[
    [str, Path], "DatagramSealer | tuple[DatagramSealer, Closeable | None]"
]


def make_node_sealer(
    sealer: DatagramSealer | SealerFactory | None, node_id: str, data_dir: Path
) -> tuple[DatagramSealer, Closeable | None]:
    """The sealer a node runs with, and what to close when it stops."""
    if sealer is None:
        return PlainSealer(), None
    if isinstance(sealer, DatagramSealer):
        return sealer, None
    made = sealer(node_id, data_dir)
    if isinstance(made, tuple):
        result, resource = made
    else:
        result, resource = made, None
    if not isinstance(result, DatagramSealer):
        if resource is not None:
            resource.close()
        raise TypeError(f"the sealer factory returned {result!r}, which is not a sealer")
    return result, resource


class SealFailure(Exception):
    """What `PlainSealer` subclasses in tests raise; any exception with `reason` will do."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class PlainSealer:
    """No sealing at all: datagrams travel as the core made them (``--insecure``)."""

    insecure = True
    overhead = 0

    def seal(self, plaintext: bytes) -> bytes:
        return plaintext

    def open(self, datagram: bytes) -> bytes:
        return datagram

    def __repr__(self) -> str:
        return "PlainSealer()"


def drop_reason(exc: BaseException) -> str:
    """The drop counter for a datagram whose `open` raised `exc`: ``seal_<reason>``."""
    reason = getattr(exc, "reason", None)
    if isinstance(reason, str) and reason:
        return f"seal_{reason}"
    return "seal_error"
