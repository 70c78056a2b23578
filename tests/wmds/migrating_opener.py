"""An opener for the migration crash test: opens an old store and can stop inside its upgrade.

Run as ``python migrating_opener.py PATH STOP``. It opens the store at PATH with
`SqliteStorage` (which upgrades an older schema), watching the statements SQLite runs. When
STOP is the first word of a statement of the upgrade (``CREATE``, ``INSERT``, ``DROP``,
``ALTER``, ``UPDATE``), it prints ``in STATEMENT`` (flushed) from SQLite's progress handler,
while that statement runs, and blocks there; with STOP ``begin`` it prints ``begun`` as the
upgrade's first statement starts and goes on. Once the store is open it prints ``opened`` and
waits. The parent test kills it with SIGKILL; it exits by itself after `LIMIT` s as a safety
net.
"""

from __future__ import annotations

import sqlite3
import sys
import time
from typing import Any

from wmds.storage import SqliteStorage

LIMIT = 60.0
UPGRADE = ("CREATE", "INSERT", "DROP", "ALTER", "UPDATE")


def main(path: str, stop: str) -> None:
    out = sys.stdout
    current = [""]  # the first word of the statement running
    begun = [False]
    connect = sqlite3.connect

    def traced(*args: Any, **kwargs: Any) -> sqlite3.Connection:
        conn = connect(*args, **kwargs)
        conn.set_trace_callback(on_statement)
        conn.set_progress_handler(on_progress, 1)
        return conn

    def on_statement(statement: str) -> None:
        word = statement.split(maxsplit=1)[0].upper()
        if stop == "begin" and word in UPGRADE and not begun[0]:
            begun[0] = True
            out.write("begun\n")
            out.flush()
        current[0] = word

    def on_progress() -> int:
        if current[0] == stop:
            out.write(f"in {stop}\n")
            out.flush()
            time.sleep(LIMIT)  # killed in the middle of the statement
        return 0

    sqlite3.connect = traced  # type: ignore[assignment]
    storage = SqliteStorage(path)
    out.write("opened\n")
    out.flush()
    time.sleep(LIMIT)
    storage.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
