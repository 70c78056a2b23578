"""The messages nodes exchange (decoded form); `codec` turns them into datagrams and back."""

from __future__ import annotations

from dataclasses import dataclass

from wmds.core.knowledge import Knowledge
from wmds.core.record import Record

Address = tuple[str, int]  # (host, port); opaque to the core except for equality


@dataclass(frozen=True, slots=True)
class TopicDigest:
    topic: str
    count: int  # dots known
    hash: bytes  # 8 bytes: equal knowledge, equal hash


@dataclass(frozen=True, slots=True)
class Beacon:
    sender: str
    name: str
    role: str
    jaus_id: str
    address: Address | None  # where to send unicast requests; None: use the datagram source
    interval_ms: int  # the sender's current beacon interval
    part: int  # beacons too large for one datagram are split by topic: part of parts
    parts: int
    topics: tuple[TopicDigest, ...]


@dataclass(frozen=True, slots=True)
class Records:
    sender: str
    topic: str
    req_id: int  # 0: live multicast of new writes; otherwise the catch-up request answered
    seq: int  # batch number within a catch-up answer
    records: tuple[Record, ...]


@dataclass(frozen=True, slots=True)
class Request:
    """Catch-up request: 'send me every record of `topic` that `knowledge` lacks'."""

    sender: str
    topic: str
    req_id: int
    knowledge: Knowledge


@dataclass(frozen=True, slots=True)
class End:
    """Closes a catch-up answer: `batches` Records messages were sent, then this knowledge."""

    sender: str
    topic: str
    req_id: int
    batches: int
    knowledge: Knowledge


@dataclass(frozen=True, slots=True)
class Fragment:
    sender: str
    msg_id: int
    index: int
    total: int
    chunk: bytes


@dataclass(frozen=True, slots=True)
class Nack:
    """Gap request: the fragments of `msg_id` that the sender of this Nack is missing."""

    sender: str
    msg_id: int
    missing: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class Busy:
    """A catch-up request refused: the responder could not start its answer soon enough."""

    sender: str
    topic: str
    req_id: int
    retry_ms: int  # do not ask this responder again before this many milliseconds


@dataclass(frozen=True, slots=True)
class Leave:
    """The sender is stopping: forget it now rather than after its beacons stop coming."""

    sender: str


Message = Beacon | Records | Request | End | Fragment | Nack | Busy | Leave
