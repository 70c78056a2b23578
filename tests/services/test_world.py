"""`WorldModel`: validated writes and the typed helpers, on real nodes on 127.0.0.1."""

from __future__ import annotations

import math

import pytest

from tests.aio.conftest import MakeNode, Net
from tests.helpers import eventually
from tests.services.test_objects import StartNode, other_net, start_node
from wmds.services import ontology as o
from wmds.services.world import WorldModel, writer_id

__all__ = ["start_node"]  # the fixture, shared with the object tests


async def test_an_invalid_value_is_refused_and_nothing_is_written(make_node: MakeNode) -> None:
    world = WorldModel(await make_node("cmd"))
    with pytest.raises(o.OntologyError, match="pois /pois/p1: field 'x'"):
        world.put("pois", "/pois/p1", {"x": "far", "y": 1.0, "label": "d", "designated_by": "n"})
    with pytest.raises(o.OntologyError, match="key does not match"):
        world.put("pois", "/somewhere", {"x": 1.0})
    assert world.keys("pois") == []
    assert world.get("pois", "/pois/p1") is None


async def test_put_accepts_models_and_dicts(make_node: MakeNode) -> None:
    world = WorldModel(await make_node("cmd"))
    poi = o.Poi(x=1.0, y=2.0, label="door", designated_by=world.node_id)
    world.put(o.POIS, o.poi_key("a"), poi)
    world.put(o.POIS, o.poi_key("b"), o.to_value(poi))
    assert world.read(o.POIS, "/pois/a", o.Poi) == poi == world.read(o.POIS, "/pois/b", o.Poi)
    entry = world.get(o.POIS, "/pois/a")
    assert entry is not None and entry.value == {**o.to_value(poi), "status": "open"}
    with pytest.raises(o.OntologyError, match="expected a Location"):
        world.read(o.POIS, "/pois/a", o.Location)


async def test_typed_helpers_write_what_they_read(make_node: MakeNode) -> None:
    node = await make_node("Operator 2", role="operator")
    world = WorldModel(node)
    me = world.node_id

    info = world.set_info("operator", jaus_id="2.1.1")
    assert world.info(me) == info and info.name == "Operator 2"
    assert world.team() == {me: info}

    location = world.set_location(1.0, 2.0, math.pi / 2, source="manual")
    assert world.location(me) == location and location.stamp_ms > 0
    assert world.locations() == {me: location}
    with pytest.raises(o.OntologyError, match="field 'heading'"):
        world.set_location(0.0, 0.0, 10.0)  # type: ignore[arg-type]

    world.start_alert("smoke")
    assert world.alerts() == {me: o.Alert(active=True, reason="smoke", set_by=me)}
    world.clear_alert()
    assert world.alerts() == {}
    assert world.alerts(active_only=False)[me].active is False

    assert world.operation() is None and not world.running
    world.set_operation(True)
    assert world.running and world.operation() == o.OperationState(running=True, changed_by=me)
    world.assume_command()
    assert world.command_holder() == o.CommandHolder(holder=me, holder_name="Operator 2")
    world.release_command()
    assert world.command_holder() == o.CommandHolder(holder="", holder_name="")

    poi_id, poi = world.add_poi(3.0, 4.0, "door")
    assert world.pois() == {poi_id: poi}
    assert world.set_poi_status(poi_id, "assigned").status == "assigned"
    world.remove_poi(poi_id)
    assert world.pois() == {}
    assert world.pois(include_removed=True)[poi_id].status == "removed"
    with pytest.raises(KeyError):
        world.set_poi_status("nope", "open")

    command = world.send_command("surveyor-1", "goto_poi", poi=poi_id)
    assert world.command("surveyor-1") == command and command.issued_by == me
    with pytest.raises(o.OntologyError, match="field 'poi'"):
        world.send_command("surveyor-1", "goto_poi")
    world.ack(command.id, "in_progress", progress=0.25, robot="surveyor-1")
    ack = world.ack_of("surveyor-1")
    assert ack is not None and ack.command_id == command.id and ack.progress == 0.25
    goal = o.Goal(x=3.0, y=4.0, poi=poi_id)
    world.set_status("navigating", goal=goal, path_progress=0.5, robot="surveyor-1")
    status = world.status_of("surveyor-1")
    assert status is not None and status.goal == goal and status.mode == "navigating"

    assert [world.teleop("surveyor-1", 0.5, 0.1).seq for _ in range(3)] == [0, 1, 2]
    velocity = world.velocity("surveyor-1")
    assert velocity is not None and velocity.linear == 0.5 and velocity.seq == 2
    with pytest.raises(o.OntologyError, match="field 'linear'"):
        world.teleop("surveyor-1", 50.0, 0.0)


async def test_a_listing_skips_a_raw_value_outside_the_ontology(make_node: MakeNode) -> None:
    node = await make_node("cmd")
    world = WorldModel(node)
    poi_id, poi = world.add_poi(1.0, 1.0, "ok")
    node.topic("pois").put("/pois/raw", {"x": "bad"})  # a raw client, bypassing validation
    assert world.pois() == {poi_id: poi}
    with pytest.raises(o.OntologyError):
        world.poi("raw")


async def test_the_team_sees_alerts_pois_and_commands_of_each_other(make_node: MakeNode) -> None:
    commander = WorldModel(await make_node("commander", role="commander"))
    robot = WorldModel(await make_node("surveyor", role="robot"))
    rid = robot.node_id

    robot.start_alert("stuck")
    await eventually(lambda: rid in commander.alerts(), what="the robot's alert at the commander")
    assert commander.clear_all_alerts() == [rid]
    await eventually(lambda: robot.alerts() == {}, what="the clear at the robot")
    alert = robot.alerts(active_only=False)[rid]
    assert alert.set_by == commander.node_id

    commander.set_operation(True)
    poi_id, _ = commander.add_poi(5.0, 6.0, "window")
    command = commander.send_command(rid, "goto_poi", poi=poi_id)
    await eventually(lambda: robot.command(rid) == command, what="the command at the robot")
    assert robot.running and poi_id in robot.pois()

    robot.ack(command.id, "done", progress=1.0)
    robot.set_status("idle", message="arrived")
    robot.set_location(5.0, 6.0, 0.0)
    await eventually(
        lambda: (ack := commander.ack_of(rid)) is not None and ack.state == "done",
        what="the ack at the commander",
    )
    await eventually(lambda: rid in commander.locations(), what="the robot's location")
    status = commander.status_of(rid)
    assert status is not None and status.message == "arrived"


async def test_a_concurrent_set_and_clear_of_an_alert_leaves_it_raised(
    net: Net, start_node: StartNode
) -> None:
    operator = await start_node(net, "operator")
    commander = await start_node(net, "commander")
    op_id = operator.node_id
    WorldModel(operator).start_alert("first")
    await eventually(lambda: op_id in WorldModel(commander).alerts(), what="the first alert")

    await operator.stop()
    operator = await start_node(other_net(net), "operator")  # apart
    WorldModel(operator).start_alert("second")
    for _ in range(3):  # a longer history: the clear is the winner by rank (checked below)
        WorldModel(commander).clear_alert(op_id)
    assert WorldModel(commander).alerts() == {}
    await operator.stop()
    operator = await start_node(net, "operator")  # back together

    def both_raised() -> bool:
        return all(
            (alert := WorldModel(n).alerts().get(op_id)) is not None and alert.reason == "second"
            for n in (operator, commander)
        )

    await eventually(both_raised, timeout=10, what="the concurrent set winning over the clear")
    entry = WorldModel(commander).get(o.ALERTS, o.alert_key(op_id))
    assert entry is not None and entry.conflict  # both versions kept
    assert entry.winner.value is not None and entry.winner.value["active"] is False
    assert WorldModel(commander).clear_all_alerts() == [op_id]  # a clear that has seen both
    await eventually(lambda: WorldModel(operator).alerts() == {}, what="the clear at the operator")


async def test_read_modify_writes_keep_what_arrived_after_the_read(make_node: MakeNode) -> None:
    """Clearing the alerts shown, changing a POI shown, taking command as shown: a version
    that arrived after the read stays as a sibling instead of being overwritten unseen."""
    commander = WorldModel(await make_node("commander"))
    operator = WorldModel(await make_node("operator"))
    operator.start_alert("stuck")
    commander.add_poi(1.0, 2.0, "door", poi_id="p1")
    alerts_key = o.alert_key(operator.node_id)
    await eventually(lambda: commander.alert(operator.node_id) is not None, what="the alert")
    await eventually(lambda: operator.poi("p1") is not None, what="the POI")
    shown_alerts = {operator.node_id: commander.context(o.ALERTS, alerts_key)}
    shown_poi = commander.context(o.POIS, o.poi_key("p1"))
    # Meanwhile the operator clears and raises a new alert, and marks the POI visited.
    operator.clear_alert()
    operator.start_alert("battery low")
    operator.set_poi_status("p1", "visited")
    await eventually(
        lambda: (a := commander.alert(operator.node_id)) is not None and a.reason == "battery low",
        what="the new alert at the commander",
    )
    await eventually(
        lambda: commander.poi("p1").status == "visited",  # type: ignore[union-attr]
        what="the POI visited",
    )
    assert commander.clear_all_alerts(shown_alerts) == [operator.node_id]
    alert = commander.alert(operator.node_id)
    assert alert is not None and alert.active and alert.reason == "battery low"  # still raised
    commander.remove_poi("p1", context=shown_poi)
    statuses = sorted(p.status for p in commander.read_all(o.POIS, o.poi_key("p1"), o.Poi))
    assert statuses == ["removed", "visited"]  # both kept: a conflict to see, not a lost edit
    # Without a context, a helper changes what it reads now.
    assert commander.clear_all_alerts() == [operator.node_id]
    assert not commander.alert(operator.node_id).active  # type: ignore[union-attr]
    commander.remove_poi("p1")
    assert [p.status for p in commander.read_all(o.POIS, o.poi_key("p1"), o.Poi)] == ["removed"]


async def test_two_commanders_taking_command_concurrently_both_show(make_node: MakeNode) -> None:
    first = WorldModel(await make_node("commander-1"))
    second = WorldModel(await make_node("commander-2"))
    first.release_command()
    await eventually(lambda: second.command_holder() is not None, what="the holder key")
    seen = second.context(o.OPERATION, o.COMMAND_KEY)
    first.assume_command()
    await eventually(
        lambda: second.command_holder().holder == first.node_id,  # type: ignore[union-attr]
        what="the first commander's command",
    )
    second.assume_command(context=seen)
    holders = {h.holder for h in second.read_all(o.OPERATION, o.COMMAND_KEY, o.CommandHolder)}
    assert holders == {first.node_id, second.node_id}


async def test_who_wrote_a_version_is_its_writer_never_a_typed_field(make_node: MakeNode) -> None:
    """Issue 13: the typed writer fields are deprecated and ignored. The `Seen` readers name
    the origin of the version read (`writer_id` of it: the node that wrote it), whatever
    the value's ``changed_by``, ``holder``, ``designated_by``, ``set_by`` or ``issued_by``
    say; values without those fields are accepted."""
    mallory = await make_node("mallory", role="operator")
    world = WorldModel(mallory)
    me = mallory.node_id
    world.put(o.OPERATION, o.STATE_KEY, {"running": True, "changed_by": "commander-aa0001"})
    world.put(o.OPERATION, o.COMMAND_KEY, {"holder": "commander-aa0001", "holder_name": "boss"})
    world.put(o.POIS, o.poi_key("p1"), {"x": 1.0, "y": 2.0, "label": "d", "designated_by": "c"})
    world.put(o.ALERTS, o.alert_key("op-9"), {"active": True, "reason": "r", "set_by": "op-9"})
    world.put(o.COMMANDS, o.command_key("robot-1"), {"id": "c1", "kind": "stop"})  # untyped

    state = world.operation_seen()
    assert state is not None and state.value.changed_by == "commander-aa0001"
    assert writer_id(state.origin) == me
    holder = world.command_holder_seen()
    assert holder is not None and writer_id(holder.origin) == me
    assert writer_id(world.pois_seen()["p1"].origin) == me
    assert writer_id(world.alerts_seen()["op-9"].origin) == me
    command = world.command_seen("robot-1")
    assert command is not None and command.value.issued_by == "" and writer_id(command.origin) == me
    assert world.operation_seen() == world.read_seen(o.OPERATION, o.STATE_KEY, o.OperationState)
    assert world.read_seen(o.OPERATION, "/nothing-here", o.OperationState) is None


def test_writer_id_is_the_node_of_an_origin() -> None:
    assert writer_id("commander-aa0001") == "commander-aa0001"
    assert writer_id("commander-aa0001.12345") == "commander-aa0001"  # a later epoch
