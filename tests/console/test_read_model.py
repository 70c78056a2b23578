"""The console's read model (`wm_console.services.readmodel`): the session's queries read an
in-memory mirror, filled at start and kept current by its watches, and never the store; values
are parsed once per version; the session's own writes show at once and an older state that
arrives after them does not undo them; siblings are kept as the store keeps them; writers are
looked up once per origin. Then the node view's fading, with real nodes on 127.0.0.1: a
one-off console that left is dimmed, then dropped; a robot and a node whose alert is active
stay, marked lost.

The fake store (`tests.console.fakes`, the real sans-IO core under it) is used where counting
the store's reads needs a store whose every read can be seen; the fading uses live nodes."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from tests.aio.conftest import MakeNode
from tests.console.fakes import FakeStore, FakeTopic, sync, team_content
from tests.helpers import eventually
from wm_console.services import ConsoleSession, NodesChanged, NodeStatus
from wm_console.services.readmodel import PeerBook, ReadModel, peer_views
from wmds.core.events import KeyChanged
from wmds.security.team_policy import Member
from wmds.services import objects as odb
from wmds.services import ontology as o
from wmds.services.world import WorldModel


@pytest.fixture
def reads(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """Every `get` and `keys` of every fake store, counted."""
    counts = {"get": 0, "keys": 0}
    get, keys = FakeTopic.get, FakeTopic.keys

    def counted_get(self: FakeTopic, key: str) -> Any:
        counts["get"] += 1
        return get(self, key)

    def counted_keys(self: FakeTopic, prefix: str = "/") -> Any:
        counts["keys"] += 1
        return keys(self, prefix)

    monkeypatch.setattr(FakeTopic, "get", counted_get)
    monkeypatch.setattr(FakeTopic, "keys", counted_keys)
    return counts


@pytest.fixture
def parses(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The key of every value parsed under the ontology."""
    seen: list[str] = []
    parse = o.parse

    def counted(topic: str, key: str, value: object) -> o.Schema:
        seen.append(key)
        return parse(topic, key, value)

    monkeypatch.setattr(o, "parse", counted)
    return seen


def ask_everything(session: ConsoleSession) -> list[Any]:
    return [
        session.nodes(), session.alerts(active_only=False), session.operation(),
        session.pois(include_removed=True), session.objects(), session.snapshots(),
        session.robots(), session.robot_view("surveyor-01"), session.holds_command(),
        session.allowed("designate_poi"),
    ]  # fmt: skip


async def started(store: FakeStore, role: Any = "commander", **kw: Any) -> ConsoleSession:
    session = ConsoleSession(store, None, role=role, **kw)
    await session.start()
    return session


async def test_queries_read_the_mirror_never_the_store(reads: dict[str, int]) -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    ids = team_content(store)
    session = await started(store)
    try:
        before = dict(reads)
        first = ask_everything(session)
        for _ in range(5):
            assert ask_everything(session) == first
        assert reads == before, "a query read the store"
        assert [p.poi_id for p in first[3]] == [ids["poi1"], ids["poi2"]]
        assert {n.name for n in first[0]} == {
            "commander", "operator 1", "mapper", "surveyor", "analyst",
        }  # fmt: skip
        assert first[5][0].snapshot_id == ids["shot"]
    finally:
        await session.close()


async def test_values_are_parsed_once_per_version(parses: list[str]) -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    ids = team_content(store)
    session = await started(store)
    try:
        ask_everything(session)
        parses.clear()
        for _ in range(5):
            ask_everything(session)
        assert parses == []
        other = FakeStore("op-1", "operator 1", "operator")
        sync(store, other)
        WorldModel(other).remove_poi(ids["poi2"])  # a new version of one POI, from elsewhere
        parses.clear()
        sync(other, store)
        left = [ids["poi1"]]
        await eventually(lambda: [p.poi_id for p in session.pois()] == left, what="the removal")
        assert parses == [o.poi_key(ids["poi2"])]  # the new version, once
        parses.clear()
        for _ in range(5):
            ask_everything(session)
        assert parses == []
    finally:
        await session.close()


async def test_a_write_shows_at_once_and_an_older_state_never_undoes_it() -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    team_content(store)
    session = await started(store)
    try:
        session.assume_command()  # read from the mirror at once: no await in between
        assert session.holds_command() and session.operation().holds_command
        poi = session.designate_poi(2.0, 3.0, "gate")
        assert poi.label == "gate" and session.poi(poi.poi_id) == poi
        session.start_alert("smoke")
        mine = [a for a in session.alerts() if a.node_id == store.node_id]
        assert [a.reason for a in mine] == ["smoke"]

        # the watch's event of the state before the write, delivered after it: skipped
        key = o.alert_key(store.node_id)
        older = store.topic(o.ALERTS).get(key)
        session.clear_own_alert()
        assert not [a for a in session.alerts() if a.node_id == store.node_id]
        skipped = session.read.skipped
        assert not session.read.learn(KeyChanged(o.ALERTS, key, older, True))
        assert session.read.skipped == skipped + 1
        assert not [a for a in session.alerts() if a.node_id == store.node_id]
        await asyncio.sleep(0.05)  # the watch's own events of these writes: nothing changes
        assert not [a for a in session.alerts() if a.node_id == store.node_id]
        assert session.poi(poi.poi_id) == poi
    finally:
        await session.close()


async def test_siblings_are_kept_as_the_store_keeps_them() -> None:
    store = FakeStore("anlst-01", "analyst", "analyst")
    session = await started(store, role="analyst")
    try:
        base = odb.ObjectDatabase(store).create("barrel", x=1.0, y=1.0)
        other = FakeStore("cmdr-01", "commander", "commander")
        sync(store, other)
        odb.ObjectDatabase(other).update(base.object_id, title="red barrel", context=base.context)
        session.update_object(base.object_id, title="blue barrel", context=base.context)
        sync(other, store)  # the concurrent edit arrives: two versions held

        def both() -> bool:
            obj = session.object(base.object_id)
            return obj is not None and obj.conflict and len(obj.versions) == 2

        await eventually(both, what="the conflict in the read model")
        obj = session.object(base.object_id)
        assert obj is not None
        held = store.topic(o.OBJECTS).get(o.object_key(base.object_id))
        assert held is not None
        assert [v.dot for v in obj.versions] == [str(r.dot) for r in held.versions]
        assert {v.title for v in obj.versions} == {"red barrel", "blue barrel"}
        session.resolve_object(base.object_id, merge={"title": "barrel (red)"}, context=obj.context)
        resolved = session.object(base.object_id)  # at once, from the write
        assert resolved is not None and not resolved.conflict and resolved.title == "barrel (red)"
    finally:
        await session.close()


def test_a_key_removed_while_loading_is_not_brought_back() -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    world = WorldModel(store)
    world.add_poi(1.0, 1.0, "door", poi_id="p1")
    world.add_poi(2.0, 2.0, "gate", poi_id="p2")
    read = ReadModel()
    read.loading()
    fetched = read.fetch(store)  # a slow fetch: meanwhile the watch says p1 is gone
    assert read.learn(KeyChanged(o.POIS, o.poi_key("p1"), None, False)) is False
    read.loaded(fetched)
    assert sorted(read.pois_seen()) == ["p2"]
    # a newer state a watch brought during the fetch wins over the fetched one
    read.loading()
    fetched = read.fetch(store)
    world.set_poi_status("p2", "visited")
    read.learn(KeyChanged(o.POIS, o.poi_key("p2"), store.topic(o.POIS).get(o.poi_key("p2")), True))
    read.loaded(fetched)
    assert read.poi("p2") is not None and read.poi("p2").status == "visited"  # type: ignore[union-attr]


class VerifyingStore(FakeStore):
    """A fake store that names verified writers (as a member's node does), counting asks."""

    def __init__(self, *args: Any, members: dict[str, Member]) -> None:
        super().__init__(*args)
        self.members = members
        self.asked: list[str] = []

    def writer(self, origin: str) -> Member | None:
        self.asked.append(origin)
        return self.members.get(origin)


async def test_writers_are_looked_up_once_per_origin_until_names_change() -> None:
    members = {"cmdr-0001": Member("cmdr-0001", "commander", "commander")}
    store = VerifyingStore("cmdr-0001", "commander", "commander", members=members)
    team_content(store)
    session = await started(store)
    try:
        ask_everything(session)
        origins = set(store.asked)
        assert len(store.asked) == len(origins)  # once each
        store.asked.clear()
        for _ in range(3):
            ask_everything(session)
        assert store.asked == []
        (shot,) = session.snapshots()
        assert shot.taken_by_text == "surveyor (unverified)"

        renamed = FakeStore("surveyor-01", "surveyor", "robot")  # its info changes: renamed
        sync(store, renamed)  # (the robot's node goes on from what it wrote)
        WorldModel(renamed).set_info("robot", name="surveyor-2", robot_kind="surveyor")
        sync(renamed, store)
        await eventually(lambda: session.snapshots()[0].taken_by_text == "surveyor-2 (unverified)")
        assert session.operation().command_holder_writer is None
        session.assume_command()
        writer = session.operation().command_holder_writer
        assert writer is not None and writer.verified and writer.text == "commander (commander)"
    finally:
        await session.close()


def test_peer_views_read_both_forms_and_drop_what_is_malformed() -> None:
    rest = [
        {"id": "a-1", "name": "a", "role": "operator", "last_heard_s": 0.4,
         "sync": {"pois": {"caught_up": False, "behind": 3}}},
        {"id": "b-1", "name": "b", "role": "robot", "last_heard_s": "soon"},
        {"name": "c"},
        {"id": "d-1", "name": "d", "role": "x", "last_heard_s": -1.0},
        "nonsense",
    ]  # fmt: skip
    views, bad = peer_views(rest)
    assert [(v.node_id, v.last_heard_s, v.sync["pois"].behind) for v in views] == [("a-1", 0.4, 3)]
    assert bad == 4
    book = PeerBook(started=100.0)
    book.polled(rest, now=101.0)
    assert book.malformed == 4 and set(book.peers) == {"a-1"}
    assert book.heard_s("a-1", 102.0) == pytest.approx(1.4)
    assert book.heard_s("ghost", 102.0) is None and book.unheard_s("ghost", 102.0) == 2.0
    book.failed()  # the node cannot be asked: time stands still at the last poll
    assert book.heard_s("a-1", 150.0) == pytest.approx(0.4)
    book.polled([], now=151.0)
    assert book.heard_s("a-1", 151.0) == pytest.approx(50.4)


# -- the node view fades what is not heard (live nodes) --------------------------------------


def by_name(nodes: list[NodeStatus]) -> dict[str, NodeStatus]:
    return {n.name: n for n in nodes}


@pytest.fixture
def quick_fade() -> Iterator[dict[str, Any]]:
    yield {"peer_poll": 0.05, "stale_after": 0.4, "peer_timeout": 1.2}


async def test_a_departed_console_fades_then_leaves_but_a_robot_and_an_alert_stay(
    make_node: MakeNode, quick_fade: dict[str, Any]
) -> None:
    analyst_node = await make_node("analyst", role="analyst")
    # a node whose info is held but that is never heard (a console of yesterday's run)
    WorldModel(analyst_node).put(
        o.TEAM, o.info_key("ghost-0001"), {"name": "ghost", "role": "operator", "jaus_id": "1.1.1"}
    )
    session = ConsoleSession(analyst_node, analyst_node, role="analyst", **quick_fade)
    await session.start()
    feed = session.changes()
    others = {}
    try:
        ghost = by_name(session.nodes())["ghost"]  # counted from the start: not gone yet
        assert ghost.last_heard_s is None and not ghost.stale
        for name, role in (("visitor", "operator"), ("mapper", "robot"), ("alerter", "operator")):
            node = await make_node(name, role=role)
            world = WorldModel(node)
            world.set_info(role, name=name, robot_kind="mapper" if role == "robot" else "")
            if name == "alerter":
                world.start_alert("lost my way")
            others[name] = node

        def all_heard() -> bool:
            shown = by_name(session.nodes())
            return all(
                name in shown and shown[name].last_heard_s is not None and not shown[name].stale
                for name in others
            )

        await eventually(all_heard, what="the three nodes heard")
        # never heard since the start: dim, then gone once the peer timeout has passed
        await eventually(lambda: "ghost" not in by_name(session.nodes()), what="the ghost gone")
        shown = by_name(session.nodes())
        assert shown["alerter"].alert_active and not shown["visitor"].lost

        for node in others.values():
            await node.stop()
        await eventually(lambda: by_name(session.nodes())["visitor"].stale, what="a dim visitor")
        assert not by_name(session.nodes())["visitor"].lost
        await eventually(lambda: "visitor" not in by_name(session.nodes()), what="it left")

        def kept_lost() -> bool:
            shown = by_name(session.nodes())
            return shown["mapper"].lost and shown["alerter"].lost

        await eventually(kept_lost, what="the robot and the alerting node marked lost")
        await asyncio.sleep(2 * quick_fade["peer_timeout"])  # and they stay
        shown = by_name(session.nodes())
        assert "visitor" not in shown
        assert shown["mapper"].lost and shown["mapper"].stale and shown["mapper"].is_robot
        assert shown["alerter"].lost and shown["alerter"].alert_reason == "lost my way"
        assert shown["analyst"].is_self and not shown["analyst"].stale
        kinds = set()
        while pending := feed.drain():
            kinds.update(type(n) for n in pending)
        assert NodesChanged in kinds
    finally:
        feed.close()
        await session.close()


def test_a_session_without_a_peer_source_fades_nothing(reads: dict[str, int]) -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    team_content(store)
    session = ConsoleSession(store, None, role="commander", stale_after=0.0, peer_timeout=0.0)
    nodes: Callable[[], list[NodeStatus]] = session.nodes  # not started: reads the store
    shown = nodes()
    assert len(shown) == 5 and not any(n.stale or n.lost for n in shown)
    assert reads["get"] > 0
