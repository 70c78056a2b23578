"""Value types of the data model: node ids, topics, tree-structured keys and JSON-object values.

Each `check_*` function returns its argument unchanged when it is valid and raises
`ValidationError` (or `LimitError` for sizes) with a message a user can act on otherwise.
"""

from __future__ import annotations

import math
import re
from typing import Any

from wmds.core.errors import LimitError, ValidationError

NODE_ID_MAX = 32
EPOCH_DIGITS_MAX = 10  # an epoch is below 2**30
ORIGIN_MAX = NODE_ID_MAX + 1 + EPOCH_DIGITS_MAX
TOPIC_MAX = 32
KEY_MAX = 256
KEY_DEPTH_MAX = 16
VALUE_DEPTH_MAX = 32
FIELD_NAME_MAX = 256

_NODE_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_TOPIC_RE = re.compile(r"[a-z][a-z0-9._-]*")
_SEGMENT_RE = re.compile(r"[A-Za-z0-9._:@+=~-]+")

# A JSON object, possibly holding bytes (snapshots); `None` in a record means a tombstone.
Value = dict[str, Any]


def check_node_id(node_id: object) -> str:
    """A node id: 1 to 32 characters of letters, digits, '.', '_' or '-', starting alphanumeric."""
    if not isinstance(node_id, str) or not node_id:
        raise ValidationError(f"node id must be a non-empty string, got {node_id!r}")
    if len(node_id) > NODE_ID_MAX:
        raise ValidationError(f"node id {node_id[:40]!r} is longer than {NODE_ID_MAX} characters")
    if not _NODE_ID_RE.fullmatch(node_id):
        raise ValidationError(
            f"node id {node_id!r} may hold only letters, digits, '.', '_' and '-',"
            " and must start with a letter or digit"
        )
    return node_id


def origin_of(node_id: str, epoch: int) -> str:
    """The origin id of the dots a node writes in `epoch`: its node id in epoch 0, then
    ``<node id>.<epoch>`` (a node that stopped uncleanly writes under a new origin)."""
    if not 0 <= epoch < 2**30:
        raise ValidationError(f"epoch must be in 0..2**30, got {epoch!r}")
    return check_node_id(node_id) if epoch == 0 else f"{check_node_id(node_id)}.{epoch}"


def check_origin(origin: object) -> str:
    """The origin of a dot: a node id, possibly followed by '.' and an epoch (`origin_of`)."""
    if isinstance(origin, str) and NODE_ID_MAX < len(origin) <= ORIGIN_MAX:
        head, _, epoch = origin.rpartition(".")
        if head and epoch.isdecimal() and epoch.isascii() and len(epoch) <= EPOCH_DIGITS_MAX:
            check_node_id(head)
            return origin
    return check_node_id(origin)


def check_topic(topic: object) -> str:
    """A topic: 1 to 32 characters of lower-case letters, digits, '.', '_' or '-', starting a-z."""
    if not isinstance(topic, str) or not topic:
        raise ValidationError(f"topic must be a non-empty string, got {topic!r}")
    if len(topic) > TOPIC_MAX:
        raise ValidationError(f"topic {topic[:40]!r} is longer than {TOPIC_MAX} characters")
    if not _TOPIC_RE.fullmatch(topic):
        raise ValidationError(
            f"topic {topic!r} may hold only lower-case letters, digits, '.', '_' and '-',"
            " and must start with a letter"
        )
    return topic


def check_key(key: object) -> str:
    """A tree-structured key such as '/nodes/o1/location'.

    It starts with '/', has 1 to 16 non-empty segments of letters, digits and ``._:@+=~-``,
    no trailing '/', and at most 256 characters.
    """
    if not isinstance(key, str):
        raise ValidationError(f"key must be a string, got {type(key).__name__}")
    if len(key) > KEY_MAX:
        raise ValidationError(f"key {key[:40]!r}... is longer than {KEY_MAX} characters")
    if not key.startswith("/") or key == "/":
        raise ValidationError(f"key {key!r} must start with '/' and name at least one segment")
    segments = key[1:].split("/")
    if len(segments) > KEY_DEPTH_MAX:
        raise ValidationError(f"key {key!r} is deeper than {KEY_DEPTH_MAX} segments")
    for segment in segments:
        if not segment:
            raise ValidationError(f"key {key!r} has an empty segment (a doubled or trailing '/')")
        if not _SEGMENT_RE.fullmatch(segment):
            raise ValidationError(
                f"key segment {segment!r} of {key!r} may hold only letters, digits and ._:@+=~-"
            )
    return key


def check_prefix(prefix: object) -> str:
    """A key prefix for `keys()`: '/' (everything) or a valid key naming a subtree."""
    if prefix == "/":
        return "/"
    if isinstance(prefix, str) and prefix.endswith("/"):
        prefix = prefix[:-1]
    return check_key(prefix)


def key_in_subtree(key: str, prefix: str) -> bool:
    """True when `key` is `prefix` itself or lies under it in the key tree."""
    if prefix == "/":
        return True
    return key == prefix or key.startswith(prefix + "/")


def check_value(value: object) -> Value:
    """A JSON object: str field names; null, bool, int, finite float, str, bytes, list, dict."""
    if not isinstance(value, dict):
        raise ValidationError(f"value must be a JSON object (dict), got {type(value).__name__}")
    if not _plainly_valid(value, 0):
        _check_item(value, "value", 0)  # says what is wrong (or accepts subclasses)
    return value


def _plainly_valid(item: object, depth: int) -> bool:
    """The fast check of the common case (exact built-in types), building no error paths."""
    kind = type(item)
    if kind is str:
        return item.isascii() or _encodable(item)  # type: ignore[attr-defined, arg-type]
    if kind is int:
        return -(2**63) <= item < 2**64  # type: ignore[operator]
    if kind is float:
        return math.isfinite(item)  # type: ignore[arg-type]
    if item is None or kind is bool or kind is bytes:
        return True
    if depth >= VALUE_DEPTH_MAX:
        return False
    if kind is dict:
        for name, element in item.items():  # type: ignore[attr-defined]
            if (
                type(name) is not str
                or len(name) > FIELD_NAME_MAX
                or not (name.isascii() or _encodable(name))
                or not _plainly_valid(element, depth + 1)
            ):
                return False
        return True
    if kind is list:
        return all(_plainly_valid(element, depth + 1) for element in item)  # type: ignore[attr-defined]
    return False


def _encodable(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _check_item(item: object, path: str, depth: int) -> None:
    if depth > VALUE_DEPTH_MAX:
        raise ValidationError(f"{path} is nested deeper than {VALUE_DEPTH_MAX} levels")
    if item is None or isinstance(item, bool | bytes):
        return
    if isinstance(item, str):
        _check_text(item, path)
        return
    if isinstance(item, int):
        if not -(2**63) <= item < 2**64:
            raise ValidationError(f"{path} = {item} does not fit in 64 bits")
        return
    if isinstance(item, float):
        if not math.isfinite(item):
            raise ValidationError(f"{path} = {item} is not a finite number (JSON has no NaN/inf)")
        return
    if isinstance(item, list):
        for index, element in enumerate(item):
            _check_item(element, f"{path}[{index}]", depth + 1)
        return
    if isinstance(item, dict):
        for name, element in item.items():
            if not isinstance(name, str):
                raise ValidationError(f"{path} has a non-string field name {name!r}")
            if len(name) > FIELD_NAME_MAX:
                raise ValidationError(f"{path} has a field name longer than {FIELD_NAME_MAX}")
            _check_text(name, f"field name of {path}")
            _check_item(element, f"{path}.{name}", depth + 1)
        return
    raise ValidationError(f"{path} has type {type(item).__name__}, which JSON cannot hold")


def _check_text(text: str, path: str) -> None:
    if not text.isascii():
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:
            raise ValidationError(
                f"{path} is not valid Unicode text (it holds a lone surrogate)"
            ) from None


def check_size(size: int, limit: int, what: str) -> None:
    """Raise `LimitError` when `size` bytes exceed `limit`, saying both in readable units."""
    if size > limit:
        raise LimitError(
            f"{what} is {size} bytes ({format_bytes(size)}), over the limit of"
            f" {limit} bytes ({format_bytes(limit)})"
        )


def format_bytes(size: int) -> str:
    """'512 B', '3.2 KiB', '4.0 MiB'."""
    if size < 1024:
        return f"{size} B"
    if size < 1024 * 1024:
        return f"{size / 1024:.1f} KiB"
    return f"{size / (1024 * 1024):.1f} MiB"
