"""`Gateway`: a member of the team that shows it to TAK and brings TAK in (asyncio).

Out: whenever what TAK is shown may have changed (a change of the topics it maps, watched on
the gateway's own node), it builds a `wm_cot.mapping.WorldView`, maps it to markers and lets
the `wm_cot.outbox.Outbox` decide which events go out now; they go to every link at once
(`wm_cot.transport`). A TAK client that connects is sent the whole picture first.

In: every event a link decodes goes through `wm_cot.intake.Intake` (bounded, validated), and
what it returns is written to the world model as the gateway's own writes: TAK users as members
``tak-*`` with role ``tak`` (info and location), their emergencies as their alerts, their
markers as POI proposals. The team's rules let a gateway write only those
(`wmds.services.rules`); a write refused anyway is counted (``writes_refused``), never fatal.

`resolve_origin` settles, before anything is converted, where the map frame is on the earth:
the team's (``operation /origin``) or the one given, stored for every member.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import TypeVar

from wm_cot.cot import CotEvent
from wm_cot.framing import encode_datagram, encode_stream
from wm_cot.geo import MapOrigin
from wm_cot.intake import (
    Intake,
    Intent,
    TakAlert,
    TakProposal,
    TakProposalGone,
    TakUser,
    TakUserGone,
    user_info,
    user_location,
)
from wm_cot.mapping import WorldView, markers
from wm_cot.outbox import Marker, Outbox
from wmds.aio import Node
from wmds.core.errors import WmdsError
from wmds.services import ontology as o
from wmds.services.world import WorldModel, now_ms, writer_id

log = logging.getLogger("wm_cot")
M = TypeVar("M", bound=o.Schema)

# What TAK is shown comes from these topics (and nothing is sent for the others).
OUT_TOPICS = (o.TEAM, o.POSITIONS, o.ALERTS, o.OPERATION, o.POIS, o.OBJECTS, o.SNAPSHOTS)
TOPICS = frozenset(OUT_TOPICS)  # what the gateway's node stores and relays
REBUILD_GAP_S = 0.1  # changes within this are mapped together
SYNC_WAIT_S = 5.0  # how long to wait for the team's origin at start
MESH_WELCOME_GAP_S = 10.0  # a TAK client new on the mesh is sent the picture, at most this often
MESH_HEARD_MAX = 1024  # uids remembered as heard on the mesh (then forgotten, oldest first)
ORPHAN_GRACE_S = 60.0  # a TAK user written before a restart goes unless heard again by then


class GatewayError(Exception):
    """The gateway cannot start (the message says why and what to do)."""


def origin_text(origin: MapOrigin | o.GeoOrigin) -> str:
    return f"{origin.lat:.7f},{origin.lon:.7f},{origin.heading:g}"


def _same(a: MapOrigin, b: o.GeoOrigin) -> bool:
    return (
        math.isclose(a.lat, b.lat, abs_tol=1e-9)
        and math.isclose(a.lon, b.lon, abs_tol=1e-9)
        and math.isclose(a.heading % 360.0, b.heading, abs_tol=1e-9)
    )


async def resolve_origin(
    node: Node, given: MapOrigin | None, *, wait_s: float = SYNC_WAIT_S
) -> MapOrigin:
    """The map frame's origin on the earth: the team's, once synchronised with a peer (or
    after `wait_s` alone), or `given`, which is then stored for the whole team. Raises
    `GatewayError` when there is none, two concurrent ones, or `given` differs from the team's."""
    world = WorldModel(node)
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and not world.origins():
        peers = node.peers()
        if any(p.sync.get(o.OPERATION) is not None and p.sync[o.OPERATION].caught_up
               for p in peers):  # fmt: skip
            break
        await asyncio.sleep(0.1)
    held = world.origins()
    if len(held) > 1:
        raise GatewayError(
            f"the team holds {len(held)} map origins set concurrently ("
            + "; ".join(origin_text(h) for h in held)
            + "): settle it first, e.g. `wmds put operation /origin"
            ' \'{"lat": ..., "lon": ..., "heading": ...}\'` from the commander\'s node'
        )
    if held:
        team = held[0]
        if given is not None and not _same(given, team):
            raise GatewayError(
                f"--origin {origin_text(given)} is not the team's map origin"
                f" ({origin_text(team)}): leave --origin out to use the team's"
            )
        return MapOrigin(team.lat, team.lon, team.heading)
    if given is None:
        raise GatewayError(
            "the team has no map origin on the earth yet: give --origin LAT,LON[,HEADING]"
            " (where the map's 0,0 is, in decimal degrees; HEADING the bearing of the map's +y)"
        )
    world.set_origin(given.lat, given.lon, given.heading % 360.0)
    return given


Send = Callable[[bytes], object]  # a link's send: queue these bytes


class Gateway:
    """``gateway = Gateway(node, origin, team)``; then each link's send in `streams` (TCP) or
    `datagrams` (the mesh), its callback `received`, its `welcome` on connection; then
    ``await gateway.run(stop)``."""

    def __init__(
        self, node: Node, origin: MapOrigin, team: str, *, proto: str = "xml",
        rebuild_gap_s: float = REBUILD_GAP_S,
    ) -> None:  # fmt: skip
        self.node = node
        self.world = WorldModel(node)
        self.origin = origin
        self.team = team
        self.proto = proto
        self.rebuild_gap_s = rebuild_gap_s
        self.outbox = Outbox()
        self.intake = Intake(team, origin)
        self.counters: Counter[str] = Counter()
        self.streams: list[Send] = []  # each TCP link's broadcast
        self.datagrams: list[Send] = []  # the mesh's send
        self.markers: list[Marker] = []
        self._view: dict[str, object] = {}
        self._dirty: set[str] = set(OUT_TOPICS)
        self._wake = asyncio.Event()
        self._published = float("-inf")
        self._orphans: dict[str, float] = {}  # TAK users of an earlier run -> when they go
        self._mesh_heard: dict[str, None] = {}  # uids heard on the mesh, oldest first
        self._mesh_welcomed = float("-inf")
        self._mesh_welcome_due = False

    # -- out ---------------------------------------------------------------------------------

    def welcome(self, send: Send) -> None:
        """What a link that just connected must see at once: every marker as it stands."""
        now = time.time()
        for marker in self.markers:
            send(encode_stream(marker.event(now), self.proto))

    def publish(self, now: float) -> list[CotEvent]:
        """Map the world model now and send what the outbox lets out."""
        self.markers = markers(self.team, self._world_view(), self.origin)
        events = self.outbox.update(self.markers, now)
        for event in events:  # encoded once per kind of link there is
            if self.streams:
                data = encode_stream(event, self.proto)
                for stream in self.streams:
                    stream(data)
            if self.datagrams:
                data = encode_datagram(event, self.proto)
                for datagram in self.datagrams:
                    datagram(data)
        self.counters["events_sent"] += len(events)
        self._published = time.monotonic()
        return events

    def _world_view(self) -> WorldView:
        dirty, self._dirty = self._dirty, set()
        world = self.world
        view = self._view
        if o.TEAM in dirty:
            view["members"] = world.team()
        if o.POSITIONS in dirty:
            view["locations"] = world.locations()
        if o.ALERTS in dirty:
            view["alerts"] = world.alerts(active_only=False)
        if o.POIS in dirty:
            view["pois"] = world.pois()
        if o.OBJECTS in dirty:
            view["objects"] = self._all(o.OBJECTS, o.OBJECTS_PREFIX, o.ObjectOfInterest)
        if o.SNAPSHOTS in dirty:
            view["snapshots"] = self._all(o.SNAPSHOTS, o.SNAPSHOTS_PREFIX, o.SnapshotValue)
        if o.OPERATION in dirty:
            state = world.operation()
            view["running"] = None if state is None else state.running
            self._follow_origin()
        return WorldView(**view)  # type: ignore[arg-type]

    def _all(self, topic: str, prefix: str, model: type[M]) -> dict[str, M]:
        found: dict[str, M] = {}
        for key in self.world.keys(topic, prefix):
            try:
                value = self.world.read(topic, key, model)
            except o.OntologyError:
                continue  # a raw client's value outside the ontology: not shown
            if value is not None:
                found[o.key_param(topic, key, "id")] = value
        return found

    def _follow_origin(self) -> None:
        """A commander who moves the origin moves every marker (and what comes in)."""
        held = self.world.origins()
        if len(held) > 1:
            self.counters["origin_conflicts"] += 1
            log.warning("the team holds %d map origins (a conflict): keeping %s",
                        len(held), origin_text(self.origin))  # fmt: skip
            return
        if held and not _same(self.origin, held[0]):
            self.origin = MapOrigin(held[0].lat, held[0].lon, held[0].heading)
            self.intake.origin = self.origin
            log.warning("the team's map origin is now %s", origin_text(self.origin))
            self._dirty.update(OUT_TOPICS)

    # -- in ----------------------------------------------------------------------------------

    def received(self, event: CotEvent, source: str) -> None:
        """An event a link decoded (its callback)."""
        self.counters[f"events_from_{source}"] += 1
        if source == "mesh":
            self._heard_on_mesh(event.uid)
        self.apply(self.intake.receive(event, time.time()))

    def _heard_on_mesh(self, uid: str) -> None:
        """A TAK client new on the mesh has missed what was sent before it came: the picture
        is sent again on the mesh (a TCP client gets it when it connects, `welcome`)."""
        if uid in self._mesh_heard or self.intake.is_echo(uid):
            return
        self._mesh_heard[uid] = None
        if len(self._mesh_heard) > MESH_HEARD_MAX:
            del self._mesh_heard[next(iter(self._mesh_heard))]
        self._mesh_welcome_due = True
        self._wake.set()

    def _welcome_mesh(self) -> None:
        if not self._mesh_welcome_due or not self.datagrams:
            return
        if time.monotonic() - self._mesh_welcomed < MESH_WELCOME_GAP_S:
            return
        self._mesh_welcome_due = False
        self._mesh_welcomed = time.monotonic()
        now = time.time()
        for marker in self.markers:
            data = encode_datagram(marker.event(now), self.proto)
            for datagram in self.datagrams:
                datagram(data)
        self.counters["mesh_welcomes"] += 1

    def apply(self, intents: Iterable[Intent]) -> None:
        for intent in intents:
            try:
                self._apply(intent)
            except (WmdsError, o.OntologyError, KeyError, ValueError) as exc:
                self.counters["writes_refused"] += 1
                log.warning("not written (%s): %s", type(intent).__name__, exc)
            else:
                self.counters["writes"] += 1

    def _apply(self, intent: Intent) -> None:
        world = self.world
        match intent:
            case TakUser():
                info = user_info(intent)
                key = o.info_key(intent.node_id)
                if world.read(o.TEAM, key, o.NodeInfo) != info:
                    world.put(o.TEAM, key, info, world.context(o.TEAM, key))
                location = user_location(intent, now_ms())
                world.put(o.POSITIONS, o.location_key(intent.node_id), location)
            case TakUserGone():
                for topic, key in ((o.POSITIONS, o.location_key(intent.node_id)),
                                   (o.TEAM, o.info_key(intent.node_id))):  # fmt: skip
                    if world.get(topic, key) is not None:
                        world.delete(topic, key, world.context(topic, key))
            case TakAlert():
                key = o.alert_key(intent.node_id)
                held = world.read(o.ALERTS, key, o.Alert)
                alert = o.Alert(active=intent.active, reason=intent.reason)
                if held != alert and (intent.active or (held is not None and held.active)):
                    world.put(o.ALERTS, key, alert, world.context(o.ALERTS, key))
            case TakProposal():
                key = o.proposal_key(intent.proposal_id)
                if world.read(o.POIS, key, o.PoiProposal) != intent.proposal:
                    world.propose_poi(intent.proposal_id, intent.proposal)
            case TakProposalGone():
                key = o.proposal_key(intent.proposal_id)
                if world.get(o.POIS, key) is not None:
                    world.dismiss_proposal(intent.proposal_id)

    # -- TAK users of an earlier run ---------------------------------------------------------

    def adopt_orphans(self, now: float) -> None:
        """The TAK users this gateway wrote before it restarted: the intake no longer knows
        them, so they would stay forever. Each goes after `ORPHAN_GRACE_S` unless heard again."""
        for node_id, info in self.world.team().items():
            if info.role != "tak" or not node_id.startswith(o.TAK_PREFIX):
                continue
            seen = self.world.read_seen(o.TEAM, o.info_key(node_id), o.NodeInfo)
            if seen is not None and writer_id(seen.origin) == self.node.node_id:
                self._orphans[node_id] = now + ORPHAN_GRACE_S

    def _expire_orphans(self, now: float) -> None:
        for node_id, when in list(self._orphans.items()):
            if self.intake.holds_user(node_id):
                del self._orphans[node_id]
            elif when <= now:
                del self._orphans[node_id]
                self.counters["orphans_removed"] += 1
                self.apply([TakUserGone(node_id)])

    # -- the loop ----------------------------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        """Publish and expire until `stop` is set."""
        self.adopt_orphans(time.time())
        watches = [self.node.topic(topic).watch("/") for topic in OUT_TOPICS]
        pumps = [
            asyncio.create_task(self._watch(topic, watch))
            for topic, watch in zip(OUT_TOPICS, watches, strict=True)
        ]
        stopping = asyncio.create_task(stop.wait())
        try:
            while not stop.is_set():
                now = time.time()
                self.apply(self.intake.expire(now))
                self._expire_orphans(now)
                self._welcome_mesh()
                if self._dirty or self._due(now) <= now:
                    wait = self._published + self.rebuild_gap_s - time.monotonic()
                    if wait > 0:
                        await asyncio.sleep(wait)
                    self.publish(time.time())
                    continue
                self._wake.clear()
                timeout = max(0.01, min(self._due(now), self._expire_due(now)) - now)
                if self._mesh_welcome_due:  # held back by the gap
                    timeout = min(timeout, MESH_WELCOME_GAP_S)
                woken = asyncio.create_task(self._wake.wait())
                await asyncio.wait({woken, stopping}, timeout=min(timeout, 1.0),
                                   return_when=asyncio.FIRST_COMPLETED)  # fmt: skip
                woken.cancel()
        finally:
            stopping.cancel()
            for watch in watches:
                watch.close()
            for pump in pumps:
                pump.cancel()
            for pump in pumps:
                with contextlib.suppress(asyncio.CancelledError):
                    await pump

    def _due(self, now: float) -> float:
        due = self.outbox.due(now)
        return math.inf if due is None else due

    def _expire_due(self, now: float) -> float:
        due = self.intake.due()
        orphans = min(self._orphans.values(), default=math.inf)
        return min(orphans, math.inf if due is None else due)

    async def _watch(self, topic: str, watch: object) -> None:
        async for _change in watch:  # type: ignore[attr-defined]
            self._dirty.add(topic)
            self._wake.set()
