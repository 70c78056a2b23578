"""CoT events as XML: what we write parses back; what TAK sends that is malformed, hostile or
too large is refused with a reason (`CotError`), never anything else."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wm_cot.cot import MAX_EVENT_BYTES, CotError, CotEvent, encode_xml, parse_time, parse_xml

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
