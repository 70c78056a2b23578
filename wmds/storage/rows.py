"""Row encoding for the storage layer: records and knowledge to SQLite values and back.

Pure functions, no SQL. Values and contexts are msgpack BLOBs (the codec's `packb`, so bytes
stay bytes; `record_rows` takes a reused packer from `new_packer`, byte for byte the same); a
tombstone's value is NULL, so an empty object ``{}`` is never mistaken for one. Knowledge
exceptions are stored as inclusive runs ``[first, last, first, last, ...]`` (NULL when there are
none). Decoding checks types and ranges and raises `RowError` (a `ValueError`) on anything a
WMDS never writes; the SQLite backend turns it into a `StorageError` naming the file.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import msgpack

from wmds.core.codec import MAX_COUNTER, packb, to_runs
from wmds.core.dot import Dot
from wmds.core.errors import ValidationError
from wmds.core.ids import check_key, check_origin
from wmds.core.knowledge import Knowledge
from wmds.core.record import SIGNATURE_SIZE, Record
from wmds.core.vclock import VersionVector

# (topic, origin, counter, key, value or NULL for a tombstone, context, signature or NULL)
RecordRow = tuple[str, str, int, str, bytes | None, bytes, bytes | None]
# per origin: (base, exceptions as packed runs or NULL)
KnowledgeRow = tuple[int, bytes | None]


Pack = Callable[[object], bytes]


class RowError(ValueError):
    """A stored row does not hold what a WMDS writes."""


def new_packer() -> Pack:
    """A packer giving what `packb` gives, without making one per value; not thread-safe:
    one per storage (a storage's connection is used from one thread)."""
    return msgpack.Packer(use_bin_type=True).pack


def record_row(record: Record, pack: Pack = packb) -> RecordRow:
    value = None if record.value is None else pack(record.value)
    dot = record.dot
    context = record.context
    return (
        record.topic,
        dot.node,
        dot.counter,
        record.key,
        value,
        pack(context.counters() if not context.dots else _context_blob(context)),
        record.signature,
    )


def record_rows(records: Iterable[Record], pack: Pack) -> list[RecordRow]:
    """The rows of a batch of records (one `executemany`)."""
    return [record_row(record, pack) for record in records]


def _context_blob(context: VersionVector) -> object:
    """A context as stored: its counters, or [counters, [[origin, counter], ...]] when it
    covers dots beyond them."""
    if not context.dots:
        return context.counters()
    return [context.counters(), [list(dot) for dot in sorted(context.dots)]]


def record_from_row(
    topic: str, origin: object, counter: object, key: object, value: object, context: object,
    signature: object = None,
) -> Record:  # fmt: skip
    try:
        origin_ = check_origin(origin)
        key_ = check_key(key)
    except ValidationError as exc:
        raise RowError(str(exc)) from None
    counter_ = _counter(counter, "record counter")
    if counter_ == 0:
        raise RowError("record counter is 0")
    decoded_value: dict[str, Any] | None = None
    if value is not None:
        item = _unpack(value, "value")
        if not isinstance(item, dict):
            raise RowError(f"value is a {type(item).__name__}, not an object")
        decoded_value = item
    context_ = _context(_unpack(context, "context"))
    if context_.max_counter(origin_) >= counter_:
        raise RowError("context covers the record's own dot")
    if signature is not None and not (
        isinstance(signature, bytes) and len(signature) == SIGNATURE_SIZE
    ):
        raise RowError(f"signature is not {SIGNATURE_SIZE} bytes")
    return Record(topic, key_, decoded_value, Dot(origin_, counter_), context_, signature)


def _context(raw: object) -> VersionVector:
    beyond: list[Any] = []
    if isinstance(raw, list):
        if len(raw) != 2 or not isinstance(raw[1], list):
            raise RowError("context is neither a map nor [map, dots]")
        raw, beyond = raw
    if not isinstance(raw, dict):
        raise RowError("context is not a map")
    entries: dict[str, int] = {}
    dots: list[Dot] = []
    try:
        for node, seen in raw.items():
            entries[check_origin(node)] = _counter(seen, "context counter")
        for item in beyond:
            if not isinstance(item, list) or len(item) != 2:
                raise RowError("context dot is not [origin, counter]")
            dots.append(Dot(check_origin(item[0]), _counter(item[1], "context dot")))
    except ValidationError as exc:
        raise RowError(f"context: {exc}") from None
    return VersionVector(entries, dots)


def knowledge_rows(knowledge: Knowledge) -> dict[str, KnowledgeRow]:
    """The rows of a knowledge, by origin."""
    rows: dict[str, KnowledgeRow] = {}
    for node, base, exceptions in knowledge.entries():
        runs = to_runs(exceptions)
        rows[node] = (base, packb(runs) if runs else None)
    return rows


def knowledge_from_rows(rows: Iterable[tuple[object, object, object]]) -> Knowledge:
    """Rebuild a knowledge from (origin, base, exceptions) rows."""
    entries = []
    for origin, base, blob in rows:
        try:
            node = check_origin(origin)
        except ValidationError as exc:
            raise RowError(f"knowledge: {exc}") from None
        base_ = _counter(base, "knowledge base")
        exceptions: list[int] = []
        if blob is not None:
            runs = _unpack(blob, "knowledge exceptions")
            if not isinstance(runs, list) or len(runs) % 2:
                raise RowError(f"knowledge exceptions of {node} are not runs")
            previous = base_
            for i in range(0, len(runs), 2):
                first = _counter(runs[i], "knowledge exception")
                last = _counter(runs[i + 1], "knowledge exception")
                if not previous < first <= last:
                    raise RowError(f"knowledge exceptions of {node} are out of order")
                exceptions.extend(range(first, last + 1))
                previous = last
        entries.append((node, base_, tuple(exceptions)))
    return Knowledge.from_entries(entries)


def _counter(value: object, what: str) -> int:
    if type(value) is not int or not 0 <= value <= MAX_COUNTER:
        raise RowError(f"{what} {value!r} is not an integer in 0..{MAX_COUNTER}")
    return value


def _unpack(blob: object, what: str) -> Any:
    if not isinstance(blob, bytes):
        raise RowError(f"{what} is a {type(blob).__name__}, not a BLOB")
    try:
        return msgpack.unpackb(blob, raw=False, use_list=True, strict_map_key=True, ext_hook=_ext)
    except RowError:
        raise
    except Exception as exc:  # msgpack raises many types on garbage
        raise RowError(f"{what} is not valid msgpack ({type(exc).__name__})") from None


def _ext(code: int, data: bytes) -> object:
    raise RowError(f"msgpack extension type {code}")
