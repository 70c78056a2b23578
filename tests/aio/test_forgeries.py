"""A live node flooded with forged datagrams (the team's key id copied, a new sender id each)
throttles the flooding source, counts the drops, and still takes its teammates' writes."""

from __future__ import annotations

import asyncio
import os
import socket

from tests.aio.conftest import MakeNode
from tests.aio.test_nonce_safety import KEY, recorded
from tests.helpers import eventually
from wmds.security import key_id
from wmds.security.budget import DEFAULT_SOURCE_BURST, DEFAULT_SOURCE_RATE
from wmds.security.seal import FORMAT_TAG


async def test_a_flood_of_forgeries_is_throttled_and_a_teammates_writes_arrive(
    make_node: MakeNode,
) -> None:
    a = await make_node("alpha", sealer=recorded([]))
    b = await make_node("bravo", sealer=recorded([]))
    await eventually(lambda: a.peers() and b.peers(), what="peers")
    flooder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flooder.bind(("127.0.0.1", 0))
    flooder.setblocking(False)
    team = key_id(KEY)
    sent = 0
    started = asyncio.get_running_loop().time()
    try:
        for round_ in range(10):
            for n in range(300):
                sender = f"forger-{round_}-{n}".encode()
                header = bytes([FORMAT_TAG]) + team + bytes([len(sender)]) + sender
                datagram = header + (1).to_bytes(8, "big") + os.urandom(80)
                try:
                    flooder.sendto(datagram, b.unicast_address)
                    sent += 1
                except BlockingIOError:
                    break
            a.topic("pois").put(f"/during/{round_}", {"round": round_})
            await asyncio.sleep(0.01)
        await eventually(
            lambda: len(b.topic("pois").keys("/during/")) == 10, what="the teammate's writes"
        )
    finally:
        flooder.close()
    dropped = b.counters()["dropped"]
    assert dropped.get("seal_throttled", 0) > 0
    elapsed = asyncio.get_running_loop().time() - started
    assert dropped.get("seal_bad_seal", 0) <= DEFAULT_SOURCE_BURST + DEFAULT_SOURCE_RATE * elapsed
    assert dropped.get("seal_throttled", 0) + dropped.get("seal_bad_seal", 0) <= sent
