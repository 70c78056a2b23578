"""`Node`: one live WMDS node, the thin asyncio shell around the sans-IO `Replica`.

The node owns the two sockets (`wmds.aio.sockets`), the replica and its SQLite file
(`wmds.storage`), one `call_at` timer, and the watchers. It never makes a protocol decision:
datagrams, the time (`loop.time()`, monotonic) and local writes go into the replica;
datagrams to send, the next timer and events come out. After every input (a batch of
datagrams, the timer, a local write) the node:

1. sends `replica.datagrams_to_send(now)`, sealed, from the unicast socket (multicast to the
   group, unicast only to IPv4 addresses the core names; errors are counted, never raised);
2. after a local write, saves (`persist`) before returning: a `put` that returned is on
   disk, and the team did not wait for its fsync (a crash in between gives the next run a
   new origin: `SqliteStorage.begin_run`, so no dot is ever reused);
3. hands `replica.next_event()` events to the watchers;
4. after received datagrams or the timer, saves within `SAVE_DELAY` (one commit for many
   receptions: the watchers do not wait for the disk);
5. re-arms the timer from `replica.get_timer()`.
While saves fail, nothing is sent until one succeeds.

At start the node makes its data directory private (0700, its files 0600: `make_private`,
with one warning line for what it fixed), opens its store once, and attaches its sealer's
nonce counters to it (`wmds.aio.sealing.CounterUser`); a store holding a node id without a
nonce mark is given a new node id first (docs/security.md §3). Each received datagram is
opened with its source address and the time, so a sealer can throttle a source of forgeries.

Receiving uses ``loop.add_reader`` and reads until the socket is empty (a batch is capped at
`READ_BATCH` so other tasks keep running; the reader fires again at once). The node and its
handles are not thread-safe: call them from the event loop's thread.
"""

from __future__ import annotations

import asyncio
import errno
import ipaddress
import logging
import os
import secrets
import socket
import stat
from collections import Counter, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from wmds.aio.config import NodeConfig, new_node_id
from wmds.aio.errors import NodeError
from wmds.aio.sealing import (
    Closeable,
    CounterUser,
    DatagramSealer,
    drop_reason,
    make_node_sealer,
)
from wmds.aio.sockets import NodeSockets, is_loopback, open_sockets
from wmds.aio.watch import WATCH_MAXSIZE, Watch
from wmds.core.events import KeyChanged
from wmds.core.ids import (
    NODE_ID_MAX,
    Value,
    check_prefix,
    check_topic,
)
from wmds.core.messages import Address
from wmds.core.record import Entry, Record
from wmds.core.replica import Replica
from wmds.core.vclock import VersionVector
from wmds.security.authority import Credential, certificate_key, certificate_value
from wmds.security.team_policy import TEAM_TOPIC, Member, TeamPolicy
from wmds.storage import SqliteStorage, StorageError, persist, start_replica

log = logging.getLogger("wmds.aio")

READ_BATCH = 1024  # datagrams read per reader callback before the node processes them
RECV_SIZE = 65536  # larger than any UDP payload
BACKLOG_MAX = 4096  # datagrams waiting for a full send buffer to drain
PERSIST_RETRY = 0.5  # s between attempts to save after a failed save
SAVE_DELAY = 0.05  # s from receiving records to saving them (one commit for many)
SPIN_LIMIT = 1000  # timers in a row due at once before the node backs off 1 ms
_DEST_CACHE_MAX = 1024


@dataclass(frozen=True, slots=True)
class SyncStatus:
    """Sync state with one peer on one topic: caught up, or behind by about `behind` updates."""

    caught_up: bool
    behind: int


@dataclass(frozen=True, slots=True)
class PeerStatus:
    node_id: str
    name: str
    role: str
    address: Address
    last_heard_s: float  # seconds since anything was last heard from the peer
    sync: dict[str, SyncStatus]  # per topic both hold
    jaus_id: str = ""


class TopicHandle:
    """The local API of one topic of a node: reads and writes work on the local store only."""

    def __init__(self, node: Node, topic: str) -> None:
        self._node = node
        self.name = check_topic(topic)

    def put(self, key: str, value: Value, context: VersionVector | None = None) -> Record:
        """Write `value` (a JSON object) at `key`; it is on disk when this returns.

        Give the `context` of the entry the new value was made from (``get(key).context``):
        the write then supersedes exactly the versions that read returned, and any version
        that arrived since stays as a sibling. Without a context the write is *blind*: it
        supersedes every version held now (right for values that depend on nothing read,
        such as a position)."""
        return self._node._put(self.name, key, value, context)

    def put_many(
        self,
        items: Iterable[tuple[str, Value]],
        contexts: Mapping[str, VersionVector] | None = None,
    ) -> list[Record]:
        """Write several values with one save (much faster than one `put` each): all of
        them are on disk when this returns. A bad item raises before anything is written.
        `contexts` gives the context of each key read first (blind for the others)."""
        return self._node._write_many(self.name, list(items), contexts)

    def delete(self, key: str, context: VersionVector | None = None) -> Record | None:
        """Write a tombstone for `key` (on disk when this returns), superseding what
        `context` covers (blind: every version held); a blind delete of a key never held
        writes nothing and returns None."""
        return self._node._delete(self.name, key, context)

    def get(self, key: str) -> Entry | None:
        """Every version held of `key`, winner first, with the `context` of this read."""
        return self._node._core().get(self.name, key)

    def keys(self, prefix: str = "/") -> list[str]:
        return self._node._core().keys(self.name, prefix)

    def watch(self, prefix: str = "/", *, maxsize: int = WATCH_MAXSIZE) -> Watch:
        """Changes of keys under `prefix` from now on, local and remote (see `Watch`)."""
        return self._node._watch(self.name, prefix, maxsize)

    def __repr__(self) -> str:
        return f"TopicHandle({self.name!r})"


class Node:
    """A live node: ``async with Node(config) as node: node.topic("pois").put(...)``."""

    def __init__(self, config: NodeConfig) -> None:
        self.config = config
        self._sealer: DatagramSealer | None = None
        self._seal_resource: Closeable | None = None
        self._state = "new"  # new -> started -> stopping -> stopped
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sockets: NodeSockets | None = None
        self._replica: Replica | None = None
        self._policy: TeamPolicy | None = None
        self._storage: SqliteStorage | None = None
        self._own: Address = ("", 0)
        self._group: Address = (config.group, config.port)
        self._offlink_guard = is_loopback(config.iface)
        self._timer: asyncio.TimerHandle | None = None
        self._timer_when: float | None = None
        self._spins = 0
        self._save_failing = False
        self._save_handle: asyncio.Handle | None = None
        self._last_now = float("-inf")
        self._last_write = float("-inf")
        self._watchers: dict[str, list[Watch]] = {}
        self._watch_dropped = 0  # changes dropped by watches since closed
        self._backlog: deque[tuple[bytes, Address]] = deque()
        self._dest_ok: dict[Address, str | None] = {}
        self.datagrams_sent = 0
        self.bytes_sent = 0
        self.datagrams_received = 0
        self.bytes_received = 0
        self._dropped: Counter[str] = Counter()  # received datagrams dropped here, by reason
        self._ignored: Counter[str] = Counter()
        self._errors: Counter[str] = Counter()  # send, receive and save failures, by kind

    # -- lifecycle -----------------------------------------------------------------------

    async def start(self) -> None:
        """Open the data directory and the sockets and join the team."""
        if self._state != "new":
            raise NodeError(f"node {self.config.name!r} was already started (a Node starts once)")
        loop = asyncio.get_running_loop()
        config = self.config
        self._prepare_data_dir()
        sockets = open_sockets(config.socket_options())
        resource: Closeable | None = None
        storage: SqliteStorage | None = None
        try:
            address = sockets.unicast_address
            storage = SqliteStorage(config.db_path, synchronous=config.synchronous)
            policy = self._claim(storage)
            sealer, resource = self._make_sealer(storage)
            assert storage.node_id is not None
            node_id = storage.node_id
            replica = start_replica(
                storage, config.replica_config(node_id, address, sealer.overhead, policy)
            )
        except BaseException:
            sockets.close()
            try:
                if storage is not None:
                    storage.close()
            finally:
                if resource is not None:
                    resource.close()
            raise
        self._sealer, self._seal_resource = sealer, resource
        self._loop, self._sockets = loop, sockets
        self._replica, self._storage = replica, storage
        self._policy = policy
        self._own = address
        self._state = "started"
        if config.credential is not None:
            self._publish_certificate(config.credential)
        loop.add_reader(sockets.multicast, self._on_readable, sockets.multicast)
        loop.add_reader(sockets.unicast, self._on_readable, sockets.unicast)
        self._arm_timer(self._now())
        log.info(
            "node %s (%s) started: unicast %s:%d, group %s:%d via %s, %s",
            node_id,
            config.name,
            *address,
            *self._group,
            config.iface,
            "topics " + ",".join(sorted(config.topics)) if config.topics is not None else "all",
        )
        if replica.origin != node_id:
            log.info(
                "node %s did not stop cleanly last time: its writes now carry the origin %s",
                node_id,
                replica.origin,
            )
        if self.insecure:
            log.warning(
                "node %s is INSECURE: datagrams are neither encrypted nor authenticated", node_id
            )

    async def stop(self) -> None:
        """Leave: say so to the team, close the sockets, cancel the timer, save, close the
        file (idempotent).

        Local writes of the last few milliseconds, still waiting for their batch to be
        multicast, are given that long to go out first.
        """
        if self._state in ("stopping", "stopped"):
            return
        if self._state == "new":
            self._state = "stopped"
            return
        self._state = "stopping"
        try:
            replica = self._replica
            assert replica is not None
            linger = self._last_write + 2 * replica.config.batch_delay - self._now()
            if linger > 0:
                await asyncio.sleep(min(linger, 0.1))
            if not self._save_failing:  # (while saves fail nothing is sent)
                replica.leave()  # after the writes' batch: peers forget us now, not in 4 beacons
                self._send(replica, self._now())
        finally:
            self._close()

    def _close(self) -> None:
        self._state = "stopped"
        if self._timer is not None:
            self._timer.cancel()
            self._timer = self._timer_when = None
        if self._save_handle is not None:
            self._save_handle.cancel()
            self._save_handle = None
        sockets, loop = self._sockets, self._loop
        if sockets is not None and loop is not None:
            for sock in (sockets.multicast, sockets.unicast):
                loop.remove_reader(sock)
            loop.remove_writer(sockets.unicast)
            sockets.close()
        self._backlog.clear()
        for watches in list(self._watchers.values()):
            for watch in list(watches):
                watch._finish()
        storage, replica, resource = self._storage, self._replica, self._seal_resource
        self._seal_resource = None
        try:
            if storage is not None and replica is not None:
                try:
                    persist(replica, storage)
                finally:
                    storage.close()
        finally:
            if resource is not None:
                resource.close()

    async def __aenter__(self) -> Node:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.stop()

    def _prepare_data_dir(self) -> None:
        """Create the data directory (mode 0700) or check it, and make it and every file in
        it private (0700, 0600), saying in one warning line what had to be fixed."""
        path = self.config.data_dir
        created = not path.exists()
        try:
            path.mkdir(mode=0o700, parents=True, exist_ok=True)
            if created:
                os.chmod(path, 0o700)  # mkdir's mode is masked by the umask
        except FileExistsError:
            raise NodeError(f"data directory {path} exists but is not a directory") from None
        except OSError as exc:
            raise NodeError(
                f"cannot create data directory {path}: {exc.strerror or exc}"
                " (give a directory this user can write with --data)"
            ) from exc
        if not path.is_dir():
            raise NodeError(f"data directory {path} exists but is not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise NodeError(
                f"data directory {path} is not writable by this user"
                " (give a directory this user can write with --data)"
            )
        notes = make_private(path)
        if notes:
            log.warning("%s", "; ".join(notes))

    def _claim(self, storage: SqliteStorage) -> TeamPolicy | None:
        """Give the store its owner; with a credential, the member's policy.

        A member's node id is its member id whatever the data directory, so a new store
        of a member writes in a random epoch and seals as a random sender id: its dots and
        nonces cannot be ones the member used from another store (a lost laptop's)."""
        config = self.config
        credential = config.credential
        if credential is None:
            storage.claim_node_id(storage.node_id or new_node_id(config.name))
            return None
        member = credential.member
        owner = storage.node_id
        if owner is None:
            epoch = 1 + secrets.randbelow(2**30 - 1)
            sender = f"{member[: NODE_ID_MAX - 11]}.s{secrets.token_hex(4)}"
            storage.claim_node_id(member, epoch=epoch, seal_sender=sender)
        elif owner != member:
            raise NodeError(
                f"data directory {config.data_dir} holds node {owner}, not member"
                f" {credential.name} ({member}) of the credential: give the member a data"
                " directory of its own with --data"
            )
        return TeamPolicy(credential.authority_public_key, rules=config.rules, me=credential)

    def _publish_certificate(self, credential: Credential) -> None:
        """Put the member's certificate in `team` unless the store holds it already: any
        peer then learns it (and so can check this member's records) from any other."""
        replica = self._core()
        if TEAM_TOPIC not in replica.topics:
            self.subscribe(TEAM_TOPIC)
        key = certificate_key(credential.member)
        value = certificate_value(credential.certificate)
        entry = replica.get(TEAM_TOPIC, key)
        if entry is not None and any(version.value == value for version in entry.versions):
            return
        self._put(TEAM_TOPIC, key, value, None)

    def _make_sealer(self, storage: SqliteStorage) -> tuple[DatagramSealer, Closeable | None]:
        """The sealer for the store's node id, its counters attached to the store.

        A store that holds a node id but no nonce mark (written by an earlier version whose
        counter file is gone or corrupt) cannot tell which counters that id used: sealing as
        it again could reuse nonces, so the store is given a new node id, its data kept.
        """
        config = self.config
        for attempt in range(2):
            sender = storage.seal_sender
            assert sender is not None
            sealer, resource = make_node_sealer(config.sealer, sender, config.data_dir)
            if not isinstance(resource, CounterUser):
                return sealer, resource
            try:
                attached = resource.attach(storage)
            except BaseException:
                resource.close()
                raise
            if attached:
                return sealer, resource
            resource.close()
            if attempt:
                break
            node_id = storage.node_id
            assert node_id is not None
            if config.credential is not None:
                raise NodeError(
                    f"{storage.path} holds no nonce counter mark for member {node_id}: sealing"
                    " as it again could reuse nonces; start the member on a new data directory"
                    " (--data)"
                )
            new_id = new_node_id(config.name)
            storage.take_new_node_id(new_id)
            log.warning(
                "node %s continues as node %s, its data kept: its store %s holds no nonce"
                " counter mark (a store of an earlier version whose seal.counter is missing or"
                " corrupt, or a mark deleted after a restore), so sealing as %s again could"
                " reuse nonces",
                node_id,
                new_id,
                storage.path,
                node_id,
            )
        raise NodeError(f"{storage.path}: cannot keep the nonce counter mark of this node")

    # -- identity and state ----------------------------------------------------------------

    @property
    def started(self) -> bool:
        return self._state == "started"

    @property
    def node_id(self) -> str:
        return self._core().node_id

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def role(self) -> str:
        return self.config.role

    @property
    def topics(self) -> list[str]:
        """The topics held now (subscribed, or seen when subscribing to all)."""
        return self._core().topics

    @property
    def subscribes_all(self) -> bool:
        return self.config.topics is None

    @property
    def insecure(self) -> bool:
        """True when datagrams are neither encrypted nor authenticated (say so loudly)."""
        return self.sealer.insecure

    @property
    def member(self) -> Member | None:
        """The team member this node runs as (its credential's), or None: a node of the
        development mode (team key only), whose writes a team with an authority refuses."""
        credential = self.config.credential
        return None if credential is None else Member.of(credential.certificate)

    @property
    def policy(self) -> TeamPolicy | None:
        """The team's policy this node checks every record with (None without credential)."""
        self._core()
        return self._policy

    @property
    def trust(self) -> str:
        """One line on who the node believes: the team authority's members, or the team
        key only (development), or nobody checks anything (insecure)."""
        member = self.member
        if member is not None:
            credential = self.config.credential
            assert credential is not None
            rules = "its rules" if self.config.rules is not None else "no rules"
            return (
                f"team {credential.team}: member {member.name} ({member.role}); records"
                f" signed and checked against the team's certificates and {rules}"
            )
        if self.insecure:
            return "development mode, INSECURE: no team key, no signatures"
        return "development mode (team key only): writers are not verified"

    def writer(self, origin: str) -> Member | None:
        """The verified member who writes under dot origin `origin`: its certificate's id,
        name, role (and robot), or None when this node checks no writer (no credential)
        or has not got that member's certificate."""
        policy = self.policy
        return None if policy is None else policy.member(origin)

    @property
    def sealer(self) -> DatagramSealer:
        """The sealer the node runs with (made at start when the config gives a factory)."""
        self._core()
        assert self._sealer is not None
        return self._sealer

    @property
    def unicast_address(self) -> Address:
        self._core()
        return self._own

    @property
    def group_address(self) -> Address:
        return self._group

    @property
    def replica(self) -> Replica:
        """The core, for inspection (read-only use: the node drives it)."""
        return self._core()

    # -- local API -------------------------------------------------------------------------

    def topic(self, name: str) -> TopicHandle:
        return TopicHandle(self, name)

    def subscribe(self, topic: str) -> None:
        """Store and relay `topic` from now on (restoring what the data file holds of it)."""
        replica, storage = self._running()
        check_topic(topic)
        if topic in replica.topics:
            return
        replica.check_subscribe(topic)  # the cap holds for a topic the data file still has
        if topic in storage.skipped_topics:
            storage.load_topic(replica, topic)
        else:
            replica.subscribe(topic)
        now = self._now()
        replica.catch_up(topic, now)  # from peers' last beacons, not the next ones
        self._pump(now, local=True, strict=True)

    def unsubscribe(self, topic: str) -> None:
        """Stop storing and relaying `topic`; its local data is dropped."""
        replica, _ = self._running()
        replica.unsubscribe(check_topic(topic))
        self._pump(self._now(), local=True, strict=True)

    def peers(self) -> list[PeerStatus]:
        replica = self._core()
        now = self._now()
        held = set(replica.topics)
        result = []
        for peer in replica.peers():
            sync = {}
            for topic in sorted(peer.topics):
                if topic in held:
                    caught_up, behind = replica.sync_state(peer, topic)
                    sync[topic] = SyncStatus(caught_up, behind)
            result.append(
                PeerStatus(
                    peer.node_id,
                    peer.name,
                    peer.role,
                    peer.address,
                    max(0.0, now - peer.last_heard),
                    sync,
                    peer.jaus_id,
                )
            )
        return result

    def counters(self) -> dict[str, Any]:
        """Traffic and drops: datagrams and bytes as on the wire (sealed), drops by reason
        (the sealer's as ``seal_<reason>``, then the core's), and failures by kind."""
        stats = self._core().stats
        return {
            "datagrams_sent": self.datagrams_sent,
            "bytes_sent": self.bytes_sent,
            "datagrams_received": self.datagrams_received,
            "bytes_received": self.bytes_received,
            "sent_by_type": dict(stats.sent),
            "received_by_type": dict(stats.received),
            "dropped": dict(self._dropped + stats.dropped),
            "ignored": dict(self._ignored + stats.ignored),
            "refused": dict(stats.refused),
            # records the team's policy refused (by reason; by peer and reason) or holds
            # for their writer's certificate: always there, zero without a credential
            "rejected": {
                reason: stats.rejected.get(reason, 0)
                for reason in sorted({*REJECT_REASONS, *stats.rejected})
            },
            "rejected_from": _by_peer(stats.rejected_from),
            "held": dict(stats.held),
            "purged": dict(stats.purged),  # records withdrawn by a revocation learned late
            "errors": dict(self._errors),
            "watch_dropped": self._watch_dropped
            + sum(w.dropped for ws in self._watchers.values() for w in ws),
        }

    def _put(self, topic: str, key: str, value: Value, context: VersionVector | None) -> Record:
        replica, _ = self._running()
        now = self._now()
        record = replica.put(topic, key, value, now, context)
        self._last_write = now
        self._pump(now, local=True, strict=True)
        return record

    def _delete(self, topic: str, key: str, context: VersionVector | None) -> Record | None:
        replica, _ = self._running()
        now = self._now()
        record = replica.delete(topic, key, now, context)
        if record is not None:
            self._last_write = now
            self._pump(now, local=True, strict=True)
        return record

    def _write_many(
        self,
        topic: str,
        items: list[tuple[str, Value]],
        contexts: Mapping[str, VersionVector] | None,
    ) -> list[Record]:
        replica, _ = self._running()
        now = self._now()
        records = replica.put_many(topic, items, now, contexts)
        if records:
            self._last_write = now
        self._pump(now, local=True, strict=True)
        return records

    def _watch(self, topic: str, prefix: str, maxsize: int) -> Watch:
        replica = self._core()
        prefix = check_prefix(prefix)
        if not self.subscribes_all and topic not in replica.topics:
            replica.keys(topic)  # raises NotSubscribedError, listing the topics held
        if self._state != "started":
            raise NodeError(f"node {self.config.name!r} is not running: nothing to watch")
        watch = Watch(topic, prefix, maxsize=maxsize, on_close=self._unwatch)
        self._watchers.setdefault(topic, []).append(watch)
        return watch

    def _unwatch(self, watch: Watch) -> None:
        watches = self._watchers.get(watch.topic)
        if watches is not None and watch in watches:
            watches.remove(watch)
            self._watch_dropped += watch.dropped
            if not watches:
                del self._watchers[watch.topic]

    def _core(self) -> Replica:
        if self._replica is None:
            raise NodeError(
                f"node {self.config.name!r} is not started"
                " (use `async with Node(config) as node:` or `await node.start()`)"
            )
        return self._replica

    def _running(self) -> tuple[Replica, SqliteStorage]:
        replica = self._core()
        if self._state != "started" or self._storage is None:
            raise NodeError(f"node {self.config.name!r} is {self._state}: it takes no writes")
        return replica, self._storage

    # -- the loop: input -------------------------------------------------------------------

    def _now(self) -> float:
        """`loop.time()`, never going backwards."""
        loop = self._loop
        now = loop.time() if loop is not None else self._last_now
        if now < self._last_now:
            now = self._last_now
        self._last_now = now
        return now

    def _on_readable(self, sock: socket.socket) -> None:
        replica = self._replica
        if replica is None or self._state not in ("started", "stopping"):
            return
        now = self._now()
        own = self._own
        open_ = self.sealer.open
        count = size = 0
        try:
            for _ in range(READ_BATCH):
                try:
                    data, addr = sock.recvfrom(RECV_SIZE)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:
                    self._errors[f"recv_{_errno_name(exc)}"] += 1
                    break
                count += 1
                size += len(data)
                if addr == own:
                    self._ignored["own"] += 1  # our own multicast, looped back
                    continue
                try:
                    plain = open_(data, addr, now)
                except Exception as exc:
                    self._dropped[drop_reason(exc)] += 1
                    continue
                try:
                    replica.receive_datagram(plain, addr, now)
                except Exception:
                    self._dropped["internal_error"] += 1
                    log.exception("the core failed on a datagram from %s:%d", *addr)
        finally:
            self.datagrams_received += count
            self.bytes_received += size
        if count:
            self._pump(now)

    def _on_timer(self) -> None:
        when = self._timer_when
        self._timer = self._timer_when = None
        replica = self._replica
        if replica is None or self._state not in ("started", "stopping"):
            return
        now = self._now()
        if when is not None and now < when:
            now = self._last_now = when  # asyncio may fire a hair early
        try:
            replica.handle_timer(now)
        except Exception:
            self._errors["internal_error"] += 1
            log.exception("the core failed handling its timer")
        self._pump(now, timer=True)

    # -- the loop: output ------------------------------------------------------------------

    def _pump(
        self, now: float, *, local: bool = False, strict: bool = False, timer: bool = False
    ) -> None:
        """After any input: send, save, hand events to the watchers, re-arm the timer.

        A local write (`local`) is sent, then saved before the call returns (a put that
        returned is on disk): its fsync is not on the way to the team. A crash between the
        two may leave peers holding a dot this file lacks; the storage then gives the next
        run a new origin, so the dot is never reused (`SqliteStorage.begin_run`). Received
        records and timers are sent and handed to the watchers, and saved within
        `SAVE_DELAY`, many receptions per commit; a crash before that save loses only
        records that peers still hold (their knowledge is saved with them, so a restarted
        node asks again). While saves fail, nothing is sent before a save succeeds.
        """
        replica = self._replica
        assert replica is not None
        if not self._save_failing:
            self._send(replica, now)
            if not local:
                self._dispatch(replica)
                self._schedule_save()
                self._arm_timer(now, timer=timer)
                return
            error = self._save(replica)
        else:
            error = self._save(replica)
            if error is None:
                self._send(replica, now)
        self._dispatch(replica)
        self._arm_timer(now, retry=error is not None, timer=timer)
        if error is not None and strict:
            raise error

    def _save(self, replica: Replica) -> StorageError | None:
        """`persist`, logging a failure once (and its end); the error, or None."""
        storage = self._storage
        assert storage is not None
        if self._save_handle is not None:
            self._save_handle.cancel()
            self._save_handle = None
        try:
            persist(replica, storage)
        except StorageError as exc:
            if not self._save_failing:
                log.error("cannot save: %s (nothing is sent until a save succeeds)", exc)
            self._save_failing = True
            self._errors["persist_failed"] += 1
            return exc
        if self._save_failing:
            log.warning("saving works again: sending what was held back")
            self._save_failing = False
        return None

    def _schedule_save(self) -> None:
        if self._save_handle is None and self._loop is not None:
            self._save_handle = self._loop.call_later(SAVE_DELAY, self._on_save_due)

    def _on_save_due(self) -> None:
        # The timer can fire in the loop turn of a reception whose watchers were just woken:
        # saving one turn later lets them have the records before the commit (issue 16).
        assert self._loop is not None
        self._save_handle = self._loop.call_soon(self._save_due)

    def _save_due(self) -> None:
        self._save_handle = None
        replica = self._replica
        if replica is None or self._state not in ("started", "stopping"):
            return
        if self._save(replica) is not None:
            self._arm_timer(self._now(), retry=True)

    def _send(self, replica: Replica, now: float) -> None:
        seal = self.sealer.seal
        for data, dest in replica.datagrams_to_send(now):
            if dest is None:
                target = self._group
            else:
                refused = self._check_dest(dest)
                if refused is not None:
                    self._errors[f"send_refused_{refused}"] += 1
                    continue
                target = dest
            try:
                wire = seal(data)
            except Exception as exc:
                self._errors["seal_failed"] += 1
                log.error("cannot seal a datagram: %s", exc)
                continue
            self._transmit(wire, target)

    def _check_dest(self, dest: Address) -> str | None:
        """Why a unicast destination named by the core is refused, or None to send.

        Only IPv4 literals are used (a host name would block the loop in DNS), never a
        multicast or broadcast address, and off this machine only when the interface is not
        loopback (a loopback node's datagrams never leave the machine).
        """
        if dest in self._dest_ok:
            return self._dest_ok[dest]
        reason: str | None = None
        host, port = dest
        try:
            ip = ipaddress.IPv4Address(host)
        except (ValueError, TypeError):
            reason = "bad_address"
        else:
            unusable = ip.is_multicast or ip.is_unspecified or host == "255.255.255.255"
            if unusable or not isinstance(port, int) or not 1 <= port <= 65535:
                reason = "bad_address"
            elif self._offlink_guard and not ip.is_loopback:
                reason = "offlink"
        if len(self._dest_ok) >= _DEST_CACHE_MAX:
            self._dest_ok.clear()
        self._dest_ok[dest] = reason
        return reason

    def _transmit(self, wire: bytes, target: Address) -> None:
        if self._backlog:
            self._queue(wire, target)
            return
        sockets = self._sockets
        assert sockets is not None
        try:
            sockets.unicast.sendto(wire, target)
        except (BlockingIOError, InterruptedError):
            self._errors["send_blocked"] += 1
            self._queue(wire, target)
            assert self._loop is not None
            self._loop.add_writer(sockets.unicast, self._on_writable)
        except OSError as exc:
            self._errors[f"send_{_errno_name(exc)}"] += 1
        else:
            self.datagrams_sent += 1
            self.bytes_sent += len(wire)

    def _queue(self, wire: bytes, target: Address) -> None:
        if len(self._backlog) >= BACKLOG_MAX:
            self._errors["send_backlog_full"] += 1
            return
        self._backlog.append((wire, target))

    def _on_writable(self) -> None:
        sockets, loop = self._sockets, self._loop
        if sockets is None or loop is None or self._state == "stopped":
            return
        backlog = self._backlog
        while backlog:
            wire, target = backlog[0]
            try:
                sockets.unicast.sendto(wire, target)
            except (BlockingIOError, InterruptedError):
                return  # still full: the writer fires again
            except OSError as exc:
                self._errors[f"send_{_errno_name(exc)}"] += 1
            else:
                self.datagrams_sent += 1
                self.bytes_sent += len(wire)
            backlog.popleft()
        loop.remove_writer(sockets.unicast)

    def _dispatch(self, replica: Replica) -> None:
        watchers = self._watchers
        while (event := replica.next_event()) is not None:
            if isinstance(event, KeyChanged):
                for watch in watchers.get(event.topic, ()):
                    if watch.matches(event):
                        watch.push(event)
            else:
                log.debug("%s: %s", replica.node_id, event)

    def _arm_timer(self, now: float, *, retry: bool = False, timer: bool = False) -> None:
        replica, loop = self._replica, self._loop
        if replica is None or loop is None or self._state == "stopped":
            return
        when = replica.get_timer()
        if retry:
            when = now + PERSIST_RETRY if when is None else max(when, now + PERSIST_RETRY)
        if timer and when is not None and when <= now:
            self._spins += 1
            if self._spins > SPIN_LIMIT:
                self._errors["timer_spin"] += 1
                when = now + 0.001
        elif timer:
            self._spins = 0
        if self._timer is not None:
            if when == self._timer_when:
                return
            self._timer.cancel()
            self._timer = self._timer_when = None
        if when is not None:
            self._timer_when = when
            self._timer = loop.call_at(when, self._on_timer)

    def __repr__(self) -> str:
        ident = self._replica.node_id if self._replica is not None else self.config.name
        return f"Node({ident!r}, {self._state})"


REJECT_REASONS = ("bad_signature", "unauthorized", "revoked", "unsigned")


def _by_peer(counts: Mapping[tuple[str, str], int]) -> dict[str, dict[str, int]]:
    table: dict[str, dict[str, int]] = {}
    for (peer, reason), count in sorted(counts.items()):
        table.setdefault(peer, {})[reason] = count
    return table


def _errno_name(exc: OSError) -> str:
    return errno.errorcode.get(exc.errno or 0, "oserror")


def make_private(directory: Path) -> list[str]:
    """Take every permission of others (group, world) from `directory` and from each regular
    file in it (links are left alone); one note per change, and per change that did not take
    (a file of another user, a file system without Unix permissions)."""
    notes: list[str] = []

    def fix(path: Path, what: str, mode: int) -> None:
        if not mode & 0o077:
            return
        wanted = mode & ~0o077
        try:
            os.chmod(path, wanted)
            now = stat.S_IMODE(os.stat(path).st_mode)
        except OSError as exc:
            notes.append(
                f"{what} is {mode:04o} and cannot be made {wanted:04o}"
                f" ({exc.strerror or exc}): other users may read it"
            )
            return
        if now & 0o077:
            notes.append(
                f"{what} stays {now:04o} (its file system keeps no Unix permissions?):"
                " other users may read it"
            )
        else:
            notes.append(f"{what} was {mode:04o}: made {wanted:04o}")

    try:
        fix(directory, f"data dir {directory}", stat.S_IMODE(directory.stat().st_mode))
        with os.scandir(directory) as entries:
            files = [(Path(e.path), e.name, e.stat(follow_symlinks=False)) for e in entries]
    except OSError as exc:
        return [f"cannot check the permissions in data dir {directory}: {exc.strerror or exc}"]
    for path, name, info in sorted(files, key=lambda item: item[1]):
        if stat.S_ISREG(info.st_mode):
            fix(path, name, stat.S_IMODE(info.st_mode))
    return notes
