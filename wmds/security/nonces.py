"""Nonce counters for sealing: never repeated for a sender, across restarts and crashes.

A `NonceSource` hands out the 64-bit counters that, with the sender's subkey, make each
datagram's AEAD nonce. `StoreNonceSource` persists them without a write per datagram: it
reserves blocks of `block` counters by raising a *mark* kept in the node's store (a
`MarkStore`: `wmds.storage.SqliteStorage`, in the same file as the node id) before it hands
out the first counter of a block. The store makes the new mark durable before it returns
(one fsync per block), so after a crash, even a SIGKILL or a power loss, the next run starts
at the mark, above every counter the dead run could have used; at most one block is skipped
per restart. `MemoryNonceSource` is for tests and for `--insecure`. Counters start at 1 and
stop (`NonceError`) after 2**64 - 1.

Why in the store and not in a file of its own: a counter file can be deleted, truncated or
replaced by an older copy apart from the store that holds the node id, and every one of these
restarted the counters of a node id that had used them (reused nonces). Kept with the node id,
the mark is lost only with it, and a store without its node id is a new node with a new
subkey. The counter file of earlier versions (`LEGACY_FILE_NAME`) is read once, adopted into
the store and removed (`StoreNonceSource.attach`).
"""

from __future__ import annotations

import os
from contextlib import suppress
from pathlib import Path
from typing import Protocol

from wmds.core.errors import WmdsError

COUNTER_MAX = 2**64 - 1
DEFAULT_BLOCK = 65536
LEGACY_FILE_NAME = "seal.counter"  # where earlier versions kept the mark (one number, newline)


class NonceError(WmdsError):
    """The nonce counters cannot be used (no store, the store failed), or are exhausted."""


class NonceSource(Protocol):
    @property
    def start(self) -> int:
        """The first counter of this run: every lower one may have been used before."""
        ...

    def next(self) -> int:
        """The next counter, never given out before for this sender; raises `NonceError`."""
        ...

    def close(self) -> None: ...


class MarkStore(Protocol):
    """Where a node's nonce mark lives: the first counter the node may still use."""

    def seal_mark(self) -> int | None:
        """The mark, or None when the store holds none for its node id (lost)."""
        ...

    def reserve_seal_mark(self, mark: int) -> None:
        """Raise the mark to `mark` (never lower it), durably before returning."""
        ...


class MemoryNonceSource:
    """Counters `start`, `start + 1`, ... held in memory only (tests, --insecure)."""

    def __init__(self, start: int = 1) -> None:
        if not 1 <= start <= COUNTER_MAX + 1:
            raise ValueError(f"start must be in 1..2**64, not {start}")
        self.start = start
        self._next = start

    def next(self) -> int:
        counter = self._next
        if counter > COUNTER_MAX:
            raise NonceError("nonce counters are exhausted (2**64 - 1 used); use a new team key")
        self._next = counter + 1
        return counter

    def close(self) -> None:
        pass


class StoreNonceSource:
    """Counters reserved in blocks in the node's store; hands out none until `attach`ed.

    A node makes its sealer before its store is ready for it, so the source is made
    unattached (`wmds.security.make_sealer`) and the node attaches its store at start.
    `legacy_file`, when given, is the counter file of an earlier version, adopted at `attach`.
    """

    def __init__(self, *, block: int = DEFAULT_BLOCK, legacy_file: Path | None = None) -> None:
        if block < 1:
            raise ValueError(f"block must be at least 1, not {block}")
        self.block = block
        self.legacy_file = legacy_file
        self._store: MarkStore | None = None
        self._closed = False
        self._start = 0
        self._next = 0
        self._reserved = 0  # counters below this are covered by the store's mark

    def attach(self, store: MarkStore) -> bool:
        """Draw counters from `store` from now on; False (and unattached) when the store
        holds no mark and no earlier counter file gives one: which counters its node id used
        is unknown, so it must not seal under that id again (the node takes a new one).

        A counter file of an earlier version is adopted (the mark becomes the higher of the
        two) and removed; a corrupt one counts as none.
        """
        if self._closed:
            raise NonceError("this nonce source is closed")
        mark = store.seal_mark()
        legacy = self._read_legacy()
        if mark is None and legacy is None:
            return False
        start = max(m for m in (mark, legacy) if m is not None)
        if start != mark:
            store.reserve_seal_mark(start)
        self._remove_legacy()
        self._store = store
        self._start = self._next = self._reserved = start
        return True

    @property
    def attached(self) -> bool:
        return self._store is not None

    @property
    def start(self) -> int:
        if self._store is None:
            raise NonceError("the nonce source is not attached to the node's store")
        return self._start

    @property
    def reserved(self) -> int:
        """The mark in the store: the first counter the next run will use."""
        return self._reserved

    def next(self) -> int:
        store = self._store
        if store is None:
            state = "closed" if self._closed else "not attached to the node's store"
            raise NonceError(f"the nonce source is {state}: nothing can be sealed")
        counter = self._next
        if counter >= self._reserved:
            if counter > COUNTER_MAX:
                raise NonceError(
                    "nonce counters are exhausted (2**64 - 1 used):"
                    " use a new team key or a new node id"
                )
            mark = min(counter + self.block, COUNTER_MAX + 1)
            store.reserve_seal_mark(mark)  # durable before the block's first counter is used
            self._reserved = mark
        self._next = counter + 1
        return counter

    def close(self) -> None:
        self._store = None
        self._closed = True

    def __repr__(self) -> str:
        return f"StoreNonceSource(next={self._next}, reserved={self._reserved})"

    # -- the counter file of earlier versions --------------------------------------------

    def _read_legacy(self) -> int | None:
        if self.legacy_file is None:
            return None
        try:
            return read_counter_file(self.legacy_file)
        except NonceError:
            return None

    def _remove_legacy(self) -> None:
        if self.legacy_file is None:
            return
        lock = self.legacy_file.with_name(self.legacy_file.name + ".lock")
        for path in (self.legacy_file, lock):
            with suppress(OSError):  # harmless: the store's mark is what counts from now on
                path.unlink(missing_ok=True)


def read_counter_file(path: str | os.PathLike[str]) -> int | None:
    """The mark in a counter file of an earlier version (one number and a newline), None
    when there is no such file; `NonceError` when it is unreadable or corrupt."""
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise NonceError(f"cannot read nonce counter file {path}: {exc}") from None
    value = text.strip()
    if not value.isdigit() or not value.isascii() or not 1 <= int(value) <= COUNTER_MAX + 1:
        raise NonceError(f"nonce counter file {path} is corrupt (not a number in 1..2**64)")
    return int(value)
