"""The gateway live, against independent TAK clients: `pytak` (a TAK client library) connects
to the streaming port and reads what the team shows, parsed by `takproto`; a pytak sender's
PLI becomes a member of the team at every node; a plain TCP client reads the same events. Real
nodes of a team with an authority (the gateway holds a credential of role ``gateway``) on a
private multicast group on 127.0.0.1, real TCP on loopback."""

from __future__ import annotations

import asyncio
import time
import xml.etree.ElementTree as ET
from collections.abc import AsyncIterator
from configparser import ConfigParser
from dataclasses import dataclass
from typing import Any

import pytak
import pytest
import takproto

from tests.aio.conftest import MakeNode
from tests.console.fakes import room_grid
from tests.cot.live import ORIGIN, TIMEOUT_S, pli, until
from wm_console.app import ConsoleApp
from wm_console.services import ConsoleSession
from wm_console.widgets.mapview import MapView
from wm_console.widgets.tables import NodeList
from wm_cot.gateway import Gateway, GatewayError, resolve_origin
from wm_cot.geo import MapOrigin, to_geo, to_map
from wm_cot.transport import CotServer
from wmds.aio import Node
from wmds.security.authority import Credential
from wmds.security.team_dir import add_member, init_team
from wmds.services import ontology as o
from wmds.services.grid import GridPublisher
from wmds.services.rules import team_rules
from wmds.services.world import WorldModel


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Credential]:
    directory = tmp_path_factory.mktemp("team")
    init_team(directory)
    return {
        name: add_member(directory, name, role, member, robot=robot, issued_ms=1)
        for name, role, member, robot in (
            ("commander", "commander", "commander-c1", ""),
            ("operator-1", "operator", "operator-1-o1", ""),
            ("cot", "gateway", "cot-g1", ""),
            ("mapper", "robot", "mapper-m1", ""),
        )
    }


@dataclass
class Live:
    commander_node: Node
    commander: WorldModel
    operator: WorldModel
    gateway: Gateway
    server: CotServer
    port: int


@pytest.fixture
async def live(make_node: MakeNode, team: dict[str, Credential]) -> AsyncIterator[Live]:
    nodes = {}
    for name in ("commander", "operator-1", "cot"):
        credential = team[name]
        nodes[name] = await make_node(
            name, role=credential.role, credential=credential, rules=team_rules
        )
    commander = WorldModel(nodes["commander"])
    commander.set_info("commander")
    operator = WorldModel(nodes["operator-1"])
    operator.set_info("operator")
    origin = await resolve_origin(nodes["cot"], ORIGIN, wait_s=0.5)
    gateway = Gateway(nodes["cot"], origin, "t1", rebuild_gap_s=0.02)
    server = await CotServer.start("127.0.0.1", 0, gateway.received, gateway.counters)
    server.on_connect = gateway.welcome
    gateway.streams.append(server.broadcast)
    stop = asyncio.Event()
    task = asyncio.create_task(gateway.run(stop))
    try:
        yield Live(nodes["commander"], commander, operator, gateway, server, server.address[1])
    finally:
        stop.set()
        await task
        await server.close()


class Collect(pytak.RXWorker):  # type: ignore[misc]
    """A pytak receive worker that keeps what it reads, parsed by takproto."""

    def __init__(self, reader: Any, config: Any) -> None:
        super().__init__(asyncio.Queue(), config, reader)
        self.messages: list[Any] = []

    async def handle_data(self, data: bytes) -> None:  # pragma: no cover - unused by run_once
        pass

    async def put_queue(self, data: Any, queue_arg: Any = None) -> None:
        if isinstance(data, bytes | bytearray):  # XML: takproto parses it into a TakMessage
            data = takproto.parse_proto(takproto.xml2proto(bytes(data)))
        message = data
        self.messages.append(message)


def pytak_config(port: int, **extra: str) -> Any:
    config = ConfigParser()
    config["cot"] = {"COT_URL": f"tcp://127.0.0.1:{port}", **extra}
    return config["cot"]


async def pytak_client(port: int) -> tuple[Collect, Any, asyncio.Task[None]]:
    config = pytak_config(port)
    reader, writer = await pytak.protocol_factory(config)
    worker = Collect(reader, config)
    return worker, writer, asyncio.create_task(worker.run())


def by_uid(messages: list[Any]) -> dict[str, Any]:
    return {m.cotEvent.uid: m.cotEvent for m in messages if m is not None and m != -1}


async def test_a_pytak_client_receives_the_team_s_pois_positions_and_alerts(live: Live) -> None:
    x, y = 12.5, -30.0
    poi_id, _ = live.commander.add_poi(x, y, "corridor east")
    live.operator.set_location(3.0, 4.0, 0.5, source="self-located")
    live.operator.start_alert("man down")
    worker, writer, task = await pytak_client(live.port)
    try:
        uids = {
            f"wm.t1.poi.{poi_id}",
            f"wm.t1.node.{live.operator.node_id}",
            f"wm.t1.alert.{live.operator.node_id}",
        }
        events = await until(
            lambda: (got := by_uid(worker.messages)) and uids <= set(got) and got,
            "the POI, the operator and its alert at the pytak client",
        )
        poi = events[f"wm.t1.poi.{poi_id}"]
        assert poi.type == "b-m-p-s-m"
        assert poi.detail.contact.callsign == "corridor east"
        back = to_map(ORIGIN, poi.lat, poi.lon)
        assert abs(back[0] - x) < 0.5 and abs(back[1] - y) < 0.5
        member = events[f"wm.t1.node.{live.operator.node_id}"]
        assert member.type == "a-f-G-U-C" and member.detail.contact.callsign == "operator-1"
        assert member.detail.group.role == "Team Member"
        alert = events[f"wm.t1.alert.{live.operator.node_id}"]
        assert alert.type == "b-a-o-tbl" and "man down" in alert.detail.xmlDetail

        # a POI designated while connected arrives within the lag goal
        started = time.monotonic()
        late_id, _ = live.commander.add_poi(1.0, 2.0, "stairs")
        await until(lambda: f"wm.t1.poi.{late_id}" in by_uid(worker.messages), "the new POI")
        assert time.monotonic() - started < 2.0
    finally:
        task.cancel()
        writer.close()


async def test_a_plain_tcp_client_reads_the_events_as_xml(live: Live) -> None:
    poi_id, _ = live.commander.add_poi(-5.0, 7.0, "door")
    reader, writer = await asyncio.open_connection("127.0.0.1", live.port)
    try:
        data = b""
        wanted = f'uid="wm.t1.poi.{poi_id}"'.encode()
        deadline = time.monotonic() + TIMEOUT_S
        while wanted not in data:
            assert time.monotonic() < deadline, data[-500:]
            data += await asyncio.wait_for(reader.read(65536), TIMEOUT_S)
        start = data.rindex(b"<event", 0, data.index(wanted))
        event = ET.fromstring(data[start : data.index(b"</event>", start) + len(b"</event>")])
        assert event.get("type") == "b-m-p-s-m"
        point = event.find("point")
        assert point is not None
        back = to_map(ORIGIN, float(point.get("lat", "nan")), float(point.get("lon", "nan")))
        assert abs(back[0] + 5.0) < 0.5 and abs(back[1] - 7.0) < 0.5
    finally:
        writer.close()


async def test_a_tak_user_s_pli_becomes_a_member_at_every_node(live: Live) -> None:
    x, y = 40.0, -12.0
    lat, lon = to_geo(ORIGIN, x, y)
    config = pytak_config(live.port)
    _, writer = await pytak.protocol_factory(config)
    try:
        writer.write(pli("ANDROID-viper-01", "VIPER", lat, lon, course=30.0))
        await writer.drain()

        def tak_user() -> tuple[str, o.NodeInfo] | None:
            for node_id, info in live.commander.team().items():
                if info.role == "tak" and info.name == "VIPER":
                    return node_id, info
            return None

        node_id, _ = await until(tak_user, "the TAK user at the commander's node")
        assert node_id.startswith(o.TAK_PREFIX)
        location = await until(lambda: live.commander.location(node_id), "its location")
        assert abs(location.x - x) < 0.5 and abs(location.y - y) < 0.5
        # course 30 is the map's +y (ORIGIN's heading): heading pi/2 in the map frame
        assert abs(location.heading - 1.5708) < 0.01
        # the writer is the gateway, a fact of the record, not a field
        seen = live.commander.read_seen(o.TEAM, o.info_key(node_id), o.NodeInfo)
        assert seen is not None
        writer_member = live.commander.store.writer(seen.origin)  # type: ignore[attr-defined]
        assert writer_member is not None and writer_member.role == "gateway"
    finally:
        writer.close()


async def test_malformed_and_hostile_input_is_dropped_and_counted(live: Live) -> None:
    _, writer = await asyncio.open_connection("127.0.0.1", live.port)
    try:
        bomb = (
            b'<?xml version="1.0"?><!DOCTYPE e [<!ENTITY a "aaaaaaaaaa">'
            b'<!ENTITY b "&a;&a;&a;&a;">]><event uid="x">&b;</event>'
        )
        writer.write(b"<event uid='no-type'/>" + bomb + b"<event><point lat='x'/></event>")
        lat, lon = to_geo(ORIGIN, 1.0, 1.0)
        writer.write(pli("ANDROID-after-garbage", "AFTER", lat, lon))
        await writer.drain()
        await until(
            lambda: any(i.name == "AFTER" for i in live.commander.team().values()),
            "the PLI sent after the garbage",
        )
        assert live.gateway.counters["malformed"] >= 2
    finally:
        writer.close()


async def test_the_origin_is_the_team_s_and_a_different_one_is_refused(
    make_node: MakeNode, team: dict[str, Credential]
) -> None:
    credential = team["cot"]
    node = await make_node("cot", role="gateway", credential=credential, rules=team_rules)
    with pytest.raises(GatewayError, match="no map origin"):
        await resolve_origin(node, None, wait_s=0.2)
    assert await resolve_origin(node, ORIGIN, wait_s=0.2) == ORIGIN
    other = await make_node("commander", role="commander", credential=team["commander"],
                            rules=team_rules)  # fmt: skip
    world = WorldModel(other)
    stored = await until(world.origins, "the origin at another member")
    assert (stored[0].lat, stored[0].lon, stored[0].heading) == (48.8566, 2.3522, 30.0)
    with pytest.raises(GatewayError, match="not the team's map origin"):
        await resolve_origin(node, MapOrigin(1.0, 2.0), wait_s=0.2)
    assert await resolve_origin(node, None, wait_s=0.2) == ORIGIN


async def test_a_pytak_pli_shows_on_the_commander_s_console_map_as_from_tak(
    live: Live, make_node: MakeNode, team: dict[str, Credential]
) -> None:
    mapper = await make_node("mapper", role="robot", credential=team["mapper"], rules=team_rules)
    GridPublisher(mapper).publish(room_grid())  # a 12 x 8 m room, as a mapper would
    node = live.commander_node
    app = ConsoleApp(ConsoleSession(node, node, role="commander", peer_poll=0.2))
    lat, lon = to_geo(ORIGIN, 4.0, 5.0)
    _, writer = await pytak.protocol_factory(pytak_config(live.port))
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.pause()
            assert "T" not in app.screen.query_one(MapView).render().plain
            writer.write(pli("ANDROID-console-01", "HAWK", lat, lon))
            await writer.drain()
            nodes = app.screen.query_one(NodeList)
            user = o.TAK_PREFIX
            deadline = time.monotonic() + TIMEOUT_S
            while not any(key.startswith(user) for key in nodes.keys):
                assert time.monotonic() < deadline, nodes.keys
                await pilot.pause(0.05)
            key = next(key for key in nodes.keys if key.startswith(user))
            row = nodes.cells[nodes.keys.index(key)]
            assert "HAWK · TAK via cot" in row[0].plain and row[2].plain == "TAK"
            while "T" not in app.screen.query_one(MapView).render().plain:
                assert time.monotonic() < deadline, "no TAK user on the map"
                await pilot.pause(0.05)
    finally:
        writer.close()


async def test_a_poi_designated_on_the_console_reaches_pytak_and_a_plain_tcp_client(
    live: Live, make_node: MakeNode, team: dict[str, Credential]
) -> None:
    mapper = await make_node("mapper", role="robot", credential=team["mapper"], rules=team_rules)
    GridPublisher(mapper).publish(room_grid())
    node = live.commander_node
    app = ConsoleApp(ConsoleSession(node, node, role="commander", peer_poll=0.2))
    worker, pytak_writer, task = await pytak_client(live.port)
    reader, writer = await asyncio.open_connection("127.0.0.1", live.port)
    plain = bytearray()

    async def read_plain() -> None:
        while data := await reader.read(65536):
            plain.extend(data)

    plain_task = asyncio.create_task(read_plain())
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.pause()
            await pilot.press("a")  # assume command: the commander designates POIs
            await until(lambda: live.commander.command_holder() is not None, "command held")
            await pilot.press("p")
            app.screen.query_one(MapView).move_cursor_to(6.0, 4.0)
            await pilot.press("enter")
            await pilot.press(*"north door", "enter")
            pois = await until(live.commander.pois, "the POI written")
            (poi_id,) = pois
            uid = f"wm.t1.poi.{poi_id}"
            event = await until(lambda: by_uid(worker.messages).get(uid), "pytak's POI")
            assert event.detail.contact.callsign == "north door"
            x, y = to_map(ORIGIN, event.lat, event.lon)
            assert abs(x - pois[poi_id].x) < 0.5 and abs(y - pois[poi_id].y) < 0.5
            await until(lambda: f'uid="{uid}"'.encode() in plain, "the plain client's POI")
            assert b'callsign="north door"' in plain
    finally:
        plain_task.cancel()
        task.cancel()
        writer.close()
        pytak_writer.close()
