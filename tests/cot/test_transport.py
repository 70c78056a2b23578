"""The gateway's links under floods: a TCP client is read no faster than its budget (TCP holds
the rest at the sender), mesh datagrams beyond the budget are dropped before parsing; both
counted, and what comes after still gets through. Real sockets on 127.0.0.1 (the mesh on a
private multicast group of the test, on the loopback interface)."""

from __future__ import annotations

import asyncio
import contextlib
import random
import socket
import time
from collections import Counter
from collections.abc import Callable

import pytest

from wm_cot import transport
from wm_cot.cot import CotEvent
from wm_cot.framing import encode_datagram, encode_stream
from wm_cot.transport import CotServer, MeshLink


def pli(uid: str) -> CotEvent:
    now = time.time()
    return CotEvent(uid, "a-f-G-U-C", now, now, now + 60, 52.09, 5.12, callsign="X",
                    role="Team Member")  # fmt: skip


async def until(check: object, what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():  # type: ignore[operator]
        assert time.monotonic() < deadline, what
        await asyncio.sleep(0.02)


async def test_a_flooding_client_is_read_at_its_budget_and_then_heard(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(transport, "STREAM_READ_RATE", 64 * 1024)
    got: list[str] = []
    counters: Counter[str] = Counter()
    server = await CotServer.start("127.0.0.1", 0, lambda e, s: got.append(e.uid), counters)
    try:
        _, writer = await asyncio.open_connection(*server.address)
        started = time.monotonic()
        writer.write(b"x" * (192 * 1024) + encode_stream(pli("after-the-flood"), "xml"))
        await writer.drain()
        await until(lambda: got == ["after-the-flood"], "the PLI after the flood")
        # 192 KiB at 64 KiB/s, one second of burst: about two seconds, not at once
        assert time.monotonic() - started > 1.0
        assert counters["reads_paused"] > 0 and counters["malformed"] >= 1
        writer.close()
    finally:
        await server.close()


async def test_mesh_datagrams_beyond_the_budget_are_dropped_unread(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(transport, "MESH_READ_RATE", 8 * 1024)
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    port = 40000 + random.randrange(20000)
    got: list[str] = []
    counters: Counter[str] = Counter()
    mesh = MeshLink(group, port, "127.0.0.1", lambda e, s: got.append(e.uid), counters)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    try:
        data = encode_datagram(pli("flood"), "xml")
        for _ in range(100):  # 100 x ~400 B at once: 40 KiB against 8 KiB of burst
            sender.sendto(data, (group, port))
        await until(lambda: counters["mesh_over_budget"] > 0, "the flood to be dropped")
        assert 0 < len(got) < 100
        await asyncio.sleep(1.1)  # the budget refills
        sender.sendto(encode_datagram(pli("after"), "xml"), (group, port))
        await until(lambda: "after" in got, "the datagram after the flood")
    finally:
        sender.close()
        mesh.close()


async def test_a_large_picture_at_connection_does_not_make_a_client_slow(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(transport, "SEND_BUFFER_MAX", 16 * 1024)
    counters: Counter[str] = Counter()
    server = await CotServer.start("127.0.0.1", 0, lambda e, s: None, counters)
    picture = [encode_stream(pli(f"marker-{n:03d}"), "xml") for n in range(400)]

    def welcome(send: Callable[[bytes], bool]) -> None:
        for data in picture:  # ~180 KB, more than the kernel takes at once here
            send(data)

    server.on_connect = welcome
    assert server._server is not None  # accepted connections inherit a small send buffer
    server._server.sockets[0].setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    try:
        client = socket.socket()
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        client.connect(server.address)
        await until(lambda: server.clients, "the client connected")
        (stream,) = server.clients
        assert stream.writer.transport.get_write_buffer_size() > 16 * 1024  # still queued
        server.broadcast(encode_stream(pli("after"), "xml"))  # while the picture is queued
        assert counters["clients_dropped_slow"] == 0
        client.setblocking(False)
        received = b""
        while b'uid="after"' not in received:
            await asyncio.sleep(0.01)
            with contextlib.suppress(BlockingIOError):
                received += client.recv(65536)
        assert received.count(b"<event") == len(picture) + 1
        client.close()
    finally:
        await server.close()
