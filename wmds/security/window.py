"""Replay protection: a sliding window of seen counters per sender (RFC 4303 style).

`ReplayWindow` remembers which of the last `size` counters of one sender were accepted, as a
bitmap below the highest counter seen; `SenderWindows` keeps one per sender, at most
`max_senders` of them, evicting the least recently seen. Callers `check` a counter before
authenticating a datagram and `accept` it only after, so a forgery never moves a window.
"""

from __future__ import annotations

from collections import OrderedDict

DEFAULT_WINDOW = 1024
DEFAULT_MAX_SENDERS = 4096


class ReplayWindow:
    """Counters of one sender: each accepted at most once; older than the window, never."""

    __slots__ = ("_bits", "_mask", "size", "top")

    def __init__(self, size: int = DEFAULT_WINDOW) -> None:
        if size < 1:
            raise ValueError(f"a replay window holds at least 1 counter, not {size}")
        self.size = size
        self.top = 0  # the highest counter accepted (0: none yet; counters start at 1)
        self._bits = 0  # bit i set: counter top - i was accepted
        self._mask = (1 << size) - 1

    def check(self, counter: int) -> str | None:
        """None when `counter` may be accepted; otherwise why not ("seen" or "too old")."""
        if counter > self.top:
            return None
        behind = self.top - counter
        if behind >= self.size:
            return "too old"
        if (self._bits >> behind) & 1:
            return "seen"
        return None

    def accept(self, counter: int) -> None:
        """Mark `counter` seen; call only after `check` returned None and the datagram is
        authentic."""
        if counter > self.top:
            shift = counter - self.top
            # A jump past the whole window (a restarted sender) forgets it without shifting.
            self._bits = 1 if shift >= self.size else ((self._bits << shift) | 1) & self._mask
            self.top = counter
        else:
            self._bits |= 1 << (self.top - counter)


class SenderWindows:
    """One `ReplayWindow` per sender, bounded: the least recently accepted sender goes first."""

    def __init__(self, size: int = DEFAULT_WINDOW, max_senders: int = DEFAULT_MAX_SENDERS) -> None:
        if max_senders < 1:
            raise ValueError(f"max_senders must be at least 1, not {max_senders}")
        ReplayWindow(size)  # validates size
        self.size = size
        self.max_senders = max_senders
        self._windows: OrderedDict[str, ReplayWindow] = OrderedDict()

    def check(self, sender: str, counter: int) -> str | None:
        window = self._windows.get(sender)
        return None if window is None else window.check(counter)

    def accept(self, sender: str, counter: int) -> None:
        window = self._windows.get(sender)
        if window is None:
            window = self._windows[sender] = ReplayWindow(self.size)
            if len(self._windows) > self.max_senders:
                self._windows.popitem(last=False)
        else:
            self._windows.move_to_end(sender)
        window.accept(counter)

    def top(self, sender: str) -> int:
        """The highest counter accepted from `sender` (0 when none is remembered)."""
        window = self._windows.get(sender)
        return 0 if window is None else window.top

    def __len__(self) -> int:
        return len(self._windows)

    def __contains__(self, sender: object) -> bool:
        return sender in self._windows
