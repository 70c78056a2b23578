"""What TAK sends in, on a virtual clock: PLIs become TAK users, markers proposals, emergencies
alerts; echoes, stale, far and unknown events are dropped and counted; the rate and count
bounds hold and a user's last PLI is never lost; everything validates against the ontology."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wm_cot.cot import CotEvent, delete_event, encode_xml, parse_xml
from wm_cot.geo import MapOrigin, to_geo, to_map
from wm_cot.intake import (
    Intake,
    Intent,
    TakAlert,
    TakProposal,
    TakProposalGone,
    TakUser,
    TakUserGone,
    tak_id,
    user_info,
    user_location,
)
from wm_cot.mapping import course
from wmds.services import ontology as o

ORIGIN = MapOrigin(48.137, 11.575, 30.0)
NOW = 1_800_000_000.0
UID = "ANDROID-0123456789abcdef"


def pli(
    x: float = 10.0,
    y: float = 20.0,
    *,
    uid: str = UID,
    at: float = NOW,
    stale_s: float = 120.0,
    course: float | None = None,
    **fields: object,
) -> CotEvent:
    lat, lon = to_geo(ORIGIN, x, y)
    event = CotEvent(uid, "a-f-G-U-C", at, at, at + stale_s, lat, lon, how="m-g",
                     callsign="BRAVO", role="Team Member", course=course)  # fmt: skip
    return replace(event, **fields)  # type: ignore[arg-type]


def marker(
    x: float = 5.0, y: float = -5.0, *, uid: str = "mk-1", at: float = NOW, **fields: object
) -> CotEvent:
    lat, lon = to_geo(ORIGIN, x, y)
    event = CotEvent(uid, "b-m-p-s-m", at, at, at + 600.0, lat, lon, how="h-g-i-g-o",
                     callsign="door", link=UID, link_relation="p-p")  # fmt: skip
    return replace(event, **fields)  # type: ignore[arg-type]


def emergency(*, at: float = NOW, cancel: bool = False, link: str | None = UID) -> CotEvent:
    lat, lon = to_geo(ORIGIN, 10.0, 20.0)
    if cancel:  # as ATAK cancels: the same uid, no link
        return CotEvent(f"{UID}-9-1-1", "b-a-o-can", at, at, at + 10.0, lat, lon, how="h-e",
                        emergency_cancel=True)  # fmt: skip
    return CotEvent(f"{UID}-9-1-1", "b-a-o-tbl", at, at, at + 10.0, lat, lon, how="h-e",
                    callsign="BRAVO-Alert", link=link, link_relation="p-p",
                    emergency="911 Alert")  # fmt: skip


def test_a_pli_is_a_tak_user_in_the_map_frame_that_validates() -> None:
    intake = Intake("t1", ORIGIN)
    (user,) = intake.receive(pli(12.5, -40.25, course=75.0), NOW)
    assert isinstance(user, TakUser)
    assert user.node_id == tak_id(UID) == o.TAK_PREFIX + user.node_id[4:]
    assert len(user.node_id) == 16 and user.callsign == "BRAVO" and user.uid == UID
    assert math.hypot(user.x - 12.5, user.y + 40.25) < 1e-6
    assert course(ORIGIN, user.heading) == pytest.approx(75.0)
    info, where = user_info(user), user_location(user, stamp_ms=1)
    o.check(o.TEAM, o.info_key(user.node_id), info)
    o.check(o.POSITIONS, o.location_key(user.node_id), where)
    assert (info.role, info.name, where.x) == ("tak", "BRAVO", user.x)
    assert intake.counters["users"] == 1
    (still,) = Intake("t1", ORIGIN).receive(pli(), NOW)  # another gateway: the same member
    assert isinstance(still, TakUser) and still.node_id == user.node_id


def test_a_pli_through_xml_as_a_tak_client_sends_it() -> None:
    data = encode_xml(pli(-850.0, 1200.0, course=10.0))
    (user,) = Intake("t1", ORIGIN).receive(parse_xml(data), NOW)
    assert isinstance(user, TakUser) and math.hypot(user.x + 850.0, user.y - 1200.0) < 0.02


@pytest.mark.parametrize(
    ("event", "counter"),
    [
        (pli(uid="wm.t1.node.op-01"), "echo"),
        (pli(at=NOW - 200.0), "stale"),
        (pli(lat=-48.0, lon=-60.0), "out_of_bounds"),  # the other side of the earth
        (pli(type="a-h-G"), "unsupported_type"),  # a hostile track: nobody's own position
        (pli(callsign=None), "unsupported_type"),
        (pli(type="a-f-A", role=None), "unsupported_type"),  # an aircraft feed, no group
        (pli(type="u-d-r"), "unsupported_type"),
        (delete_event("nobody", NOW), "unknown_delete"),
        (replace(emergency(), uid="x", link=None), "unknown_sender"),
    ],
)
def test_what_is_dropped_is_counted(event: CotEvent, counter: str) -> None:
    intake = Intake("t1", ORIGIN)
    assert intake.receive(event, NOW) == []
    assert intake.counters[counter] == 1
    assert sum(intake.counters.values()) == 1


def test_a_marker_is_a_proposal_from_its_sender_until_deleted() -> None:
    intake = Intake("t1", ORIGIN)
    intake.receive(pli(), NOW)
    (proposal,) = intake.receive(marker(), NOW)
    assert isinstance(proposal, TakProposal) and proposal.proposal_id == tak_id("mk-1")
    value = proposal.proposal
    o.check(o.POIS, o.proposal_key(proposal.proposal_id), value)
    assert (value.label, value.callsign, value.uid, value.source) == ("door", "BRAVO", "mk-1",
                                                                      "tak")  # fmt: skip
    assert math.hypot(value.x - 5.0, value.y + 5.0) < 1e-6
    assert intake.receive(marker(at=NOW + 5), NOW + 5) == []  # sent again, unchanged
    placed = marker(uid="mk-2", type="a-h-G", callsign=None, remarks="sniper", link=None,
                    parent_callsign="ALPHA")  # fmt: skip
    (hostile,) = intake.receive(placed, NOW + 5)
    assert isinstance(hostile, TakProposal)
    assert (hostile.proposal.label, hostile.proposal.callsign) == ("sniper", "ALPHA")
    (gone,) = intake.receive(delete_event("mk-1", NOW + 6), NOW + 6)
    assert gone == TakProposalGone(tak_id("mk-1"))
    assert intake.counters["proposals"] == 2 and intake.counters["deletes"] == 1


def test_an_emergency_is_an_alert_and_its_cancel_ends_it() -> None:
    intake = Intake("t1", ORIGIN, min_interval_s=1.0)
    intake.receive(pli(), NOW)
    (raised,) = intake.receive(emergency(), NOW + 2)
    assert raised == TakAlert(tak_id(UID), "BRAVO", True, "911 Alert (TAK)")
    o.check(o.ALERTS, o.alert_key(raised.node_id), {"active": True, "reason": raised.reason})
    assert intake.receive(emergency(at=NOW + 2.5, cancel=True), NOW + 2.5) == []  # held
    (ended,) = intake.expire(NOW + 3)  # the latest held goes out: the alarm is over
    assert isinstance(ended, TakAlert) and not ended.active and ended.node_id == tak_id(UID)


def test_an_emergency_from_a_user_not_heard_yet_brings_them_in() -> None:
    intake = Intake("t1", ORIGIN)
    user, alert = intake.receive(emergency(), NOW)
    assert isinstance(user, TakUser) and user.callsign == "BRAVO" and user.node_id == tak_id(UID)
    assert isinstance(alert, TakAlert) and alert.active and alert.node_id == user.node_id
    cancelled = Intake("t1", ORIGIN)  # a cancel alone is nobody's
    assert cancelled.receive(emergency(cancel=True), NOW) == []
    assert cancelled.counters["unknown_sender"] == 1


def test_a_fast_user_is_rate_limited_but_its_last_pli_is_not_lost() -> None:
    intake = Intake("t1", ORIGIN, min_interval_s=1.0)
    assert len(intake.receive(pli(0.0, 0.0), NOW)) == 1
    for step in range(1, 5):
        assert intake.receive(pli(float(step), 0.0, at=NOW + step / 10), NOW + step / 10) == []
    assert intake.counters["rate_limited"] == 4
    assert intake.due() == NOW + 1.0
    assert intake.expire(NOW + 0.9) == []
    (last,) = intake.expire(NOW + 1.0)
    assert isinstance(last, TakUser) and last.x == pytest.approx(4.0)
    assert intake.due() == pytest.approx(NOW + 0.4 + 120.0)  # nothing held: its last PLI stale


def test_users_go_stale_once_and_bounds_hold() -> None:
    intake = Intake("t1", ORIGIN, max_users=2, max_proposals=1)
    for n in range(3):
        intake.receive(pli(uid=f"u{n}", stale_s=30.0 + n), NOW)
    assert intake.counters["too_many_users"] == 1
    intake.receive(marker(uid="m1"), NOW)
    assert intake.receive(marker(uid="m2"), NOW) == []
    assert intake.counters["too_many_proposals"] == 1
    assert intake.due() == NOW + 30.0
    assert intake.expire(NOW + 30.0) == [TakUserGone(tak_id("u0"))]
    assert intake.expire(NOW + 31.5) == [TakUserGone(tak_id("u1"))]
    assert intake.expire(NOW + 100.0) == [] and intake.due() is None
    (back,) = intake.receive(pli(uid="u2", at=NOW + 100), NOW + 100)  # room again
    assert isinstance(back, TakUser)


def test_texts_are_trimmed_to_the_ontology() -> None:
    intake = Intake("t1", ORIGIN)
    (proposal,) = intake.receive(marker(callsign=None, remarks="x " * 999), NOW)
    assert isinstance(proposal, TakProposal) and len(proposal.proposal.label) <= o.TEXT_MAX


# -- properties on a virtual clock -------------------------------------------------------------

steps = st.lists(
    st.tuples(
        st.floats(0.0, 40.0),  # seconds since the last step
        st.sampled_from(["pli", "marker", "delete", "alert", "cancel", "expire"]),
        st.integers(0, 4),  # which TAK client
        st.floats(-3000.0, 3000.0), st.floats(-3000.0, 3000.0),  # where
        st.floats(0.0, 359.99),  # course
    ),
    max_size=60,
)  # fmt: skip


def event_for(kind: str, who: int, x: float, y: float, heading: float, at: float) -> CotEvent:
    uid = f"ANDROID-{who}"
    if kind == "pli":
        return pli(x, y, uid=uid, at=at, stale_s=60.0, course=heading, callsign=f"user {who}")
    if kind == "marker":
        return marker(x, y, uid=f"mk-{who}", at=at, link=uid)
    if kind == "delete":
        return delete_event(f"mk-{who}", at)
    lat, lon = to_geo(ORIGIN, x, y)
    if kind == "alert":
        return CotEvent(f"{uid}-9-1-1", "b-a-o-tbl", at, at, at + 10, lat, lon, link=uid,
                        callsign=f"user {who}-Alert", emergency="911 Alert")  # fmt: skip
    return CotEvent(f"{uid}-9-1-1", "b-a-o-can", at, at, at + 10, lat, lon, emergency_cancel=True)


def check_valid(intent: Intent) -> None:
    if isinstance(intent, TakUser):
        o.check(o.TEAM, o.info_key(intent.node_id), user_info(intent))
        o.check(o.POSITIONS, o.location_key(intent.node_id), user_location(intent, 1))
    elif isinstance(intent, TakAlert):
        o.check(o.ALERTS, o.alert_key(intent.node_id),
                {"active": intent.active, "reason": intent.reason})  # fmt: skip
    elif isinstance(intent, TakProposal):
        o.check(o.POIS, o.proposal_key(intent.proposal_id), intent.proposal)
    elif isinstance(intent, TakProposalGone):
        o.proposal_key(intent.proposal_id)
    else:
        o.info_key(intent.node_id)


@given(steps, st.integers(1, 3), st.integers(1, 3))
def test_every_intent_validates_bounds_hold_last_pli_wins_and_users_go_once(
    run: list[tuple[float, str, int, float, float, float]], max_users: int, max_proposals: int
) -> None:
    intake = Intake("t1", ORIGIN, max_users=max_users, max_proposals=max_proposals,
                    min_interval_s=1.0)  # fmt: skip
    now = NOW
    users: dict[str, TakUser] = {}  # present, as last returned
    proposals: set[str] = set()
    last_out: dict[tuple[type, str], float] = {}
    latest_pli: dict[str, tuple[float, float]] = {}  # node id -> of the last PLI taken or held
    for dt, kind, who, x, y, heading in run:
        now += dt
        if kind == "expire":
            out = intake.expire(now)
        else:
            event = event_for(kind, who, x, y, heading, now)
            out = intake.receive(event, now)
        for intent in out:
            check_valid(intent)
            if isinstance(intent, TakUserGone):
                assert users.pop(intent.node_id, None) is not None  # gone once, and was there
                latest_pli.pop(intent.node_id, None)
                last_out.pop((TakUser, intent.node_id), None)
                last_out.pop((TakAlert, intent.node_id), None)
                continue
            if isinstance(intent, TakProposalGone):
                proposals.discard(intent.proposal_id)
                last_out.pop((TakProposal, intent.proposal_id), None)
                continue
            entity = intent.node_id if not isinstance(intent, TakProposal) else intent.proposal_id
            previous = last_out.get((type(intent), entity))
            assert previous is None or now - previous >= 1.0 - 1e-9  # one per interval
            last_out[(type(intent), entity)] = now
            if isinstance(intent, TakUser):
                users[intent.node_id] = intent
            elif isinstance(intent, TakProposal):
                proposals.add(intent.proposal_id)
            else:
                assert intent.node_id in users  # an alert is a user's
        assert len(users) <= max_users and len(proposals) <= max_proposals
        if kind == "pli" and tak_id(f"ANDROID-{who}") in users:
            latest_pli[tak_id(f"ANDROID-{who}")] = to_map(ORIGIN, *to_geo(ORIGIN, x, y))
    # an interval later, what each present user shows is its last PLI
    for intent in intake.expire(now + 1.0):
        if isinstance(intent, TakUser):
            users[intent.node_id] = intent
        elif isinstance(intent, TakUserGone):
            users.pop(intent.node_id)
            latest_pli.pop(intent.node_id, None)
    for node_id, (x, y) in latest_pli.items():
        if node_id in users:
            assert math.hypot(users[node_id].x - x, users[node_id].y - y) < 1e-6
    # and every user goes once when its PLI is stale
    gone = [i.node_id for i in intake.expire(now + 1000.0) if isinstance(i, TakUserGone)]
    assert sorted(gone) == sorted(users) and intake.expire(now + 2000.0) == []
