"""What TAK is shown of the world model: types, uids, callsigns, and positions that come back
to the map frame within a centimetre through the XML a TAK client reads; alerts, objects,
snapshots, the operation state, and the bounds of what TAK takes."""

from __future__ import annotations

import math

import pytest

from wm_cot.cot import MAX_CALLSIGN, MAX_EVENT_BYTES, MAX_REMARKS, encode_xml, parse_xml
from wm_cot.geo import MapOrigin, to_geo, to_map
from wm_cot.mapping import (
    ALERT_TYPE,
    HAZARD_TYPE,
    OBJECT_TYPE,
    PERSON_TYPE,
    POI_TYPE,
    ROBOT_TYPE,
    SNAPSHOT_TYPE,
    THUMB_INLINE_MAX,
    WorldView,
    course,
    markers,
    member_marker,
    object_marker,
    poi_marker,
    snapshot_marker,
)
from wm_cot.outbox import Outbox
from wmds.services import ontology as o

ORIGIN = MapOrigin(48.137, 11.575, 30.0)


def location(x: float, y: float) -> o.Location:
    return o.Location(x=x, y=y, heading=0.0, source="self-located", stamp_ms=1)


def test_people_and_robots_are_friendly_units_and_equipment() -> None:
    commander = o.NodeInfo(name="commander", role="commander", jaus_id="1.1.1")
    operator = o.NodeInfo(name="operator 1", role="operator", jaus_id="1.3.1")
    mapper = o.NodeInfo(name="mapper", role="robot", robot_kind="mapper", jaus_id="1.2.1")
    cmd = member_marker("t1", "cmdr-01", commander, location(0, 0), ORIGIN)
    op = member_marker("t1", "op-01", operator, location(3, 4), ORIGIN)
    robot = member_marker("t1", "map-01", mapper, location(-12.5, 40.25), ORIGIN)
    assert (cmd.type, cmd.role, cmd.callsign, cmd.uid) == (PERSON_TYPE, "HQ", "commander",
                                                            "wm.t1.node.cmdr-01")  # fmt: skip
    assert (op.type, op.role) == (PERSON_TYPE, "Team Member")
    assert (robot.type, robot.role, robot.callsign) == (ROBOT_TYPE, None, "mapper")
    assert "mapper" in (robot.remarks or "") and "Common World Model" in (robot.remarks or "")
    assert (cmd.lat, cmd.lon) == pytest.approx((ORIGIN.lat, ORIGIN.lon))


@pytest.mark.parametrize(("x", "y"), [(0.0, 0.0), (12.5, -40.25), (-850.0, 1200.0)])
def test_a_poi_reaches_tak_where_it_is_on_the_map(x: float, y: float) -> None:
    marker = poi_marker("t1", "p-7", o.Poi(x=x, y=y, label="door"), ORIGIN)
    assert marker is not None
    (event,) = Outbox().update([marker], 1000.0)
    back = parse_xml(encode_xml(event))  # what a TAK client reads (7 decimals: about 1 cm)
    assert (back.uid, back.type, back.callsign) == ("wm.t1.poi.p-7", POI_TYPE, "door")
    bx, by = to_map(ORIGIN, back.lat, back.lon)
    assert math.hypot(bx - x, by - y) < 0.02


def test_a_poi_without_label_or_removed() -> None:
    unlabelled = poi_marker("t1", "p-8", o.Poi(x=1, y=2, label=""), ORIGIN)
    assert unlabelled is not None and unlabelled.callsign == "POI"
    removed = o.Poi(x=1, y=2, label="door", status="removed")
    assert poi_marker("t1", "p-9", removed, ORIGIN) is None


JPEG = b"\xff\xd8\xff" + b"\x00" * 997
OPERATOR = o.NodeInfo(name="operator 1", role="operator", jaus_id="1.3.1")
TAK_USER = o.NodeInfo(name="BRAVO", role="tak", jaus_id="0.0.0")


def snapshot(thumb: bytes = JPEG) -> o.SnapshotValue:
    return o.SnapshotValue(robot="map-01", jpeg=JPEG, thumb=thumb, width=640, height=480,
                           x=5.0, y=6.0, heading=math.pi / 2, poi="p-1", taken_ms=1)  # fmt: skip


def view(**fields: object) -> WorldView:
    empty: dict[str, object] = dict(members={}, locations={}, alerts={}, pois={}, objects={},
                                    snapshots={}, running=None)  # fmt: skip
    return WorldView(**{**empty, **fields})  # type: ignore[arg-type]


def test_the_whole_view_is_marked_and_tak_users_are_not_sent_back() -> None:
    world = view(
        members={"op-01": OPERATOR, "tak-0123456789ab": TAK_USER},
        locations={"op-01": location(3, 4), "tak-0123456789ab": location(9, 9)},
        alerts={"op-01": o.Alert(active=True, reason="man down"),
                "tak-0123456789ab": o.Alert(active=True, reason="911 Alert (TAK)")},
        pois={"p-1": o.Poi(x=1, y=2, label="door")},
        objects={"o-1": o.ObjectOfInterest(title="gas leak", notes="smells", hazard=True, x=7.0,
                                           y=8.0, edited_ms=1),
                 "o-2": o.ObjectOfInterest(title="crate", x=1.0, y=1.0, edited_ms=1),
                 "o-3": o.ObjectOfInterest(title="somewhere", edited_ms=1)},
        snapshots={"s-1": snapshot()},
        running=True,
    )  # fmt: skip
    found = {marker.uid: marker for marker in markers("t1", world, ORIGIN)}
    assert sorted(found) == ["wm.t1.alert.op-01", "wm.t1.node.op-01", "wm.t1.object.o-1",
                             "wm.t1.object.o-2", "wm.t1.poi.p-1",
                             "wm.t1.snapshot.s-1"]  # fmt: skip
    alert = found["wm.t1.alert.op-01"]
    assert (alert.type, alert.emergency, alert.callsign, alert.link) == (
        ALERT_TYPE, "911 Alert", "operator 1", "wm.t1.node.op-01")  # fmt: skip
    assert "man down" in (alert.remarks or "")
    assert (alert.lat, alert.lon) == (found["wm.t1.node.op-01"].lat, found["wm.t1.node.op-01"].lon)
    hazard, crate = found["wm.t1.object.o-1"], found["wm.t1.object.o-2"]
    assert (hazard.type, hazard.callsign, crate.type) == (HAZARD_TYPE, "gas leak", OBJECT_TYPE)
    assert "smells" in (hazard.remarks or "")
    shot = found["wm.t1.snapshot.s-1"]
    assert (shot.type, shot.image, shot.callsign) == (SNAPSHOT_TYPE, JPEG, "map-01 snapshot")
    assert all("operation running; Common World Model" in (m.remarks or "") for m in found.values())


def test_operation_state_is_said_only_once_set() -> None:
    member = {"members": {"op-01": OPERATOR}, "locations": {"op-01": location(0, 0)}}
    (stopped,) = markers("t1", view(**member, running=False), ORIGIN)
    (unset,) = markers("t1", view(**member), ORIGIN)
    assert (stopped.remarks or "").endswith("operation stopped; Common World Model")
    assert "operation" not in (unset.remarks or "").removeprefix("operator")


def test_an_alert_without_position_or_cleared_is_no_marker() -> None:
    alerts = {"op-01": o.Alert(active=True, reason="lost")}
    assert markers("t1", view(members={"op-01": OPERATOR}, alerts=alerts), ORIGIN) == []
    cleared = {"op-01": o.Alert(active=False, reason="lost")}
    member = {"members": {"op-01": OPERATOR}, "locations": {"op-01": location(0, 0)}}
    assert [m.type for m in markers("t1", view(**member, alerts=cleared), ORIGIN)] == [PERSON_TYPE]


def test_long_texts_stay_within_what_tak_takes_and_the_xml_stays_small() -> None:
    thing = o.ObjectOfInterest(title="t" * 200, notes="n\x01" * 2000, x=1.0, y=1.0, edited_ms=1)
    marker = object_marker("t1", "o-1", thing, ORIGIN, running=True)
    assert marker is not None
    assert len(marker.callsign or "") == MAX_CALLSIGN and len(marker.remarks or "") == MAX_REMARKS
    back = parse_xml(encode_xml(marker.event(0.0)))  # TAK's bounds are ours
    assert back.remarks == marker.remarks and back.callsign == marker.callsign


def test_a_thumbnail_is_carried_when_the_event_stays_well_under_the_limit() -> None:
    small = snapshot_marker("t1", "s-1", snapshot(b"\xff\xd8\xff" + bytes(THUMB_INLINE_MAX - 3)),
                            "mapper", ORIGIN)  # fmt: skip
    large = snapshot_marker("t1", "s-2", snapshot(b"\xff\xd8\xff" + bytes(THUMB_INLINE_MAX)),
                            "mapper", ORIGIN)  # fmt: skip
    assert small.image is not None and large.image is None
    assert "thumbnail not sent" in (large.remarks or "")
    data = encode_xml(small.event(0.0))
    assert len(data) < 0.75 * MAX_EVENT_BYTES
    assert parse_xml(data).image == small.image


@pytest.mark.parametrize("heading", [0.0, 0.5, math.pi / 2, -2.0, math.pi])
def test_course_is_the_heading_in_degrees_true(heading: float) -> None:
    degrees = course(ORIGIN, heading)
    assert 0.0 <= degrees < 360.0
    # the map direction of the heading, turned onto the earth, has that bearing
    north_east = to_geo(ORIGIN, 100 * math.cos(heading), 100 * math.sin(heading))
    bearing = math.degrees(math.atan2(
        math.radians(north_east[1] - ORIGIN.lon) * math.cos(math.radians(ORIGIN.lat)),
        math.radians(north_east[0] - ORIGIN.lat))) % 360.0  # fmt: skip
    assert min(abs(bearing - degrees), 360 - abs(bearing - degrees)) < 0.5
