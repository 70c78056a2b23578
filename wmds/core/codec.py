"""Datagram codec: a versioned msgpack envelope, and strict validation of every decoded field.

Every datagram is a msgpack array ``[version, type, sender, ...]``. `decode` raises only
`DecodeError`, whose `reason` names the drop counter ("malformed", "version", "type",
"invalid", "oversize"). docs/wire-protocol.md describes each message type byte by byte.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import msgpack

from wmds.core.dot import Dot
from wmds.core.errors import DecodeError, ValidationError
from wmds.core.ids import check_key, check_node_id, check_origin, check_topic, check_value
from wmds.core.knowledge import Knowledge
from wmds.core.messages import (
    Address,
    Beacon,
    Busy,
    End,
    Fragment,
    Leave,
    Message,
    Nack,
    Records,
    Request,
    TopicDigest,
)
from wmds.core.record import SIGNATURE_SIZE, Record
from wmds.core.vclock import VersionVector

VERSION = 1

T_BEACON = 1
T_RECORDS = 2
T_REQUEST = 3
T_END = 4
T_FRAGMENT = 5
T_NACK = 6
T_BUSY = 7
T_LEAVE = 8

TYPE_NAMES = {
    T_BEACON: "beacon",
    T_RECORDS: "records",
    T_REQUEST: "request",
    T_END: "end",
    T_FRAGMENT: "fragment",
    T_NACK: "nack",
    T_BUSY: "busy",
    T_LEAVE: "leave",
}

MAX_COUNTER = 2**63 - 1
SIGNED_STRIDE = 5  # elements of one record in a signed run (the fifth: its signature)
TEXT_MAX = 64  # name, role, JAUS id, host
CONTEXT_MAX = 4096  # origins in one record's context
CONTEXT_DOTS_MAX = 4096  # dots beyond the counters in one record's context
KNOWLEDGE_ORIGINS_MAX = 65536  # origins in one knowledge
# Exceptions expanded from one knowledge, in all: a few bytes of runs can name millions of
# counters, so this bounds what one request or End can make a receiver allocate.
KNOWLEDGE_EXCEPTIONS_MAX = 100_000

_ARRAY_HEADER_MAX = 5  # bytes of the largest msgpack array header


def packb(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def value_size(value: object) -> int:
    """Encoded size of a value, the figure the record size limit applies to."""
    return len(packb(value))


def _array_header(n: int) -> bytes:
    if n <= 15:
        return bytes([0x90 | n])
    if n <= 0xFFFF:
        return b"\xdc" + n.to_bytes(2, "big")
    return b"\xdd" + n.to_bytes(4, "big")


# -- encoding --------------------------------------------------------------------------------


def encode_beacon(beacon: Beacon) -> bytes:
    address = list(beacon.address) if beacon.address is not None else None
    topics = [[d.topic, d.count, d.hash] for d in beacon.topics]
    return packb(
        [
            VERSION,
            T_BEACON,
            beacon.sender,
            beacon.name,
            beacon.role,
            beacon.jaus_id,
            address,
            beacon.interval_ms,
            beacon.part,
            beacon.parts,
            topics,
        ]
    )


def to_runs(ascending: Iterable[int]) -> list[int]:
    """Ascending integers as inclusive runs [first, last, first, last, ...]."""
    runs: list[int] = []
    for value in ascending:
        if runs and value == runs[-1] + 1:
            runs[-1] = value
        else:
            runs.extend((value, value))
    return runs


def encode_knowledge(knowledge: Knowledge) -> list[Any]:
    return [[node, base, to_runs(exceptions)] for node, base, exceptions in knowledge.entries()]


def encode_request(request: Request) -> bytes:
    return packb(
        [
            VERSION,
            T_REQUEST,
            request.sender,
            request.topic,
            request.req_id,
            encode_knowledge(request.knowledge),
        ]
    )


def encode_end(end: End) -> bytes:
    return packb(
        [
            VERSION,
            T_END,
            end.sender,
            end.topic,
            end.req_id,
            end.batches,
            encode_knowledge(end.knowledge),
        ]
    )


def encode_fragments(sender: str, msg_id: int, data: bytes, chunk_size: int) -> list[bytes]:
    """The Fragment datagrams of `data` cut in `chunk_size` pieces: byte for byte what
    `encode_fragment` makes of each, with the parts they share packed once (a 3 MiB
    snapshot is thousands of fragments)."""
    total = -(-len(data) // chunk_size)
    head = b"\x97" + packb(VERSION) + packb(T_FRAGMENT) + packb(sender) + packb(msg_id)
    total_part = packb(total)
    out = []
    for index in range(total):
        chunk = data[index * chunk_size : (index + 1) * chunk_size]
        size = len(chunk)
        if size < 0x100:
            bin_head = b"\xc4" + size.to_bytes(1, "big")
        elif size < 0x10000:
            bin_head = b"\xc5" + size.to_bytes(2, "big")
        else:
            bin_head = b"\xc6" + size.to_bytes(4, "big")
        out.append(b"".join((head, _small_uint(index), total_part, bin_head, chunk)))
    return out


def _small_uint(value: int) -> bytes:
    """`packb(value)` for 0 <= value < 2**16, without a msgpack call."""
    if value < 0x80:
        return bytes((value,))
    if value < 0x100:
        return bytes((0xCC, value))
    return b"\xcd" + value.to_bytes(2, "big")


def encode_fragment(fragment: Fragment) -> bytes:
    return packb(
        [
            VERSION,
            T_FRAGMENT,
            fragment.sender,
            fragment.msg_id,
            fragment.index,
            fragment.total,
            fragment.chunk,
        ]
    )


def encode_busy(busy: Busy) -> bytes:
    return packb([VERSION, T_BUSY, busy.sender, busy.topic, busy.req_id, busy.retry_ms])


def encode_leave(leave: Leave) -> bytes:
    return packb([VERSION, T_LEAVE, leave.sender])


def encode_nack(nack: Nack) -> bytes:
    runs = to_runs(sorted(set(nack.missing)))
    return packb([VERSION, T_NACK, nack.sender, nack.msg_id, runs])


def _context_item(context: VersionVector, origin: str) -> object:
    counters = (
        {("" if node == origin else node): counter for node, counter in context.items()}
        if context
        else None
    )
    if not context.dots:
        return counters
    beyond: dict[str, list[int]] = {}
    for node, counter in sorted(context.dots):
        beyond.setdefault("" if node == origin else node, []).append(counter)
    return [counters, {node: to_runs(counters_) for node, counters_ in beyond.items()}]


SIGNING_DOMAIN = b"wmds-record-v1\0"


def signing_bytes(record: Record) -> bytes:
    """What a record's writer signs: its topic, key, value, dot and context, in one canonical
    encoding (origins in full, counters and dots beyond sorted), after a domain prefix."""
    context = record.context
    counters = sorted(context.counters().items())
    beyond = sorted(context.dots)
    return SIGNING_DOMAIN + packb(
        [
            record.topic,
            record.key,
            record.value,
            record.dot.node,
            record.dot.counter,
            [list(item) for item in counters],
            [list(dot) for dot in beyond],
        ]
    )


def encode_records(
    sender: str,
    topic: str,
    req_id: int,
    seq: int,
    records: Sequence[Record],
    max_size: int,
) -> list[bytes]:
    """Pack records into as few Records messages as fit `max_size` bytes each.

    Records are grouped in runs by origin with counters as deltas, so a batch costs little
    more than its keys and values. A record too large for a datagram on its own comes back
    as a message of its own, larger than `max_size`: the caller fragments it. Sequence
    numbers run from `seq` upwards, one per message returned.
    """
    ordered = sorted(records, key=lambda r: r.dot)
    # One packer for the whole batch (msgpack.packb makes one, with its buffer, per call);
    # local, so encoding stays thread-safe. Output is byte-identical.
    pack = msgpack.Packer(use_bin_type=True).pack
    prefix_parts = [pack(VERSION), pack(T_RECORDS), pack(sender), pack(topic), pack(req_id)]
    fixed = _ARRAY_HEADER_MAX + sum(len(p) for p in prefix_parts) + 9 + _ARRAY_HEADER_MAX
    messages: list[bytes] = []
    runs: list[tuple[tuple[str, bool], list[bytes]]] = []  # (origin, signed), items
    size = fixed
    last_counter = 0

    def flush() -> None:
        nonlocal runs, size
        if not runs:
            return
        body = bytearray(_array_header(7))
        for part in prefix_parts:
            body += part
        body += pack(seq + len(messages))
        body += _array_header(len(runs))
        for (origin, signed), items in runs:
            body += _array_header(3 if signed else 2)
            body += pack(origin)
            body += _array_header(len(items))
            for item in items:
                body += item
            if signed:
                body += pack(SIGNED_STRIDE)
        messages.append(bytes(body))
        runs = []
        size = fixed

    for record in ordered:
        origin = record.dot.node
        run = (origin, record.signature is not None)
        new_run = not runs or runs[-1][0] != run
        delta = record.dot.counter if new_run else record.dot.counter - last_counter
        items = _record_items(record, delta, origin, pack)
        # A new run adds a 2- or 3-array header, the origin, an items-array header and the
        # stride of a signed run.
        run_cost = len(pack(origin)) + 2 * _ARRAY_HEADER_MAX + 1
        cost = sum(len(i) for i in items) + (run_cost if new_run else 0)
        if runs and size + cost > max_size:
            flush()
            new_run = True
            items = _record_items(record, record.dot.counter, origin, pack)
            cost = sum(len(i) for i in items) + run_cost
        if new_run:
            runs.append((run, []))
        runs[-1][1].extend(items)
        size += cost
        last_counter = record.dot.counter
    flush()
    return messages


def _record_items(
    record: Record, delta: int, origin: str, pack: Callable[[object], bytes] = packb
) -> list[bytes]:
    """The encoded elements of one record in a run: key, value, counter delta, context, and
    in a signed run the signature."""
    items = [
        pack(record.key),
        pack(record.value),
        pack(delta),
        pack(_context_item(record.context, origin)),
    ]
    if record.signature is not None:
        items.append(pack(record.signature))
    return items


def encode(message: Message, max_size: int = 1 << 30) -> bytes:
    """Encode one message (Records must fit one message: use `encode_records` to split)."""
    if isinstance(message, Beacon):
        return encode_beacon(message)
    if isinstance(message, Request):
        return encode_request(message)
    if isinstance(message, End):
        return encode_end(message)
    if isinstance(message, Fragment):
        return encode_fragment(message)
    if isinstance(message, Nack):
        return encode_nack(message)
    if isinstance(message, Busy):
        return encode_busy(message)
    if isinstance(message, Leave):
        return encode_leave(message)
    encoded = encode_records(
        message.sender, message.topic, message.req_id, message.seq, message.records, max_size
    )
    if len(encoded) != 1:
        raise ValueError("records do not fit one message; use encode_records")
    return encoded[0]


# -- decoding --------------------------------------------------------------------------------


def peek_type(data: bytes) -> str:
    """The message type name of a datagram without full validation ('unknown' if unreadable)."""
    if len(data) >= 3 and data[0] & 0xF0 == 0x90 and data[1] == VERSION:
        return TYPE_NAMES.get(data[2], "unknown")
    return "unknown"


def decode(data: bytes, max_size: int) -> Message:
    """Decode and validate one datagram or reassembled message of at most `max_size` bytes."""
    if len(data) > max_size:
        raise DecodeError("oversize", f"{len(data)} bytes > {max_size}")
    try:
        obj = msgpack.unpackb(
            data,
            raw=False,
            use_list=True,
            strict_map_key=True,
            ext_hook=_reject_ext,
        )
    except DecodeError:
        raise
    except Exception as exc:  # msgpack raises many types on garbage; all mean the same here
        raise DecodeError("malformed", type(exc).__name__) from None
    if not isinstance(obj, list) or len(obj) < 3:
        raise DecodeError("malformed", "not an envelope")
    if obj[0] != VERSION or type(obj[0]) is not int:
        raise DecodeError("version", f"unsupported version {obj[0]!r}")
    kind = obj[1]
    if type(kind) is not int:
        raise DecodeError("type", f"message type {kind!r} is not an integer")
    try:
        sender = check_node_id(obj[2])
        if kind == T_BEACON:
            return _decode_beacon(sender, obj)
        if kind == T_RECORDS:
            return _decode_records(sender, obj)
        if kind == T_REQUEST:
            _expect(len(obj) == 6, "request length")
            return Request(sender, check_topic(obj[3]), _uint(obj[4]), _knowledge(obj[5]))
        if kind == T_END:
            _expect(len(obj) == 7, "end length")
            return End(
                sender, check_topic(obj[3]), _uint(obj[4]), _uint(obj[5]), _knowledge(obj[6])
            )
        if kind == T_FRAGMENT:
            return _decode_fragment(sender, obj)
        if kind == T_NACK:
            _expect(len(obj) == 5, "nack length")
            missing = _expand_runs(obj[4], 0xFFFF)
            _expect(not missing or missing[-1] < 0xFFFF, "nack index")
            return Nack(sender, _uint(obj[3]), tuple(missing))
        if kind == T_BUSY:
            _expect(len(obj) == 6, "busy length")
            return Busy(sender, check_topic(obj[3]), _uint(obj[4]), _uint(obj[5], 3_600_000))
        if kind == T_LEAVE:
            _expect(len(obj) == 3, "leave length")
            return Leave(sender)
    except ValidationError as exc:
        raise DecodeError("invalid", str(exc)) from None
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:
        raise DecodeError("invalid", f"{type(exc).__name__}: {exc}") from None
    raise DecodeError("type", f"unknown message type {kind!r}")


def _reject_ext(code: int, data: bytes) -> object:
    raise DecodeError("malformed", f"msgpack extension type {code}")


def _expect(condition: bool, what: str) -> None:
    if not condition:
        raise ValidationError(f"bad {what}")


def _uint(value: object, limit: int = MAX_COUNTER) -> int:
    if type(value) is not int or not 0 <= value <= limit:
        raise ValidationError(f"expected an integer in 0..{limit}, got {value!r}")
    return value


def _text(value: object) -> str:
    if not isinstance(value, str) or len(value) > TEXT_MAX:
        raise ValidationError(f"expected a string of at most {TEXT_MAX} characters")
    return value


def _address(value: object) -> Address | None:
    if value is None:
        return None
    _expect(isinstance(value, list) and len(value) == 2, "address")
    assert isinstance(value, list)
    return _text(value[0]), _uint(value[1], 0xFFFF)


def _decode_beacon(sender: str, obj: list[Any]) -> Beacon:
    _expect(len(obj) == 11, "beacon length")
    parts = _uint(obj[9], 255)
    part = _uint(obj[8], 255)
    _expect(parts >= 1 and part < parts, "beacon part")
    topics_raw = obj[10]
    _expect(isinstance(topics_raw, list) and len(topics_raw) <= 256, "beacon topics")
    topics = []
    for item in topics_raw:
        _expect(isinstance(item, list) and len(item) == 3, "topic digest")
        digest = item[2]
        _expect(isinstance(digest, bytes) and len(digest) == 8, "digest hash")
        topics.append(TopicDigest(check_topic(item[0]), _uint(item[1]), digest))
    return Beacon(
        sender=sender,
        name=_text(obj[3]),
        role=_text(obj[4]),
        jaus_id=_text(obj[5]),
        address=_address(obj[6]),
        interval_ms=_uint(obj[7], 3_600_000),
        part=part,
        parts=parts,
        topics=tuple(topics),
    )


def _knowledge(raw: object) -> Knowledge:
    _expect(isinstance(raw, list) and len(raw) <= KNOWLEDGE_ORIGINS_MAX, "knowledge")
    assert isinstance(raw, list)
    entries = []
    seen: set[str] = set()
    budget = KNOWLEDGE_EXCEPTIONS_MAX
    for item in raw:
        _expect(isinstance(item, list) and len(item) == 3, "knowledge entry")
        node = check_origin(item[0])
        _expect(node not in seen, "knowledge entry (repeated origin)")
        seen.add(node)
        base = _uint(item[1])
        exceptions = tuple(_expand_runs(item[2], budget, above=base))
        budget -= len(exceptions)
        entries.append((node, base, exceptions))
    return Knowledge.from_entries(entries)


def _expand_runs(raw: object, max_items: int, above: int = -1) -> list[int]:
    """Inclusive runs [first, last, first, last, ...], strictly ascending, above `above`."""
    _expect(isinstance(raw, list) and len(raw) % 2 == 0, "runs")
    assert isinstance(raw, list)
    out: list[int] = []
    previous = above
    for i in range(0, len(raw), 2):
        first, last = _uint(raw[i]), _uint(raw[i + 1])
        _expect(previous < first <= last, "runs order")
        _expect(len(out) + (last - first + 1) <= max_items, "runs size")
        out.extend(range(first, last + 1))
        previous = last
    return out


def _context(raw: object, origin: str) -> VersionVector:
    """A record's context: its counters ({} as None), or [counters, dots beyond as runs]."""
    if isinstance(raw, list):
        _expect(len(raw) == 2, "context")
        entries = _context_counters(raw[0], origin)
        _expect(isinstance(raw[1], dict) and 0 < len(raw[1]) <= CONTEXT_MAX, "context dots")
        dots: list[Dot] = []
        seen: set[str] = set()
        for node, runs in raw[1].items():
            name = origin if node == "" else check_origin(node)
            _expect(name not in seen, "context (repeated origin)")
            seen.add(name)
            _expect(isinstance(runs, list) and len(runs) > 0, "context dots")
            above = entries.get(name, 0) + 1  # a dot next to the counter would be in it
            left = CONTEXT_DOTS_MAX - len(dots)
            dots.extend(Dot(name, c) for c in _expand_runs(runs, left, above))
        return VersionVector(entries, dots)
    return VersionVector(_context_counters(raw, origin))


def _context_counters(raw: object, origin: str) -> dict[str, int]:
    if raw is None:
        return {}
    _expect(isinstance(raw, dict) and 0 < len(raw) <= CONTEXT_MAX, "context")
    assert isinstance(raw, dict)
    entries = {}
    for node, counter in raw.items():
        name = origin if node == "" else check_origin(node)
        _expect(name not in entries, "context (repeated origin)")
        entries[name] = _uint(counter)
        _expect(entries[name] > 0, "context counter")
    return entries


def _decode_records(sender: str, obj: list[Any]) -> Records:
    _expect(len(obj) == 7, "records length")
    topic = check_topic(obj[3])
    req_id, seq = _uint(obj[4]), _uint(obj[5])
    runs = obj[6]
    _expect(isinstance(runs, list), "runs")
    records: list[Record] = []
    for run in runs:
        _expect(isinstance(run, list) and len(run) in (2, 3), "run")
        signed = len(run) == 3
        _expect(not signed or run[2] == SIGNED_STRIDE, "run stride")
        stride = SIGNED_STRIDE if signed else 4
        origin = check_origin(run[0])
        items = run[1]
        _expect(isinstance(items, list) and len(items) % stride == 0 and items, "run items")
        counter = 0
        for i in range(0, len(items), stride):
            key = check_key(items[i])
            value = items[i + 1]
            if value is not None:
                check_value(value)
            delta = _uint(items[i + 2])
            _expect(delta > 0, "counter delta")
            counter += delta
            _expect(counter <= MAX_COUNTER, "counter")
            context = _context(items[i + 3], origin)
            _expect(context.max_counter(origin) < counter, "context of own origin")
            signature = None
            if signed:
                signature = items[i + 4]
                _expect(
                    isinstance(signature, bytes) and len(signature) == SIGNATURE_SIZE, "signature"
                )
            records.append(Record(topic, key, value, Dot(origin, counter), context, signature))
    return Records(sender, topic, req_id, seq, tuple(records))


def _decode_fragment(sender: str, obj: list[Any]) -> Fragment:
    _expect(len(obj) == 7, "fragment length")
    msg_id, index, total = _uint(obj[3]), _uint(obj[4], 0xFFFF), _uint(obj[5], 0xFFFF)
    _expect(total >= 2 and index < total, "fragment index")
    chunk = obj[6]
    _expect(isinstance(chunk, bytes) and chunk, "fragment chunk")
    return Fragment(sender, msg_id, index, total, chunk)
