"""`TokenBucket`: the send budget that paces catch-up answers and fragments."""

from __future__ import annotations

_SLACK = 1e-6  # tokens: absorbs float rounding so a wake-up at `ready_at` always succeeds


class TokenBucket:
    def __init__(self, rate: float, burst: float) -> None:
        self.rate = rate
        self.burst = burst
        self._tokens = burst
        self._stamp: float | None = None

    def _refill(self, now: float) -> None:
        if self._stamp is not None and now > self._stamp:
            self._tokens = min(self.burst, self._tokens + (now - self._stamp) * self.rate)
        if self._stamp is None or now > self._stamp:
            self._stamp = now

    def take(self, size: int, now: float) -> bool:
        """Spend `size` tokens if they are there (a datagram larger than the burst may go
        when the bucket is full)."""
        self._refill(now)
        if self._tokens + _SLACK >= min(size, self.burst):
            self._tokens -= size
            return True
        return False

    def spend(self, size: int, now: float) -> None:
        """Count datagrams sent without waiting (beacons, requests, live writes): the bucket
        may go into debt, down to minus one burst, which delays what is paced."""
        self._refill(now)
        self._tokens = max(self._tokens - size, -self.burst)

    def ready_at(self, size: int) -> float:
        """When `size` tokens will be there, counted from the last `take`."""
        stamp = self._stamp or 0.0
        need = min(size, self.burst) - self._tokens
        return stamp if need <= 0 else stamp + need / self.rate
