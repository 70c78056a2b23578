"""What the live gateway tests share: the map's origin, a PLI as ATAK sends one (built with
pytak, an independent TAK client library), and waiting on a condition."""

from __future__ import annotations

import asyncio
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from typing import Any

import pytak

from wm_cot.geo import MapOrigin

ORIGIN = MapOrigin(48.8566, 2.3522, 30.0)
TIMEOUT_S = 10.0


async def until(check: Callable[[], Any], what: str, timeout: float = TIMEOUT_S) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        found = check()
        if found:
            return found
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.02)


def pli(uid: str, callsign: str, lat: float, lon: float, *, course: float = 0.0) -> bytes:
    """A PLI as ATAK sends one, made with pytak's own event builder."""
    detail = ET.Element("detail")
    ET.SubElement(detail, "contact", {"callsign": callsign, "endpoint": "*:-1:stcp"})
    ET.SubElement(detail, "__group", {"name": "Cyan", "role": "Team Member"})
    ET.SubElement(detail, "track", {"course": str(course), "speed": "0.0"})
    point = pytak.cot_point(lat=lat, lon=lon, precision=7)  # (pytak's default: 4, ~10 m)
    event = pytak.cot_event(
        uid=uid, stale=60, cot_type="a-f-G-U-C", how="m-g", point=point, detail=detail
    )
    return bytes(pytak.serialize_cot(event))
