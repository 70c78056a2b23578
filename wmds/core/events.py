"""Events a `Replica` reports through `next_event()`."""

from __future__ import annotations

from dataclasses import dataclass

from wmds.core.peers import PeerInfo
from wmds.core.record import Entry


@dataclass(frozen=True, slots=True)
class KeyChanged:
    """The versions held for a key changed; `entry` is None only if nothing is held."""

    topic: str
    key: str
    entry: Entry | None
    local: bool  # True for this replica's own writes


@dataclass(frozen=True, slots=True)
class PeerJoined:
    peer: PeerInfo


@dataclass(frozen=True, slots=True)
class PeerLost:
    node_id: str


@dataclass(frozen=True, slots=True)
class TopicSubscribed:
    topic: str


@dataclass(frozen=True, slots=True)
class SyncFinished:
    """A catch-up request was answered (`complete`) or given up."""

    topic: str
    peer: str
    records: int
    complete: bool


Event = KeyChanged | PeerJoined | PeerLost | TopicSubscribed | SyncFinished
