"""Fragmentation of messages larger than a datagram, with gap requests for lost pieces.

`Fragmenter` splits an encoded message into Fragment datagrams and keeps them for a while
(bounded in bytes and age) so that a receiver's `Nack` can be answered. `Reassembler`
collects fragments per (sender, message id), within a byte budget, returns the whole message
once complete, and says when to ask for the missing pieces and when to give up.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

from wmds.core.codec import encode_fragment, encode_nack, packb
from wmds.core.messages import Address, Fragment, Nack

NACK_MAX_INDICES = 128  # missing indices named by one Nack (fits one datagram as runs)
MAX_FRAGMENTS = 0xFFFF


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
        datagrams = [
            encode_fragment(
                Fragment(
                    self._sender,
                    msg_id,
                    index,
                    total,
                    data[index * self.chunk_size : (index + 1) * self.chunk_size],
                )
            )
            for index in range(total)
        ]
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
    source: Address
    next_nack: float
    chunks: dict[int, bytes] = field(default_factory=dict)
    size: int = 0
    nacks: int = 0


class Reassembler:
    def __init__(
        self, receiver: str, max_message: int, budget: int, nack_delay: float, max_nacks: int
    ) -> None:
        self._receiver = receiver
        self._max_message = max_message
        self._budget = budget
        self._nack_delay = nack_delay
        self._max_nacks = max_nacks
        self._partials: OrderedDict[tuple[str, int], _Partial] = OrderedDict()
        self._bytes = 0
        self._done: OrderedDict[tuple[str, int], None] = OrderedDict()  # recently completed

    def add(self, fragment: Fragment, source: Address, now: float) -> tuple[bytes | None, str]:
        """Store a fragment. Returns (whole message or None, outcome) where outcome is
        'stored', 'complete', 'duplicate' or a drop reason ('oversize', 'inconsistent')."""
        ident = (fragment.sender, fragment.msg_id)
        if ident in self._done:
            return None, "duplicate"
        partial = self._partials.get(ident)
        if partial is None:
            if fragment.total * len(fragment.chunk) > self._max_message + len(fragment.chunk):
                return None, "oversize"
            partial = _Partial(fragment.total, source, now + self._nack_delay)
            self._partials[ident] = partial
        elif partial.total != fragment.total:
            return None, "inconsistent"
        if fragment.index in partial.chunks:
            return None, "duplicate"
        partial.chunks[fragment.index] = fragment.chunk
        partial.size += len(fragment.chunk)
        partial.next_nack = now + self._nack_delay
        partial.source = source
        self._bytes += len(fragment.chunk)
        if partial.size > self._max_message:
            self._drop(ident)
            return None, "oversize"
        if len(partial.chunks) == partial.total:
            self._drop(ident)
            self._done[ident] = None
            while len(self._done) > 4096:
                self._done.popitem(last=False)
            return b"".join(partial.chunks[i] for i in range(partial.total)), "complete"
        while self._bytes > self._budget and self._partials:
            self._drop(next(iter(self._partials)))
        return None, "stored"

    def next_deadline(self) -> float | None:
        return min((p.next_nack for p in self._partials.values()), default=None)

    def due(self, now: float) -> tuple[list[tuple[bytes, Address]], int]:
        """Gap requests to send now, and how many partial messages were given up."""
        nacks: list[tuple[bytes, Address]] = []
        abandoned = 0
        for ident, partial in list(self._partials.items()):
            if partial.next_nack > now:
                continue
            if partial.nacks >= self._max_nacks:
                self._drop(ident)
                abandoned += 1
                continue
            missing = [i for i in range(partial.total) if i not in partial.chunks]
            nack = Nack(self._receiver, ident[1], tuple(missing[:NACK_MAX_INDICES]))
            nacks.append((encode_nack(nack), partial.source))
            partial.nacks += 1
            partial.next_nack = now + self._nack_delay * (2**partial.nacks)
        return nacks, abandoned

    def __len__(self) -> int:
        return len(self._partials)

    def _drop(self, ident: tuple[str, int]) -> None:
        partial = self._partials.pop(ident, None)
        if partial is not None:
            self._bytes -= partial.size
