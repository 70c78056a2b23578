"""`ConsoleSession`: the console's one door to the world model (no Textual here).

A session wraps a `WorldStore` (a live `wmds.aio.Node`, or a client of a node's REST API) and
a source of the peers' sync state (the live `Node` itself, or that client: the node's own heard
times). Queries read the session's in-memory read model (`wm_console.services.readmodel`:
filled once at start, kept current by the session's watches, told at once of its own writes),
dict lookups that never touch the store or the network, and turn it into the immutable view
models of `wm_console.services.models`; actions are the seed's Table 1
actions of each role, checked against the role (and, for the commander's actions, against who
holds command) before anything is written, and refused with `ActionRefused` naming why.

Who may do what (`PERMISSIONS`, from the action registry `wm_console.services.actions`):

- everyone: update_position, start_alert, clear_own_alert;
- commander: assume_command; holding command: release_command, clear_all_alerts,
  start_operation, stop_operation, designate_poi, remove_poi, store_object_from_snapshot,
  accept_proposal, dismiss_proposal (the seed's "Assume Command enables the commander
  functionality");
- operator: goto_poi, take_snapshot, explore, teleop, stop_robot, set_initial_pose (only its
  own robot when the session was given one);
- analyst and commander: update_object, resolve_object; annotate and remove_annotation (the
  analyst at any time, the commander while holding command: a ``True`` in `PERMISSIONS`
  asks the commander, only, to hold command).

Who wrote what is never a field the writer typed (``changed_by``, ``holder_name``, ``set_by``,
``designated_by``, ``issued_by``, ``created_by``, ``edited_by``: deprecated, ignored). It is the
writer of the version shown, the member of its dot's origin, which the store names
(`WriterSource.writer`: `wmds.aio.Node.writer`, `wmds.api.client.RestStore.writer`): verified
by its certificate in a team with an authority (`WriterView.verified`), else, in the
development mode, the name that node announced, marked unverified. `trust()` says which.

``await session.start()`` (or ``async with``) subscribes the topics the console shows,
publishes this node's team info (under the node's own name when the session is not given
one: an attached console never renames its node), starts the watches, fills the read model,
starts the grid subscriber and polls the peers every `peer_poll` seconds; `changes()` then
yields coalesced past-tense notices (`NodesChanged`, `PoisChanged`, `MapChanged`, ...) for the
app to turn into messages. Everything runs on the event loop's thread, like the node, except
the calls of a store whose calls block (`RestStore.blocking`): the reads at start and the
peer polls run in a worker thread, so they never stall the screen.

The node view fades what is not heard: a node the node has not heard for `stale_after`
seconds (`STALE_S`) is shown stale, and after the node's peer timeout (`peer_timeout`) its row
leaves the node view (a one-off console that left), unless it is a robot or its alert is
active: those stay, marked lost. A node whose team info is held but that was never heard
since the session started counts from the start.

TAK users (issue 15): a gateway (a member of role ``gateway``) writes the info (role ``tak``,
name = callsign), location and alerts of each ATAK user it hears, as nodes ``tak-*``. A node
is shown as one (`NodeStatus.is_tak`, "TAK via <gateway>") when its info says role ``tak`` and
its writer (the verified member of the version's dot, never a field) is not the node itself.
They send no beacons: their "Heard" is the time since this console last saw their location
change (monotonic, on this console's clock: never a wall clock of another machine), they fade
when that is older than `stale_after` and never leave the view for the peer timeout (the
gateway deletes them when TAK says they are stale). The markers TAK users place come as POI
proposals (`proposals`), which the commander holding command accepts (a POI) or dismisses,
each over the version shown.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import re
import secrets
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any, Protocol, TypeVar

from wm_console.services.actions import PERMISSIONS
from wm_console.services.models import (
    ROLES,
    TAK_ROLE,
    AckView,
    ActionFailed,
    ActionRefused,
    AlertsChanged,
    AlertView,
    AnnotationsChanged,
    AnnotationView,
    CommandView,
    ConsoleRole,
    GridView,
    MapChanged,
    NodesChanged,
    NodeStatus,
    Notice,
    ObjectsChanged,
    ObjectVersionView,
    OperationChanged,
    OperationView,
    Poi,
    PoisChanged,
    Pose,
    PositionsChanged,
    ProposalsChanged,
    ProposalView,
    RobotsChanged,
    RobotView,
    SnapshotsChanged,
    SnapshotView,
    StoredObject,
    TrustView,
    WriterView,
    excerpt,
)
from wm_console.services.readmodel import (
    HeldTopic,
    PeerBook,
    PeerView,
    ReadModel,
    WriteThrough,
    blocking,
)
from wm_console.services.readmodel import peer_timeout as _peer_timeout
from wmds.core.errors import WmdsError
from wmds.core.events import KeyChanged
from wmds.core.vclock import EMPTY, VersionVector
from wmds.services import annotations as ann
from wmds.services import objects as odb
from wmds.services import ontology as o
from wmds.services.grid import GridSubscriber, GridUpdate
from wmds.services.snapshots import Snapshot, SnapshotStore
from wmds.services.store import ChangeStream, WorldStore
from wmds.services.world import Seen, WorldModel, now_ms, writer_id

log = logging.getLogger("wm_console.services")
T = TypeVar("T")

CONSOLE_TOPICS = (
    o.TEAM, o.POSITIONS, o.ALERTS, o.OPERATION, o.POIS, o.COMMANDS, o.TELEOP, o.MAP,
    o.ANNOTATIONS, o.SNAPSHOTS, o.OBJECTS,
)  # fmt: skip
PEER_POLL_S = 1.0  # how often the peers' sync state is looked at
STALE_S = 3.0  # a peer not heard for this long is shown as stale (a NodesChanged when crossed)
START_WAIT_S = 5.0  # an attached node's watch streams are waited for this long at start
WRITERS_KEPT = 4096  # writers kept by origin (all forgotten when more come: a flood)
COVERAGE_RADIUS_M = 1.0  # map coverage is measured in this radius around a POI
ROBOT_ROLES = ("robot", "sim")
_POI_ID = re.compile(r"^poi-(\d{13})-")
_ANNOTATION_ID = re.compile(r"^ann-(\d{13})-")

# Who may do what: `PERMISSIONS` of the action registry (`wm_console.services.actions`).


class PeerSource(Protocol):
    """What the session needs of a live node: its peers with their sync state."""

    def peers(self) -> list[Any]: ...  # `wmds.aio.node.PeerStatus`


class WriterSource(Protocol):
    """What a store may offer to name the writer of a version (`wmds.aio.Node`, and
    `wmds.api.client.RestStore`): the verified member (``id``, ``name``, ``role``) writing
    under a dot's origin, or None (the development mode, or not known yet). A store
    without it is in the development mode: every writer shows as unverified."""

    def writer(self, origin: str) -> Any: ...  # `wmds.security.team_policy.Member` | None


DEV_TITLE = "dev mode: writers not verified"
INSECURE_TITLE = "INSECURE: writers not verified"
DEV_LINE = "development mode (team key only): writers are not verified"


class ObjectInConflict(ActionFailed):
    """An edit was refused because the object holds concurrent versions: resolve it first."""

    def __init__(self, message: str, obj: StoredObject | None) -> None:
        super().__init__(message)
        self.obj = obj


class ChangeFeed:
    """``async for notice in session.changes()``: notices coalesced while the reader is busy
    (one pending notice per kind, merged), in the order the kinds first became pending."""

    def __init__(self, on_close: Callable[[ChangeFeed], None]) -> None:
        self._pending: dict[type[Notice], Notice] = {}
        self._ready = asyncio.Event()
        self._closed = False
        self._on_close = on_close

    def push(self, notice: Notice) -> None:
        if self._closed:
            return
        kind = type(notice)
        held = self._pending.get(kind)
        self._pending[kind] = notice if held is None else held.merge(notice)
        self._ready.set()

    def drain(self) -> list[Notice]:
        """Every pending notice, now (without waiting)."""
        notices = list(self._pending.values())
        self._pending.clear()
        return notices

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._ready.set()
            self._on_close(self)

    def __aiter__(self) -> ChangeFeed:
        return self

    async def __anext__(self) -> Notice:
        while True:
            if self._pending:
                kind = next(iter(self._pending))
                return self._pending.pop(kind)
            if self._closed:
                raise StopAsyncIteration
            self._ready.clear()
            await self._ready.wait()

    async def aclose(self) -> None:
        self.close()


class ConsoleSession:
    """``async with ConsoleSession(node, node, role="commander") as session: ...``.

    `store` is where writes go (and what the read model mirrors); `node` (optional) gives the
    peers' sync state for the node view (a live node, or the `RestStore` of an attached one);
    `robot` is the robot (node id or name) an operator's console commands; `name` is the one
    its team info publishes (the store's by default). `stale_after` and `peer_timeout` (the
    node's own by default) time the fading of nodes not heard (see the module's text).
    """

    def __init__(
        self, store: WorldStore, node: PeerSource | None = None, *, role: ConsoleRole,
        robot: str | None = None, name: str | None = None, peer_poll: float = PEER_POLL_S,
        stale_after: float = STALE_S, peer_timeout: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        if role not in ROLES:
            raise ValueError(f"role must be one of {', '.join(ROLES)}, not {role!r}")
        self.store = store
        self.node = node
        self.role: ConsoleRole = role
        self.robot = robot
        self.name = store.name if name is None else name
        self._read = ReadModel()
        self.world = WorldModel(WriteThrough(store, self._read))  # writes tell the read model
        self.objects_db = odb.ObjectDatabase(self.world)
        self.shots = SnapshotStore(self.world)
        self._blocking = blocking(store)
        # the map topic (subscribed at start with the others): read from memory, fetched off
        # the loop, when the store's reads block
        map_topic = store.topic(o.MAP)
        self._map = HeldTopic(map_topic) if self._blocking else None
        self.grid_subscriber = GridSubscriber(self._map if self._map is not None else map_topic)
        self._peer_poll = peer_poll
        self._stale_after = stale_after
        self._peer_timeout = _peer_timeout(node) if peer_timeout is None else peer_timeout
        self._clock = clock  # monotonic: heard times, fading
        self._book = PeerBook(clock())
        self._moved_at: dict[str, float] = {}  # TAK users: when their location last changed
        self._writers: dict[str, WriterView] = {}  # by dot origin, until names may change
        self._names_heard: object = None  # the peers' names and roles as last polled
        self._feeds: list[ChangeFeed] = []
        self._callbacks: list[Callable[[Notice], None]] = []
        self._watches: list[ChangeStream] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._remove_grid_listener: Callable[[], None] | None = None
        self._started = False
        self._live = False  # the read model is filled and its watches keep it current
        self._trust: TrustView | None = None
        self._skipped_annotations: set[tuple[str, str]] = set()  # (key, dot) not valid

    @property
    def node_id(self) -> str:
        return self.store.node_id

    @property
    def read(self) -> ReadModel:
        """What the queries read. A session not started (no watch keeps it current: a
        script's, a test's) reads the store afresh for each query, as it was then."""
        if not self._live:
            self._read.reset(self._read.fetch(self.store))
        return self._read

    # -- lifecycle ---------------------------------------------------------------------------

    async def start(self, *, subscribe: bool = True, publish_info: bool = True) -> None:
        """Subscribe the console's topics, publish this node's info, start watching, fill
        the read model, poll the peers once."""
        if self._started:
            return
        self._started = True
        await self._off_loop(lambda: self._join(subscribe, publish_info))
        pumps: list[tuple[str, str, Callable[[KeyChanged], Iterable[Notice]]]] = [
            (o.TEAM, o.NODES_PREFIX, self._on_team),
            (o.POSITIONS, o.NODES_PREFIX, self._on_position),
            (o.ALERTS, o.NODES_PREFIX, self._on_alert),
            (o.OPERATION, "/", lambda _: (OperationChanged(),)),
            (o.POIS, o.POIS_PREFIX, self._on_poi),
            (o.POIS, o.PROPOSALS_PREFIX, self._on_proposal),
            (o.COMMANDS, o.ROBOTS_PREFIX, self._on_command),
            (o.ANNOTATIONS, o.ANNOTATIONS_PREFIX, self._on_annotation),
            (o.SNAPSHOTS, o.SNAPSHOTS_PREFIX, self._on_snapshot),
            (o.OBJECTS, o.OBJECTS_PREFIX, self._on_object),
        ]
        for topic, prefix, convert in pumps:  # every watch first: nothing written is missed
            watch = self.store.topic(topic).watch(prefix)
            self._watches.append(watch)
            self._tasks.append(
                asyncio.create_task(self._pump(watch, convert), name=f"console-{topic}")
            )
        held_map = self._map
        map_watch = held_map.opened() if held_map is not None else None
        await self._connected(*([map_watch] if map_watch is not None else []))
        self._read.loading()
        entries, tiles = await self._off_loop(
            lambda: (self._read.fetch(self.store), held_map.fetch() if held_map else {})
        )
        self._read.loaded(entries)
        if held_map is not None:
            held_map.filled(tiles)
        self._live = True
        self._remove_grid_listener = self.grid_subscriber.add_listener(self._on_grid)
        await self.grid_subscriber.start()
        if self.node is not None:
            await self._poll_once()  # the first screen shows the peers already
            self._tasks.append(asyncio.create_task(self._poll_peers(), name="console-peers"))

    def _join(self, subscribe: bool, publish_info: bool) -> None:
        """Subscribe the console's topics and publish this node's info, if it changed (on
        the store itself: the read model is filled after)."""
        if subscribe:
            for topic in CONSOLE_TOPICS:
                self.store.subscribe(topic)
        if publish_info:
            world = WorldModel(self.store)
            info = world.info(self.node_id)
            if info is None or (info.role, info.name) != (self.role, self.name):
                world.set_info(self.role, name=self.name)

    async def _off_loop(self, call: Callable[[], T]) -> T:
        """`call()` in a worker thread when the store's calls block, else here."""
        if self._blocking:
            return await asyncio.to_thread(call)
        return call()

    async def _connected(self, *more: ChangeStream) -> None:
        """Wait until the watches' streams are open (an attached node's: nothing changed
        after the read model is filled is missed); a node's own watches are at once."""
        waits = [
            wait(START_WAIT_S)
            for watch in (*self._watches, *more)
            if callable(wait := getattr(watch, "wait_connected", None))
        ]
        if waits:
            await asyncio.gather(*waits)

    async def close(self) -> None:
        for watch in self._watches:
            watch.close()
        self._watches.clear()
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self._remove_grid_listener is not None:
            self._remove_grid_listener()
            self._remove_grid_listener = None
        await self.grid_subscriber.close()
        for feed in list(self._feeds):
            feed.close()
        self._started = self._live = False

    async def __aenter__(self) -> ConsoleSession:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- change notices ----------------------------------------------------------------------

    def changes(self) -> ChangeFeed:
        """Notices from now on (``async for``; close it, or close the session, to end it)."""
        feed = ChangeFeed(self._feeds.remove)
        self._feeds.append(feed)
        return feed

    def on_change(self, callback: Callable[[Notice], None]) -> Callable[[], None]:
        """Call `callback(notice)` for every notice (not coalesced); returns its remover."""
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback) if callback in self._callbacks else None

    def _emit(self, notices: Iterable[Notice]) -> None:
        for notice in notices:
            for feed in self._feeds:
                feed.push(notice)
            for callback in list(self._callbacks):
                try:
                    callback(notice)
                except Exception:
                    log.exception("a change callback failed")

    async def _pump(
        self, watch: ChangeStream, convert: Callable[[KeyChanged], Iterable[Notice]]
    ) -> None:
        async for change in watch:
            self._read.learn(change)  # first: a query made on the notice sees the change
            if change.entry is not None:  # its writers as the store names them now
                for version in change.entry.versions:
                    self._writers.pop(version.dot.node, None)
            try:
                notices = list(convert(change))
            except o.OntologyError as exc:  # a key outside the ontology: nothing to show
                log.warning("skipping change of %s: %s", change.key, exc)
                continue
            self._emit(notices)

    def _on_team(self, change: KeyChanged) -> Iterable[Notice]:
        self._writers.clear()  # an announced name or role changed
        node = o.key_param(o.TEAM, change.key, "node")
        return (NodesChanged(), RobotsChanged(frozenset({node})))

    def _on_position(self, change: KeyChanged) -> Iterable[Notice]:
        node = o.key_param(o.POSITIONS, change.key, "node")
        if change.entry is None:
            self._moved_at.pop(node, None)
        else:  # (kept for every node: a TAK user's info may arrive after its location)
            self._moved_at[node] = self._clock()
            if len(self._moved_at) > WRITERS_KEPT:  # a flood of ids: forget the oldest
                del self._moved_at[next(iter(self._moved_at))]
        notices: list[Notice] = [PositionsChanged(frozenset({node}))]
        info = self._info(node)
        if info is not None and info.role in ROBOT_ROLES:
            notices.append(RobotsChanged(frozenset({node})))
        return notices

    def _on_alert(self, change: KeyChanged) -> Iterable[Notice]:
        node = o.key_param(o.ALERTS, change.key, "node")
        return (AlertsChanged(frozenset({node})), NodesChanged())

    def _on_poi(self, change: KeyChanged) -> Iterable[Notice]:
        return (PoisChanged(frozenset({o.key_param(o.POIS, change.key, "id")})),)

    def _on_proposal(self, change: KeyChanged) -> Iterable[Notice]:
        return (ProposalsChanged(frozenset({o.key_param(o.POIS, change.key, "id")})),)

    def _on_command(self, change: KeyChanged) -> Iterable[Notice]:
        return (RobotsChanged(frozenset({o.key_param(o.COMMANDS, change.key, "robot")})),)

    def _on_annotation(self, change: KeyChanged) -> Iterable[Notice]:
        ident = o.key_param(o.ANNOTATIONS, change.key, "id")
        return (AnnotationsChanged(frozenset({ident})),)

    def _on_snapshot(self, change: KeyChanged) -> Iterable[Notice]:
        ident = o.key_param(o.SNAPSHOTS, change.key, "id")
        return (SnapshotsChanged(frozenset({ident})),)

    def _on_object(self, change: KeyChanged) -> Iterable[Notice]:
        ident = frozenset({o.key_param(o.OBJECTS, change.key, "id")})
        conflict = change.entry is not None and len(change.entry.versions) > 1
        return (ObjectsChanged(ident, ident if conflict else frozenset()),)

    def _on_grid(self, update: GridUpdate) -> None:
        self._emit((MapChanged(frozenset(update.tiles), update.reloaded),))

    async def _poll_peers(self) -> None:
        seen = self._node_view_state()
        while True:
            await asyncio.sleep(self._peer_poll)
            await self._poll_once()
            state = self._node_view_state()
            if state != seen:
                self._emit((NodesChanged(),))
            seen = state

    async def _poll_once(self) -> None:
        """The node's peers into the peer book (in a worker thread when the node's calls
        block: an attached node's ``GET /api/v1/node``)."""
        node = self.node
        assert node is not None
        try:
            peers = await asyncio.to_thread(node.peers) if blocking(node) else node.peers()
        except Exception:  # the node stopped under us, or is out of reach: keep what is shown
            self._book.failed()
            return
        self._book.polled(peers, self._clock())
        heard = sorted((p.node_id, p.name, p.role) for p in self._book.peers.values())
        if heard != self._names_heard:
            self._names_heard = heard
            self._writers.clear()  # a name announced in a beacon changed

    def _node_view_state(self) -> object:
        """What the node view shows of every node, but positions and heard times: a
        `NodesChanged` when it changes (a node turned stale, left or came back)."""
        return tuple(
            (n.node_id, n.name, n.role, n.stale, n.lost, n.caught_up, n.behind)
            for n in self.nodes()
        )

    # -- permissions -------------------------------------------------------------------------

    def holds_command(self) -> bool:
        """This console's node holds command: it wrote the command holder's record held."""
        seen = self.read.command_holder_seen()
        return seen is not None and bool(seen.value.holder) and self._wrote(seen.origin)

    def _wrote(self, origin: str) -> bool:
        return writer_id(origin) == self.node_id

    def allowed(self, action: str) -> bool:
        """Whether `action` (a `PERMISSIONS` name) can be done now (for enabling buttons)."""
        try:
            self._require(action)
        except ActionRefused:
            return False
        return True

    def actions(self) -> list[str]:
        """The actions of this console's role (for the help screen and command palette)."""
        return [name for name, (roles, _, _) in PERMISSIONS.items() if self.role in roles]

    def _require(self, action: str) -> None:
        roles, needs_command, what = PERMISSIONS[action]
        if self.role not in roles:
            who = " or ".join(f"the {r}" if r == "commander" else f"an {r}" for r in sorted(roles))
            raise ActionRefused(f"only {who} can {what} (this console is the {self.role}'s)")
        if needs_command and self.role == "commander" and not self.holds_command():
            holder = self._holder()
            now = f"{holder.text} holds it" if holder is not None else "nobody holds it"
            raise ActionRefused(
                f"only the commander holding command can {what}: assume command first ({now})"
            )

    # -- queries -----------------------------------------------------------------------------

    def nodes(self) -> list[NodeStatus]:
        """Every node of the team known here (its info, a peer's beacon, or this node),
        with the heard times of the last peer poll. A node not heard for `stale_after` is
        `stale`; one not heard for the peer timeout is left out, unless it is a robot or
        its alert is active (then it is `lost`). A TAK user is heard when its location
        changes, and stays (see the module's text)."""
        team = self.read.team()
        alerts_seen = self.read.alerts_seen(active_only=False)
        alerts = {node: seen.value for node, seen in alerts_seen.items()}
        locations = self.read.locations()
        peers = self._peers()
        now = self._clock()
        writers = self._writer_lookup()
        found = []
        for node_id in set(team) | set(peers) | {self.node_id}:
            info = team.get(node_id)
            peer = peers.get(node_id)
            is_self = node_id == self.node_id
            alert = alerts.get(node_id)
            sync = list(peer.sync.values()) if peer is not None else []
            name = info.name if info is not None else (peer.name if peer is not None else "")
            role = info.role if info is not None else (peer.role if peer is not None else "")
            if is_self and not role:
                role = self.role
            heard: float | None = 0.0 if is_self else None
            stale = lost = False
            via = self._via(node_id, writers) if role == TAK_ROLE and not is_self else None
            if via is not None:  # a TAK user: no beacons; heard when it moves, never dropped
                heard = max(0.0, now - self._moved_at.get(node_id, self._book.started))
                stale = heard > self._stale_after
            elif not is_self and self.node is not None:
                heard = self._book.heard_s(node_id, now)
                unheard = self._book.unheard_s(node_id, now)
                stale = unheard > self._stale_after
                if unheard > self._peer_timeout:
                    if not (role in ROBOT_ROLES or (alert is not None and alert.active)):
                        continue  # gone: a one-off console that left leaves the view
                    lost = True
            found.append(
                NodeStatus(
                    node_id=node_id,
                    name=name or (self.name if is_self else node_id),
                    role=role,
                    is_self=is_self,
                    alert_active=alert is not None and alert.active,
                    alert_reason=alert.reason if alert is not None and alert.active else "",
                    last_heard_s=heard,
                    caught_up=is_self
                    or self.node is None
                    or (peer is not None and all(s.caught_up for s in sync)),
                    behind=sum(s.behind for s in sync),
                    robot_kind=info.robot_kind if info is not None else "",
                    pose=_pose(locations.get(node_id)),
                    stale=stale,
                    lost=lost,
                    via=via,
                    alert_context=(
                        alerts_seen[node_id].context if node_id in alerts_seen else EMPTY
                    ),
                )
            )
        return sorted(found, key=lambda n: (not n.is_self, n.name.lower(), n.node_id))

    def _via(self, node: str, writers: Callable[[str], WriterView]) -> WriterView | None:
        """The writer of `node`'s info when it is not `node` itself (a gateway writing for a
        TAK user), else None."""
        try:
            seen = self.read.read_seen(o.TEAM, o.info_key(node), o.NodeInfo)
        except o.OntologyError:
            return None
        if seen is None or not seen.origin:
            return None
        writer = writers(seen.origin)
        return writer if writer.node_id != node else None

    def alerts(self, *, active_only: bool = True) -> list[AlertView]:
        """Alerts; who set (or cleared) each is the writer of the version shown (for a TAK
        user's, the gateway: `AlertView.from_tak`)."""
        names = self._names()
        team = self.read.team()
        writers = self._writer_lookup()
        found = []
        for node, seen in sorted(self.read.alerts_seen(active_only=active_only).items()):
            writer = writers(seen.origin) if seen.origin else None
            info = team.get(node)
            found.append(
                AlertView(
                    node,
                    names.get(node, node),
                    seen.value.active,
                    seen.value.reason,
                    writer.node_id if writer is not None else "",
                    writer.name if writer is not None else "",
                    writer,
                    node_role=info.role if info is not None else "",
                )
            )
        return found

    def operation(self) -> OperationView:
        """The operation state and the command holder, each named by the writer of its
        version: "started by commander (commander)", never a typed ``changed_by``."""
        state = self.read.operation_seen()
        writer = self._writer_lookup()
        changed = writer(state.origin) if state is not None else None
        held = self.read.command_holder_seen()
        holder = writer(held.origin) if held is not None and held.value.holder else None
        return OperationView(
            running=state is not None and state.value.running,
            changed_by=changed.node_id if changed is not None else "",
            changed_by_name=changed.name if changed is not None else "",
            command_holder=holder.node_id if holder is not None else "",
            command_holder_name=holder.name if holder is not None else "",
            holds_command=held is not None and holder is not None and self._wrote(held.origin),
            changed_by_writer=changed,
            command_holder_writer=holder,
        )

    def trust(self) -> TrustView:
        """Whose records the node believes: every writer verified (a member's credential),
        or the development mode, where the console marks every writer unverified."""
        if self._trust is not None:
            return self._trust
        trust = self._read_trust()
        if trust is not None:  # known for the node's lifetime: asked once
            self._trust = trust
            return trust
        return TrustView(False, DEV_TITLE, DEV_LINE)  # the node cannot say now: believe nothing

    def writer(self, origin: str) -> WriterView:
        """Who writes under dot origin `origin` (`Record.dot.node`), as the console shows it."""
        return self._writer(origin)

    def pois(self, robot: str | None = None, *, include_removed: bool = False) -> list[Poi]:
        """POIs numbered for display, sorted by distance to `robot` (this console's robot by
        default) when its position is held, else by number.

        Numbers rank every POI held (removed ones too, so numbers never shift on a removal)
        by creation time for the ids this console makes (``poi-<ms>-<hex>``), then by id: the
        same on every node holding the same POIs.
        """
        seen = self.read.pois_seen(include_removed=True)
        held = {pid: read.value for pid, read in seen.items()}
        numbers = {pid: n for n, pid in enumerate(sorted(held, key=_poi_order), start=1)}
        origin = self._robot_location(robot)
        writers = self._writer_lookup()
        grid = self.grid_subscriber.grid
        found = []
        for pid, poi in held.items():
            if poi.status == "removed" and not include_removed:
                continue
            distance = None if origin is None else math.hypot(poi.x - origin.x, poi.y - origin.y)
            writer = writers(seen[pid].origin)
            found.append(
                Poi(
                    poi_id=pid,
                    number=numbers[pid],
                    label=poi.label,
                    x=poi.x,
                    y=poi.y,
                    status=poi.status,
                    designated_by=writer.node_id,
                    designated_by_name=writer.name,
                    distance=distance,
                    coverage=None if grid is None else _coverage(grid, poi.x, poi.y),
                    context=seen[pid].context,
                    designated_by_writer=writer,
                )
            )
        return sorted(found, key=lambda p: (p.distance is None, p.distance or 0.0, p.number))

    def poi(self, poi_id: str) -> Poi | None:
        return next((p for p in self.pois(include_removed=True) if p.poi_id == poi_id), None)

    def proposals(self) -> list[ProposalView]:
        """The POIs proposed from outside the team (TAK markers a gateway brought in), by
        label; each named by the writer of its version (the gateway)."""
        writers = self._writer_lookup()
        found = [
            ProposalView(
                proposal_id=pid,
                label=seen.value.label,
                x=seen.value.x,
                y=seen.value.y,
                callsign=seen.value.callsign,
                source=seen.value.source,
                proposed_by_writer=writers(seen.origin) if seen.origin else None,
                context=seen.context,
            )
            for pid, seen in self.read.proposals_seen().items()
        ]
        return sorted(found, key=lambda p: (p.label.lower(), p.proposal_id))

    def proposal(self, proposal_id: str) -> ProposalView | None:
        return next((p for p in self.proposals() if p.proposal_id == proposal_id), None)

    def objects(self) -> list[StoredObject]:
        """Every object of interest held, most recently seen first."""
        writer = self._writer_lookup()
        shots = self._snapshot_times()
        found = [_object_view(obj, writer, shots) for obj in self.read.objects()]
        return sorted(
            (obj for obj in found if obj is not None), key=lambda x: (-x.seen_ms, x.object_id)
        )

    def object(self, object_id: str) -> StoredObject | None:
        obj = self.read.object(object_id)
        if obj is None:
            return None
        return _object_view(obj, self._writer_lookup(), self._snapshot_times())

    def snapshots(self) -> list[SnapshotView]:
        """Every snapshot held, oldest first."""
        writer = self._writer_lookup()
        return [_snapshot_view(shot, writer) for shot in self.read.snapshots()]

    def snapshot(self, snapshot_id: str) -> SnapshotView | None:
        shot = self.read.snapshot(snapshot_id)
        return None if shot is None else _snapshot_view(shot, self._writer_lookup())

    def snapshot_jpeg(self, snapshot_id: str) -> bytes | None:
        """The full JPEG of a snapshot (for the viewer), None if not held."""
        shot = self.read.snapshot(snapshot_id)
        return None if shot is None else shot.jpeg

    def robots(self) -> list[RobotView]:
        """Every robot of the team (nodes whose info says robot or sim), by name."""
        found = []
        for node_id, info in self.read.team().items():
            if info.role in ROBOT_ROLES:
                found.append(self._robot_view(node_id, info))
        return sorted(found, key=lambda r: (r.name.lower(), r.node_id))

    @property
    def robot_label(self) -> str | None:
        """This console's robot by name when its team info is held (a credential binds an
        operator to the robot's member id), else as given; None without a robot."""
        if not self.robot:
            return None
        view = self.robot_view()
        return view.name if view is not None and view.name else self.robot

    def robot_view(self, robot: str | None = None) -> RobotView | None:
        """One robot (this console's by default), None if it is not known here."""
        try:
            node_id = self._robot_id(robot)
        except ActionFailed:
            return None
        return self._robot_view(node_id, self._info(node_id))

    def grid(self) -> GridView | None:
        """A read-only copy of the map, None until its meta is held (needs `start`)."""
        grid = self.grid_subscriber.grid
        if grid is None:
            return None
        cells = grid.data.copy()
        cells.flags.writeable = False
        meta = grid.meta
        return GridView(cells, meta.resolution, meta.origin_x, meta.origin_y, meta.tile_size)

    # -- actions for everyone ----------------------------------------------------------------

    def update_position(self, x: float, y: float, heading: float = 0.0) -> Pose:
        """This person's position, picked on the map."""
        self._require("update_position")
        location = self._do(lambda: self.world.set_location(x, y, heading, source="manual"))
        return Pose(location.x, location.y, location.heading, location.source, location.stamp_ms)

    def start_alert(self, reason: str) -> AlertView:
        self._require("start_alert")
        reason = reason.strip()
        if not reason:
            raise ActionFailed("an alert needs a reason")
        alert = self._do(lambda: self.world.start_alert(reason))
        seen = self.read.alert_seen(self.node_id)
        writer = self.writer(seen.origin) if seen is not None and seen.origin else None
        return AlertView(
            self.node_id, self.name, True, alert.reason,
            writer.node_id if writer is not None else self.node_id,
            writer.name if writer is not None else self.name,
            writer,
        )  # fmt: skip

    def clear_own_alert(self) -> None:
        self._require("clear_own_alert")
        self._do(lambda: self.world.clear_alert())

    # -- commander ---------------------------------------------------------------------------

    def assume_command(self) -> OperationView:
        self._require("assume_command")
        self._do(lambda: self.world.assume_command(self.name))
        return self.operation()

    def release_command(self) -> OperationView:
        self._require("release_command")
        self._do(self.world.release_command)
        return self.operation()

    def clear_all_alerts(self, shown: Iterable[NodeStatus] | None = None) -> list[str]:
        """Clear every active alert; returns the node ids cleared. With `shown` (the nodes
        as the screen showed them), exactly the alerts shown are cleared: one raised after
        the screen was drawn stays raised."""
        self._require("clear_all_alerts")
        if shown is None:
            return self._do(self.world.clear_all_alerts)
        seen = {n.node_id: n.alert_context for n in shown if n.alert_active}
        return self._do(lambda: self.world.clear_all_alerts(seen))

    def start_operation(self) -> OperationView:
        self._require("start_operation")
        self._do(lambda: self.world.set_operation(True))
        return self.operation()

    def stop_operation(self) -> OperationView:
        self._require("stop_operation")
        self._do(lambda: self.world.set_operation(False))
        return self.operation()

    def designate_poi(self, x: float, y: float, label: str = "") -> Poi:
        self._require("designate_poi")
        poi_id = f"poi-{now_ms():013d}-{secrets.token_hex(2)}"
        self._do(lambda: self.world.add_poi(x, y, label.strip(), poi_id=poi_id))
        poi = self.poi(poi_id)
        assert poi is not None
        return poi

    def remove_poi(self, poi_id: str, context: VersionVector | None = None) -> None:
        """Remove a POI: the versions `context` covers (a `Poi.context`: the POI as shown),
        or as held now. An edit made after stays, as a sibling."""
        self._require("remove_poi")
        if self.read.poi(poi_id) is None:
            raise ActionFailed(f"no POI {poi_id!r} is held here")
        self._do(lambda: self.world.remove_poi(poi_id, context=context))

    def accept_proposal(self, proposal_id: str, context: VersionVector | None = None) -> Poi:
        """A proposal becomes a POI with its label, and leaves the list. `context` is the
        proposal as shown (a `ProposalView.context`): when TAK moved or relabelled it since,
        nothing is written and `ActionFailed` says so (the list shows it as it is now)."""
        self._require("accept_proposal")
        held = self._held_proposal(proposal_id)
        if context is not None and held.context != context:
            raise ActionFailed(
                f"proposal {held.value.label!r} changed on TAK since it was shown (moved or"
                " relabelled): look at it again, then accept it"
            )
        poi_id, _ = self._do(lambda: self.world.accept_proposal(proposal_id, context=held.context))
        poi = self.poi(poi_id)
        assert poi is not None  # just written here
        return poi

    def dismiss_proposal(self, proposal_id: str, context: VersionVector | None = None) -> None:
        """Dismiss a proposal: the versions `context` covers (as shown), or as held now. A
        version TAK sent after stays, proposed again."""
        self._require("dismiss_proposal")
        held = self._held_proposal(proposal_id)
        shown = held.context if context is None else context
        self._do(lambda: self.world.dismiss_proposal(proposal_id, context=shown))

    def _held_proposal(self, proposal_id: str) -> Seen[o.PoiProposal]:
        held = self.read.proposals_seen().get(proposal_id)
        if held is None:
            raise ActionFailed(
                f"no proposal {proposal_id!r} is held here (accepted or dismissed already?)"
            )
        return held

    def store_object_from_snapshot(
        self, snapshot_id: str, title: str, notes: str = "", hazard: bool = False
    ) -> StoredObject:
        """Mark a snapshot as an object of interest (linked to it, at the robot's pose)."""
        self._require("store_object_from_snapshot")
        title = title.strip()
        if not title:
            raise ActionFailed("an object of interest needs a title")
        stored = self._do(
            lambda: self.objects_db.create_from_snapshot(
                snapshot_id, title, notes=notes, hazard=hazard
            )
        )
        view = self.object(stored.object_id)
        assert view is not None
        return view

    # -- operator ----------------------------------------------------------------------------

    def goto_poi(self, robot: str | None, poi_id: str) -> CommandView:
        """Command `robot` (this console's by default) to drive to a POI."""
        self._require("goto_poi")
        target = self._commanded_robot(robot)
        poi = self.read.poi(poi_id)
        if poi is None or poi.status == "removed":
            raise ActionFailed(f"no POI {poi_id!r} is held here (or it was removed)")
        command = self._do(lambda: self.world.send_command(target, "goto_poi", poi=poi_id))
        return self._sent(target, command)

    def take_snapshot(self, robot: str | None = None, poi: str = "") -> CommandView:
        """Command `robot` to take a snapshot (for `poi`, its goal POI by default)."""
        self._require("take_snapshot")
        target = self._commanded_robot(robot)
        if not poi:
            status = self.read.status_of(target)
            poi = status.goal.poi if status is not None and status.goal is not None else ""
        command = self._do(lambda: self.world.send_command(target, "snapshot", poi=poi or None))
        return self._sent(target, command)

    def explore(self, robot: str | None = None) -> CommandView:
        """Command `robot` to explore on its own (the mapper does, until it is driven or
        stopped; the surveyor refuses: its ack says so)."""
        self._require("explore")
        target = self._commanded_robot(robot)
        command = self._do(lambda: self.world.send_command(target, "explore"))
        return self._sent(target, command)

    def teleop(self, robot: str | None, linear: float, angular: float) -> None:
        """Drive `robot` at `linear` m/s and `angular` rad/s (send at a steady rate)."""
        self._require("teleop")
        target = self._commanded_robot(robot)
        self._do(lambda: self.world.teleop(target, linear, angular))

    def stop_robot(self, robot: str | None = None) -> CommandView:
        """Zero velocity and a stop command."""
        self._require("stop_robot")
        target = self._commanded_robot(robot)
        self._do(lambda: self.world.teleop(target, 0.0, 0.0))
        command = self._do(lambda: self.world.send_command(target, "stop"))
        return self._sent(target, command)

    def set_initial_pose(
        self, robot: str | None, x: float, y: float, heading: float
    ) -> CommandView:
        """Give `robot` an initial pose estimate (picked on the map)."""
        self._require("set_initial_pose")
        target = self._commanded_robot(robot)
        command = self._do(
            lambda: self.world.send_command(target, "initial_pose", x=x, y=y, heading=heading)
        )
        return self._sent(target, command)

    # -- analyst (and commander) -------------------------------------------------------------

    def update_object(
        self, object_id: str, *, title: str | None = None, notes: str | None = None,
        hazard: bool | None = None, context: VersionVector | None = None,
    ) -> StoredObject:  # fmt: skip
        """Edit the object as read with `context` (a `StoredObject.context`: the object as the
        editor showed it when it opened; without one, as held now). An edit made meanwhile
        by someone else is kept: the object returned then holds both (`unseen` names it).
        `ObjectInConflict` if what was read holds concurrent versions."""
        self._require("update_object")
        if title is not None and not title.strip():
            raise ActionFailed("an object of interest needs a title")
        try:
            saved = self.objects_db.update(
                object_id, title=title, notes=notes, hazard=hazard, context=context
            )
        except odb.ConflictError as exc:
            raise ObjectInConflict(str(exc), self.object(object_id)) from None
        except (odb.ObjectError, o.OntologyError) as exc:
            raise ActionFailed(str(exc)) from None
        return self._saved_view(saved)

    def resolve_object(
        self, object_id: str, *, choose: str | None = None,
        merge: Mapping[str, Any] | None = None, context: VersionVector | None = None,
    ) -> StoredObject:  # fmt: skip
        """End a conflict: keep the version whose `dot` is `choose`, or write `merge` (fields
        on top of the winning version). Supersedes the versions `context` covers (the
        `StoredObject.context` of the versions shown; without one, every version held): a
        version that arrived after stays, and the object returned names it (`unseen`)."""
        self._require("resolve_object")
        if (choose is None) == (merge is None):
            raise ActionFailed("pick one version (choose) or give merged fields (merge)")
        current = self.objects_db.get(object_id)
        if current is None:
            raise ActionFailed(f"object {object_id!r} is not held here")
        chosen: odb.ObjectVersion | Mapping[str, Any]
        if choose is not None:
            version = next((v for v in current.versions if str(v.dot) == choose), None)
            if version is None:
                raise ActionFailed(
                    f"the version you chose of object {object_id!r} was replaced meanwhile by a"
                    " newer edit: Esc, then c, shows the versions held now"
                )
            chosen = version
        else:
            assert merge is not None
            chosen = merge
        try:
            saved = self.objects_db.resolve(object_id, chosen, context=context)
        except (odb.ObjectError, o.OntologyError, ValueError) as exc:
            raise ActionFailed(str(exc)) from None
        return self._saved_view(saved)

    def _saved_view(self, saved: odb.StoredObject) -> StoredObject:
        view = _object_view(saved, self._writer_lookup(), self._snapshot_times())
        assert view is not None  # a save writes a live version
        return replace(view, written="" if saved.written is None else str(saved.written))

    # -- annotations (the Annotated 2D Grid: analyst, commander holding command) --------------

    def annotations(self) -> list[AnnotationView]:
        """Every version of every annotation held (concurrent siblings each shown, marked
        `conflict`), oldest made here first. Who made one is the writer of its version; a
        version that is not a valid annotation is skipped and counted
        (`annotations_skipped`)."""
        writer = self._writer_lookup()
        found = []
        for entry in self.read.entries(o.ANNOTATIONS, ann.PREFIX):
            key, annotation_id = entry.key, ann.id_of(entry.key)
            if annotation_id is None:
                continue
            versions = []
            for record in entry.versions:
                if record.value is None:
                    continue
                shown = _annotation_of(annotation_id, record.value)
                if shown is None:
                    self._skipped_annotations.add((key, str(record.dot)))
                else:
                    versions.append((shown, record))
            for a, record in versions:
                w = writer(record.dot.node)
                view = AnnotationView(
                    annotation_id, a.kind, a.x0, a.y0, a.x1, a.y1, a.label, a.text,
                    author=w.node_id, author_name=w.name, dot=str(record.dot),
                    versions=len(versions), author_writer=w, context=entry.context,
                )  # fmt: skip
                # Made in the same millisecond, the writer's own counter tells which came first
                kind, made_ms, _ = _annotation_order(annotation_id)
                found.append(((kind, made_ms, record.dot, annotation_id), view))
        return [view for _, view in sorted(found, key=lambda item: item[0])]

    @property
    def annotations_skipped(self) -> int:
        """Versions of annotations seen that are not valid annotations (never shown)."""
        return len(self._skipped_annotations)

    def annotate(
        self, x0: int, y0: int, x1: int | None = None, y1: int | None = None, *,
        label: str, text: str = "",
    ) -> AnnotationView:  # fmt: skip
        """Annotate cell (x0, y0), or the region between corner cells (x0, y0) and (x1, y1)
        (inclusive, in any order), as ``hazard``, ``blocked`` or ``text`` (which needs a text).
        The typed ``author`` is written as this node's id, for readers of the previous
        version; nothing shows it."""
        self._require("annotate")
        x1, y1 = x0 if x1 is None else x1, y0 if y1 is None else y1
        (gx0, gx1), (gy0, gy1) = sorted((x0, x1)), sorted((y0, y1))
        kind = "cell" if (gx0, gy0) == (gx1, gy1) else "region"
        annotation_id = f"ann-{now_ms():013d}-{secrets.token_hex(2)}"
        try:
            made = ann.Annotation(
                annotation_id, kind, gx0, gy0, gx1, gy1, label, text.strip(), self.node_id
            )
            self._annotation_service().put(made, context=EMPTY)
        except (ann.AnnotationError, o.OntologyError) as exc:
            raise ActionFailed(str(exc)) from None
        view = next((a for a in self.annotations() if a.annotation_id == annotation_id), None)
        assert view is not None  # just written here
        return view

    def remove_annotation(self, annotation_id: str, context: VersionVector | None = None) -> None:
        """Remove an annotation: the versions `context` covers (an `AnnotationView.context`:
        as shown, siblings included), or as held now. A version written after stays."""
        self._require("remove_annotation")
        try:
            removed = self._annotation_service().remove(annotation_id, context=context)
        except (ann.AnnotationError, o.OntologyError) as exc:
            raise ActionFailed(str(exc)) from None
        if not removed:
            raise ActionFailed(f"no annotation {annotation_id!r} is held here")

    def _annotation_service(self) -> ann.AnnotationService:
        """The service over the topic as the session writes it (the read model told at once)."""
        topic = WriteThrough(self.store, self._read).topic(o.ANNOTATIONS)
        return ann.AnnotationService(topic, author=self.node_id)

    # -- helpers -----------------------------------------------------------------------------

    def _do(self, write: Callable[[], Any]) -> Any:
        """Run a write, turning bad input into `ActionFailed` (the message names the field)."""
        try:
            return write()
        except (o.OntologyError, odb.ObjectError, KeyError) as exc:
            raise ActionFailed(str(exc).strip("'\"")) from None

    def _peers(self) -> dict[str, PeerView]:
        """The node's peers as last polled, by node id (none without a peer source)."""
        return self._book.peers if self.node is not None else {}

    def _info(self, node: str) -> o.NodeInfo | None:
        return self.read.info(node)

    def _names(self) -> dict[str, str]:
        return {node: name for node, (name, _) in self._announced().items()}

    def _announced(self) -> dict[str, tuple[str, str]]:
        """Name and role of every node as it announced them (its team info, else its
        beacon; this console's own), by node id: never verified."""
        announced = {peer.node_id: (peer.name, peer.role) for peer in self._peers().values()}
        announced.update((node, (i.name, i.role)) for node, i in self.read.team().items())
        announced.setdefault(self.node_id, (self.name, self.role))
        return announced

    def _verified(self, origin: str) -> WriterView | None:
        """The store's verified member writing under `origin`, or None (not verified)."""
        try:
            return self._member(origin)
        except WmdsError:  # a stopped node, an unreachable one: nothing verified here
            return None

    def _member(self, origin: str) -> WriterView | None:
        lookup = getattr(self.store, "writer", None)
        if not callable(lookup):
            return None
        member = lookup(origin)
        if member is None:
            return None
        return WriterView(str(member.id), str(member.name), str(member.role), verified=True)

    def _writer(
        self, origin: str, announced: Mapping[str, tuple[str, str]] | None = None
    ) -> WriterView:
        """The writer under `origin`: the store's verified member, else the name the node
        announced (`announced`, read now if not given; or its id), marked unverified.
        Kept per origin until a name or a role may have changed (a team change, a peer's
        beacon) or a version of that origin arrives (which a member's node accepts only
        once it holds that member's certificate)."""
        cached = self._writers.get(origin)
        if cached is not None:
            return cached
        try:
            found = self._member(origin)
        except WmdsError:  # not verified now, and not kept: the store may say later
            found, keep = None, False
        else:
            keep = True
        if found is None:
            node = writer_id(origin)
            names = self._announced() if announced is None else announced
            name, role = names.get(node, ("", ""))
            found = WriterView(node, name or node, role, verified=False)
        if keep:
            if len(self._writers) >= WRITERS_KEPT:
                self._writers.clear()
            self._writers[origin] = found
        return found

    def _writer_lookup(self) -> Callable[[str], WriterView]:
        """`_writer` for many versions: the announced names read once, if ever needed."""
        announced: dict[str, tuple[str, str]] = {}

        def lookup(origin: str) -> WriterView:
            cached = self._writers.get(origin)
            if cached is not None:
                return cached
            if not announced:
                announced.update(self._announced())
            return self._writer(origin, announced)

        return lookup

    def _holder(self, announced: Mapping[str, tuple[str, str]] | None = None) -> WriterView | None:
        """Who holds command: the writer of the command holder's record when it says held
        (its `holder` is not ""), whatever node id that field names; None when released."""
        seen = self.read.command_holder_seen()
        if seen is None or not seen.value.holder:
            return None
        return self._writer(seen.origin, announced)

    def _read_trust(self) -> TrustView | None:
        """The store's trust mode, or None when it cannot say now (a node not started, an
        attached node out of reach)."""
        store = self.store
        try:
            member = getattr(store, "member", None)
            line = str(getattr(store, "trust", "") or "")
            insecure = bool(getattr(store, "insecure", False))
            team = getattr(store, "team", None)
            if not isinstance(team, str):
                policy = getattr(store, "policy", None)
                team = str(getattr(policy, "team", "") or "")
        except WmdsError:
            return None
        if member is not None and callable(getattr(store, "writer", None)):
            title = f"writers verified: team {team[:8]}" if team else "writers verified"
            return TrustView(True, title, line or title)
        if insecure:
            return TrustView(False, INSECURE_TITLE, line or INSECURE_TITLE, insecure=True)
        return TrustView(False, DEV_TITLE, line or DEV_LINE)

    def _robot_id(self, robot: str | None) -> str:
        """The node id of `robot` (an id or a name; this console's robot if None)."""
        wanted = robot if robot is not None else self.robot
        if not wanted:
            raise ActionFailed("no robot given (start the console with --robot NAME)")
        team = self.read.team()
        if wanted in team:
            return wanted
        matches = [
            node for node, info in team.items()
            if info.role in ROBOT_ROLES and info.name.lower() == wanted.lower()
        ]  # fmt: skip
        if len(matches) == 1:
            return matches[0]
        if matches:
            raise ActionFailed(f"several robots are called {wanted!r}: use a node id")
        raise ActionFailed(f"robot {wanted!r} is not known here (its info has not arrived)")

    def _commanded_robot(self, robot: str | None) -> str:
        target = self._robot_id(robot)
        if self.robot is not None and robot is not None and target != self._robot_id(None):
            raise ActionRefused(f"this console commands {self.robot} only, not {robot}")
        return target

    def _robot_location(self, robot: str | None) -> o.Location | None:
        if robot is None and self.robot is None:
            return None
        try:
            return self.read.location(self._robot_id(robot))
        except (ActionFailed, o.OntologyError):
            return None

    def _robot_view(self, node_id: str, info: o.NodeInfo | None) -> RobotView:
        status = self.read.status_of(node_id)
        command = self.read.command_seen(node_id)
        ack = self.read.ack_of(node_id)
        goal = status.goal if status is not None else None
        return RobotView(
            node_id=node_id,
            name=info.name if info is not None else node_id,
            kind=info.robot_kind if info is not None else "",
            pose=_pose(self.read.location(node_id)),
            mode=status.mode if status is not None else "",
            message=status.message if status is not None else "",
            goal=Pose(goal.x, goal.y) if goal is not None else None,
            goal_poi=goal.poi if goal is not None else "",
            path_progress=status.path_progress if status is not None else 0.0,
            command=self._command_view(command) if command is not None else None,
            ack=AckView(ack.command_id, ack.state, ack.reason, ack.progress) if ack else None,
        )

    def _command_view(self, seen: Seen[o.RobotCommand]) -> CommandView:
        writer = self.writer(seen.origin)
        command = seen.value
        return CommandView(command.id, command.kind, command.poi or "", writer.node_id, writer)

    def _sent(self, robot: str, command: o.RobotCommand) -> CommandView:
        """The command this console just sent `robot`, named by its writer as held."""
        seen = self.read.command_seen(robot)
        if seen is not None and seen.value.id == command.id:
            return self._command_view(seen)
        return CommandView(command.id, command.kind, command.poi or "")  # replaced already

    def _snapshot_times(self) -> dict[str, int]:
        return {shot.snapshot_id: shot.value.taken_ms for shot in self.read.snapshots()}


# -- conversions -------------------------------------------------------------------------------


def _pose(location: o.Location | None) -> Pose | None:
    if location is None:
        return None
    return Pose(location.x, location.y, location.heading, location.source, location.stamp_ms)


def _poi_order(poi_id: str) -> tuple[int, int, str]:
    found = _POI_ID.match(poi_id)
    return (0, int(found.group(1)), poi_id) if found else (1, 0, poi_id)


def _annotation_order(annotation_id: str) -> tuple[int, int, str]:
    found = _ANNOTATION_ID.match(annotation_id)
    return (0, int(found.group(1)), annotation_id) if found else (1, 0, annotation_id)


def _annotation_of(annotation_id: str, value: object) -> ann.Annotation | None:
    """The annotation a stored value holds, None if it is not one. Lenient where the
    ontology is (``text`` may be absent), and its typed ``author`` is never read."""
    if not isinstance(value, dict):
        return None
    try:
        fields = [value[name] for name in ("kind", "x0", "y0", "x1", "y1", "label")]
        return ann.Annotation(annotation_id, *fields, text=value.get("text", ""))
    except (KeyError, TypeError, ann.AnnotationError):
        return None


def _coverage(grid: Any, x: float, y: float) -> float:
    meta = grid.meta
    gx, gy = meta.world_to_grid(x, y)
    r = max(1, round(COVERAGE_RADIUS_M / meta.resolution))
    window = grid.data[max(0, gy - r) : gy + r + 1, max(0, gx - r) : gx + r + 1]
    if window.size == 0:
        return 0.0
    return float((window != -1).sum()) / float(window.size)


def _snapshot_view(shot: Snapshot, writer: Callable[[str], WriterView]) -> SnapshotView:
    """A snapshot named by who stored it (its version's writer), not its typed `robot`."""
    value = shot.value
    taken_by = writer(shot.origin) if shot.origin else None
    return SnapshotView(
        snapshot_id=shot.snapshot_id,
        robot=taken_by.node_id if taken_by is not None else "",
        robot_name=taken_by.name if taken_by is not None else "?",
        pose=Pose(value.x, value.y, value.heading),
        poi=value.poi,
        taken_ms=value.taken_ms,
        width=value.width,
        height=value.height,
        thumbnail=value.thumb,
        taken_by_writer=taken_by,
    )


def _object_view(
    obj: odb.StoredObject, writer: Callable[[str], WriterView], shots: Mapping[str, int]
) -> StoredObject | None:
    """The view of an object: each version named by its writer (`writer` of its dot's
    origin), never by its typed ``edited_by``/``created_by``."""
    writers = [writer(v.dot.node) for v in obj.versions]
    versions = tuple(
        ObjectVersionView(
            dot=str(v.dot),
            author=w.node_id,
            author_name=w.name,
            deleted=v.deleted,
            title=v.value.title if v.value is not None else "",
            notes=v.value.notes if v.value is not None else "",
            hazard=v.value.hazard if v.value is not None else False,
            edited_ms=v.value.edited_ms if v.value is not None else 0,
            error=v.error,
            author_writer=w,
        )
        for v, w in zip(obj.versions, writers, strict=True)
    )
    # the winner's value, or (the winner deleted) the first live version's
    shown = next((i for i, v in enumerate(obj.versions) if v.value is not None), None)
    if shown is None:
        return None
    value = obj.versions[shown].value
    assert value is not None
    edited = writers[shown]
    return StoredObject(
        object_id=obj.object_id,
        title=value.title,
        hazard=value.hazard,
        notes=value.notes,
        notes_excerpt=excerpt(value.notes),
        edited_by=edited.node_id,
        edited_by_name=edited.name,
        edited_ms=value.edited_ms,
        seen_ms=shots.get(value.snapshot, value.edited_ms),
        snapshot_id=value.snapshot,
        x=value.x,
        y=value.y,
        conflict=obj.conflict is not None,
        versions=versions,
        context=obj.context,
        edited_by_writer=edited,
    )
