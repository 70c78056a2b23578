"""What TAK sends in (sans-IO): `Intake` turns CoT events from TAK clients into `Intent`s, what
the gateway writes to the world model (a TAK user, a proposal, an alert, or their end).

Classified by type and ``how`` as ATAK sends them (docs/cot.md "What TAK sends in"):

- a PLI, a TAK user's own position: a friendly atom (``a-f-*``) that is not placed by hand
  (``how`` ``m-*`` or ``h-e``), with a callsign and a group role (or of ATAK's self type
  ``a-f-G-U-C*`` without one) -> `TakUser`, until its ``stale`` passes (`expire`) or TAK deletes
  it -> `TakUserGone`;
- a marker a TAK user placed: a point (``b-m-p-*``) or an atom placed by hand (``a-*`` with
  ``how`` ``h-g-i-g-o``) -> `TakProposal`; its delete (``t-x-d-d`` linking it) ->
  `TakProposalGone`;
- an emergency (``b-a-o-tbl`` 911, ``b-a-o-pan`` ring the bell, ``b-a-o-opn`` troops in
  contact, ``b-a-o-c`` custom, ``b-a-g`` geo-fence breached), ATAK's ``<sender uid>-9-1-1``
  linked to its sender -> `TakAlert` (active) for the sender; ``b-a-o-can`` or ``<emergency
  cancel="true">`` -> `TakAlert` (not active). An emergency from a TAK user not heard yet also
  brings the user in, at the emergency's point.

Ids are ``tak-`` and 12 hex digits of the SHA-256 of the TAK uid, so two gateways hearing the
same TAK user write the same member. Everything returned validates against the ontology.

Bounds: per entity at most one intent every `min_interval_s` (a later event is held, and the
latest one held goes out on the first `receive` or `expire` after the interval: a user's last
PLI is never lost), at most `max_users` TAK users and `max_proposals` proposals (new ones beyond
are dropped), texts trimmed to `o.TEXT_MAX`. What is dropped is counted in `counters`.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

from wm_cot.cot import DELETE_TYPE, CotEvent
from wm_cot.geo import MapOrigin, to_map
from wm_cot.outbox import CANCEL_TYPE
from wmds.services import ontology as o

EMERGENCIES = {
    "b-a-o-tbl": "911 Alert",
    "b-a-o-pan": "Ring The Bell",
    "b-a-o-opn": "Troops In Contact",
    "b-a-o-c": "Custom",
    "b-a-g": "Geo-fence Breached",
}
ALERT_SUFFIX = "-9-1-1"  # ATAK's emergency uid: the sender's uid and this
PLACED = "h-g-i-g-o"  # how: placed by a person on a map
SELF_TYPE = "a-f-G-U-C"
USER_STALE_MAX_S = 900.0  # a PLI claiming to hold longer (ATAK's say minutes) holds this long
# Stable counter names (docs/cot.md): what was taken, and what was dropped and why.
TAKEN = ("users", "proposals", "alerts", "deletes")
DROPPED = ("echo", "stale", "out_of_bounds", "unsupported_type", "rate_limited", "unchanged",
           "too_many_users", "too_many_proposals", "too_many_alerts", "unknown_sender",
           "unknown_delete")  # fmt: skip
ALERTS_PER_USER = 4  # emergency uids remembered per TAK user, at most (a bound on memory)


@dataclass(frozen=True)
class TakUser:
    """A TAK user where it is: heading in radians counter-clockwise from +x (as o.Location)."""

    node_id: str
    callsign: str
    x: float
    y: float
    heading: float
    uid: str  # the TAK client's own


@dataclass(frozen=True)
class TakUserGone:
    node_id: str


@dataclass(frozen=True)
class TakAlert:
    node_id: str
    callsign: str
    active: bool
    reason: str


@dataclass(frozen=True)
class TakProposal:
    proposal_id: str
    proposal: o.PoiProposal


@dataclass(frozen=True)
class TakProposalGone:
    proposal_id: str


Intent = TakUser | TakUserGone | TakAlert | TakProposal | TakProposalGone


def tak_id(uid: str) -> str:
    """The node id (or proposal id) of the TAK entity `uid`: the same on every gateway."""
    return o.TAK_PREFIX + hashlib.sha256(uid.encode()).hexdigest()[:12]


def user_info(user: TakUser, jaus_id: str = "0.0.0") -> o.NodeInfo:
    """The team /nodes/N/info a gateway writes for `user` (role ``tak``)."""
    key = o.info_key(user.node_id)
    return o.build(o.NodeInfo, o.TEAM, key, name=user.callsign, role="tak", jaus_id=jaus_id)


def user_location(user: TakUser, stamp_ms: int) -> o.Location:
    """The positions /nodes/N/location a gateway writes for `user`."""
    key = o.location_key(user.node_id)
    return o.build(o.Location, o.POSITIONS, key, x=user.x, y=user.y, heading=user.heading,
                   source="self-located", stamp_ms=stamp_ms)  # fmt: skip


@dataclass
class _Gate:
    """One entity's rate limit: when its last intent went out, the latest held back since."""

    at: float
    held: list[Intent] = field(default_factory=list)


@dataclass
class _User:
    uid: str
    callsign: str
    stale: float  # of its latest PLI (taken or held)
    last: TakUser | None = None  # as last returned


class Intake:
    def __init__(
        self,
        team: str,
        origin: MapOrigin,
        *,
        max_users: int = 64,
        max_proposals: int = 256,
        min_interval_s: float = 1.0,
    ) -> None:
        if max_users < 0 or max_proposals < 0 or min_interval_s < 0:
            raise ValueError("max_users, max_proposals and min_interval_s must be >= 0")
        self.team = team
        self.origin = origin
        self.max_users = max_users
        self.max_proposals = max_proposals
        self.min_interval_s = min_interval_s
        self.counters: dict[str, int] = dict.fromkeys(TAKEN + DROPPED, 0)
        self._echo = f"wm.{team}."
        self._users: dict[str, _User] = {}  # node id ->
        self._proposals: dict[str, TakProposal | None] = {}  # TAK uid -> as last returned
        self._alerts: dict[str, str] = {}  # an emergency's uid -> its sender's node id
        self._gates: dict[str, _Gate] = {}  # entity (user, proposal, alert) ->

    # -- the gateway's calls -------------------------------------------------------------------

    def receive(self, event: CotEvent, now: float) -> list[Intent]:
        """What to write for `event`, heard at `now` (wall clock, epoch seconds, as CoT's
        times), after what was held back and is due now."""
        out = self._release(now)
        if self.is_echo(event.uid):
            self._count("echo")
        elif event.stale <= now:
            self._count("stale")
        elif event.type == DELETE_TYPE:
            out += self._delete(event)
        elif event.type in EMERGENCIES or event.type == CANCEL_TYPE or event.emergency_cancel:
            out += self._emergency(event, now)
        elif event.type.startswith("b-m-p-") or (event.type.startswith("a-") and
                                                 event.how == PLACED):  # fmt: skip
            out += self._marker(event, now)
        elif _is_pli(event):
            out += self._pli(event, now)
        else:
            self._count("unsupported_type")
        return out

    def expire(self, now: float) -> list[Intent]:
        """What is due at `now`: what was held back, and the users whose last PLI went stale
        (each gone once)."""
        out = self._release(now)
        for node_id in [n for n, user in self._users.items() if user.stale <= now]:
            out.append(self._forget_user(node_id))
        return out

    def is_echo(self, uid: str) -> bool:
        """Whether `uid` is one of this team's own markers (any gateway's of the team)."""
        return uid.startswith(self._echo)

    def holds_user(self, node_id: str) -> bool:
        """Whether `node_id` is a TAK user heard here and not gone."""
        return node_id in self._users

    def due(self) -> float | None:
        """When `expire` next has something (a held intent, a user going stale); None: never."""
        times = [gate.at + self.min_interval_s for gate in self._gates.values() if gate.held]
        times += [user.stale for user in self._users.values()]
        return min(times) if times else None

    # -- kinds of events -----------------------------------------------------------------------

    def _pli(self, event: CotEvent, now: float) -> list[Intent]:
        node_id = tak_id(event.uid)
        point = self._point(event)
        if point is None:
            return []
        user = self._users.get(node_id)
        if user is None:
            if len(self._users) >= self.max_users:
                self._count("too_many_users")
                return []
            user = self._users[node_id] = _User(event.uid, "", now)
        user.callsign = _text(event.callsign or "") or node_id
        user.stale = max(user.stale, min(event.stale, now + USER_STALE_MAX_S))
        heading = 0.0 if event.course is None else _heading(self.origin, event.course)
        intent = TakUser(node_id, user.callsign, point[0], point[1], heading, event.uid)
        return self._gate(node_id, [intent], now, "users")

    def _marker(self, event: CotEvent, now: float) -> list[Intent]:
        if event.uid not in self._proposals and len(self._proposals) >= self.max_proposals:
            self._count("too_many_proposals")
            return []
        point = self._point(event)
        if point is None:
            return []
        sender = self._users.get(tak_id(event.link)) if event.link is not None else None
        label = _text(event.callsign or "") or _text(event.remarks or "") or "TAK marker"
        proposal = o.build(o.PoiProposal, o.POIS, o.proposal_key(tak_id(event.uid)),
                           x=point[0], y=point[1], label=label,
                           callsign=sender.callsign if sender is not None
                           else _text(event.parent_callsign or ""),
                           uid=event.uid)  # fmt: skip
        self._proposals.setdefault(event.uid, None)
        intent = TakProposal(tak_id(event.uid), proposal)
        return self._gate(tak_id(event.uid), [intent], now, "proposals")

    def _emergency(self, event: CotEvent, now: float) -> list[Intent]:
        active = not (event.type == CANCEL_TYPE or event.emergency_cancel)
        sender = self._sender(event)
        if sender is None:
            self._count("unknown_sender")
            return []
        node_id = tak_id(sender)
        out: list[Intent] = []
        user = self._users.get(node_id)
        if user is None:
            if not active:  # the end of an alert nobody here raised
                self._count("unknown_sender")
                return []
            # An emergency from a user not heard yet brings them in, where the alarm is.
            caller = (event.callsign or "").removesuffix("-Alert")
            out += self._pli(CotEvent(sender, SELF_TYPE, event.time, event.start, event.stale,
                                      event.lat, event.lon, callsign=caller, course=event.course,
                                      role="Team Member"), now)  # fmt: skip
            user = self._users.get(node_id)
            if user is None:  # refused: out of bounds, or too many users
                return out
        if event.uid not in self._alerts and (
            len(self._alerts) >= ALERTS_PER_USER * max(1, len(self._users))
        ):
            self._count("too_many_alerts")
            return out
        self._alerts[event.uid] = node_id
        kind = event.emergency or EMERGENCIES.get(event.type, "Emergency")
        said = (event.remarks or "").strip()
        reason = _text(f"{kind} (TAK): {said}" if said else f"{kind} (TAK)")
        intent = TakAlert(node_id, user.callsign, active, reason if active else "cancelled (TAK)")
        return out + self._gate(f"{node_id}/alert", [intent], now, "alerts")

    def _delete(self, event: CotEvent) -> list[Intent]:
        target = event.link
        if target is not None and target in self._proposals:
            del self._proposals[target]
            self._gates.pop(tak_id(target), None)
            self._count("deletes")
            return [TakProposalGone(tak_id(target))]
        if target is not None and tak_id(target) in self._users:
            self._count("deletes")
            return [self._forget_user(tak_id(target))]
        self._count("unknown_delete")
        return []

    # -- the parts -----------------------------------------------------------------------------

    def _sender(self, event: CotEvent) -> str | None:
        """The TAK uid whose alert `event` is: its link, else who raised it before, else ATAK's
        ``<uid>-9-1-1``."""
        if event.link is not None and event.link != event.uid:
            return None if event.link.startswith(self._echo) else event.link
        known = self._alerts.get(event.uid)
        if known is not None and known in self._users:
            return self._users[known].uid
        if event.uid.endswith(ALERT_SUFFIX) and len(event.uid) > len(ALERT_SUFFIX):
            return event.uid.removesuffix(ALERT_SUFFIX)
        return None

    def _point(self, event: CotEvent) -> tuple[float, float] | None:
        x, y = to_map(self.origin, event.lat, event.lon)
        if not (abs(x) <= o.COORD_MAX and abs(y) <= o.COORD_MAX):
            self._count("out_of_bounds")
            return None
        return x, y

    def _gate(self, entity: str, intents: list[Intent], now: float, taken: str) -> list[Intent]:
        """`intents` for `entity` now, or held until its interval has passed."""
        gate = self._gates.get(entity)
        if gate is not None and now - gate.at < self.min_interval_s:
            gate.held = intents
            self._count("rate_limited")
            return []
        self._gates[entity] = _Gate(now)
        return self._emit(intents, taken)

    def _release(self, now: float) -> list[Intent]:
        out: list[Intent] = []
        for gate in self._gates.values():
            if gate.held and now - gate.at >= self.min_interval_s:
                held, gate.held, gate.at = gate.held, [], now
                out += self._emit(held, _taken(held[0]))
        return out

    def _emit(self, intents: list[Intent], taken: str) -> list[Intent]:
        """What of `intents` changes what was returned last for the same entity."""
        out: list[Intent] = []
        for intent in intents:
            if isinstance(intent, TakUser):
                user = self._users.get(intent.node_id)
                if user is None:  # gone while it was held
                    continue
                if user.last == intent:
                    self._count("unchanged")
                    continue
                user.last = intent
            elif isinstance(intent, TakProposal):
                uid = intent.proposal.uid
                if uid not in self._proposals:  # deleted while it was held
                    continue
                if self._proposals[uid] == intent:
                    self._count("unchanged")
                    continue
                self._proposals[uid] = intent
            elif isinstance(intent, TakAlert) and intent.node_id not in self._users:
                continue
            self._count(taken)
            out.append(intent)
        return out

    def _forget_user(self, node_id: str) -> TakUserGone:
        self._users.pop(node_id)
        self._gates.pop(node_id, None)
        self._gates.pop(f"{node_id}/alert", None)
        for uid in [uid for uid, node in self._alerts.items() if node == node_id]:
            del self._alerts[uid]
        return TakUserGone(node_id)

    def _count(self, name: str) -> None:
        self.counters[name] += 1


def _is_pli(event: CotEvent) -> bool:
    return (
        event.type.startswith("a-f-")
        and (event.how.startswith("m-") or event.how == "h-e")
        and bool((event.callsign or "").strip())
        and (event.role is not None or event.type.startswith(SELF_TYPE))
    )


def _taken(intent: Intent) -> str:
    if isinstance(intent, TakUser):
        return "users"
    if isinstance(intent, TakProposal):
        return "proposals"
    return "alerts"


def _text(text: str) -> str:
    return " ".join(text.split())[: o.TEXT_MAX].strip()


def _heading(origin: MapOrigin, course: float) -> float:
    """The map-frame heading (radians counter-clockwise from +x, in (-pi, pi]) of a course in
    degrees true (`mapping.course` inverted)."""
    angle = math.radians(origin.heading + 90.0 - course)
    return math.atan2(math.sin(angle), math.cos(angle))
