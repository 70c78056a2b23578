"""The gateway's other paths live: a TAK server it connects out to (played by the test), TAK
protocol v1 (protobuf) both ways, TAK markers and emergencies sent by a pytak client, the TAK
users a restarted gateway finds (orphans), and its bounds (too many TAK users, a client that
never reads). Real nodes of a team with an authority on a private multicast group on
127.0.0.1, the gateway in-process, real TCP on loopback."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
import xml.etree.ElementTree as ET
from collections.abc import AsyncIterator
from configparser import ConfigParser
from io import BytesIO
from typing import Any

import pytak
import pytest
import takproto
from takproto import delimited_protobuf

from tests.aio.conftest import MakeNode
from tests.cot.live import ORIGIN, TIMEOUT_S, pli, until
from wm_cot import gateway as gateway_module
from wm_cot import transport
from wm_cot.gateway import Gateway, resolve_origin
from wm_cot.geo import to_geo, to_map
from wm_cot.intake import tak_id
from wm_cot.transport import CotServer, TakServerLink
from wmds.aio import Node
from wmds.security.authority import Credential
from wmds.security.team_dir import add_member, init_team
from wmds.services import ontology as o
from wmds.services.rules import team_rules
from wmds.services.world import WorldModel

TEAM = "t1"


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Credential]:
    directory = tmp_path_factory.mktemp("team")
    init_team(directory)
    return {
        name: add_member(directory, name, role, member, issued_ms=1)
        for name, role, member in (
            ("commander", "commander", "commander-c1"),
            ("cot", "gateway", "cot-g1"),
        )
    }


async def member(make_node: MakeNode, team: dict[str, Credential], name: str, **kw: Any) -> Node:
    credential = team[name]
    return await make_node(
        name, role=credential.role, credential=credential, rules=team_rules, **kw
    )


async def commander_and_gateway_node(
    make_node: MakeNode, team: dict[str, Credential]
) -> tuple[WorldModel, Node]:
    commander = WorldModel(await member(make_node, team, "commander"))
    commander.set_info("commander")
    return commander, await member(make_node, team, "cot")


async def new_gateway(node: Node, *, proto: str = "xml") -> Gateway:
    origin = await resolve_origin(node, ORIGIN, wait_s=0.5)
    return Gateway(node, origin, TEAM, proto=proto, rebuild_gap_s=0.02)


@contextlib.asynccontextmanager
async def running(gateway: Gateway) -> AsyncIterator[Gateway]:
    stop = asyncio.Event()
    task = asyncio.create_task(gateway.run(stop))
    try:
        yield gateway
    finally:
        stop.set()
        await task


@contextlib.asynccontextmanager
async def listening(gateway: Gateway) -> AsyncIterator[CotServer]:
    """The gateway's streaming port (``--listen``), on a free port of 127.0.0.1."""
    server = await CotServer.start("127.0.0.1", 0, gateway.received, gateway.counters)
    server.on_connect = gateway.welcome
    gateway.streams.append(server.broadcast)
    try:
        yield server
    finally:
        await server.close()


def xml_messages(data: bytearray) -> list[Any]:
    """The complete XML events at the start of `data` (taken out of it), parsed by takproto."""
    out = []
    while (end := data.find(b"</event>")) >= 0:
        document = bytes(data[: end + len(b"</event>")]).strip()
        del data[: end + len(b"</event>")]
        out.append(takproto.parse_proto(takproto.xml2proto(document)))
    return out


def stream_messages(data: bytearray) -> list[Any]:
    """The complete TAK protocol v1 streaming frames at the start of `data` (taken out of it),
    read with takproto's own length-delimited reader."""
    out = []
    while data:
        assert data[0] == 0xBF, f"not a TAK protocol v1 stream frame: {bytes(data[:16])!r}"
        frame = BytesIO(bytes(data[1:]))
        try:
            size = delimited_protobuf._read_varint(frame)
        except EOFError:
            return out  # the length itself goes on in bytes not here yet
        if len(data) - 1 - frame.tell() < size:
            return out
        end = 1 + frame.tell() + size
        out.append(takproto.parse_proto(bytearray(data[:end])))
        del data[:end]
    return out


class Reader:
    """What one connection has received so far, as takproto `TakMessage`s by uid."""

    def __init__(self, reader: asyncio.StreamReader, *, proto: str = "xml") -> None:
        self.reader = reader
        self.split = stream_messages if proto == "protobuf" else xml_messages
        self.buffer = bytearray()
        self.events: dict[str, Any] = {}
        self.uids: list[str] = []  # in order of arrival, repeats included

    async def until(self, *uids: str, timeout: float = TIMEOUT_S) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while not set(uids) <= set(self.events):
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {set(uids) - set(self.events)}")
            data = await asyncio.wait_for(self.reader.read(65536), left)
            if not data:
                raise AssertionError(f"the connection closed before {uids} came")
            self.buffer += data
            for message in self.split(self.buffer):
                self.events[message.cotEvent.uid] = message.cotEvent
                self.uids.append(message.cotEvent.uid)
        return self.events


def tak_users(world: WorldModel) -> dict[str, o.NodeInfo]:
    return {n: i for n, i in world.team().items() if i.role == "tak"}


def user_named(world: WorldModel, name: str) -> str | None:
    return next((n for n, i in tak_users(world).items() if i.name == name), None)


def assert_near(message: Any, x: float, y: float) -> None:
    back = to_map(ORIGIN, message.lat, message.lon)
    assert abs(back[0] - x) < 0.5 and abs(back[1] - y) < 0.5, (back, x, y)


# -- a TAK server the gateway connects to (--tak-server) ----------------------------------------


async def test_the_gateway_feeds_a_tak_server_and_reconnects_when_it_drops(
    make_node: MakeNode, team: dict[str, Credential], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(transport, "RECONNECT_MIN_S", 0.05)
    commander, node = await commander_and_gateway_node(make_node, team)
    poi_id, _ = commander.add_poi(12.5, -30.0, "rally point")
    poi_uid = f"wm.{TEAM}.poi.{poi_id}"
    commander.set_location(2.0, 3.0, 0.0, source="self-located")
    commander_uid = f"wm.{TEAM}.node.{commander.node_id}"

    connections: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]]
    connections = asyncio.Queue()
    done = asyncio.Event()

    async def accept(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await connections.put((reader, writer))
        await done.wait()  # the test holds the connection until it closes it

    tak_server = await asyncio.start_server(accept, "127.0.0.1", 0)
    port = tak_server.sockets[0].getsockname()[1]
    gateway = await new_gateway(node)
    link = TakServerLink("127.0.0.1", port, gateway.received, gateway.counters)
    link.on_connect = gateway.welcome
    gateway.streams.append(link.send)
    try:
        async with running(gateway):
            link.start()
            reader, writer = await asyncio.wait_for(connections.get(), TIMEOUT_S)
            poi = (await Reader(reader).until(poi_uid, commander_uid))[poi_uid]
            assert poi.type == "b-m-p-s-m" and poi.detail.contact.callsign == "rally point"
            assert_near(poi, 12.5, -30.0)

            # the TAK server relays a PLI: a TAK user of the team, at the commander's node
            x, y = 40.0, -12.0
            writer.write(pli("ANDROID-server-01", "RAVEN", *to_geo(ORIGIN, x, y)))
            await writer.drain()
            node_id = await until(lambda: user_named(commander, "RAVEN"), "the TAK user")
            location = await until(lambda: commander.location(node_id), "its location")
            assert abs(location.x - x) < 0.5 and abs(location.y - y) < 0.5
            assert gateway.counters["events_from_tak"] >= 1

            # the server drops the link: the gateway connects again and is sent it all again
            writer.close()
            again, writer = await asyncio.wait_for(connections.get(), TIMEOUT_S)
            picture = {marker.uid for marker in gateway.markers}
            assert {poi_uid, commander_uid} <= picture
            poi = (await Reader(again).until(*picture))[poi_uid]
            assert_near(poi, 12.5, -30.0)
            assert gateway.counters["tak_server_connected"] == 2
            writer.close()
    finally:
        done.set()
        await link.close()
        tak_server.close()
        await tak_server.wait_closed()


# -- TAK protocol v1 (--proto protobuf) ---------------------------------------------------------


async def test_protobuf_out_to_a_tak_client_and_in_from_pytak(
    make_node: MakeNode, team: dict[str, Credential]
) -> None:
    commander, node = await commander_and_gateway_node(make_node, team)
    gateway = await new_gateway(node, proto="protobuf")
    async with running(gateway), listening(gateway) as server:
        x, y = -7.25, 18.5
        poi_id, _ = commander.add_poi(x, y, "north stairs")
        poi_uid = f"wm.{TEAM}.poi.{poi_id}"
        # pytak's reader splits its stream at "</event>", so cannot read protobuf frames: the
        # socket is read here, and each frame parsed by takproto (its own varint reader)
        reader, writer = await asyncio.open_connection("127.0.0.1", server.address[1])
        try:
            poi = (await Reader(reader, proto="protobuf").until(poi_uid))[poi_uid]
            assert poi.type == "b-m-p-s-m"
            assert poi.detail.contact.callsign == "north stairs"
            assert_near(poi, x, y)
        finally:
            writer.close()

        # a pytak sender speaking TAK protocol v1 (TAK_PROTO=1: XML made into stream frames)
        config = ConfigParser()
        config["cot"] = {"COT_URL": f"tcp://127.0.0.1:{server.address[1]}", "TAK_PROTO": "1"}
        _, pytak_writer = await pytak.protocol_factory(config["cot"])
        sender = pytak.TXWorker(asyncio.Queue(), config["cot"], pytak_writer)
        assert sender.use_protobuf
        try:
            ux, uy = 3.0, 9.0
            await sender.send_data(pli("ANDROID-proto-01", "PROTO", *to_geo(ORIGIN, ux, uy)))
            node_id = await until(lambda: user_named(commander, "PROTO"), "the protobuf PLI")
            location = await until(lambda: commander.location(node_id), "its location")
            assert abs(location.x - ux) < 0.5 and abs(location.y - uy) < 0.5
            assert gateway.counters["malformed"] == 0
        finally:
            pytak_writer.close()


# -- TAK markers and emergencies ----------------------------------------------------------------


def marker(uid: str, sender: str, label: str, lat: float, lon: float) -> bytes:
    """A spot map marker as ATAK places one, made with pytak's event builder."""
    detail = ET.Element("detail")
    ET.SubElement(detail, "contact", {"callsign": label})
    ET.SubElement(detail, "link", {"uid": sender, "relation": "p-p", "type": "a-f-G-U-C",
                                   "parent_callsign": "VIPER"})  # fmt: skip
    ET.SubElement(detail, "remarks").text = "seen from the road"
    point = pytak.cot_point(lat=lat, lon=lon, precision=7)
    event = pytak.cot_event(uid=uid, stale=3600, cot_type="b-m-p-s-m", how="h-g-i-g-o",
                            point=point, detail=detail)  # fmt: skip
    return bytes(pytak.serialize_cot(event))


def emergency(sender: str, lat: float, lon: float, *, cancel: bool = False) -> bytes:
    """ATAK's 911 alert (or its cancel): uid ``<sender>-9-1-1``, linked to its sender."""
    detail = ET.Element("detail")
    ET.SubElement(detail, "link", {"uid": sender, "relation": "p-p", "type": "a-f-G-U-C"})
    ET.SubElement(detail, "contact", {"callsign": "VIPER-Alert"})
    attrs = {"cancel": "true"} if cancel else {"type": "911 Alert"}
    ET.SubElement(detail, "emergency", attrs).text = "VIPER"
    point = pytak.cot_point(lat=lat, lon=lon, precision=7)
    event = pytak.cot_event(uid=f"{sender}-9-1-1", stale=60, point=point, detail=detail,
                            cot_type="b-a-o-can" if cancel else "b-a-o-tbl",
                            how="h-e" if cancel else "m-g")  # fmt: skip
    return bytes(pytak.serialize_cot(event))


async def test_a_tak_marker_is_a_proposal_the_commander_accepts_and_911_is_an_alert(
    make_node: MakeNode, team: dict[str, Credential]
) -> None:
    commander, node = await commander_and_gateway_node(make_node, team)
    at_gateway = WorldModel(node)
    gateway = await new_gateway(node)
    async with running(gateway), listening(gateway) as server:
        config = ConfigParser()
        config["cot"] = {"COT_URL": f"tcp://127.0.0.1:{server.address[1]}"}
        _, writer = await pytak.protocol_factory(config["cot"])
        sender = "ANDROID-viper-02"
        try:
            writer.write(pli(sender, "VIPER", *to_geo(ORIGIN, 1.0, 1.0)))
            x, y = 22.0, -4.5
            writer.write(marker("marker-cache-1", sender, "cache", *to_geo(ORIGIN, x, y)))
            await writer.drain()

            proposals = await until(commander.proposals_seen, "the proposal at the commander")
            (proposal_id, seen), *_ = proposals.items()
            assert len(proposals) == 1 and proposal_id == tak_id("marker-cache-1")
            proposal = seen.value
            assert proposal.label == "cache" and proposal.source == "tak"
            assert proposal.callsign == "VIPER" and proposal.uid == "marker-cache-1"
            assert abs(proposal.x - x) < 0.5 and abs(proposal.y - y) < 0.5
            writer_member = commander.store.writer(seen.origin)  # type: ignore[attr-defined]
            assert writer_member is not None and writer_member.role == "gateway"

            poi_id, poi = commander.accept_proposal(proposal_id)
            assert poi.label == "cache" and commander.proposals_seen() == {}
            await until(lambda: at_gateway.poi(poi_id), "the accepted POI at the gateway")
            await until(lambda: not at_gateway.proposals_seen(), "the proposal gone there")

            # ATAK's 911 from the TAK user: an active alert of its member, then cleared
            user = tak_id(sender)
            writer.write(emergency(sender, *to_geo(ORIGIN, 1.0, 1.0)))
            await writer.drain()
            alert = await until(lambda: commander.alerts().get(user), "the 911 at the commander")
            assert alert.active and "911 Alert" in alert.reason
            writer.write(emergency(sender, *to_geo(ORIGIN, 1.0, 1.0), cancel=True))
            await writer.drain()
            await until(lambda: user not in commander.alerts(), "the 911 cleared")
            held = commander.alert(user)
            assert held is not None and not held.active
        finally:
            writer.close()


# -- a restarted gateway ------------------------------------------------------------------------


async def test_a_restarted_gateway_removes_the_tak_users_it_wrote_unless_heard_again(
    make_node: MakeNode,
    team: dict[str, Credential],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Any,
) -> None:
    commander, node = await commander_and_gateway_node(make_node, team)
    gateway = await new_gateway(node)
    async with running(gateway), listening(gateway) as server:
        _, writer = await asyncio.open_connection("127.0.0.1", server.address[1])
        writer.write(pli("ANDROID-gone-01", "GONE", *to_geo(ORIGIN, 1.0, 2.0)))
        writer.write(pli("ANDROID-back-01", "BACK", *to_geo(ORIGIN, 3.0, 4.0)))
        await writer.drain()
        gone = await until(lambda: user_named(commander, "GONE"), "the first TAK user")
        back = await until(lambda: user_named(commander, "BACK"), "the second TAK user")
        await until(lambda: commander.location(gone) and commander.location(back), "locations")
        writer.close()
    await node.stop()  # the gateway's process ends; its TAK users stay in the world model

    monkeypatch.setattr(gateway_module, "ORPHAN_GRACE_S", 1.0)
    node = await member(make_node, team, "cot", data_dir=tmp_path / "cot")
    restarted = await new_gateway(node)
    async with listening(restarted) as server, running(restarted):
        _, writer = await asyncio.open_connection("127.0.0.1", server.address[1])
        try:
            writer.write(pli("ANDROID-back-01", "BACK", *to_geo(ORIGIN, 3.5, 4.0)))
            await writer.drain()
            await until(lambda: gone not in commander.team(), "the orphan removed")
            await until(lambda: commander.location(gone) is None, "its location removed")
            assert restarted.counters["orphans_removed"] == 1
            assert back in tak_users(commander)
            location = commander.location(back)
            assert location is not None and abs(location.x - 3.5) < 0.5
        finally:
            writer.close()


# -- bounds -------------------------------------------------------------------------------------


async def test_at_most_64_tak_users_are_taken(
    make_node: MakeNode, team: dict[str, Credential]
) -> None:
    commander, node = await commander_and_gateway_node(make_node, team)
    gateway = await new_gateway(node)
    async with running(gateway), listening(gateway) as server:
        _, writer = await asyncio.open_connection("127.0.0.1", server.address[1])
        try:
            writer.write(b"".join(
                pli(f"ANDROID-crowd-{i:02d}", f"CROWD{i:02d}", *to_geo(ORIGIN, i, -i))
                for i in range(70)
            ))  # fmt: skip
            await writer.drain()
            await until(lambda: gateway.intake.counters["too_many_users"] == 6, "6 refused")
            await until(lambda: len(tak_users(commander)) == 64, "64 TAK users at the commander")
            # one more PLI, from a user already held, still comes through: nothing crashed
            writer.write(pli("ANDROID-crowd-00", "CROWD00", *to_geo(ORIGIN, 50.0, 0.0)))
            await writer.drain()
            user = tak_id("ANDROID-crowd-00")
            await until(
                lambda: (at := commander.location(user)) and abs(at.x - 50.0) < 0.5,
                "the moved user",
                timeout=3.0,
            )
            assert len(tak_users(commander)) == 64
            assert gateway.counters["writes_refused"] == 0
        finally:
            writer.close()


@contextlib.asynccontextmanager
async def slow_and_reading(server: CotServer) -> AsyncIterator[tuple[socket.socket, Reader]]:
    """Two clients of `server`: a raw socket never read from, and one that reads."""
    slow = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a small window
    slow.setblocking(False)
    writer = None
    try:
        await asyncio.get_running_loop().sock_connect(slow, server.address)
        reader, writer = await asyncio.open_connection("127.0.0.1", server.address[1])
        await until(lambda: len(server.clients) == 2, "both clients connected")
        # loopback's kernel buffers would take megabytes: the gateway's end of the slow
        # client's connection is given a small one, as a congested radio link would have
        port = slow.getsockname()[1]
        slow_end = next(c for c in server.clients if c.peer.endswith(f":{port}"))
        end_socket = slow_end.writer.get_extra_info("socket")
        end_socket.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        yield slow, Reader(reader)
    finally:
        slow.close()
        if writer is not None:
            writer.close()


def many_pois(commander: WorldModel, count: int = 200) -> list[str]:
    """`count` POIs designated at once, with long labels: their uids."""
    label = ("a long label that makes each marker a little larger " * 4)[: o.TEXT_MAX]
    return [f"wm.{TEAM}.poi.{commander.add_poi(i, 0.0, label)[0]}" for i in range(count)]


async def test_a_client_that_never_reads_is_dropped_and_the_others_keep_receiving(
    make_node: MakeNode, team: dict[str, Credential], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(transport, "SEND_BUFFER_MAX", 64 * 1024)
    commander, node = await commander_and_gateway_node(make_node, team)
    gateway = await new_gateway(node)
    async with (
        running(gateway),
        listening(gateway) as server,
        slow_and_reading(server) as (_, listener),
    ):
        uids = many_pois(commander)
        await until(lambda: gateway.counters["clients_dropped_slow"] == 1, "a slow drop")
        await listener.until(*uids)
        assert gateway.counters["clients_dropped_slow"] == 1


async def test_a_slow_client_dropped_is_let_go(
    make_node: MakeNode, team: dict[str, Credential], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(transport, "SEND_BUFFER_MAX", 64 * 1024)
    commander, node = await commander_and_gateway_node(make_node, team)
    gateway = await new_gateway(node)
    async with running(gateway), listening(gateway) as server, slow_and_reading(server):
        many_pois(commander)
        await until(lambda: gateway.counters["clients_dropped_slow"] == 1, "a slow drop")
        await until(lambda: len(server.clients) == 1, "the slow client gone", timeout=2.0)


async def test_closing_the_port_with_a_client_connected_logs_no_error(
    make_node: MakeNode, team: dict[str, Credential], caplog: pytest.LogCaptureFixture
) -> None:
    _, node = await commander_and_gateway_node(make_node, team)
    gateway = await new_gateway(node)
    async with listening(gateway) as server:
        _, writer = await asyncio.open_connection("127.0.0.1", server.address[1])
        await until(lambda: len(server.clients) == 1, "the client connected")
    for _ in range(3):  # the loop runs the handler tasks' done callbacks
        await asyncio.sleep(0)
    writer.close()
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert not errors, errors[0].getMessage()
