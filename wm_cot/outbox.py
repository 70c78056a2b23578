"""`Outbox`: which CoT events the gateway sends, and when (sans-IO: entities and `now` in,
events out).

The gateway hands it, now and then, every entity it maps (`Marker`: a stable uid, what TAK
shows of it, how long TAK may keep it without news). The outbox sends:

- a new or changed entity at once, but at most once every `min_gap_s` per entity (a robot
  moving at 10 Hz is one event every 2 s, its latest position);
- an unchanged one again when `refresh_fraction` of its stale time has passed, so that a TAK
  client never lets it go stale while it exists;
- a delete (`delete_event`) for an entity no longer handed in, once; an alert (a marker with
  an `emergency`) is cancelled first (`cancel_event`: same uid, ``b-a-o-can``, ``<emergency
  cancel="true">``, as ATAK cancels its own 911 alert), so a TAK client ends the alarm, not
  only the marker.

An entity whose uid, type or position is not what TAK accepts is the caller's bug, not bad
input: markers are made by the gateway from validated records.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from wm_cot.cot import CotEvent, delete_event

MIN_GAP_S = 2.0
REFRESH_FRACTION = 0.5
CANCEL_TYPE = "b-a-o-can"  # ATAK's "emergency cancelled" (its uid is the alert's)


@dataclass(frozen=True)
class Marker:
    """What TAK shows of one entity of the world model."""

    uid: str
    type: str
    lat: float
    lon: float
    stale_s: float  # how long TAK keeps it without a new event
    callsign: str | None = None
    role: str | None = None
    remarks: str | None = None
    how: str = "m-g"
    link: str | None = None  # who produced it (an alert: its member's marker; relation p-p)
    emergency: str | None = None  # an alert ("911 Alert"): cancelled when it is removed
    course: float | None = None  # degrees true
    image: bytes | None = field(default=None, repr=False)  # a JPEG thumbnail

    def event(self, now: float) -> CotEvent:
        return CotEvent(self.uid, self.type, now, now, now + self.stale_s, self.lat, self.lon,
                        how=self.how, callsign=self.callsign, role=self.role,
                        remarks=self.remarks, link=self.link, link_relation=self._relation(),
                        emergency=self.emergency, course=self.course,
                        image=self.image)  # fmt: skip

    def cancel_event(self, now: float) -> CotEvent:
        """The alert's end, as TAK clients take it (sent before its delete)."""
        return CotEvent(self.uid, CANCEL_TYPE, now, now, now + self.stale_s, self.lat, self.lon,
                        how=self.how, callsign=self.callsign, link=self.link,
                        link_relation=self._relation(), emergency_cancel=True)  # fmt: skip

    def _relation(self) -> str | None:
        return None if self.link is None else "p-p"  # as ATAK links an alert to its sender


@dataclass
class _Sent:
    marker: Marker  # as last sent
    at: float


class Outbox:
    def __init__(self, min_gap_s: float = MIN_GAP_S, refresh_fraction: float = REFRESH_FRACTION):
        if min_gap_s < 0 or not 0 < refresh_fraction <= 1:
            raise ValueError("min_gap_s >= 0 and 0 < refresh_fraction <= 1")
        self.min_gap_s = min_gap_s
        self.refresh_fraction = refresh_fraction
        self._sent: dict[str, _Sent] = {}
        self._pending: dict[str, Marker] = {}  # changed within the gap: sent when it ends

    def update(self, markers: Iterable[Marker], now: float) -> list[CotEvent]:
        """The events to send now, given every entity that exists now."""
        current = {marker.uid: marker for marker in markers}
        events: list[CotEvent] = []
        for uid, marker in current.items():
            sent = self._sent.get(uid)
            if sent is None:
                events.append(self._send(marker, now))
            elif marker != sent.marker:
                if now - sent.at >= self.min_gap_s:
                    events.append(self._send(marker, now))
                else:
                    self._pending[uid] = marker
            elif now - sent.at >= sent.marker.stale_s * self.refresh_fraction:
                events.append(self._send(marker, now))
        for uid in [uid for uid in self._sent if uid not in current]:
            gone = self._sent.pop(uid).marker
            self._pending.pop(uid, None)
            if gone.emergency is not None:
                events.append(gone.cancel_event(now))
            events.append(delete_event(uid, now, gone.lat, gone.lon))
        return events

    def due(self, now: float) -> float | None:
        """When `update` next has something to send for the entities it holds (a change held
        back by the gap, or a refresh), for the caller's timer; None: nothing held."""
        times = [self._sent[uid].at + self.min_gap_s for uid in self._pending]
        times += [s.at + s.marker.stale_s * self.refresh_fraction for s in self._sent.values()]
        return min(times) if times else None

    def _send(self, marker: Marker, now: float) -> CotEvent:
        self._sent[marker.uid] = _Sent(marker, now)
        self._pending.pop(marker.uid, None)
        return marker.event(now)
