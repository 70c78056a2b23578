"""Live tests of the Transport Service through real nodes on 127.0.0.1 (a private group per test):
the Figure 2 sequence, the reasons only a live node can give, and the control channel on its own
group and port, with its own QoS."""

from __future__ import annotations

import asyncio
import random
import socket
from collections.abc import AsyncIterator, Callable

import pytest

from tests.aio.conftest import MakeNode, Net, random_port
from tests.helpers import eventually
from wmds.services.jaus import (
    ControlChannel,
    ControlConfig,
    ControlQoS,
    Grant,
    LocalComponent,
    Permissions,
    TransportService,
)
from wmds.services.jaus_messages import (
    BROADCAST,
    Code,
    JausId,
    Message,
    Reason,
    decode,
    encode,
    make,
)

SUBSCRIBER_TS, SUBSCRIBER_DB = "1.1.1", "1.1.5"  # left node of Figure 2
PUBLISHER_TS, PUBLISHER_DB = "1.2.1", "1.2.5"  # right node


def control_config(net: Net, **qos: int) -> ControlConfig:
    """The control channel of this test: another group and port than the WM channel's."""
    while True:
        group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
        port = random_port()
        if (group, port) != (net.group, net.port) and port != net.port:
            return ControlConfig(group=group, port=port, qos=ControlQoS(**qos))


@pytest.fixture
def control(net: Net) -> ControlConfig:
    return control_config(net)


@pytest.fixture
async def channels() -> AsyncIterator[Callable[..., ControlChannel]]:
    opened: list[ControlChannel] = []

    def make_channel(*args: object, **kw: object) -> ControlChannel:
        channel = ControlChannel(*args, **kw)  # type: ignore[arg-type]
        opened.append(channel)
        return channel

    yield make_channel
    for channel in opened:
        await channel.stop()


async def next_report(
    component: LocalComponent, topic: str, key: str, timeout: float = 5.0
) -> Message:
    """The next ReportPublication for `key` (skipping others)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while True:
        message = await component.receive(max(0.01, deadline - loop.time()))
        if message.code == Code.REPORT_PUBLICATION and message["key"] == key:
            assert message["topic"] == topic
            return message


def an_object(title: str, **fields: object) -> dict[str, object]:
    """A value the ontology accepts in topic `objects`."""
    base = {"title": title, "notes": "", "hazard": False, "snapshot": "", "created_by": "c1",
            "edited_by": "c1", "edited_ms": 1}  # fmt: skip
    return {**base, **fields}


def a_poi(label: str) -> dict[str, object]:
    """A value the ontology accepts in topic `pois`."""
    return {"x": 1.0, "y": 2.0, "label": label, "designated_by": "c1", "status": "open"}


async def test_figure_2_subscribe_then_publish_is_delivered(make_node: MakeNode) -> None:
    left = await make_node("left", topics=frozenset({"team"}), jaus_id="1.1")
    right = await make_node("right", topics=frozenset({"team", "objects"}), jaus_id="1.2.0")
    async with TransportService(left) as ts_left, TransportService(right) as ts_right:
        assert str(ts_left.id) == SUBSCRIBER_TS and str(ts_right.id) == PUBLISHER_TS
        db_left = ts_left.connect(SUBSCRIBER_DB)
        db_right = ts_right.connect(PUBLISHER_DB)

        # 1. The left WM Object Database service subscribes through its Transport Service.
        assert "objects" not in left.topics
        confirm = db_left.subscribe("objects")
        assert confirm is not None and confirm.code == Code.CONFIRM_SUBSCRIBE, confirm
        assert confirm["topic"] == "objects" and confirm.destination == db_left.id
        assert "objects" in left.topics  # handed to the PUBSUB transport: the node subscribed

        # 2. The subscription reaches the publishing node: the left node's beacons carry it.
        await eventually(
            lambda: [s.node_id for s in ts_right.subscribers("objects")] == [left.node_id],
            what="the publisher sees the subscriber",
        )
        (sub,) = ts_right.subscribers("objects")
        assert sub.name == "left" and sub.jaus_id == "1.1"
        peer = next(p for p in right.peers() if p.node_id == left.node_id)
        assert "objects" in peer.sync
        report = db_right.request(Code.QUERY_SUBSCRIBERS, topic="objects")
        assert report is not None and report.code == Code.REPORT_SUBSCRIBERS
        assert [n["node_id"] for n in report["nodes"]] == [left.node_id]
        mine = db_left.request(Code.QUERY_SUBSCRIPTIONS)
        assert mine is not None and mine["topics"] == ["objects"]

        # 3. Later the right WM Object Database service publishes on the topic.
        value = an_object("suspicious box", hazard=True)
        done = db_right.publish("objects", "/objects/o1", value)
        assert done is not None and done.code == Code.CONFIRM_PUBLISH, done

        # 4. Delivered by topic to the subscribed service, and replicated into the left WMDS.
        delivered = await next_report(db_left, "objects", "/objects/o1")
        assert delivered["value"] == value
        assert delivered["origin"] == right.node_id and delivered["local"] is False
        assert delivered.source == ts_left.id and delivered.destination == db_left.id
        entry = left.topic("objects").get("/objects/o1")
        assert entry is not None and entry.value == value

        # A delete is delivered as a publication without a value.
        db_right.publish("objects", "/objects/o1", None)
        gone = await next_report(db_left, "objects", "/objects/o1")
        assert gone["value"] is None

        # Unsubscribing releases the node's subscription; the publisher stops seeing it.
        bye = db_left.unsubscribe("objects")
        assert bye is not None and bye.code == Code.CONFIRM_UNSUBSCRIBE
        assert "objects" not in left.topics
        await eventually(lambda: ts_right.subscribers("objects") == [], what="subscriber gone")


async def test_late_subscriber_gets_current_state_and_prefix_filter(make_node: MakeNode) -> None:
    a = await make_node("a", topics=frozenset({"pois"}), jaus_id="3.1.0")
    b = await make_node("b", topics=frozenset(), jaus_id="3.2.0")
    async with TransportService(a) as ts_a, TransportService(b) as ts_b:
        writer = ts_a.connect("3.1.9")
        for i in range(3):
            assert writer.publish("pois", f"/pois/p{i}", a_poi(f"door {i}")) is not None
        writer.publish("pois", "/pois/x", a_poi("elsewhere"))
        two = ts_b.connect("3.2.5")
        three = ts_b.connect("3.2.6")
        assert two.subscribe("pois", "/pois/p1") is not None
        assert three.subscribe("pois", initial=False) is not None
        message = await two.receive(5.0)
        assert message["key"] == "/pois/p1" and message["value"] == a_poi("door 1")
        writer.publish("pois", "/pois/y", a_poi("late"))
        late = await next_report(three, "pois", "/pois/y")
        assert late["value"] == a_poi("late")
        writer.publish("pois", "/pois/p1", a_poi("door 1, again"))
        again = await next_report(two, "pois", "/pois/p1")
        assert again["value"] == a_poi("door 1, again")
        while not two.inbox.empty():  # its prefix keeps the other POIs out
            assert two.inbox.get_nowait()["key"] == "/pois/p1"
        # Disconnecting the last subscriber releases the topic on b.
        two.close()
        three.close()
        assert "pois" not in b.topics


async def test_live_reasons_invalid_value_and_transport_failure(make_node: MakeNode) -> None:
    node = await make_node(
        "small", topics=frozenset(), jaus_id="4.1.0", replica_options={"max_value_bytes": 1024}
    )
    permissions = Permissions({"4.1.5": Grant(), "4.1.6": Grant(publish=frozenset({"pois"}))})
    ts = TransportService(node, permissions=permissions)
    db = ts.connect("4.1.5")
    other = ts.connect("4.1.6")
    not_ontology = db.publish("objects", "/objects/bad", {"blob": b"x"})
    assert not_ontology is not None and not_ontology["reason"] == Reason.INVALID_VALUE
    assert "field 'title'" in not_ontology["detail"]
    too_big = db.publish("objects", "/objects/big", an_object("big", notes="x" * 3_000))
    assert too_big is not None and too_big["reason"] == Reason.INVALID_VALUE, too_big
    assert "1024" in too_big["detail"] or "limit" in too_big["detail"]
    refused = other.publish("objects", "/objects/o", an_object("o"))
    assert refused is not None and refused["reason"] == Reason.NOT_PERMITTED
    ok = other.publish("pois", "/pois/p", a_poi("p"))
    assert ok is not None and ok.code == Code.CONFIRM_PUBLISH
    await node.stop()
    failed = db.publish("pois", "/pois/q", a_poi("q"))
    assert failed is not None and failed["reason"] == Reason.TRANSPORT_FAILURE, failed
    await ts.close()


async def test_control_channel_carries_standard_jaus_between_endpoints(
    control: ControlConfig, channels: Callable[..., ControlChannel]
) -> None:
    one = channels("5.1.1", control, identification="operator-1 OCU")
    two = channels("5.2.1", control, identification="mapper robot")
    await one.start()
    await two.start()
    assert one.group_address == two.group_address == (control.group, control.port)
    # Query/Report identification and heartbeat, one to one and broadcast.
    ident = await one.request(make(Code.QUERY_IDENTIFICATION, one.own, two.own, one.next_seq()))
    assert ident.code == Code.REPORT_IDENTIFICATION and ident["identification"] == "mapper robot"
    pulse = await two.request(make(Code.QUERY_HEARTBEAT_PULSE, two.own, BROADCAST, 77))
    assert pulse.code == Code.REPORT_HEARTBEAT_PULSE and pulse.source == one.own
    # Any other standard message is delivered to the receiver.
    one.send(make(Code.REPORT_HEARTBEAT_PULSE, one.own, JausId(5, 2, 9), 5))
    got = await two.receive(3.0)
    assert got.source == one.own and got.destination == JausId(5, 2, 9)
    # WM PUBSUB messages never go on the control channel.
    assert not one.send(make(Code.SUBSCRIBE, one.own, two.own, topic="pois"))
    assert one.counters["refused_wm"] == 1
    # and one forced onto it (raw datagram) is refused with WRONG_CHANNEL.
    raw_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        raw_sock.bind(("127.0.0.1", 0))
        raw_sock.settimeout(3.0)
        request = make(Code.SUBSCRIBE, JausId(5, 9, 1), two.own, 3, topic="pois")
        raw_sock.sendto(encode(request), two.unicast_address)
        data = await asyncio.get_running_loop().run_in_executor(None, raw_sock.recv, 2048)
    finally:
        raw_sock.close()
    refusal = decode(data)
    assert refusal.code == Code.REJECT_REQUEST and refusal["reason"] == Reason.WRONG_CHANNEL
    # Its own QoS: the IP priority (DSCP) of its sending socket.
    tos = one.send_socket.getsockopt(socket.IPPROTO_IP, socket.IP_TOS)
    assert tos == control.qos.dscp << 2


async def test_control_channel_rate_budget_paces_sends(
    net: Net, channels: Callable[..., ControlChannel]
) -> None:
    config = control_config(net, rate=4000, burst=1200)
    sender = channels("6.1.1", config)
    receiver = channels("6.2.1", config)
    await sender.start()
    await receiver.start()
    loop = asyncio.get_running_loop()
    start = loop.time()
    for i in range(12):  # ~190 bytes each: 2.3 kB, twice the burst
        message = make(
            Code.REPORT_IDENTIFICATION,
            sender.own,
            receiver.own,
            i,
            query_type=4,
            type=1,
            identification="x" * 170,
        )
        assert sender.send(message)
    seqs = [(await receiver.receive(5.0)).seq for _ in range(12)]
    assert seqs == list(range(12))
    assert loop.time() - start >= 0.2  # held back by the budget, not dropped
    assert sender.counters["paced"] >= 1 and sender.counters["sent"] == 12


async def test_transport_service_separates_the_channels(
    make_node: MakeNode, net: Net, control: ControlConfig, channels: Callable[..., ControlChannel]
) -> None:
    a = await make_node("ocu", topics=frozenset({"pois"}), jaus_id="7.1")
    b = await make_node("ugv", topics=frozenset({"pois"}), jaus_id="7.2.0")
    ch_a = channels("7.1.1", control, identification="ocu transport")
    ch_b = channels("7.2.1", control, identification="ugv transport")
    await ch_a.start()
    await ch_b.start()
    async with (
        TransportService(a, control=ch_a) as ts_a,
        TransportService(b, control=ch_b) as ts_b,
    ):
        wm, ctl = ts_a.channels()["wm"], ts_a.channels()["control"]
        assert (wm["group"], wm["port"]) == (net.group, net.port)
        assert (ctl["group"], ctl["port"]) == (control.group, control.port)
        assert (wm["group"], wm["port"]) != (ctl["group"], ctl["port"])
        assert ctl["dscp"] == 48 and ctl["budget"] != wm["budget"]
        # The WM sockets keep the default IP priority; the control socket is marked.
        assert a._sockets is not None
        assert a._sockets.unicast.getsockopt(socket.IPPROTO_IP, socket.IP_TOS) == 0
        assert ch_a.send_socket.getsockopt(socket.IPPROTO_IP, socket.IP_TOS) == 48 << 2

        # A component's standard JAUS query to the other node goes over the control channel.
        robot = ts_a.connect("7.1.7")
        assert robot.send(robot.message(Code.QUERY_IDENTIFICATION, JausId(7, 2, 1))) is None
        answer = await robot.receive(3.0)
        assert answer.code == Code.REPORT_IDENTIFICATION
        assert answer["identification"] == "ugv transport" and answer.source == ts_b.id

        # A standard message to a component of the same node stays on the node.
        db_a = ts_a.connect("7.1.5")
        robot.send(robot.message(Code.REPORT_HEARTBEAT_PULSE, db_a.id))
        pulse = await db_a.receive(1.0)
        assert pulse.code == Code.REPORT_HEARTBEAT_PULSE and pulse.source == robot.id

        # Meanwhile WM traffic flows on its own channel through the PUBSUB transport.
        db_b = ts_b.connect("7.2.5")
        db_b.subscribe("pois", initial=False)
        robot.publish("pois", "/pois/p1", a_poi("door"))
        got = await next_report(db_b, "pois", "/pois/p1")
        assert got["origin"] == a.node_id

        # Neither channel saw the other's datagrams (beacons would be dropped as malformed).
        await asyncio.sleep(0.3)
        for ch in (ch_a, ch_b):
            assert not [k for k in ch.counters if k.startswith("dropped_")], ch.counters
        for node in (a, b):
            assert node.counters()["dropped"] == {}, node.counters()
    with pytest.raises(ValueError, match="must not share"):
        TransportService(
            a, control=channels("7.1.2", ControlConfig(group=net.group, port=net.port))
        )
