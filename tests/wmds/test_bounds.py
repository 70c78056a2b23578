"""Bounded resources under abuse by a peer (one that has the team key, or an insecure team):
topics announced by the thousand, beaconing senders by the ten thousand, beacon intervals of
an hour, fragments of one byte by the hundred thousand. Virtual time, no sockets."""

from __future__ import annotations

import tracemalloc

import pytest

from wmds.core import Dot, LimitError, PeerLost, Record, Replica, ReplicaConfig, VersionVector
from wmds.core.codec import decode, encode_beacon, encode_fragment, encode_records, peek_type
from wmds.core.config import REMOTE_TOPICS_MAX, SUBSCRIPTIONS_MAX, TOPICS_MAX
from wmds.core.errors import ValidationError
from wmds.core.fragments import FRAGMENT_COST_MIN, PARTIALS_PER_SENDER, Reassembler
from wmds.core.messages import Address, Beacon, Fragment, Nack, Request, TopicDigest
from wmds.core.peers import PEERS_MAX
from wmds.services import ontology
from wmds.testing import LinkProfile, SimNetwork

FLOOD = [f"flood-{i:04d}" for i in range(1200)]


def replica(node: str = "me", **overrides: object) -> Replica:
    options: dict[str, object] = {"node_id": node, "address": (f"addr-{node}", 47070)}
    options.update(overrides)
    return Replica(ReplicaConfig(**options))  # type: ignore[arg-type]


def beacon(
    sender: str,
    topics: list[str] | tuple[str, ...] = (),
    interval_ms: int = 1000,
    part: int = 0,
    parts: int = 1,
) -> bytes:
    digests = tuple(TopicDigest(topic, 1, bytes(8)) for topic in topics)
    address = (f"addr-{sender}", 47070)
    return encode_beacon(Beacon(sender, "", "", "", address, interval_ms, part, parts, digests))


def flood_beacon(sender: str, topics: list[str]) -> list[bytes]:
    """One round of beacon parts announcing `topics` (at most 200 per part)."""
    chunks = [topics[i : i + 200] for i in range(0, len(topics), 200)]
    return [beacon(sender, chunk, part=i, parts=len(chunks)) for i, chunk in enumerate(chunks)]


def records(sender: str, topic: str, key: str, counter: int = 1) -> bytes:
    record = Record(topic, key, {"active": True}, Dot(sender, counter), VersionVector())
    (data,) = encode_records(sender, topic, 0, 0, [record], 1200)
    return data


def sent(r: Replica, now: float) -> list[tuple[bytes, Address | None]]:
    r.handle_timer(now)
    return r.datagrams_to_send(now)


# -- topics ------------------------------------------------------------------------------


def test_the_reserved_topics_are_the_team_ontology() -> None:
    assert ReplicaConfig(node_id="me").reserved_topics == ontology.TOPICS


def test_a_beacon_announcing_1200_topics_skips_those_beyond_the_limit_only() -> None:
    r = replica(subscribe_all=True)
    sent(r, 0.0)
    # The flood, then the team's topics in the last part: each is still looked at.
    for data in flood_beacon("flooder", [*FLOOD, *sorted(ontology.TOPICS)]):
        r.receive_datagram(data, ("addr-flooder", 47070), 0.5)  # never raises
    held = set(r.topics)
    assert len(held) <= TOPICS_MAX
    assert held >= ontology.TOPICS
    assert len(held - ontology.TOPICS) == REMOTE_TOPICS_MAX
    assert r.stats.ignored["topic_limit"] == len(FLOOD) - REMOTE_TOPICS_MAX
    # Digests after the refused ones still schedule catch-up requests.
    requested = {
        message.topic
        for data, dest in sent(r, 2.0)
        if peek_type(data) == "request" and isinstance(message := decode(data, 65507), Request)
    }
    assert {"team", "alerts"} <= requested
    # A later alert arrives; a record of a topic beyond the limit is counted, not raised.
    r.receive_datagram(records("robot", "alerts", "/nodes/robot/alert"), ("addr-robot", 1), 3.0)
    entry = r.get("alerts", "/nodes/robot/alert")
    assert entry is not None and entry.value == {"active": True}
    r.receive_datagram(records("robot", "flood-9999", "/x"), ("addr-robot", 1), 3.0)
    assert r.stats.ignored["topic_limit"] == len(FLOOD) - REMOTE_TOPICS_MAX + 1
    assert "flood-9999" not in r.topics


def test_a_topic_flood_from_the_network_leaves_room_for_local_subscriptions() -> None:
    r = replica(subscribe_all=True)
    for data in flood_beacon("flooder", FLOOD):
        r.receive_datagram(data, ("addr-flooder", 47070), 0.0)
    for i in range(SUBSCRIPTIONS_MAX):
        r.subscribe(f"mine-{i:03d}")
    with pytest.raises(LimitError, match=f"at most {SUBSCRIPTIONS_MAX} topics can be subscribed"):
        r.subscribe("one-more")
    with pytest.raises(LimitError):
        r.put("one-more", "/k", {}, 0.0)  # a local write would subscribe it
    r.subscribe("objects")  # reserved: always admitted
    r.put("alerts", "/nodes/me/alert", {"active": True}, 0.0)
    assert len(r.topics) <= TOPICS_MAX
    assert {"objects", "alerts"} <= set(r.topics)


def test_subscriptions_have_a_lower_cap_than_the_total() -> None:
    r = replica(topics=frozenset({"alerts"}))
    for i in range(SUBSCRIPTIONS_MAX):
        r.subscribe(f"t{i:04d}")
    with pytest.raises(LimitError):
        r.subscribe("t9999")
    assert TOPICS_MAX - len(ontology.TOPICS) > SUBSCRIPTIONS_MAX
    with pytest.raises(ValidationError, match="at most"):
        ReplicaConfig(
            node_id="me", topics=frozenset(f"t{i:04d}" for i in range(SUBSCRIPTIONS_MAX + 1))
        )


# -- peers -------------------------------------------------------------------------------


def test_the_peer_table_stays_capped_under_10k_beaconing_senders() -> None:
    r = replica(topics=frozenset({"objects"}))
    sent(r, 0.0)
    r.receive_datagram(beacon("friend"), ("addr-friend", 47070), 0.1)
    for i in range(10_000):
        r.receive_datagram(beacon(f"sender-{i:05d}"), (f"addr-{i}", 47070), 0.2)
    peers = r.peers()
    assert len(peers) == PEERS_MAX
    assert r.stats.ignored["peer_limit"] == 10_001 - PEERS_MAX
    r.receive_datagram(beacon("friend"), ("addr-friend", 47070), 0.3)  # known: still heard
    assert any(p.node_id == "friend" and p.last_heard == 0.3 for p in r.peers())


def test_a_peer_announcing_an_hour_interval_is_lost_soon_after_it_falls_silent() -> None:
    r = replica(topics=frozenset({"objects"}))
    sent(r, 0.0)
    r.receive_datagram(beacon("sleepy", interval_ms=3_600_000), ("addr-sleepy", 47070), 0.5)
    lost_at = None
    now = 0.5
    while lost_at is None and now < 600.0:
        now += 0.5
        sent(r, now)
        while (event := r.next_event()) is not None:
            if isinstance(event, PeerLost) and event.node_id == "sleepy":
                lost_at = now
    assert lost_at is not None and lost_at - 0.5 <= 4 * 8 * 1.0 + 2.0  # 4 x 8 of our 1 s


def _beacon_intervals(r: Replica, start: float, end: float) -> list[float]:
    """Drive `r` from `start` to `end`: the intervals its beacons announced meanwhile."""
    intervals = []
    now = start
    while now < end:
        now += 0.1
        for data, _ in sent(r, now):
            if isinstance(message := decode(data, 65507), Beacon):
                intervals.append(message.interval_ms / 1000.0)
    return intervals


def test_our_beacon_interval_counts_only_peers_heard_recently() -> None:
    r = replica(topics=frozenset({"objects"}))
    sent(r, 0.0)
    for i in range(1000):  # a burst of senders, each claiming an hour between beacons
        data = beacon(f"sender-{i:04d}", interval_ms=3_600_000)
        r.receive_datagram(data, (f"addr-{i}", 47070), 0.5)
    assert max(_beacon_intervals(r, 0.5, 100.0)) > 20.0  # it counted while it was recent
    assert _beacon_intervals(r, 100.0, 330.0)[-1] <= 1.25  # a team of one again
    assert r.peers() == []


# -- fragments ---------------------------------------------------------------------------


def _stranger_fragments(count: int) -> list[bytes]:
    return [encode_fragment(Fragment("stranger", i + 1, 0, 2, b"x")) for i in range(count)]


def test_100k_one_byte_fragments_use_bounded_memory_and_get_no_nacks() -> None:
    r = replica(topics=frozenset({"objects"}))
    sent(r, 0.0)
    datagrams = _stranger_fragments(100_000)
    for data in datagrams[:80_000]:
        r.receive_datagram(data, ("10.9.9.9", 4444), 0.5)
    tracemalloc.start()  # over the last 20k only: it is slow
    try:
        before = tracemalloc.get_traced_memory()[0]
        for data in datagrams[80_000:]:
            r.receive_datagram(data, ("10.9.9.9", 4444), 0.5)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert len(r._reassembler) <= PARTIALS_PER_SENDER
    assert r._reassembler.cost <= PARTIALS_PER_SENDER * FRAGMENT_COST_MIN
    assert r.stats.dropped["fragment_partials"] == 100_000 - PARTIALS_PER_SENDER
    assert grown < 256 * 1024  # nothing kept per further fragment
    nacks = []
    now = 0.5
    while now < 40.0:
        now += 0.1
        nacks += [dest for d, dest in sent(r, now) if peek_type(d) == "nack"]
    assert nacks == []  # "stranger" never beaconed
    assert r.stats.ignored["nack_unknown_peer"] > 0
    assert len(r._reassembler) == 0  # given up on after max_nacks rounds


def test_tiny_chunks_are_charged_a_kib_each_and_one_sender_cannot_take_the_budget() -> None:
    r = replica(topics=frozenset({"objects"}), max_value_bytes=64 * 1024, reassembly_bytes=2 << 20)
    sender_budget = 4 * r.config.max_message  # four of the largest, more than a quarter here
    source = ("10.9.9.9", 4444)
    r.receive_datagram(encode_fragment(Fragment("friend", 1, 0, 3, bytes(1000))), source, 0.0)
    for i in range(65_000):  # one message of 65535 one-byte chunks fits the message limit
        r.receive_datagram(encode_fragment(Fragment("hog", 7, i, 65_535, b"x")), source, 0.0)
        assert r._reassembler.cost <= sender_budget + 2 * FRAGMENT_COST_MIN
    assert r.stats.dropped["fragment_budget"] > 0
    for index, size in ((1, 1000), (2, 10)):
        fragment = Fragment("friend", 1, index, 3, bytes(size))
        r.receive_datagram(encode_fragment(fragment), source, 0.1)
    assert len(r._reassembler) == 1  # the hog's, what is left of it; the friend's completed
    assert r.stats.dropped["invalid"] + r.stats.dropped["malformed"] == 1  # zeros: no message


def test_nacks_go_to_the_address_the_peer_announced_not_the_fragment_source() -> None:
    r = replica(topics=frozenset({"objects"}))
    sent(r, 0.0)
    r.receive_datagram(beacon("friend"), ("addr-friend", 47070), 0.1)
    fragment = encode_fragment(Fragment("friend", 5, 0, 3, bytes(500)))
    r.receive_datagram(fragment, ("spoofed", 9), 0.2)
    out = [(decode(d, 65507), dest) for d, dest in sent(r, 0.5) if peek_type(d) == "nack"]
    assert len(out) == 1
    nack, dest = out[0]
    assert isinstance(nack, Nack) and nack.msg_id == 5 and nack.missing == (1, 2)
    assert dest == ("addr-friend", 47070)


def test_nack_deadlines_back_off_reset_on_progress_and_give_up() -> None:
    r = Reassembler("me", max_message=1 << 20, budget=1 << 24, nack_delay=0.2, max_nacks=6)
    r.add(Fragment("a", 1, 0, 4, b"aa"), 0.0)
    r.add(Fragment("b", 1, 0, 2, b"bb"), 0.0)
    r.add(Fragment("a", 1, 1, 4, b"aa"), 0.1)  # progress: a's first Nack waits until 0.3
    assert r.next_deadline() == pytest.approx(0.2)
    nacks, _ = r.due(0.2)
    assert [(to, n.missing) for to, n in nacks] == [("b", (1,))]
    assert r.next_deadline() == pytest.approx(0.3)
    times: list[float] = []
    abandoned = 0
    now = 0.2
    while len(r):
        when = r.next_deadline()
        assert when is not None and when >= now
        now = when
        nacks, gone = r.due(now)
        times += [round(now, 3) for to, _ in nacks if to == "a"]
        abandoned += gone
    # Then 0.4, 0.8, 1.6, 3.2 and 6.4 s apart, and abandoned 12.8 s after the 6th.
    assert times == [0.3, 0.7, 1.5, 3.1, 6.3, 12.7]
    assert abandoned == 2 and r.cost == 0


def test_lost_fragments_are_still_recovered_from_known_peers() -> None:
    net = SimNetwork(seed=5, link=LinkProfile(loss=0.2, delay=0.003))
    a = replica("a", topics=frozenset({"snapshots"}))
    b = replica("b", topics=frozenset({"snapshots"}))
    net.add(a)
    net.add(b)
    net.run_for(3.0)
    blob = bytes(range(256)) * 800
    a.put("snapshots", "/snapshots/1", {"jpeg": blob}, net.now)
    assert net.run_until_true(lambda: b.get("snapshots", "/snapshots/1") is not None, 60.0)
    assert net.stats.sent_by_type.get("nack", 0) > 0
    assert b.stats.ignored["nack_unknown_peer"] == 0
