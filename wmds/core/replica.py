"""`Replica`: the sans-IO replication state machine of one WMDS node.

Datagrams and the current time go in (`receive_datagram`, `handle_timer`), datagrams to send
(`datagrams_to_send`), the next timer (`get_timer`) and events (`next_event`) come out. The
local API (`put`, `delete`, `get`, `keys`) works on the replica's own stores only; nothing
here blocks, sleeps, reads a clock or touches a socket. docs/replication.md explains the
protocol; docs/wire-protocol.md the datagrams.
"""

from __future__ import annotations

import random
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from wmds.core.codec import (
    decode,
    encode_beacon,
    encode_busy,
    encode_end,
    encode_leave,
    encode_nack,
    encode_records,
    encode_request,
    packb,
    peek_type,
    signing_bytes,
    value_size,
)
from wmds.core.config import (
    BEACON_INTERVAL_MAX,
    REMOTE_TOPICS_MAX,
    SUBSCRIPTIONS_MAX,
    TOPICS_MAX,
    ReplicaConfig,
)
from wmds.core.errors import DecodeError, LimitError, NotSubscribedError, UnauthorizedError
from wmds.core.events import (
    Event,
    KeyChanged,
    PeerJoined,
    PeerLost,
    SyncFinished,
    TopicSubscribed,
)
from wmds.core.fragments import Fragmenter, Reassembler
from wmds.core.ids import Value, check_topic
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
from wmds.core.pacing import TokenBucket
from wmds.core.peers import PeerInfo, PeerTable
from wmds.core.policy import HeldRecords, RecordPolicy, Verdict, Withdrawal, withdrawal_of
from wmds.core.record import Entry, Record
from wmds.core.sendqueue import PacedQueue, Queued
from wmds.core.store import Dirty, TopicStore
from wmds.core.vclock import VersionVector

UDP_MAX = 65507
EXPIRY_CHECK = 1.0  # s between two looks for lost peers


@dataclass
class ReplicaStats:
    """Counters a node shows to its operator; drops are counted by reason, never raised."""

    sent: Counter[str] = field(default_factory=Counter)  # datagrams by message type
    sent_bytes: Counter[str] = field(default_factory=Counter)
    received: Counter[str] = field(default_factory=Counter)
    received_bytes: int = 0
    dropped: Counter[str] = field(default_factory=Counter)  # bad input, by reason
    ignored: Counter[str] = field(default_factory=Counter)  # valid but not for us
    refused: Counter[str] = field(default_factory=Counter)  # requests not answered
    # Records the policy refused, by reason, and by (peer they came from, reason); records
    # held for their writer's certificate, by reason.
    rejected: Counter[str] = field(default_factory=Counter)
    rejected_from: Counter[tuple[str, str]] = field(default_factory=Counter)
    held: Counter[str] = field(default_factory=Counter)
    # Records taken in and later withdrawn by the policy (a revocation learned after them),
    # removed from the stores, by reason.
    purged: Counter[str] = field(default_factory=Counter)


@dataclass
class Changes:
    """What the storage layer must write: per topic, the store's dirty state."""

    topics: dict[str, tuple[Dirty, TopicStore]]
    dropped_topics: set[str]

    def __bool__(self) -> bool:
        return bool(self.topics or self.dropped_topics)


@dataclass
class _Pending:
    """A catch-up request of ours waiting for its answer."""

    req_id: int
    peer: str
    deadline: float
    received: set[int] = field(default_factory=set)
    records: int = 0
    end: End | None = None
    rejected: bool = False  # the answer held a record the policy refused


class Replica:
    def __init__(self, config: ReplicaConfig) -> None:
        self.config = config
        self.node_id = config.node_id
        self.origin = config.node_id if config.origin is None else config.origin
        self.address: Address = config.address or (config.node_id, 0)
        seed = config.seed
        if seed is None:
            seed = f"wmds:{config.node_id}:{config.incarnation}"
        self._rng = random.Random(seed)
        self.stats = ReplicaStats()
        # Last counters of topics no longer (or not yet) held: a store made anew for such a
        # topic continues from there, so a dot is never reused within this process either.
        self._counter_floor: dict[str, int] = {}
        self._stores: dict[str, TopicStore] = {}
        for topic in sorted(config.topics):
            self._stores[topic] = self._new_store(topic)
        self._remote_topics: set[str] = set()  # held because the network named them
        self._dropped_topics: set[str] = set()
        self._held = HeldRecords()  # waiting for their writer's certificate (`policy`)
        # What the policy withdrew (`_learn`), applied again to every topic loaded later.
        self._withdrawals: list[Withdrawal] = []
        self._peers = PeerTable(config.peer_timeout_beacons)
        self._events: deque[Event] = deque()
        self._urgent: deque[tuple[bytes, Address | None]] = deque()
        self._bulk = PacedQueue()
        self._answers: Counter[tuple[Address, str]] = Counter()
        self._bucket = TokenBucket(config.send_budget, config.send_burst)
        self._fragmenter = Fragmenter(
            self.node_id,
            config.max_datagram,
            config.fragment_cache_bytes,
            config.fragment_cache_ttl,
            first_id=(config.incarnation << 32) + 1,
        )
        self._reassembler = Reassembler(
            self.node_id,
            config.max_message,
            config.reassembly_bytes,
            config.nack_delay,
            config.max_nacks,
            self.stats.dropped,
        )
        self._pending_writes: dict[str, list[Record]] = {}
        self._flush_at: float | None = None
        self._last_flush = float("-inf")
        self._scheduled: dict[str, tuple[float, str, Address]] = {}
        self._outstanding: dict[str, _Pending] = {}
        self._last_request: dict[str, float] = {}
        self._busy_until: dict[str, float] = {}  # peers that refused a request, until when
        self._next_req_id = (config.incarnation << 32) + 1
        self._started = False
        self._next_beacon = 0.0
        self._next_expiry = 0.0
        self._interval = config.beacon_interval  # the last one computed

    # -- local API -----------------------------------------------------------------------

    def put(
        self, topic: str, key: str, value: Value, now: float,
        context: VersionVector | None = None,
    ) -> Record:  # fmt: skip
        """Write a value locally; it is multicast within `batch_delay`. It supersedes the
        versions `context` covers (the `Entry.context` of the writer's read), or every
        version held when `context` is None (a blind write)."""
        self._check_write(topic, key, value)
        store = self._local_store(topic)
        record = store.put(key, value, context)
        self._written(record, now)
        return record

    def put_many(
        self, topic: str, items: list[tuple[str, Value]], now: float,
        contexts: Mapping[str, VersionVector] | None = None,
    ) -> list[Record]:  # fmt: skip
        """Write several values (all checked first: a bad one writes nothing), each with
        the context of its key in `contexts`, blind for keys not in it."""
        for key, value in items:
            self._check_write(topic, key, value)
        store = self._local_store(topic)
        records = store.put_many(items, contexts)
        for record in records:
            self._written(record, now)
        return records

    def delete(
        self, topic: str, key: str, now: float, context: VersionVector | None = None
    ) -> Record | None:
        """Write a tombstone for `key` superseding what `context` covers (blind: every
        version held); a blind delete of a key never held writes nothing and returns None."""
        self._check_write(topic, key, None)
        store = self._local_store(topic)
        record = store.delete(key, context)
        if record is not None:
            self._written(record, now)
        return record

    def _check_write(self, topic: str, key: str, value: object) -> None:
        """`UnauthorizedError` for a write the policy says its peers would reject."""
        policy = self.config.policy
        if policy is not None:
            why = policy.refuse_write(topic, key, value)
            if why is not None:
                raise UnauthorizedError(why)

    def get(self, topic: str, key: str) -> Entry | None:
        store = self._read_store(topic)
        return store.get(key) if store is not None else None

    def keys(self, topic: str, prefix: str = "/") -> list[str]:
        store = self._read_store(topic)
        return store.keys(prefix) if store is not None else []

    def store(self, topic: str) -> TopicStore:
        return self._local_store(topic)

    @property
    def topics(self) -> list[str]:
        return sorted(self._stores)

    def subscribe(self, topic: str) -> None:
        """Store and relay `topic` from now on. LimitError beyond `SUBSCRIPTIONS_MAX` topics
        subscribed here (the reserved ones aside: they are always admitted)."""
        self.check_subscribe(topic)
        if topic not in self._stores:
            self._add_store(topic)

    def check_subscribe(self, topic: str) -> None:
        """Raise (ValidationError, LimitError) if `subscribe(topic)` would."""
        check_topic(topic)
        if topic not in self._stores and not self._admits(topic, remote=False):
            reserved = len(self.config.reserved_topics)
            raise LimitError(
                f"at most {SUBSCRIPTIONS_MAX} topics can be subscribed besides the {reserved}"
                f" reserved ones (and at most {TOPICS_MAX} held in all)"
            )

    def catch_up(self, topic: str, now: float) -> bool:
        """Ask soon (after `request_jitter`) for what `topic` lacks, from the peer whose last
        beacon announced the most of it: right after subscribing, without waiting for the
        next beacons. False when no peer announced anything we do not hold."""
        store = self._stores.get(topic)
        if store is None:
            return False
        hash_ = store.knowledge.digest()[1]
        best: tuple[int, PeerInfo] | None = None
        for peer in self._peers:
            digest = peer.topics.get(topic)
            if digest is None or digest.hash == hash_:
                continue
            if self._busy_until.get(peer.node_id, 0.0) > now:
                continue
            if best is None or digest.count > best[0]:
                best = (digest.count, peer)
        if best is None:
            return False
        peer = best[1]
        when = now + self._rng.uniform(0, self.config.request_jitter)
        self._schedule_request(topic, peer.node_id, peer.address, when)
        return True

    def unsubscribe(self, topic: str) -> None:
        """Stop storing and relaying `topic`; its local data is dropped."""
        store = self._stores.pop(topic, None)
        self._remote_topics.discard(topic)
        self._held.drop_topic(topic)
        if store is not None:
            self.set_counter_floor(topic, store.counter)
            self._dropped_topics.add(topic)
            self._pending_writes.pop(topic, None)
            self._scheduled.pop(topic, None)
            self._outstanding.pop(topic, None)

    def peers(self) -> list[PeerInfo]:
        return sorted(self._peers, key=lambda p: p.node_id)

    def sync_state(self, peer: PeerInfo, topic: str) -> tuple[bool, int]:
        """(caught up with `peer` on `topic`, updates it has that we may lack)."""
        store = self._stores.get(topic)
        if store is None:
            return True, 0
        return peer.sync_state(topic, store.knowledge)

    # -- persistence seam ----------------------------------------------------------------

    def take_changes(self) -> Changes:
        topics = {}
        for topic, store in self._stores.items():
            dirty = store.take_dirty()
            if dirty:
                topics[topic] = (dirty, store)
        dropped, self._dropped_topics = self._dropped_topics, set()
        return Changes(topics, dropped)

    def load_topic(
        self, topic: str, records: list[Record], knowledge: Knowledge, counter: int
    ) -> None:
        """Restore a topic saved by the storage layer (subscribing to it). Not refused for
        the topic limits: what the file holds was admitted when it was written. Records that
        a revocation known here refuses (loaded in any topic, before or after this one) are
        purged, as when it is received."""
        store = self._new_store(topic)
        store.load(records, knowledge, max(counter, store.counter))
        self._stores[topic] = store
        if self.config.policy is not None:
            # A revocation loaded with an earlier topic (saved before the records it refuses
            # were purged, or learned since) refuses some of these too.
            for withdrawal in list(self._withdrawals):
                self._purge(store, withdrawal)
            for record in records:  # what was accepted before teaches it again
                if store.record(record.dot) is record:  # (not purged meanwhile)
                    self._learn(record)
        # When subscribing to all, a topic not configured was most likely seen on the network.
        config = self.config
        if config.subscribe_all and topic not in config.topics | config.reserved_topics:
            self._remote_topics.add(topic)

    def set_counter_floor(self, topic: str, counter: int) -> None:
        """Never use a counter up to `counter` in `topic` (a topic saved but not loaded)."""
        self._counter_floor[topic] = max(counter, self._counter_floor.get(topic, 0))
        store = self._stores.get(topic)
        if store is not None:
            store.raise_counter(counter)

    # -- sans-IO interface ---------------------------------------------------------------

    def next_event(self) -> Event | None:
        return self._events.popleft() if self._events else None

    def get_timer(self) -> float | None:
        if not self._started:
            return 0.0
        times = [self._next_beacon, self._next_expiry]
        if self._flush_at is not None:
            times.append(self._flush_at)
        times.extend(when for when, _, _ in self._scheduled.values())
        times.extend(p.deadline for p in self._outstanding.values())
        deadline = self._reassembler.next_deadline()
        if deadline is not None:
            times.append(deadline)
        head = self._bulk.peek()
        if head is not None:
            times.append(self._bucket.ready_at(len(head.data)))
        return min(times)

    def leave(self) -> None:
        """Say goodbye: a Leave multicast goes out with the next `datagrams_to_send`, so peers
        forget this node at once instead of after `peer_timeout_beacons` silent intervals.
        Call it when stopping, after the last writes; the replica keeps working if it is not
        stopped after all (its next beacon makes it known again)."""
        self._urgent.append((encode_leave(Leave(self.node_id)), None))

    def handle_timer(self, now: float) -> None:
        if not self._started:
            self._started = True
            self._next_beacon = now + self._rng.uniform(0, 0.1) * self._beacon_interval(now)
            self._next_expiry = now + EXPIRY_CHECK
        if self._flush_at is not None and now >= self._flush_at:
            self._flush_writes(now)
        if now >= self._next_beacon:
            interval = self._beacon_interval(now)
            self._send_beacon(interval)
            jitter = self.config.beacon_jitter
            self._next_beacon = now + interval * self._rng.uniform(1 - jitter, 1 + jitter)
        for topic, (when, peer, address) in list(self._scheduled.items()):
            if when <= now:
                del self._scheduled[topic]
                self._send_request(topic, peer, address, now)
        for topic, pending in list(self._outstanding.items()):
            if pending.deadline <= now:
                del self._outstanding[topic]
                self._events.append(SyncFinished(topic, pending.peer, pending.records, False))
        nacks, abandoned = self._reassembler.due(now)
        for sender, nack in nacks:
            # Only to an address a beacon announced: a fragment's source address may be
            # anyone's, and a flood of fragments must not become a flood of Nacks to it.
            peer = self._peers.get(sender)
            if peer is None:
                self.stats.ignored["nack_unknown_peer"] += 1
            else:
                self._urgent.append((encode_nack(nack), peer.address))
        if abandoned:
            self.stats.dropped["reassembly_timeout"] += abandoned
        if now >= self._next_expiry:
            self._next_expiry = now + EXPIRY_CHECK
            for node_id in self._peers.expire(now, self._beacon_interval(now)):
                self._events.append(PeerLost(node_id))
            self._busy_until = {p: t for p, t in self._busy_until.items() if t > now}

    def datagrams_to_send(self, now: float) -> list[tuple[bytes, Address | None]]:
        if self._flush_at is not None and now >= self._flush_at:
            self._flush_writes(now)
        out = list(self._urgent)
        self._urgent.clear()
        for data, _ in out:  # urgent datagrams go at once but still count against the budget
            self._bucket.spend(len(data), now)
        while (head := self._bulk.peek()) is not None and self._bucket.take(len(head.data), now):
            item = self._bulk.pop()
            if item.answer is not None:
                self._answers[item.answer] -= 1
                if self._answers[item.answer] <= 0:
                    del self._answers[item.answer]
            out.append((item.data, item.dest))
        for data, _ in out:
            kind = peek_type(data)
            self.stats.sent[kind] += 1
            self.stats.sent_bytes[kind] += len(data)
        return out

    def receive_datagram(self, data: bytes, addr: Address, now: float) -> None:
        self.stats.received_bytes += len(data)
        try:
            message = decode(data, UDP_MAX)
        except DecodeError as exc:
            self.stats.dropped[exc.reason] += 1
            return
        self._handle(message, addr, now)

    # -- message handling ----------------------------------------------------------------

    def _handle(self, message: Message, addr: Address, now: float) -> None:
        if message.sender == self.node_id:
            self.stats.ignored["own"] += 1
            return
        self.stats.received[type(message).__name__.lower()] += 1
        if isinstance(message, Beacon):
            self._on_beacon(message, addr, now)
        elif isinstance(message, Records):
            self._on_records(message, addr, now)
        elif isinstance(message, Request):
            self._on_request(message, addr, now)
        elif isinstance(message, End):
            self._on_end(message, now)
        elif isinstance(message, Fragment):
            self._on_fragment(message, addr, now)
        elif isinstance(message, Busy):
            self._on_busy(message, now)
        elif isinstance(message, Leave):
            self._on_leave(message, now)
        else:
            self._on_nack(message, addr, now)

    def _on_beacon(self, beacon: Beacon, addr: Address, now: float) -> None:
        heard = self._peers.heard_beacon(beacon, addr, now)
        if heard is None:
            self.stats.ignored["peer_limit"] += 1
            return
        peer, new = heard
        if new:
            self._events.append(PeerJoined(replace(peer, topics=dict(peer.topics))))
        for digest in beacon.topics:
            store = self._store_for(digest.topic)
            if store is None:
                continue
            count, hash_ = store.knowledge.digest()
            # When the peer knows fewer dots it will ask us first; once it has caught up
            # its count is at least ours and we ask it for whatever we still lack.
            busy = self._busy_until.get(peer.node_id, 0.0) > now
            if hash_ != digest.hash and digest.count >= count and not busy:
                when = now + self._rng.uniform(0, self.config.request_jitter)
                self._schedule_request(digest.topic, peer.node_id, peer.address, when)

    def _on_records(self, message: Records, addr: Address, now: float) -> None:
        store = self._store_for(message.topic)
        if store is None:
            if not self.config.subscribe_all:  # else counted as `topic_limit`
                self.stats.ignored["not_subscribed"] += 1
            return
        self._peers.heard(message.sender, now)
        changed: dict[str, None] = {}
        learned = False
        policy = self.config.policy
        refused = False
        for record in message.records:
            if policy is not None:
                verdict = self._judged(record, message.sender, policy)
                if verdict is not Verdict.ACCEPT:
                    refused = refused or verdict is Verdict.REJECT
                    continue
            if store.apply(record):
                changed[record.key] = None
                learned = (policy is not None and self._learn(record)) or learned
        for key in changed:
            self._events.append(KeyChanged(message.topic, key, store.get(key), False))
        if learned:
            self._judge_held()
        if message.req_id == 0:
            origins = {record.dot.node for record in message.records}
            if any(store.knowledge.has_gaps(origin) for origin in origins):
                jitter = self._rng.uniform(0, self.config.request_jitter)
                when = now + self.config.gap_delay + jitter
                self._schedule_request(message.topic, message.sender, addr, when)
            return
        pending = self._outstanding.get(message.topic)
        if pending is not None and pending.req_id == message.req_id:
            pending.received.add(message.seq)
            pending.records += len(message.records)
            pending.rejected = pending.rejected or refused
            pending.deadline = now + self.config.request_timeout
            self._check_answer(message.topic)

    def _judged(self, record: Record, sender: str, policy: RecordPolicy) -> Verdict:
        """`policy`'s verdict on `record`; a record held or rejected is counted (by reason,
        and by the peer it came from) and goes no further: its dot is not learned."""
        judgement = policy.judge(record)
        if judgement.verdict is Verdict.HOLD:
            if not self._held.holds(record.topic, record.dot):
                self.stats.held[judgement.reason or "held"] += 1
            self._held.add(record, len(packb(record.value)))
        elif judgement.verdict is Verdict.REJECT:
            self.stats.rejected[judgement.reason or "rejected"] += 1
            self.stats.rejected_from[(sender, judgement.reason or "rejected")] += 1
        return judgement.verdict

    def _learn(self, record: Record) -> bool:
        """Show the policy a record a store took in; True when verdicts may have changed.

        A record that makes the policy withdraw what it accepted before (a revocation that
        arrived after some of the records it refuses) purges those from every store now."""
        policy = self.config.policy
        assert policy is not None
        if not policy.learn(record):
            return False
        withdrawal = withdrawal_of(policy, record)
        if withdrawal is not None:
            self._withdrawals.append(withdrawal)
            for store in list(self._stores.values()):
                self._purge(store, withdrawal)
        return True

    def _purge(self, store: TopicStore, withdrawal: Withdrawal) -> None:
        """Remove from `store` the records `withdrawal` refuses: counted by reason, reported
        as changes of their keys (as any removal), and never sent again (not held, nor
        waiting to be multicast); their dots stay known, so no catch-up brings them back."""
        removed = store.purge(withdrawal.origins, withdrawal.refuses)
        pending = self._pending_writes.get(store.topic)
        if pending and removed:
            gone = {record.dot for record, _ in removed}
            self._pending_writes[store.topic] = [r for r in pending if r.dot not in gone]
        keys: dict[str, None] = {}
        for record, reason in removed:
            self.stats.purged[reason] += 1
            keys[record.key] = None
        for key in keys:
            self._events.append(KeyChanged(store.topic, key, store.get(key), False))

    def _judge_held(self) -> None:
        """Judge the held records again (the policy learned a certificate or more)."""
        policy = self.config.policy
        assert policy is not None
        again = True
        while again:  # a record accepted now may itself teach the policy (a certificate)
            again = False
            for record in self._held.take():
                store = self._stores.get(record.topic)
                if store is None:
                    continue
                judgement = policy.judge(record)
                if judgement.verdict is Verdict.HOLD:
                    self._held.add(record, len(packb(record.value)))
                elif judgement.verdict is Verdict.REJECT:
                    self.stats.rejected[judgement.reason or "rejected"] += 1
                elif store.apply(record):
                    self._events.append(
                        KeyChanged(record.topic, record.key, store.get(record.key), False)
                    )
                    again = self._learn(record) or again

    def _on_request(self, request: Request, addr: Address, now: float) -> None:
        store = self._stores.get(request.topic)
        if store is None:
            self.stats.ignored["not_subscribed"] += 1
            return
        answer = (addr, request.topic)
        if answer in self._answers:
            self.stats.refused["answer_in_progress"] += 1
            return
        level = self.config.priority(request.topic)
        wait = self._bulk.bytes_ahead(level) / self.config.send_budget
        if wait > self.config.answer_start_limit or self._bulk.bytes > self.config.max_answer_queue:
            self.stats.refused["busy"] += 1
            retry_ms = min(3_600_000, round(1000 * max(wait, self.config.request_min_interval)))
            busy = Busy(self.node_id, request.topic, request.req_id, retry_ms)
            self._urgent.append((encode_busy(busy), addr))
            return
        missing = store.missing_for(request.knowledge)
        messages = encode_records(
            self.node_id, request.topic, request.req_id, 0, missing, self.config.max_datagram
        )
        end = End(self.node_id, request.topic, request.req_id, len(messages), store.knowledge)
        messages.append(encode_end(end))
        for data in messages:
            self._queue_bulk(data, addr, answer, request.topic, now)

    def _on_end(self, end: End, now: float) -> None:
        pending = self._outstanding.get(end.topic)
        if pending is None or pending.req_id != end.req_id:
            self.stats.ignored["late_answer"] += 1
            return
        pending.end = end
        pending.deadline = now + self.config.request_timeout
        self._check_answer(end.topic)

    def _on_busy(self, busy: Busy, now: float) -> None:
        if self._peers.get(busy.sender) is not None:  # kept per peer: bounded
            self._busy_until[busy.sender] = now + busy.retry_ms / 1000.0
        pending = self._outstanding.get(busy.topic)
        if pending is None or pending.req_id != busy.req_id:
            self.stats.ignored["late_answer"] += 1
            return
        # The next beacon from a peer that is not busy may ask again at once.
        del self._outstanding[busy.topic]
        self._last_request.pop(busy.topic, None)
        self._events.append(SyncFinished(busy.topic, busy.sender, 0, False))

    def _on_leave(self, leave: Leave, now: float) -> None:
        """Forget the peer at once; a request to it is ended (the next beacon of another
        peer that knows more asks again)."""
        if not self._peers.forget(leave.sender):
            return
        self._busy_until.pop(leave.sender, None)
        for topic, (_, peer, _) in list(self._scheduled.items()):
            if peer == leave.sender:
                del self._scheduled[topic]
        for topic, pending in list(self._outstanding.items()):
            if pending.peer == leave.sender:
                del self._outstanding[topic]
                self._last_request.pop(topic, None)
                self._events.append(SyncFinished(topic, leave.sender, pending.records, False))
        self._events.append(PeerLost(leave.sender))

    def _check_answer(self, topic: str) -> None:
        """Once every batch of an answer is in, learn the responder's knowledge.

        Every dot it knows is then either in a record we hold, or superseded by one, so it
        is safe to add them all (this is how superseded dots are learned without resending
        the versions they name)."""
        pending = self._outstanding[topic]
        end = pending.end
        if end is None or any(seq not in pending.received for seq in range(end.batches)):
            return
        del self._outstanding[topic]
        # A record held for its writer's certificate must not become known without being
        # held in the store: then the next catch-up brings it again. And a responder that
        # sent a record the policy refused is not believed on what it knows (its knowledge
        # could name dots it holds only through forgeries, and we would never fetch them).
        held = any(end.knowledge.contains(dot) for dot in self._held.dots(topic))
        if not held and not pending.rejected:
            self._stores[topic].merge_knowledge(end.knowledge)
        elif pending.rejected:
            self.stats.ignored["end_of_refused_answer"] += 1
        self._events.append(SyncFinished(topic, pending.peer, pending.records, True))

    def _on_fragment(self, fragment: Fragment, addr: Address, now: float) -> None:
        data, outcome = self._reassembler.add(fragment, now)
        if data is None:
            if outcome not in ("stored", "duplicate"):
                self.stats.dropped[f"fragment_{outcome}"] += 1
            return
        try:
            inner = decode(data, self.config.max_message)
        except DecodeError as exc:
            self.stats.dropped[exc.reason] += 1
            return
        if isinstance(inner, Fragment) or inner.sender != fragment.sender:
            self.stats.dropped["invalid"] += 1
            return
        self._handle(inner, addr, now)

    def _on_nack(self, nack: Nack, addr: Address, now: float) -> None:
        if self._bulk.bytes > self.config.max_answer_queue:
            self.stats.refused["queue_full"] += 1
            return
        datagrams, level = self._fragmenter.resend(nack, now)
        if not datagrams:
            self.stats.ignored["nack_expired"] += 1
        for data in datagrams:
            self._bulk.push(level, Queued(data, addr, None))

    # -- sending -------------------------------------------------------------------------

    def _written(self, record: Record, now: float) -> None:
        if self.config.policy is not None and self._learn(record):
            self._judge_held()
        entry = self.get(record.topic, record.key)
        self._events.append(KeyChanged(record.topic, record.key, entry, True))
        self._pending_writes.setdefault(record.topic, []).append(record)
        if self._flush_at is None:
            # The first write after a quiet spell goes out at once; writes that follow
            # within `batch_delay` of a flush wait for the next one, many per datagram.
            self._flush_at = max(now, self._last_flush + self.config.batch_delay)

    def _flush_writes(self, now: float) -> None:
        self._flush_at = None
        self._last_flush = now
        pending, self._pending_writes = self._pending_writes, {}
        for topic, records in pending.items():
            batches = encode_records(self.node_id, topic, 0, 0, records, self.config.max_datagram)
            for data in batches:
                if len(data) <= self.config.max_datagram:
                    self._urgent.append((data, None))
                else:
                    self._queue_bulk(data, None, None, topic, now)

    def _send_beacon(self, interval: float) -> None:
        """Multicast the beacon, split by topic into parts that each fit one datagram."""
        digests = []
        for topic, store in sorted(self._stores.items()):
            count, hash_ = store.knowledge.digest()
            digests.append(TopicDigest(topic, count, hash_))
        interval_ms = round(interval * 1000)

        def beacon(part: int, parts: int, topics: list[TopicDigest]) -> bytes:
            config = self.config
            return encode_beacon(
                Beacon(
                    self.node_id,
                    config.name,
                    config.role,
                    config.jaus_id,
                    config.address,
                    interval_ms,
                    part,
                    parts,
                    tuple(topics),
                )
            )

        # Part numbers take at most 2 bytes more than in this first sizing pass.
        room = self.config.max_datagram - len(beacon(0, 1, [])) - 4
        chunks: list[list[TopicDigest]] = [[]]
        used = 0
        for digest in digests:
            size = len(packb([digest.topic, digest.count, digest.hash]))
            if chunks[-1] and used + size > room:
                chunks.append([])
                used = 0
            chunks[-1].append(digest)
            used += size
        for index, chunk in enumerate(chunks):
            self._urgent.append((beacon(index, len(chunks), chunk), None))

    def _beacon_interval(self, now: float) -> float:
        """Our interval, grown with the team: the peers heard within `peer_timeout_beacons`
        of our last interval (entries kept longer, e.g. of peers that announced a long
        interval and fell silent, do not count)."""
        config = self.config
        team = self._peers.heard_since(now - config.peer_timeout_beacons * self._interval) + 1
        interval = config.beacon_interval * max(1.0, team / config.beacon_team_scale)
        self._interval = min(interval, BEACON_INTERVAL_MAX)
        return self._interval

    def _schedule_request(self, topic: str, peer: str, address: Address, when: float) -> None:
        if topic in self._outstanding or topic in self._scheduled:
            return
        earliest = self._last_request.get(topic, float("-inf")) + self.config.request_min_interval
        self._scheduled[topic] = (max(when, earliest), peer, address)

    def _send_request(self, topic: str, peer: str, address: Address, now: float) -> None:
        store = self._stores.get(topic)
        if store is None:
            return
        info = self._peers.get(peer)
        if info is not None:
            digest = info.topics.get(topic)
            if digest is not None and digest.hash == store.knowledge.digest()[1]:
                return  # caught up meanwhile
            address = info.address
        req_id = self._next_req_id
        self._next_req_id += 1
        data = encode_request(Request(self.node_id, topic, req_id, store.knowledge))
        if len(data) <= self.config.max_datagram:
            self._urgent.append((data, address))
        else:
            self._urgent.extend((d, address) for d in self._fragmenter.split(data, now))
        self._outstanding[topic] = _Pending(req_id, peer, now + self.config.request_timeout)
        self._last_request[topic] = now

    def _queue_bulk(
        self,
        data: bytes,
        dest: Address | None,
        answer: tuple[Address, str] | None,
        topic: str,
        now: float,
    ) -> None:
        level = self.config.priority(topic)
        if len(data) <= self.config.max_datagram:
            pieces = [data]
        else:
            pieces = self._fragmenter.split(data, now, level)
        self._bulk.push_many(level, [Queued(piece, dest, answer) for piece in pieces])
        if answer is not None:
            self._answers[answer] += len(pieces)

    # -- stores --------------------------------------------------------------------------

    def _new_store(self, topic: str) -> TopicStore:
        store = TopicStore(
            topic,
            self.node_id,
            origin=self.origin,
            winner_only=topic in self.config.winner_only,
            max_value_bytes=self.config.max_value_bytes,
            value_size=value_size,
            sign=self._sign if self.config.signer is not None else None,
        )
        store.raise_counter(self._counter_floor.get(topic, 0))
        return store

    def _sign(self, record: Record) -> bytes:
        assert self.config.signer is not None
        return self.config.signer(signing_bytes(record))

    def _store_for(self, topic: str) -> TopicStore | None:
        """The store for a topic seen on the network (created when subscribing to all, if
        the topic limits admit it; otherwise counted, and the caller skips the topic)."""
        store = self._stores.get(topic)
        if store is None and self.config.subscribe_all:
            if not self._admits(topic, remote=True):
                self.stats.ignored["topic_limit"] += 1
                return None
            store = self._add_store(topic)
            if topic not in self.config.reserved_topics:
                self._remote_topics.add(topic)
        return store

    def _admits(self, topic: str, remote: bool) -> bool:
        """Whether a topic not held may be added: a reserved one always; else within its
        share (network-named or subscribed here) and the total."""
        if topic in self.config.reserved_topics:
            return True
        if len(self._stores) >= TOPICS_MAX:  # the shares keep within it; restored topics need not
            return False
        if remote:
            return len(self._remote_topics) < REMOTE_TOPICS_MAX
        reserved = self.config.reserved_topics
        local = sum(1 for t in self._stores if t not in reserved and t not in self._remote_topics)
        return local < SUBSCRIPTIONS_MAX

    def _add_store(self, topic: str) -> TopicStore:
        # A drop reported earlier stays reported: storage applies drops before writes.
        store = self._stores[topic] = self._new_store(topic)
        self._events.append(TopicSubscribed(topic))
        return store

    def _read_store(self, topic: str) -> TopicStore | None:
        """The store to read; None for a topic not seen yet when subscribing to all."""
        store = self._stores.get(topic)
        if store is None and not self.config.subscribe_all:
            raise self._not_subscribed(topic)
        return store

    def _local_store(self, topic: str) -> TopicStore:
        """The store to write (created when subscribing to all)."""
        store = self._stores.get(topic)
        if store is None:
            if not self.config.subscribe_all:
                raise self._not_subscribed(topic)
            self.subscribe(topic)
            store = self._stores[topic]
        return store

    def _not_subscribed(self, topic: str) -> NotSubscribedError:
        subscribed = ", ".join(sorted(self._stores)) or "none"
        return NotSubscribedError(
            f"topic {topic!r} is not subscribed by {self.node_id}; subscribed: {subscribed}"
        )
