"""Tests of the network simulator (wmds.testing) with a small fake replica."""

from __future__ import annotations

from collections import deque

import msgpack
import pytest

from wmds.core.codec import packb
from wmds.testing import LinkProfile, SimNetwork, SimReplica, VirtualClock

Address = tuple[str, int]


def beacon(sender: str, n: int = 0) -> bytes:
    """A real-looking envelope: [version 1, type 1 (beacon), sender, payload]."""
    return packb([1, 1, sender, n])


class Pinger:
    """Multicasts a numbered beacon every `period` s; answers unicast "ping" with "pong"."""

    def __init__(self, node_id: str, port: int, period: float | None = None, start: float = 0.0):
        self.node_id = node_id
        self.address: Address = ("10.0.0.1", port)
        self.period = period
        self.timer: float | None = start if period is not None else None
        self.outbox: list[tuple[bytes, Address | None]] = []
        self.received: list[tuple[float, bytes, Address]] = []
        self.fired: list[float] = []
        self.sent_count = 0
        self._events: deque[object] = deque()

    def send(self, data: bytes, dest: Address | None = None) -> None:
        self.outbox.append((data, dest))

    def receive_datagram(self, data: bytes, addr: Address, now: float) -> None:
        self.received.append((now, data, addr))
        self._events.append(("rx", now, data))
        if data == b"ping":
            self.send(b"pong", addr)

    def datagrams_to_send(self, now: float) -> list[tuple[bytes, Address | None]]:
        out, self.outbox = self.outbox, []
        return out

    def get_timer(self) -> float | None:
        return self.timer

    def handle_timer(self, now: float) -> None:
        self.fired.append(now)
        self._events.append(("timer", now))
        self.send(beacon(self.node_id, self.sent_count))
        self.sent_count += 1
        self.timer = now + self.period if self.period is not None else None

    def next_event(self) -> object | None:
        return self._events.popleft() if self._events else None


def make_net(n: int, seed: int = 0, link: LinkProfile | None = None, **kw: float) -> SimNetwork:
    net = SimNetwork(seed, link=link or LinkProfile())
    for i in range(n):
        net.add(Pinger(f"n{i}", 5000 + i, **kw))
    return net


def pinger(net: SimNetwork, node_id: str) -> Pinger:
    replica = net.replica(node_id)
    assert isinstance(replica, Pinger)
    return replica


def test_pinger_satisfies_protocol() -> None:
    replica: SimReplica = Pinger("a", 1)
    assert replica.node_id == "a"


def test_virtual_clock_only_moves_forwards() -> None:
    clock = VirtualClock(1.0)
    clock.advance_to(2.5)
    clock.advance(0.5)
    assert clock.now == clock() == 3.0
    with pytest.raises(ValueError, match="backwards"):
        clock.advance_to(2.0)


def test_delivery_after_the_link_delay() -> None:
    net = make_net(2, link=LinkProfile(delay=0.05))
    a, b = pinger(net, "n0"), pinger(net, "n1")
    a.send(b"hello", b.address)
    net.kick("n0")
    net.run_for(0.049)
    assert b.received == []
    net.run_for(0.002)
    assert b.received == [(pytest.approx(0.05), b"hello", a.address)]
    assert net.now == pytest.approx(0.051)


def test_multicast_reaches_everyone_but_the_sender() -> None:
    net = make_net(4)
    a = pinger(net, "n0")
    a.send(beacon("n0"))
    net.run_for(0.1)
    assert a.received == []
    for node_id in ("n1", "n2", "n3"):
        assert [data for _, data, _ in pinger(net, node_id).received] == [beacon("n0")]
        assert pinger(net, node_id).received[0][2] == a.address
    assert net.stats.delivered == 3
    assert net.stats.nodes["n0"].sent == 1
    assert net.stats.nodes["n1"].received == 1
    assert net.stats.nodes["n0"].received == 0


def test_unicast_routing_and_reply() -> None:
    net = make_net(3)
    a, b, c = (pinger(net, f"n{i}") for i in range(3))
    a.send(b"ping", c.address)
    a.send(b"lost", ("10.9.9.9", 1))
    net.run_for(0.1)
    assert b.received == []
    assert [data for _, data, _ in c.received] == [b"ping"]
    assert [(data, addr) for _, data, addr in a.received] == [(b"pong", c.address)]
    assert net.stats.dropped_no_route == 1
    assert net.stats.delivered == 2


def test_loss_rate_matches_the_profile() -> None:
    net = make_net(2, seed=7, link=LinkProfile(loss=0.3))
    a = pinger(net, "n0")
    for i in range(4000):
        a.send(beacon("n0", i))
    net.run_for(1.0)
    delivered = len(pinger(net, "n1").received)
    assert delivered + net.stats.dropped_loss == 4000
    assert delivered / 4000 == pytest.approx(0.7, abs=0.03)


def test_duplication() -> None:
    net = make_net(2, link=LinkProfile(duplicate=1.0))
    a, b = pinger(net, "n0"), pinger(net, "n1")
    for i in range(10):
        a.send(beacon("n0", i))
    net.run_for(1.0)
    assert len(b.received) == 20
    assert net.stats.duplicated == 10

    net = make_net(2, seed=3, link=LinkProfile(duplicate=0.25))
    for i in range(4000):
        pinger(net, "n0").send(beacon("n0", i))
    net.run_for(1.0)
    assert net.stats.duplicated / 4000 == pytest.approx(0.25, abs=0.03)
    assert len(pinger(net, "n1").received) == 4000 + net.stats.duplicated


def received_numbers(replica: Pinger) -> list[int]:
    return [msgpack.unpackb(data)[3] for _, data, _ in replica.received]


def test_reordering_reorders_and_loses_nothing() -> None:
    net = make_net(2, link=LinkProfile(reorder=0.3, reorder_delay=0.05))
    a, b = pinger(net, "n0"), pinger(net, "n1")
    a.period = 0.001  # one numbered beacon per millisecond from n0
    a.timer = 0.0
    net.run_for(0.1995)
    assert a.sent_count == 200
    a.timer = None
    net.run_for(0.1)
    numbers = received_numbers(b)
    assert sorted(numbers) == list(range(200))
    assert numbers != list(range(200))

    net = make_net(2)
    a = pinger(net, "n0")
    a.period, a.timer = 0.001, 0.0
    net.run_for(0.3)
    assert received_numbers(pinger(net, "n1"))[:100] == list(range(100))


def test_partition_blocks_across_groups_and_heal_restores() -> None:
    net = make_net(4)
    net.partition([["n0", "n1"], ["n2"]])  # n3, named in no group, is a group of its own
    assert net.connected("n0", "n1")
    assert not net.connected("n0", "n2")
    assert not net.connected("n2", "n3")
    assert not net.connected("n0", "n3")
    pinger(net, "n0").send(beacon("n0"))
    net.run_for(0.1)
    assert [len(pinger(net, f"n{i}").received) for i in range(4)] == [0, 1, 0, 0]
    assert net.stats.dropped_partition == 2

    net.heal()
    assert net.connected("n0", "n3")
    pinger(net, "n0").send(beacon("n0"))
    net.run_for(0.1)
    assert [len(pinger(net, f"n{i}").received) for i in range(4)] == [0, 2, 1, 1]


def test_partition_is_checked_on_delivery() -> None:
    net = make_net(2, link=LinkProfile(delay=0.5))
    pinger(net, "n0").send(beacon("n0"))
    net.kick()
    net.partition([["n0"], ["n1"]])
    net.run_for(1.0)
    assert pinger(net, "n1").received == []
    assert net.stats.dropped_partition == 1


def test_partition_rejects_a_node_in_two_groups() -> None:
    net = make_net(2)
    with pytest.raises(ValueError, match="more than one"):
        net.partition([["n0"], ["n0", "n1"]])


def test_isolate() -> None:
    net = make_net(3)
    net.isolate("n2")
    assert net.connected("n0", "n1")
    assert not net.connected("n0", "n2")
    pinger(net, "n2").send(beacon("n2"))
    pinger(net, "n0").send(beacon("n0"))
    net.run_for(0.1)
    assert [len(pinger(net, f"n{i}").received) for i in range(3)] == [0, 1, 0]


def test_per_link_profile_overrides_the_default() -> None:
    net = make_net(3)
    net.set_link("n0", "n2", LinkProfile(loss=1.0))
    pinger(net, "n0").send(beacon("n0"))
    pinger(net, "n2").send(beacon("n2"))
    net.run_for(0.1)
    assert [len(pinger(net, f"n{i}").received) for i in range(3)] == [0, 2, 0]
    net.clear_links()
    net.set_link_profile(LinkProfile(delay=1.0))
    pinger(net, "n0").send(beacon("n0"))
    net.run_for(0.5)
    assert len(pinger(net, "n2").received) == 0
    net.run_for(0.6)
    assert len(pinger(net, "n2").received) == 1


def run_chaos(seed: int) -> tuple[dict[str, object], dict[str, list[object]]]:
    link = LinkProfile(loss=0.2, duplicate=0.1, reorder=0.2, reorder_delay=0.02, jitter=0.003)
    net = make_net(5, seed=seed, link=link, period=0.01)
    net.run_for(2.0)
    return net.stats.as_dict(), net.events


def test_same_seed_same_run_different_seed_different_run() -> None:
    stats, events = run_chaos(1)
    assert stats["delivered"] > 500
    assert run_chaos(1) == (stats, events)
    other_stats, other_events = run_chaos(2)
    assert other_stats != stats
    assert other_events != events


def test_events_are_collected_per_node() -> None:
    net = make_net(2, period=1.0, start=0.5)
    net.run_for(0.6)
    assert net.events["n0"] == [("timer", 0.5), ("rx", pytest.approx(0.501), beacon("n1", 0))]
    assert net.events["n1"] == [("timer", 0.5), ("rx", pytest.approx(0.501), beacon("n0", 0))]


def test_timers_fire_at_their_times() -> None:
    net = make_net(1, period=0.25, start=0.1)
    net.run_for(1.0)
    assert pinger(net, "n0").fired == pytest.approx([0.1, 0.35, 0.6, 0.85])
    assert net.now == 1.0


def test_stale_and_cancelled_timers_are_ignored() -> None:
    net = make_net(2)
    a, b = pinger(net, "n0"), pinger(net, "n1")
    a.timer = 1.0
    b.timer = 1.0
    net.kick()
    a.timer = 2.0  # moved: the entry for 1.0 is stale
    b.timer = None  # cancelled
    net.kick()
    net.run_for(3.0)
    assert a.fired == [2.0]
    assert b.fired == []


def test_a_timer_in_the_past_fires_now() -> None:
    net = make_net(1)
    net.run_for(1.0)
    a = pinger(net, "n0")
    a.timer = 0.2
    net.run_for(0.5)
    assert a.fired == [1.0]


def test_livelock_guard_raises() -> None:
    net = make_net(1)
    stuck = pinger(net, "n0")
    stuck.timer = 0.5
    stuck.period = 0.0  # asks for its timer again at the same instant, forever
    with pytest.raises(RuntimeError, match=r"livelock.*'n0'"):
        net.run_for(1.0)
    assert stuck.fired[-1] == 0.5
    assert len(stuck.fired) == net.livelock_limit


def test_bytes_and_datagrams_per_message_type() -> None:
    net = make_net(3)
    a = pinger(net, "n0")
    b_beacon = packb([1, 1, "n0", "hello"])
    b_records = packb([1, 2, "n0", "topic", 0, 0, []])
    a.send(b_beacon)
    a.send(b_records, pinger(net, "n1").address)
    a.send(b"\x00garbage")
    net.run_for(0.1)
    node = net.stats.nodes["n0"]
    assert node.sent_by_type == {"beacon": 1, "records": 1, "unknown": 1}
    assert node.sent_bytes_by_type == {
        "beacon": len(b_beacon),
        "records": len(b_records),
        "unknown": 8,
    }
    assert net.stats.sent_bytes_by_type == node.sent_bytes_by_type
    assert node.sent == 3
    assert node.sent_bytes == len(b_beacon) + len(b_records) + 8
    assert net.stats.nodes["n1"].received_bytes == len(b_beacon) + len(b_records) + 8
    assert net.stats.nodes["n2"].received == 2

    net.reset_stats()
    assert net.stats.sent == 0
    assert set(net.stats.nodes) == {"n0", "n1", "n2"}


def test_remove_detaches_a_node() -> None:
    net = make_net(3, link=LinkProfile(delay=0.5))
    a, c = pinger(net, "n0"), pinger(net, "n2")
    a.send(beacon("n0"))
    net.kick()
    removed = net.remove("n2")
    assert removed is c
    assert net.node_ids == ["n0", "n1"]
    assert net.replicas == [a, pinger(net, "n1")]
    net.run_for(1.0)
    assert c.received == []
    assert net.stats.dropped_detached == 1
    c.send(beacon("n2"))
    a.send(b"ping", c.address)
    net.run_for(1.0)
    assert len(pinger(net, "n1").received) == 1
    assert net.stats.dropped_no_route == 1


def test_add_rejects_duplicates() -> None:
    net = make_net(1)
    with pytest.raises(ValueError, match="already attached"):
        net.add(Pinger("n0", 9))
    with pytest.raises(ValueError, match="already used"):
        net.add(Pinger("x", 5000))


def test_run_until_true() -> None:
    net = make_net(2, period=1.0, start=3.0)
    assert net.run_until_true(lambda: bool(pinger(net, "n1").received), timeout=10.0)
    assert net.now == pytest.approx(3.1)
    assert not net.run_until_true(lambda: False, timeout=2.0, check_every=0.5)
    assert net.now == pytest.approx(5.1)
    with pytest.raises(ValueError):
        net.run_until(1.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("loss", -0.1),
        ("loss", 1.5),
        ("duplicate", 2.0),
        ("reorder", float("nan")),
        ("reorder_delay", -1.0),
        ("delay", -0.001),
        ("jitter", float("inf")),
    ],
)
def test_invalid_link_profile(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"LinkProfile.{field}"):
        LinkProfile(**{field: value})
