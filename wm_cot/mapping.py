"""What TAK is shown of the world model (sans-IO): `markers` turns a `WorldView` (a snapshot of
what the gateway's node holds) into the `Marker`s the outbox sends.

- a person (commander, operator, analyst) is a friendly ground unit, ``a-f-G-U-C``, with its
  name as callsign and a group role (the commander ``HQ``, the others ``Team Member``); a
  robot (or simulated one) is friendly ground equipment, ``a-f-G-E-V``; both carry their
  heading as the track's course; stale after `MEMBER_STALE_S`. TAK users (role ``tak``) are
  not sent back to TAK, whose own they are, nor gateways (no unit on the ground);
- a POI (not removed) is a spot marker, ``b-m-p-s-m``, its label as callsign;
- an active alert is ATAK's "911 Alert" (``b-a-o-tbl``, ``<emergency type="911 Alert">``) at
  its member's position, linked to the member's marker; cleared or gone, the outbox sends its
  cancel (``b-a-o-can``) and then its delete;
- an object of interest with a position is a hostile ground point, ``a-h-G``, when it is a
  hazard (TAK draws it red: keep away), an unknown one, ``a-u-G``, when not;
- a snapshot is a Quick Pic, ``b-i-x-i`` (ATAK's image marker), at the pose it was taken at,
  carrying its thumbnail when it is at most `THUMB_INLINE_MAX` bytes (base64 in the detail:
  the event stays well under `cot.MAX_EVENT_BYTES`); a larger thumbnail is left out.

uids are stable per entity and team: ``wm.<team>.<kind>.<id>`` (kinds ``node``, ``poi``,
``alert``, ``object``, ``snapshot``). Every remark says whether the operation runs (when the
team has set it) and ends with "Common World Model", so TAK users see where a marker came from;
remarks are bounded to `cot.MAX_REMARKS`, callsigns to `cot.MAX_CALLSIGN`.

CoT types as ATAK uses them: the emergency types, the ``<uid>-9-1-1`` alert linked to its
sender and its cancel in ATAK's EmergencyManager and TAK packet SDKs (meshtastic TAKPacket-SDK
``CotXmlParser``: ``b-a-o-tbl`` 911, ``b-a-o-can`` cancel, ``b-i-x-i`` Quick-Pic image marker);
see docs/cot.md.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

from wm_cot.cot import MAX_CALLSIGN, MAX_REMARKS
from wm_cot.geo import MapOrigin, to_geo
from wm_cot.outbox import Marker
from wmds.services import ontology as o

MEMBER_STALE_S = 60.0  # members move: TAK drops one that stops reporting within a minute
POI_STALE_S = 600.0  # stored, refreshed while they exist
ALERT_STALE_S = 120.0  # refreshed every minute while active: an alarm not lost for long
OBJECT_STALE_S = 600.0
SNAPSHOT_STALE_S = 1800.0  # a thumbnail is large: refreshed every quarter of an hour
PERSON_TYPE = "a-f-G-U-C"
ROBOT_TYPE = "a-f-G-E-V"
POI_TYPE = "b-m-p-s-m"
ALERT_TYPE = "b-a-o-tbl"
ALERT_EMERGENCY = "911 Alert"
HAZARD_TYPE = "a-h-G"
OBJECT_TYPE = "a-u-G"
SNAPSHOT_TYPE = "b-i-x-i"
THUMB_INLINE_MAX = 32 * 1024  # bytes: 43 KiB of base64, under 2/3 of an event's limit
FROM_CWM = "Common World Model"
NOT_SENT = frozenset({"tak", "gateway"})
_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")  # XML 1.0 has no place for them


@dataclass(frozen=True)
class WorldView:
    """A plain snapshot of the world model the gateway builds from its node."""

    members: Mapping[str, o.NodeInfo]  # node id -> team /nodes/N/info
    locations: Mapping[str, o.Location]  # node id -> positions /nodes/N/location
    alerts: Mapping[str, o.Alert]  # node id -> alerts /nodes/N/alert (active or not)
    pois: Mapping[str, o.Poi]
    objects: Mapping[str, o.ObjectOfInterest]
    snapshots: Mapping[str, o.SnapshotValue]
    running: bool | None  # operation /state; None: never set


def markers(team: str, view: WorldView, origin: MapOrigin) -> list[Marker]:
    """Every marker TAK is shown of `view` now (the outbox sends what changed)."""
    found: list[Marker] = []
    for node_id, info in sorted(view.members.items()):
        location = view.locations.get(node_id)
        if location is not None and info.role not in NOT_SENT:
            found.append(member_marker(team, node_id, info, location, origin, view.running))
    for node_id, alert in sorted(view.alerts.items()):
        marker = alert_marker(team, node_id, alert, view.members.get(node_id),
                              view.locations.get(node_id), origin, view.running)  # fmt: skip
        if marker is not None:
            found.append(marker)
    for poi_id, poi in sorted(view.pois.items()):
        marker = poi_marker(team, poi_id, poi, origin, view.running)
        if marker is not None:
            found.append(marker)
    for object_id, thing in sorted(view.objects.items()):
        marker = object_marker(team, object_id, thing, origin, view.running)
        if marker is not None:
            found.append(marker)
    for snapshot_id, snapshot in sorted(view.snapshots.items()):
        robot = view.members.get(snapshot.robot)
        name = robot.name if robot is not None else snapshot.robot
        found.append(snapshot_marker(team, snapshot_id, snapshot, name, origin, view.running))
    return found


def member_marker(
    team: str,
    node_id: str,
    info: o.NodeInfo,
    location: o.Location,
    origin: MapOrigin,
    running: bool | None = None,
) -> Marker:
    """A team member where it is."""
    lat, lon = to_geo(origin, location.x, location.y)
    robot = info.role in ("robot", "sim")
    kind = info.robot_kind or info.role
    return Marker(
        uid=f"wm.{team}.node.{node_id}",
        type=ROBOT_TYPE if robot else PERSON_TYPE,
        lat=lat,
        lon=lon,
        stale_s=MEMBER_STALE_S,
        callsign=callsign(info.name, node_id),
        role=None if robot else ("HQ" if info.role == "commander" else "Team Member"),
        remarks=remarks(f"{kind} ({location.source})", running),
        course=course(origin, location.heading),
    )


def poi_marker(
    team: str, poi_id: str, poi: o.Poi, origin: MapOrigin, running: bool | None = None
) -> Marker | None:
    """A POI's marker; None for a removed one."""
    if poi.status == "removed":
        return None
    lat, lon = to_geo(origin, poi.x, poi.y)
    label = poi.label.strip()
    return Marker(
        uid=f"wm.{team}.poi.{poi_id}",
        type=POI_TYPE,
        lat=lat,
        lon=lon,
        stale_s=POI_STALE_S,
        callsign=callsign(label, "POI"),
        remarks=remarks(f"POI {label or '(no label)'}, {poi.status}", running),
    )


def alert_marker(
    team: str,
    node_id: str,
    alert: o.Alert,
    info: o.NodeInfo | None,
    location: o.Location | None,
    origin: MapOrigin,
    running: bool | None = None,
) -> Marker | None:
    """An active alert as a 911 Alert where its member is; None when it is not active, has no
    position to be shown at, or is a TAK user's (TAK raised it: its own is shown there)."""
    if not alert.active or location is None or (info is not None and info.role in NOT_SENT):
        return None
    lat, lon = to_geo(origin, location.x, location.y)
    name = callsign(info.name if info is not None else "", node_id)
    return Marker(
        uid=f"wm.{team}.alert.{node_id}",
        type=ALERT_TYPE,
        lat=lat,
        lon=lon,
        stale_s=ALERT_STALE_S,
        callsign=name,
        remarks=remarks(f"alert of {name}: {alert.reason.strip() or '(no reason)'}", running),
        link=f"wm.{team}.node.{node_id}",
        emergency=ALERT_EMERGENCY,
    )


def object_marker(
    team: str,
    object_id: str,
    thing: o.ObjectOfInterest,
    origin: MapOrigin,
    running: bool | None = None,
) -> Marker | None:
    """A stored object of interest where it is; None for one without a position."""
    if thing.x is None or thing.y is None:
        return None
    lat, lon = to_geo(origin, thing.x, thing.y)
    what = "hazard" if thing.hazard else "object of interest"
    notes = thing.notes.strip()
    text = f"{what} {thing.title.strip()}" + (f": {notes}" if notes else "")
    return Marker(
        uid=f"wm.{team}.object.{object_id}",
        type=HAZARD_TYPE if thing.hazard else OBJECT_TYPE,
        lat=lat,
        lon=lon,
        stale_s=OBJECT_STALE_S,
        callsign=callsign(thing.title, "object"),
        remarks=remarks(text, running),
    )


def snapshot_marker(
    team: str,
    snapshot_id: str,
    snapshot: o.SnapshotValue,
    robot_name: str,
    origin: MapOrigin,
    running: bool | None = None,
) -> Marker:
    """A snapshot where it was taken, looking where the camera looked, with its thumbnail when
    that is small enough."""
    lat, lon = to_geo(origin, snapshot.x, snapshot.y)
    about = f", of POI {snapshot.poi}" if snapshot.poi else ""
    inline = len(snapshot.thumb) <= THUMB_INLINE_MAX
    size = f"{snapshot.width}x{snapshot.height}"
    text = f"snapshot {snapshot_id} by {robot_name}, {size}{about}"
    return Marker(
        uid=f"wm.{team}.snapshot.{snapshot_id}",
        type=SNAPSHOT_TYPE,
        lat=lat,
        lon=lon,
        stale_s=SNAPSHOT_STALE_S,
        callsign=callsign(f"{robot_name} snapshot", "snapshot"),
        remarks=remarks(text if inline else f"{text}, thumbnail not sent", running),
        course=course(origin, snapshot.heading),
        image=snapshot.thumb if inline else None,
    )


def callsign(text: str, fallback: str) -> str:
    """`text` as a callsign TAK takes (one line, at most `MAX_CALLSIGN`), else `fallback`."""
    line = " ".join(_CONTROL.sub(" ", text).split())[:MAX_CALLSIGN].strip()
    return line or fallback


def remarks(text: str, running: bool | None) -> str:
    """`text`, then the operation state and where it came from, within `MAX_REMARKS`."""
    state = "" if running is None else f"operation {'running' if running else 'stopped'}; "
    tail = f"; {state}{FROM_CWM}"
    body = _CONTROL.sub(" ", text).strip()
    room = MAX_REMARKS - len(tail)
    if len(body) > room:
        body = body[: room - 1].rstrip() + "…"
    return body + tail


def course(origin: MapOrigin, heading: float) -> float:
    """Degrees true (clockwise from north, 0 <= course < 360) of a map-frame heading (radians
    counter-clockwise from +x, which points 90 degrees clockwise of +y's bearing)."""
    degrees = (origin.heading + 90.0 - math.degrees(heading)) % 360.0
    return 0.0 if degrees >= 360.0 else degrees
