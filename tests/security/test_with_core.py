"""Sealed datagrams of the real core: replicas talk through sealers; outsiders get nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from wmds.core import PeerJoined, Replica, ReplicaConfig
from wmds.core.codec import decode, peek_type
from wmds.security import (
    DatagramSealer,
    MemoryNonceSource,
    PlainSealer,
    SealError,
    StoreNonceSource,
    TeamSealer,
    make_sealer,
    resolve_team_key,
)
from wmds.storage import SqliteStorage

T = "poi"
KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))


def node(node_id: str) -> Replica:
    return Replica(ReplicaConfig(node_id=node_id, address=(node_id, 47070), topics=frozenset({T})))


def relay(
    src: Replica, src_sealer: DatagramSealer, dst: Replica, dst_sealer: DatagramSealer, now: float
) -> tuple[list[str], list[str]]:
    """Run `src`'s timers until `now`, sending everything to `dst` through the sealers.

    Returns the message types delivered and the reasons of the datagrams dropped.
    """
    src.handle_timer(0.0)
    for _ in range(100):
        due = src.get_timer()
        if due is None or due > now:
            break
        src.handle_timer(due)
    delivered: list[str] = []
    dropped: list[str] = []
    for plaintext, _dest in src.datagrams_to_send(now):
        sealed = src_sealer.seal(plaintext)
        assert len(sealed) == len(plaintext) + src_sealer.overhead
        try:
            opened = dst_sealer.open(sealed)
        except SealError as exc:
            dropped.append(exc.reason)
            continue
        assert opened == plaintext
        delivered.append(peek_type(opened))
        dst.receive_datagram(opened, (src.node_id, 47070), now)
    return delivered, dropped


def test_beacon_and_records_round_trip_sealed() -> None:
    a, b = node("r1"), node("o1")
    sa, sb = TeamSealer(KEY, "r1", MemoryNonceSource()), TeamSealer(KEY, "o1", MemoryNonceSource())
    delivered, dropped = relay(a, sa, b, sb, 0.2)
    assert "beacon" in delivered and not dropped
    events = []
    while (event := b.next_event()) is not None:
        events.append(event)
    assert any(isinstance(e, PeerJoined) and e.peer.node_id == "r1" for e in events)
    a.put(T, "/poi/p1", {"label": "door", "blob": b"\x00\xff"}, 0.2)
    delivered, dropped = relay(a, sa, b, sb, 0.3)
    assert "records" in delivered and not dropped
    entry = b.get(T, "/poi/p1")
    assert entry is not None and entry.value == {"label": "door", "blob": b"\x00\xff"}


def test_a_node_with_another_key_gets_nothing_in_and_nothing_out() -> None:
    team, outsider = node("o1"), node("x1")
    s_team = TeamSealer(KEY, "o1", MemoryNonceSource())
    s_out = TeamSealer(OTHER_KEY, "x1", MemoryNonceSource())
    outsider.put(T, "/poi/evil", {"label": "fake"}, 0.0)
    delivered, dropped = relay(outsider, s_out, team, s_team, 0.2)
    assert not delivered and dropped and set(dropped) == {"wrong_team"}
    assert team.get(T, "/poi/evil") is None and team.peers() == []

    team.put(T, "/poi/real", {"label": "real"}, 0.0)
    delivered, dropped = relay(team, s_team, outsider, s_out, 0.2)
    assert not delivered and set(dropped) == {"wrong_team"}
    assert outsider.get(T, "/poi/real") is None and outsider.peers() == []


def test_replayed_core_datagram_is_dropped_before_the_core() -> None:
    a, b = node("r1"), node("o1")
    sa, sb = TeamSealer(KEY, "r1", MemoryNonceSource()), TeamSealer(KEY, "o1", MemoryNonceSource())
    a.put(T, "/poi/p1", {"n": 1}, 0.0)
    a.handle_timer(0.0)
    a.handle_timer(0.2)
    plaintext = next(d for d, _ in a.datagrams_to_send(0.2) if peek_type(d) == "records")
    sealed = sa.seal(plaintext)
    opened = sb.open(sealed)
    assert decode(opened, 65507).sender == "r1"
    b.receive_datagram(opened, ("r1", 47070), 0.2)
    entry = b.get(T, "/poi/p1")
    assert entry is not None and entry.value == {"n": 1}
    with pytest.raises(SealError, match="seen") as info:
        sb.open(sealed)
    assert info.value.reason == "replay" and info.value.sender == "r1"


def test_insecure_and_secure_nodes_do_not_talk() -> None:
    a, b = node("r1"), node("o1")
    plain, sealed = PlainSealer(), TeamSealer(KEY, "o1", MemoryNonceSource())
    delivered, dropped = relay(a, plain, b, sealed, 0.2)
    assert not delivered and set(dropped) == {"malformed"}
    b.handle_timer(0.0)
    b.handle_timer(0.2)
    for plaintext, _ in b.datagrams_to_send(0.2):
        a.receive_datagram(plain.open(sealed.seal(plaintext)), ("o1", 47070), 0.0)
    assert a.peers() == [] and a.stats.dropped  # the core drops the sealed bytes itself


def test_make_sealer_for_a_node(tmp_path: Path) -> None:
    resolved = resolve_team_key(None, False, {"WMDS_CONFIG_DIR": str(tmp_path / "cfg")})
    data = tmp_path / "data"
    data.mkdir()
    with SqliteStorage(data / "node.db", node_id="r1") as storage:
        sealer, nonces = make_sealer(resolved, "r1", data)
        assert isinstance(sealer, TeamSealer) and isinstance(nonces, StoreNonceSource)
        assert nonces.attach(storage)  # the node attaches its store before sealing
        first = sealer.seal(b"x")
        nonces.close()
    with SqliteStorage(data / "node.db", node_id="r1") as storage:  # restarted
        sealer2, nonces2 = make_sealer(resolved, "r1", data)
        assert nonces2 is not None and nonces2.attach(storage)
        second = sealer2.seal(b"y")
        assert int.from_bytes(second[8:16], "big") > int.from_bytes(first[8:16], "big")
        nonces2.close()
    plain, none = make_sealer(resolve_team_key(None, True, {}), "r1", data)
    assert isinstance(plain, PlainSealer) and none is None
