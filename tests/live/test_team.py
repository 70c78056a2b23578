"""A team of real `wmds run` processes on 127.0.0.1 (issue 3, section 6).

Replication between five nodes, catch-up of a late node, SIGKILL and restart on the same data
directory, isolation from a node with another team key, rejection of replayed and mutated
datagrams captured off the test's multicast group, and fuzzing of a live node. Every datagram
the tests send goes to 127.0.0.1 or the test's own multicast group, TTL 1, interface 127.0.0.1.
"""

from __future__ import annotations

import signal
import socket
import struct
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from tests.live.conftest import LiveNode, Net, Spawn, eventually, keygen, random_net
from wmds.aio.node import SAVE_DELAY

IFACE = "127.0.0.1"


def has_all(node: LiveNode, expected: dict[str, dict[str, object]]) -> bool:
    held = set(node.keys())
    if not set(expected) <= held:
        return False
    return all(node.get(key) == value for key, value in expected.items())


def put_ok(node: LiveNode, key: str, value: dict[str, object]) -> None:
    response = node.put(key, value)
    assert response.status_code == 200, response.text


def seal_drops(node: LiveNode) -> dict[str, int]:
    return {k: v for k, v in node.dropped().items() if k.startswith("seal_")}


# -- raw sockets on the test's group --------------------------------------------------------


class Tap:
    """A plain UDP socket that joined the test's group on 127.0.0.1: it hears every
    datagram the nodes multicast, and sends datagrams (TTL 1, interface 127.0.0.1)."""

    def __init__(self, net: Net) -> None:
        self.net = net
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((net.group, net.port))
        membership = struct.pack("4s4s", socket.inet_aton(net.group), socket.inet_aton(IFACE))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        sock.settimeout(0.05)
        self.sock = sock
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        out.bind((IFACE, 0))
        out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(IFACE))
        out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        out.setsockopt(socket.IPPROTO_IP, socket.IP_TTL, 1)
        self.out = out

    def capture(self, seconds: float) -> list[tuple[bytes, tuple[str, int]]]:
        got: list[tuple[bytes, tuple[str, int]]] = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            got.append((data, addr))
        return got

    def send(self, data: bytes, addr: tuple[str, int]) -> None:
        assert addr[0] in (IFACE, self.net.group), addr  # never anywhere else
        self.out.sendto(data, addr)

    def close(self) -> None:
        self.sock.close()
        self.out.close()


@contextmanager
def tap(net: Net) -> Iterator[Tap]:
    t = Tap(net)
    try:
        yield t
    finally:
        t.close()


def sender_of(datagram: bytes) -> str | None:
    """The sender id in a sealed datagram's header (format in wmds/security/seal.py)."""
    if len(datagram) < 6 or datagram[0] != 0xA1:
        return None
    n = datagram[5]
    return datagram[6 : 6 + n].decode("ascii", "replace")


def counter_at(datagram: bytes) -> int:
    return 6 + datagram[5]


def address_of(node: LiveNode, seen_by: LiveNode) -> tuple[str, int]:
    """`node`'s unicast address, as `seen_by` lists it among its peers."""
    node_id = node.info()["id"]
    for peer in seen_by.info()["peers"]:
        if peer["id"] == node_id:
            host, _, port = peer["address"].rpartition(":")
            assert host == IFACE, peer
            return host, int(port)
    raise AssertionError(f"{seen_by.name} does not list {node.name} among its peers")


def knows(node: LiveNode, other: LiveNode) -> bool:
    other_id = other.info()["id"]
    return any(peer["id"] == other_id for peer in node.info()["peers"])


# -- the tests ----------------------------------------------------------------------------


def test_five_nodes_each_write_is_readable_on_all(spawn: Spawn) -> None:
    nodes = [spawn(f"n{i}") for i in range(5)]
    expected = {}
    for node in nodes:
        key = f"/writes/{node.name}"
        value = {"from": node.name, "n": len(expected)}
        put_ok(node, key, value)
        expected[key] = value
    for node in nodes:
        eventually(lambda node=node: has_all(node, expected), f"{node.name} has every write")


def test_a_late_node_is_caught_up(spawn: Spawn) -> None:
    team = [spawn(f"early{i}") for i in range(3)]
    expected = {}
    for i in range(200):
        key, value = f"/late/k{i:03d}", {"i": i, "pad": "x" * 20}
        put_ok(team[i % 3], key, value)
        expected[key] = value
    late = spawn("late")
    eventually(lambda: has_all(late, expected), "the late node has all 200 writes", 15.0)
    assert len(late.keys("/late")) == 200


def test_sigkill_and_restart_loses_nothing_acknowledged(spawn: Spawn) -> None:
    victim, other = spawn("victim"), spawn("other")
    node_id = victim.info()["id"]
    assert victim.file_info()["id"] == node_id
    acked = {}
    for i in range(60):
        key, value = f"/acked/v{i}", {"i": i}
        response = victim.put(key, value)
        if response.status_code == 200:
            acked[key] = value
    assert len(acked) == 60
    put_ok(other, "/before/o", {"o": 1})
    eventually(lambda: victim.get("/before/o") == {"o": 1}, "victim has other's write")
    time.sleep(4 * SAVE_DELAY)  # received records are on disk within SAVE_DELAY

    assert victim.kill() == -signal.SIGKILL
    missed = {}
    for i in range(40):
        key, value = f"/missed/m{i}", {"i": i}
        put_ok(other, key, value)
        missed[key] = value

    # First on a group of its own, so what it has can only come from its data directory.
    team_net = Net(*victim.args_net())
    own_net = random_net()
    while own_net == team_net:
        own_net = random_net()
    victim.restart(own_net)
    assert victim.info()["id"] == node_id
    assert victim.file_info()["id"] == node_id
    assert has_all(victim, acked), "the restarted node lost acknowledged writes"
    assert victim.get("/before/o") == {"o": 1}
    assert not any(victim.get(key) for key in missed)
    assert victim.terminate() == 0

    # Then back in the team: it catches up what it missed.
    victim.restart(team_net)
    assert victim.info()["id"] == node_id
    assert has_all(victim, acked)
    eventually(lambda: has_all(victim, missed), "the restarted node caught up", 15.0)
    eventually(lambda: has_all(other, acked), "other has all the victim's writes")

    # other never restarted: the victim's datagrams must still pass its replay window
    # (no counter of the killed run reused).
    put_ok(victim, "/after/v", {"after": True})
    eventually(lambda: other.get("/after/v") == {"after": True}, "other has the new write")


def test_a_node_with_another_team_key_gets_nothing_in_or_out(
    spawn: Spawn, tmp_path: Path, env: dict[str, str]
) -> None:
    alpha, bravo = spawn("alpha"), spawn("bravo")
    stranger = spawn("stranger", key=keygen(tmp_path / "other.key", env))
    put_ok(alpha, "/team/a", {"a": 1})
    put_ok(bravo, "/team/b", {"b": 1})
    put_ok(stranger, "/stranger/s", {"s": 1})
    eventually(lambda: has_all(alpha, {"/team/b": {"b": 1}}), "the team replicates")
    eventually(
        lambda: (
            seal_drops(stranger).get("seal_wrong_team", 0) > 0
            and seal_drops(alpha).get("seal_wrong_team", 0) > 0
        ),
        "wrong_team drops on both sides",
    )
    time.sleep(3.0)  # several beacon periods: catch-up would have started by now
    assert stranger.keys() == ["/stranger/s"]
    for node in (alpha, bravo):
        assert node.get("/stranger/s") is None
        assert "/stranger/s" not in set(node.keys())
        assert not knows(node, stranger)
    assert stranger.info()["peers"] == []
    drops = seal_drops(stranger)
    assert drops.get("seal_wrong_team", 0) > 0, drops
    assert set(drops) <= {"seal_wrong_team"}, drops


def test_replayed_and_mutated_datagrams_are_rejected(spawn: Spawn, net: Net) -> None:
    source, target = spawn("source"), spawn("target")
    eventually(lambda: knows(target, source) and knows(source, target), "peers meet")
    # listen only from now: every datagram heard is one the target has also received
    with tap(net) as t:
        source_id = source.info()["id"]
        expected = {f"/r/k{i}": {"i": i} for i in range(10)}
        for key, value in expected.items():
            put_ok(source, key, value)
        captured = [d for d, _ in t.capture(1.5) if sender_of(d) == source_id]
        eventually(lambda: has_all(target, expected), "target has source's writes")
    assert len(captured) >= 2, len(captured)  # writes may share a datagram
    addr = address_of(target, seen_by=source)
    before = seal_drops(target)
    keys_before = target.keys()

    with tap(net) as t:
        for datagram in captured:  # replay, unchanged
            t.send(datagram, addr)
        eventually(
            lambda: (
                seal_drops(target).get("seal_replay", 0)
                >= before.get("seal_replay", 0) + len(captured)
            ),
            "every replay is dropped as seal_replay",
        )
        mid = seal_drops(target)
        bad = 0
        for datagram in captured:
            at = counter_at(datagram)
            # flip the counter's top byte: a counter never seen, so it fails to authenticate
            forged = bytearray(datagram)
            forged[at] ^= 0x80
            t.send(bytes(forged), addr)
            # a fresh counter and a flipped ciphertext byte
            flipped = bytearray(forged)
            flipped[-1] ^= 0x01
            t.send(bytes(flipped), addr)
            bad += 2
        eventually(
            lambda: seal_drops(target).get("seal_bad_seal", 0) >= mid.get("seal_bad_seal", 0) + bad,
            "every mutation is dropped as seal_bad_seal",
        )
        # another key id: wrong team; a cut header: malformed; the same to the group too
        wrong = bytearray(captured[0])
        wrong[1] ^= 0xFF
        t.send(bytes(wrong), addr)
        t.send(captured[0][:5], addr)
        t.send(captured[0], (net.group, net.port))
        eventually(
            lambda: (
                seal_drops(target).get("seal_wrong_team", 0) > mid.get("seal_wrong_team", 0)
                and seal_drops(target).get("seal_malformed", 0) > mid.get("seal_malformed", 0)
            ),
            "wrong_team and malformed drops",
        )
    assert target.keys() == keys_before
    assert has_all(target, expected)
    put_ok(source, "/r/after", {"after": 1})
    eventually(lambda: target.get("/r/after") == {"after": 1}, "target still replicates")


def test_fuzzed_datagrams_leave_a_node_serving_and_correct(spawn: Spawn, net: Net) -> None:
    writer, target = spawn("writer"), spawn("target")
    eventually(lambda: knows(target, writer) and knows(writer, target), "peers meet")
    with tap(net) as t:
        for i in range(5):
            put_ok(writer, f"/f/seed{i}", {"i": i})
        captured = [d for d, _ in t.capture(1.5) if sender_of(d) is not None]
        assert captured
        addr = address_of(target, seen_by=writer)
        received_before = target.info()["counters"]["datagrams_received"]
        sent = 0

        mutation = st.tuples(
            st.sampled_from(captured),
            st.lists(st.tuples(st.integers(0, 10_000), st.integers(1, 255)), max_size=4),
            st.one_of(st.none(), st.integers(0, 1500)),
            st.binary(max_size=64),
        )

        @settings(max_examples=150, database=None)
        @given(raw=st.binary(max_size=1500), mutated=mutation)
        def fuzz(raw: bytes, mutated: tuple[bytes, list[tuple[int, int]], int | None, bytes]):
            nonlocal sent
            base, flips, cut, tail = mutated
            data = bytearray(base)
            for at, xor in flips:
                data[at % len(data)] ^= xor
            if cut is not None:
                data = data[:cut]
            data += tail
            if bytes(data) == base:
                data[-1] ^= 0x01
            t.send(raw, addr)
            t.send(bytes(data), addr)
            sent += 2

        fuzz()
    assert sent >= 300
    eventually(
        lambda: target.info()["counters"]["datagrams_received"] >= received_before + sent,
        "the target received the fuzz",
    )
    assert target.running
    info = target.info()
    assert info["counters"]["dropped"].get("internal_error", 0) == 0, info["counters"]
    assert info["counters"]["errors"] == {}, info["counters"]
    assert has_all(target, {f"/f/seed{i}": {"i": i} for i in range(5)})
    put_ok(writer, "/f/after", {"after": True})
    eventually(lambda: target.get("/f/after") == {"after": True}, "a later write replicates")
    put_ok(target, "/f/back", {"back": True})
    eventually(lambda: writer.get("/f/back") == {"back": True}, "and back")
