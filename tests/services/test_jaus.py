"""Sans-IO tests of the JAUS Transport Service: ids, codes, the wire format, every validation
failure and its reason code, routing decisions, the control channel core and its QoS pieces."""

from __future__ import annotations

import struct
from collections.abc import Callable

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmds.core.pacing import TokenBucket
from wmds.services.jaus import ControlQoS
from wmds.services.jaus_core import (
    ControlCore,
    Forward,
    Grant,
    Local,
    Permissions,
    Publish,
    QuerySubscribers,
    SendQueue,
    Subscribe,
    TransportCore,
    Unsubscribe,
    answers,
)
from wmds.services.jaus_messages import (
    BROADCAST,
    HEADER,
    HEADER_SIZE,
    SPECS,
    Code,
    JausId,
    JausIdError,
    Kind,
    Message,
    MessageError,
    Reason,
    decode,
    encode,
    kind_of,
    make,
    peek_header,
)

TS = JausId(1, 1, 1)
DB = JausId(1, 1, 5)  # the WM Object Database service
ROBOT = JausId(1, 1, 7)  # a robot component allowed to read only


def core(**kw: object) -> TransportCore:
    permissions = Permissions({DB: Grant(), ROBOT: Grant(publish=frozenset())})
    c = TransportCore(TS, permissions=permissions, **kw)  # type: ignore[arg-type]
    c.attach(DB)
    c.attach(ROBOT)
    return c


def raw(
    code: int, body: object = None, *, src: JausId = DB, dst: JausId = TS, seq: int = 7
) -> bytes:
    payload = b"" if body is None else msgpack.packb(body, use_bin_type=True)
    return (
        HEADER.pack(
            1, 1, code, src.subsystem, src.node, src.component,
            dst.subsystem, dst.node, dst.component, seq, len(payload),
        )
        + payload
    )  # fmt: skip


# -- ids and codes ---------------------------------------------------------------------------


def test_jaus_id_parse_and_format() -> None:
    jid = JausId.parse("12.3.45")
    assert (jid.subsystem, jid.node, jid.component) == (12, 3, 45)
    assert str(jid) == "12.3.45"
    assert JausId.parse(jid) is jid
    assert JausId.parse(" 65534.254.254 ") == JausId(65534, 254, 254)


@pytest.mark.parametrize(
    "text",
    ["0.1.1", "1.0.1", "1.1.0", "65535.1.1", "1.255.1", "1.1.255", "1.1", "a.b.c", "1.1.1.1", "",
     "65535.255.255", "-1.1.1", "100000.1.1"],
)  # fmt: skip
def test_jaus_id_ranges(text: str) -> None:
    with pytest.raises(JausIdError):
        JausId.parse(text)


def test_jaus_id_rejects_non_ints_and_allows_broadcast_only_as_sentinel() -> None:
    with pytest.raises(JausIdError):
        JausId(1, True, 1)
    with pytest.raises(JausIdError):
        JausId.parse(123)  # type: ignore[arg-type]
    assert BROADCAST.is_broadcast and str(BROADCAST) == "65535.255.255"
    assert JausId(1, 2, 3).same_node(JausId(1, 2, 9)) and not JausId(1, 2, 3).same_node(TS)


def test_codes_follow_jaus_classes_and_naming() -> None:
    for code, spec in SPECS.items():
        assert 0 <= code <= 0xFFFF
        assert kind_of(code) == spec.kind
        if spec.kind == Kind.QUERY:
            assert spec.name.startswith("Query")
        if spec.kind == Kind.INFORM:
            assert spec.name.startswith(("Report", "Confirm", "Reject"))
        if spec.kind == Kind.COMMAND:
            assert not spec.name.startswith(("Query", "Report"))
    assert kind_of(0x6000) is None
    assert {s.name for s in SPECS.values() if not s.wm} == {
        "QueryHeartbeatPulse", "ReportHeartbeatPulse", "QueryIdentification",
        "ReportIdentification",
    }  # fmt: skip
    assert int(Code.QUERY_HEARTBEAT_PULSE) == 0x2202
    assert int(Code.REPORT_IDENTIFICATION) == 0x4B00


def test_header_is_18_bytes_big_endian() -> None:
    message = make(Code.SUBSCRIBE, "1.1.5", "1.1.1", 0x1234, priority=2, topic="pois")
    data = encode(message)
    assert HEADER_SIZE == 18
    version, flags, code, ss, sn, sc, ds, dn, dc, seq, length = struct.unpack(
        ">BBHHBBHBBHI", data[:18]
    )
    assert (version, flags, code, seq) == (1, 2, 0x0E01, 0x1234)
    assert (ss, sn, sc, ds, dn, dc) == (1, 1, 5, 1, 1, 1)
    assert length == len(data) - 18
    assert peek_header(data) == (0x0E01, DB, TS, 0x1234)
    assert peek_header(data[:5]) is None


def test_make_fills_defaults_and_checks_fields() -> None:
    message = make(Code.SUBSCRIBE, DB, TS, topic="pois")
    assert message.body == {"topic": "pois", "prefix": "/", "initial": True}
    assert message.name == "Subscribe" and "topic='pois'" in repr(message)
    with pytest.raises(MessageError) as info:
        make(Code.SUBSCRIBE, DB, TS, topic="Bad Topic")
    assert info.value.reason == Reason.MALFORMED_BODY
    with pytest.raises(MessageError) as info:
        make(0x0E99, DB, TS)
    assert info.value.reason == Reason.UNKNOWN_CODE
    with pytest.raises(MessageError):
        encode(Message(Code.QUERY_SUBSCRIPTIONS, DB, TS, priority=4))
    unencodable = Message(Code.PUBLISH, DB, TS, body={"topic": "pois", "x": object()})
    with pytest.raises(MessageError) as info:
        encode(unencodable)
    assert info.value.reason == Reason.MALFORMED_BODY
    decision = core().decide(DB, unencodable)  # a Message handed in directly
    assert decision.rejected == Reason.MALFORMED_BODY
    huge = Message(Code.PUBLISH, DB, TS, body={"topic": "pois", "key": "/k", "value": {"n": 2**70}})
    assert core().decide(DB, huge).rejected == Reason.MALFORMED_BODY


# -- every validation failure returns its reason code -------------------------------------------

CASES: dict[str, tuple[Reason, Callable[[], bytes]]] = {
    "empty": (Reason.TRUNCATED_HEADER, lambda: b""),
    "short header": (Reason.TRUNCATED_HEADER, lambda: raw(Code.SUBSCRIBE, {"topic": "pois"})[:17]),
    "short body": (Reason.TRUNCATED_HEADER, lambda: raw(Code.SUBSCRIBE, {"topic": "pois"})[:-1]),
    "version": (Reason.BAD_HEADER, lambda: b"\x02" + raw(Code.QUERY_SUBSCRIPTIONS)[1:]),
    "flags": (Reason.BAD_HEADER, lambda: b"\x01\x80" + raw(Code.QUERY_SUBSCRIPTIONS)[2:]),
    "trailing": (Reason.BAD_HEADER, lambda: raw(Code.QUERY_SUBSCRIPTIONS) + b"\x00"),
    "huge length": (
        Reason.BAD_HEADER,
        lambda: raw(Code.QUERY_SUBSCRIPTIONS)[:14] + struct.pack(">I", 1 << 30),
    ),
    "unknown code": (Reason.UNKNOWN_CODE, lambda: raw(0x0E7F, {"topic": "pois"})),
    "unknown code class": (Reason.UNKNOWN_CODE, lambda: raw(0xD001)),
    "not msgpack": (
        Reason.MALFORMED_BODY,
        lambda: raw(Code.QUERY_SUBSCRIPTIONS)[:14] + struct.pack(">I", 1) + b"\xc1",
    ),
    "body not a map": (Reason.MALFORMED_BODY, lambda: raw(Code.SUBSCRIBE, ["pois"])),
    "missing field": (Reason.MALFORMED_BODY, lambda: raw(Code.SUBSCRIBE, {})),
    "wrong type": (Reason.MALFORMED_BODY, lambda: raw(Code.SUBSCRIBE, {"topic": 5})),
    "extra field": (
        Reason.MALFORMED_BODY,
        lambda: raw(Code.UNSUBSCRIBE, {"topic": "pois", "x": 1}),
    ),
    "bad key": (
        Reason.MALFORMED_BODY,
        lambda: raw(Code.PUBLISH, {"topic": "pois", "key": "no-slash", "value": {}}),
    ),
    "value not object": (
        Reason.MALFORMED_BODY,
        lambda: raw(Code.PUBLISH, {"topic": "pois", "key": "/pois/p1", "value": [1]}),
    ),
    "bad prefix": (
        Reason.MALFORMED_BODY,
        lambda: raw(Code.SUBSCRIBE, {"topic": "pois", "prefix": "x//"}),
    ),
    "bad source": (
        Reason.BAD_ADDRESS,
        lambda: raw(Code.QUERY_SUBSCRIPTIONS)[:4] + b"\x00\x00\x01\x05" + raw(0)[8:18],
    ),
    "broadcast source": (Reason.BAD_ADDRESS, lambda: raw(Code.QUERY_SUBSCRIPTIONS, src=BROADCAST)),
    "bad destination": (
        Reason.BAD_ADDRESS,
        lambda: raw(Code.QUERY_SUBSCRIPTIONS)[:8] + b"\x00\x01\x00\x01" + raw(0)[12:18],
    ),
    "unknown topic": (Reason.UNKNOWN_TOPIC, lambda: raw(Code.SUBSCRIBE, {"topic": "weather"})),
    "unknown topic publish": (
        Reason.UNKNOWN_TOPIC,
        lambda: raw(Code.PUBLISH, {"topic": "weather", "key": "/w", "value": {}}),
    ),
    "unknown topic subscribers": (
        Reason.UNKNOWN_TOPIC,
        lambda: raw(Code.QUERY_SUBSCRIBERS, {"topic": "weather"}),
    ),
    "not permitted": (
        Reason.NOT_PERMITTED,
        lambda: raw(Code.PUBLISH, {"topic": "pois", "key": "/p", "value": {}}, src=ROBOT),
    ),
    "not subscribed": (Reason.NOT_SUBSCRIBED, lambda: raw(Code.UNSUBSCRIBE, {"topic": "pois"})),
    "not a request": (
        Reason.NOT_A_REQUEST,
        lambda: raw(Code.CONFIRM_SUBSCRIBE, {"topic": "pois", "request_seq": 1}),
    ),
    "wrong destination": (
        Reason.WRONG_DESTINATION,
        lambda: raw(Code.SUBSCRIBE, {"topic": "pois"}, dst=JausId(1, 2, 1)),
    ),
    "no control channel": (
        Reason.WRONG_CHANNEL,
        lambda: raw(Code.QUERY_IDENTIFICATION, dst=JausId(1, 2, 1)),
    ),
    "source mismatch": (Reason.SOURCE_MISMATCH, lambda: raw(Code.QUERY_SUBSCRIPTIONS, src=ROBOT)),
}

SENDERS = {"not permitted": ROBOT}  # the others come from DB

# Decided by the live Transport Service (the store refuses, the node fails): tested in
# test_jaus_live.py.
LIVE_REASONS = {Reason.INVALID_VALUE, Reason.TRANSPORT_FAILURE}


def test_every_reason_is_tested() -> None:
    assert {reason for reason, _ in CASES.values()} | LIVE_REASONS == set(Reason)


@pytest.mark.parametrize("case", sorted(CASES))
def test_validation_failure_returns_its_reason(case: str) -> None:
    reason, build = CASES[case]
    c = core()
    sender = SENDERS.get(case, DB)
    decision = c.decide(sender, build())
    assert decision.action is None
    reply = decision.reply
    assert reply is not None and reply.code == Code.REJECT_REQUEST
    assert reply["reason"] == reason and decision.rejected == reason
    assert reply.source == TS and reply.destination == sender
    assert reply["detail"]
    assert c.rejected[reason.name.lower()] == 1
    # The reject itself is a well-formed message.
    assert decode(encode(reply)) == reply
    # The reject names the request when the header could be read.
    header = peek_header(build())
    if reason not in (Reason.TRUNCATED_HEADER,) and header is not None:
        assert reply["request_code"] == header[0]
        assert reply["request_seq"] == header[3]


def test_unconnected_sender_is_not_permitted() -> None:
    c = TransportCore(TS)
    decision = c.decide(DB, raw(Code.QUERY_SUBSCRIPTIONS))
    assert decision.rejected == Reason.NOT_PERMITTED


def test_attach_checks_the_node() -> None:
    c = TransportCore(TS)
    with pytest.raises(JausIdError):
        c.attach(JausId(1, 2, 5))  # another node
    with pytest.raises(JausIdError):
        c.attach(TS)
    c.attach(DB)
    with pytest.raises(JausIdError):
        c.attach(DB)


def test_default_permission_denies_unlisted_components() -> None:
    c = TransportCore(TS, permissions=Permissions({DB: READ_GRANT}))
    other = JausId(1, 1, 9)
    c.attach(other)
    c.attach(DB)
    subscribe = raw(Code.SUBSCRIBE, {"topic": "pois"}, src=other)
    assert c.decide(other, subscribe).rejected == Reason.NOT_PERMITTED
    assert c.decide(DB, raw(Code.SUBSCRIBE, {"topic": "pois"})).rejected is None
    publish = {"topic": "pois", "key": "/p", "value": {}}
    assert c.decide(DB, raw(Code.PUBLISH, publish)).rejected == Reason.NOT_PERMITTED
    assert c.decide(DB, raw(Code.PUBLISH, {**publish, "topic": "objects"})).rejected is None


READ_GRANT = Grant(subscribe=frozenset({"*"}), publish=frozenset({"obj*"}))


# -- routing decisions ---------------------------------------------------------------------------


def test_subscribe_routes_to_pubsub_and_commit_records_it() -> None:
    c = core()
    decision = c.decide(DB, make(Code.SUBSCRIBE, DB, TS, 9, topic="objects", prefix="/objects"))
    assert decision.action == Subscribe("objects", "/objects", DB, True, first=True)
    assert decision.reply is not None and decision.reply.code == Code.CONFIRM_SUBSCRIBE
    assert decision.reply["request_seq"] == 9
    c.commit(decision.action)
    assert c.topics_of(DB) == ["objects"]
    again = c.decide(ROBOT, make(Code.SUBSCRIBE, ROBOT, TS, topic="objects"))
    assert isinstance(again.action, Subscribe) and not again.action.first
    c.commit(again.action)
    # deliveries by topic, filtered by each subscriber's prefix
    out = c.deliveries("objects", "/objects/o1", {"title": "box"}, origin="n2", local=False)
    assert [m.destination for m in out] == [DB, ROBOT]
    assert all(m.code == Code.REPORT_PUBLICATION and m["value"] == {"title": "box"} for m in out)
    assert [
        m.destination for m in c.deliveries("objects", "/other", {}, origin="n", local=True)
    ] == [ROBOT]
    assert c.deliveries("pois", "/p", {}, origin="n", local=False) == []
    # the robot unsubscribes: not the last one
    leave = c.decide(ROBOT, make(Code.UNSUBSCRIBE, ROBOT, TS, topic="objects"))
    assert leave.action == Unsubscribe("objects", ROBOT, last=False)
    c.commit(leave.action)
    last = c.decide(DB, make(Code.UNSUBSCRIBE, DB, TS, topic="objects"))
    assert last.action == Unsubscribe("objects", DB, last=True)
    c.commit(last.action)
    assert c.subscriptions == {}


def test_publish_and_queries() -> None:
    c = core()
    value = {"title": "box", "image": b"\x00\xff"}
    decision = c.decide(DB, make(Code.PUBLISH, DB, TS, 3, topic="objects", key="/o/1", value=value))
    assert decision.action == Publish("objects", "/o/1", value)
    assert decision.reply is not None and decision.reply["key"] == "/o/1"
    delete = c.decide(DB, make(Code.PUBLISH, DB, TS, topic="objects", key="/o/1", value=None))
    assert delete.action == Publish("objects", "/o/1", None)
    report = c.decide(DB, make(Code.QUERY_SUBSCRIPTIONS, DB, TS)).reply
    assert report is not None and report.code == Code.REPORT_SUBSCRIPTIONS
    assert report["topics"] == []
    query = c.decide(DB, make(Code.QUERY_SUBSCRIBERS, DB, TS, topic="objects"))
    assert query.action == QuerySubscribers("objects") and query.reply is None
    assert query.request is not None
    nodes = [{"node_id": "b-1", "name": "b", "jaus_id": "1.2.0"}]
    subscribers = c.report_subscribers(query.request, nodes)
    assert subscribers["nodes"] == nodes and subscribers["local"] == []
    assert decode(encode(subscribers)) == subscribers


def test_standard_messages_answered_or_forwarded() -> None:
    c = core()
    pulse = c.decide(DB, make(Code.QUERY_HEARTBEAT_PULSE, DB, TS, 4)).reply
    assert pulse is not None and pulse.code == Code.REPORT_HEARTBEAT_PULSE and pulse.seq == 4
    ident = c.decide(DB, make(Code.QUERY_IDENTIFICATION, DB, TS)).reply
    assert ident is not None and ident["identification"] == "WMDS Transport Service"
    remote = make(Code.QUERY_IDENTIFICATION, DB, JausId(1, 2, 1))
    assert c.decide(DB, remote).rejected == Reason.WRONG_CHANNEL
    to_robot = make(Code.REPORT_HEARTBEAT_PULSE, DB, ROBOT)
    assert c.decide(DB, to_robot).action == Local(to_robot)  # same node: no channel needed
    with_control = core(control=True)
    decision = with_control.decide(DB, remote)
    assert decision.action == Forward(remote) and decision.reply is None


def test_open_permissions_allow_everything() -> None:
    assert Permissions.open().allows(DB, "publish", "anything")
    assert not Permissions().allows(DB, "subscribe", "pois")
    assert TransportCore(TS, published=None).published is None


# -- round trips and fuzzing --------------------------------------------------------------------

ids = st.builds(
    JausId,
    st.integers(1, 65534),
    st.integers(1, 254),
    st.integers(1, 254),
)
topics = st.from_regex(r"[a-z][a-z0-9._-]{0,20}", fullmatch=True)
keys = st.lists(
    st.from_regex(r"[A-Za-z0-9._:@+=~-]{1,8}", fullmatch=True), min_size=1, max_size=4
).map(lambda parts: "/" + "/".join(parts))
json_scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20)
    | st.binary(max_size=20)
)
values = st.dictionaries(
    st.text(max_size=8),
    st.recursive(json_scalars, lambda inner: st.lists(inner, max_size=3), max_leaves=8),
    max_size=4,
)


@st.composite
def messages(draw: st.DrawFn) -> Message:
    code = draw(st.sampled_from(sorted(SPECS)))
    src, dst = draw(ids), draw(ids | st.just(BROADCAST))
    seq = draw(st.integers(0, 0xFFFF))
    prio = draw(st.integers(0, 3))
    spec = SPECS[code]
    body: dict[str, object] = {}
    for name in spec.fields:
        if name == "topic":
            body[name] = draw(topics)
        elif name in ("key",):
            body[name] = draw(keys)
        elif name == "prefix":
            body[name] = draw(st.just("/") | keys)
        elif name == "value":
            body[name] = draw(st.none() | values)
        elif name in ("request_seq", "request_code", "type"):
            body[name] = draw(st.integers(0, 0xFFFF))
        elif name in ("reason", "query_type"):
            body[name] = draw(st.integers(0, 255))
        elif name in ("detail", "identification", "origin"):
            body[name] = draw(st.text(max_size=30))
        elif name in ("local", "initial", "conflict"):
            body[name] = draw(st.booleans())
        elif name == "topics":
            body[name] = draw(st.lists(topics, max_size=4))
        elif name == "nodes":
            body[name] = [
                {"node_id": n, "name": n, "jaus_id": str(j)}
                for n, j in draw(st.lists(st.tuples(st.text(max_size=8), ids), max_size=3))
            ]
        else:
            assert name == "local"
    if code == Code.REPORT_SUBSCRIBERS:
        body["local"] = [str(j) for j in draw(st.lists(ids, max_size=3))]
    return make(code, src, dst, seq, prio, **body)


@settings(max_examples=300)
@given(messages())
def test_round_trip(message: Message) -> None:
    data = encode(message)
    assert decode(data) == message
    assert encode(decode(data)) == data


@settings(max_examples=500)
@given(st.binary(max_size=200))
def test_fuzzed_bytes_never_crash(data: bytes) -> None:
    try:
        decode(data)
    except MessageError as exc:
        assert isinstance(exc.reason, Reason)
    decision = core().decide(DB, data)
    assert decision.reply is not None or decision.action is not None
    ControlCore(TS).receive(data)


@settings(max_examples=300)
@given(messages(), st.data())
def test_mutated_messages_never_crash(message: Message, data: st.DataObject) -> None:
    wire = bytearray(encode(message))
    for _ in range(data.draw(st.integers(1, 4))):
        index = data.draw(st.integers(0, len(wire) - 1))
        wire[index] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(wire)))
    for sample in (bytes(wire), bytes(wire[:cut])):
        decision = core(control=True).decide(DB, sample)
        if decision.reply is not None and decision.reply.code == Code.REJECT_REQUEST:
            Reason(decision.reply["reason"])
        ControlCore(TS).receive(sample)


@settings(max_examples=200)
@given(
    st.dictionaries(
        st.sampled_from(["topic", "key", "value", "prefix", "initial", "zzz"]),
        st.none()
        | st.integers(-(2**63), 2**64 - 1)
        | st.text(max_size=5)
        | st.lists(st.integers(-5, 5), max_size=2),
        max_size=4,
    ),
    st.sampled_from(sorted(SPECS)),
)
def test_fuzzed_bodies_are_rejected_cleanly(body: dict[str, object], code: int) -> None:
    decision = core(control=True).decide(DB, raw(code, body))
    assert decision.reply is not None or decision.action is not None


# -- control channel core and QoS ------------------------------------------------------------------


def test_control_core_answers_queries_and_refuses_wm() -> None:
    me, peer = JausId(1, 2, 1), JausId(1, 3, 1)
    cc = ControlCore(me, "mapper transport")
    query = make(Code.QUERY_IDENTIFICATION, peer, me, 11)
    result = cc.receive(encode(query))
    assert len(result.replies) == 1 and answers(query, result.replies[0])
    assert result.replies[0]["identification"] == "mapper transport"
    pulse = make(Code.QUERY_HEARTBEAT_PULSE, peer, BROADCAST, 12)
    (reply,) = cc.receive(encode(pulse)).replies
    assert answers(pulse, reply) and reply.source == me
    assert not answers(query, reply)
    # a report for a component of this node is delivered
    report = make(Code.REPORT_HEARTBEAT_PULSE, peer, JausId(1, 2, 9))
    assert cc.receive(encode(report)).deliver == report
    # not for this node, our own, malformed
    assert cc.receive(encode(make(Code.REPORT_HEARTBEAT_PULSE, peer, JausId(1, 4, 1)))).dropped == (
        "not_for_us"
    )
    assert cc.receive(encode(make(Code.QUERY_HEARTBEAT_PULSE, me, peer))).dropped == "own"
    assert cc.receive(b"\x01\x02").dropped == "truncated_header"
    # a WM request on the control channel is refused with WRONG_CHANNEL
    subscribe = make(Code.SUBSCRIBE, peer, me, 13, topic="pois")
    result = cc.receive(encode(subscribe))
    assert result.dropped == "wrong_channel" and result.deliver is None
    (refusal,) = result.replies
    assert refusal["reason"] == Reason.WRONG_CHANNEL and answers(subscribe, refusal)


def test_token_bucket_and_priority_queue() -> None:
    bucket = TokenBucket(rate=1000, burst=1500)
    assert bucket.take(1200, 0.0)
    assert not bucket.take(1200, 0.0)
    assert bucket.ready_at(1200) == pytest.approx(0.9)
    assert bucket.take(1200, 1.0)
    queue = SendQueue(limit=3)
    dest = ("127.0.0.1", 9)
    assert queue.push(0, b"low" * 100, dest)
    assert queue.push(3, b"critical", dest)
    assert queue.push(1, b"normal", dest)
    assert not queue.push(2, b"full", dest) and queue.dropped == 1
    bucket = TokenBucket(rate=10, burst=20)
    sent = queue.pop_ready(bucket, 0.0)
    assert [d for d, _ in sent] == [b"critical", b"normal"]  # highest priority first
    assert len(queue) == 1 and queue.wait(bucket, 0.0) == pytest.approx(1.4)
    assert queue.pop_ready(bucket, 1.0) == []
    assert [d for d, _ in queue.pop_ready(bucket, 1.5)] == [b"low" * 100]
    assert queue.wait(bucket, 5.0) is None
    with pytest.raises(ValueError):
        ControlQoS(rate=0).check()
    with pytest.raises(ValueError):
        ControlQoS(dscp=64).check()
    with pytest.raises(ValueError):
        ControlQoS(burst=100).check()
