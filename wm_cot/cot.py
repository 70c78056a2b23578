"""Cursor-on-Target events as XML: `CotEvent`, `encode_xml` and `parse_xml`.

An event is ``<event version="2.0" uid type time start stale how>`` with a
``<point lat lon hae ce le/>`` and a ``<detail>``, of which this reads and writes the contact's
callsign, the group's role and the remarks (what a TAK client shows of a marker or a member).
Times are seconds since the epoch here and UTC ISO 8601 on the wire
(``2026-12-18T05:00:00.000Z``).

What comes from TAK is not trusted: `parse_xml` refuses (`CotError`, with the reason) an event
larger than `MAX_EVENT_BYTES`, XML with a DOCTYPE or entities (defusedxml), a missing or
malformed attribute, a point off the earth, fields beyond their bounds. The caller drops and
counts what is refused; nothing here raises anything else on bad input.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime

from defusedxml import DefusedXmlException
from defusedxml.ElementTree import fromstring

MAX_EVENT_BYTES = 64 * 1024
UNKNOWN = 9999999.0  # CoT's "not known" for hae, ce and le
MAX_UID = 128
MAX_CALLSIGN = 64
MAX_REMARKS = 2000
_TYPE = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9_.-]{0,62}[A-Za-z0-9])?")
_HOW = re.compile(r"[a-z](?:-[a-z]{1,8}){0,5}")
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


DELETE_TYPE = "t-x-d-d"  # CoT's "delete the event `link` names"


def delete_event(uid: str, now: float, lat: float = 0.0, lon: float = 0.0) -> CotEvent:
    """The event that makes TAK clients drop `uid` (a marker removed, a member gone)."""
    return CotEvent(f"{uid}.delete", DELETE_TYPE, now, now, now + 20.0, lat, lon, how="h-g-i-g-o",
                    link=uid, force_delete=True)  # fmt: skip


def encode_xml(event: CotEvent) -> bytes:
    """The event as one XML document (UTF-8, no declaration: how TAK streams them)."""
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
    if event.callsign is not None:
        ET.SubElement(detail, "contact", {"callsign": event.callsign})
    if event.role is not None:
        ET.SubElement(detail, "__group", {"name": "Cyan", "role": event.role})
    if event.remarks is not None:
        ET.SubElement(detail, "remarks").text = event.remarks
    if event.link is not None:
        ET.SubElement(detail, "link", {"uid": event.link, "relation": "none", "type": "none"})
    if event.force_delete:
        ET.SubElement(detail, "__forcedelete")
    return ET.tostring(root, encoding="utf-8", xml_declaration=False)


def parse_xml(data: bytes) -> CotEvent:
    """The event in `data` (one XML document); `CotError` if it is refused (module doc)."""
    if len(data) > MAX_EVENT_BYTES:
        raise CotError(f"event of {len(data)} bytes (at most {MAX_EVENT_BYTES})")
    try:
        root = fromstring(data, forbid_dtd=True)
    except (ET.ParseError, DefusedXmlException, ValueError) as exc:
        raise CotError(f"not well-formed XML: {exc}") from None
    if root.tag != "event":
        raise CotError(f"root element <{root.tag}>, not <event>")
    uid = _text_attr(root, "uid", MAX_UID)
    kind = root.get("type", "")
    if not _TYPE.fullmatch(kind):
        raise CotError(f"event type {kind[:70]!r} is not a CoT type")
    how = root.get("how", "m-g")
    if not _HOW.fullmatch(how):
        raise CotError(f"how {how[:20]!r} is not a CoT how")
    time, start, stale = (parse_time(root.get(n, ""), n) for n in ("time", "start", "stale"))
    point = root.find("point")
    if point is None:
        raise CotError("no <point>")
    lat, lon = _float_attr(point, "lat"), _float_attr(point, "lon")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise CotError(f"point ({lat}, {lon}) is off the earth")
    hae, ce, le = (_float_attr(point, name, UNKNOWN) for name in ("hae", "ce", "le"))
    callsign = role = remarks = link = None
    force_delete = False
    detail = root.find("detail")
    if detail is not None:
        linked = detail.find("link")
        if linked is not None and linked.get("uid") is not None:
            link = _text_attr(linked, "uid", MAX_UID)
        force_delete = detail.find("__forcedelete") is not None
        contact = detail.find("contact")
        if contact is not None and contact.get("callsign") is not None:
            callsign = _text_attr(contact, "callsign", MAX_CALLSIGN)
        group = detail.find("__group")
        if group is not None and group.get("role") is not None:
            role = _text_attr(group, "role", MAX_CALLSIGN)
        note = detail.find("remarks")
        if note is not None:
            remarks = (note.text or "").strip()
            if len(remarks) > MAX_REMARKS:
                raise CotError(f"remarks of {len(remarks)} characters (at most {MAX_REMARKS})")
    return CotEvent(uid, kind, time, start, stale, lat, lon, hae, ce, le, how,
                    callsign, role, remarks, link, force_delete)  # fmt: skip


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
    value = element.get(name)
    if value is None or not value.strip():
        raise CotError(f"<{element.tag}> has no {name}")
    if len(value) > limit or any(ord(c) < 32 for c in value):
        raise CotError(f"<{element.tag}> {name} is longer than {limit} or holds control characters")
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
