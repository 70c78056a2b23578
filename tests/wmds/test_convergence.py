"""Whole-system properties of replication, run in the simulator.

Random writes and deletes at random nodes under loss (up to 30%), duplication, reordering,
partitions and heals; after the last heal and some quiet time, every replica must hold exactly
what the oracle says. Set WMDS_DEEP=1 for a deeper run.
"""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from wmds.core import Replica, ReplicaConfig
from wmds.testing import History, LinkProfile, SimNetwork, digests_agree, mismatches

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
    for step in ops:
        if step[0] in ("put", "delete"):
            replica = replicas[step[1] % count]
            if step[2] not in replica.topics:
                continue
            if step[0] == "put":
                history.add(replica.put(step[2], step[3], {"v": step[4]}, net.now))
            else:
                history.add(replica.delete(step[2], step[3], net.now))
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
        history.add(writer.put(SHARED, f"/obj/{i % 200}", {"i": i, "pad": "x" * 40}, net.now))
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
            history.add(replica.put(SHARED, f"/k/{j}", {"by": replica.node_id, "j": j}, net.now))
            history.add(replica.put(WINNER, f"/p/{i}", {"x": j}, net.now))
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
    history.add(replicas[0].put(WINNER, "/p/n0", {"x": 1}, net.now))
    history.add(replicas[0].put(SHARED, "/o/1", {"t": "door"}, net.now))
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
            history.add(replica.put(SHARED, f"/{replica.node_id}/{i}", {"i": i}, net.now))
    net.run_for(2.0)
    net.heal()
    converge(net, replicas, history, timeout=30.0)
