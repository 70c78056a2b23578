"""The outbox on a virtual clock: changes at once but at most every gap, refreshes before TAK
lets a marker go stale, deletes once; properties over random runs."""

from __future__ import annotations

import itertools
from dataclasses import replace

from hypothesis import given
from hypothesis import strategies as st

from wm_cot.cot import DELETE_TYPE, encode_xml, parse_xml
from wm_cot.outbox import CANCEL_TYPE, Marker, Outbox

POI = Marker("wm.poi.1", "b-m-p-s-m", 48.1, 11.5, stale_s=600.0, callsign="POI 1 door")
ROBOT = Marker("wm.node.mapper", "a-f-G-E-V", 48.1, 11.5, stale_s=30.0, callsign="mapper")


def test_a_new_marker_is_sent_at_once_then_only_to_refresh_it() -> None:
    box = Outbox()
    (event,) = box.update([POI], 100.0)
    assert (event.uid, event.stale) == ("wm.poi.1", 700.0)
    assert box.update([POI], 101.0) == []
    assert box.update([POI], 399.0) == []  # half its stale time not yet passed
    (again,) = box.update([POI], 400.0)
    assert again.uid == "wm.poi.1" and again.stale == 1000.0
    assert box.due(400.0) == 700.0


def test_a_moving_robot_is_one_event_per_gap_with_its_latest_position() -> None:
    box = Outbox(min_gap_s=2.0)
    sent = []
    for step in range(101):  # 10 s at 10 Hz
        now = 50.0 + step / 10
        moved = replace(ROBOT, lat=48.1 + step * 1e-6)
        sent += [(now, e.lat) for e in box.update([moved], now)]
    times = [t for t, _ in sent]
    assert len(times) == 6 and all(b - a >= 2.0 - 1e-9 for a, b in itertools.pairwise(times))
    assert sent[-1][1] == 48.1 + 100 * 1e-6  # the last position, sent when the gap ended
    held = replace(ROBOT, lat=49.0)
    assert box.update([held], 60.5) == [] and box.due(60.5) == 62.0


def test_a_marker_gone_is_deleted_once_as_tak_expects() -> None:
    box = Outbox()
    box.update([POI, ROBOT], 10.0)
    (delete,) = box.update([ROBOT], 11.0)
    assert delete.type == DELETE_TYPE and delete.link == "wm.poi.1" and delete.force_delete
    back = parse_xml(encode_xml(delete))
    assert (back.type, back.link, back.force_delete) == (DELETE_TYPE, "wm.poi.1", True)
    assert box.update([ROBOT], 12.0) == []
    (again,) = box.update([ROBOT, POI], 13.0)  # designated again: a new marker
    assert again.uid == "wm.poi.1" and again.type == POI.type


moves = st.lists(
    st.tuples(st.floats(0.01, 3.0), st.sets(st.integers(0, 4)), st.integers(0, 3)),
    min_size=1, max_size=60,
)  # fmt: skip


@given(moves)
def test_no_marker_is_sent_twice_within_the_gap_and_the_latest_state_goes_out(
    run: list[tuple[float, set[int], int]],
) -> None:
    box = Outbox(min_gap_s=2.0, refresh_fraction=0.5)
    now, last_sent, latest = 0.0, {}, {}
    for dt, present, shift in run:
        now += dt
        markers = [replace(ROBOT, uid=f"r{i}", lat=48.0 + shift * 1e-5 + i * 1e-3) for i in present]
        for event in box.update(markers, now):
            if event.type == DELETE_TYPE:
                assert event.link not in {m.uid for m in markers}
                last_sent.pop(event.link, None)
                continue
            assert now - last_sent.get(event.uid, -1e9) >= 2.0 - 1e-9
            last_sent[event.uid] = now
            latest[event.uid] = event.lat
        for marker in markers:
            assert marker.uid in last_sent  # every marker present has been sent
    # once the gap has passed, what went out last is what exists
    final = box.update(markers, now + 2.0)
    for event in final:
        latest[event.uid] = event.lat
    assert {m.uid: m.lat for m in markers} == {u: latest[u] for u in (m.uid for m in markers)}


ALERT = Marker("wm.t1.alert.op-01", "b-a-o-tbl", 48.1, 11.5, stale_s=120.0, callsign="op 1",
               link="wm.t1.node.op-01", emergency="911 Alert")  # fmt: skip


def test_an_alert_cleared_is_cancelled_then_deleted() -> None:
    box = Outbox()
    (raised,) = box.update([ALERT], 10.0)
    assert (raised.type, raised.emergency, raised.link) == ("b-a-o-tbl", "911 Alert",
                                                            "wm.t1.node.op-01")  # fmt: skip
    cancel, delete = box.update([], 11.0)
    assert (cancel.uid, cancel.type, cancel.emergency_cancel) == (ALERT.uid, CANCEL_TYPE, True)
    assert (delete.type, delete.link) == (DELETE_TYPE, ALERT.uid)
    back = parse_xml(encode_xml(cancel))  # what a TAK client reads
    assert (back.uid, back.type, back.emergency_cancel) == (ALERT.uid, CANCEL_TYPE, True)
    assert box.update([], 12.0) == []
    box.update([POI], 13.0)
    (poi_delete,) = box.update([], 14.0)  # no alert: no cancel
    assert poi_delete.type == DELETE_TYPE


@given(moves)
def test_an_alert_is_cancelled_exactly_when_it_is_deleted(
    run: list[tuple[float, set[int], int]],
) -> None:
    box = Outbox(min_gap_s=2.0)
    now, shown = 0.0, set()
    for dt, present, shift in run:
        now += dt
        alerts = [replace(ALERT, uid=f"a{i}", lat=48.0 + shift * 1e-5) for i in present]
        events = box.update(alerts, now)
        neighbours = zip([None, *events], events, [*events[1:], None], strict=False)
        for before, event, after in neighbours:
            if event.type == CANCEL_TYPE:
                assert event.uid in shown and event.uid not in present_uids(alerts)
                assert after is not None and (after.type, after.link) == (DELETE_TYPE, event.uid)
            elif event.type == DELETE_TYPE:  # every alert deleted was cancelled just before
                assert before is not None and (before.type, before.uid) == (CANCEL_TYPE,
                                                                            event.link)  # fmt: skip
                shown.discard(event.link)
            else:
                shown.add(event.uid)
        assert shown == present_uids(alerts)


def present_uids(markers: list[Marker]) -> set[str]:
    return {marker.uid for marker in markers}
