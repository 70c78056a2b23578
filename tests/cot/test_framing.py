"""Mesh datagrams and TCP streams of CoT, as XML and as TAK protocol v1: what we frame is read
back; what pytak and takproto frame we read; a stream split anywhere, mixed with garbage,
hostile or oversize messages yields its events and a `CotError` per refusal, never anything
raised and never an unbounded buffer."""

from __future__ import annotations

import pytak
import pytest
import takproto
from hypothesis import given
from hypothesis import strategies as st

from tests.cot.test_cot_xml import ALERT, BOMB, MARKER, PLI, events
from wm_cot.cot import MAX_EVENT_BYTES, CotError, CotEvent, parse_xml
from wm_cot.framing import (
    StreamDecoder,
    decode_datagram,
    encode_datagram,
    encode_stream,
    encode_varint,
)
from wm_cot.proto import encode_proto

BOUND = 2 * MAX_EVENT_BYTES + 16  # what a decoder may hold at most


@given(events, st.sampled_from(["xml", "protobuf"]))
def test_a_datagram_we_write_reads_back(event: CotEvent, proto: str) -> None:
    assert decode_datagram(encode_datagram(event, proto)) == event  # type: ignore[arg-type]


@given(events, st.sampled_from(["xml", "protobuf"]))
def test_a_stream_we_write_reads_back(event: CotEvent, proto: str) -> None:
    data = encode_stream(event, proto) * 2  # type: ignore[arg-type]
    assert StreamDecoder().feed(data) == [event, event]


def test_takproto_reads_our_frames() -> None:
    event = parse_xml(PLI)
    mesh = takproto.parse_proto(bytearray(encode_datagram(event, "protobuf")))
    stream = takproto.parse_proto(bytearray(encode_stream(event, "protobuf")))
    assert mesh.cotEvent.uid == stream.cotEvent.uid == "ANDROID-5f2a"
    assert stream.cotEvent.detail.contact.callsign == "VIPER 1"


def test_we_read_takprotos_frames() -> None:
    mesh = bytes(takproto.xml2proto(PLI.decode(), takproto.TAKProtoVer.MESH))
    stream = bytes(takproto.xml2proto(MARKER.decode(), takproto.TAKProtoVer.STREAM))
    assert decode_datagram(mesh) == parse_xml(PLI)
    assert StreamDecoder().feed(stream * 2) == [parse_xml(MARKER)] * 2


def test_we_read_what_pytak_sends() -> None:
    pli = pytak.gen_cot(lat=48.1, lon=11.7, uid="pytak-1", cot_type="a-f-G-U-C", callsign="P1")
    assert pli is not None and pli.startswith(b"<?xml")  # pytak writes the header
    ping, pong = pytak.hello_event(), pytak.functions.tak_pong()
    decoded = StreamDecoder().feed(pli + ping + b"\n" + pong + pli)
    assert kinds(decoded) == ["pytak-1", "takPing", "error", "pytak-1"]
    assert decoded[0].callsign == "P1"  # type: ignore[union-attr]
    assert "no <point>" in str(decoded[2])  # pytak's takPong is a bare <event/>, read as such
    assert decode_datagram(pli).uid == "pytak-1"


PING = (
    b'<event version="2.0" uid="ANDROID-5f2a-ping" type="t-x-c-t" how="h-g-i-g-o"'
    b' time="2026-12-18T04:20:00.000Z" start="2026-12-18T04:20:00.000Z"'
    b' stale="2026-12-18T04:20:10.000Z"><point lat="0.0" lon="0.0" hae="0.0" ce="9999999.0"'
    b' le="9999999.0"/><detail/></event>'
)
STREAM = (  # what a TAK client sends: headers, pings, whitespace, and TAK protocol v1 frames
    b'<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n' + PLI + PING + b"\r\n "
    + encode_stream(parse_xml(MARKER), "protobuf") + ALERT
)  # fmt: skip
EXPECTED = [parse_xml(x) for x in (PLI, PING, MARKER, ALERT)]


def test_a_stream_split_at_every_byte_reads_the_same() -> None:
    for cut in range(len(STREAM) + 1):
        decoder = StreamDecoder()
        assert decoder.feed(STREAM[:cut]) + decoder.feed(STREAM[cut:]) == EXPECTED, cut
        assert decoder.buffered == 0


def test_a_stream_fed_a_byte_at_a_time_reads_the_same() -> None:
    decoder = StreamDecoder()
    out = [e for i in range(len(STREAM)) for e in decoder.feed(STREAM[i : i + 1])]
    assert out == EXPECTED


def kinds(items: list[CotEvent | CotError]) -> list[str]:
    return [item.uid if isinstance(item, CotEvent) else "error" for item in items]


@pytest.mark.parametrize(
    ("between", "says"),
    [
        (b"garbage!", "neither XML nor"),
        (b"<foo>bar</foo>", "neither XML nor"),
        (b"\x00\x01\x02", "neither XML nor"),
        (BOMB, "not well-formed"),
        (PLI[:150], "cut short by the start of the next"),
        (b'<?xml version="1.0"?><marker/>', "not followed by an <event>"),
        (b"\xbf\x00", "zero-length"),
        (b"\xbf\x03\xff\xff\xff", "not a TAK protocol v1 message"),
        (b"\xbf" + b"\xff" * 10, "broken length"),
        (PLI.replace(b'lat="48.1234567"', b'lat="91"'), "off the earth"),
    ],
)
def test_what_is_between_good_events_is_refused_once(between: bytes, says: str) -> None:
    out = StreamDecoder().feed(PLI + between + MARKER)
    assert kinds(out) == ["ANDROID-5f2a", "error", "9c1e-marker"], out
    assert says in str(out[1])


def test_an_xml_event_without_an_end_is_refused_and_the_decoder_resyncs() -> None:
    decoder = StreamDecoder()
    out = decoder.feed(PLI[:-20])
    for _ in range(16):  # a megabyte that never ends
        out += decoder.feed(b"<remarks>" + b"x" * 65536 + b"</remarks>")
        assert decoder.buffered <= BOUND
    out += decoder.feed(b"</detail></event>" + MARKER)
    assert kinds(out) == ["error", "9c1e-marker"]
    assert f"longer than {MAX_EVENT_BYTES}" in str(out[0])


def test_an_xml_event_without_an_end_closes_a_strict_decoder() -> None:
    decoder = StreamDecoder(on_overflow="close")
    out = decoder.feed(PLI[:-20] + b"x" * (MAX_EVENT_BYTES + 1))
    assert kinds(out) == ["error"] and decoder.closed and decoder.buffered == 0
    assert decoder.feed(MARKER) == []


def test_an_oversize_frame_is_refused_and_skipped() -> None:
    size = MAX_EVENT_BYTES + 5000
    frame = b"\xbf" + encode_varint(size) + b"\x00" * size
    decoder = StreamDecoder()
    out = decoder.feed(frame[:1000])
    for at in range(1000, len(frame), 7000):
        out += decoder.feed(frame[at : at + 7000])
        assert decoder.buffered <= BOUND
    out += decoder.feed(encode_stream(parse_xml(PLI), "protobuf"))
    assert kinds(out) == ["error", "ANDROID-5f2a"]


def test_a_length_no_client_would_send_is_taken_for_garbage() -> None:
    out = StreamDecoder().feed(b"\xbf" + encode_varint(2**40) + b"junk" + PLI)
    assert kinds(out)[-1] == "ANDROID-5f2a" and "error" in kinds(out)


def test_a_truncated_length_waits_for_the_rest() -> None:
    decoder = StreamDecoder()
    payload = encode_proto(parse_xml(MARKER))
    frame = b"\xbf" + encode_varint(len(payload)) + payload
    assert decoder.feed(frame[:2]) == [] and decoder.buffered == 2
    assert decoder.feed(frame[2:]) == [parse_xml(MARKER)]


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (b"\xbf\x02\xbf\x12\x00", "version 2"),
        (b"\xbf\x01\x12\x00", "closing magic"),
        (b"\xbf\xff", "broken version"),
        (b"\xbf\x01\xbf\xff\xff", "not a TAK protocol v1 message"),
        (b"", "not well-formed"),
        (BOMB, "not well-formed"),
    ],
)
def test_a_bad_datagram_is_refused_with_the_reason(data: bytes, says: str) -> None:
    with pytest.raises(CotError, match=says):
        decode_datagram(data)


pieces = st.lists(
    st.sampled_from([PLI, MARKER, PING, BOMB, b"\xbf", b"\xbf\x00", b"<", b"<event", b"\n",
                     b"</event>", b"<?xml", encode_stream(parse_xml(ALERT), "protobuf")])
    | st.binary(max_size=40),
    max_size=12,
)  # fmt: skip


@given(pieces, st.lists(st.integers(1, 400), min_size=1, max_size=8))
def test_any_stream_is_events_and_refusals_never_a_crash(
    parts: list[bytes], sizes: list[int]
) -> None:
    data, decoder, at = b"".join(parts), StreamDecoder(), 0
    for size in sizes * (len(data) // max(1, sum(sizes)) + 1):
        for item in decoder.feed(data[at : at + size]):
            assert isinstance(item, CotEvent | CotError)
            if isinstance(item, CotError):
                assert str(item) and "\n" not in str(item)
        assert decoder.buffered <= BOUND
        at += size
