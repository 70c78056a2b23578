"""Deterministic network simulator for sans-IO replicas.

This module owns the test and benchmark harness: a `VirtualClock`, a `LinkProfile` (loss,
duplication, reordering, delay, jitter) and a `SimNetwork` that wires any number of replicas
(anything shaped like `SimReplica`, such as `wmds.core.Replica`) together on virtual time,
in the style of the h11 and aioquic tests. Nothing here touches sockets or the wall clock, and
every random choice comes from one seeded `random.Random`, so a run is reproducible.

A typical test::

    net = SimNetwork(seed=1, link=LinkProfile(loss=0.2))
    for replica in replicas:
        net.add(replica)
    net.partition([["a", "b"], ["c"]])
    net.run_for(5.0)
    net.heal()
    assert net.run_until_true(lambda: converged(replicas), timeout=30.0)
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from wmds.core.codec import peek_type

Address = tuple[str, int]

_REST = -1  # partition group of every node named in no group


class SimReplica(Protocol):
    """What the simulator needs from a replica (a sans-IO protocol core)."""

    @property
    def node_id(self) -> str: ...

    @property
    def address(self) -> Address:
        """Unicast address: the source of every datagram it sends, where unicasts reach it."""
        ...

    def receive_datagram(self, data: bytes, addr: Address, now: float) -> None: ...

    def datagrams_to_send(self, now: float) -> list[tuple[bytes, Address | None]]:
        """Outgoing datagrams; a destination of None means multicast to the group."""
        ...

    def get_timer(self) -> float | None:
        """Absolute time of the next timer, or None."""
        ...

    def handle_timer(self, now: float) -> None: ...

    def next_event(self) -> object | None: ...


class VirtualClock:
    """Virtual time in seconds; it only moves forwards. Calling it returns the time."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    @property
    def now(self) -> float:
        return self._now

    def __call__(self) -> float:
        return self._now

    def advance_to(self, t: float) -> None:
        if t < self._now:
            raise ValueError(f"the clock never goes backwards (now {self._now}, asked {t})")
        self._now = float(t)

    def advance(self, seconds: float) -> None:
        self.advance_to(self._now + seconds)


@dataclass(frozen=True, slots=True)
class LinkProfile:
    """How a one-way link treats each datagram (each receiver of a multicast independently).

    `loss`, `duplicate` and `reorder` are probabilities; a duplicate copy gets its own delay;
    a reordered datagram is held back by an extra uniform(0, `reorder_delay`) seconds. Every
    datagram takes `delay` seconds plus uniform(0, `jitter`).
    """

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay: float = 0.01
    delay: float = 0.001
    jitter: float = 0.0
    # True when the link neither loses, duplicates nor varies, so no random draws are needed.
    fixed: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"LinkProfile.{name} is a probability in [0, 1], got {value!r}")
        for name in ("reorder_delay", "delay", "jitter"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"LinkProfile.{name} is seconds >= 0, got {value!r}")
        varies = self.loss or self.duplicate or self.jitter or (self.reorder and self.reorder_delay)
        object.__setattr__(self, "fixed", not varies)


@dataclass(slots=True)
class NodeStats:
    """Traffic of one node. A multicast counts once as sent, once per receiver as received."""

    sent: int = 0
    sent_bytes: int = 0
    received: int = 0
    received_bytes: int = 0
    sent_by_type: dict[str, int] = field(default_factory=dict)
    sent_bytes_by_type: dict[str, int] = field(default_factory=dict)


@dataclass(slots=True)
class SimStats:
    """Network-wide counters. Drops, duplicates and deliveries count per receiver copy."""

    nodes: dict[str, NodeStats] = field(default_factory=dict)
    sent: int = 0
    sent_bytes: int = 0
    sent_by_type: dict[str, int] = field(default_factory=dict)
    sent_bytes_by_type: dict[str, int] = field(default_factory=dict)
    delivered: int = 0
    delivered_bytes: int = 0
    duplicated: int = 0
    dropped_loss: int = 0
    dropped_partition: int = 0
    dropped_no_route: int = 0
    dropped_detached: int = 0  # in flight to a node when it was removed

    def as_dict(self) -> dict[str, Any]:
        """A plain copy, ready for JSON."""
        return asdict(self)


class SimNetwork:
    """Replicas on a simulated datagram network, driven by a virtual clock.

    The event queue is a heap of ``(time, seq, node_id, data, src_id, src_addr)`` entries; a
    timer entry has ``data`` None. ``seq`` breaks ties in push order, so equal-time events run
    first-come first-served and nothing else is ever compared.
    """

    def __init__(
        self,
        seed: int = 0,
        *,
        link: LinkProfile = LinkProfile(),
        clock: VirtualClock | None = None,
        livelock_limit: int = 10_000,
    ) -> None:
        self.rng = random.Random(seed)
        self.clock = clock if clock is not None else VirtualClock()
        self.livelock_limit = livelock_limit
        self.stats = SimStats()
        self.events: dict[str, list[object]] = {}
        self._link = link
        self._links: dict[tuple[str, str], LinkProfile] = {}
        self._replicas: dict[str, SimReplica] = {}
        self._by_address: dict[Address, str] = {}
        self._group_of: dict[str, int] | None = None
        self._heap: list[tuple[Any, ...]] = []
        self._seq = itertools.count()
        self._armed: dict[str, tuple[float, int]] = {}  # node -> (timer asked for, heap seq)
        self._spin: dict[str, tuple[float, int]] = {}  # node -> (instant, timer handles there)

    # -- membership ----------------------------------------------------------------------

    @property
    def now(self) -> float:
        return self.clock.now

    def add(self, replica: SimReplica) -> None:
        node_id, address = replica.node_id, replica.address
        if node_id in self._replicas:
            raise ValueError(f"node {node_id!r} is already attached")
        if address in self._by_address:
            raise ValueError(f"address {address!r} is already used by {self._by_address[address]}")
        self._replicas[node_id] = replica
        self._by_address[address] = node_id
        self.stats.nodes.setdefault(node_id, NodeStats())
        self.events.setdefault(node_id, [])

    def remove(self, node_id: str) -> SimReplica:
        """Detach a node: it neither sends nor receives, and datagrams in flight to it are lost."""
        replica = self._replicas.pop(node_id)
        del self._by_address[replica.address]
        self._armed.pop(node_id, None)
        self._spin.pop(node_id, None)
        kept = []
        for entry in self._heap:
            if entry[2] != node_id:
                kept.append(entry)
            elif entry[3] is not None:
                self.stats.dropped_detached += 1
        heapq.heapify(kept)
        self._heap = kept
        return replica

    def replica(self, node_id: str) -> SimReplica:
        return self._replicas[node_id]

    @property
    def replicas(self) -> list[SimReplica]:
        return list(self._replicas.values())

    @property
    def node_ids(self) -> list[str]:
        return list(self._replicas)

    # -- links and partitions ------------------------------------------------------------

    def set_link(self, a: str, b: str, profile: LinkProfile) -> None:
        """Override the profile of both directions between `a` and `b`."""
        self._links[(a, b)] = profile
        self._links[(b, a)] = profile

    def set_link_profile(self, profile: LinkProfile) -> None:
        """Change the default profile (pairs set with `set_link` keep theirs)."""
        self._link = profile

    def clear_links(self) -> None:
        self._links.clear()

    def link(self, src: str, dst: str) -> LinkProfile:
        return self._links.get((src, dst), self._link)

    def partition(self, groups: Iterable[Iterable[str]]) -> None:
        """Only nodes of the same group exchange datagrams; unnamed nodes form one more group.

        Checked on delivery, so datagrams already in flight across the cut are lost too.
        """
        group_of: dict[str, int] = {}
        for index, group in enumerate(groups):
            for node_id in group:
                if node_id in group_of:
                    raise ValueError(f"node {node_id!r} is in more than one partition group")
                group_of[node_id] = index
        self._group_of = group_of

    def isolate(self, node_id: str) -> None:
        """Cut one node off from every other (replaces any current partition)."""
        self.partition([[node_id]])

    def heal(self) -> None:
        self._group_of = None

    def connected(self, a: str, b: str) -> bool:
        group_of = self._group_of
        return group_of is None or group_of.get(a, _REST) == group_of.get(b, _REST)

    # -- running -------------------------------------------------------------------------

    def kick(self, node_id: str | None = None) -> None:
        """Collect outgoing datagrams, events and the timer of one node (or all) now.

        Call it after operating on a replica outside the simulation loop (a local write).
        """
        now = self.clock.now
        targets = [node_id] if node_id is not None else list(self._replicas)
        for target in targets:
            self._after_step(target, self._replicas[target], now)

    def run_for(self, seconds: float) -> None:
        self.run_until(self.clock.now + seconds)

    def run_until(self, t: float) -> None:
        """Kick every node, then handle deliveries and timers in time order up to `t`."""
        clock = self.clock
        if t < clock.now:
            raise ValueError(f"cannot run until {t}: it is already {clock.now}")
        self.kick()
        heap, replicas, stats, nodes = self._heap, self._replicas, self.stats, self.stats.nodes
        pop = heapq.heappop
        now = clock.now
        while heap and heap[0][0] <= t:
            when, seq, node_id, data, src_id, src_addr = pop(heap)
            if when > now:
                clock.advance_to(when)
                now = when
            replica = replicas[node_id]
            if data is None:
                armed = self._armed.get(node_id)
                if armed is None or armed[1] != seq:
                    continue  # stale: the timer was moved or cancelled since
                del self._armed[node_id]
                self._check_spin(node_id, now)
                replica.handle_timer(now)
            else:
                group_of = self._group_of
                if group_of is not None and group_of.get(node_id, _REST) != group_of.get(
                    src_id, _REST
                ):
                    stats.dropped_partition += 1
                    continue
                size = len(data)
                stats.delivered += 1
                stats.delivered_bytes += size
                node_stats = nodes[node_id]
                node_stats.received += 1
                node_stats.received_bytes += size
                replica.receive_datagram(data, src_addr, now)
            self._after_step(node_id, replica, now)
        clock.advance_to(t)

    def run_until_true(
        self, predicate: Callable[[], bool], timeout: float, check_every: float = 0.1
    ) -> bool:
        """Run until `predicate()` holds (checked every `check_every` s) or `timeout` s pass."""
        if check_every <= 0:
            raise ValueError(f"check_every must be > 0, got {check_every!r}")
        deadline = self.clock.now + timeout
        while not predicate():
            if self.clock.now >= deadline:
                return False
            self.run_until(min(self.clock.now + check_every, deadline))
        return True

    def reset_stats(self) -> None:
        self.stats = SimStats(nodes={node_id: NodeStats() for node_id in self._replicas})

    # -- internals -----------------------------------------------------------------------

    def _check_spin(self, node_id: str, now: float) -> None:
        instant, count = self._spin.get(node_id, (None, 0))
        count = count + 1 if instant == now else 1
        if count > self.livelock_limit:
            raise RuntimeError(
                f"livelock: replica {node_id!r} handled its timer {count - 1} times at t={now}"
                " and still asks for a timer at or before now"
            )
        self._spin[node_id] = (now, count)

    def _after_step(self, node_id: str, replica: SimReplica, now: float) -> None:
        """Send what `replica` has queued, re-arm its timer and collect its events."""
        outgoing = replica.datagrams_to_send(now)
        if outgoing:
            self._send(node_id, replica, outgoing, now)
        timer = replica.get_timer()
        armed = self._armed.get(node_id)
        if timer is None:
            if armed is not None:
                del self._armed[node_id]  # its heap entry goes stale
        elif armed is None or armed[0] != timer:
            seq = next(self._seq)
            self._armed[node_id] = (timer, seq)
            heapq.heappush(self._heap, (max(timer, now), seq, node_id, None, None, None))
        event = replica.next_event()
        if event is not None:
            events = self.events[node_id]
            while event is not None:
                events.append(event)
                event = replica.next_event()

    def _send(
        self,
        src_id: str,
        replica: SimReplica,
        outgoing: list[tuple[bytes, Address | None]],
        now: float,
    ) -> None:
        stats = self.stats
        node_stats = stats.nodes[src_id]
        src_addr = replica.address
        links, default = self._links, self._link
        for data, dest in outgoing:
            size = len(data)
            kind = peek_type(data)
            node_stats.sent += 1
            node_stats.sent_bytes += size
            node_stats.sent_by_type[kind] = node_stats.sent_by_type.get(kind, 0) + 1
            node_stats.sent_bytes_by_type[kind] = node_stats.sent_bytes_by_type.get(kind, 0) + size
            stats.sent += 1
            stats.sent_bytes += size
            stats.sent_by_type[kind] = stats.sent_by_type.get(kind, 0) + 1
            stats.sent_bytes_by_type[kind] = stats.sent_bytes_by_type.get(kind, 0) + size
            if dest is None and default.fixed and not links:
                # The common benchmark case, kept to one heap push per receiver.
                at, heap, seq = now + default.delay, self._heap, self._seq
                for dst_id in self._replicas:
                    if dst_id != src_id:
                        heapq.heappush(heap, (at, next(seq), dst_id, data, src_id, src_addr))
            elif dest is None:
                for dst_id in self._replicas:
                    if dst_id != src_id:
                        profile = links.get((src_id, dst_id), default)
                        self._transmit(now, src_id, src_addr, data, dst_id, profile)
            else:
                dst_id = self._by_address.get(dest)
                if dst_id is None:
                    stats.dropped_no_route += 1
                else:
                    profile = links.get((src_id, dst_id), default) if links else default
                    self._transmit(now, src_id, src_addr, data, dst_id, profile)

    def _transmit(
        self,
        now: float,
        src_id: str,
        src_addr: Address,
        data: bytes,
        dst_id: str,
        profile: LinkProfile,
    ) -> None:
        """Put one copy (or two, or none) of a datagram for one receiver on the queue."""
        if profile.fixed:
            entry = (now + profile.delay, next(self._seq), dst_id, data, src_id, src_addr)
            heapq.heappush(self._heap, entry)
            return
        rnd = self.rng.random
        if profile.loss and rnd() < profile.loss:
            self.stats.dropped_loss += 1
            return
        copies = 1
        if profile.duplicate and rnd() < profile.duplicate:
            copies = 2
            self.stats.duplicated += 1
        for _ in range(copies):
            delay = profile.delay
            if profile.jitter:
                delay += rnd() * profile.jitter
            if profile.reorder and rnd() < profile.reorder:
                delay += rnd() * profile.reorder_delay
            entry = (now + delay, next(self._seq), dst_id, data, src_id, src_addr)
            heapq.heappush(self._heap, entry)
