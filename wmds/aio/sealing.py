"""The datagram sealer interface the node uses, and `PlainSealer` (no protection).

A sealer wraps every datagram the node sends and unwraps every datagram it receives, before
the core sees it. The team-key implementation lives in `wmds.security` (ChaCha20-Poly1305);
this module only states the interface, so the node layer does not depend on it.

A team-key sealer seals as one sender (the node id) with nonce counters whose mark is kept
in the node's store, and the node id is only known once the node has opened its data file.
So a `NodeConfig` takes either a ready sealer or a `SealerFactory`, called at start with the
node id and the data directory; it returns the sealer, or ``(sealer, resource)`` where the
resource (e.g. the nonce counters) is closed when the node stops, as
`wmds.security.make_sealer` does. A resource that is a `CounterUser` is attached to the
node's store (a `CounterStore`) before anything is sealed; when it answers that the store
holds no nonce mark for the node id, the node takes a new node id (docs/security.md §3).

The node passes `open` the datagram's source address and the time, so a sealer can bound
what forgeries from one source cost (`wmds.security.FailureBudget`).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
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

    def open(self, datagram: bytes, source: Hashable = None, now: float | None = None) -> bytes:
        """The plaintext of `datagram`, received from `source` at `now` (monotonic s)."""
        ...


class Closeable(Protocol):
    def close(self) -> None: ...


class CounterStore(Protocol):
    """What the node's store (`wmds.storage.SqliteStorage`) offers a sealer's counters."""

    def seal_mark(self) -> int | None: ...

    def reserve_seal_mark(self, mark: int) -> None: ...


@runtime_checkable
class CounterUser(Protocol):
    """A sealer resource that draws its nonce counters from the node's store."""

    def attach(self, store: CounterStore) -> bool:
        """Use `store`'s nonce mark; False when it holds none for the node id."""
        ...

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

    def open(self, datagram: bytes, source: Hashable = None, now: float | None = None) -> bytes:
        return datagram

    def __repr__(self) -> str:
        return "PlainSealer()"


def drop_reason(exc: BaseException) -> str:
    """The drop counter for a datagram whose `open` raised `exc`: ``seal_<reason>``."""
    reason = getattr(exc, "reason", None)
    if isinstance(reason, str) and reason:
        return f"seal_{reason}"
    return "seal_error"
