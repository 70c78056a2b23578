"""CoT events as TAK protocol v1 payloads (protobuf `TakMessage`): `encode_proto`, `parse_proto`.

The payload is takproto's generated `TakMessage` (ATAK's ``takproto/*.proto``): its
``cotEvent`` carries the event's attributes and point (times in milliseconds since the epoch),
and its ``detail`` the strongly typed ``contact`` (callsign, endpoint), ``group`` (name, role)
and ``track`` (course and speed, both or none), and everything else of the detail as
``xmlDetail``: the children of ``<detail>`` as an XML fragment. As ``detail.proto`` asks, a
whole element goes either into its message or into ``xmlDetail``, never split; a receiver that
finds an element in both keeps the one in ``xmlDetail``.

`parse_proto` refuses (`CotError`, one line) what `wm_cot.cot.parse_xml` refuses, and bytes
that are no `TakMessage`, a message larger than `MAX_EVENT_BYTES`, an ``xmlDetail`` that is
not well-formed or has a DOCTYPE or entities (defusedxml). A message with only ``takControl``
(a mesh client announcing which versions it decodes) is `ControlOnly`: a `CotError` the
gateway may skip without counting it as bad. The headers that frame a payload on a mesh or a
stream are `wm_cot.framing`'s.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

from google.protobuf.message import DecodeError
from takproto.proto import TakMessage

from wm_cot.cot import (
    MAX_EVENT_BYTES,
    CotError,
    CotEvent,
    build_event,
    detail_elements,
    parse_document,
)

MAX_TIME_MS = 253_402_300_799_999  # 9999-12-31T23:59:59.999Z, the last time CoT can write
_TYPED = ("contact", "__group", "track")  # the elements TAK protocol v1 has messages for


class ControlOnly(CotError):
    """A `TakMessage` with no event, only the sender's protocol versions (``takControl``)."""


def encode_proto(event: CotEvent) -> bytes:
    """The event as a serialised `TakMessage` (the payload, without a mesh or stream header);
    `CotError` if a time is one TAK protocol v1 cannot carry (before 1970)."""
    message = TakMessage()
    cot = message.cotEvent
    cot.type, cot.uid, cot.how = event.type, event.uid, event.how
    cot.sendTime, cot.startTime = _ms(event.time), _ms(event.start)
    cot.staleTime = _ms(event.stale)
    cot.lat, cot.lon, cot.hae, cot.ce, cot.le = (
        event.lat, event.lon, event.hae, event.ce, event.le,
    )  # fmt: skip
    detail = cot.detail
    rest: list[str] = []
    for element in detail_elements(event):
        if element.tag == "contact" and element.get("callsign") is not None:
            detail.contact.callsign = element.get("callsign", "")
            detail.contact.endpoint = element.get("endpoint", "")
        elif element.tag == "__group":
            detail.group.name, detail.group.role = element.get("name", ""), element.get("role", "")
        elif element.tag == "track" and len(element.attrib) == 2:
            detail.track.SetInParent()
            detail.track.course = float(element.get("course", ""))
            detail.track.speed = float(element.get("speed", ""))
        else:  # no message holds it whole: it goes as XML
            rest.append(ET.tostring(element, encoding="unicode"))
    detail.xmlDetail = "".join(rest)
    return message.SerializeToString()


def parse_proto(data: bytes) -> CotEvent:
    """The event in a `TakMessage` payload; `CotError` if it is refused (module doc)."""
    if len(data) > MAX_EVENT_BYTES:
        raise CotError(f"TAK message of {len(data)} bytes (at most {MAX_EVENT_BYTES})")
    message = TakMessage()
    try:
        message.ParseFromString(bytes(data))
    except (DecodeError, ValueError, RecursionError) as exc:
        raise CotError(f"not a TAK protocol v1 message: {exc}".replace("\n", " ")) from None
    if not message.HasField("cotEvent"):
        if message.HasField("takControl"):
            raise ControlOnly("a TAK control message (protocol versions), no event")
        raise CotError("a TAK message without a cotEvent")
    cot = message.cotEvent
    times = (
        _seconds(cot.sendTime, "sendTime"),
        _seconds(cot.startTime, "startTime"),
        _seconds(cot.staleTime, "staleTime"),
    )
    detail = _detail(cot.detail) if cot.HasField("detail") else None
    point = (cot.lat, cot.lon, cot.hae, cot.ce, cot.le)
    return build_event(cot.uid or None, cot.type, cot.how or "m-g", times, point, detail)


def _detail(proto: Any) -> ET.Element:
    """The ``<detail>`` a `Detail` message stands for: its ``xmlDetail`` with the typed messages
    merged in as their elements (one already in ``xmlDetail`` wins, as ``detail.proto`` says)."""
    detail = parse_document(f"<detail>{proto.xmlDetail}</detail>") if proto.xmlDetail else None
    if detail is None:
        detail = ET.Element("detail")
    present = {child.tag for child in detail if child.tag in _TYPED}
    if proto.HasField("contact") and "contact" not in present:
        attrs = {"callsign": proto.contact.callsign, "endpoint": proto.contact.endpoint}
        detail.append(ET.Element("contact", {k: v for k, v in attrs.items() if v}))
    if proto.HasField("group") and "__group" not in present:
        attrs = {"name": proto.group.name, "role": proto.group.role}
        detail.append(ET.Element("__group", {k: v for k, v in attrs.items() if v}))
    if proto.HasField("track") and "track" not in present:
        track = {"course": repr(proto.track.course), "speed": repr(proto.track.speed)}
        detail.append(ET.Element("track", track))
    return detail


def _ms(seconds: float) -> int:
    ms = round(seconds * 1000)
    if not 0 <= ms <= MAX_TIME_MS:
        raise CotError(f"time {seconds} is before 1970 or after 9999 (TAK protocol v1 can't)")
    return ms


def _seconds(ms: int, name: str) -> float:
    if ms == 0:
        raise CotError(f"cotEvent has no {name}")
    if ms > MAX_TIME_MS:
        raise CotError(f"cotEvent {name} {ms} ms is after the year 9999")
    return ms / 1000
