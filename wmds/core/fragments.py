"""Fragmentation of messages larger than a datagram, with gap requests for lost pieces.

`Fragmenter` splits an encoded message into Fragment datagrams and keeps them for a while
(bounded in bytes and age) so that a receiver's `Nack` can be answered. `Reassembler`
collects fragments per (sender, message id), within byte budgets in all and per sender,
returns the whole message once complete, and says when to ask for the missing pieces (and
whom: the caller sends a Nack only to a sender it knows from beacons) and when to give up.
"""

from __future__ import annotations

import heapq
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from itertools import islice

from wmds.core.codec import encode_fragments, packb
from wmds.core.messages import Fragment, Nack

NACK_MAX_INDICES = 128  # missing indices named by one Nack (fits one datagram as runs)
MAX_FRAGMENTS = 0xFFFF
FRAGMENT_COST_MIN = 1024  # bytes a received chunk is charged at least, however small
PARTIALS_PER_SENDER = 256  # messages of one sender being reassembled at once


class Fragmenter:
    def __init__(
        self, sender: str, max_datagram: int, cache_bytes: int, ttl: float, first_id: int = 1
    ) -> None:
        self._sender = sender
        overhead = 24 + len(packb(sender))  # envelope, message id, index, total, bin header
        self.chunk_size = max_datagram - overhead
        # message id -> (fragments, expiry, bytes, send priority level)
        self._cache: OrderedDict[int, tuple[list[bytes], float, int, int]] = OrderedDict()
        self._cache_bytes = 0
        self._cache_limit = cache_bytes
        self._ttl = ttl
        self._next_id = first_id

    def split(self, data: bytes, now: float, level: int = 0) -> list[bytes]:
        """The fragment datagrams of `data` (kept in the cache for gap requests, with the
        priority `level` their re-sends are queued at)."""
        total = -(-len(data) // self.chunk_size)
        if total > MAX_FRAGMENTS:
            raise ValueError(f"message of {len(data)} bytes needs more than {MAX_FRAGMENTS} parts")
        msg_id, self._next_id = self._next_id, self._next_id + 1
        datagrams = encode_fragments(self._sender, msg_id, data, self.chunk_size)
        size = sum(len(d) for d in datagrams)
        self._cache[msg_id] = (datagrams, now + self._ttl, size, level)
        self._cache_bytes += size
        self._evict(now)
        return datagrams

    def resend(self, nack: Nack, now: float) -> tuple[list[bytes], int]:
        """The cached fragments a Nack asks for (none when they are no longer kept), and
        their priority level."""
        self._evict(now)
        cached = self._cache.get(nack.msg_id)
        if cached is None:
            return [], 0
        datagrams, _, _, level = cached
        return [datagrams[i] for i in nack.missing if i < len(datagrams)], level

    def _evict(self, now: float) -> None:
        while self._cache:
            msg_id, (_, expires, size, _) = next(iter(self._cache.items()))
            if self._cache_bytes <= self._cache_limit and expires > now:
                break
            del self._cache[msg_id]
            self._cache_bytes -= size


@dataclass
class _Partial:
    total: int
    seq: int  # tells this partial's deadline entries from those of an earlier one, same id
    next_nack: float
    chunks: dict[int, bytes] = field(default_factory=dict)
    size: int = 0  # bytes of the chunks
    cost: int = 0  # what they are charged against the budgets (FRAGMENT_COST_MIN each at least)
    nacks: int = 0


class Reassembler:
    """Partial messages by (sender, message id), bounded however fragments are cut.

    Each chunk costs at least `FRAGMENT_COST_MIN` bytes of the budget, so tiny chunks cannot
    hold millions of entries on a small charge, and one sender holds at most
    `PARTIALS_PER_SENDER` messages and a quarter of the budget (or four messages of the
    largest size, if more): beyond, its own oldest partial goes, not another sender's.
    Evictions are counted in `drops` (`fragment_budget`, `fragment_partials`). Nack
    deadlines are kept in a heap, with one live entry per partial.
    """

    def __init__(
        self,
        receiver: str,
        max_message: int,
        budget: int,
        nack_delay: float,
        max_nacks: int,
        drops: Counter[str] | None = None,
    ) -> None:
        self._receiver = receiver
        self._max_message = max_message
        self._budget = budget
        # A message of 1-KiB-charged chunks as small as a 512-byte datagram allows costs up to
        # about 2.3 times its size: a sender may always hold a few whole messages.
        self._sender_budget = max(budget // 4, 4 * max_message)
        self._nack_delay = nack_delay
        self._max_nacks = max_nacks
        self.drops: Counter[str] = Counter() if drops is None else drops
        self._partials: OrderedDict[tuple[str, int], _Partial] = OrderedDict()
        self._by_sender: dict[str, dict[int, None]] = {}  # message ids, oldest first
        self._sender_cost: Counter[str] = Counter()
        self._cost = 0
        self._deadlines: list[tuple[float, int, tuple[str, int]]] = []  # (next nack, seq, id)
        self._seq = 0
        self._done: OrderedDict[tuple[str, int], None] = OrderedDict()  # recently completed

    @property
    def cost(self) -> int:
        """Bytes charged against the budget by every partial message."""
        return self._cost

    def add(self, fragment: Fragment, now: float) -> tuple[bytes | None, str]:
        """Store a fragment. Returns (whole message or None, outcome) where outcome is
        'stored', 'complete', 'duplicate' or a drop reason ('oversize', 'inconsistent')."""
        sender = fragment.sender
        ident = (sender, fragment.msg_id)
        if ident in self._done:
            return None, "duplicate"
        partial = self._partials.get(ident)
        if partial is None:
            if fragment.total * len(fragment.chunk) > self._max_message + len(fragment.chunk):
                return None, "oversize"
            self._seq += 1
            partial = _Partial(fragment.total, self._seq, now + self._nack_delay)
            self._partials[ident] = partial
            ids = self._by_sender.setdefault(sender, {})
            ids[fragment.msg_id] = None
            heapq.heappush(self._deadlines, (partial.next_nack, partial.seq, ident))
            if len(ids) > PARTIALS_PER_SENDER:
                self._drop((sender, next(iter(ids))))
                self.drops["fragment_partials"] += 1
        elif partial.total != fragment.total:
            return None, "inconsistent"
        if fragment.index in partial.chunks:
            return None, "duplicate"
        partial.chunks[fragment.index] = fragment.chunk
        partial.size += len(fragment.chunk)
        cost = max(len(fragment.chunk), FRAGMENT_COST_MIN)
        partial.cost += cost
        self._sender_cost[sender] += cost
        self._cost += cost
        partial.next_nack = now + self._nack_delay  # its heap entry moves on when it is due
        if partial.size > self._max_message:
            self._drop(ident)
            return None, "oversize"
        if len(partial.chunks) == partial.total:
            self._drop(ident)
            self._done[ident] = None
            while len(self._done) > 4096:
                self._done.popitem(last=False)
            return b"".join(partial.chunks[i] for i in range(partial.total)), "complete"
        while self._sender_cost[sender] > self._sender_budget:
            self._drop((sender, next(iter(self._by_sender[sender]))))
            self.drops["fragment_budget"] += 1
        while self._cost > self._budget and self._partials:
            self._drop(next(iter(self._partials)))
            self.drops["fragment_budget"] += 1
        if len(self._deadlines) > 2 * len(self._partials) + 64:
            self._rebuild_deadlines()
        return None, "stored"

    def next_deadline(self) -> float | None:
        heap = self._deadlines
        while heap:
            when, seq, ident = heap[0]
            partial = self._partials.get(ident)
            if partial is None or partial.seq != seq:
                heapq.heappop(heap)
            elif partial.next_nack > when:
                heapq.heapreplace(heap, (partial.next_nack, seq, ident))
            else:
                return when
        return None

    def due(self, now: float) -> tuple[list[tuple[str, Nack]], int]:
        """Gap requests to send now, each with the sender to send it to (the caller knows
        its address), and how many partial messages were given up."""
        nacks: list[tuple[str, Nack]] = []
        abandoned = 0
        heap = self._deadlines
        while heap and heap[0][0] <= now:
            _, seq, ident = heapq.heappop(heap)
            partial = self._partials.get(ident)
            if partial is None or partial.seq != seq:
                continue
            if partial.next_nack > now:
                heapq.heappush(heap, (partial.next_nack, seq, ident))
                continue
            if partial.nacks >= self._max_nacks:
                self._drop(ident)
                abandoned += 1
                continue
            missing = (i for i in range(partial.total) if i not in partial.chunks)
            nack = Nack(self._receiver, ident[1], tuple(islice(missing, NACK_MAX_INDICES)))
            nacks.append((ident[0], nack))
            partial.nacks += 1
            partial.next_nack = now + self._nack_delay * (2**partial.nacks)
            heapq.heappush(heap, (partial.next_nack, seq, ident))
        return nacks, abandoned

    def __len__(self) -> int:
        return len(self._partials)

    def _drop(self, ident: tuple[str, int]) -> None:
        partial = self._partials.pop(ident, None)
        if partial is None:
            return
        self._cost -= partial.cost
        sender, msg_id = ident
        ids = self._by_sender[sender]
        del ids[msg_id]
        self._sender_cost[sender] -= partial.cost
        if not ids:
            del self._by_sender[sender], self._sender_cost[sender]

    def _rebuild_deadlines(self) -> None:
        """Forget the entries of partials gone (a flood of new ones leaves many behind)."""
        self._deadlines = [(p.next_nack, p.seq, i) for i, p in self._partials.items()]
        heapq.heapify(self._deadlines)
