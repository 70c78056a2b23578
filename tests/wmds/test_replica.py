"""The Replica state machine: beacons, batching, catch-up, pacing, fragments, bad input."""

from __future__ import annotations

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmds.core import (
    Dot,
    KeyChanged,
    Knowledge,
    LimitError,
    NotSubscribedError,
    PeerJoined,
    PeerLost,
    Record,
    Replica,
    ReplicaConfig,
    SyncFinished,
    VersionVector,
)
from wmds.core.codec import (
    TYPE_NAMES,
    decode,
    encode_busy,
    encode_end,
    encode_fragment,
    encode_leave,
    encode_nack,
    encode_request,
    peek_type,
)
from wmds.core.messages import Beacon, Busy, End, Fragment, Leave, Nack, Records, Request
from wmds.testing import LinkProfile, SimNetwork

T = "objects"


def replica(node: str, **overrides: object) -> Replica:
    options: dict[str, object] = {
        "node_id": node,
        "address": (f"addr-{node}", 47070),
        "topics": frozenset({T}),
    }
    options.update(overrides)
    return Replica(ReplicaConfig(**options))  # type: ignore[arg-type]


def team(*nodes: str, seed: int = 1, link: LinkProfile | None = None, **kw: object):
    net = SimNetwork(seed=seed, link=link or LinkProfile(delay=0.002))
    replicas = [replica(n, **kw) for n in nodes]
    for r in replicas:
        net.add(r)
    return net, replicas


def start(r: Replica, now: float = 0.0) -> list[tuple[bytes, object]]:
    r.handle_timer(now)
    return r.datagrams_to_send(now)


def test_beacon_fits_one_datagram_with_a_thousand_writers() -> None:
    r = replica("me", topics=frozenset({T, "positions", "alerts", "map", "snapshots"}))
    for i in range(1000):
        writer = f"robot-{i:04d}-with-a-long-name"
        record = Record(T, f"/k/{i}", {"v": i}, Dot(writer, 7 + i % 5), VersionVector())
        r.store(T).apply(record)
    assert len(r.store(T).knowledge.nodes()) == 1000
    start(r)
    r.handle_timer(10.0)
    beacons = [d for d, dest in r.datagrams_to_send(10.0) if peek_type(d) == "beacon"]
    assert len(beacons) == 1 and len(beacons[0]) <= 1200
    beacon = decode(beacons[0], 1200)
    assert isinstance(beacon, Beacon)
    assert {d.topic for d in beacon.topics} == set(r.topics)


def test_beacon_with_many_topics_is_split_into_parts() -> None:
    topics = frozenset(f"topic-{i:02d}-padded-name-xxxxx" for i in range(40))
    r = replica("me", topics=topics)
    start(r)
    r.handle_timer(5.0)
    beacons = [decode(d, 1200) for d, _ in r.datagrams_to_send(5.0)]
    assert len(beacons) > 1
    assert all(isinstance(b, Beacon) and b.parts == len(beacons) for b in beacons)
    assert {d.topic for b in beacons for d in b.topics} == set(topics)  # type: ignore[union-attr]


def _records_sent(out: list[tuple[bytes, object]]) -> list[Record]:
    return [
        rec
        for d, _ in out
        if peek_type(d) == "records"
        for rec in decode(d, 1200).records  # type: ignore[union-attr]
    ]


def test_a_write_after_quiet_goes_at_once_and_a_burst_is_batched() -> None:
    r = replica("me")
    start(r)
    r.datagrams_to_send(0.0)
    r.put(T, "/first", {"i": 0}, 1.0)
    out = r.datagrams_to_send(1.0)  # no batch delay after a quiet spell
    assert [rec.key for rec in _records_sent(out)] == ["/first"]
    assert all(dest is None for _, dest in out)  # multicast
    for i in range(200):  # a burst right after: held for the batch delay...
        r.put(T, f"/k/{i}", {"i": i}, 1.001)
    assert _records_sent(r.datagrams_to_send(1.001)) == []
    timer = r.get_timer()
    assert timer is not None and timer <= 1.0 + r.config.batch_delay
    r.handle_timer(1.0 + r.config.batch_delay)
    out = r.datagrams_to_send(1.0 + r.config.batch_delay)
    sent = [d for d, _ in out if peek_type(d) == "records"]
    assert all(len(d) <= 1200 for d in sent)
    # ...then sent together, many records per datagram.
    assert [rec.key for rec in _records_sent(out)] == [f"/k/{i}" for i in range(200)]
    assert len(sent) <= 5  # ~ 200 records of ~20 bytes in 1200-byte datagrams


def test_request_is_stateless_and_answered_with_what_it_lacks() -> None:
    r = replica("me")
    start(r)
    for i in range(10):
        r.put(T, f"/k/{i}", {"i": i}, 0.0)
    r.put(T, "/k/0", {"i": "again"}, 0.0)  # supersedes me:1
    r.handle_timer(1.0)
    r.datagrams_to_send(1.0)
    known = Knowledge.of_dots(Dot("me", c) for c in range(1, 6))
    request = encode_request(Request("asker", T, 42, known))
    answers = []
    for attempt in range(2):  # the same request twice gets the same answer: no session
        now = 2.0 + attempt
        r.receive_datagram(request, ("addr-asker", 1), now)
        out = r.datagrams_to_send(now)
        assert all(dest == ("addr-asker", 1) for _, dest in out)
        answers.append([decode(d, 1200) for d, _ in out])
    assert answers[0] == answers[1]
    batches = [m for m in answers[0] if isinstance(m, Records)]
    end = answers[0][-1]
    assert isinstance(end, End) and end.req_id == 42 and end.batches == len(batches)
    sent_dots = {rec.dot.counter for b in batches for rec in b.records}
    assert sent_dots == {6, 7, 8, 9, 10, 11}  # 1-5 known; superseded dot 1 is never re-sent
    assert end.knowledge == r.store(T).knowledge


def test_catch_up_merges_knowledge_only_after_a_complete_answer() -> None:
    net, (a, b) = team("a", "b")
    net.run_for(2.0)
    net.isolate("b")
    for i in range(30):
        a.put(T, f"/k/{i % 10}", {"i": i}, net.now)  # 30 dots, 10 versions held
    net.run_for(1.0)
    net.heal()
    assert net.run_until_true(lambda: a.store(T).knowledge == b.store(T).knowledge, 10.0)
    assert len(b.store(T)) == 10
    finished = [e for e in net.events["b"] if isinstance(e, SyncFinished)]
    assert finished and finished[-1].complete and finished[-1].peer == "a"


def test_a_lost_answer_batch_means_no_knowledge_is_merged() -> None:
    a, b = replica("a"), replica("b")
    start(a)
    start(b)
    a.put(T, "/x", {"v": 1}, 0.0)
    # b hears a beacon from a, which knows more: it asks a for what it lacks.
    for data in _beacons_of(a, 1.0):
        b.receive_datagram(data, a.address, 1.0)
    b.handle_timer(1.5)
    request = decode(
        next(d for d, _ in b.datagrams_to_send(1.5) if peek_type(d) == "request"), 1200
    )
    assert isinstance(request, Request) and request.knowledge == Knowledge()
    superseded = Knowledge.of_dots([Dot("a", c) for c in range(1, 11)])

    # The answer says two batches were sent but only the End arrives: knowledge stays.
    b.receive_datagram(
        encode_end(End("a", T, request.req_id, 2, superseded)), ("addr-a", 47070), 1.6
    )
    assert b.store(T).knowledge.count() == 0
    b.handle_timer(1.6 + b.config.request_timeout + 0.01)
    assert b.store(T).knowledge.count() == 0
    assert any(isinstance(e, SyncFinished) and not e.complete for e in iter(b.next_event, None))


def test_only_one_request_per_topic_at_a_time_and_spread_over_time() -> None:
    names = [f"n{i}" for i in range(12)]
    net, replicas = team(*names)
    net.run_for(2.0)
    net.isolate("n0")
    for r in replicas[1:]:
        r.put(T, f"/from/{r.node_id}", {"x": 1}, net.now)
    net.run_for(2.0)
    net.reset_stats()
    net.heal()
    net.run_for(1.2)  # about one beacon round: n0 hears 11 peers that are ahead
    requests = net.stats.nodes["n0"].sent_by_type.get("request", 0)
    assert 1 <= requests <= 2
    assert net.run_until_true(lambda: len(replicas[0].keys(T)) == 11, 20.0)


def test_answers_are_paced_under_the_send_budget() -> None:
    budget, burst = 50_000, 12_000
    net, (a, b) = team("a", "b", send_budget=budget, send_burst=burst)
    net.run_for(2.0)
    net.isolate("b")
    for i in range(2000):
        a.put(T, f"/k/{i}", {"pad": "x" * 100}, net.now)
    net.run_for(1.0)
    net.heal()
    net.reset_stats()
    t0 = net.now
    samples = []
    for _ in range(40):
        net.run_for(0.25)
        answered = net.stats.nodes["a"].sent_bytes_by_type.get("records", 0)
        samples.append((net.now - t0, answered))
    assert samples[-1][1] > 200_000  # the answer did flow
    for elapsed, sent in samples:
        assert sent <= burst + budget * elapsed + 1200
    assert net.run_until_true(lambda: len(b.keys(T)) == 2000, 30.0)


def test_a_second_request_while_answering_is_refused() -> None:
    r = replica("me", send_budget=10_000, send_burst=2_400)
    start(r)
    for i in range(300):
        r.put(T, f"/k/{i}", {"pad": "y" * 50}, 0.0)
    r.handle_timer(1.0)
    r.datagrams_to_send(1.0)
    request = encode_request(Request("asker", T, 7, Knowledge()))
    r.receive_datagram(request, ("addr-asker", 1), 1.0)
    r.receive_datagram(request, ("addr-asker", 1), 1.01)
    assert r.stats.refused["answer_in_progress"] == 1


def test_large_value_is_fragmented_and_gaps_are_requested() -> None:
    net, (a, b) = team("a", "b", link=LinkProfile(loss=0.2, delay=0.003))
    net.run_for(2.0)
    blob = random.Random(3).randbytes(300_000)
    a.put(T, "/snapshots/1", {"jpeg": blob}, net.now)
    assert net.run_until_true(lambda: b.get(T, "/snapshots/1") is not None, 60.0)
    entry = b.get(T, "/snapshots/1")
    assert entry is not None and entry.value == {"jpeg": blob}
    assert net.stats.sent_by_type.get("nack", 0) > 0  # lost fragments were asked for again


def test_value_over_the_limit_is_refused_at_put_naming_the_limit() -> None:
    r = replica("me", max_value_bytes=64 * 1024)
    with pytest.raises(LimitError, match=r"over the limit of 65536 bytes \(64\.0 KiB\)"):
        r.put(T, "/big", {"b": bytes(70_000)}, 0.0)
    assert r.keys(T) == []


def test_unsubscribed_topics_are_refused_locally_and_ignored_remotely() -> None:
    net, (a, b) = team("a", "b")
    b.unsubscribe(T)
    with pytest.raises(NotSubscribedError, match="not subscribed"):
        b.put(T, "/x", {}, 0.0)
    net.run_for(1.0)
    a.put(T, "/x", {"v": 1}, net.now)
    net.run_for(2.0)
    assert b.topics == [] and b.stats.ignored["not_subscribed"] >= 1


def test_subscribe_all_stores_every_topic_seen() -> None:
    net = SimNetwork(seed=2, link=LinkProfile(delay=0.002))
    a = replica("a", topics=frozenset({"alerts", "map"}))
    b = replica("b", topics=frozenset(), subscribe_all=True)
    net.add(a)
    net.add(b)
    a.put("alerts", "/nodes/a/alert", {"active": True}, 0.0)
    a.put("map", "/tiles/0/0", {"cells": b"\x00" * 64}, 0.0)
    assert net.run_until_true(lambda: b.get("map", "/tiles/0/0") is not None, 10.0)
    assert set(b.topics) == {"alerts", "map"}


def test_events_for_local_and_remote_changes_and_peers() -> None:
    net, (a, b) = team("a", "b")
    net.run_for(2.0)
    a.put(T, "/x", {"v": 1}, net.now)
    net.kick("a")
    net.run_for(1.0)
    local = [e for e in net.events["a"] if isinstance(e, KeyChanged)]
    remote = [e for e in net.events["b"] if isinstance(e, KeyChanged)]
    assert local and local[0].local and local[0].entry is not None
    assert remote and not remote[0].local and remote[0].entry.value == {"v": 1}  # type: ignore
    assert any(isinstance(e, PeerJoined) and e.peer.node_id == "a" for e in net.events["b"])
    net.remove("a")
    net.run_for(10.0)
    assert any(isinstance(e, PeerLost) and e.node_id == "a" for e in net.events["b"])
    assert b.peers() == []


def test_sync_state_says_how_far_behind_a_peer_we_are() -> None:
    net, (a, b) = team("a", "b")
    net.run_for(2.0)
    net.isolate("b")
    for i in range(25):
        a.put(T, f"/k/{i}", {"i": i}, net.now)
    net.run_for(1.0)
    # b hears a's beacon (one way) without being able to ask: it knows it is 25 behind.
    beacon = next(d for d, _ in [(x, None) for x in _beacons_of(a, net.now + 5.0)] if peek_type(d))
    b.receive_datagram(beacon, a.address, net.now)
    peer = next(p for p in b.peers() if p.node_id == "a")
    assert b.sync_state(peer, T) == (False, 25)
    net.heal()
    assert net.run_until_true(lambda: b.sync_state(b.peers()[0], T) == (True, 0), 10.0)


def _beacons_of(r: Replica, now: float) -> list[bytes]:
    r.handle_timer(now)
    return [d for d, _ in r.datagrams_to_send(now) if peek_type(d) == "beacon"]


def test_own_multicast_echo_is_ignored() -> None:
    r = replica("me")
    start(r)
    for data in _beacons_of(r, 1.0):
        r.receive_datagram(data, r.address, 1.0)
    assert r.stats.ignored["own"] >= 1 and not r.stats.dropped


@given(st.lists(st.binary(max_size=300), max_size=30))
def test_garbage_never_raises_and_is_counted(datagrams: list[bytes]) -> None:
    r = replica("me")
    start(r)
    for data in datagrams:
        r.receive_datagram(data, ("x", 1), 1.0)
    r.handle_timer(2.0)
    r.datagrams_to_send(2.0)
    counted = sum(r.stats.dropped.values()) + sum(r.stats.ignored.values())
    assert counted + sum(r.stats.received.values()) == len(datagrams)


def test_truncated_and_corrupted_real_datagrams_never_raise() -> None:
    net, (a, _) = team("a", "b")
    a.put(T, "/x", {"v": [1, 2, {"deep": b"\x01"}]}, 0.0)
    net.run_for(2.0)
    a.handle_timer(net.now + 2)
    a.put(T, "/y", {"v": 2}, net.now + 2)
    a.handle_timer(net.now + 3)
    samples = [d for d, _ in a.datagrams_to_send(net.now + 3)]
    knowledge = a.store(T).knowledge
    samples += [
        encode_request(Request("a", T, 5, knowledge)),
        encode_end(End("a", T, 5, 1, knowledge)),
        encode_fragment(Fragment("a", 9, 1, 3, b"chunk-of-a-message")),
        encode_nack(Nack("a", 9, (0, 2, 3))),
        encode_busy(Busy("a", T, 5, 1500)),
        encode_leave(Leave("a")),
    ]
    assert {peek_type(d) for d in samples} >= set(TYPE_NAMES.values())
    rng = random.Random(9)
    victim = replica("v")
    start(victim)
    for data in samples:
        for cut in range(len(data)):
            victim.receive_datagram(data[:cut], ("x", 1), 1.0)
        for _ in range(200):
            flipped = bytearray(data)
            flipped[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            victim.receive_datagram(bytes(flipped), ("x", 1), 1.0)
    assert sum(victim.stats.dropped.values()) > 0


def test_a_value_at_the_default_limit_crosses_a_lossy_link() -> None:
    net, (a, b) = team("a", "b", link=LinkProfile(loss=0.05, delay=0.003))
    net.run_for(2.0)
    limit = a.config.max_value_bytes
    assert limit >= 4 * 1024 * 1024
    blob = random.Random(4).randbytes(limit - 32)
    a.put(T, "/snapshots/big", {"jpeg": blob}, net.now)
    assert net.run_until_true(lambda: b.get(T, "/snapshots/big") is not None, 120.0)
    entry = b.get(T, "/snapshots/big")
    assert entry is not None and entry.value == {"jpeg": blob}


def test_a_gap_in_live_updates_is_repaired_before_the_next_beacon() -> None:
    net, (a, b) = team("a", "b", beacon_interval=10.0)
    net.run_for(12.0)  # both have beaconed; the next beacons are ~10 s away
    net.set_link("a", "b", LinkProfile(loss=1.0))
    a.put(T, "/lost", {"v": 1}, net.now)
    net.kick("a")
    net.run_for(0.1)
    net.clear_links()
    a.put(T, "/next", {"v": 2}, net.now)  # arrives, and shows b that a:1 is missing
    net.kick("a")
    net.run_for(0.05)
    assert b.get(T, "/next") is not None and b.get(T, "/lost") is None
    assert net.run_until_true(lambda: b.get(T, "/lost") is not None, 1.0)


def test_busy_is_sent_when_the_answer_could_not_start_soon() -> None:
    r = replica("me", send_budget=10_000, send_burst=2_400)
    start(r)
    for i in range(300):
        r.put(T, f"/k/{i}", {"pad": "y" * 50}, 0.0)
    r.handle_timer(1.0)
    r.datagrams_to_send(1.0)
    r.receive_datagram(encode_request(Request("p", T, 7, Knowledge())), ("addr-p", 1), 1.0)
    r.datagrams_to_send(1.0)
    r.receive_datagram(encode_request(Request("q", T, 8, Knowledge())), ("addr-q", 1), 1.0)
    replies = [(decode(d, 65507), dest) for d, dest in r.datagrams_to_send(1.0)]
    busy = [(m, dest) for m, dest in replies if isinstance(m, Busy)]
    assert len(busy) == 1 and busy[0][1] == ("addr-q", 1)
    assert busy[0][0].req_id == 8 and busy[0][0].retry_ms >= 1000
    assert r.stats.refused["busy"] == 1


def test_a_requester_told_busy_gives_up_at_once_and_avoids_that_peer() -> None:
    a, b = replica("a"), replica("b")
    start(a)
    start(b)
    a.put(T, "/x", {"v": 1}, 0.0)
    for data in _beacons_of(a, 1.0):
        b.receive_datagram(data, a.address, 1.0)
    b.handle_timer(1.5)
    request = next(
        decode(d, 1200) for d, _ in b.datagrams_to_send(1.5) if peek_type(d) == "request"
    )
    b.receive_datagram(encode_busy(Busy("a", T, request.req_id, 5000)), a.address, 1.6)
    events = list(iter(b.next_event, None))
    assert any(isinstance(e, SyncFinished) and not e.complete for e in events)
    for data in _beacons_of(a, 2.0):  # still busy: no new request to a
        b.receive_datagram(data, a.address, 2.0)
    b.handle_timer(3.0)
    assert not [d for d, _ in b.datagrams_to_send(3.0) if peek_type(d) == "request"]
    for data in _beacons_of(a, 7.0):  # after retry_ms: a may be asked again
        b.receive_datagram(data, a.address, 7.0)
    b.handle_timer(7.5)
    assert [d for d, _ in b.datagrams_to_send(7.5) if peek_type(d) == "request"]


def test_a_snapshot_being_sent_does_not_hold_back_an_alert() -> None:
    net, (a, b) = team("a", "b", topics=frozenset({"alerts", "snapshots"}))
    net.run_for(2.0)
    a.put("snapshots", "/snap/1", {"jpeg": random.Random(5).randbytes(4_000_000)}, net.now)
    net.kick("a")
    net.run_for(1.0)  # the snapshot's fragments are being paced out (about 16 s of budget)
    assert b.get("snapshots", "/snap/1") is None
    a.put("alerts", "/nodes/a/alert", {"active": True}, net.now)
    net.kick("a")
    sent_at = net.now
    assert net.run_until_true(lambda: b.get("alerts", "/nodes/a/alert") is not None, 5.0, 0.01)
    assert net.now - sent_at < 0.3


def test_a_big_catch_up_does_not_hold_back_an_alert_catch_up() -> None:
    net, (a, b) = team("a", "b", topics=frozenset({"alerts", "map"}))
    net.run_for(2.0)
    net.isolate("b")
    tile = random.Random(6).randbytes(1000)
    for i in range(2000):  # 2 MB of map tiles: 8 s at the default budget
        a.put("map", f"/tiles/{i}", {"cells": tile}, net.now)
    a.put("alerts", "/nodes/a/alert", {"active": True, "reason": "blocked"}, net.now)
    net.run_for(2.0)
    net.heal()
    healed = net.now
    assert net.run_until_true(lambda: b.get("alerts", "/nodes/a/alert") is not None, 10.0, 0.01)
    alert_after = net.now - healed
    assert len(b.keys("map")) < 1000  # the map answer is still flowing...
    assert alert_after < 1.6  # ...and the alert came within one beacon round and a few 100 ms
    assert net.run_until_true(lambda: len(b.keys("map")) == 2000, 30.0)


def test_live_updates_from_a_peer_do_not_make_us_look_behind_it() -> None:
    net, (a, b) = team("a", "b", beacon_interval=10.0)
    net.run_for(12.0)  # beacons exchanged; the next ones are ~10 s away
    for i in range(5):
        a.put(T, f"/k/{i}", {"i": i}, net.now)
    net.kick("a")
    net.run_for(0.1)
    assert len(b.keys(T)) == 5
    peer = next(p for p in b.peers() if p.node_id == "a")
    assert b.sync_state(peer, T) == (True, 0)  # a's beacon predates its writes


def test_a_leaving_peer_is_forgotten_at_once_and_known_again_by_its_next_beacon() -> None:
    net, (a, b, c) = team("a", "b", "c")
    assert net.run_until_true(lambda: len(a.peers()) == 2 and len(b.peers()) == 2, 10.0)
    net.events["b"].clear()
    a.leave()
    net.kick("a")
    net.run_for(0.05)  # a few link delays, far less than a beacon interval
    assert [p.node_id for p in b.peers()] == ["c"] and [p.node_id for p in c.peers()] == ["b"]
    assert any(isinstance(e, PeerLost) and e.node_id == "a" for e in net.events["b"])
    assert net.run_until_true(lambda: len(b.peers()) == 2, 5.0)  # a did not stop: it beacons


def test_a_leave_ends_a_catch_up_request_to_the_leaver() -> None:
    net, (a, b) = team("a", "b", send_budget=50_000, send_burst=12_000)
    net.run_for(2.0)
    net.isolate("b")
    for i in range(2000):
        a.put(T, f"/k/{i}", {"pad": "x" * 100}, net.now)
    net.run_for(1.0)
    net.heal()
    assert net.run_until_true(lambda: bool(b._outstanding), 5.0, 0.01)  # paced: seconds long
    net.events["b"].clear()
    a.leave()
    net.kick("a")
    net.run_for(0.05)
    finished = [e for e in net.events["b"] if isinstance(e, SyncFinished)]
    assert [(e.peer, e.complete) for e in finished] == [("a", False)]
    assert not b._outstanding and b.peers() == []


def test_a_new_subscription_catches_up_from_the_last_beacons_not_the_next() -> None:
    net = SimNetwork(seed=4, link=LinkProfile(delay=0.002))
    a = replica("a", topics=frozenset({T, "extra"}), beacon_interval=5.0)
    b = replica("b", beacon_interval=5.0)
    for r in (a, b):
        net.add(r)
    a.put("extra", "/e", {"v": 1}, 0.0)
    assert net.run_until_true(lambda: bool(b.peers()) and bool(a.peers()), 12.0)
    assert "extra" in b.peers()[0].topics and "extra" not in b.topics
    b.subscribe("extra")
    assert b.catch_up("extra", net.now)
    net.kick("b")
    started = net.now
    assert net.run_until_true(lambda: b.get("extra", "/e") is not None, 5.0, 0.01)
    assert net.now - started < 0.5  # request_jitter (0.2 s) and a few link delays
    assert not b.catch_up("extra", net.now)  # nothing more to ask: a's digest is ours now
    assert not b.catch_up("unknown", net.now)
