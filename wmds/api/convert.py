"""The JSON forms of the node's state in the REST API: items, siblings, dots, watch events.

Shared by the routes (`wmds.api.app`) and the watch streams (`wmds.api.watches`); values
appear as JSON objects with bytes as ``{"$bytes": base64}`` (`wmds.api.values`), dots as
``"node:counter"``, contexts as `WM-Context` tokens (`wmds.api.context_token`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from wmds.api.context_token import context_token
from wmds.api.values import to_json
from wmds.core.events import KeyChanged
from wmds.core.record import Entry, Record
from wmds.core.vclock import VersionVector

Writers = Callable[[str], dict[str, Any]]
"""The writer of a dot's origin as JSON: ``{"id", "name", "role", "verified"}``."""


def unknown_writer(origin: str) -> dict[str, Any]:
    """The writer JSON of an origin nothing is known about (no lookup given)."""
    head, _, epoch = origin.rpartition(".")
    member = head if head and epoch.isdecimal() else origin
    return {"id": member, "name": "", "role": "", "verified": False}


def dot_text(record: Record) -> str:
    return f"{record.dot[0]}:{record.dot[1]}"


def sibling_json(
    record: Record, *, omit_value: bool = False, writers: Writers = unknown_writer
) -> dict[str, Any]:
    value = None if record.value is None or omit_value else to_json(record.value)
    return {
        "value": value,
        "dot": dot_text(record),
        "tombstone": record.value is None,
        "writer": writers(record.dot[0]),
    }


def token_of(topic: str, key: str, entry: Entry | None) -> str:
    """The `WM-Context` token of a read of `key` that returned `entry` (None: nothing)."""
    return context_token(topic, key, entry.context if entry is not None else VersionVector())


def item_json(
    entry: Entry, *, omit_over: int | None = None, writers: Writers = unknown_writer
) -> dict[str, Any]:
    """An item (`wmds.api.models.ItemBody`). With `omit_over`, values that encode to more
    than that many bytes (every version's, counted once) are left out: ``value_omitted`` is
    true and the values are null (the answer of a write: its client has the value)."""
    winner = entry.versions[0]
    values = [version.value for version in entry.versions if version.value is not None]
    omit = omit_over is not None and encoded_size_over(values, omit_over)
    return {
        "topic": entry.topic,
        "key": entry.key,
        "value": None if winner.value is None or omit else to_json(winner.value),
        "value_omitted": omit,
        "dot": dot_text(winner),
        "tombstone": winner.value is None,
        "writer": writers(winner.dot[0]),
        "siblings": [
            sibling_json(version, omit_value=omit, writers=writers) for version in entry.versions
        ],
        "context": token_of(entry.topic, entry.key, entry),
    }


def change_json(
    change: KeyChanged, *, omit_values: bool = False, writers: Writers = unknown_writer
) -> dict[str, Any]:
    """A watch event (`wmds.api.models.WatchEvent`). With `omit_values` it is a notice: the
    values of the winner and of every sibling are null and ``value_omitted`` is true (the
    client GETs the item); dots, tombstones and the context are kept."""
    entry = change.entry
    versions = entry.versions if entry is not None else ()
    winner = versions[0] if versions else None
    omitted = omit_values and any(version.value is not None for version in versions)
    value = None
    if winner is not None and winner.value is not None and not omitted:
        value = to_json(winner.value)
    return {
        "topic": change.topic,
        "key": change.key,
        "value": value,
        "value_omitted": omitted,
        "dot": None if winner is None else dot_text(winner),
        "deleted": all(version.value is None for version in versions),
        "writer": None if winner is None else writers(winner.dot[0]),
        "siblings": [
            sibling_json(version, omit_value=omitted, writers=writers) for version in versions
        ],
        "local": bool(change.local),
        "context": token_of(change.topic, change.key, entry),
    }


def encoded_size_over(item: Any, limit: int) -> bool:
    """True when `item` (a value, or several) certainly takes more than `limit` bytes as
    JSON, bytes counted as their base64; a quick walk that stops once past the limit. It
    never says True for less (strings count their characters: escapes only add)."""
    total = 0
    stack = [item]
    while stack:
        element = stack.pop()
        if isinstance(element, bytes | bytearray | memoryview):
            total += 4 * ((len(element) + 2) // 3) + 14  # {"$bytes":"..."}
        elif isinstance(element, str):
            total += len(element) + 2
        elif isinstance(element, dict):
            total += 2 + len(element)
            for name, value in element.items():
                total += len(name) + 3
                stack.append(value)
        elif isinstance(element, list | tuple):
            total += 2 + len(element)
            stack.extend(element)
        else:
            total += 1
        if total > limit:
            return True
    return False
