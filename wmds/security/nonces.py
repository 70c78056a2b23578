"""Nonce counters for sealing: never repeated for a sender, across restarts and crashes.

A `NonceSource` hands out the 64-bit counters that, with the sender's subkey, make each
datagram's AEAD nonce. `FileNonceSource` persists them without an fsync per datagram: it
reserves blocks of `block` counters by writing the start of the *next* block to a small file
(write a temporary file, fsync it, rename it over the old one, fsync the directory) before it
hands out the first counter of the current block. After a crash, even a SIGKILL or a power
loss after the rename, the next run starts at the reserved mark, above every counter the dead
run could have used; at most one block is skipped per restart. `MemoryNonceSource` is for tests
and for `--insecure`. Counters start at 1 and stop (`NonceError`) after 2**64 - 1.

The file holds one decimal number and a newline: the first counter a new run may use. It is
locked (``flock`` on ``FILE.lock``) while a source has it open, so two processes can never
draw counters from one file.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from types import TracebackType
from typing import Protocol

from wmds.core.errors import WmdsError

COUNTER_MAX = 2**64 - 1
DEFAULT_BLOCK = 65536


class NonceError(WmdsError):
    """The nonce counter file cannot be used, or the counters are exhausted."""


class NonceSource(Protocol):
    start: int  # the first counter of this run: every lower one may have been used before

    def next(self) -> int:
        """The next counter, never given out before for this sender; raises `NonceError`."""
        ...

    def close(self) -> None: ...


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


class FileNonceSource:
    """Counters persisted in blocks to `path` (in the node's data directory)."""

    def __init__(self, path: str | os.PathLike[str], *, block: int = DEFAULT_BLOCK) -> None:
        if block < 1:
            raise ValueError(f"block must be at least 1, not {block}")
        self.path = Path(path)
        self.block = block
        self._lock_fd: int | None = None
        self._lock()
        try:
            self.start = self._read()
        except BaseException:
            self.close()
            raise
        self._next = self.start
        self._reserved = self.start  # counters below this are covered by the file's mark

    def next(self) -> int:
        if self._lock_fd is None:
            raise NonceError(f"nonce counter file {self.path} is closed")
        counter = self._next
        if counter >= self._reserved:
            if counter > COUNTER_MAX:
                raise NonceError(
                    f"nonce counters of {self.path} are exhausted (2**64 - 1 used);"
                    " use a new team key or a new node id"
                )
            mark = min(counter + self.block, COUNTER_MAX + 1)
            self._write(mark)
            self._reserved = mark
        self._next = counter + 1
        return counter

    @property
    def reserved(self) -> int:
        """The mark on disk: the first counter the next run will use."""
        return self._reserved

    def close(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def __enter__(self) -> FileNonceSource:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"FileNonceSource({str(self.path)!r}, next={self._next}, reserved={self._reserved})"

    # -- the file ------------------------------------------------------------------------

    def _lock(self) -> None:
        lock_path = self.path.with_name(self.path.name + ".lock")
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o600)
        except OSError as exc:
            raise NonceError(f"cannot open nonce lock file {lock_path}: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise NonceError(
                f"nonce counter file {self.path} is in use by another process:"
                " a data directory belongs to one running node"
            ) from None
        self._lock_fd = fd

    def _read(self) -> int:
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError:
            return 1
        except (OSError, UnicodeDecodeError) as exc:
            raise NonceError(f"cannot read nonce counter file {self.path}: {exc}") from None
        value = text.strip()
        if not value.isdigit() or not value.isascii() or not 1 <= int(value) <= COUNTER_MAX + 1:
            raise NonceError(
                f"nonce counter file {self.path} is corrupt (it should hold one number in"
                f" 1..2**64, not {text[:40]!r}); starting over could reuse nonces, so fix it by"
                " hand with a number above any counter used, or give the node a new id"
            )
        return int(value)

    def _write(self, mark: int) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as file:
                file.write(f"{mark}\n".encode("ascii"))
                file.flush()
                os.fsync(file.fileno())
            os.replace(tmp, self.path)
            dir_fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except OSError as exc:
            raise NonceError(
                f"cannot reserve nonce counters in {self.path}: {exc.strerror or exc}"
            ) from None
