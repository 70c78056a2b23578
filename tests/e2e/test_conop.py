"""The seed's concept of operations (CONOP) as an end-to-end test (issue 7, section 2).

Six real processes, each with its own node: the mapping robot (teleoperated by Operator 1's
keys: it does not explore), the surveillance robot, and four consoles (Operator 1 with the
mapper, Operator 2 with the surveyor, the System Commander, the Analyst), each a real
`ConsoleApp` driven headless through its own UI (key presses, the map cursor, clicks) by
tests/e2e/console_driver.py. The test walks CONOP steps 1-7 and checks, on every console that
should see it, that it happened (through what the consoles' screens show, and the robots'
acks shown on the operators' consoles):

1. everyone enters a self-location; O1 starts an alert, shown in every node view; O1 clears
   it; O2 starts one, the commander (after assuming command, which clearing needs) clears all;
2. the commander starts the operation: every indicator turns green;
3. O1 drives the mapper east along the corridor (w, then space): the map grows on every
   console, reaches the surveyor (it localises in it), the mapper's position moves on every map;
4. the commander designates two POIs; O1 and O2 see them; O2 sends the surveyor to one
   (g): its ack says it arrived;
5. O2 commands a snapshot (n): its thumbnail is on every console's map; the commander opens
   it (2, v), marks it (m), writes a title and notes, ticks Hazard, stores it (ctrl+s);
6. the analyst sees it in Stored Objects, opens it (e), updates the notes, saves; the
   commander sees the update;
7. the commander stops the operation: every indicator turns red.

`test_conop_with_the_analyst_cut_off` runs it again with faults: the analyst's console runs
in a network namespace of its own (tests/e2e/team.py `NamespaceNet`) and its link is set down
from step 4: nothing of steps 4-5 reaches it; the link heals (it catches up the snapshot and
the object); it is cut again while the commander and the analyst both edit the object in
their object editors; after the link heals both edits show as a conflict on every console,
the analyst resolves it in the conflict view (a merge), and every console holds one version.
Needs root and `ip netns` (skipped with the reason otherwise).

Every datagram stays on 127.0.0.1, or inside the namespaces the test made, on a private group.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.team import (
    Console,
    LoopbackNet,
    NamespaceNet,
    Team,
    eventually,
    namespaces_unavailable,
)

REPLICATE = 15.0  # s for something written on one node to show on another console
MAP_TIMEOUT = 25.0
ARRIVE_TIMEOUT = 45.0
HEAL_TIMEOUT = 40.0
BODY_BOUND_S = 110.0  # each test's steps (both tests with start-up: under 4 minutes)

# Where the people say they are (outside the building, here: in the corridor's west end).
SELF = {"o1": (1.0, 8.6), "o2": (1.0, 10.6), "commander": (0.6, 9.0), "analyst": (0.6, 10.0)}
# POI A: corridor floor 2 m east of the surveyor's spawn (1.5, 10.2), in the mapper's first
# scans; POI B further east. The mapper is driven east past both before the surveyor moves.
POI_A = (3.5, 10.2)
POI_B = (8.0, 9.5)
MAPPER_PAST_X = 5.5


# -- fixtures ----------------------------------------------------------------------------------


@pytest.fixture
def loopback_team(tmp_path: Path) -> Iterator[Team]:
    team = Team(tmp_path, LoopbackNet())
    team.start()
    try:
        yield team
    finally:
        team.close()


@pytest.fixture
def namespace_team(tmp_path: Path) -> Iterator[tuple[Team, NamespaceNet]]:
    why = namespaces_unavailable()
    if why is not None:
        pytest.skip(why)
    try:
        net = NamespaceNet()
    except RuntimeError as exc:
        pytest.skip(str(exc))
    try:
        team = Team(tmp_path, net)  # closes the namespaces with the processes
    except BaseException:
        net.close()
        raise
    team.start()
    try:
        yield team, net
    finally:
        team.close()


# -- checks on every console -------------------------------------------------------------------


def see(
    step: str,
    consoles: dict[str, Console],
    query: str,
    ok: Callable[[Any], bool],
    what: str,
    timeout: float = REPLICATE,
) -> dict[str, Any]:
    """Wait until `ok(answer to query)` holds on every console given; their answers."""
    seen = {}
    for name, console in consoles.items():

        def check(console: Console = console) -> tuple[bool, Any]:
            answer = console.query(query)
            return ok(answer), answer

        seen[name] = eventually(check, step, name, what, timeout)
    return seen


def node(nodes: list[dict[str, Any]], node_id: str) -> dict[str, Any] | None:
    return next((n for n in nodes if n["node_id"] == node_id), None)


def marker(markers: list[dict[str, Any]], kind: str) -> dict[str, Any] | None:
    return next((m for m in markers if m["kind"] == kind), None)


def obj(answer: dict[str, Any], object_id: str) -> dict[str, Any] | None:
    return next((o for o in answer["objects"] if o["id"] == object_id), None)


def pick_on_map(console: Console, point: tuple[float, float]) -> None:
    """The map cursor onto `point`, then Enter (a pick started by u, p, i)."""
    console.call({"cursor_to": list(point)})
    console.press("enter")


# -- the CONOP ---------------------------------------------------------------------------------


class Conop:
    """The steps, on a started team; `cut` / `heal` (fault run only) act on the analyst."""

    def __init__(self, team: Team, net: NamespaceNet | None = None) -> None:
        self.team = team
        self.net = net
        self.c = team.consoles
        self.o1, self.o2 = self.c["o1"], self.c["o2"]
        self.sc, self.an = self.c["commander"], self.c["analyst"]
        self.ids = {name: console.node_id for name, console in self.c.items()}
        self.robot_ids = {name: robot.node_id for name, robot in team.robots.items()}
        self.timings: dict[str, float] = {}
        self.object_id = ""
        self.snapshot_id = ""
        self.pois: dict[str, str] = {}

    def everyone_but(self, *names: str) -> dict[str, Console]:
        return {n: c for n, c in self.c.items() if n not in names}

    def timed(self, name: str, began: float) -> None:
        self.timings[name] = round(time.monotonic() - began, 1)

    # step 0: everyone sees everyone, and the mapper's first scans
    def step0_team_up(self) -> None:
        began = time.monotonic()
        everyone = {**self.ids, **self.robot_ids}
        see(
            "0 (team up)",
            self.c,
            "nodes",
            lambda ns: all(
                node(ns, i) is not None and node(ns, i)["shown"] for i in everyone.values()
            ),
            "every node of the team in the node view",
            30.0,
        )
        see(
            "0 (team up)",
            self.c,
            "map_known_cells",
            lambda n: n > 0,
            "the mapper's first map",
            MAP_TIMEOUT,
        )
        self.timed("0 team up", began)

    # step 1: self-locations and alerts
    def step1_positions_and_alerts(self) -> None:
        began = time.monotonic()
        picked: dict[str, tuple[float, float]] = {}
        for name, console in self.c.items():
            console.press("u")  # Update Position, then a click on the map (as in the seed)
            x, y = console.call({"click_map": list(SELF[name])})
            assert math.dist((x, y), SELF[name]) < 1.0, f"step 1: {name} clicked at ({x}, {y})"
            picked[name] = (x, y)
            if name == "analyst":
                console.press("1")  # back to Stored Objects
        for name, (x, y) in picked.items():
            person = self.ids[name]
            see(
                "1 (self-location)",
                self.c,
                "nodes",
                lambda ns, p=person, x=x, y=y: (
                    (n := node(ns, p)) is not None
                    and n["pose"] is not None
                    and n["pose"][2] == "manual"
                    and math.dist(n["pose"][:2], (x, y)) < 0.15
                ),
                f"{name}'s self-location at ({x:.2f}, {y:.2f})",
            )
            see(
                "1 (self-location)",
                self.c,
                "markers",
                lambda ms, p=person: any(m["key"] == p for m in ms),
                f"{name}'s marker on the map",
            )

        def alert_of(member: str, on: bool, reason: str = "") -> Callable[[Any], bool]:
            person = self.ids[member]
            return lambda ns: (
                (n := node(ns, person)) is not None
                and n["alert"] == on
                and (not on or n["reason"] == reason)
            )

        self.o1.press("r")
        self.o1.type("battery low")
        self.o1.press("enter")
        see(
            "1 (O1 alert)",
            self.c,
            "nodes",
            alert_of("o1", True, "battery low"),
            "O1's alert in the node view",
        )
        self.o1.press("R")
        see("1 (O1 clears)", self.c, "nodes", alert_of("o1", False), "O1's alert cleared")
        self.o2.press("r")
        self.o2.type("wheel stuck")
        self.o2.press("enter")
        see(
            "1 (O2 alert)",
            self.c,
            "nodes",
            alert_of("o2", True, "wheel stuck"),
            "O2's alert in the node view",
        )
        self.sc.press("a")  # Clear all alerts needs command held (the seed's Assume Command)
        self.sc.press("C")
        see(
            "1 (commander clears all)",
            self.c,
            "nodes",
            lambda ns: not any(n["alert"] for n in ns),
            "no alert left",
        )
        self.timed("1 positions and alerts", began)

    # step 2: assume command, start the operation
    def step2_start(self) -> None:
        began = time.monotonic()
        self.sc.press("a")  # held already: says so, changes nothing
        see(
            "2 (command held)",
            self.c,
            "indicator",
            lambda i: i["holder"] == "commander",
            "the commander named as command holder",
        )
        self.sc.press("o")
        see(
            "2 (operation started)",
            self.c,
            "indicator",
            lambda i: i["running"],
            "a green operation indicator",
        )
        self.timed("2 start operation", began)

    # step 3: O1 teleoperates the mapper; the map reaches everyone
    def step3_map(self) -> None:
        began = time.monotonic()
        start = see("3 (map)", self.c, "map_known_cells", lambda n: n > 0, "a map")
        mapper = self.robot_ids["mapper"]
        before = see(
            "3 (positions)",
            self.c,
            "markers",
            lambda ms: marker(ms, "mapper") is not None,
            "the mapper on the map",
        )
        self.o1.press("w", "w", "w", "w", "w")  # 0.5 m/s east, resent while driving
        eventually(
            lambda: (
                (r := self.o1.query("robot")) is not None
                and r["pose"] is not None
                and r["pose"][0] > MAPPER_PAST_X,
                r,
            ),
            "3 (teleop)",
            "o1",
            f"the mapper driven past x={MAPPER_PAST_X}",
            30.0,
        )
        self.o1.press("space")
        eventually(
            lambda: (
                (r := self.o1.query("robot"))["mode"] in ("teleop", "stopped")
                and r["ack"] is not None
                and r["ack"]["state"] == "done",
                r,
            ),
            "3 (teleop)",
            "o1",
            "the stop acknowledged by the mapper",
            REPLICATE,
        )
        see(
            "3 (map grows)",
            self.c,
            "map_known_cells",
            lambda n: all(n > 1.5 * s for s in start.values()),
            "the map grown by the drive",
            MAP_TIMEOUT,
        )
        see(
            "3 (positions)",
            self.c,
            "markers",
            lambda ms: (
                (m := marker(ms, "mapper")) is not None
                and m["key"] == mapper
                and m["x"]
                > min(
                    b["x"] for b in (marker(v, "mapper") for v in before.values()) if b is not None
                )
                + 3.0
            ),
            "the mapper's position moved east on the map",
        )
        eventually(
            lambda: (
                (r := self.o2.query("robot")) is not None
                and r["pose"] is not None
                and "waiting for" not in r["message"],
                r,
            ),
            "3 (map reaches the surveyor)",
            "o2",
            "the surveyor localised in the received map",
            MAP_TIMEOUT,
        )
        see(
            "3 (positions)",
            self.c,
            "markers",
            lambda ms: marker(ms, "surveyor") is not None,
            "the surveyor on the map",
        )
        self.timed("3 map", began)

    # step 4: two POIs; the surveyor sent to one
    def step4_pois(self, *, analyst_cut: bool = False) -> None:
        began = time.monotonic()
        for point, label in ((POI_A, "door"), (POI_B, "barrels")):
            self.sc.press("p")
            pick_on_map(self.sc, point)
            assert self.sc.query("screen")["prompt"] == "poi-label", "step 4: no label prompt"
            self.sc.type(label)
            self.sc.press("enter")
        got = see(
            "4 (POIs)",
            {"commander": self.sc, "o1": self.o1, "o2": self.o2},
            "pois",
            lambda p: (
                sorted(r["cells"][1] for r in p["rows"]) == ["barrels", "door"]
                and len(p["pois"]) == 2
            ),
            "both POIs in the POI list",
        )
        self.pois = {p["label"]: p["id"] for p in got["o2"]["pois"]}
        for name in ("o1", "o2", "commander"):
            see(
                "4 (POIs)",
                {name: self.c[name]},
                "markers",
                lambda ms: sum(m["kind"] == "poi" for m in ms) == 2,
                "both POIs on the map",
            )
        door = next(p for p in got["o2"]["pois"] if p["label"] == "door")
        assert math.dist((door["x"], door["y"]), POI_A) < 0.3, f"step 4: POI at {door}"
        self.o2.press("tab")  # into the POI list (as a person would), then onto "door"
        self.o2.call({"select_row": ["#pois", self.pois["door"]]})
        self.o2.press("g")

        def arrived() -> tuple[bool, Any]:
            r = self.o2.query("robot")
            ok = (
                r is not None
                and r["command"] is not None
                and r["command"]["kind"] == "goto_poi"
                and r["ack"] is not None
                and r["ack"]["command_id"] == r["command"]["id"]
                and r["ack"]["state"] in ("done", "refused", "failed")
            )
            return ok, r

        robot = eventually(
            arrived, "4 (surveyor to POI)", "o2", "the goto's final ack", ARRIVE_TIMEOUT
        )
        assert (robot["ack"]["state"], robot["ack"]["reason"]) == ("done", "arrived"), (
            f"step 4: on o2: the surveyor did not arrive: {robot}"
        )
        assert math.dist(robot["pose"], POI_A) < 0.5, f"step 4: surveyor at {robot['pose']}"
        seeing = self.everyone_but("analyst") if analyst_cut else self.c
        see(
            "4 (positions)",
            seeing,
            "markers",
            lambda ms: (
                (m := marker(ms, "surveyor")) is not None
                and math.dist((m["x"], m["y"]), POI_A) < 0.6
            ),
            "the surveyor's position at the POI on the map",
        )
        self.timed("4 POIs and navigation", began)

    # step 5: snapshot; the commander stores an object of interest
    def step5_snapshot(self, *, analyst_cut: bool = False) -> None:
        began = time.monotonic()
        self.o2.press("n")

        def shot() -> tuple[bool, Any]:
            r = self.o2.query("robot")
            ok = (
                r["command"] is not None
                and r["command"]["kind"] == "snapshot"
                and r["ack"] is not None
                and r["ack"]["command_id"] == r["command"]["id"]
                and r["ack"]["state"] == "done"
            )
            return ok, r

        robot = eventually(shot, "5 (snapshot)", "o2", "the snapshot's ack", REPLICATE)
        self.snapshot_id = robot["ack"]["reason"].removeprefix("snapshot ").strip()
        sid = self.snapshot_id
        seeing = self.everyone_but("analyst") if analyst_cut else self.c
        see(
            "5 (thumbnail)",
            seeing,
            "snapshots",
            lambda s: sid in s["thumbnails"],
            "the snapshot's thumbnail on the map",
        )
        see(
            "5 (snapshot list)",
            {"commander": self.sc},
            "snapshots",
            lambda s: any(r["key"] == sid for r in s["rows"]),
            "the snapshot in the list",
        )
        self.sc.press("2")
        self.sc.call({"select_row": ["#snapshot-list", sid]})
        self.sc.press("v")
        assert self.sc.query("screen")["screen"] == "SnapshotViewer", "step 5: viewer not open"
        self.sc.press("m")
        assert self.sc.query("screen")["screen"] == "ObjectEditor", "step 5: editor not open"
        self.sc.type("blue barrel")
        self.sc.press("enter")  # title done: on to the notes
        self.sc.type("leaking near the door")
        self.sc.call({"click": "#hazard"})
        form = self.sc.query("editor")
        assert form == {
            "title": "blue barrel",
            "notes": "leaking near the door",
            "hazard": True,
            "focused": "hazard",
        }, f"step 5: the editor shows {form}"
        self.sc.press("ctrl+s")
        assert self.sc.query("screen")["screen"] == "CommanderScreen", "step 5: editor still open"
        got = see(
            "5 (stored)",
            {"commander": self.sc},
            "objects",
            lambda a: (
                any(o["snapshot"] == sid and o["hazard"] for o in a["objects"])
                and len(a["rows"]) == 1
                and a["rows"][0]["cells"][1] == "HAZARD"
            ),
            "the stored hazard in Stored Objects",
        )
        self.object_id = got["commander"]["rows"][0]["key"]
        oid = self.object_id
        see(
            "5 (hazard on the map)",
            self.everyone_but("analyst"),
            "markers",
            lambda ms: any(m["kind"] == "hazard" and m["key"] == oid for m in ms),
            "the hazard's marker on the map",
        )
        if analyst_cut:
            time.sleep(2.0)  # several beacon intervals: nothing may cross the cut
            shots = self.an.query("snapshots")
            assert sid not in shots["ids"], "step 5 (cut): the analyst got the snapshot"
            assert self.an.query("objects")["objects"] == [], (
                "step 5 (cut): the analyst got the object across the cut"
            )
        self.timed("5 snapshot and object", began)

    # step 6: the analyst updates the notes; the commander sees it
    def step6_analyst(self) -> None:
        began = time.monotonic()
        oid = self.object_id
        see(
            "6 (stored objects)",
            {"analyst": self.an},
            "objects",
            lambda a: any(r["key"] == oid and r["cells"][1] == "HAZARD" for r in a["rows"]),
            "the object in Stored Objects",
        )
        self.edit(self.an, "6 (analyst edits)", " solvent not water")
        notes = "leaking near the door solvent not water"
        see(
            "6 (update seen)",
            self.c,
            "objects",
            lambda a: (
                (o := obj(a, oid)) is not None
                and o["notes"] == notes
                and o["hazard"]
                and not o["conflict"]
            ),
            "the analyst's notes",
        )
        see(
            "6 (update seen)",
            {"commander": self.sc},
            "objects",
            lambda a: any(
                r["key"] == oid
                and r["cells"][2] == notes
                and r["cells"][3].split(" (")[0] == "analyst"  # "analyst (unverified)"
                for r in a["rows"]
            ),
            "the analyst's notes in the commander's Stored Objects",
        )
        self.timed("6 analyst update", began)

    def edit(self, console: Console, step: str, more: str) -> None:
        """Open the object in `console`'s editor, append `more` to its notes, save."""
        oid = self.object_id
        if console is self.sc:
            console.press("3")
            console.call({"select_row": ["#objects-table", oid]})
            console.press("enter")
        else:
            console.press("1")
            console.call({"select_row": ["#objects-table", oid]})
            console.press("e")
        form = console.query("editor")
        # the editor opens on the title, for new and existing objects alike; enter: notes
        assert form is not None and form["focused"] == "title", f"step {step}: editor {form}"
        console.press("enter")
        console.press("end")
        console.type(more)
        console.press("ctrl+s")
        screen = console.query("screen")
        assert screen["screen"] in ("CommanderScreen", "AnalystScreen"), (
            f"step {step}: on {console.name}: the editor did not close: {screen}"
        )

    # step 7: stop
    def step7_stop(self) -> None:
        began = time.monotonic()
        self.sc.press("x")
        see(
            "7 (operation stopped)",
            self.c,
            "indicator",
            lambda i: i["stopped"],
            "a red operation indicator",
        )
        self.timed("7 stop operation", began)

    # -- faults: the analyst cut off -----------------------------------------------------------

    def cut(self) -> None:
        assert self.net is not None
        self.net.cut("analyst")

    def heal(self) -> None:
        assert self.net is not None
        self.net.heal("analyst")

    def fault_steps_4_to_6(self) -> None:
        began = time.monotonic()
        self.cut()
        self.step4_pois(analyst_cut=True)
        self.step5_snapshot(analyst_cut=True)
        self.heal()
        oid, sid = self.object_id, self.snapshot_id
        see(
            "heal 1 (catch-up)",
            {"analyst": self.an},
            "objects",
            lambda a: any(r["key"] == oid for r in a["rows"]),
            "the object stored during the cut",
            HEAL_TIMEOUT,
        )
        see(
            "heal 1 (catch-up)",
            {"analyst": self.an},
            "snapshots",
            lambda s: sid in s["thumbnails"],
            "the snapshot taken during the cut",
            HEAL_TIMEOUT,
        )

        self.cut()
        time.sleep(1.0)
        self.edit(self.sc, "6 (cut: commander edits)", " two barrels")
        self.edit(self.an, "6 (cut: analyst edits)", " solvent not water")
        time.sleep(2.0)
        base = "leaking near the door"
        mine = {"commander": f"{base} two barrels", "analyst": f"{base} solvent not water"}
        for name, notes in mine.items():
            seen = self.c[name].query("objects")
            got = obj(seen, oid)
            assert got is not None and got["notes"] == notes and not got["conflict"], (
                f"step 6 (cut): on {name}: expected only its own edit, got {got}"
            )
        seen = obj(self.o1.query("objects"), oid)
        assert seen is not None and seen["notes"] == mine["commander"], (
            f"step 6 (cut): on o1: expected the commander's edit, got {seen}"
        )

        self.heal()
        both = sorted(mine.values())
        got = see(
            "heal 2 (conflict)",
            self.c,
            "objects",
            lambda a: (
                (o := obj(a, oid)) is not None
                and o["conflict"]
                and sorted(v["notes"] for v in o["versions"]) == both
            ),
            "both edits as concurrent versions",
            HEAL_TIMEOUT,
        )
        for name in ("commander", "analyst"):
            row = next(r for r in got[name]["rows"] if r["key"] == oid)
            assert row["cells"][0].startswith("⚠") and "2 versions" in row["cells"][0], (
                f"heal 2: on {name}: the conflict is not shown in Stored Objects: {row}"
            )
        self.an.call({"select_row": ["#objects-table", oid]})
        self.an.press("c")
        view = self.an.query("conflict")
        assert view is not None and len(view["versions"]) == 2, f"resolve: the view shows {view}"
        authors = sorted(v["author"] for v in view["versions"])
        assert authors == ["analyst", "commander"], f"resolve: authors {authors}"
        merged = view["merge_notes"]
        assert all(n in merged for n in mine.values()), f"resolve: merge proposes {merged!r}"
        self.an.press("ctrl+s")  # save the merge
        assert self.an.query("screen")["screen"] == "AnalystScreen", "resolve: view still open"
        see(
            "resolved",
            self.c,
            "objects",
            lambda a: (
                (o := obj(a, oid)) is not None
                and not o["conflict"]
                and len(o["versions"]) == 1
                and o["notes"] == merged
                and o["hazard"]
            ),
            "one merged version",
            REPLICATE,
        )
        see(
            "resolved",
            {"commander": self.sc, "analyst": self.an},
            "objects",
            lambda a: any(r["key"] == oid and not r["cells"][0].startswith("⚠") for r in a["rows"]),
            "the object shown without conflict",
        )
        self.timed("4-6 with faults", began)

    def no_tracebacks(self) -> None:
        tracebacks = self.team.tracebacks()
        assert not tracebacks, "\n\n".join(tracebacks)


# -- the tests ---------------------------------------------------------------------------------


def test_conop(loopback_team: Team) -> None:
    began = time.monotonic()
    conop = Conop(loopback_team)
    conop.step0_team_up()
    conop.step1_positions_and_alerts()
    conop.step2_start()
    conop.step3_map()
    conop.step4_pois()
    conop.step5_snapshot()
    conop.step6_analyst()
    conop.step7_stop()
    conop.no_tracebacks()
    print(f"CONOP timings (s): {conop.timings}, total {time.monotonic() - began:.1f}")
    assert time.monotonic() - began < BODY_BOUND_S


def test_conop_with_the_analyst_cut_off(namespace_team: tuple[Team, NamespaceNet]) -> None:
    began = time.monotonic()
    team, net = namespace_team
    conop = Conop(team, net)
    conop.step0_team_up()
    conop.step1_positions_and_alerts()
    conop.step2_start()
    conop.step3_map()
    conop.fault_steps_4_to_6()
    conop.step7_stop()
    conop.no_tracebacks()
    print(f"CONOP with faults timings (s): {conop.timings}, total {time.monotonic() - began:.1f}")
    assert time.monotonic() - began < BODY_BOUND_S
