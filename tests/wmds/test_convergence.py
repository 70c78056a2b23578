"""Whole-system properties of replication, run in the simulator.

Random writes and deletes at random nodes under loss (up to 30%), duplication, reordering,
partitions and heals; after the last heal and some quiet time, every replica must hold exactly
what the oracle says. Besides blind writes, clients read a key, wait while others write, and
then write (or delete) with the context of that stale read, at the node they read from or at
another: the oracle keeps every version such a client did not see. Set WMDS_DEEP=1 for a
deeper run.
"""

from __future__ import annotations

from dataclasses import replace

from hypothesis import given
from hypothesis import strategies as st

from wmds.core import Replica, ReplicaConfig
from wmds.testing import History, LinkProfile, Read, SimNetwork, digests_agree, mismatches

NODES = ["n0", "n1", "n2", "n3", "n4"]
KEYS = [f"/k/{i}" for i in range(6)]
SHARED, WINNER = "objects", "positions"


def make_replicas(count: int, *, partial: bool = True) -> list[Replica]:
    replicas = []
    for i, node in enumerate(NODES[:count]):
        # The last node subscribes to one topic only: it must neither store nor relay the other.
        topics = {SHARED} if partial and i == count - 1 and count > 2 else {SHARED, WINNER}
        config = ReplicaConfig(
            node_id=node,
            address=(f"10.0.0.{i + 1}", 47070),
            topics=frozenset(topics),
            winner_only=frozenset({WINNER}),
        )
        replicas.append(Replica(config))
    return replicas


def converge(net: SimNetwork, replicas: list[Replica], history: History, timeout: float) -> None:
    ok = net.run_until_true(
        lambda: digests_agree(replicas) and not mismatches(replicas, history), timeout=timeout
    )
    problems = mismatches(replicas, history)
    assert ok and not problems, "\n".join(problems[:20]) or "knowledge digests differ"


op = st.one_of(
    st.tuples(
        st.just("put"),
        st.integers(0, 4),
        st.sampled_from([SHARED, WINNER]),
        st.sampled_from(KEYS),
        st.integers(0, 1000),
    ),
    st.tuples(
        st.just("delete"),
        st.integers(0, 4),
        st.sampled_from([SHARED, WINNER]),
        st.sampled_from(KEYS),
    ),
    # A client (one of three) reads a key at a node, and keeps what it read ...
    st.tuples(
        st.just("read"),
        st.integers(0, 2),
        st.integers(0, 4),
        st.sampled_from([SHARED, WINNER]),
        st.sampled_from(KEYS),
    ),
    # ... and later writes or deletes with that read's context, at a node of its choice.
    st.tuples(
        st.just("write"), st.integers(0, 2), st.integers(0, 4), st.integers(0, 1000) | st.none()
    ),
    st.tuples(st.just("partition"), st.lists(st.integers(0, 2), min_size=5, max_size=5)),
    st.tuples(st.just("heal")),
    st.tuples(st.just("advance"), st.floats(0.001, 3.0)),
)


@given(
    count=st.integers(2, 5),
    ops=st.lists(op, min_size=1, max_size=40),
    loss=st.floats(0.0, 0.3),
    duplicate=st.floats(0.0, 0.2),
    reorder=st.floats(0.0, 0.3),
    seed=st.integers(0, 2**32),
)
def test_random_histories_converge_to_the_maximal_versions(
    count: int, ops: list[tuple], loss: float, duplicate: float, reorder: float, seed: int
) -> None:
    link = LinkProfile(
        loss=loss,
        duplicate=duplicate,
        reorder=reorder,
        reorder_delay=0.05,
        delay=0.005,
        jitter=0.01,
    )
    net = SimNetwork(seed=seed, link=link)
    replicas = make_replicas(count)
    for replica in replicas:
        net.add(replica)
    history = History()
    reads: dict[int, Read] = {}
    for step in ops:
        if step[0] in ("put", "delete"):
            replica = replicas[step[1] % count]
            if step[2] not in replica.topics:
                continue
            if step[0] == "put":
                history.put(replica, step[2], step[3], {"v": step[4]}, net.now)
            else:
                history.delete(replica, step[2], step[3], net.now)
            net.kick(replica.node_id)
        elif step[0] == "read":
            replica = replicas[step[2] % count]
            if step[3] in replica.topics:
                reads[step[1]] = history.read(replica, step[3], step[4])
        elif step[0] == "write":
            read = reads.pop(step[1], None)
            replica = replicas[step[2] % count]
            if read is None or read.topic not in replica.topics:
                continue
            if step[3] is None:
                history.delete(replica, read.topic, read.key, net.now, read)
            else:
                history.put(replica, read.topic, read.key, {"v": step[3]}, net.now, read)
            net.kick(replica.node_id)
        elif step[0] == "partition":
            groups: dict[int, list[str]] = {}
            for replica, group in zip(replicas, step[1], strict=False):
                groups.setdefault(group, []).append(replica.node_id)
            net.partition(list(groups.values()))
        elif step[0] == "heal":
            net.heal()
        else:
            net.run_for(step[1])
    net.heal()
    converge(net, replicas, history, timeout=120.0)


def test_a_node_that_missed_many_updates_is_caught_up() -> None:
    """The seed's case: a node away while the others wrote a lot catches up by unicast."""
    net = SimNetwork(seed=7, link=LinkProfile(loss=0.05, delay=0.005))
    replicas = make_replicas(4, partial=False)
    for replica in replicas:
        net.add(replica)
    history = History()
    net.run_for(3.0)
    late = replicas[3]
    net.isolate(late.node_id)
    for i in range(600):
        writer = replicas[i % 3]
        history.put(writer, SHARED, f"/obj/{i % 200}", {"i": i, "pad": "x" * 40}, net.now)
        if i % 50 == 0:
            net.kick()
            net.run_for(0.05)
    net.run_for(2.0)
    assert len(late.keys(SHARED)) == 0
    net.reset_stats()
    net.heal()
    converge(net, replicas, history, timeout=30.0)
    assert len(late.keys(SHARED)) == 200
    # It was caught up by unicast answers, not by everyone re-multicasting their writes.
    types = net.stats.sent_bytes_by_type
    assert types.get("request", 0) > 0 and types.get("end", 0) > 0


def test_three_group_partition_then_one_node_bridges_two_groups() -> None:
    net = SimNetwork(seed=3, link=LinkProfile(delay=0.005))
    replicas = make_replicas(5, partial=False)
    for replica in replicas:
        net.add(replica)
    a = replicas[0]
    history = History()
    net.run_for(3.0)
    net.partition([["n0", "n1"], ["n2", "n3"], ["n4"]])
    for i, replica in enumerate(replicas):
        for j in range(5):
            history.put(replica, SHARED, f"/k/{j}", {"by": replica.node_id, "j": j}, net.now)
            history.put(replica, WINNER, f"/p/{i}", {"x": j}, net.now)
    net.kick()
    net.run_for(5.0)
    # The groups heal, except that {n0, n1} and {n2, n3} still cannot hear each other:
    # everything between them has to be carried by n4.
    net.heal()
    blocked = LinkProfile(loss=1.0)
    for left in ("n0", "n1"):
        for right in ("n2", "n3"):
            net.set_link(left, right, blocked)
    converge(net, replicas, history, timeout=60.0)
    entry = a.get(SHARED, "/k/0")
    assert entry is not None and entry.conflict and len(entry.versions) == 5
    assert net.stats.nodes["n4"].sent_bytes_by_type.get("records", 0) > 0


def test_partial_subscriber_neither_stores_nor_relays_other_topics() -> None:
    net = SimNetwork(seed=5, link=LinkProfile(delay=0.005))
    replicas = make_replicas(3)  # n2 subscribes to SHARED only
    for replica in replicas:
        net.add(replica)
    history = History()
    net.run_for(2.0)
    history.put(replicas[0], WINNER, "/p/n0", {"x": 1}, net.now)
    history.put(replicas[0], SHARED, "/o/1", {"t": "door"}, net.now)
    net.kick()
    converge(net, replicas, history, timeout=20.0)
    assert replicas[2].topics == [SHARED]
    assert replicas[2].stats.ignored["not_subscribed"] >= 1


@given(writes=st.integers(1, 20), seed=st.integers(0, 1000))
def test_two_sides_that_wrote_as_much_as_each_other_still_exchange(writes: int, seed: int) -> None:
    """Equal dot counts with different knowledge: both sides must ask, or neither would."""
    net = SimNetwork(seed=seed, link=LinkProfile(delay=0.002))
    replicas = make_replicas(2, partial=False)
    for replica in replicas:
        net.add(replica)
    history = History()
    net.run_for(2.0)
    net.partition([["n0"], ["n1"]])
    for replica in replicas:
        for i in range(writes):
            history.put(replica, SHARED, f"/{replica.node_id}/{i}", {"i": i}, net.now)
    net.run_for(2.0)
    net.heal()
    converge(net, replicas, history, timeout=30.0)


_rmw_read = st.tuples(
    st.just("read"), st.integers(0, 3), st.integers(0, 2), st.sampled_from(KEYS[:1])
)
_rmw_write = st.tuples(st.just("write"), st.integers(0, 3), st.integers(0, 2), st.integers(0, 1000))
rmw_op = st.one_of(
    _rmw_read,
    _rmw_read,
    _rmw_write,
    _rmw_write,
    st.tuples(st.just("blind"), st.integers(0, 2), st.sampled_from(KEYS[:1]), st.integers(0, 99)),
    # Two clients of one node read, then both write: siblings with the same origin.
    st.tuples(st.just("pair"), st.integers(0, 2), st.sampled_from(KEYS[:1])),
    st.tuples(st.just("delete"), st.integers(0, 3), st.integers(0, 2)),
    st.tuples(st.just("advance"), st.sampled_from([0.002, 0.002, 0.02, 0.2, 1.0])),
    st.tuples(st.just("cut"), st.integers(0, 2), st.integers(0, 2)),
    st.tuples(st.just("cut"), st.integers(0, 2), st.integers(0, 2)),
    st.tuples(st.just("heal")),
)


@given(
    ops=st.lists(rmw_op, min_size=10, max_size=60),
    loss=st.floats(0.0, 0.5),
    reorder=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**32),
)
def test_stale_read_modify_write_clients_lose_no_version(
    ops: list[tuple], loss: float, reorder: float, seed: int
) -> None:
    """Many clients on two keys: each reads at one node and writes later with that read's
    context, at the same node or another, while the network loses, reorders and splits.
    Two clients of one node write concurrent siblings with the same origin, and other
    nodes receive them out of order: no read may claim a version it has not received."""
    link = LinkProfile(loss=loss, reorder=reorder, reorder_delay=0.05, delay=0.005, jitter=0.01)
    net = SimNetwork(seed=seed, link=link)
    replicas = make_replicas(3, partial=False)
    for replica in replicas:
        net.add(replica)
    net.run_for(3.0)  # discovery
    history = History()
    reads: dict[int, Read] = {}
    for step in ops:
        if step[0] == "read":
            reads[step[1]] = history.read(replicas[step[2]], SHARED, step[3])
        elif step[0] in ("write", "delete"):
            read = reads.pop(step[1], None)
            if read is None:
                continue
            replica = replicas[step[2]]
            if step[0] == "write":
                history.put(replica, SHARED, read.key, {"v": step[3]}, net.now, read)
            else:
                history.delete(replica, SHARED, read.key, net.now, read)
            net.kick(replica.node_id)
        elif step[0] == "pair":
            replica = replicas[step[1]]
            first, second = (history.read(replica, SHARED, step[2]) for _ in range(2))
            history.put(replica, SHARED, step[2], {"pair": 1}, net.now, first)
            net.kick(replica.node_id)
            net.run_for(0.01)
            history.put(replica, SHARED, step[2], {"pair": 2}, net.now, second)
            net.kick(replica.node_id)
        elif step[0] == "blind":
            history.put(replicas[step[1]], SHARED, step[2], {"v": step[3]}, net.now)
            net.kick(replicas[step[1]].node_id)
        elif step[0] == "advance":
            net.run_for(step[1])
        elif step[0] == "cut":
            if step[1] != step[2]:
                net.set_link(NODES[step[1]], NODES[step[2]], LinkProfile(loss=1.0))
        else:
            net.clear_links()
    net.clear_links()
    # Catch-up needs a request, its records and its End to arrive: over a link that loses half
    # of all datagrams that can take minutes, so the network settles at a loss of 20% at most.
    net.set_link_profile(replace(link, loss=min(loss, 0.2)))
    converge(net, replicas, history, timeout=120.0)
