"""What TAK is shown of the world model (sans-IO): team members and POIs as `Marker`s.

- a person (commander, operator, analyst) is a friendly ground unit, ``a-f-G-U-C``, with its
  name as callsign and a group role (the commander ``HQ``, the others ``Team Member``); stale
  after `MEMBER_STALE_S`;
- a robot (or simulated one) is friendly ground equipment, ``a-f-G-E-V``; the same stale time;
- a POI is a spot marker, ``b-m-p-s-m``, its label as callsign (``POI`` when it has none),
  its status in the remarks; stale after `POI_STALE_S` (refreshed while it exists); a removed
  POI is no marker (the outbox sends its delete).

uids are stable per entity and team: ``wm.<team>.node.<node id>``, ``wm.<team>.poi.<id>``.
Everything is marked as from the Common World Model in the remarks (TAK users see where it
came from). The mapping of alerts, objects and snapshots comes next (issue 15).
"""

from __future__ import annotations

from wm_cot.geo import MapOrigin, to_geo
from wm_cot.outbox import Marker
from wmds.services import ontology as o

MEMBER_STALE_S = 60.0
POI_STALE_S = 600.0
PERSON_TYPE = "a-f-G-U-C"
ROBOT_TYPE = "a-f-G-E-V"
POI_TYPE = "b-m-p-s-m"
FROM_CWM = "Common World Model"


def member_marker(
    team: str, node_id: str, info: o.NodeInfo, location: o.Location, origin: MapOrigin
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
        callsign=info.name,
        role=None if robot else ("HQ" if info.role == "commander" else "Team Member"),
        remarks=f"{kind} ({location.source}); {FROM_CWM}",
    )


def poi_marker(team: str, poi_id: str, poi: o.Poi, origin: MapOrigin) -> Marker | None:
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
        callsign=label or "POI",
        remarks=f"POI {label or '(no label)'}, {poi.status}; {FROM_CWM}",
    )
