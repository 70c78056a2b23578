"""Tests of `wmds.aio.Node` on real UDP sockets on 127.0.0.1 (one process, several nodes)."""

from __future__ import annotations

import asyncio
import hashlib
import os
import socket
import time
from pathlib import Path

import msgpack
import pytest

from tests.aio.conftest import MakeNode, Net, node_config
from tests.helpers import eventually
from wmds.aio import Node, NodeConfig, NodeError, PlainSealer, SyncStatus, Watch
from wmds.aio.sealing import DatagramSealer, SealerFactory, SealFailure, drop_reason
from wmds.core import KeyChanged, NotSubscribedError, ValidationError
from wmds.core.ids import check_node_id
from wmds.core.replica import Replica
from wmds.storage import SqliteStorage, StorageError


def holds(node: Node, topic: str, key: str, value: object) -> bool:
    entry = node.topic(topic).get(key)
    return entry is not None and entry.value == value


async def next_change(watch: Watch, timeout: float = 5.0) -> KeyChanged:
    return await asyncio.wait_for(anext(watch), timeout)


# -- replication ------------------------------------------------------------------------------


async def test_put_replicates_both_ways(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    b = await make_node("bravo")
    a.topic("pois").put("/pois/p1", {"label": "door", "by": "a"})
    b.topic("pois").put("/pois/p2", {"label": "stairs", "by": "b"})
    await eventually(lambda: holds(b, "pois", "/pois/p1", {"label": "door", "by": "a"}))
    await eventually(lambda: holds(a, "pois", "/pois/p2", {"label": "stairs", "by": "b"}))
    for node in (a, b):
        assert node.topic("pois").keys() == ["/pois/p1", "/pois/p2"]
        assert node.topics == ["pois"]


async def test_watch_sees_remote_puts_under_its_prefix(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    b = await make_node("bravo")
    async with b.topic("objects").watch("/objects/o1") as changes:
        a.topic("objects").put("/objects/o2", {"n": 0})  # another subtree: not seen
        a.topic("objects").put("/objects/o1/pose", {"x": 1.5})
        change = await next_change(changes)
        assert change.topic == "objects" and change.key == "/objects/o1/pose"
        assert change.entry is not None and change.entry.value == {"x": 1.5}
        assert not change.local
        assert change.entry.winner.dot.node == a.node_id
        b.topic("objects").put("/objects/o1", {"kind": "robot"})
        change = await next_change(changes)
        assert (change.key, change.local) == ("/objects/o1", True)
        assert len(changes) == 0
    assert changes.closed and b._watchers == {}
    with pytest.raises(StopAsyncIteration):
        await anext(changes)


async def test_watches_end_when_the_node_stops(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    watch = a.topic("pois").watch()
    a.topic("pois").put("/p", {"v": 1})
    await a.stop()
    assert (await next_change(watch)).key == "/p"  # what was waiting is still read
    with pytest.raises(StopAsyncIteration):
        await anext(watch)


async def test_a_slow_watcher_stays_bounded(make_node: MakeNode) -> None:
    a = await make_node("alpha", synchronous="NORMAL")
    pois = a.topic("pois")
    watch = pois.watch("/", maxsize=10)
    for i in range(30):
        pois.put(f"/p/{i}", {"v": i})
    for _ in range(5):
        pois.put("/p/29", {"v": "newest"})  # coalesced with the waiting change of /p/29
    assert len(watch) == 10
    assert watch.dropped == 20 and watch.coalesced == 5
    assert a.counters()["watch_dropped"] == 20
    changes = [watch.get_nowait() for _ in range(10)]
    assert [c.key for c in changes if c] == [f"/p/{i}" for i in range(20, 30)]
    assert changes[-1] is not None and changes[-1].entry is not None
    assert changes[-1].entry.value == {"v": "newest"}
    watch.close()


async def test_put_many_is_one_save_and_all_or_nothing(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    b = await make_node("bravo")
    records = a.topic("objects").put_many((f"/o/{i}", {"i": i}) for i in range(500))
    assert [r.dot.counter for r in records] == list(range(1, 501))
    with pytest.raises(ValidationError):
        a.topic("objects").put_many([("/o/ok", {"v": 1}), ("bad key", {"v": 2})])
    with pytest.raises(ValidationError):
        a.topic("objects").put("/o/none", None)  # type: ignore[arg-type]  # not a delete
    assert a.topic("objects").get("/o/ok") is None
    await eventually(lambda: len(b.topic("objects").keys()) == 500)


async def test_a_node_started_late_catches_up(make_node: MakeNode) -> None:
    a = await make_node("alpha", synchronous="NORMAL")
    b = await make_node("bravo", synchronous="NORMAL")
    for i in range(2000):
        a.topic("objects").put(f"/objects/a{i}", {"i": i, "pad": "x" * 40})
    for i in range(150):
        b.topic("alerts").put(f"/alerts/b{i}", {"i": i})
    await eventually(lambda: len(b.topic("objects").keys()) == 2000, what="a's keys on b")
    late = await make_node("charlie")
    await eventually(
        lambda: (
            len(late.topic("objects").keys()) == 2000 and len(late.topic("alerts").keys()) == 150
        ),
        timeout=8.0,
        what="catch-up of the late node",
    )
    assert holds(late, "objects", "/objects/a1999", {"i": 1999, "pad": "x" * 40})
    sent = late.counters()["sent_by_type"]
    assert sent.get("request", 0) >= 1  # it asked (unicast) ...
    assert (
        a.counters()["received_by_type"].get("request", 0)
        + b.counters()["received_by_type"].get("request", 0)
        >= 1
    )  # ... and a peer answered


async def test_delete_propagates(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    b = await make_node("bravo")
    a.topic("pois").put("/pois/p1", {"label": "door"})
    await eventually(lambda: holds(b, "pois", "/pois/p1", {"label": "door"}))
    record = b.topic("pois").delete("/pois/p1")
    assert record is not None and record.tombstone
    assert b.topic("pois").delete("/pois/never") is None
    await eventually(lambda: a.topic("pois").keys() == [], what="the delete on a")
    entry = a.topic("pois").get("/pois/p1")
    assert entry is not None and entry.deleted


async def test_subscriptions_are_respected(make_node: MakeNode) -> None:
    all_ = await make_node("alpha")
    only = await make_node("bravo", topics=frozenset({"pois"}))
    all_.topic("pois").put("/p", {"v": 1})
    all_.topic("tiles").put("/t", {"v": 2})
    await eventually(lambda: holds(only, "pois", "/p", {"v": 1}))
    await asyncio.sleep(0.5)  # beacons went both ways: still no tiles
    assert only.topics == ["pois"]
    with pytest.raises(NotSubscribedError, match="'tiles' is not subscribed"):
        only.topic("tiles").keys()
    with pytest.raises(NotSubscribedError):
        only.topic("tiles").put("/t2", {"v": 3})
    with pytest.raises(NotSubscribedError):
        only.topic("tiles").watch()
    assert only.counters()["ignored"].get("not_subscribed", 0) >= 1

    only.subscribe("tiles")  # catches up what it missed
    await eventually(lambda: holds(only, "tiles", "/t", {"v": 2}), what="tiles after subscribe")
    only.unsubscribe("pois")
    assert only.topics == ["tiles"]
    all_.topic("pois").put("/p", {"v": "new"})
    await asyncio.sleep(0.3)
    with pytest.raises(NotSubscribedError):
        only.topic("pois").get("/p")


async def test_peers_show_each_other_and_their_sync_state(make_node: MakeNode) -> None:
    a = await make_node("alpha", role="operator", jaus_id="1.2.3")
    b = await make_node("bravo", role="mapper")
    a.topic("pois").put("/p", {"v": 1})
    b.topic("pois").put("/q", {"v": 2})

    def synced() -> bool:
        peers = b.peers()
        return len(peers) == 1 and peers[0].sync.get("pois") == SyncStatus(True, 0)

    await eventually(synced, what="b in sync with a")
    (peer,) = b.peers()
    assert (peer.node_id, peer.name, peer.role, peer.jaus_id) == (
        a.node_id,
        "alpha",
        "operator",
        "1.2.3",
    )
    assert peer.address == a.unicast_address
    assert 0 <= peer.last_heard_s < 1.0
    await eventually(lambda: [p.node_id for p in a.peers()] == [b.node_id])


async def test_peers_show_how_far_behind(make_node: MakeNode) -> None:
    # A budget of one datagram per second paces a's catch-up answer: b stays behind a while.
    a = await make_node("alpha", budget=1200, replica_options={"send_burst": 1200})
    for i in range(300):
        a.topic("objects").put(f"/objects/o{i}", {"i": i})
    await asyncio.sleep(0.1)  # the live multicast of these writes went out to no one
    b = await make_node("bravo")

    def behind() -> bool:
        peers = b.peers()
        status = peers[0].sync.get("objects") if peers else None
        return status is not None and not status.caught_up and status.behind > 0

    await eventually(behind, what="b behind a")
    (peer,) = b.peers()
    assert peer.sync["objects"].behind == 300 - len(b.topic("objects").keys())


async def test_counters_count(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    b = await make_node("bravo")
    a.topic("pois").put("/p", {"v": 1})
    await eventually(lambda: holds(b, "pois", "/p", {"v": 1}))
    await eventually(lambda: a.counters()["received_by_type"].get("beacon", 0) >= 2)
    counters = a.counters()
    assert counters["datagrams_sent"] >= 2 and counters["bytes_sent"] > 0
    assert counters["sent_by_type"]["records"] >= 1 and counters["sent_by_type"]["beacon"] >= 1
    assert counters["datagrams_received"] >= 2 and counters["bytes_received"] > 0
    assert counters["ignored"]["own"] >= 1  # its own multicasts, looped back
    assert counters["dropped"] == {} and counters["errors"] == {}
    assert b.counters()["received_by_type"]["records"] >= 1


# -- robustness -------------------------------------------------------------------------------


async def test_garbage_is_dropped_and_counted(make_node: MakeNode, net: Net) -> None:
    a = await make_node("alpha")
    b = await make_node("bravo")
    garbage = [
        b"",
        b"\x00",
        b"garbage" * 10,
        os.urandom(1200),
        os.urandom(60_000),
        msgpack.packb([1, 99, "x"]),  # unknown type
        msgpack.packb([7, 1, "x"]),  # unknown version
        msgpack.packb([1, 1, "bad id!", "n", "r", "j", None, 1000, 0, 1, []]),
        msgpack.packb({"not": "an array"}),
    ]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        attacker.bind(("127.0.0.1", 0))
        attacker.setsockopt(
            socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1")
        )
        for data in garbage:
            attacker.sendto(data, a.unicast_address)
            attacker.sendto(data, (net.group, net.port))

    def dropped(node: Node) -> int:
        return sum(node.counters()["dropped"].values())

    # Each node gets every datagram multicast, and `a` its unicast copies too.
    await eventually(lambda: dropped(a) == 2 * len(garbage) and dropped(b) == len(garbage))
    assert set(a.counters()["dropped"]) <= {"malformed", "version", "type", "invalid", "oversize"}
    a.topic("pois").put("/after", {"ok": True})
    await eventually(lambda: holds(b, "pois", "/after", {"ok": True}), what="still replicating")
    assert a.counters()["errors"] == {}


class TagSealer:
    """A stand-in for the team-key sealer: a 16-byte tag derived from the key."""

    insecure = False
    overhead = 16

    def __init__(self, key: bytes) -> None:
        self.tag = hashlib.sha256(key).digest()[:16]
        self.largest = 0

    def seal(self, plaintext: bytes) -> bytes:
        sealed = self.tag + plaintext
        self.largest = max(self.largest, len(sealed))
        return sealed

    def open(self, datagram: bytes, source: object = None, now: float | None = None) -> bytes:
        if len(datagram) < 16:
            raise SealFailure("short")
        if datagram[:16] != self.tag:
            raise SealFailure("wrong_key")
        return datagram[16:]


async def test_sealed_datagrams_and_wrong_keys(make_node: MakeNode) -> None:
    sealer = TagSealer(b"team")
    a = await make_node("alpha", sealer=sealer)
    b = await make_node("bravo", sealer=TagSealer(b"team"))
    outsider = await make_node("mallory", sealer=TagSealer(b"other"))
    plain = await make_node("plain")
    assert not a.insecure and plain.insecure
    assert a.replica.config.max_datagram == 1200 - 16
    a.topic("snapshots").put("/s", {"jpeg": os.urandom(20_000)})  # fragmented
    outsider.topic("snapshots").put("/evil", {"v": 1})
    await eventually(lambda: b.topic("snapshots").keys() == ["/s"], what="sealed snapshot")
    assert 1100 < sealer.largest <= 1200
    await asyncio.sleep(0.3)
    assert outsider.topic("snapshots").keys() == ["/evil"]
    assert plain.topics == []
    assert a.counters()["dropped"].get("seal_wrong_key", 0) >= 1
    assert sum(plain.counters()["dropped"].values()) >= 1  # sealed datagrams are garbage to it
    assert drop_reason(ValueError("no reason")) == "seal_error"
    assert [p.node_id for p in a.peers()] == [b.node_id]


async def test_team_key_sealer_made_at_start(make_node: MakeNode, tmp_path: Path) -> None:
    """With `wmds.security`: the sealer is made for the node id, its file closed at stop."""
    security = pytest.importorskip("wmds.security")
    team_key, other_key = os.urandom(32), os.urandom(32)
    made: dict[str, Path] = {}
    closed: list[str] = []

    class Resource:
        def __init__(self, node_id: str) -> None:
            self.node_id = node_id

        def close(self) -> None:
            closed.append(self.node_id)

    def factory(key: bytes) -> SealerFactory:
        def make(node_id: str, data_dir: Path) -> tuple[DatagramSealer, Resource]:
            made[node_id] = data_dir
            sealer = security.TeamSealer(key, node_id, security.MemoryNonceSource())
            return sealer, Resource(node_id)

        return make

    a = await make_node("alpha", sealer=factory(team_key))
    b = await make_node("bravo", sealer=factory(team_key))
    outsider = await make_node("mallory", sealer=factory(other_key))
    assert made[a.node_id] == tmp_path / "alpha" and not a.insecure
    assert a.replica.config.max_datagram == 1200 - a.sealer.overhead
    a.topic("snapshots").put("/s", {"jpeg": os.urandom(5000)})
    b.topic("pois").put("/p", {"v": 1})
    await eventually(lambda: holds(a, "pois", "/p", {"v": 1}) and b.topic("snapshots").keys())
    await asyncio.sleep(0.3)
    assert outsider.topics == []
    assert outsider.counters()["dropped"].get("seal_wrong_team", 0) >= 1
    assert a.counters()["dropped"].get("seal_wrong_team", 0) >= 1
    assert a.counters()["ignored"]["own"] >= 1  # own multicasts are not opened
    await a.stop()
    assert closed == [a.node_id]


async def test_unicast_only_to_addresses_of_this_machine(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    assert a._check_dest(("127.0.0.1", 4000)) is None
    assert a._check_dest(("8.8.8.8", 53)) == "offlink"
    assert a._check_dest(("example.org", 53)) == "bad_address"
    assert a._check_dest(("239.1.1.1", 53)) == "bad_address"
    assert a._check_dest(("127.0.0.1", 0)) == "bad_address"


# -- identity, persistence and lifecycle ---------------------------------------------------------


async def test_restart_keeps_data_and_id(make_node: MakeNode, tmp_path: Path) -> None:
    a = await make_node("Alpha One (east)", data_dir=tmp_path / "a")
    b = await make_node("bravo")
    node_id = a.node_id
    assert node_id.startswith("alpha-one-east-") and len(node_id) == len("alpha-one-east-") + 6
    check_node_id(node_id)
    for i in range(50):
        a.topic("pois").put(f"/pois/a{i}", {"i": i})
    b.topic("pois").put("/pois/from-b", {"v": 1})
    await eventually(lambda: len(a.topic("pois").keys()) == 51)
    await a.stop()
    await b.stop()  # nothing can come back from the network: only from disk

    again = await make_node("Alpha One (east)", data_dir=tmp_path / "a")
    assert again.node_id == node_id
    assert len(again.topic("pois").keys()) == 51
    assert holds(again, "pois", "/pois/from-b", {"v": 1})
    record = again.topic("pois").put("/pois/new", {"v": 2})
    assert record.dot.node == node_id and record.dot.counter == 51  # never reused


async def test_while_saves_fail_nothing_more_is_sent(
    make_node: MakeNode, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A write goes out before its commit, so the first write that fails to save is sent
    (and the put raises); after that the node holds everything back until a save works."""
    import wmds.aio.node as node_module

    a = await make_node("alpha")
    b = await make_node("bravo")
    await eventually(lambda: a.peers() and b.peers())
    saved = node_module.persist

    def failing(replica: Replica, storage: SqliteStorage) -> bool:
        if storage is a._storage:  # only a's disk is full; b goes on as before
            raise StorageError("disk full (simulated)")
        return saved(replica, storage)

    monkeypatch.setattr(node_module, "persist", failing)
    with pytest.raises(StorageError, match="disk full"):
        a.topic("pois").put("/p", {"v": 1})
    await eventually(lambda: holds(b, "pois", "/p", {"v": 1}), what="the write sent first")
    with pytest.raises(StorageError, match="disk full"):
        a.topic("pois").put("/q", {"v": 2})
    sent = a.counters()["datagrams_sent"]
    await asyncio.sleep(0.4)  # beacons and the write's batch are due meanwhile: held back
    assert a.counters()["datagrams_sent"] == sent
    assert a.counters()["errors"]["persist_failed"] >= 3  # tried again (b's beacons came in)
    assert b.topic("pois").keys() == ["/p"]
    monkeypatch.setattr(node_module, "persist", saved)  # the disk has room again
    await eventually(lambda: holds(b, "pois", "/q", {"v": 2}), what="the write after the save")


async def test_received_records_reach_watchers_first_then_one_save_for_many(
    make_node: MakeNode, monkeypatch: pytest.MonkeyPatch
) -> None:
    import wmds.aio.node as node_module

    a = await make_node("alpha")
    b = await make_node("bravo")
    await eventually(lambda: a.peers() and b.peers())
    saved = node_module.persist
    log: list[str] = []

    def counting(replica: Replica, storage: SqliteStorage) -> bool:
        wrote = saved(replica, storage)
        if storage is b._storage and wrote:
            log.append("saved")
        return wrote

    monkeypatch.setattr(node_module, "persist", counting)
    seen: set[str] = set()

    async def read(changes: Watch) -> None:
        while len(seen) < 20:
            change = await next_change(changes)
            if not log:
                log.append("seen before saved")
            seen.add(change.key)

    async with b.topic("pois").watch("/pois") as changes:
        reader = asyncio.create_task(read(changes))
        for i in range(20):
            a.topic("pois").put(f"/pois/p{i}", {"i": i})
            await asyncio.sleep(0.002)  # one datagram each
        await reader
    await asyncio.sleep(3 * node_module.SAVE_DELAY)
    assert log[0] == "seen before saved"
    saves = log.count("saved")
    assert 1 <= saves < 10  # grouped: far fewer commits than datagrams received
    assert b._storage is not None and b.replica is not None
    assert not saved(b.replica, b._storage)  # nothing received is left unsaved


async def test_node_errors_a_user_can_act_on(
    make_node: MakeNode, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "file").write_text("not a directory")
    node = await make_node("alpha", start=False, data_dir=tmp_path / "file")
    with pytest.raises(NodeError, match="exists but is not a directory"):
        await node.start()
    with pytest.raises(NodeError, match="needs a name"):
        NodeConfig(name=" ", data_dir=tmp_path)
    with pytest.raises(ValidationError, match="topic"):
        NodeConfig(name="x", data_dir=tmp_path, topics=frozenset({"Bad Topic"}))
    with pytest.raises(NodeError, match="not a ReplicaConfig field"):
        NodeConfig(name="x", data_dir=tmp_path, replica_options={"nope": 1})
    elsewhere = NodeConfig(name="x", data_dir=tmp_path / "x", iface="192.0.2.1")
    with pytest.raises(NodeError, match=r"192\.0\.2\.1 is not an address of this machine"):
        await Node(elsewhere).start()  # whether an address is local is known at start

    monkeypatch.setattr(os, "access", lambda path, mode: False)  # tests may run as root
    with pytest.raises(NodeError, match="is not writable by this user"):
        await Node(NodeConfig(name="x", data_dir=tmp_path / "ro")).start()
    monkeypatch.undo()

    a = await make_node("alpha")
    with pytest.raises(NodeError, match="already started"):
        await a.start()
    with pytest.raises(NodeError, match="not started"):
        _ = Node(NodeConfig(name="x", data_dir=tmp_path)).node_id
    with pytest.raises(ValidationError):
        a.topic("pois").put("no-slash", {"v": 1})
    with pytest.raises(ValidationError):
        a.topic("pois").put("/k", "not an object")  # type: ignore[arg-type]
    await a.stop()
    await a.stop()  # idempotent
    with pytest.raises(NodeError, match="stopped: it takes no writes"):
        a.topic("pois").put("/k", {"v": 1})


async def test_a_data_dir_belongs_to_one_running_node(make_node: MakeNode, tmp_path: Path) -> None:
    await make_node("alpha", data_dir=tmp_path / "shared")
    second = await make_node("alpha", start=False, data_dir=tmp_path / "shared")
    with pytest.raises(Exception, match="in use by another process"):
        await second.start()
    assert second._sockets is None  # nothing left open


async def test_plain_sealer_and_config_defaults(tmp_path: Path, net: Net) -> None:
    config = node_config(net, tmp_path / "n", "n")
    assert config.sealer is None and config.topics is None
    assert (config.iface, config.ttl, config.loopback, config.budget) == (
        "127.0.0.1",
        1,
        True,
        250_000,
    )
    assert PlainSealer().open(PlainSealer().seal(b"x")) == b"x"
    async with Node(config) as node:
        assert node.insecure and node.subscribes_all
        assert node.replica.config.max_datagram == 1200
        assert node.replica.config.send_budget == 250_000
        assert node.replica.config.address == node.unicast_address
    assert not node.started


async def test_a_stopping_node_is_forgotten_by_its_peers_at_once(make_node: MakeNode) -> None:
    a = await make_node("alpha")
    b = await make_node("bravo")
    await eventually(lambda: a.peers() and b.peers(), what="discovery")
    a.topic("pois").put("/last", {"v": 1})
    started = time.monotonic()
    await a.stop()
    await eventually(lambda: not b.peers(), timeout=1.0, what="b forgetting a")
    assert time.monotonic() - started < 1.0  # not the 4 beacon intervals of a silent peer
    assert holds(b, "pois", "/last", {"v": 1})  # the last write went out before the leave


async def test_a_new_subscription_asks_at_once_not_at_the_next_beacon(make_node: MakeNode) -> None:
    slow = {"beacon_interval": 3.0}
    a = await make_node("alpha", **slow)
    b = await make_node("bravo", topics=frozenset({"pois"}), **slow)
    a.topic("tiles").put("/t", {"v": 1})
    await eventually(lambda: a.peers() and b.peers(), what="the first beacons")
    started = time.monotonic()
    b.subscribe("tiles")
    await eventually(lambda: holds(b, "tiles", "/t", {"v": 1}), timeout=1.0, what="the catch-up")
    assert time.monotonic() - started < 1.0  # the next beacons are about 3 s away
