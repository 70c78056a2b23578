"""`ReadModel`: the console's in-memory mirror of the topics it shows, and of its node's peers.

A console asks many questions per screen refresh (every node, alert, POI, object); asking the
store each time costs a read per key, and in attach mode (``wm-console --attach``, a
`wmds.api.client.RestStore`) a blocking HTTP request per key on the UI loop. The session
(`wm_console.services.session.ConsoleSession`) asks this read model instead:

- **Filled once** at start (`fetch`, after the watches are open so nothing is missed; the
  session runs it in a worker thread when the store's reads block, `blocking(store)`), and
  **kept current** by the watches the session already opens (`learn`: each `KeyChanged`
  carries the entry, which replaces the one held; nothing is read again).
- **Told at once of this console's own writes** by `WriteThrough`, the store the session
  writes through: the entry as the store holds it right after the write (a local read of an
  embedded node, the answer of the REST write) replaces the one held, so the screen shows the
  write without waiting for the watch. Reads for a write's context still go to the store.
- **Never older than the store for longer than a watch's delivery.** An entry is whole (every
  sibling the store keeps, winner first: a conflict shows as the store keeps it) and replaces
  the one held unless it is older. The contexts of one store's reads of a key only grow, so an
  entry whose context the held one strictly dominates (a watch event sent before this
  console's write, arriving after it) is stale and skipped. A key the store no longer holds
  is dropped when the watch says so (``entry=None``).
- **Values decoded once per version**: a version's value is parsed under the ontology the
  first time it is asked for and kept with the entry, by dot, until a newer entry drops that
  version; a value outside the ontology is logged once and left out of every answer.

The typed queries have the names and meaning of `wmds.services.world.WorldModel`'s (`team`,
`alerts_seen`, `pois_seen`, ...), with objects as `wmds.services.objects.StoredObject` and
snapshots as `wmds.services.snapshots.Snapshot`: dict lookups over what is held.

`HeldTopic` does the same for the map topic, which the grid subscriber reads whole (at start,
and again on a new meta): in attach mode it reads it from memory, fetched off the loop once.

`PeerBook` keeps the node's peers as last polled (`peer_views` reads a live node's
`PeerStatus` list and the REST API's JSON alike, dropping and counting a malformed peer) and
when each node was last heard, so the node view reads heard times without asking the node,
and a node not heard for long fades (`heard_s`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any, TypeVar

from wmds.core.config import ReplicaConfig
from wmds.core.dot import Dot
from wmds.core.errors import WmdsError
from wmds.core.events import KeyChanged
from wmds.core.ids import Value, key_in_subtree
from wmds.core.record import Entry, Record
from wmds.core.vclock import Ordering, VersionVector
from wmds.services import objects as odb
from wmds.services import ontology as o
from wmds.services.snapshots import Snapshot
from wmds.services.store import ChangeStream, TopicStore, WorldStore
from wmds.services.world import Seen

M = TypeVar("M", bound=o.Schema)
log = logging.getLogger("wm_console.services")

# The topics (and key subtrees) the console shows: the ones its session watches.
MIRRORED: tuple[tuple[str, str], ...] = (
    (o.TEAM, o.NODES_PREFIX),
    (o.POSITIONS, o.NODES_PREFIX),
    (o.ALERTS, o.NODES_PREFIX),
    (o.OPERATION, "/"),
    (o.POIS, "/"),  # POIs and the proposals of POIs (from TAK)
    (o.COMMANDS, o.ROBOTS_PREFIX),
    (o.ANNOTATIONS, o.ANNOTATIONS_PREFIX),
    (o.SNAPSHOTS, o.SNAPSHOTS_PREFIX),
    (o.OBJECTS, o.OBJECTS_PREFIX),
)
HEARD_KEEP_S = 3600.0  # when a node was last heard is forgotten this long after


def blocking(store: object) -> bool:
    """Whether `store`'s calls block on the network (a `RestStore`: ``blocking = True``), so
    the session runs its reads in a worker thread; an embedded node's are local."""
    return getattr(store, "blocking", False) is True


class _Held:
    """An entry as the store holds it, with the values of its versions once parsed."""

    __slots__ = ("_values", "entry")

    def __init__(self, entry: Entry, before: _Held | None = None) -> None:
        self.entry = entry
        self._values: dict[Dot, o.Schema | str] = {}
        if before is not None and before._values:
            dots = {version.dot for version in entry.versions}
            self._values = {dot: v for dot, v in before._values.items() if dot in dots}

    def parsed(self, version: Record) -> o.Schema | str | None:
        """The value of `version` under the ontology, parsed once; why it is not one (a
        string); None for a tombstone."""
        if version.value is None:
            return None
        found = self._values.get(version.dot)
        if found is None:
            entry = self.entry
            try:
                found = o.parse(entry.topic, entry.key, version.value)
            except o.OntologyError as exc:
                log.warning("skipping %s %s: %s", entry.topic, entry.key, exc)
                found = str(exc)
            self._values[version.dot] = found
        return found

    def value(self, version: Record, model: type[M]) -> M | None:
        found = self.parsed(version)
        return found if isinstance(found, model) else None


class ReadModel:
    """``read = ReadModel(); read.learn(change); read.pois_seen()``: what the console shows,
    held in memory. Every method runs on the event loop's thread (`fetch` is the only one
    meant for a worker thread: it reads the store and touches nothing here)."""

    def __init__(self, mirrored: Iterable[tuple[str, str]] = MIRRORED) -> None:
        self.prefixes: dict[str, str] = dict(mirrored)
        self._held: dict[str, dict[str, _Held]] = {topic: {} for topic in self.prefixes}
        self._loading: set[tuple[str, str]] | None = None  # keys the watches removed meanwhile
        self.skipped = 0  # entries not taken: older than the one held

    # -- filling and keeping current ---------------------------------------------------------

    def mirrors(self, topic: str, key: str) -> bool:
        prefix = self.prefixes.get(topic)
        return prefix is not None and key_in_subtree(key, prefix)

    def fetch(self, store: WorldStore) -> list[Entry]:
        """Every entry under the mirrored subtrees as `store` holds it now (its reads may
        block: the session runs this in a worker thread then). Hand them to `loaded`."""
        found = []
        for topic, prefix in self.prefixes.items():
            try:
                handle = store.topic(topic)
                for key in handle.keys(prefix):
                    entry = handle.get(key)
                    if entry is not None:
                        found.append(entry)
            except WmdsError as exc:  # the watches bring what changes from now on
                log.warning("could not read %s %s at start: %s", topic, prefix, exc)
        return found

    def loading(self) -> None:
        """A `fetch` begins: keys the watches remove from now on are not brought back by it."""
        self._loading = set()

    def loaded(self, entries: Iterable[Entry]) -> None:
        """Take what `fetch` read; an entry older than one a watch (or a write) brought
        meanwhile is skipped, as is a key a watch removed meanwhile."""
        removed, self._loading = self._loading or set(), None
        for entry in entries:
            if (entry.topic, entry.key) not in removed:
                self._take(entry.topic, entry.key, entry)

    def reset(self, entries: Iterable[Entry]) -> None:
        """Hold exactly `entries` (what a `fetch` read), and nothing else."""
        for held in self._held.values():
            held.clear()
        for entry in entries:
            self._take(entry.topic, entry.key, entry)

    def learn(self, change: KeyChanged) -> bool:
        """A watch's change: its entry replaces the one held (unless older); True when what
        is held changed."""
        if not self.mirrors(change.topic, change.key):
            return False
        if change.entry is None and self._loading is not None:
            self._loading.add((change.topic, change.key))
        return self._take(change.topic, change.key, change.entry)

    def wrote(self, topic: str, key: str, entry: Entry | None) -> bool:
        """This console wrote `key`: `entry` is the store's entry right after the write."""
        if entry is None or not self.mirrors(topic, key):
            return False
        return self._take(topic, key, entry)

    def _take(self, topic: str, key: str, entry: Entry | None) -> bool:
        held = self._held[topic]
        before = held.get(key)
        if entry is None or not entry.versions:
            return held.pop(key, None) is not None
        if before is not None:
            if before.entry is entry:
                return False
            if before.entry.context.compare(entry.context) is Ordering.AFTER:
                self.skipped += 1  # a state of the store older than the one held
                return False
        held[key] = _Held(entry, before)
        return True

    # -- generic reads -----------------------------------------------------------------------

    def entry(self, topic: str, key: str) -> Entry | None:
        held = self._held.get(topic, {}).get(key)
        return None if held is None else held.entry

    def entries(self, topic: str, prefix: str = "/") -> list[Entry]:
        """Every entry held under `prefix`, by key."""
        held = self._held.get(topic, {})
        return [held[key].entry for key in sorted(held) if key_in_subtree(key, prefix)]

    def keys(self, topic: str, prefix: str = "/") -> list[str]:
        return [key for key in sorted(self._held.get(topic, {})) if key_in_subtree(key, prefix)]

    def read(self, topic: str, key: str, model: type[M]) -> M | None:
        """The winner's value as `model`; None when nothing, a tombstone or a value outside
        the ontology is held."""
        held = self._held.get(topic, {}).get(key)
        return None if held is None else held.value(held.entry.winner, model)

    def read_seen(self, topic: str, key: str, model: type[M]) -> Seen[M] | None:
        """`read`, with the context of the entry held and the winner's origin."""
        held = self._held.get(topic, {}).get(key)
        if held is None:
            return None
        entry = held.entry
        value = held.value(entry.winner, model)
        return None if value is None else Seen(value, entry.context, entry.winner.dot.node)

    def _by_param(self, topic: str, prefix: str, name: str) -> Iterable[tuple[str, _Held]]:
        held = self._held.get(topic, {})
        for key in sorted(held):
            if not key_in_subtree(key, prefix):
                continue
            try:
                yield o.key_param(topic, key, name), held[key]
            except o.OntologyError:
                continue  # a key outside the ontology: nothing to show

    # -- team, positions, alerts -------------------------------------------------------------

    def info(self, node: str) -> o.NodeInfo | None:
        return self._at(o.TEAM, node, o.info_key, o.NodeInfo)

    def team(self) -> dict[str, o.NodeInfo]:
        """Every node whose info is held, by node id."""
        return self._of_nodes(o.TEAM, "/info", o.NodeInfo)

    def location(self, node: str) -> o.Location | None:
        return self._at(o.POSITIONS, node, o.location_key, o.Location)

    def locations(self) -> dict[str, o.Location]:
        return self._of_nodes(o.POSITIONS, "/location", o.Location)

    def _at(self, topic: str, ident: str, key_of: Any, model: type[M]) -> M | None:
        try:
            key = key_of(ident)
        except o.OntologyError:
            return None
        return self.read(topic, key, model)

    def _of_nodes(self, topic: str, tail: str, model: type[M]) -> dict[str, M]:
        found = {}
        for node, held in self._by_param(topic, o.NODES_PREFIX, "node"):
            if held.entry.key.endswith(tail):
                value = held.value(held.entry.winner, model)
                if value is not None:
                    found[node] = value
        return found

    def alerts_seen(self, active_only: bool = True) -> dict[str, Seen[o.Alert]]:
        """Every node's alert, as `WorldModel.alerts_seen` reads it: siblings merge
        conservatively (if any is active the alert is, the first active one shown)."""
        found = {}
        for node, held in self._by_param(o.ALERTS, o.NODES_PREFIX, "node"):
            seen = _alert_seen(held)
            if seen is not None and (seen.value.active or not active_only):
                found[node] = seen
        return found

    def alert_seen(self, node: str) -> Seen[o.Alert] | None:
        try:
            held = self._held[o.ALERTS].get(o.alert_key(node))
        except o.OntologyError:
            return None
        return None if held is None else _alert_seen(held)

    # -- operation, POIs, robots -------------------------------------------------------------

    def operation_seen(self) -> Seen[o.OperationState] | None:
        return self.read_seen(o.OPERATION, o.STATE_KEY, o.OperationState)

    def command_holder_seen(self) -> Seen[o.CommandHolder] | None:
        return self.read_seen(o.OPERATION, o.COMMAND_KEY, o.CommandHolder)

    def poi(self, poi_id: str) -> o.Poi | None:
        return self._at(o.POIS, poi_id, o.poi_key, o.Poi)

    def pois_seen(self, include_removed: bool = False) -> dict[str, Seen[o.Poi]]:
        found = {}
        for pid, held in self._by_param(o.POIS, o.POIS_PREFIX, "id"):
            entry = held.entry
            poi = held.value(entry.winner, o.Poi)
            if poi is None or (poi.status == "removed" and not include_removed):
                continue
            found[pid] = Seen(poi, entry.context, entry.winner.dot.node)
        return found

    def proposals_seen(self) -> dict[str, Seen[o.PoiProposal]]:
        """Every POI proposal held (as `WorldModel.proposals_seen`), with its read's context."""
        found = {}
        for pid, held in self._by_param(o.POIS, o.PROPOSALS_PREFIX, "id"):
            entry = held.entry
            proposal = held.value(entry.winner, o.PoiProposal)
            if proposal is not None:
                found[pid] = Seen(proposal, entry.context, entry.winner.dot.node)
        return found

    def command_seen(self, robot: str) -> Seen[o.RobotCommand] | None:
        try:
            key = o.command_key(robot)
        except o.OntologyError:
            return None
        return self.read_seen(o.COMMANDS, key, o.RobotCommand)

    def ack_of(self, robot: str) -> o.CommandAck | None:
        return self._at(o.COMMANDS, robot, o.ack_key, o.CommandAck)

    def status_of(self, robot: str) -> o.RobotStatus | None:
        return self._at(o.COMMANDS, robot, o.status_key, o.RobotStatus)

    # -- snapshots, objects ------------------------------------------------------------------

    def snapshot(self, snapshot_id: str) -> Snapshot | None:
        try:
            key = o.snapshot_key(snapshot_id)
        except o.OntologyError:
            return None
        seen = self.read_seen(o.SNAPSHOTS, key, o.SnapshotValue)
        return None if seen is None else Snapshot(snapshot_id, seen.value, seen.origin)

    def snapshots(self) -> list[Snapshot]:
        """Every snapshot held, oldest first (by the robot's stamp, for display)."""
        found = []
        for sid, held in self._by_param(o.SNAPSHOTS, o.SNAPSHOTS_PREFIX, "id"):
            winner = held.entry.winner
            value = held.value(winner, o.SnapshotValue)
            if value is not None:
                found.append(Snapshot(sid, value, winner.dot.node))
        return sorted(found, key=lambda shot: (shot.value.taken_ms, shot.snapshot_id))

    def object(self, object_id: str) -> odb.StoredObject | None:
        """As `ObjectDatabase.get`: every version held; None if absent or deleted everywhere."""
        try:
            held = self._held[o.OBJECTS].get(o.object_key(object_id))
        except o.OntologyError:
            return None
        return None if held is None else _stored(object_id, held)

    def objects(self) -> list[odb.StoredObject]:
        """As `ObjectDatabase.list`: every object held (deleted ones left out), by id."""
        found = []
        for object_id, held in self._by_param(o.OBJECTS, o.OBJECTS_PREFIX, "id"):
            obj = _stored(object_id, held)
            if obj is not None:
                found.append(obj)
        return found


def _alert_seen(held: _Held) -> Seen[o.Alert] | None:
    """`WorldModel._alert_seen` over the values held; None when a version is not an alert
    (that listing skips the key)."""
    entry = held.entry
    versions = []
    for version in entry.versions:
        parsed = held.parsed(version)
        if parsed is None:
            continue
        if not isinstance(parsed, o.Alert):
            return None
        versions.append((parsed, version.dot.node))
    active = [(alert, origin) for alert, origin in versions if alert.active]
    if active:
        return Seen(active[0][0], entry.context, active[0][1])
    return Seen(versions[0][0], entry.context, versions[0][1]) if versions else None


def _stored(object_id: str, held: _Held) -> odb.StoredObject | None:
    versions = []
    for version in held.entry.versions:
        parsed = held.parsed(version)
        if isinstance(parsed, o.ObjectOfInterest):
            versions.append(odb.ObjectVersion(object_id, version.dot, parsed))
        elif isinstance(parsed, str):
            versions.append(odb.ObjectVersion(object_id, version.dot, None, parsed))
        elif parsed is None:
            versions.append(odb.ObjectVersion(object_id, version.dot, None))
        else:  # parsed as another model: the key is not an object's
            versions.append(odb.ObjectVersion(object_id, version.dot, None, "not an object"))
    obj = odb.StoredObject(object_id, tuple(versions), held.entry.context)
    return None if obj.deleted else obj


# -- writes ------------------------------------------------------------------------------------


class WriteThrough:
    """The `WorldStore` the session writes through: `store`'s, telling `read` of each write
    to a mirrored key at once (`ReadModel.wrote`). Reads go to `store`."""

    def __init__(self, store: WorldStore, read: ReadModel) -> None:
        self.store = store
        self.read = read

    @property
    def node_id(self) -> str:
        return self.store.node_id

    @property
    def name(self) -> str:
        return self.store.name

    @property
    def role(self) -> str:
        return self.store.role

    def topic(self, name: str) -> TopicStore:
        handle = self.store.topic(name)
        return _WriteThroughTopic(handle, self.read) if name in self.read.prefixes else handle

    def subscribe(self, topic: str) -> None:
        self.store.subscribe(topic)

    def unsubscribe(self, topic: str) -> None:
        self.store.unsubscribe(topic)


class _WriteThroughTopic:
    """One topic of a `WriteThrough`. A store that answers a write with the entry it holds
    after it (`RestTopic.put_entry`, `delete_entry`) saves a read; else the entry is read."""

    def __init__(self, handle: TopicStore, read: ReadModel) -> None:
        self.handle = handle
        self.read = read
        self.name = handle.name

    def put(self, key: str, value: Value, context: VersionVector | None = None) -> Record:
        put_entry = getattr(self.handle, "put_entry", None)
        if callable(put_entry):
            record, entry = put_entry(key, value, context)
        else:
            record = self.handle.put(key, value, context)
            entry = self.handle.get(key) if self.read.mirrors(self.name, key) else None
        self.read.wrote(self.name, key, entry)
        return record  # type: ignore[no-any-return]

    def delete(self, key: str, context: VersionVector | None = None) -> Record | None:
        delete_entry = getattr(self.handle, "delete_entry", None)
        if callable(delete_entry):
            record, entry = delete_entry(key, context)
        else:
            record = self.handle.delete(key, context)
            entry = self.handle.get(key) if self.read.mirrors(self.name, key) else None
        if record is not None:
            self.read.wrote(self.name, key, entry)
        return record  # type: ignore[no-any-return]

    def get(self, key: str) -> Entry | None:
        return self.handle.get(key)

    def keys(self, prefix: str = "/") -> list[str]:
        return self.handle.keys(prefix)

    def watch(self, prefix: str = "/") -> ChangeStream:
        return self.handle.watch(prefix)


class HeldTopic:
    """One whole topic read from memory, for a reader that reads all of it now and then (the
    grid subscriber reloads the map on a new meta) over a store whose reads block: `opened`
    watches it first, `fetch` (a worker thread) reads it once, `filled` takes that, and the
    watch handed out by `watch` keeps what is held current (each change is taken before the
    reader sees it). Writes go to the topic."""

    def __init__(self, handle: TopicStore) -> None:
        self.handle = handle
        self.name = handle.name
        self._entries: dict[str, Entry] = {}
        self._watch: ChangeStream | None = None

    def opened(self) -> ChangeStream:
        """Watch the topic (before `fetch`: nothing changed after it is missed)."""
        self._watch = self.handle.watch("/")
        return self._watch

    def fetch(self) -> dict[str, Entry]:
        found = {}
        for key in self.handle.keys("/"):
            entry = self.handle.get(key)
            if entry is not None:
                found[key] = entry
        return found

    def filled(self, entries: Mapping[str, Entry]) -> None:
        for key, entry in entries.items():  # a change the watch brought already wins
            self._entries.setdefault(key, entry)

    def watch(self, prefix: str = "/") -> ChangeStream:
        opened, self._watch = self._watch, None
        return _Feeding(opened if opened is not None else self.handle.watch("/"), self, prefix)

    def took(self, change: KeyChanged) -> None:
        if change.entry is None:
            self._entries.pop(change.key, None)
        else:
            self._entries[change.key] = change.entry

    def get(self, key: str) -> Entry | None:
        return self._entries.get(key)

    def keys(self, prefix: str = "/") -> list[str]:
        return sorted(key for key in self._entries if key_in_subtree(key, prefix))

    def put(self, key: str, value: Value, context: VersionVector | None = None) -> Record:
        return self.handle.put(key, value, context)

    def delete(self, key: str, context: VersionVector | None = None) -> Record | None:
        return self.handle.delete(key, context)


class _Feeding:
    """A watch of a `HeldTopic`: every change is taken there before it is yielded."""

    def __init__(self, watch: ChangeStream, held: HeldTopic, prefix: str) -> None:
        self._watch = watch
        self._held = held
        self._prefix = prefix

    def __aiter__(self) -> _Feeding:
        return self

    async def __anext__(self) -> KeyChanged:
        while True:
            change = await anext(self._watch)
            self._held.took(change)
            if key_in_subtree(change.key, self._prefix):
                return change

    def close(self) -> None:
        self._watch.close()


# -- peers -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SyncView:
    """Sync state with a peer on one topic (`wmds.aio.node.SyncStatus`)."""

    caught_up: bool
    behind: int


@dataclass(frozen=True, slots=True)
class PeerView:
    """A peer as the node saw it when polled: `last_heard_s` is the node's own figure."""

    node_id: str
    name: str
    role: str
    last_heard_s: float
    sync: Mapping[str, SyncView]


def peer_views(peers: Iterable[Any]) -> tuple[list[PeerView], int]:
    """The peers a node gives (`wmds.aio.Node.peers`: `PeerStatus` objects; or the REST
    API's ``peers`` JSON: ``{"id", "name", "role", "last_heard_s", "sync"}``), and how many
    were dropped as malformed."""
    found, bad = [], 0
    for peer in peers:
        try:
            found.append(_peer_view(peer))
        except (AttributeError, KeyError, TypeError, ValueError):
            bad += 1
    return found, bad


def _peer_view(peer: Any) -> PeerView:
    if isinstance(peer, Mapping):
        ident, name, role = peer["id"], peer.get("name", ""), peer.get("role", "")
        heard, sync = peer["last_heard_s"], peer.get("sync") or {}
        states = {t: (s["caught_up"], s["behind"]) for t, s in sync.items()}
    else:
        ident, name, role, heard = peer.node_id, peer.name, peer.role, peer.last_heard_s
        states = {t: (s.caught_up, s.behind) for t, s in peer.sync.items()}
    if not all(isinstance(v, str) for v in (ident, name, role)) or not ident:
        raise ValueError("a peer needs a string id, name and role")
    heard = float(heard)
    if not math.isfinite(heard) or heard < 0:
        raise ValueError(f"a peer's last_heard_s must be a finite number >= 0, not {heard}")
    sync = {}
    for topic, (caught_up, behind) in states.items():
        if not isinstance(topic, str) or not isinstance(caught_up, bool):
            raise TypeError("a peer's sync state is topic -> {caught_up: bool, behind: int}")
        sync[topic] = SyncView(caught_up, max(0, int(behind)))
    return PeerView(ident, name, role, heard, sync)


def peer_timeout(node: object) -> float:
    """How long a node keeps an unheard peer: its replica's ``peer_timeout_beacons`` times
    its beacon interval (at least 3 s, as `wmds.core.peers.PeerTable.expire` does); the
    defaults of `ReplicaConfig` for a node that cannot say (one attached over REST)."""
    defaults = {f.name: f.default for f in fields(ReplicaConfig)}
    beacons, interval = defaults["peer_timeout_beacons"], defaults["beacon_interval"]
    try:
        config = node.replica.config  # type: ignore[attr-defined]
        beacons, interval = float(config.peer_timeout_beacons), float(config.beacon_interval)
    except Exception:  # not a live node (or not started): the defaults
        pass
    return max(float(beacons) * float(interval), 3.0)


class PeerBook:
    """The node's peers as last polled, and when each node was last heard (monotonic).

    ``book.polled(views, now)`` after each poll (``book.failed()`` when it could not be
    made); ``book.heard_s(node, now)`` is how long ago the node heard it: the node's own
    figure at the poll, plus the time since. A node never heard since `started` counts from
    then. While polls fail, time stands still at the last good one (nothing fades because
    the node could not be asked)."""

    def __init__(self, started: float) -> None:
        self.started = started
        self.peers: dict[str, PeerView] = {}
        self.polled_at: float | None = None
        self.failing = False
        self.malformed = 0  # peers dropped from polls: not readable
        self._heard_at: dict[str, float] = {}

    def polled(self, peers: Iterable[Any], now: float) -> None:
        views, bad = peer_views(peers)
        self.malformed += bad
        self.peers = {view.node_id: view for view in views}
        self.polled_at, self.failing = now, False
        heard_at = self._heard_at
        for view in views:
            at = now - view.last_heard_s
            heard_at[view.node_id] = max(at, heard_at.get(view.node_id, at))
        for node in [n for n, at in heard_at.items() if now - at > HEARD_KEEP_S]:
            del heard_at[node]

    def failed(self) -> None:
        self.failing = True

    def clock(self, now: float) -> float:
        """`now`, or the time of the last good poll while polls fail."""
        if self.failing and self.polled_at is not None:
            return self.polled_at
        return now

    def heard_s(self, node: str, now: float) -> float | None:
        """Seconds since the node last heard `node`; None if not since `started`."""
        at = self._heard_at.get(node)
        return None if at is None else max(0.0, self.clock(now) - at)

    def unheard_s(self, node: str, now: float) -> float:
        """`heard_s`, or the time since `started` for a node not heard since."""
        heard = self.heard_s(node, now)
        return heard if heard is not None else max(0.0, self.clock(now) - self.started)


__all__ = [
    "MIRRORED",
    "HeldTopic",
    "PeerBook",
    "PeerView",
    "ReadModel",
    "SyncView",
    "WriteThrough",
    "blocking",
    "peer_timeout",
    "peer_views",
]
