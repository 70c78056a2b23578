"""JSON <-> WMDS value conversion for the REST API and the `wmds` command.

WMDS values are JSON objects that may also hold bytes (snapshots, images). JSON has no bytes,
so on the wire a bytes item travels as a one-field object ``{"$bytes": "<base64>"}`` (standard
base64 alphabet, with padding), in both directions. The field name ``$bytes`` is therefore
reserved: an object holding it must hold nothing else and its value must be valid base64, or
`from_json` raises `ValidationError` saying what is wrong.
"""

from __future__ import annotations

import binascii
from typing import Any

import pybase64

from wmds.core.errors import ValidationError

BYTES_FIELD = "$bytes"
BASE64_PATTERN = r"^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)?$"

# The rule above as JSON Schema (OpenAPI 3.1 components, referenced as #/components/schemas/...),
# so that a client or a schema-driven tester knows that `$bytes` is reserved at every depth.
SCHEMA_COMPONENTS: dict[str, dict[str, Any]] = {
    "Value": {
        "description": 'A value: a JSON object in which bytes travel as {"$bytes": "<base64>"}'
        " and no other object holds the field $bytes.",
        "type": "object",
        "propertyNames": {"not": {"const": BYTES_FIELD}},
        "additionalProperties": {"$ref": "#/components/schemas/ValueItem"},
    },
    "ValueItem": {
        "anyOf": [
            {"type": "null"},
            {"type": "boolean"},
            {"type": "number"},
            {"type": "string"},
            {"type": "array", "items": {"$ref": "#/components/schemas/ValueItem"}},
            {"$ref": "#/components/schemas/Bytes"},
            {"$ref": "#/components/schemas/Value"},
        ]
    },
    "Bytes": {
        "description": "Bytes, base64 (standard alphabet, padded).",
        "type": "object",
        "properties": {BYTES_FIELD: {"type": "string", "pattern": BASE64_PATTERN}},
        "required": [BYTES_FIELD],
        "additionalProperties": False,
    },
}
_DEPTH_MAX = 64  # deeper than the core allows (32): the core gives the precise message


def to_json(item: Any) -> Any:
    """A value as JSON-ready data: bytes become ``{"$bytes": base64}``; the rest is copied."""
    if isinstance(item, bytes | bytearray | memoryview):
        return {BYTES_FIELD: pybase64.b64encode(item).decode("ascii")}
    if isinstance(item, dict):
        return {str(name): to_json(element) for name, element in item.items()}
    if isinstance(item, list | tuple):
        return [to_json(element) for element in item]
    return item


def from_json(item: Any, path: str = "value") -> Any:
    """JSON data as a value: every ``{"$bytes": base64}`` becomes bytes.

    Raises `ValidationError` for a malformed ``$bytes`` object (other fields beside it, a
    value that is not a string, or not valid base64). Everything else is left for the core's
    own checks (`wmds.core.ids.check_value`).
    """
    return _from_json(item, path, 0)


def _from_json(item: Any, path: str, depth: int) -> Any:
    if depth > _DEPTH_MAX:
        raise ValidationError(f"{path} is nested too deep")
    if isinstance(item, dict):
        if BYTES_FIELD in item:
            return _decode_bytes(item, path)
        return {
            name: _from_json(element, f"{path}.{name}", depth + 1) for name, element in item.items()
        }
    if isinstance(item, list):
        return [
            _from_json(element, f"{path}[{index}]", depth + 1) for index, element in enumerate(item)
        ]
    return item


def _decode_bytes(item: dict[str, Any], path: str) -> bytes:
    if len(item) != 1:
        others = ", ".join(repr(name) for name in item if name != BYTES_FIELD)
        raise ValidationError(
            f'{path} is a {{"$bytes": ...}} object with other fields ({others}); a bytes item'
            f' is exactly {{"$bytes": "<base64>"}}'
        )
    text = item[BYTES_FIELD]
    if not isinstance(text, str):
        raise ValidationError(f'{path}."$bytes" must be a base64 string, got {type(text).__name__}')
    try:
        # pybase64 (SIMD): 3 MiB in 0.3 ms here, where binascii takes 23 ms on the loop
        return pybase64.b64decode(text.encode("ascii"), validate=True)
    except (UnicodeEncodeError, binascii.Error, ValueError) as exc:
        raise ValidationError(f'{path}."$bytes" is not valid base64 ({exc})') from None
