"""CoT events as TAK protocol v1 (protobuf): what we write reads back exactly and is what
takproto (the library pytak uses) reads; what takproto writes from an XML event we read as the
same event; a payload that is malformed, hostile or too large is refused (`CotError`)."""

from __future__ import annotations

import contextlib

import pytest
import takproto
from hypothesis import given
from hypothesis import strategies as st
from takproto.proto import TakMessage

from tests.cot.test_cot_xml import ALERT, MARKER, PLI, T0, events
from wm_cot.cot import MAX_EVENT_BYTES, CotError, CotEvent, encode_xml, parse_xml
from wm_cot.proto import ControlOnly, encode_proto, parse_proto

HEADER = bytes(takproto.constants.DEFAULT_MESH_HEADER)


@given(events)
def test_every_field_we_write_reads_back_exactly(event: CotEvent) -> None:
    assert parse_proto(encode_proto(event)) == event


def test_takproto_reads_what_we_write() -> None:
    event = CotEvent("wm.t.node.mapper", "a-f-G-E-V", T0, T0, T0 + 60, 48.5, 11.25, hae=12.5,
                     callsign="mapper", role="Team Member", remarks="robot; Common World Model",
                     course=90.0, speed=1.5, endpoint="*:-1:stcp")  # fmt: skip
    message = takproto.parse_proto(bytearray(HEADER + encode_proto(event)))
    cot = message.cotEvent
    assert (cot.uid, cot.type, cot.how) == ("wm.t.node.mapper", "a-f-G-E-V", "m-g")
    assert (cot.sendTime, cot.staleTime) == (int(T0 * 1000), int(T0 * 1000) + 60_000)
    assert (cot.lat, cot.lon, cot.hae) == (48.5, 11.25, 12.5)
    detail = cot.detail
    assert (detail.contact.callsign, detail.contact.endpoint) == ("mapper", "*:-1:stcp")
    assert (detail.group.name, detail.group.role) == ("Cyan", "Team Member")
    assert (detail.track.course, detail.track.speed) == (90.0, 1.5)
    assert detail.xmlDetail == "<remarks>robot; Common World Model</remarks>"  # nothing twice


@pytest.mark.parametrize("xml", [PLI, ALERT, MARKER], ids=["pli", "alert", "marker"])
def test_we_read_what_takproto_writes_as_the_same_event(xml: bytes) -> None:
    mesh = takproto.xml2proto(xml.decode(), takproto.TAKProtoVer.MESH)
    assert bytes(mesh[:3]) == HEADER
    assert parse_proto(bytes(mesh[3:])) == parse_xml(xml)


def message(**cot: object) -> TakMessage:
    out = TakMessage()
    fields = {"uid": "u-1", "type": "a-f-G-U-C", "how": "m-g", "sendTime": 1, "startTime": 1,
              "staleTime": 2, "lat": 1.0, "lon": 2.0} | cot  # fmt: skip
    for name, value in fields.items():
        setattr(out.cotEvent, name, value)
    return out


def with_xml_detail(xml: str) -> bytes:
    out = message()
    out.cotEvent.detail.xmlDetail = xml
    return out.SerializeToString()


def test_an_element_in_xml_detail_wins_over_its_message() -> None:
    out = message()
    out.cotEvent.detail.xmlDetail = '<contact callsign="from xml"/>'
    out.cotEvent.detail.contact.callsign = "from message"
    assert parse_proto(out.SerializeToString()).callsign == "from xml"


def test_a_control_message_is_told_apart() -> None:
    control = TakMessage()
    control.takControl.minProtoVersion, control.takControl.maxProtoVersion = 1, 1
    with pytest.raises(ControlOnly):
        parse_proto(control.SerializeToString())


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (b"\x12\x05\x0a\x01", "not a TAK protocol v1 message"),  # cut short
        (b"\xff\xff\xff", "not a TAK protocol v1 message"),
        (b"\x12\x03\x2a\x01\xff", "not a TAK protocol v1 message"),  # a uid that is no UTF-8
        (b"", "without a cotEvent"),
        (message(uid="").SerializeToString(), "has no uid"),
        (message(type="a f").SerializeToString(), "not a CoT type"),
        (message(how="made up").SerializeToString(), "not a CoT how"),
        (message(lat=91.0).SerializeToString(), "off the earth"),
        (message(hae=float("nan")).SerializeToString(), "hae is not finite"),
        (message(sendTime=0).SerializeToString(), "no sendTime"),
        (message(staleTime=2**63).SerializeToString(), "after the year 9999"),
        (message(uid="u" * 129).SerializeToString(), "longer than 128"),
        (with_xml_detail('<contact callsign="x"'), "not well-formed"),
        (with_xml_detail("</detail><detail>"), "not well-formed"),
        (with_xml_detail('<!DOCTYPE d [<!ENTITY e "e">]>'), "not well-formed"),
        (with_xml_detail("<remarks>&lol;</remarks>"), "not well-formed"),
        (with_xml_detail('<track course="400" speed="1"/>'), "not within 0..360"),
        (with_xml_detail("<remarks>" + "x" * MAX_EVENT_BYTES + "</remarks>"), "bytes"),
    ],
)
def test_a_bad_message_is_refused_with_the_reason(data: bytes, says: str) -> None:
    with pytest.raises(CotError, match=says):
        parse_proto(data)


def test_a_time_before_1970_is_not_written() -> None:
    with pytest.raises(CotError, match="before 1970"):
        encode_proto(CotEvent("u", "a-f-G", -1.0, 0.0, 1.0, 0.0, 0.0))


@given(st.binary(max_size=400))
def test_any_bytes_are_an_event_or_refused_never_a_crash(data: bytes) -> None:
    try:
        event = parse_proto(data)
    except CotError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert event.uid.strip() and -90 <= event.lat <= 90


@given(st.integers(0, 400), st.binary(min_size=1, max_size=20))
def test_mangled_messages_are_refused_never_a_crash(at: int, noise: bytes) -> None:
    good = encode_proto(parse_xml(MARKER))
    at %= len(good)
    for data in (good[:at] + noise + good[at:], good[:at] + noise, good[:at]):
        with contextlib.suppress(CotError):  # anything else raised fails the test
            parse_proto(data)


def test_our_xml_and_our_protobuf_say_the_same_to_takproto() -> None:
    event = parse_xml(MARKER)
    theirs = takproto.xml2proto(encode_xml(event).decode(), takproto.TAKProtoVer.MESH)
    assert parse_proto(bytes(theirs[3:])) == parse_proto(encode_proto(event)) == event
