"""The consoles and TAK (issue 15, points 3 and 4): what a Cursor-on-Target gateway writes for
the ATAK users it hears (their info with role ``tak``, location, emergency alert; the markers
they place as POI proposals) shows on every console, marked as from TAK via the gateway (the
writer of the version, never a typed field); the commander holding command accepts or
dismisses the proposals, over the proposal as shown.

The gateway is simulated: a real node of role ``gateway`` on the test's private group writes
those keys itself (in the development mode; the verified test makes it a member with a
credential of role ``gateway`` and the team's rules). Real nodes on 127.0.0.1, sessions and
headless pilots of `wm-console`.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.aio.conftest import MakeNode
from tests.console.fakes import asking, prompt_field, room_grid
from tests.console.test_app import SIZE, status, until
from tests.helpers import eventually
from wm_console.app import ConsoleApp
from wm_console.roles import CommanderScreen, OperatorScreen
from wm_console.services import ActionFailed, ActionRefused, ConsoleSession
from wm_console.widgets.mapview import MapView
from wm_console.widgets.tables import PROPOSAL_KEY, NodeList, PoiList
from wmds.aio import Node
from wmds.security.authority import Credential
from wmds.security.team_dir import add_member, init_team
from wmds.services import ontology as o
from wmds.services.grid import GridPublisher
from wmds.services.rules import team_rules
from wmds.services.world import WorldModel, now_ms

TAK_USER = "tak-android-1f2e"


class Gateway:
    """What `wm-cot` writes for the TAK users it hears, written by hand from its node."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.world = WorldModel(node)
        self.world.set_info("gateway", name=node.name)  # as `wm-cot` does at its start

    def join(self, node: str = TAK_USER, callsign: str = "Alpha") -> None:
        info = o.NodeInfo(name=callsign, role="tak", jaus_id="1.9.1")
        self.world.put(o.TEAM, o.info_key(node), info, self.world.context(o.TEAM, o.info_key(node)))

    def move(self, x: float, y: float, node: str = TAK_USER) -> None:
        key = o.location_key(node)
        here = o.Location(x=x, y=y, heading=0.0, source="self-located", stamp_ms=now_ms())
        self.world.put(o.POSITIONS, key, here, self.world.context(o.POSITIONS, key))

    def emergency(self, reason: str, node: str = TAK_USER) -> None:
        key = o.alert_key(node)
        alert = o.Alert(active=True, reason=reason)
        self.world.put(o.ALERTS, key, alert, self.world.context(o.ALERTS, key))

    def leave(self, node: str = TAK_USER) -> None:
        """TAK says the user is stale: the gateway deletes its info and location."""
        for topic, key in ((o.TEAM, o.info_key(node)), (o.POSITIONS, o.location_key(node))):
            self.node.topic(topic).delete(key)

    def propose(self, pid: str, x: float, y: float, label: str, callsign: str = "Alpha") -> None:
        self.world.propose_poi(
            pid, o.PoiProposal(x=x, y=y, label=label, callsign=callsign, uid=f"uid-{pid}")
        )


@dataclass
class Field:
    gateway: Gateway
    commander: ConsoleSession
    commander_node: Node
    operator: ConsoleSession
    clock: list[float]


@pytest.fixture
async def field(make_node: MakeNode) -> AsyncIterator[Field]:
    """A gateway, and the commander's and an operator's consoles (the commander's on a clock
    the test moves: heard times and fading)."""
    gateway_node = await make_node("gw-1", role="gateway")
    commander_node = await make_node("commander", role="commander")
    operator_node = await make_node("operator", role="operator")
    clock = [1000.0]
    commander = ConsoleSession(
        commander_node, commander_node, role="commander", peer_poll=0.1,
        stale_after=3.0, peer_timeout=6.0, clock=lambda: clock[0],
    )  # fmt: skip
    operator = ConsoleSession(operator_node, operator_node, role="operator", peer_poll=0.1)
    await commander.start()
    await operator.start()
    yield Field(Gateway(gateway_node), commander, commander_node, operator, clock)
    await operator.close()
    await commander.close()


def node_of(session: ConsoleSession, node_id: str):  # type: ignore[no-untyped-def]
    return next((n for n in session.nodes() if n.node_id == node_id), None)


async def test_tak_users_show_as_from_tak_heard_when_they_move_and_stay_past_the_peer_timeout(
    field: Field,
) -> None:
    field.gateway.join()
    field.gateway.move(2.0, 3.0)
    await eventually(lambda: (n := node_of(field.commander, TAK_USER)) and n.pose is not None)
    tak = node_of(field.commander, TAK_USER)
    assert tak is not None and tak.is_tak and tak.role == "tak" and tak.name == "Alpha"
    assert tak.via is not None and tak.via.name == "gw-1"
    assert tak.via_text == "TAK via gw-1, unverified"  # the development mode: not verified
    assert tak.last_heard_s == 0.0 and not tak.stale  # its location changed just now
    await eventually(lambda: node_of(field.commander, field.gateway.node.node_id) is not None)
    gateway = node_of(field.commander, field.gateway.node.node_id)
    assert gateway is not None and gateway.role == "gateway" and not gateway.is_tak

    field.clock[0] += 4.0  # no location change for 4 s (> stale_after)
    tak = node_of(field.commander, TAK_USER)
    assert tak is not None and tak.stale and tak.last_heard_s == 4.0 and not tak.lost
    field.clock[0] += 60.0  # far past the peer timeout: still shown (no beacons to expect)
    tak = node_of(field.commander, TAK_USER)
    assert tak is not None and tak.stale and tak.last_heard_s == 64.0

    moved_at = field.clock[0]
    field.gateway.move(2.5, 3.0)
    await eventually(
        lambda: (n := node_of(field.commander, TAK_USER)) and n.pose and n.pose.x == 2.5
    )
    tak = node_of(field.commander, TAK_USER)
    assert tak is not None and not tak.stale and tak.last_heard_s == field.clock[0] - moved_at

    field.gateway.leave()  # the gateway's word: TAK says it is stale
    await eventually(lambda: node_of(field.commander, TAK_USER) is None)


async def test_a_node_writing_its_own_tak_info_is_not_from_tak(field: Field) -> None:
    """ "From TAK" is the writer (another node wrote the info), never the typed role alone."""
    me = field.commander_node.node_id
    field.gateway.join("pretender", "x")
    await eventually(lambda: node_of(field.commander, "pretender") is not None)
    assert node_of(field.commander, "pretender").is_tak  # type: ignore[union-attr]
    # the commander's own node calling itself a TAK user: written by itself, not via anyone
    Gateway(field.commander_node).join(me, "me")
    await eventually(lambda: node_of(field.commander, me).role == "tak")  # type: ignore[union-attr]
    mine = node_of(field.commander, me)
    assert mine is not None and not mine.is_tak and mine.via is None


async def test_a_tak_emergency_shows_as_from_tak_and_the_commander_clears_it(
    field: Field,
) -> None:
    field.gateway.join()
    field.gateway.emergency("man down")
    await eventually(lambda: len(field.commander.alerts()) == 1)
    (alert,) = field.commander.alerts()
    assert alert.from_tak and alert.reason == "man down"
    assert alert.source_text == "Alpha (TAK via gw-1, unverified)"
    tak = node_of(field.commander, TAK_USER)
    assert tak is not None and tak.alert_active and tak.alert_reason == "man down"

    field.commander.assume_command()
    cleared = field.commander.clear_all_alerts(field.commander.nodes())
    assert cleared == [TAK_USER]
    gateway_world = field.gateway.world
    await eventually(lambda: TAK_USER not in gateway_world.alerts())


async def test_the_commander_accepts_and_dismisses_proposals_others_are_refused(
    field: Field,
) -> None:
    field.gateway.propose("m1", 4.0, 5.0, "door", callsign="Alpha")
    field.gateway.propose("m2", 6.0, 1.0, "smoke")
    await eventually(lambda: len(field.commander.proposals()) == 2)
    await eventually(lambda: len(field.operator.proposals()) == 2)  # every role sees them
    door, smoke = field.commander.proposals()
    assert (door.label, door.x, door.y, door.callsign) == ("door", 4.0, 5.0, "Alpha")
    assert door.title == "door (Alpha)" and door.via_text == "TAK via gw-1, unverified"

    with pytest.raises(ActionRefused, match="only the commander can accept a POI proposed"):
        field.operator.accept_proposal("m1")
    with pytest.raises(ActionRefused, match="only the commander can dismiss"):
        field.operator.dismiss_proposal("m1")
    with pytest.raises(ActionRefused, match="assume command first"):
        field.commander.accept_proposal("m1", door.context)

    field.commander.assume_command()
    poi = field.commander.accept_proposal("m1", door.context)
    assert (poi.label, poi.x, poi.y) == ("door", 4.0, 5.0)
    assert [p.proposal_id for p in field.commander.proposals()] == ["m2"]
    await eventually(lambda: [p.label for p in field.operator.pois()] == ["door"])
    await eventually(lambda: [p.proposal_id for p in field.operator.proposals()] == ["m2"])
    with pytest.raises(ActionFailed, match="no proposal 'm1' is held"):
        field.commander.accept_proposal("m1", door.context)

    # TAK moves the marker after the commander's screen showed it: refused, nothing written
    field.gateway.propose("m2", 6.5, 1.0, "smoke")
    await eventually(lambda: field.commander.proposal("m2").x == 6.5)  # type: ignore[union-attr]
    with pytest.raises(ActionFailed, match="changed on TAK since it was shown"):
        field.commander.accept_proposal("m2", smoke.context)
    assert [p.label for p in field.commander.pois()] == ["door"]

    field.commander.dismiss_proposal("m2", field.commander.proposal("m2").context)  # type: ignore[union-attr]
    assert field.commander.proposals() == []
    await eventually(lambda: field.operator.proposals() == [])
    assert [p.label for p in field.commander.pois()] == ["door"]


# -- verified: the gateway is a member of role gateway -------------------------------------


@pytest.fixture(scope="module")
def members(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Credential]:
    directory: Path = tmp_path_factory.mktemp("team")
    init_team(directory)
    return {
        name: add_member(directory, name, role, member, issued_ms=1)
        for name, role, member in (
            ("commander", "commander", "commander-bb0001"),
            ("gateway", "gateway", "gateway-bb0002"),
            ("operator", "operator", "operator-bb0003"),
        )
    }


async def test_verified_a_gateway_brings_tak_users_in_and_an_operator_cannot(
    make_node: MakeNode, members: dict[str, Credential]
) -> None:
    nodes = {}
    for name, credential in members.items():
        rules = None if name == "operator" else team_rules  # a rogue's node skips its check
        nodes[name] = await make_node(
            name, role=credential.role, credential=credential, rules=rules
        )
    session = ConsoleSession(nodes["commander"], nodes["commander"], role="commander")
    async with session:
        gateway = Gateway(nodes["gateway"])
        gateway.join()
        gateway.move(1.0, 1.0)
        gateway.propose("m1", 2.0, 2.0, "door")
        # a member that is not a gateway cannot bring anyone in (the commander's node
        # checks the writer's certificate): its user never shows
        rogue = Gateway.__new__(Gateway)
        rogue.node, rogue.world = nodes["operator"], WorldModel(nodes["operator"])
        rogue.join("tak-rogue-0001", "Mallory")
        rogue.propose("m2", 3.0, 3.0, "trap")
        await eventually(lambda: node_of(session, TAK_USER) is not None, timeout=10)
        await eventually(lambda: len(session.proposals()) == 1, timeout=10)
        tak = node_of(session, TAK_USER)
        assert tak is not None and tak.is_tak and tak.via_text == "TAK via gateway"
        (proposal,) = session.proposals()
        assert proposal.via_text == "TAK via gateway" and proposal.label == "door"
        assert node_of(session, "tak-rogue-0001") is None

        session.assume_command()
        poi = session.accept_proposal("m1", proposal.context)  # the commander's node's rules
        assert poi.label == "door" and session.proposals() == []
        gateway_world = gateway.world
        await eventually(lambda: [p.label for p in gateway_world.pois().values()] == ["door"])
        await eventually(lambda: gateway_world.proposals_seen() == {})


# -- the consoles --------------------------------------------------------------------------


def map_text(app: ConsoleApp) -> str:
    return app.screen.query_one(MapView).render().plain


async def test_commander_keys_accept_and_dismiss_a_proposal_from_the_poi_list(
    make_node: MakeNode,
) -> None:
    gateway = Gateway(await make_node("gw-1", role="gateway"))
    node = await make_node("commander", role="commander")
    GridPublisher(node).publish(room_grid())
    world = WorldModel(node)
    app = ConsoleApp(ConsoleSession(node, node, role="commander", peer_poll=0.2))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        pois = app.screen.query_one(PoiList)
        gateway.propose("m1", 4.0, 5.0, "door")
        gateway.join()
        gateway.move(2.0, 3.0)
        await until(pilot, lambda: pois.row_count == 1, timeout=10)
        await until(pilot, lambda: "?" in map_text(app) and "T" in map_text(app))
        nodes = app.screen.query_one(NodeList)
        await until(pilot, lambda: TAK_USER in nodes.keys)
        row = nodes.cells[nodes.keys.index(TAK_USER)]
        assert "Alpha · TAK via gw-1, unverified" in row[0].plain and row[2].plain == "TAK"
        assert row[4].plain == "-"  # no store of its own to be in sync

        await pilot.press("y")  # refused: command not held; nothing written
        assert "assume command first" in status(app)
        assert list(world.proposals_seen()) == ["m1"]

        await pilot.press("a")
        view = app.screen.query_one(MapView)
        view.move_cursor_to(4.0, 5.0)  # Enter on the proposal's ? selects it in the list
        await pilot.press("enter")
        assert "proposed on TAK (TAK via gw-1, unverified): door" in status(app)
        assert pois.selected_proposal is not None and pois.selected_proposal.proposal_id == "m1"
        await pilot.press("y")
        assert world.proposals_seen() == {}
        (poi,) = world.pois().values()
        assert poi.label == "door" and (poi.x, poi.y) == (4.0, 5.0)
        assert "TAK proposal accepted: POI 1 “door”" in status(app)
        assert pois.row_count == 1 and pois.selected_proposal is None

        gateway.propose("m2", 6.0, 1.0, "smoke")
        await until(pilot, lambda: pois.row_count == 2)
        await pilot.press("delete")  # on the POI: removes it, the proposal stays
        await until(pilot, lambda: pois.keys == [PROPOSAL_KEY + "m2"])
        await pilot.press("delete")  # on a proposal: Delete says how, removes nothing
        assert list(world.proposals_seen()) == ["m2"]
        await pilot.press("d")
        assert world.proposals_seen() == {}
        assert "TAK proposal dismissed: “smoke (Alpha)”" in status(app)
        assert pois.row_count == 0
        await pilot.press("d")  # nothing to dismiss: said, nothing done
        assert "no POI proposed on TAK" in status(app)


async def test_other_roles_see_proposals_and_tak_users_and_their_keys_stay_typed_text(
    make_node: MakeNode,
) -> None:
    gateway = Gateway(await make_node("gw-1", role="gateway"))
    node = await make_node("operator", role="operator")
    GridPublisher(node).publish(room_grid())
    app = ConsoleApp(ConsoleSession(node, node, role="operator", peer_poll=0.2))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, OperatorScreen)
        gateway.propose("m1", 4.0, 5.0, "door")
        gateway.join()
        gateway.move(2.0, 3.0)
        gateway.emergency("man down")
        await until(pilot, lambda: "?" in map_text(app) and "T" in map_text(app), timeout=10)
        await until(pilot, lambda: "TAK emergency: Alpha (TAK via gw-1" in status(app))
        assert app.screen.query_one(PoiList).row_count == 0  # an operator's list: POIs only

        await pilot.press("r")  # the alert's question is modal: y and d are typed text
        assert asking(app) == "alert-reason"
        await pilot.press("y", "d")
        assert prompt_field(app).value == "yd"
        await pilot.press("escape")
        assert list(WorldModel(gateway.node).proposals_seen()) == ["m1"]
