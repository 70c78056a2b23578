"""What TAK is shown of members and POIs: types, uids, callsigns, and positions that come back
to the map frame within a centimetre through the XML a TAK client reads."""

from __future__ import annotations

import math

import pytest

from wm_cot.cot import encode_xml, parse_xml
from wm_cot.geo import MapOrigin, to_map
from wm_cot.mapping import (
    PERSON_TYPE,
    POI_TYPE,
    ROBOT_TYPE,
    member_marker,
    poi_marker,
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
