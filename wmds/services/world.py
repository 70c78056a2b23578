"""`WorldModel`: validated, typed access to a node's local store under the team ontology.

Every write goes through `wmds.services.ontology.check` first, so nothing outside the ontology
reaches the network. Typed helpers cover the small topics (team, positions, alerts, operation,
POIs, commands, teleop); the Object Database, snapshots and the grid have their own services,
built on this one. All reads and writes are local (see `wmds.services.store`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from pydantic import BaseModel

from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.core.record import Entry, Record
from wmds.services import ontology as o
from wmds.services.store import ChangeStream, TopicStore, WorldStore

M = TypeVar("M", bound=o.Schema)
T = TypeVar("T")
log = logging.getLogger("wmds.services")


def now_ms() -> int:
    """This node's wall clock in ms: stamps for display, never used for ordering."""
    return time.time_ns() // 1_000_000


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

    def put(self, topic: str, key: str, value: Value | BaseModel) -> Record:
        """Validate `value` against the ontology (`OntologyError` if bad), then write it."""
        if isinstance(value, BaseModel):
            value = o.to_value(value)
        o.check(topic, key, value)
        return self.store.topic(topic).put(key, value)

    def delete(self, topic: str, key: str) -> Record | None:
        o.match(topic, key)
        return self.store.topic(topic).delete(key)

    def get(self, topic: str, key: str) -> Entry | None:
        return self.store.topic(topic).get(key)

    def keys(self, topic: str, prefix: str = "/") -> list[str]:
        return self.store.topic(topic).keys(prefix)

    def watch(self, topic: str, prefix: str = "/") -> ChangeStream:
        return self.store.topic(topic).watch(prefix)

    def read(self, topic: str, key: str, model: type[M]) -> M | None:
        """The winner's value as `model`; None when nothing (or a tombstone) is held."""
        entry = self.get(topic, key)
        if entry is None or entry.value is None:
            return None
        return _as(model, o.parse(topic, key, entry.value))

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

    def _write(self, model: type[M], topic: str, key: str, **fields: Any) -> M:
        """Build a `model` value from `fields` (`OntologyError` if bad) and write it."""
        value = o.build(model, topic, key, **fields)
        self.store.topic(topic).put(key, o.to_value(value))
        return value

    def _listed(self, topic: str, key: str, model: type[M]) -> M | None:
        """`read` for listings: a value outside the ontology (a raw client's) is skipped."""
        try:
            return self.read(topic, key, model)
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

    def clear_alert(self, node: str | None = None) -> o.Alert:
        """Clear a node's alert (this node's by default); supersedes every sibling held."""
        return self._write(
            o.Alert, o.ALERTS, o.alert_key(node or self.node_id),
            active=False, reason="", set_by=self.node_id,
        )  # fmt: skip

    def alert(self, node: str) -> o.Alert | None:
        """A node's alert. Siblings merge conservatively: if any is active, the alert is (the
        first active sibling is returned), so a concurrent set and clear leaves it raised."""
        versions = self.read_all(o.ALERTS, o.alert_key(node), o.Alert)
        active = [alert for alert in versions if alert.active]
        if active:
            return active[0]
        return versions[0] if versions else None

    def alerts(self, *, active_only: bool = True) -> dict[str, o.Alert]:
        found = {}
        for key in self.keys(o.ALERTS, o.NODES_PREFIX):
            node = o.key_param(o.ALERTS, key, "node")
            try:
                alert = self.alert(node)
            except o.OntologyError as exc:
                log.warning("skipping %s %s: %s", o.ALERTS, key, exc)
                continue
            if alert is not None and (alert.active or not active_only):
                found[node] = alert
        return found

    def clear_all_alerts(self) -> list[str]:
        """Clear every active alert (the commander's action); returns the nodes cleared."""
        cleared = sorted(self.alerts())
        for node in cleared:
            self.clear_alert(node)
        return cleared

    # -- operation -------------------------------------------------------------------------

    def set_operation(self, running: bool) -> o.OperationState:
        return self._write(
            o.OperationState, o.OPERATION, o.STATE_KEY, running=running, changed_by=self.node_id
        )

    def operation(self) -> o.OperationState | None:
        return self.read(o.OPERATION, o.STATE_KEY, o.OperationState)

    @property
    def running(self) -> bool:
        state = self.operation()
        return state is not None and state.running

    def assume_command(self, name: str | None = None) -> o.CommandHolder:
        return self._write(
            o.CommandHolder, o.OPERATION, o.COMMAND_KEY,
            holder=self.node_id, holder_name=self.store.name if name is None else name,
        )  # fmt: skip

    def release_command(self) -> o.CommandHolder:
        return self._write(o.CommandHolder, o.OPERATION, o.COMMAND_KEY, holder="", holder_name="")

    def command_holder(self) -> o.CommandHolder | None:
        return self.read(o.OPERATION, o.COMMAND_KEY, o.CommandHolder)

    # -- pois ------------------------------------------------------------------------------

    def add_poi(
        self, x: float, y: float, label: str, *, poi_id: str | None = None
    ) -> tuple[str, o.Poi]:
        poi_id = poi_id or o.new_id("poi")
        poi = self._write(
            o.Poi, o.POIS, o.poi_key(poi_id),
            x=x, y=y, label=label, designated_by=self.node_id, status="open",
        )  # fmt: skip
        return poi_id, poi

    def poi(self, poi_id: str) -> o.Poi | None:
        return self.read(o.POIS, o.poi_key(poi_id), o.Poi)

    def set_poi_status(self, poi_id: str, status: o.PoiStatus) -> o.Poi:
        poi = self.poi(poi_id)
        if poi is None:
            raise KeyError(f"no POI {poi_id!r} is held here")
        poi = poi.model_copy(update={"status": status})
        self.put(o.POIS, o.poi_key(poi_id), poi)
        return poi

    def remove_poi(self, poi_id: str) -> o.Poi:
        """Mark a POI removed (kept as a record, so a concurrent edit shows as a conflict)."""
        return self.set_poi_status(poi_id, "removed")

    def pois(self, *, include_removed: bool = False) -> dict[str, o.Poi]:
        found = {}
        for key in self.keys(o.POIS, o.POIS_PREFIX):
            poi = self._listed(o.POIS, key, o.Poi)
            if poi is not None and (include_removed or poi.status != "removed"):
                found[o.key_param(o.POIS, key, "id")] = poi
        return found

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
        """Drive `robot`: the velocity replaces the previous one; `seq` counts up."""
        previous = self.velocity(robot)
        seq = 0 if previous is None else previous.seq + 1
        return self._write(
            o.Velocity, o.TELEOP, o.velocity_key(robot),
            linear=linear, angular=angular, issued_by=self.node_id, seq=seq,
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
