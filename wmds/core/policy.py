"""`RecordPolicy`: the verdict on each record a replica receives, and the signer of its own.

The core stays free of keys, certificates and the ontology: at assembly the node gives the
replica a policy (built from `wmds.security` and the team's rules) and the core calls it on
every record that arrives, before storing, dispatching or relaying it:

- **accept**: the record is applied as usual;
- **hold**: its writer's certificate has not arrived yet: the record is kept aside, bounded in
  count and bytes (`HeldRecords`), its dot not learned, and judged again whenever the policy
  says it learned something;
- **reject** (with a reason: ``bad_signature``, ``unauthorized``, ``revoked``, ``unsigned``...):
  dropped and counted by reason and by the peer it came from; its dot is not learned, so it
  is neither kept nor relayed.

A verdict must depend only on the record and the certificates the policy holds, never on the
order of arrival, or replicas diverge. Every record that a store takes in, received or written
here, is shown to `learn` (a certificate or a revocation arriving in the ``team`` topic):
True means verdicts may have changed, and held records are judged again.

Some of what a policy learns makes it refuse records it accepted before: a revocation refuses
its member's records beyond the cut, and some of those may be stored already. After a `learn`
that returned True the replica asks `withdrawn(record)` (`WithdrawingPolicy`; a policy without
the method never withdraws): a `Withdrawal` names the origins whose stored records to look at
and why one of them must go. The replica removes those from its stores (their dots stay
known, so they are never fetched again), counts them (`stats.purged`) and reports the keys
changed; it applies the withdrawals it knows to each topic it loads later too. Only records
of the origins named are looked at, and only when a withdrawal is learned: a certificate
learned costs nothing here.
"""

from __future__ import annotations

import enum
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

from wmds.core.dot import Dot
from wmds.core.record import Record


class Verdict(enum.Enum):
    ACCEPT = "accept"
    HOLD = "hold"
    REJECT = "reject"


@dataclass(frozen=True, slots=True)
class Judgement:
    verdict: Verdict
    reason: str = ""  # the counter a rejection (or hold) is counted under


ACCEPTED = Judgement(Verdict.ACCEPT)


class RecordPolicy(Protocol):
    def judge(self, record: Record) -> Judgement:
        """The verdict on a record received (pure: the record and what `learn` taught)."""
        ...

    def learn(self, record: Record) -> bool:
        """A record a store took in; True when it changed what the policy knows."""
        ...

    def refuse_write(self, topic: str, key: str, value: object) -> str | None:
        """Why this node's own member may not write `value` (None: a delete) at `key`, or
        None: the replica refuses a local write its peers would reject."""
        ...


@dataclass(frozen=True, slots=True)
class Withdrawal:
    """Stored records a policy refuses now although it accepted them when they arrived.

    `origins(origin)`: whether the records of `origin` are to be looked at (a cheap test on
    an origin, asked once per origin a store knows); `refuses(record)`: for a record of such
    an origin, why it must go (the reason it is counted under, e.g. ``revoked``), or None
    when it stays. Both must answer as `judge` would now, so that a node that learned the
    withdrawal after the record ends where a node that learned it first did."""

    origins: Callable[[str], bool]
    refuses: Callable[[Record], str | None]


class WithdrawingPolicy(RecordPolicy, Protocol):
    def withdrawn(self, record: Record) -> Withdrawal | None:
        """After `learn(record)` returned True: the stored records that what `record`
        taught makes the policy refuse (None: none, as for a new certificate)."""
        ...


def withdrawal_of(policy: RecordPolicy, record: Record) -> Withdrawal | None:
    """`policy.withdrawn(record)` for a policy that has the method, else None."""
    withdrawn = getattr(policy, "withdrawn", None)
    return None if withdrawn is None else withdrawn(record)


Signer = Callable[[bytes], bytes]
"""Signs `wmds.core.codec.signing_bytes` of a local write (the node's member key)."""


HELD_MAX = 4096  # records held for a certificate not yet arrived, in all
HELD_BYTES = 16 * 1024 * 1024  # and their values' bytes


class HeldRecords:
    """Records waiting for their writer's certificate, oldest first; bounded: beyond the
    bounds the oldest are let go (counted), and come again with a later catch-up."""

    def __init__(self, max_records: int = HELD_MAX, max_bytes: int = HELD_BYTES) -> None:
        self._records: OrderedDict[tuple[str, Dot], tuple[Record, int]] = OrderedDict()
        self._bytes = 0
        self._max_records = max_records
        self._max_bytes = max_bytes
        self.evicted = 0

    def add(self, record: Record, size: int) -> None:
        ident = (record.topic, record.dot)
        if ident in self._records:
            return
        self._records[ident] = (record, size)
        self._bytes += size
        while len(self._records) > self._max_records or self._bytes > self._max_bytes:
            _, (_, dropped) = self._records.popitem(last=False)
            self._bytes -= dropped
            self.evicted += 1

    def take(self) -> list[Record]:
        """Every record held, oldest first, removed (judge them again)."""
        records = [record for record, _ in self._records.values()]
        self._records.clear()
        self._bytes = 0
        return records

    def holds(self, topic: str, dot: Dot) -> bool:
        return (topic, dot) in self._records

    def dots(self, topic: str) -> Iterator[Dot]:
        return (dot for t, dot in self._records if t == topic)

    def drop_topic(self, topic: str) -> None:
        for ident in [i for i in self._records if i[0] == topic]:
            _, size = self._records.pop(ident)
            self._bytes -= size

    def __len__(self) -> int:
        return len(self._records)
