"""Cursor-on-Target events as XML: `CotEvent`, `encode_xml` and `parse_xml`.

An event is ``<event version="2.0" uid type time start stale how>`` with a
``<point lat lon hae ce le/>`` and a ``<detail>``, of which this reads and writes what the
gateway uses, in the elements ATAK uses for it: ``<contact callsign endpoint>``,
``<__group role>``, ``<remarks>``, ``<link uid relation parent_callsign>``,
``<__forcedelete>``, ``<track course speed>``, ``<emergency type|cancel>`` and
``<image mime="image/jpeg">`` (base64 inner text: ATAK's ``ImageDetailHandler``). The rest of a
detail is ignored. Times are seconds since the epoch here and UTC ISO 8601 on the wire
(``2026-12-18T05:00:00.000Z``). `build_event` and `read_detail` are shared with
`wm_cot.proto`, so both encodings are held to the same bounds.

What comes from TAK is not trusted: `parse_xml` refuses (`CotError`, with the reason) an event
larger than `MAX_EVENT_BYTES`, XML with a DOCTYPE or entities (defusedxml), a missing or
malformed attribute, a point off the earth, fields beyond their bounds (a course outside
0..360, a negative speed, an image that is not a JPEG or over `MAX_IMAGE_BYTES`). The caller
drops and counts what is refused; nothing here raises anything else on bad input.
"""

from __future__ import annotations

import base64
import binascii
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from defusedxml import DefusedXmlException
from defusedxml.ElementTree import fromstring

MAX_EVENT_BYTES = 64 * 1024
UNKNOWN = 9999999.0  # CoT's "not known" for hae, ce and le
MAX_UID = 128
MAX_CALLSIGN = 64
MAX_REMARKS = 2000
MAX_IMAGE_BYTES = 64 * 1024  # decoded; an event is at most MAX_EVENT_BYTES, so ~47 KiB in fact
_TYPE = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9_.-]{0,62}[A-Za-z0-9])?")
_HOW = re.compile(r"[a-z](?:-[a-z]{1,8}){0,5}")
_RELATION = re.compile(r"[a-z]{1,8}(?:-[a-z]{1,8}){0,3}")  # "p-p": the marker's producer
_TIME = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(?:\.\d{1,9})?(?:Z|[+-]00:00)")


class CotError(ValueError):
    """An event refused: the message says why, in one line."""


@dataclass(frozen=True)
class CotEvent:
    uid: str
    type: str
    time: float  # seconds since the epoch (UTC)
    start: float
    stale: float
    lat: float
    lon: float
    hae: float = UNKNOWN
    ce: float = UNKNOWN
    le: float = UNKNOWN
    how: str = "m-g"
    callsign: str | None = None
    role: str | None = None  # the contact's group role ("Team Member", "HQ", ...)
    remarks: str | None = None
    link: str | None = None  # the uid this event is about (a delete's target)
    force_delete: bool = False  # ``<__forcedelete/>``: TAK removes the linked uid at once
    emergency: str | None = None  # ``<emergency type="911 Alert">``: an alert raised
    emergency_cancel: bool = False  # ``<emergency cancel="true">``: that alert is over
    course: float | None = None  # ``<track course speed>``: degrees true, 0 <= course <= 360
    speed: float | None = None  # m/s, >= 0
    image: bytes | None = None  # a JPEG thumbnail carried in the detail (where TAK has one)
    endpoint: str | None = None  # ``<contact endpoint>``: a TAK client's own PLI has one
    link_relation: str | None = None  # ``<link relation>``: "p-p" names a marker's producer
    parent_callsign: str | None = None  # ``<link parent_callsign>``: who placed a marker


DELETE_TYPE = "t-x-d-d"  # CoT's "delete the event `link` names"


def delete_event(uid: str, now: float, lat: float = 0.0, lon: float = 0.0) -> CotEvent:
    """The event that makes TAK clients drop `uid` (a marker removed, a member gone)."""
    return CotEvent(f"{uid}.delete", DELETE_TYPE, now, now, now + 20.0, lat, lon, how="h-g-i-g-o",
                    link=uid, force_delete=True)  # fmt: skip


def encode_xml(event: CotEvent) -> bytes:
    """The event as one XML document (UTF-8, no declaration: `wm_cot.framing` adds one where
    a stream wants it)."""
    root = ET.Element("event", {
        "version": "2.0", "uid": event.uid, "type": event.type, "how": event.how,
        "time": format_time(event.time), "start": format_time(event.start),
        "stale": format_time(event.stale),
    })  # fmt: skip
    ET.SubElement(root, "point", {
        "lat": f"{event.lat:.7f}", "lon": f"{event.lon:.7f}", "hae": _number(event.hae),
        "ce": _number(event.ce), "le": _number(event.le),
    })  # fmt: skip
    detail = ET.SubElement(root, "detail")
    detail.extend(detail_elements(event))
    return ET.tostring(root, encoding="utf-8", xml_declaration=False)


def detail_elements(event: CotEvent) -> list[ET.Element]:
    """The children of the event's ``<detail>`` (TAK protocol v1 moves some into messages)."""
    out: list[ET.Element] = []
    if event.callsign is not None or event.endpoint is not None:
        contact = ET.Element("contact")
        if event.callsign is not None:
            contact.set("callsign", event.callsign)
        if event.endpoint is not None:
            contact.set("endpoint", event.endpoint)
        out.append(contact)
    if event.role is not None:
        out.append(ET.Element("__group", {"name": "Cyan", "role": event.role}))
    if event.course is not None or event.speed is not None:
        track = ET.Element("track")
        if event.course is not None:
            track.set("course", repr(float(event.course)))
        if event.speed is not None:
            track.set("speed", repr(float(event.speed)))
        out.append(track)
    if event.remarks is not None:
        remarks = ET.Element("remarks")
        remarks.text = event.remarks
        out.append(remarks)
    if event.link is not None:
        link = ET.Element("link", {"uid": event.link, "relation": event.link_relation or "none",
                                   "type": "none"})  # fmt: skip
        if event.parent_callsign is not None:
            link.set("parent_callsign", event.parent_callsign)
        out.append(link)
    if event.force_delete:
        out.append(ET.Element("__forcedelete"))
    if event.emergency is not None or event.emergency_cancel:
        emergency = ET.Element("emergency")
        if event.emergency is not None:
            emergency.set("type", event.emergency)
        if event.emergency_cancel:
            emergency.set("cancel", "true")
        emergency.text = event.callsign or ""  # as ATAK does: who raised it (not read back)
        out.append(emergency)
    if event.image is not None:
        image = ET.Element("image", {"mime": "image/jpeg"})
        image.text = base64.b64encode(event.image).decode("ascii")
        out.append(image)
    return out


def parse_xml(data: bytes) -> CotEvent:
    """The event in `data` (one XML document); `CotError` if it is refused (module doc)."""
    if len(data) > MAX_EVENT_BYTES:
        raise CotError(f"event of {len(data)} bytes (at most {MAX_EVENT_BYTES})")
    root = parse_document(data)
    if root.tag != "event":
        raise CotError(f"root element <{root.tag}>, not <event>")
    time, start, stale = (parse_time(root.get(n, ""), n) for n in ("time", "start", "stale"))
    point = root.find("point")
    if point is None:
        raise CotError("no <point>")
    lat, lon = _float_attr(point, "lat"), _float_attr(point, "lon")
    hae, ce, le = (_float_attr(point, name, UNKNOWN) for name in ("hae", "ce", "le"))
    point_values = (lat, lon, hae, ce, le)
    return build_event(
        root.get("uid"), root.get("type", ""), root.get("how", "m-g"), (time, start, stale),
        point_values, root.find("detail"),
    )  # fmt: skip


def parse_document(data: bytes | str) -> ET.Element:
    """The root of an XML document, parsed without DTDs or entities; `CotError` if it is not
    well-formed or tries either."""
    try:
        return fromstring(data, forbid_dtd=True)
    except (ET.ParseError, DefusedXmlException, ValueError) as exc:
        raise CotError(f"not well-formed XML: {exc}".replace("\n", " ")) from None


def build_event(
    uid: str | None,
    kind: str,
    how: str,
    times: tuple[float, float, float],
    point: tuple[float, float, float, float, float],
    detail: ET.Element | None,
) -> CotEvent:
    """The event of these values (as XML or TAK protocol v1 carries them), checked against
    the bounds in the module doc; `CotError` with the first that is broken."""
    uid = _checked_text("event", "uid", uid, MAX_UID)
    if not _TYPE.fullmatch(kind):
        raise CotError(f"event type {kind[:70]!r} is not a CoT type")
    if not _HOW.fullmatch(how):
        raise CotError(f"how {how[:20]!r} is not a CoT how")
    lat, lon, hae, ce, le = point
    for name, value in zip(("lat", "lon", "hae", "ce", "le"), point, strict=True):
        if not math.isfinite(value):
            raise CotError(f"<point> {name} is not finite")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise CotError(f"point ({lat}, {lon}) is off the earth")
    fields = read_detail(detail) if detail is not None else {}
    return CotEvent(uid, kind, *times, lat, lon, hae, ce, le, how, **fields)


def read_detail(detail: ET.Element) -> dict[str, Any]:
    """The `CotEvent` fields a ``<detail>`` holds (the others are left out); `CotError` if one
    is beyond its bounds."""
    out: dict[str, Any] = {}
    linked = detail.find("link")
    if linked is not None and linked.get("uid") is not None:
        out["link"] = _text_attr(linked, "uid", MAX_UID)
        relation = linked.get("relation", "none")
        if relation != "none":
            if not _RELATION.fullmatch(relation):
                raise CotError(f"link relation {relation[:20]!r} is not a CoT relation")
            out["link_relation"] = relation
        if linked.get("parent_callsign") is not None:
            out["parent_callsign"] = _text_attr(linked, "parent_callsign", MAX_CALLSIGN)
    out["force_delete"] = detail.find("__forcedelete") is not None
    contact = detail.find("contact")
    if contact is not None:
        if contact.get("callsign") is not None:
            out["callsign"] = _text_attr(contact, "callsign", MAX_CALLSIGN)
        if contact.get("endpoint") is not None:
            out["endpoint"] = _text_attr(contact, "endpoint", MAX_UID)
    group = detail.find("__group")
    if group is not None and group.get("role") is not None:
        out["role"] = _text_attr(group, "role", MAX_CALLSIGN)
    note = detail.find("remarks")
    if note is not None:
        remarks = (note.text or "").strip()
        if len(remarks) > MAX_REMARKS:
            raise CotError(f"remarks of {len(remarks)} characters (at most {MAX_REMARKS})")
        out["remarks"] = remarks
    track = detail.find("track")
    if track is not None:
        if track.get("course") is not None:
            out["course"] = course = _float_attr(track, "course")
            if not 0.0 <= course <= 360.0:
                raise CotError(f"<track> course {course} is not within 0..360 degrees")
        if track.get("speed") is not None:
            out["speed"] = speed = _float_attr(track, "speed")
            if speed < 0.0:
                raise CotError(f"<track> speed {speed} is negative")
    emergency = detail.find("emergency")
    if emergency is not None:
        if emergency.get("type") is not None:
            out["emergency"] = _text_attr(emergency, "type", MAX_CALLSIGN)
        out["emergency_cancel"] = emergency.get("cancel", "").lower() == "true"
    image = detail.find("image")
    if image is not None:
        out["image"] = _image(image)
    return out


def _image(element: ET.Element) -> bytes:
    mime = element.get("mime", "image/jpeg")  # ATAK's default when there is none
    if mime.lower() not in ("image/jpeg", "image/jpg"):
        raise CotError(f"<image> of type {mime[:40]!r} (only JPEG is read)")
    if element.get("url") is not None:
        raise CotError("<image> by url (only an embedded image is read)")
    text = "".join((element.text or "").split())  # Android's Base64.DEFAULT wraps lines
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise CotError("<image> is not base64") from None
    if len(data) > MAX_IMAGE_BYTES:
        raise CotError(f"<image> of {len(data)} bytes (at most {MAX_IMAGE_BYTES})")
    if not data.startswith(b"\xff\xd8\xff"):
        raise CotError("<image> is not a JPEG")
    return data


def format_time(seconds: float) -> str:
    """``2026-12-18T05:00:00.000Z`` (UTC, milliseconds)."""
    moment = datetime.fromtimestamp(seconds, tz=UTC)
    return moment.strftime("%Y-%m-%dT%H:%M:%S.") + f"{moment.microsecond // 1000:03d}Z"


def parse_time(text: str, name: str = "time") -> float:
    """Seconds since the epoch of a CoT time (UTC: ``Z`` or ``+00:00``)."""
    if not _TIME.fullmatch(text):
        raise CotError(f"{name} {text[:40]!r} is not a CoT time (UTC ISO 8601)")
    try:
        return datetime.fromisoformat(text).timestamp()
    except ValueError:
        raise CotError(f"{name} {text[:40]!r} is not a date") from None


def _number(value: float) -> str:
    return f"{value:.1f}"


def _text_attr(element: ET.Element, name: str, limit: int) -> str:
    return _checked_text(element.tag, name, element.get(name), limit)


def _checked_text(tag: str, name: str, value: str | None, limit: int) -> str:
    if value is None or not value.strip():
        raise CotError(f"<{tag}> has no {name}")
    if len(value) > limit or any(ord(c) < 32 for c in value):
        raise CotError(f"<{tag}> {name} is longer than {limit} or holds control characters")
    return value


def _float_attr(element: ET.Element, name: str, default: float | None = None) -> float:
    text = element.get(name)
    if text is None:
        if default is None:
            raise CotError(f"<{element.tag}> has no {name}")
        return default
    try:
        value = float(text)
    except ValueError:
        raise CotError(f"<{element.tag}> {name} {text[:20]!r} is not a number") from None
    if not math.isfinite(value):
        raise CotError(f"<{element.tag}> {name} is not finite")
    return value
