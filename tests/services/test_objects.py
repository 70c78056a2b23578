"""The Object Database Service: objects on one node, and concurrent edits while two nodes are
apart surfacing as a conflict on every node, then resolved to one version everywhere."""

from __future__ import annotations

import asyncio
import random
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

import pytest
from PIL import Image

from tests.aio.conftest import MakeNode, Net, node_config, random_port
from tests.helpers import eventually
from wmds.aio import Node
from wmds.services import ontology as o
from wmds.services.objects import (
    ConflictError,
    ObjectChange,
    ObjectDatabase,
    ObjectError,
    StoredObject,
)
from wmds.services.snapshots import SnapshotStore

StartNode = Callable[[Net, str], Awaitable[Node]]


@pytest.fixture
async def start_node(tmp_path: Path) -> AsyncIterator[StartNode]:
    """``await start_node(net, "analyst")``: a node whose data dir depends on its name only, so
    starting it again (after `stop`) on another group keeps its identity and its data."""
    nodes: list[Node] = []

    async def start(on: Net, name: str) -> Node:
        node = Node(node_config(on, tmp_path / name, name))
        nodes.append(node)
        await node.start()
        return node

    yield start
    for node in nodes:
        await node.stop()


def other_net(net: Net) -> Net:
    while True:
        group = f"239.254.{random.randrange(256)}.{random.randrange(1, 255)}"
        port = random_port()
        if (group, port) != (net.group, net.port):
            return Net(group, port)


async def test_create_update_get_list(make_node: MakeNode) -> None:
    node = await make_node("commander")
    db = ObjectDatabase(node)
    created = db.create("barrel", notes="blue", x=1.0, y=2.0)
    oid = created.object_id
    assert oid.startswith("obj-")
    obj = db.get(oid)
    assert obj is not None and obj.conflict is None
    assert obj.value is not None and obj.value.title == "barrel"
    assert obj.value.created_by == obj.value.edited_by == node.node_id
    assert obj.current.dot == created.current.dot

    updated = db.update(oid, hazard=True, notes="")
    value = updated.value
    assert value is not None and value.hazard and value.notes == "" and value.title == "barrel"
    assert (value.x, value.y) == (1.0, 2.0)
    assert [o.object_id for o in db.list()] == [oid]
    assert db.conflicts() == []

    with pytest.raises(ObjectError, match="'nope' is not held here"):
        db.update("nope", title="x")
    with pytest.raises(ValueError, match="exists already"):
        db.create("again", object_id=oid)
    with pytest.raises(o.OntologyError, match="field 'title'"):
        db.create("")
    with pytest.raises(o.OntologyError, match="field 'notes'"):
        db.update(oid, notes="n" * (o.NOTES_MAX + 1))


async def test_an_object_from_a_snapshot_links_it_and_takes_its_pose(
    make_node: MakeNode,
) -> None:
    node = await make_node("surveyor")
    shot = SnapshotStore(node).store(Image.new("RGB", (64, 48), "red"), x=4.0, y=5.0, heading=1)
    db = ObjectDatabase(node)
    obj = db.create_from_snapshot(shot.snapshot_id, "red door", hazard=True)
    value = obj.value
    assert value is not None
    assert (value.snapshot, value.x, value.y, value.hazard) == (shot.snapshot_id, 4.0, 5.0, True)
    with pytest.raises(ObjectError, match="snapshot 'snap-none' is not held here"):
        db.create_from_snapshot("snap-none", "ghost")


async def test_concurrent_edits_while_apart_conflict_everywhere_and_resolve_to_one(
    net: Net, start_node: StartNode
) -> None:
    commander = await start_node(net, "commander")
    analyst = await start_node(net, "analyst")
    observer = await start_node(net, "observer")
    dbs = {n: ObjectDatabase(n) for n in (commander, analyst, observer)}
    oid = dbs[commander].create("barrel", notes="found by the door").object_id
    await eventually(
        lambda: all(db.get(oid) is not None for db in dbs.values()), what="the object everywhere"
    )

    # The analyst goes apart (another multicast group), keeping its data and identity.
    analyst_id = analyst.node_id
    await analyst.stop()
    analyst = await start_node(other_net(net), "analyst")
    assert analyst.node_id == analyst_id
    dbs = {n: ObjectDatabase(n) for n in (commander, analyst, observer)}

    dbs[analyst].update(oid, hazard=True, notes="leaking, smells of fuel")
    dbs[commander].update(oid, title="blue barrel")

    def title_at(node: Node) -> str | None:
        obj = dbs[node].get(oid)
        return None if obj is None or obj.value is None else obj.value.title

    await eventually(lambda: title_at(observer) == "blue barrel", what="commander's edit")
    await asyncio.sleep(0.5)  # beacons of both sides: nothing may cross while apart
    analyst_obj = dbs[analyst].get(oid)
    assert analyst_obj is not None and analyst_obj.conflict is None
    assert analyst_obj.value is not None and analyst_obj.value.title == "barrel"
    assert dbs[commander].get(oid).conflict is None  # type: ignore[union-attr]

    watch = dbs[observer].watch()
    seen: list[ObjectChange] = []

    async def collect() -> None:
        async for change in watch:
            seen.append(change)

    collector = asyncio.create_task(collect())

    # The analyst rejoins: every node must end holding both versions, as a conflict.
    await analyst.stop()
    analyst = await start_node(net, "analyst")
    dbs = {n: ObjectDatabase(n) for n in (commander, analyst, observer)}

    def conflict_everywhere() -> bool:
        return all(db.conflicts() for db in dbs.values())

    await eventually(conflict_everywhere, timeout=10, what="the conflict on every node")
    for db in dbs.values():
        (conflict,) = db.conflicts()
        assert conflict.object_id == oid
        assert sorted(conflict.authors) == sorted([commander.node_id, analyst_id])
        by_author = {v.author: v for v in conflict.versions}
        assert {v.dot.node for v in conflict.versions} == {commander.node_id, analyst_id}
        commander_version = by_author[commander.node_id].value
        analyst_version = by_author[analyst_id].value
        assert commander_version is not None and analyst_version is not None
        assert (commander_version.title, commander_version.hazard) == ("blue barrel", False)
        assert (analyst_version.title, analyst_version.hazard) == ("barrel", True)
        assert analyst_version.notes == "leaking, smells of fuel"
    # Every node shows the same winner (deterministic), and the observer's watch saw it.
    winners = {db.get(oid).current.dot for db in dbs.values()}  # type: ignore[union-attr]
    assert len(winners) == 1
    await eventually(lambda: any(c.conflict is not None for c in seen), what="a watched conflict")

    # Writing over the conflict is refused: it would drop the other's edit.
    with pytest.raises(ConflictError, match="2 concurrent versions") as refused:
        dbs[commander].update(oid, notes="overwrite")
    assert len(refused.value.conflict.versions) == 2

    # The observer merges both edits; the resolution supersedes both versions everywhere.
    merged = {"title": "blue barrel", "hazard": True, "notes": "leaking, smells of fuel"}
    resolved = dbs[observer].resolve(oid, merged)

    def resolved_everywhere() -> bool:
        objs = [db.get(oid) for db in dbs.values()]
        return all(obj is not None and obj.conflict is None for obj in objs) and {
            obj.current.dot for obj in objs if obj is not None
        } == {resolved.current.dot}

    await eventually(resolved_everywhere, timeout=10, what="one version everywhere")
    for db in dbs.values():
        obj: StoredObject | None = db.get(oid)
        assert obj is not None and obj.value is not None
        assert obj.value.model_dump(include=set(merged)) == merged
        assert obj.value.edited_by == observer.node_id
        assert obj.value.created_by == commander.node_id
    watch.close()
    await asyncio.wait_for(collector, 5)  # the iteration ends when the watch is closed


async def test_resolve_by_choosing_one_version(net: Net, start_node: StartNode) -> None:
    a = await start_node(net, "a")
    b = await start_node(net, "b")
    oid = ObjectDatabase(a).create("crate").object_id
    await eventually(lambda: ObjectDatabase(b).get(oid) is not None, what="the object at b")
    await b.stop()
    b = await start_node(other_net(net), "b")
    ObjectDatabase(a).update(oid, title="crate A")
    ObjectDatabase(b).update(oid, title="crate B")
    await b.stop()
    b = await start_node(net, "b")
    db_a, db_b = ObjectDatabase(a), ObjectDatabase(b)
    await eventually(lambda: db_a.conflicts() and db_b.conflicts(), timeout=10, what="conflict")
    (conflict,) = db_b.conflicts()
    chosen = next(
        v for v in conflict.versions if v.value is not None and v.value.title == "crate A"
    )
    db_b.resolve(oid, chosen)

    def settled(db: ObjectDatabase) -> bool:
        obj = db.get(oid)
        return obj is not None and obj.conflict is None and obj.value.title == "crate A"  # type: ignore[union-attr]

    await eventually(lambda: settled(db_a) and settled(db_b), timeout=10, what="crate A on both")


async def test_an_edit_from_a_stale_read_keeps_the_edit_made_meanwhile(
    net: Net, start_node: StartNode
) -> None:
    """The lost update of issue 11: the analyst opens the object, the commander edits and
    saves, then the analyst saves. Both edits stay, on both nodes, and the analyst's write
    says so at once."""
    commander = await start_node(net, "commander")
    analyst = await start_node(net, "analyst")
    at_commander, at_analyst = ObjectDatabase(commander), ObjectDatabase(analyst)
    oid = at_commander.create("barrel", notes="by the door").object_id
    await eventually(lambda: at_analyst.get(oid) is not None, what="the object at the analyst")
    opened = at_analyst.get(oid)  # the analyst's editor opens
    assert opened is not None
    edited = at_commander.update(oid, title="blue barrel")
    assert edited.conflict is None and edited.written is not None
    await eventually(
        lambda: at_analyst.get(oid).value.title == "blue barrel",  # type: ignore[union-attr]
        what="the commander's edit at the analyst",
    )
    saved = at_analyst.update(oid, notes="leaking", hazard=True, context=opened.context)
    assert saved.conflict is not None and len(saved.versions) == 2
    assert [v.author for v in saved.unseen] == [commander.node_id]
    mine = next(v for v in saved.versions if v.dot == saved.written)
    theirs = saved.unseen[0].value
    assert mine.value is not None and theirs is not None
    assert (mine.value.notes, mine.value.hazard) == ("leaking", True)
    assert (theirs.title, theirs.notes, theirs.hazard) == ("blue barrel", "by the door", False)

    def both_kept(db: ObjectDatabase) -> bool:
        obj = db.get(oid)
        return obj is not None and {v.dot for v in obj.versions} == {
            saved.written,
            edited.written,
        }

    await eventually(lambda: both_kept(at_commander) and both_kept(at_analyst), what="both")
    # A blind update over the conflict is still refused; one from a read of both resolves.
    with pytest.raises(ConflictError):
        at_commander.update(oid, notes="overwrite")
    conflict = at_commander.get(oid)
    assert conflict is not None
    resolved = at_commander.resolve(oid, {"notes": "leaking"}, context=conflict.context)
    assert resolved.conflict is None and resolved.unseen == ()
    await eventually(
        lambda: all(
            (obj := db.get(oid)) is not None and obj.conflict is None
            for db in (at_commander, at_analyst)
        ),
        what="one version on both",
    )


async def test_a_resolution_keeps_a_version_that_arrived_after_it_was_shown(
    net: Net, start_node: StartNode
) -> None:
    a = await start_node(net, "a")
    b = await start_node(net, "b")
    db_a, db_b = ObjectDatabase(a), ObjectDatabase(b)
    oid = db_a.create("crate").object_id
    await eventually(lambda: db_b.get(oid) is not None, what="the object at b")
    read_a, read_b = db_a.get(oid), db_b.get(oid)
    assert read_a is not None and read_b is not None
    db_a.update(oid, title="crate A", context=read_a.context)
    db_b.update(oid, title="crate B", context=read_b.context)
    await eventually(lambda: db_a.conflicts() and db_b.conflicts(), what="the conflict")
    shown = db_a.get(oid)  # the conflict view opens with these two versions
    assert shown is not None and len(shown.versions) == 2
    third = db_b.resolve(oid, {"title": "crate B2"})  # b resolves meanwhile, unseen by a
    await eventually(
        lambda: third.written in {v.dot for v in db_a.get(oid).versions},  # type: ignore[union-attr]
        what="b's resolution at a",
    )
    kept = db_a.resolve(oid, shown.versions[0], context=shown.context)
    assert [v.dot for v in kept.unseen] == [third.written]
    assert kept.conflict is not None and len(kept.versions) == 2


async def test_a_version_s_author_is_its_writer_not_its_typed_edited_by(
    make_node: MakeNode,
) -> None:
    """`ObjectVersion.author` (and the conflict message built from it) is the node of the
    version's dot, whatever the value's deprecated ``edited_by``/``created_by`` say; a
    snapshot's `origin` is who stored it, whatever its ``robot`` says."""
    node = await make_node("analyst")
    node.topic(o.OBJECTS).put(
        o.object_key("obj-1"),
        {
            "title": "barrel",
            "created_by": "commander-1",
            "edited_by": "commander-1",
            "edited_ms": 1,
        },
    )
    obj = ObjectDatabase(node).get("obj-1")
    assert obj is not None and obj.value is not None and obj.value.edited_by == "commander-1"
    assert obj.current.author == node.node_id
    shot = SnapshotStore(node).store(
        Image.new("RGB", (64, 48), "red"), x=0.0, y=0.0, heading=0.0, robot="mapper-1"
    )
    held = SnapshotStore(node).get(shot.snapshot_id)
    assert held is not None and held.value.robot == "mapper-1"
    assert held.origin == node.replica.origin
