"""`WorldModel`: validated, typed access to a node's local store under the team ontology.

Every write goes through `wmds.services.ontology.check` first, so nothing outside the ontology
reaches the network. Typed helpers cover the small topics (team, positions, alerts, operation,
POIs, commands, teleop); the Object Database, snapshots and the grid have their own services,
built on this one. All reads and writes are local (see `wmds.services.store`).

A helper that changes what it read (a POI's status, clearing an alert, the command holder, the
teleop sequence) writes with the context of that read, or of the caller's (`context=`, the
`Entry.context` of what a person was shown): it supersedes exactly the versions read, and a
version that arrived meanwhile stays as a sibling. Values that depend on nothing read (a
position, a node's info, a robot's status, a new POI, a command) are written blind.
docs/replication.md lists every such write.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from pydantic import BaseModel

from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.core.record import Entry, Record
from wmds.core.vclock import VersionVector
from wmds.security.authority import origin_member
from wmds.services import ontology as o
from wmds.services.store import ChangeStream, TopicStore, WorldStore

M = TypeVar("M", bound=o.Schema)
T = TypeVar("T")
log = logging.getLogger("wmds.services")


def now_ms() -> int:
    """This node's wall clock in ms: stamps for display, never used for ordering."""
    return time.time_ns() // 1_000_000


@dataclass(frozen=True, slots=True)
class Seen(Generic[T]):
    """A value as read, with the context of that read (hand it back to write over it) and
    the origin of the version it is (`origin`, its dot's node: `writer_id` names the member
    who wrote it; "" when not known)."""

    value: T
    context: VersionVector
    origin: str = ""


def writer_id(origin: str) -> str:
    """The node (member) id that writes under dot origin `origin` (`Record.dot.node`): the
    origin itself, or the node id of a later epoch's origin ``<node id>.<epoch>``. Who wrote
    a version is this, never a field of its value (the ontology's `WRITER_FIELDS`)."""
    return origin_member(origin)


class WorldModel:
    """``world = WorldModel(node); world.add_poi(3.0, 4.5, "door")``."""

    def __init__(self, store: WorldStore) -> None:
        self.store = store

    @property
    def node_id(self) -> str:
        return self.store.node_id

    def topic(self, topic: str) -> TopicStore:
        return self.store.topic(topic)

    # -- generic, validated access ---------------------------------------------------------

    def put(
        self, topic: str, key: str, value: Value | BaseModel,
        context: VersionVector | None = None,
    ) -> Record:  # fmt: skip
        """Validate `value` against the ontology (`OntologyError` if bad), then write it,
        superseding what `context` covers (blind without one: every version held)."""
        if isinstance(value, BaseModel):
            value = o.to_value(value)
        o.check(topic, key, value)
        return self.store.topic(topic).put(key, value, context)

    def delete(self, topic: str, key: str, context: VersionVector | None = None) -> Record | None:
        o.match(topic, key)
        return self.store.topic(topic).delete(key, context)

    def context(self, topic: str, key: str) -> VersionVector:
        """The context of a read of `key` now (empty when nothing is held)."""
        entry = self.get(topic, key)
        return entry.context if entry is not None else VersionVector()

    def get(self, topic: str, key: str) -> Entry | None:
        return self.store.topic(topic).get(key)

    def keys(self, topic: str, prefix: str = "/") -> list[str]:
        return self.store.topic(topic).keys(prefix)

    def watch(self, topic: str, prefix: str = "/") -> ChangeStream:
        return self.store.topic(topic).watch(prefix)

    def read(self, topic: str, key: str, model: type[M], entry: Entry | None = None) -> M | None:
        """The winner's value as `model` (of `entry`, when the caller has read it already);
        None when nothing (or a tombstone) is held."""
        if entry is None:
            entry = self.get(topic, key)
        if entry is None or entry.value is None:
            return None
        return _as(model, o.parse(topic, key, entry.value))

    def read_seen(self, topic: str, key: str, model: type[M]) -> Seen[M] | None:
        """`read`, with the context of the read and the origin of the winner (its writer)."""
        entry = self.get(topic, key)
        value = self.read(topic, key, model, entry)
        if entry is None or value is None:
            return None
        return Seen(value, entry.context, entry.winner.dot.node)

    def read_all(self, topic: str, key: str, model: type[M]) -> list[M]:
        """Every live sibling's value as `model`, winner first (one unless in conflict)."""
        entry = self.get(topic, key)
        if entry is None:
            return []
        return [
            _as(model, o.parse(topic, key, version.value))
            for version in entry.versions
            if version.value is not None
        ]

    def _write(
        self, model: type[M], topic: str, key: str, *, context: VersionVector | None = None,
        **fields: Any,
    ) -> M:  # fmt: skip
        """Build a `model` value from `fields` (`OntologyError` if bad) and write it (with
        `context`: superseding what it covers; blind without)."""
        value = o.build(model, topic, key, **fields)
        self.store.topic(topic).put(key, o.to_value(value), context)
        return value

    def _listed(self, topic: str, key: str, model: type[M], entry: Entry | None = None) -> M | None:
        """`read` for listings: a value outside the ontology (a raw client's) is skipped."""
        try:
            return self.read(topic, key, model, entry)
        except o.OntologyError as exc:
            log.warning("skipping %s %s: %s", topic, key, exc)
            return None

    # -- team, positions -------------------------------------------------------------------

    def set_info(
        self, role: o.Role, *, name: str | None = None, robot_kind: o.RobotKind = "",
        jaus_id: str = "1.1.1",
    ) -> o.NodeInfo:  # fmt: skip
        return self._write(
            o.NodeInfo, o.TEAM, o.info_key(self.node_id),
            name=self.store.name if name is None else name, role=role, robot_kind=robot_kind,
            jaus_id=jaus_id,
        )  # fmt: skip

    def info(self, node: str) -> o.NodeInfo | None:
        return self.read(o.TEAM, o.info_key(node), o.NodeInfo)

    def team(self) -> dict[str, o.NodeInfo]:
        """Every node that published its info, by node id."""
        found = {}
        for key in self.keys(o.TEAM, o.NODES_PREFIX):
            info = self._listed(o.TEAM, key, o.NodeInfo)
            if info is not None:
                found[o.key_param(o.TEAM, key, "node")] = info
        return found

    def set_location(
        self, x: float, y: float, heading: float, *, source: o.LocationSource = "self-located",
        node: str | None = None,
    ) -> o.Location:  # fmt: skip
        """Publish a node's location (this node's unless `node` is given: an estimate)."""
        return self._write(
            o.Location, o.POSITIONS, o.location_key(node or self.node_id),
            x=x, y=y, heading=heading, source=source, stamp_ms=now_ms(),
        )  # fmt: skip

    def location(self, node: str) -> o.Location | None:
        return self.read(o.POSITIONS, o.location_key(node), o.Location)

    def locations(self) -> dict[str, o.Location]:
        found = {}
        for key in self.keys(o.POSITIONS, o.NODES_PREFIX):
            location = self._listed(o.POSITIONS, key, o.Location)
            if location is not None:
                found[o.key_param(o.POSITIONS, key, "node")] = location
        return found

    # -- alerts ----------------------------------------------------------------------------

    def start_alert(self, reason: str, *, node: str | None = None) -> o.Alert:
        return self._write(
            o.Alert, o.ALERTS, o.alert_key(node or self.node_id),
            active=True, reason=reason, set_by=self.node_id,
        )  # fmt: skip

    def clear_alert(
        self, node: str | None = None, *, context: VersionVector | None = None
    ) -> o.Alert:
        """Clear a node's alert (this node's by default): the versions `context` covers (the
        alert as shown), or as read now. An alert raised meanwhile stays raised."""
        key = o.alert_key(node or self.node_id)
        return self._write(
            o.Alert, o.ALERTS, key, active=False, reason="", set_by=self.node_id,
            context=self.context(o.ALERTS, key) if context is None else context,
        )  # fmt: skip

    def alert(self, node: str) -> o.Alert | None:
        """A node's alert. Siblings merge conservatively: if any is active, the alert is (the
        first active sibling is returned), so a concurrent set and clear leaves it raised."""
        seen = self._alert_seen(o.alert_key(node))
        return None if seen is None else seen.value

    def _alert_seen(self, key: str) -> Seen[o.Alert] | None:
        entry = self.get(o.ALERTS, key)
        if entry is None:
            return None
        versions = [
            (_as(o.Alert, o.parse(o.ALERTS, key, version.value)), version.dot.node)
            for version in entry.versions
            if version.value is not None
        ]
        active = [(alert, origin) for alert, origin in versions if alert.active]
        if active:
            return Seen(active[0][0], entry.context, active[0][1])
        return Seen(versions[0][0], entry.context, versions[0][1]) if versions else None

    def alerts(self, *, active_only: bool = True) -> dict[str, o.Alert]:
        return {node: seen.value for node, seen in self.alerts_seen(active_only).items()}

    def alerts_seen(self, active_only: bool = True) -> dict[str, Seen[o.Alert]]:
        """`alerts`, each with the context of its read (for `clear_all_alerts(seen=...)`)."""
        found = {}
        for key in self.keys(o.ALERTS, o.NODES_PREFIX):
            node = o.key_param(o.ALERTS, key, "node")
            try:
                seen = self._alert_seen(key)
            except o.OntologyError as exc:
                log.warning("skipping %s %s: %s", o.ALERTS, key, exc)
                continue
            if seen is not None and (seen.value.active or not active_only):
                found[node] = seen
        return found

    def clear_all_alerts(self, seen: Mapping[str, VersionVector] | None = None) -> list[str]:
        """Clear every active alert (the commander's action); returns the nodes cleared.

        `seen` is the context of each node's alert as the commander was shown it: only those
        are cleared, each superseding exactly what was shown (an alert raised after is kept).
        Without it, the alerts active now are cleared, each with the context of its read."""
        if seen is None:
            seen = {node: alert.context for node, alert in self.alerts_seen().items()}
        cleared = sorted(seen)
        for node in cleared:
            self.clear_alert(node, context=seen[node])
        return cleared

    # -- operation -------------------------------------------------------------------------

    def set_operation(
        self, running: bool, *, context: VersionVector | None = None
    ) -> o.OperationState:
        """Start or stop the operation over the state read (`context`, or now)."""
        return self._write(
            o.OperationState, o.OPERATION, o.STATE_KEY, running=running, changed_by=self.node_id,
            context=self.context(o.OPERATION, o.STATE_KEY) if context is None else context,
        )  # fmt: skip

    def operation(self) -> o.OperationState | None:
        return self.read(o.OPERATION, o.STATE_KEY, o.OperationState)

    def operation_seen(self) -> Seen[o.OperationState] | None:
        """The operation state with the origin of its version: who started or stopped it."""
        return self.read_seen(o.OPERATION, o.STATE_KEY, o.OperationState)

    @property
    def running(self) -> bool:
        state = self.operation()
        return state is not None and state.running

    def assume_command(
        self, name: str | None = None, *, context: VersionVector | None = None
    ) -> o.CommandHolder:
        """Take command over the holder as read (`context`, or now): two commanders who
        take it concurrently both show, as siblings, until one releases or takes it again."""
        return self._write(
            o.CommandHolder, o.OPERATION, o.COMMAND_KEY,
            holder=self.node_id, holder_name=self.store.name if name is None else name,
            context=self.context(o.OPERATION, o.COMMAND_KEY) if context is None else context,
        )  # fmt: skip

    def release_command(self, *, context: VersionVector | None = None) -> o.CommandHolder:
        return self._write(
            o.CommandHolder, o.OPERATION, o.COMMAND_KEY, holder="", holder_name="",
            context=self.context(o.OPERATION, o.COMMAND_KEY) if context is None else context,
        )  # fmt: skip

    def command_holder(self) -> o.CommandHolder | None:
        return self.read(o.OPERATION, o.COMMAND_KEY, o.CommandHolder)

    def command_holder_seen(self) -> Seen[o.CommandHolder] | None:
        """The command holder's record with the origin of its version. Command is held when
        `holder` is not "", and whoever holds it is that version's writer (`writer_id` of
        `origin`), not the `holder` it names."""
        return self.read_seen(o.OPERATION, o.COMMAND_KEY, o.CommandHolder)

    # -- pois ------------------------------------------------------------------------------

    def add_poi(
        self, x: float, y: float, label: str, *, poi_id: str | None = None
    ) -> tuple[str, o.Poi]:
        """A new POI (written with the empty context: it supersedes nothing)."""
        poi_id = poi_id or o.new_id("poi")
        poi = self._write(
            o.Poi, o.POIS, o.poi_key(poi_id),
            x=x, y=y, label=label, designated_by=self.node_id, status="open",
            context=VersionVector(),
        )  # fmt: skip
        return poi_id, poi

    def poi(self, poi_id: str) -> o.Poi | None:
        return self.read(o.POIS, o.poi_key(poi_id), o.Poi)

    def set_poi_status(
        self, poi_id: str, status: o.PoiStatus, *, context: VersionVector | None = None
    ) -> o.Poi:
        """Change a POI's status over the versions read (`context`, or now): a concurrent
        edit stays as a sibling."""
        key = o.poi_key(poi_id)
        entry = self.get(o.POIS, key)
        poi = self.read(o.POIS, key, o.Poi, entry)
        if entry is None or poi is None:
            raise KeyError(f"no POI {poi_id!r} is held here")
        poi = poi.model_copy(update={"status": status})
        self.put(o.POIS, key, poi, entry.context if context is None else context)
        return poi

    def remove_poi(self, poi_id: str, *, context: VersionVector | None = None) -> o.Poi:
        """Mark a POI removed (kept as a record, so a concurrent edit shows as a conflict)."""
        return self.set_poi_status(poi_id, "removed", context=context)

    def pois(self, *, include_removed: bool = False) -> dict[str, o.Poi]:
        return {pid: seen.value for pid, seen in self.pois_seen(include_removed).items()}

    def pois_seen(self, include_removed: bool = False) -> dict[str, Seen[o.Poi]]:
        """`pois`, each with the context of its read (for `set_poi_status(context=...)`)."""
        found = {}
        for key in self.keys(o.POIS, o.POIS_PREFIX):
            entry = self.get(o.POIS, key)
            poi = self._listed(o.POIS, key, o.Poi, entry)
            if entry is None or poi is None or (poi.status == "removed" and not include_removed):
                continue
            found[o.key_param(o.POIS, key, "id")] = Seen(poi, entry.context, entry.winner.dot.node)
        return found

    # -- proposals (POIs marked outside the team, e.g. on TAK) --------------------------------

    def propose_poi(self, proposal_id: str, proposal: o.PoiProposal) -> o.PoiProposal:
        """Write (or move) a proposal: a gateway's, over what it holds of it."""
        key = o.proposal_key(proposal_id)
        self.put(o.POIS, key, proposal, self.context(o.POIS, key))
        return proposal

    def proposals_seen(self) -> dict[str, Seen[o.PoiProposal]]:
        """Every proposal held, with the context of its read (to accept or dismiss it)."""
        found = {}
        for key in self.keys(o.POIS, o.PROPOSALS_PREFIX):
            entry = self.get(o.POIS, key)
            proposal = self._listed(o.POIS, key, o.PoiProposal, entry)
            if entry is not None and proposal is not None:
                pid = o.key_param(o.POIS, key, "id")
                found[pid] = Seen(proposal, entry.context, entry.winner.dot.node)
        return found

    def accept_proposal(
        self, proposal_id: str, *, label: str | None = None, context: VersionVector | None = None
    ) -> tuple[str, o.Poi]:
        """The commander's: a proposal becomes a POI (its label, or `label`), and the
        proposal is deleted over the version read (`context`, or now)."""
        key = o.proposal_key(proposal_id)
        entry = self.get(o.POIS, key)
        proposal = self.read(o.POIS, key, o.PoiProposal, entry)
        if entry is None or proposal is None:
            raise KeyError(f"no proposal {proposal_id!r} is held here")
        poi = self.add_poi(proposal.x, proposal.y, proposal.label if label is None else label)
        self.delete(o.POIS, key, entry.context if context is None else context)
        return poi

    def dismiss_proposal(self, proposal_id: str, *, context: VersionVector | None = None) -> None:
        """Delete a proposal over the version read (`context`, or now)."""
        key = o.proposal_key(proposal_id)
        self.delete(o.POIS, key, self.context(o.POIS, key) if context is None else context)

    # -- the map frame on the earth -----------------------------------------------------------

    def set_origin(self, lat: float, lon: float, heading: float = 0.0) -> o.GeoOrigin:
        """Where the map frame's origin is on the earth (written over what is held)."""
        return self._write(
            o.GeoOrigin, o.OPERATION, o.ORIGIN_KEY, lat=lat, lon=lon, heading=heading,
            context=self.context(o.OPERATION, o.ORIGIN_KEY),
        )  # fmt: skip

    def origins(self) -> list[o.GeoOrigin]:
        """The origins held: one, none, or more than one when two were set concurrently
        (siblings: a conflict for people to settle, never resolved silently)."""
        return self.read_all(o.OPERATION, o.ORIGIN_KEY, o.GeoOrigin)

    # -- commands --------------------------------------------------------------------------

    def send_command(
        self, robot: str, kind: o.CommandKind, *, poi: str | None = None,
        x: float | None = None, y: float | None = None, heading: float | None = None,
    ) -> o.RobotCommand:  # fmt: skip
        """Send `robot` a command (it replaces the previous one); returns it with its id."""
        return self._write(
            o.RobotCommand, o.COMMANDS, o.command_key(robot),
            id=o.new_id("cmd"), kind=kind, poi=poi, x=x, y=y, heading=heading,
            issued_by=self.node_id,
        )  # fmt: skip

    def command(self, robot: str) -> o.RobotCommand | None:
        return self.read(o.COMMANDS, o.command_key(robot), o.RobotCommand)

    def command_seen(self, robot: str) -> Seen[o.RobotCommand] | None:
        """A robot's latest command with the origin of its version: who issued it."""
        return self.read_seen(o.COMMANDS, o.command_key(robot), o.RobotCommand)

    def ack(
        self, command_id: str, state: o.AckState, *, reason: str = "", progress: float = 0.0,
        robot: str | None = None,
    ) -> o.CommandAck:  # fmt: skip
        """A robot acknowledges its command (this node is the robot unless `robot` is given)."""
        return self._write(
            o.CommandAck, o.COMMANDS, o.ack_key(robot or self.node_id),
            command_id=command_id, state=state, reason=reason, progress=progress,
        )  # fmt: skip

    def ack_of(self, robot: str) -> o.CommandAck | None:
        return self.read(o.COMMANDS, o.ack_key(robot), o.CommandAck)

    def set_status(
        self, mode: o.RobotMode, *, goal: o.Goal | None = None, path_progress: float = 0.0,
        message: str = "", robot: str | None = None,
    ) -> o.RobotStatus:  # fmt: skip
        return self._write(
            o.RobotStatus, o.COMMANDS, o.status_key(robot or self.node_id),
            mode=mode, goal=goal, path_progress=path_progress, message=message,
        )  # fmt: skip

    def status_of(self, robot: str) -> o.RobotStatus | None:
        return self.read(o.COMMANDS, o.status_key(robot), o.RobotStatus)

    # -- teleop ----------------------------------------------------------------------------

    def teleop(self, robot: str, linear: float, angular: float) -> o.Velocity:
        """Drive `robot`: the velocity replaces the previous one; `seq` counts up (over the
        version read: the write carries that read's context)."""
        key = o.velocity_key(robot)
        entry = self.get(o.TELEOP, key)
        previous = self.read(o.TELEOP, key, o.Velocity, entry)
        seq = 0 if previous is None else previous.seq + 1
        return self._write(
            o.Velocity, o.TELEOP, key,
            linear=linear, angular=angular, issued_by=self.node_id, seq=seq,
            context=entry.context if entry is not None else VersionVector(),
        )  # fmt: skip

    def velocity(self, robot: str) -> o.Velocity | None:
        return self.read(o.TELEOP, o.velocity_key(robot), o.Velocity)


class Changes(Generic[T]):
    """An async iterator over a topic's changes, mapped to what a service reports.

    The watch starts when this is made (not at the first ``anext``), so nothing written after
    is missed; `convert` returns None for changes to skip. ``close()`` (or ``async with``)
    stops it; it ends when the node stops.
    """

    def __init__(self, stream: ChangeStream, convert: Callable[[KeyChanged], T | None]) -> None:
        self._stream = stream
        self._convert = convert

    def __aiter__(self) -> Changes[T]:
        return self

    async def __anext__(self) -> T:
        while True:
            item = self._convert(await anext(self._stream))
            if item is not None:
                return item

    def close(self) -> None:
        self._stream.close()

    async def aclose(self) -> None:
        self._stream.close()

    async def __aenter__(self) -> Changes[T]:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self._stream.close()


def _as(model: type[M], value: Any) -> M:
    if not isinstance(value, model):
        raise o.OntologyError(
            f"expected a {model.__name__}, the key holds a {type(value).__name__}"
        )
    return value
