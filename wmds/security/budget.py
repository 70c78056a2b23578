"""`FailureBudget`: how many datagrams that fail to authenticate a node still pays to decrypt.

A forged datagram that copies the team's key id and names a sender whose subkey is not cached
costs a subkey derivation and a decryption before it is known to be forged; a datagram of a
teammate (cached subkey) costs a decryption only. The budget bounds the first kind: each source
address has a token bucket of failed attempts (`source_burst`, refilled at `source_rate` per
second), and all sources together have one more (`total_burst`, `total_rate`), for floods from
many (spoofed) addresses. A failure takes a token from both; while either is empty, datagrams
of uncached senders from that source are dropped before any cryptography. Teammates whose
subkeys are cached are never held back, so a flood cannot silence a known peer, even one whose
address the flood spoofs. Sans-time: the caller passes `now` (seconds, monotonic).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable

DEFAULT_SOURCE_BURST = 32
DEFAULT_SOURCE_RATE = 16.0  # failed attempts per second and source, once its burst is spent
DEFAULT_TOTAL_BURST = 256
DEFAULT_TOTAL_RATE = 128.0  # per second, all sources together
DEFAULT_MAX_SOURCES = 1024


class _Bucket:
    __slots__ = ("at", "tokens")

    def __init__(self, tokens: float, at: float) -> None:
        self.tokens = tokens
        self.at = at

    def refill(self, now: float, rate: float, burst: float) -> float:
        if now > self.at:
            self.tokens = min(burst, self.tokens + (now - self.at) * rate)
            self.at = now
        return self.tokens


class FailureBudget:
    """Token buckets of failed decryptions, per source (at most `max_sources`, the least
    recently failing forgotten first) and in all."""

    def __init__(
        self,
        *,
        source_burst: int = DEFAULT_SOURCE_BURST,
        source_rate: float = DEFAULT_SOURCE_RATE,
        total_burst: int = DEFAULT_TOTAL_BURST,
        total_rate: float = DEFAULT_TOTAL_RATE,
        max_sources: int = DEFAULT_MAX_SOURCES,
    ) -> None:
        if min(source_burst, total_burst, max_sources) < 1 or min(source_rate, total_rate) < 0:
            raise ValueError("budget bursts and max_sources must be at least 1, rates >= 0")
        self.source_burst = source_burst
        self.source_rate = source_rate
        self.total_burst = total_burst
        self.total_rate = total_rate
        self.max_sources = max_sources
        self._sources: OrderedDict[Hashable, _Bucket] = OrderedDict()
        self._total: _Bucket | None = None
        self.throttled = 0  # datagrams refused since the start

    def allows(self, source: Hashable, now: float) -> bool:
        """Whether a datagram of an uncached sender from `source` may be decrypted now;
        counts a refusal in `throttled`."""
        total = self._total
        if total is not None and total.refill(now, self.total_rate, self.total_burst) < 1:
            self.throttled += 1
            return False
        bucket = self._sources.get(source)
        if bucket is not None and bucket.refill(now, self.source_rate, self.source_burst) < 1:
            self.throttled += 1
            return False
        return True

    def charge(self, source: Hashable, now: float) -> None:
        """A datagram from `source` failed to authenticate: take a token from its bucket and
        from the total."""
        total = self._total
        if total is None:
            total = self._total = _Bucket(self.total_burst, now)
        total.refill(now, self.total_rate, self.total_burst)
        total.tokens = max(0.0, total.tokens - 1)
        sources = self._sources
        bucket = sources.get(source)
        if bucket is None:
            bucket = sources[source] = _Bucket(self.source_burst, now)
            if len(sources) > self.max_sources:
                sources.popitem(last=False)
        else:
            sources.move_to_end(source)
            bucket.refill(now, self.source_rate, self.source_burst)
        bucket.tokens = max(0.0, bucket.tokens - 1)

    def __len__(self) -> int:
        """The sources remembered."""
        return len(self._sources)
