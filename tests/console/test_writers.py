"""Writers are derived, not typed (issue 13, point 5): the console names who wrote each version
from its dot's origin (the member its certificate names, checked with the version's
signature), never from a field the writer typed (``changed_by``, ``holder_name``, ...).

Headless pilot tests with real member nodes (a team made with `wmds.security.team_dir` in a
temporary directory, nodes with `NodeConfig(credential=..., rules=team_rules)`, on a private
multicast group of 127.0.0.1), an embedded console and one attached through
`wmds.api.client.RestStore`; and the development mode (team key only), where the console
marks every writer unverified and says so in the node view.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from rich.text import Text

from tests.aio.conftest import MakeNode, Net, node_config
from tests.api.conftest import TOKEN
from tests.console.fakes import FakeStore, sync
from tests.console.test_app import SIZE, until
from wm_console.app import ConsoleApp
from wm_console.roles import AnalystScreen, CommanderScreen, OperatorScreen
from wm_console.services import ActionRefused, ConsoleSession, OperationView, WriterView
from wm_console.widgets.indicator import OperationIndicator
from wm_console.widgets.tables import NodeList
from wmds.aio import Node
from wmds.api import RestServer, create_app
from wmds.security.authority import Credential
from wmds.security.team_dir import add_member, init_team
from wmds.security.team_policy import Member
from wmds.services import ontology as o
from wmds.services.rules import team_rules

COMMANDER = "commander-aa0001"
MAPPER = "mapper-aa0002"
OPERATOR = "operator-1-aa0003"
ROGUE = "operator-2-aa0004"
ANALYST = "analyst-aa0005"


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Credential]:
    """A team directory: a commander, a robot and its operator, a second operator, an analyst."""
    directory = tmp_path_factory.mktemp("team")
    init_team(directory)
    return {
        name: add_member(directory, name, role, member, robot=robot, issued_ms=1)
        for name, role, member, robot in (
            ("commander", "commander", COMMANDER, ""),
            ("mapper", "robot", MAPPER, ""),
            ("operator-1", "operator", OPERATOR, MAPPER),
            ("operator-2", "operator", ROGUE, ""),
            ("analyst", "analyst", ANALYST, ""),
        )
    }


async def member(make_node: MakeNode, credential: Credential, *, rules: Any = team_rules) -> Node:
    """A started member node (`rules=None`: a rogue's node, which skips its own check)."""
    return await make_node(
        credential.name, role=credential.role, credential=credential, rules=rules
    )


def indicator_text(app: ConsoleApp) -> str:
    return str(app.screen.query_one(OperationIndicator).render())


def node_view_title(app: ConsoleApp) -> str:
    return Text.from_markup(app.screen.query_one(NodeList).border_title or "").plain


async def test_the_operator_console_shows_who_started_the_operation_from_its_writer(
    make_node: MakeNode, team: dict[str, Credential]
) -> None:
    """The commander's node writes the operation state and takes command with typed fields
    naming the operator; the operator's console shows the commander, from its certificate."""
    commander = await member(make_node, team["commander"])
    operator = await member(make_node, team["operator-1"])
    session = ConsoleSession(operator, operator, role="operator", robot=MAPPER, peer_poll=0.2)
    app = ConsoleApp(session)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, OperatorScreen)
        assert "writers verified: team" in node_view_title(app)
        assert "dev mode" not in node_view_title(app)
        await until(pilot, lambda: operator.writer(commander.replica.origin) is not None)

        # typed fields that lie: they name the operator; the writer is the commander
        commander.topic(o.OPERATION).put(o.COMMAND_KEY, {"holder": OPERATOR, "holder_name": "x"})
        commander.topic(o.OPERATION).put(o.STATE_KEY, {"running": True, "changed_by": OPERATOR})
        indicator = app.screen.query_one(OperationIndicator)
        await until(pilot, lambda: indicator.has_class("-running"), timeout=10)
        await until(pilot, lambda: "started by" in indicator_text(app))
        text = indicator_text(app)
        assert "started by commander (commander), who holds command" in text, text
        assert "operator-1" not in text and OPERATOR not in text

        view = session.operation()
        assert view.changed_by == COMMANDER and view.changed_by_name == "commander"
        assert view.changed_by_writer is not None and view.changed_by_writer.verified
        assert view.command_holder == COMMANDER and view.command_holder_name == "commander"
        assert not view.holds_command  # the typed holder names this operator: it does not count

        # a POI the commander designates names its writer too, whatever its typed field
        commander.topic(o.POIS).put(
            o.poi_key("p1"), {"x": 1.0, "y": 2.0, "label": "door", "designated_by": OPERATOR}
        )
        await until(pilot, lambda: len(session.pois()) == 1, timeout=10)
        (poi,) = session.pois()
        assert poi.designated_by == COMMANDER and poi.designated_by_writer is not None
        assert poi.designated_by_writer.text == "commander (commander)"

        commander.topic(o.OPERATION).put(o.STATE_KEY, {"running": False, "changed_by": OPERATOR})
        await until(pilot, lambda: indicator.has_class("-stopped"), timeout=10)
        await until(pilot, lambda: "stopped by commander (commander)" in indicator_text(app))


async def test_a_rogue_typed_changed_by_never_appears_as_a_writer(
    make_node: MakeNode, team: dict[str, Credential]
) -> None:
    """A rogue member (a valid operator's credential, a node that skips its own check)
    writes the operation state naming the commander: every honest node refuses it, and the
    commander's console never shows it, nor the commander as its writer. The commander's
    own edits of an object name the commander, whatever the typed ``edited_by`` says."""
    commander = await member(make_node, team["commander"])
    rogue = await member(make_node, team["operator-2"], rules=None)
    session = ConsoleSession(commander, commander, role="commander", peer_poll=0.2)
    app = ConsoleApp(session)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        await until(pilot, lambda: commander.writer(rogue.replica.origin) is not None)
        rogue.topic(o.OPERATION).put(o.STATE_KEY, {"running": True, "changed_by": COMMANDER})
        rogue.topic(o.OPERATION).put(o.COMMAND_KEY, {"holder": ROGUE, "holder_name": "commander"})
        location = o.location_key(ROGUE)
        rogue.topic(o.POSITIONS).put(location, {"x": 0.0, "y": 0.0, "heading": 0.0,
                                                "source": "manual", "stamp_ms": 1})  # fmt: skip
        await until(pilot, lambda: commander.topic(o.POSITIONS).get(location), timeout=10)
        await until(
            pilot, lambda: commander.counters()["rejected"]["unauthorized"] >= 2, timeout=10
        )
        await pilot.pause(0.5)
        indicator = app.screen.query_one(OperationIndicator)
        assert indicator.has_class("-stopped")
        text = indicator_text(app)
        assert "started by" not in text and "command: nobody" in text, text
        view = session.operation()
        assert view.changed_by_writer is None and view.command_holder_writer is None

        # the commander writes an object whose typed fields name the rogue
        value = {"title": "barrel", "created_by": ROGUE, "edited_by": ROGUE, "edited_ms": 1}
        commander.topic(o.OBJECTS).put(o.object_key("obj-1"), value)
        await until(pilot, lambda: len(session.objects()) == 1)
        (obj,) = session.objects()
        assert obj.edited_by == COMMANDER and obj.edited_by_text == "commander (commander)"
        assert {v.author for v in obj.versions} == {COMMANDER}
        assert "operator-2" not in str(obj.versions) and ROGUE not in obj.edited_by_text


async def test_development_mode_marks_writers_unverified(make_node: MakeNode) -> None:
    """Team key only: a node writes the operation state naming the commander in its typed
    field; the commander's console shows that node's announced name, marked unverified, and
    says in the node view that writers are not verified."""
    commander = await make_node("commander", role="commander")
    mallory = await make_node("mallory", role="operator")
    assert commander.member is None
    session = ConsoleSession(commander, commander, role="commander", peer_poll=0.2)
    app = ConsoleApp(session)
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        trust = session.trust()
        assert not trust.verified and "not verified" in node_view_title(app)
        mallory_session = ConsoleSession(mallory, mallory, role="operator", name="mallory")
        await mallory_session.start()
        try:
            await until(pilot, lambda: any(n.name == "mallory" for n in session.nodes()))
            mallory.topic(o.OPERATION).put(
                o.STATE_KEY, {"running": True, "changed_by": commander.node_id}
            )
            indicator = app.screen.query_one(OperationIndicator)
            await until(pilot, lambda: indicator.has_class("-running"), timeout=10)
            await until(pilot, lambda: "started by" in indicator_text(app))
            text = indicator_text(app)
            assert "started by mallory (unverified)" in text, text
            assert "started by commander" not in text
            view = session.operation()
            assert view.changed_by == mallory.node_id and view.changed_by_writer is not None
            assert not view.changed_by_writer.verified

            await pilot.press("a")  # the commander's own console: its own writes
            await until(pilot, lambda: session.holds_command())
            await until(pilot, lambda: "command: you" in indicator_text(app))
        finally:
            await mallory_session.close()


# -- attached: the writer comes through the REST API -------------------------------------------


class ServedTeam:
    """A commander's and an analyst's member nodes on one private group, in a background
    thread's event loop, with the analyst's REST API served (token `TOKEN`) for a
    `RestStore` in the test's own loop. `call(fn)` runs `fn()` in the nodes' loop."""

    def __init__(self, root: Path, net: Net, team: dict[str, Credential]) -> None:
        self.root, self.net, self.team = root, net, team
        self.url = ""
        self.commander: Node | None = None
        self.analyst: Node | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._serve()), daemon=True)

    def start(self) -> ServedTeam:
        self._thread.start()
        if not self._ready.wait(20):
            raise RuntimeError("the nodes did not start within 20 s")
        if self._error is not None:
            raise self._error
        return self

    def call(self, fn: Callable[[], Any], timeout: float = 20.0) -> Any:
        assert self._loop is not None

        async def run() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout)

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(20)

    def _config(self, name: str) -> Any:
        credential = self.team[name]
        return node_config(
            self.net, self.root / name, name, role=credential.role,
            credential=credential, rules=team_rules,
        )  # fmt: skip

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            async with (
                Node(self._config("commander")) as commander,
                Node(self._config("analyst")) as analyst,
            ):
                self.commander, self.analyst = commander, analyst
                async with RestServer(create_app(analyst, token=TOKEN), "127.0.0.1", 0) as server:
                    self.url = server.url
                    self._ready.set()
                    await self._stop.wait()
        except BaseException as exc:
            self._error = exc
            self._ready.set()


@pytest.fixture
def served_team(tmp_path: Path, net: Net, team: dict[str, Credential]) -> Iterator[ServedTeam]:
    served = ServedTeam(tmp_path, net, team).start()
    yield served
    served.stop()


@pytest.fixture
async def attached(served_team: ServedTeam) -> AsyncIterator[Any]:
    from wmds.api.client import RestStore

    store = RestStore(served_team.url, token=TOKEN, timeout=5.0)
    yield store
    store.close()


async def test_an_attached_console_names_the_verified_writer_through_rest(
    served_team: ServedTeam, attached: Any
) -> None:
    """``wm-console --attach``: the analyst's console over `RestStore` shows the commander's
    verified writes as the commander's, whatever their typed fields name."""
    store = attached
    assert store.member is not None and store.member.id == ANALYST
    commander = served_team.commander
    assert commander is not None
    analyst = served_team.analyst
    assert analyst is not None
    for _ in range(200):  # the commander's certificate reaches the analyst's node
        if await asyncio.to_thread(
            served_team.call, lambda: analyst.writer(commander.replica.origin)
        ):
            break
        await asyncio.sleep(0.05)
    session = ConsoleSession(store, None, role="analyst")
    app = ConsoleApp(session, on_exit=_closing(store))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, AnalystScreen)
        assert session.trust().verified and "writers verified" in node_view_title(app)

        def started() -> None:
            assert commander is not None
            commander.topic(o.OPERATION).put(o.STATE_KEY, {"running": True, "changed_by": ANALYST})
            value = {"title": "barrel", "created_by": ANALYST, "edited_by": ANALYST,
                     "edited_ms": 1}  # fmt: skip
            commander.topic(o.OBJECTS).put(o.object_key("obj-1"), value)

        await asyncio.to_thread(served_team.call, started)
        indicator = app.screen.query_one(OperationIndicator)
        await until(pilot, lambda: indicator.has_class("-running"), timeout=10)
        await until(pilot, lambda: "started by commander (commander)" in indicator_text(app))
        await until(pilot, lambda: len(session.objects()) == 1, timeout=10)
        (obj,) = session.objects()
        assert obj.edited_by_text == "commander (commander)"
        writer = store.writer(commander.replica.origin)
        assert writer is not None and (writer.id, writer.name, writer.role) == (
            COMMANDER,
            "commander",
            "commander",
        )


def _closing(store: Any) -> Callable[[], Any]:
    async def close() -> None:
        store.close()

    return close


# -- the session's view, on fake stores (no network) -------------------------------------------


class MemberStore(FakeStore):
    """A `FakeStore` of a member of a team: it names the verified writers it was told."""

    def __init__(self, node_id: str, name: str, role: str, members: dict[str, Member]) -> None:
        super().__init__(node_id, name, role)
        self.members = members
        self.member = members[node_id]
        self.team = "0123456789abcdef"
        self.trust = f"team {self.team}: member {name} ({role}); records signed and checked"

    def writer(self, origin: str) -> Member | None:
        return self.members.get(origin)


def test_writer_texts() -> None:
    assert WriterView("c-1", "commander", "commander", verified=True).text == (
        "commander (commander)"
    )
    assert WriterView("c-1", "commander", "commander").text == "commander (unverified)"
    started = WriterView("c-1", "commander", "commander", verified=True)
    other = WriterView("c-2", "deputy", "commander", verified=True)
    view = OperationView(running=True, changed_by_writer=started, command_holder_writer=started)
    assert view.summary == "started by commander (commander), who holds command"
    view = OperationView(running=False, changed_by_writer=started, command_holder_writer=other)
    assert view.summary == "stopped by commander (commander) · command: deputy (commander)"
    view = OperationView(
        running=True, changed_by_writer=started, command_holder_writer=started, holds_command=True
    )
    assert view.summary == "started by commander (commander) · command: you"
    assert OperationView().summary == "command: nobody"


def test_the_session_names_writers_by_the_store_never_by_typed_fields() -> None:
    """A member's store names the verified writer of each version: command held by the
    commander even though the typed holder names this analyst; refusals name that writer;
    an origin the store does not know is shown by its announced name, unverified."""
    members = {
        "cmdr-1": Member("cmdr-1", "commander", "commander"),
        "anlst-1": Member("anlst-1", "analyst", "analyst"),
    }
    commander = MemberStore("cmdr-1", "commander", "commander", members)
    analyst = MemberStore("anlst-1", "analyst", "analyst", members)
    stranger = FakeStore("stranger-1", "stranger", "operator")
    world = ConsoleSession(commander, None, role="commander").world
    world.put(o.OPERATION, o.COMMAND_KEY, {"holder": "anlst-1", "holder_name": "analyst"})
    world.put(o.OPERATION, o.STATE_KEY, {"running": True, "changed_by": "anlst-1"})
    ConsoleSession(stranger, None, role="commander").world.set_info("operator", name="stranger")
    stranger.topic(o.POIS).put(o.poi_key("p1"), {"x": 1.0, "y": 1.0, "label": "door",
                                                 "designated_by": "cmdr-1"})  # fmt: skip
    sync(commander, analyst)
    sync(stranger, analyst)

    session = ConsoleSession(analyst, None, role="analyst")
    trust = session.trust()
    assert trust.verified and trust.title == "writers verified: team 01234567"
    view = session.operation()
    assert view.summary == "started by commander (commander), who holds command"
    assert view.command_holder == "cmdr-1" and not view.holds_command
    (poi,) = session.pois()
    assert poi.designated_by_writer == WriterView("stranger-1", "stranger", "operator")
    assert poi.designated_by_writer.text == "stranger (unverified)"

    # the analyst's own console cannot "hold command" by a typed holder naming it
    as_commander = ConsoleSession(analyst, None, role="commander")
    assert not as_commander.holds_command()
    with pytest.raises(ActionRefused, match=r"commander \(commander\) holds it"):
        as_commander.start_operation()
    assert ConsoleSession(commander, None, role="commander").holds_command()


def test_a_store_without_writers_is_the_development_mode() -> None:
    session = ConsoleSession(FakeStore("c-1", "commander", "commander"), None, role="commander")
    trust = session.trust()
    assert not trust.verified and trust.title == "dev mode: writers not verified"
    assert "not verified" in trust.line
    session.world.set_info("commander", name="commander")
    session.world.assume_command("someone else")
    session.world.set_operation(True)
    view = session.operation()
    assert view.summary == "started by commander (unverified) · command: you"
    assert view.changed_by_writer is not None and not view.changed_by_writer.verified
