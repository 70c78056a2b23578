"""CoT events as XML: what we write parses back; what TAK sends that is malformed, hostile or
too large is refused with a reason (`CotError`), never anything else."""

from __future__ import annotations

import base64
import xml.etree.ElementTree as ET
from datetime import UTC, datetime

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wm_cot.cot import (
    MAX_EVENT_BYTES,
    MAX_IMAGE_BYTES,
    CotError,
    CotEvent,
    encode_xml,
    parse_time,
    parse_xml,
    read_detail,
)

T0 = datetime(2026, 12, 18, 4, 20, tzinfo=UTC).timestamp()

PLI = (
    b'<event version="2.0" uid="ANDROID-5f2a" type="a-f-G-U-C" how="m-g"'
    b' time="2026-12-18T04:20:00.000Z" start="2026-12-18T04:20:00.000Z"'
    b' stale="2026-12-18T04:26:00.000Z">'
    b'<point lat="48.1234567" lon="11.7654321" hae="512.0" ce="9.9" le="9999999.0"/>'
    b'<detail><contact callsign="VIPER 1" endpoint="*:-1:stcp"/>'
    b'<__group name="Cyan" role="Team Member"/><takv platform="ATAK-CIV"/>'
    b"<remarks> on the ridge </remarks></detail></event>"
)


def test_a_tak_clients_position_report_is_read() -> None:
    event = parse_xml(PLI)
    assert (event.uid, event.type, event.how) == ("ANDROID-5f2a", "a-f-G-U-C", "m-g")
    assert (event.time, event.start, event.stale) == (T0, T0, T0 + 360)
    assert (event.lat, event.lon, event.hae, event.ce) == (48.1234567, 11.7654321, 512.0, 9.9)
    assert (event.callsign, event.role, event.remarks) == ("VIPER 1", "Team Member", "on the ridge")


texts = st.text(st.characters(min_codepoint=32, max_codepoint=0xD7FF), min_size=1, max_size=40)


@given(
    uid=texts.filter(str.strip),
    lat=st.floats(-90, 90),
    lon=st.floats(-180, 180),
    t=st.floats(0, 4e9).map(lambda s: round(s, 3)),
    callsign=st.none() | texts.filter(str.strip),
    remarks=st.none() | texts.map(str.strip),
)
def test_what_we_write_reads_back(
    uid: str, lat: float, lon: float, t: float, callsign: str | None, remarks: str | None
) -> None:
    event = CotEvent(uid, "b-m-p-s-m", t, t, t + 60, lat, lon, callsign=callsign,
                     role="HQ", remarks=remarks)  # fmt: skip
    back = parse_xml(encode_xml(event))
    assert (back.uid, back.type, back.callsign, back.role) == (uid, "b-m-p-s-m", callsign, "HQ")
    assert back.remarks == remarks
    assert back.time == pytest.approx(t, abs=1e-3) and back.stale == pytest.approx(t + 60, abs=1e-3)
    assert back.lat == pytest.approx(lat, abs=1e-7) and back.lon == pytest.approx(lon, abs=1e-7)


BOMB = (
    b'<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol">'
    b'<!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">]>'
    b"<event>&lol2;</event>"
)


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (b"", "not well-formed"),
        (b"<event", "not well-formed"),
        (b"\xff\xfe<event/>", "not well-formed"),
        (BOMB, "not well-formed"),
        (b"<marker/>", "not <event>"),
        (PLI.replace(b' uid="ANDROID-5f2a"', b""), "has no uid"),
        (PLI.replace(b"a-f-G-U-C", b"a f<G"), "not well-formed"),
        (PLI.replace(b"a-f-G-U-C", b"a f G"), "not a CoT type"),
        (PLI.replace(b'how="m-g"', b'how="made up"'), "not a CoT how"),
        (PLI.replace(b"2026-12-18T04:26:00.000Z", b"tomorrow"), "stale 'tomorrow' is not a CoT"),
        (PLI.replace(b'04:20:00.000Z" start', b'04:20:00.000+02:00" start'), "not a CoT time"),
        (PLI.replace(b'lat="48.1234567"', b'lat="91"'), "off the earth"),
        (PLI.replace(b'lon="11.7654321"', b'lon="nan"'), "not finite"),
        (PLI.replace(b'lat="48.1234567"', b'lat="north"'), "not a number"),
        (
            PLI.replace(
                b'<point lat="48.1234567" lon="11.7654321" hae="512.0" ce="9.9" le="9999999.0"/>',
                b"",
            ),
            "no <point>",
        ),
        (PLI.replace(b"VIPER 1", b"V" * 65), "longer than 64"),
        (PLI.replace(b" on the ridge ", b"x" * 2001), "remarks of 2001"),
        (PLI.replace(b"</detail>", b"<x>" + b"a" * MAX_EVENT_BYTES + b"</x></detail>"), "bytes"),
    ],
)
def test_a_bad_event_is_refused_with_the_reason(data: bytes, says: str) -> None:
    with pytest.raises(CotError, match=says):
        parse_xml(data)


def read_or_refused(data: bytes) -> None:
    """An event within its bounds, or `CotError`: anything else raised fails the test."""
    try:
        event = parse_xml(data)
    except CotError as exc:
        assert str(exc) and "\n" not in str(exc)  # one line, saying why
        return
    assert event.uid.strip() and -90 <= event.lat <= 90 and -180 <= event.lon <= 180


@given(st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_any_bytes_are_an_event_or_refused_never_a_crash(data: bytes) -> None:
    read_or_refused(data)


@given(st.binary(max_size=60))
def test_mangled_events_are_refused_never_a_crash(noise: bytes) -> None:
    for cut in (40, 120, 250):
        read_or_refused(PLI[:cut] + noise + PLI[cut:])


def test_times_are_utc() -> None:
    assert parse_time("2026-12-18T04:20:00Z") == T0
    assert parse_time("2026-12-18T04:20:00.5+00:00") == T0 + 0.5
    with pytest.raises(CotError):
        parse_time("2026-02-30T04:20:00Z")  # the shape of a time, not a date


# -- the details the gateway reads and writes beyond callsign, role and remarks ----------------

JPEG = bytes.fromhex("ffd8ffe000104a46494600010100000100010000ffd9")  # a JPEG's frame, no pixels

ALERT = (  # ATAK's EmergencyManager: a 911 alert, then its cancel
    b'<event version="2.0" uid="ANDROID-5f2a-9-1-1" type="b-a-o-tbl" how="h-g-i-g-o"'
    b' time="2026-12-18T04:20:00.000Z" start="2026-12-18T04:20:00.000Z"'
    b' stale="2026-12-18T04:20:10.000Z"><point lat="48.1" lon="11.7" hae="512.0" ce="9.9"'
    b' le="9999999.0"/><detail><link uid="ANDROID-5f2a" type="a-f-G-U-C" relation="p-p"/>'
    b'<contact callsign="VIPER 1-Alert"/><emergency type="911 Alert">VIPER 1</emergency>'
    b"</detail></event>"
)
MARKER = (  # a marker an ATAK user placed: its producer is in the link
    b'<event version="2.0" uid="9c1e-marker" type="a-h-G" how="h-g-i-g-o"'
    b' time="2026-12-18T04:20:00.000Z" start="2026-12-18T04:20:00.000Z"'
    b' stale="2026-12-19T04:20:00.000Z"><point lat="48.2" lon="11.8" hae="0.0" ce="9999999.0"'
    b' le="9999999.0"/><detail><status readiness="true"/><archive/>'
    b'<link uid="ANDROID-5f2a" production_time="2026-12-18T04:19:58.000Z" type="a-f-G-U-C"'
    b' parent_callsign="VIPER 1" relation="p-p"/><contact callsign="H.1"/>'
    b'<remarks>truck</remarks><track course="270.5" speed="3.25"/></detail></event>'
)


def test_an_atak_alert_and_its_cancel_are_read() -> None:
    alert = parse_xml(ALERT)
    assert (alert.type, alert.emergency, alert.emergency_cancel) == (
        "b-a-o-tbl",
        "911 Alert",
        False,
    )
    assert (alert.link, alert.link_relation, alert.callsign) == (
        "ANDROID-5f2a",
        "p-p",
        "VIPER 1-Alert",
    )
    cancel = parse_xml(
        ALERT.replace(b"b-a-o-tbl", b"b-a-o-can").replace(b'type="911 Alert"', b'cancel="true"')
    )
    assert (cancel.emergency, cancel.emergency_cancel) == (None, True)


def test_a_placed_marker_is_told_from_a_pli() -> None:
    marker, pli = parse_xml(MARKER), parse_xml(PLI)
    assert (marker.link, marker.link_relation, marker.parent_callsign) == (
        "ANDROID-5f2a", "p-p", "VIPER 1",
    )  # fmt: skip
    assert marker.endpoint is None and (marker.course, marker.speed) == (270.5, 3.25)
    assert (pli.endpoint, pli.link, pli.link_relation) == ("*:-1:stcp", None, None)


def test_an_image_is_carried_as_atak_reads_it() -> None:
    event = CotEvent("snap", "b-m-p-s-m", T0, T0, T0 + 60, 1.0, 2.0, callsign="S", image=JPEG)
    xml = encode_xml(event)
    assert b'<image mime="image/jpeg">/9j/4AAQ' in xml
    assert parse_xml(xml) == event
    wrapped = xml.replace(b"/9j/4AAQ", b"/9j/\n4AAQ")  # Android's Base64.DEFAULT wraps lines
    assert parse_xml(wrapped).image == JPEG


def detail_with(element: str) -> bytes:
    return PLI.replace(b"</detail>", element.encode() + b"</detail>")


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (detail_with('<track course="360.5" speed="1"/>'), "not within 0..360"),
        (detail_with('<track course="-1" speed="1"/>'), "not within 0..360"),
        (detail_with('<track course="10" speed="-0.5"/>'), "speed -0.5 is negative"),
        (detail_with('<track course="10" speed="inf"/>'), "speed is not finite"),
        (detail_with('<track course="north"/>'), "not a number"),
        (detail_with(f'<emergency type="{"x" * 65}">V</emergency>'), "longer than 64"),
        (detail_with('<emergency type=" ">V</emergency>'), "has no type"),
        (detail_with('<image mime="image/png">iVBORw0KGgo=</image>'), "only JPEG"),
        (detail_with("<image>not base64!</image>"), "not base64"),
        (detail_with("<image>iVBORw0KGgo=</image>"), "not a JPEG"),
        (detail_with('<image url="http://10.0.0.1/x.jpg"/>'), "by url"),
        (detail_with('<link uid="x" relation="parent of"/>'), "not a CoT relation"),
        (
            PLI.replace(b'endpoint="*:-1:stcp"', b'endpoint="' + b"e" * 129 + b'"'),
            "longer than 128",
        ),
    ],
)
def test_a_bad_detail_is_refused_with_the_reason(data: bytes, says: str) -> None:
    with pytest.raises(CotError, match=says):
        parse_xml(data)


def test_an_image_over_its_bound_is_refused() -> None:
    detail = ET.Element("detail")
    ET.SubElement(detail, "image").text = base64.b64encode(JPEG + b"\0" * MAX_IMAGE_BYTES).decode()
    with pytest.raises(CotError, match=f"at most {MAX_IMAGE_BYTES}"):
        read_detail(detail)


ms = st.integers(1, 4_000_000_000_000).map(lambda m: m / 1000)
events = st.builds(
    CotEvent,
    uid=texts.filter(str.strip),
    type=st.sampled_from(["a-f-G-U-C", "a-f-G-E-V", "b-m-p-s-m", "b-a-o-tbl", "t-x-d-d"]),
    time=ms,
    start=ms,
    stale=ms,
    lat=st.floats(-90, 90).map(lambda v: round(v, 7)),
    lon=st.floats(-180, 180).map(lambda v: round(v, 7)),
    hae=st.floats(-1e4, 1e7).map(lambda v: round(v, 1)),
    ce=st.floats(0, 1e7).map(lambda v: round(v, 1)),
    le=st.just(9999999.0),
    how=st.sampled_from(["m-g", "h-g-i-g-o", "h-e"]),
    callsign=st.none() | texts.filter(str.strip),
    role=st.none() | texts.filter(str.strip),
    remarks=st.none() | texts.map(str.strip),
    link=st.none() | texts.filter(str.strip),
    force_delete=st.booleans(),
    emergency=st.none() | texts.filter(str.strip),
    emergency_cancel=st.booleans(),
    course=st.none() | st.floats(0, 360),
    speed=st.none() | st.floats(0, 1e4),
    image=st.none() | st.binary(max_size=300).map(lambda b: JPEG[:3] + b),
    endpoint=st.none() | texts.filter(str.strip),
    link_relation=st.none() | st.sampled_from(["p-p", "p-c", "c"]),
    parent_callsign=st.none() | texts.filter(str.strip),
).filter(lambda e: e.link is not None or (e.link_relation is None and e.parent_callsign is None))


@given(events)
def test_every_field_we_write_reads_back_exactly(event: CotEvent) -> None:
    assert parse_xml(encode_xml(event)) == event
