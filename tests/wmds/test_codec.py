"""The datagram codec (wmds.core.codec): round trips, batching, and rejection of garbage."""

from __future__ import annotations

from dataclasses import replace

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.wmds.strategies import (
    MAX_COUNTER,
    TOPIC,
    fewer_examples,
    node_ids,
    record_lists,
    records,
    topics,
    values,
    wire_knowledges,
)
from wmds.core.codec import (
    KNOWLEDGE_EXCEPTIONS_MAX,
    T_BEACON,
    T_END,
    T_FRAGMENT,
    T_NACK,
    T_RECORDS,
    T_REQUEST,
    TEXT_MAX,
    VERSION,
    decode,
    encode,
    encode_fragment,
    encode_fragments,
    encode_records,
    packb,
    peek_type,
    signing_bytes,
    value_size,
)
from wmds.core.dot import Dot
from wmds.core.errors import DecodeError
from wmds.core.knowledge import Knowledge
from wmds.core.messages import Beacon, End, Fragment, Leave, Nack, Records, Request, TopicDigest
from wmds.core.record import Record
from wmds.core.vclock import VersionVector

REASONS = {"malformed", "version", "type", "invalid", "oversize"}
BIG = 1 << 24  # a max_size that never gets in the way


def decode_or_reason(data: bytes, max_size: int = BIG):
    """Decode; on failure, check that it failed only the way decode promises."""
    try:
        return decode(data, max_size)
    except DecodeError as exc:
        assert exc.reason in REASONS
        assert str(exc).startswith(exc.reason)
        return exc.reason


def reason_of(data: bytes, max_size: int = BIG) -> str:
    with pytest.raises(DecodeError) as info:
        decode(data, max_size)
    assert info.value.reason in REASONS
    return info.value.reason


def rec(node="a", counter=1, key="/k", value=None, context=None) -> Record:
    value = {"x": 1} if value is None else value
    return Record(TOPIC, key, value, Dot(node, counter), VersionVector(context or {}))


# -- strategies of messages ----------------------------------------------------------------

short_text = st.text(st.characters(codec="utf-8"), max_size=TEXT_MAX)
uints = st.integers(0, 1000) | st.integers(0, MAX_COUNTER)

digests = st.builds(TopicDigest, topics, uints, st.binary(min_size=8, max_size=8))


@st.composite
def beacons(draw) -> Beacon:
    parts = draw(st.integers(1, 255))
    return Beacon(
        sender=draw(node_ids),
        name=draw(short_text),
        role=draw(short_text),
        jaus_id=draw(short_text),
        address=draw(st.none() | st.tuples(short_text, st.integers(0, 0xFFFF))),
        interval_ms=draw(st.integers(0, 3_600_000)),
        part=draw(st.integers(0, parts - 1)),
        parts=parts,
        topics=tuple(draw(st.lists(digests, max_size=6))),
    )


requests = st.builds(Request, node_ids, topics, uints, wire_knowledges())
ends = st.builds(End, node_ids, topics, uints, uints, wire_knowledges())


@st.composite
def fragments(draw) -> Fragment:
    total = draw(st.integers(2, 0xFFFF))
    return Fragment(
        draw(node_ids),
        draw(uints),
        draw(st.integers(0, total - 1)),
        total,
        draw(st.binary(min_size=1, max_size=200)),
    )


nacks = st.builds(
    Nack,
    node_ids,
    uints,
    st.sets(st.integers(0, 0xFFFE), max_size=40).map(lambda s: tuple(sorted(s))),
)


@st.composite
def records_messages(draw) -> Records:
    topic = draw(topics)
    batch = draw(st.lists(records(topic), min_size=1, max_size=8, unique_by=lambda r: r.dot))
    batch.sort(key=lambda r: r.dot)  # the codec sends records in dot order
    return Records(draw(node_ids), topic, draw(uints), draw(uints), tuple(batch))


messages = beacons() | requests | ends | fragments() | nacks | records_messages()


@st.composite
def valid_datagrams(draw) -> bytes:
    return encode(draw(messages))


# -- round trips ---------------------------------------------------------------------------


@given(beacons())
def test_beacon_round_trip(beacon):
    data = encode(beacon)
    assert decode(data, len(data)) == beacon
    assert peek_type(data) == "beacon"


@given(requests)
def test_request_round_trip(request):
    data = encode(request)
    decoded = decode(data, len(data))
    assert decoded == request
    assert decoded.knowledge.digest() == request.knowledge.digest()
    assert peek_type(data) == "request"


@given(ends)
def test_end_round_trip(end):
    data = encode(end)
    assert decode(data, len(data)) == end
    assert peek_type(data) == "end"


@given(fragments())
def test_fragment_round_trip(fragment):
    data = encode(fragment)
    assert decode(data, len(data)) == fragment
    assert peek_type(data) == "fragment"


@given(nacks)
def test_nack_round_trip(nack):
    data = encode(nack)
    assert decode(data, len(data)) == nack
    assert peek_type(data) == "nack"


def test_leave_round_trip_and_bad_length():
    data = encode(Leave("a-1f2e3d"))
    assert decode(data, len(data)) == Leave("a-1f2e3d")
    assert peek_type(data) == "leave"
    with pytest.raises(DecodeError, match="leave length"):
        decode(msgpack.packb([1, 8, "a", "extra"]), BIG)


def test_nack_missing_is_sorted_and_deduplicated():
    data = encode(Nack("a", 7, (5, 1, 2, 3, 3, 9)))
    assert decode(data, BIG) == Nack("a", 7, (1, 2, 3, 5, 9))


@fewer_examples()
@given(records_messages())
def test_records_round_trip(message):
    data = encode(message)
    assert decode(data, len(data)) == message
    assert peek_type(data) == "records"


def test_records_round_trip_examples():
    batch = (
        rec("a", 1, "/x", {"img": b"\x00\xff" * 50, "meta": {"w": [1, 2, {"d": None}]}}),
        rec("a", 2, "/x/y", None, {"a": 1, "b": 7}),  # tombstone with a context
        rec("a", 9, "/z", {"f": -1.5, "i": 2**64 - 1, "n": -(2**63)}, {"a": 8}),
        rec("b", 2**63 - 1, "/big", {"s": "é" * 10}, {"a": 2**63 - 1, "b": 3}),
        rec("c", 1, "/e", {}),
    )
    message = Records("sender-1", TOPIC, 5, 2, batch)
    (data,) = encode_records("sender-1", TOPIC, 5, 2, batch, 1200)
    assert data == encode(message)
    assert decode(data, BIG) == message


def test_a_context_without_dots_beyond_encodes_as_a_plain_map():
    """The common case costs what it did before contexts could carry dots beyond."""
    plain = rec("a", 9, "/z", {"x": 1}, {"a": 8, "b": 3})
    (data,) = encode_records("s", TOPIC, 0, 0, [plain], 1200)
    assert packb({"": 8, "b": 3}) in data
    beyond = Record(TOPIC, "/z", {"x": 1}, Dot("a", 9), VersionVector({"b": 3}, [Dot("b", 7)]))
    (data,) = encode_records("s", TOPIC, 0, 0, [beyond], 1200)
    assert packb([{"b": 3}, {"b": [7, 7]}]) in data
    assert decode(data, BIG).records == (beyond,)


def test_signed_and_unsigned_records_travel_in_runs_of_their_own():
    signed = Record(TOPIC, "/s", {"x": 1}, Dot("a", 2), VersionVector({"a": 1}), b"\x01" * 64)
    plain = rec("a", 3, "/p", {"y": 2}, {"a": 2})
    (data,) = encode_records("s", TOPIC, 0, 0, [signed, plain], 1200)
    message = decode(data, BIG)
    assert message.records == (signed, plain)
    runs = msgpack.unpackb(data, raw=False)[6]
    assert [len(run) for run in runs] == [3, 2] and runs[0][2] == 5
    # The signature costs its 64 bytes and a bin header (2), the run its stride (1).
    (unsigned,) = encode_records("s", TOPIC, 0, 0, [replace(signed, signature=None)], 1200)
    (alone,) = encode_records("s", TOPIC, 0, 0, [signed], 1200)
    assert len(alone) - len(unsigned) == 64 + 2 + 1


def test_signing_bytes_cover_every_field_and_are_canonical():
    base = Record(TOPIC, "/k", {"x": 1}, Dot("a", 2), VersionVector({"b": 1, "c": 3}))
    payload = signing_bytes(base)
    assert payload.startswith(b"wmds-record-v1\0")
    variants = [
        replace(base, topic="other"),
        replace(base, key="/j"),
        replace(base, value={"x": 2}),
        replace(base, value=None),
        replace(base, dot=Dot("a", 3)),
        replace(base, dot=Dot("z", 2)),
        replace(base, context=VersionVector({"b": 1})),
        replace(base, context=VersionVector({"b": 1, "c": 3}, [Dot("d", 5)])),
    ]
    assert all(signing_bytes(v) != payload for v in variants)
    same = Record(TOPIC, "/k", {"x": 1}, Dot("a", 2), VersionVector({"c": 3, "b": 1}))
    assert signing_bytes(same) == payload  # the order of a context's entries does not matter
    assert signing_bytes(replace(base, signature=b"\x00" * 64)) == payload


def test_empty_knowledge_round_trip():
    request = Request("a", "t", 0, Knowledge())
    assert decode(encode(request), BIG) == request


@fewer_examples()
@given(
    node_ids,
    topics,
    uints,
    st.integers(0, 1000),
    st.data(),
    st.integers(40, 1500),
)
def test_encode_records_splits_within_max_size(sender, topic, req_id, seq, data, max_size):
    batch = data.draw(record_lists(topic, max_size=16))
    out = encode_records(sender, topic, req_id, seq, batch, max_size)
    decoded = [decode(message, BIG) for message in out]
    all_records = [r for m in decoded for r in m.records]
    assert all_records == sorted(batch, key=lambda r: r.dot)  # all of them, in dot order
    for index, (raw, message) in enumerate(zip(out, decoded, strict=True)):
        assert isinstance(message, Records)
        assert (message.sender, message.topic, message.req_id) == (sender, topic, req_id)
        assert message.seq == seq + index
        assert message.records  # no empty message
        assert len(raw) <= max_size or len(message.records) == 1
        assert peek_type(raw) == "records"
    if not batch:
        assert out == []


@fewer_examples()
@given(record_lists())
def test_encode_records_uses_one_message_when_everything_fits(batch):
    out = encode_records("s", TOPIC, 0, 0, batch, BIG)
    assert len(out) == (1 if batch else 0)


def test_encode_records_large_record_comes_alone():
    small = [rec("a", c, f"/s{c}", {"n": c}) for c in range(1, 4)]
    big = rec("a", 4, "/big", {"b": b"x" * 5000})
    out = encode_records("s", TOPIC, 1, 0, [*small, big, rec("a", 5, "/after")], 1200)
    decoded = [decode(m, BIG) for m in out]
    sizes = [len(m.records) for m in decoded]
    assert [r.dot.counter for m in decoded for r in m.records] == [1, 2, 3, 4, 5]
    big_index = next(i for i, m in enumerate(decoded) if m.records[0].key == "/big")
    assert sizes[big_index] == 1 and len(out[big_index]) > 1200
    assert all(len(m) <= 1200 for i, m in enumerate(out) if i != big_index)


def test_encode_of_records_that_do_not_fit_raises():
    batch = tuple(rec("a", c, f"/k{c}", {"b": b"x" * 100}) for c in range(1, 30))
    with pytest.raises(ValueError, match="encode_records"):
        encode(Records("s", TOPIC, 0, 0, batch), max_size=500)


def test_value_size_is_the_encoded_size():
    assert value_size({}) == 1
    assert value_size({"b": b"x" * 1000}) == len(packb({"b": b"x" * 1000}))
    assert value_size({"b": b"x" * 1000}) > 1000


# -- rejection -----------------------------------------------------------------------------


@given(st.binary(max_size=300))
def test_random_bytes_raise_only_decode_errors(data):
    decode_or_reason(data)


@given(valid_datagrams(), st.data())
def test_truncated_datagrams_raise_only_decode_errors(data, draw):
    cut = draw.draw(st.integers(0, len(data) - 1))
    assert isinstance(decode_or_reason(data[:cut]), str)  # a strict prefix never decodes


@given(valid_datagrams(), st.data())
def test_bit_flipped_datagrams_raise_only_decode_errors(data, draw):
    position = draw.draw(st.integers(0, len(data) - 1))
    bit = draw.draw(st.integers(0, 7))
    flipped = bytearray(data)
    flipped[position] ^= 1 << bit
    decode_or_reason(bytes(flipped))


@given(valid_datagrams(), st.binary(min_size=1, max_size=8))
def test_trailing_bytes_are_malformed(data, extra):
    assert reason_of(data + extra) == "malformed"


# Garbage shaped like envelopes, to reach the field validators.
msgpack_items = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=10)
    | st.binary(max_size=10),
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(st.text(max_size=5) | st.binary(max_size=5), children, max_size=4)
    ),
    max_leaves=20,
)


@given(
    st.sampled_from([T_BEACON, T_RECORDS, T_REQUEST, T_END, T_FRAGMENT, T_NACK]),
    node_ids | msgpack_items,
    st.lists(msgpack_items, max_size=10),
)
def test_garbage_envelopes_raise_only_decode_errors(kind, sender, fields):
    decode_or_reason(packb([VERSION, kind, sender, *fields]))


@given(msgpack_items)
def test_garbage_objects_raise_only_decode_errors(obj):
    decode_or_reason(packb(obj))


@fewer_examples()
@given(records_messages(), st.data())
def test_garbage_inside_records_raise_only_decode_errors(message, data):
    """Replace one field of a valid Records envelope, at any depth, by garbage."""
    obj = msgpack.unpackb(encode(message), raw=False)
    path = []
    node = obj
    while isinstance(node, list) and node and data.draw(st.booleans()):
        index = data.draw(st.integers(0, len(node) - 1))
        path.append(index)
        node = node[index]
    target = obj
    for index in path[:-1]:
        target = target[index]
    if path:
        target[path[-1]] = data.draw(msgpack_items)
    decode_or_reason(packb(obj))


@given(valid_datagrams())
def test_oversize_is_rejected_before_parsing(data):
    assert reason_of(data, len(data) - 1) == "oversize"
    assert reason_of(data + b"\0" * 10, len(data)) == "oversize"
    assert not isinstance(decode_or_reason(data, len(data)), str)


def test_oversize_example():
    with pytest.raises(DecodeError, match="oversize"):
        decode(b"\x00" * 101, 100)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",  # never used in msgpack
        b"\x93\x01",  # truncated array
        packb({"a": 1}),
        packb([1, 2]),
        packb(7),
        packb("text"),
        packb([1, T_BEACON, {1: 2}]),  # integer map key (strict_map_key)
        packb(msgpack.ExtType(5, b"x")),
        packb([1, T_NACK, "a", 1, [msgpack.ExtType(1, b"")]]),
    ],
)
def test_malformed(data):
    assert reason_of(data) == "malformed"


@pytest.mark.parametrize(
    "envelope",
    [[0, T_BEACON, "a"], [2, T_BEACON, "a"], [True, T_BEACON, "a"], [1.0, T_BEACON, "a"]],
)
def test_unsupported_version(envelope):
    assert reason_of(packb(envelope)) == "version"


@pytest.mark.parametrize("kind", [0, 9, 99, -1, "beacon", None])
def test_unknown_type(kind):
    assert reason_of(packb([VERSION, kind, "a"])) == "type"


def _knowledge_runs(*entries):
    return packb([VERSION, T_REQUEST, "a", "t", 1, list(entries)])


@pytest.mark.parametrize(
    "envelope",
    [
        [VERSION, T_BEACON, "bad id"],
        [VERSION, T_BEACON, ""],
        [VERSION, T_BEACON, "a", "n", "r", "j", None, 1000, 0, 1],  # too short
        [VERSION, T_BEACON, "a", "n", "r", "j", None, 1000, 1, 1, []],  # part >= parts
        [VERSION, T_BEACON, "a", "n", "r", "j", None, 1000, 0, 0, []],  # no parts
        [VERSION, T_BEACON, "a", "x" * (TEXT_MAX + 1), "r", "j", None, 1000, 0, 1, []],
        [VERSION, T_BEACON, "a", "n", "r", "j", ["h", 70000], 1000, 0, 1, []],
        [VERSION, T_BEACON, "a", "n", "r", "j", None, 1000, 0, 1, [["t", 1, b"short"]]],
        [VERSION, T_BEACON, "a", "n", "r", "j", None, 1000, 0, 1, [["BAD", 1, b"8 bytes!"]]],
        [VERSION, T_BEACON, "a", "n", "r", "j", None, -1, 0, 1, []],
        [VERSION, T_REQUEST, "a", "t", 1, [["b", 1, []], ["b", 2, []]]],  # repeated origin
        [VERSION, T_REQUEST, "a", "t", 1, [["b", 5, [3, 4]]]],  # exceptions below base
        [VERSION, T_REQUEST, "a", "t", 1, [["b", 0, [5, 6, 2, 3]]]],  # runs not ascending
        [VERSION, T_REQUEST, "a", "t", 1, [["b", 0, [5]]]],  # odd runs
        [VERSION, T_REQUEST, "a", "t", True, []],  # bool is not an int
        [VERSION, T_REQUEST, "a", "t", 2**63, []],  # counter too large
        [VERSION, T_REQUEST, "a", "T", 1, []],  # bad topic
        [VERSION, T_END, "a", "t", 1, -1, []],
        [VERSION, T_FRAGMENT, "a", 1, 0, 1, b"x"],  # a message of one fragment
        [VERSION, T_FRAGMENT, "a", 1, 2, 2, b"x"],  # index out of range
        [VERSION, T_FRAGMENT, "a", 1, 0, 2, b""],  # empty chunk
        [VERSION, T_FRAGMENT, "a", 1, 0, 2, "text"],
        [VERSION, T_NACK, "a", 1, [3, 2]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 0, None]]]],  # zero delta
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, None, "/j", {}, 0, None]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["k", {}, 1, None]]]],  # bad key
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", [], 1, None]]]],  # not an object
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {"x": float("nan")}, 1, None]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, {"": 1}]]]],  # own dot
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, {"c": 0}]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, {}]]]],  # empty context
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, {"": 0, "b": 0}]]]],
        # Contexts with dots beyond their counters: [counters, {origin: runs}].
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 3, [None, {"": [3, 3]}]]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, [{"c": 2}, {"c": [3, 3]}]]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, [None, {"c": []}]]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, [None, {}]]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, [None]]]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, [None, {"c": [1, 9999]}]]]]],
        # Signed runs: [origin, items, 5], the fifth item of a record its 64-byte signature.
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, None, b"s" * 64], 4]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, None, b"s" * 63], 5]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, None, "s" * 64], 5]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1, None], 5]]],
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", []]]],  # empty run
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 1]]]],  # short record
        [VERSION, T_RECORDS, "a", "t", 0, 0, [["b", ["/k", {}, 2**63 - 1, None] * 2]]],
    ],
)
def test_invalid_fields(envelope):
    assert reason_of(packb(envelope)) == "invalid"


def test_knowledge_expanding_to_millions_of_counters_is_rejected():
    """A few bytes of runs can name 2**20 counters per origin: bounded in all, not per origin."""
    data = _knowledge_runs(*[[f"n{i}", 0, [2, 1 << 20]] for i in range(3)])
    assert len(data) < 100
    assert reason_of(data) == "invalid"


def test_knowledge_exceptions_are_bounded_in_all_not_per_origin():
    half = KNOWLEDGE_EXCEPTIONS_MAX // 2 + 1
    data = _knowledge_runs(["b", 0, [2, half + 1]], ["c", 0, [2, half + 1]])
    assert reason_of(data) == "invalid"
    data = _knowledge_runs(["b", 0, [2, KNOWLEDGE_EXCEPTIONS_MAX + 1]])
    assert decode(data, BIG).knowledge.count() == KNOWLEDGE_EXCEPTIONS_MAX


def test_knowledge_at_the_limits_decodes():
    data = _knowledge_runs(["b", 2**63 - 1, []], ["c", 0, [2, 1000]])
    knowledge = decode(data, BIG).knowledge
    assert knowledge.base("b") == 2**63 - 1 and knowledge.exceptions("c") == tuple(range(2, 1001))


@given(values)
def test_values_round_trip_inside_records(value):
    message = Records("s", TOPIC, 0, 0, (rec(value=value),))
    assert decode(encode(message), BIG).records[0].value == value


# -- peek_type -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "name"),
    [
        (b"", "unknown"),
        (b"\x93", "unknown"),
        (b"\x93\x01", "unknown"),
        (b"\x93\x02\x01", "unknown"),  # other version
        (b"\x93\x01\x09", "unknown"),  # no such type
        (b"\x81\x01\x01", "unknown"),  # a map, not an array
        (packb([VERSION, T_BEACON, "a"]), "beacon"),
        (packb([VERSION, T_RECORDS, "a"]), "records"),
        (packb([VERSION, T_REQUEST, "a"]), "request"),
        (packb([VERSION, T_END, "a"]), "end"),
        (packb([VERSION, T_FRAGMENT, "a"]), "fragment"),
        (packb([VERSION, T_NACK, "a"]), "nack"),
    ],
)
def test_peek_type(data, name):
    assert peek_type(data) == name


@given(st.binary(max_size=40))
def test_peek_type_never_raises(data):
    assert peek_type(data) in {"unknown", "beacon", "records", "request", "end", "fragment", "nack"}


def test_nack_naming_an_impossible_fragment_index_is_invalid():
    data = packb([1, 6, "a", 7, [5, 0xFFFF]])
    with pytest.raises(DecodeError) as info:
        decode(data, BIG)
    assert info.value.reason == "invalid"


@fewer_examples()
@given(st.binary(min_size=1, max_size=3000), st.integers(1, 700), node_ids, uints)
def test_encode_fragments_is_encode_fragment_of_each_piece(data, chunk_size, sender, msg_id):
    out = encode_fragments(sender, msg_id, data, chunk_size)
    total = -(-len(data) // chunk_size)
    assert len(out) == total
    for index, datagram in enumerate(out):
        chunk = data[index * chunk_size : (index + 1) * chunk_size]
        assert datagram == encode_fragment(Fragment(sender, msg_id, index, total, chunk))
    big = bytes(range(256)) * 300  # chunks of 16 bits and 32 bits of length; indices to 255
    for size in (70000, 300, 100):
        pieces = encode_fragments("s", 1, big, size)
        for index in (0, len(pieces) - 1):
            chunk = big[index * size : (index + 1) * size]
            assert pieces[index] == encode_fragment(Fragment("s", 1, index, len(pieces), chunk))


@given(records_messages())
def test_a_batch_packs_each_item_as_msgpack_packb_does(message):
    """encode_records packs with one packer per batch: the bytes are packb's, item by item
    (the wire format does not change with how it is packed)."""
    from wmds.core import codec

    one_packer = msgpack.Packer(use_bin_type=True).pack
    for record in message.records:
        origin = record.dot.node
        assert codec._record_items(record, 3, origin, one_packer) == [
            msgpack.packb(item, use_bin_type=True)
            for item in (
                record.key,
                record.value,
                3,
                codec._context_item(record.context, origin),
                *([record.signature] if record.signature is not None else []),
            )
        ]
