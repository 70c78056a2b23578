"""`StorageError`: the one error the storage layer raises on purpose, always naming the file."""

from __future__ import annotations

from wmds.core.errors import WmdsError


class StorageError(WmdsError):
    """A store file cannot be opened, read or written: not ours, too new, corrupt, in use, or
    holding another node's data. The message names the file and says what to do."""
