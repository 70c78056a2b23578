"""Revocations that converge (issue 13, point 4): records beyond a member's cut are refused by
every node, whichever arrived first. A node that stored such records before the revocation
reached it purges them (`wmds.core.policy.Withdrawal`, `TopicStore.purge`): removed, counted
in `stats.purged`, reported, never relayed, their dots kept known. Also at load time, from a
data file saved before the purge. The hard case (a purged record had superseded an honest
version on some nodes only) ends as docs/replication.md, *Revocations learned late*, says.

WMDS_DEEP=1 runs the property test with many more examples."""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from tests.wmds.strategies import fewer_examples
from wmds.core import (
    Dot,
    KeyChanged,
    Knowledge,
    Record,
    Replica,
    ReplicaConfig,
    UnauthorizedError,
    VersionVector,
)
from wmds.core.codec import encode_records, signing_bytes
from wmds.core.policy import Verdict, Withdrawal
from wmds.core.store import TopicStore
from wmds.security.authority import (
    Credential,
    Revocation,
    certificate_key,
    certificate_value,
    revocation_key,
    revocation_value,
)
from wmds.services import ontology as o
from wmds.storage import SqliteStorage
from wmds.testing import History, LinkProfile, SimNetwork, digests_agree, held
from wmds.testing.oracle import Read
from wmds.testing.team import Team, make_team

MEMBERS = {
    "commander": ("commander", ""),
    "op1": ("operator", "mapper"),
    "mapper": ("robot", ""),
    "analyst": ("analyst", ""),  # the member revoked: a lost laptop, still writing
}
HONEST = ("commander", "op1", "mapper")
REVOKED = "analyst"
TOPICS = frozenset({o.TEAM, o.OBJECTS, o.ANNOTATIONS, o.ALERTS})
SERIALS = itertools.count(1000)


def member_replica(team: Team, name: str, index: int, **config: object) -> Replica:
    return Replica(
        ReplicaConfig(
            node_id=name,
            address=(f"10.0.2.{index}", 47070),
            topics=config.pop("topics", TOPICS),  # type: ignore[arg-type]
            policy=team.policy(name),
            signer=team.credentials[name].sign,
            **config,  # type: ignore[arg-type]
        )
    )


def signed(record: Record, credential: Credential) -> Record:
    return replace(record, signature=credential.sign(signing_bytes(record)))


def revoke(team: Team, cut: dict[str, int]) -> Revocation:
    return team.authority.revoke(REVOKED, cut, serial=next(SERIALS), issued_ms=2)


def publish(replica: Replica, revocation: Revocation, now: float) -> Record:
    """A node of the team publishes the authority's revocation (as `wmds team revoke` asks)."""
    return replica.put(o.TEAM, revocation_key(REVOKED), revocation_value(revocation), now)


def publish_certificate(replica: Replica, team: Team, now: float) -> Record:
    name = replica.node_id
    value = certificate_value(team.credentials[name].certificate)
    return replica.put(o.TEAM, certificate_key(name), value, now)


def deliver(to: Replica, *records: Record, sender: str = "relay") -> None:
    """Records as a live multicast from `sender`, grouped by topic, in this order."""
    for topic, batch in itertools.groupby(records, key=lambda r: r.topic):
        for data in encode_records(sender, topic, 0, 0, list(batch), 60000):
            to.receive_datagram(data, ("10.9.9.9", 1), 0.0)


def drain(replica: Replica) -> list[object]:
    events = []
    while (event := replica.next_event()) is not None:
        events.append(event)
    return events


def dots(replica: Replica, topic: str) -> set[Dot]:
    return {record.dot for record in replica.store(topic).records()}


# -- the seam ----------------------------------------------------------------------------------


def test_a_revocation_withdraws_what_is_beyond_its_cut_and_a_certificate_nothing() -> None:
    team = make_team(MEMBERS)
    policy = team.policy("commander")
    # An analyst's certificate, from its own node (it refuses nothing: no withdrawal).
    analyst = member_replica(team, REVOKED, 1)
    cert = publish_certificate(analyst, team, 0.0)
    assert policy.learn(cert) and policy.withdrawn(cert) is None
    revocation = revoke(team, {REVOKED: 3})
    record = signed(
        Record(o.TEAM, revocation_key(REVOKED), revocation_value(revocation), Dot("commander", 5),
               VersionVector()),
        team.credentials["commander"],
    )  # fmt: skip
    assert policy.learn(record)
    withdrawal = policy.withdrawn(record)
    assert isinstance(withdrawal, Withdrawal)
    assert withdrawal.origins(REVOKED) and withdrawal.origins(f"{REVOKED}.2")
    assert not withdrawal.origins("commander") and not withdrawal.origins("analyst2")

    def written(counter: int, origin: str = REVOKED) -> Record:
        base = Record(o.OBJECTS, "/objects/o1", {"title": "t"}, Dot(origin, counter),
                      VersionVector())  # fmt: skip
        return signed(base, team.credentials[REVOKED])

    assert withdrawal.refuses(written(3)) is None  # within the cut
    assert withdrawal.refuses(written(4)) == "revoked"
    assert withdrawal.refuses(written(1, f"{REVOKED}.1")) == "revoked"  # an epoch not in the cut
    assert withdrawal.refuses(cert) is None  # its certificate stays: earlier writes need it
    # Learning the same revocation again changes nothing: no second withdrawal is asked for.
    assert not policy.learn(record)


def test_purge_removes_the_refused_keeps_their_dots_and_looks_only_at_the_origins_named() -> None:
    store = TopicStore("objects", "me")
    for origin, counter, key in [("bad", 1, "/a"), ("bad", 2, "/b"), ("good", 1, "/b")]:
        store.apply(Record("objects", key, {"v": counter}, Dot(origin, counter), VersionVector()))
    store.take_dirty()
    store.apply(Record("objects", "/c", {"v": 3}, Dot("bad", 3), VersionVector()))
    looked: list[Dot] = []

    def refuses(record: Record) -> str | None:
        looked.append(record.dot)
        return "revoked" if record.dot.counter >= 2 else None

    removed = store.purge(lambda origin: origin == "bad", refuses)
    assert sorted((r.dot, why) for r, why in removed) == [
        (Dot("bad", 2), "revoked"), (Dot("bad", 3), "revoked"),
    ]  # fmt: skip
    assert sorted(looked) == [Dot("bad", 1), Dot("bad", 2), Dot("bad", 3)]  # not good's
    assert store.keys() == ["/a", "/b"] and store.get("/c") is None
    assert [v.dot for v in store.get("/b").versions] == [Dot("good", 1)]  # type: ignore[union-attr]
    assert all(store.knowledge.contains(Dot("bad", c)) for c in (1, 2, 3))
    dirty = store.take_dirty()
    # Saved before: deleted on the next save; added since (never saved): simply not written.
    assert dirty.removed == {Dot("bad", 2)} and not dirty.added
    # Not sent to a peer that lacks them: an answer carries only what is held.
    assert {r.dot for r in store.missing_for(Knowledge())} == {Dot("bad", 1), Dot("good", 1)}
    # A topic that knows no origin named is not scanned at all.
    assert store.purge(lambda origin: origin == "nobody", refuses) == [] and len(looked) == 3
    # The store alone would take it again (a known dot that nothing held explains: `apply`);
    # what keeps it out is the replica's policy, which refuses it before (tested below).
    assert store.apply(Record("objects", "/c", {"v": 3}, Dot("bad", 3), VersionVector()))


def _team_node(team: Team) -> tuple[Replica, dict[str, Replica]]:
    """op1's replica holding every member's certificate; the other members' replicas (each
    published its certificate)."""
    replica = member_replica(team, "op1", 3)
    others = {name: member_replica(team, name, 10 + i) for i, name in enumerate(MEMBERS)}
    deliver(replica, *(publish_certificate(other, team, 0.0) for other in others.values()))
    return replica, others


def test_a_record_stored_before_the_revocation_is_purged_counted_reported_and_not_relayed() -> None:
    team = make_team(MEMBERS)
    node, others = _team_node(team)
    analyst, commander = others[REVOKED], others["commander"]
    kept = analyst.put(o.ANNOTATIONS, "/annotations/a1", {"text": "kept"}, 0.0)
    beyond = analyst.put(o.ANNOTATIONS, "/annotations/a2", {"text": "beyond"}, 0.0)
    sibling = analyst.put(o.OBJECTS, "/objects/o1", {"title": "beyond"}, 0.0)
    mine = node.put(o.ANNOTATIONS, "/annotations/a3", {"text": "op1's"}, 0.0)
    deliver(node, kept, beyond, sibling)
    assert {kept.dot, beyond.dot} <= dots(node, o.ANNOTATIONS)
    drain(node)
    cut = {REVOKED: kept.dot.counter}  # the objects record (counter 1) stays valid too
    record = publish(commander, revoke(team, cut), 0.0)
    deliver(node, record, sender="commander")
    assert node.stats.purged == {"revoked": 1}
    assert dots(node, o.ANNOTATIONS) == {kept.dot, mine.dot}
    assert dots(node, o.OBJECTS) == {sibling.dot}  # counter 1 in its topic: within the cut
    assert node.store(o.ANNOTATIONS).knowledge.contains(beyond.dot)  # never fetched again
    changes = [e for e in drain(node) if isinstance(e, KeyChanged)]
    assert KeyChanged(o.ANNOTATIONS, "/annotations/a2", None, False) in changes
    # Never relayed: not in an answer to a peer that lacks it, and refused if it comes again.
    answer = node.store(o.ANNOTATIONS).missing_for(Knowledge())
    assert beyond.dot not in {r.dot for r in answer}
    deliver(node, beyond, sender=REVOKED)
    assert node.stats.rejected["revoked"] == 1 and beyond.dot not in dots(node, o.ANNOTATIONS)
    # Taken in and purged between two saves: nothing of it is written.
    dirty, _ = node.take_changes().topics[o.ANNOTATIONS]
    assert beyond.dot not in dirty.added and beyond.dot not in dirty.removed


def test_held_records_of_the_member_are_judged_again_with_the_revocation() -> None:
    team = make_team(MEMBERS)
    node = member_replica(team, "op1", 3)
    analyst = member_replica(team, REVOKED, 4)
    commander = member_replica(team, "commander", 5)
    cert = publish_certificate(commander, team, 0.0)
    deliver(node, cert, sender="commander")
    first = analyst.put(o.ANNOTATIONS, "/annotations/a1", {"text": "1"}, 0.0)
    second = analyst.put(o.ANNOTATIONS, "/annotations/a2", {"text": "2"}, 0.0)
    deliver(node, first, second, sender=REVOKED)  # its certificate has not come: held
    assert node.stats.held["unknown_writer"] == 2 and not dots(node, o.ANNOTATIONS)
    deliver(node, publish(commander, revoke(team, {REVOKED: first.dot.counter}), 0.0))
    deliver(node, publish_certificate(analyst, team, 0.0), sender=REVOKED)
    assert dots(node, o.ANNOTATIONS) == {first.dot}
    assert node.stats.rejected["revoked"] == 1 and not node.stats.purged


def test_a_certificate_learned_looks_at_no_stored_record() -> None:
    team = make_team(MEMBERS)
    node, others = _team_node(team)
    analyst = others[REVOKED]
    deliver(node, *(analyst.put(o.ANNOTATIONS, f"/annotations/a{i}", {}, 0.0) for i in range(5)))
    looked = 0
    judge = node.config.policy.judge  # type: ignore[union-attr]

    def counting(record: Record):  # type: ignore[no-untyped-def]
        nonlocal looked
        looked += 1
        return judge(record)

    node.config.policy.judge = counting  # type: ignore[union-attr, method-assign]
    # A new member's certificate is learned: nothing stored is judged again.
    certificate = team.authority.issue(
        "op2", "op2", "operator", team.credentials["op1"].public_key, robot="mapper",
        serial=next(SERIALS), issued_ms=1,
    )  # fmt: skip
    record = signed(
        Record(o.TEAM, certificate_key("op2"), certificate_value(certificate), Dot("op2", 1),
               VersionVector()),
        team.credentials["op1"],
    )  # fmt: skip
    deliver(node, record, sender="op2")
    assert "op2" in {m.id for m in node.config.policy.members()}  # type: ignore[union-attr]
    assert looked == 1  # the certificate itself, on arrival
    # A revocation looks at the revoked member's records only, and judges none within the cut.
    deliver(node, publish(others["commander"], revoke(team, {REVOKED: 5}), 0.0))
    assert looked == 2 and not node.stats.purged


# -- at load time ------------------------------------------------------------------------------


def test_a_revocation_saved_with_the_records_it_refuses_purges_them_when_loaded(
    tmp_path: Path,
) -> None:
    """A node that saved the records and the revocation but not yet the purge (a crash, or
    an earlier version): loading applies the revocation to every topic, before and after
    `team` in load order, and the next save deletes them from the file."""
    team = make_team(MEMBERS)
    topics = frozenset({o.ALERTS, o.ANNOTATIONS, o.TEAM, "zz-notes"})
    analyst = member_replica(team, REVOKED, 4, topics=topics)
    commander = member_replica(team, "commander", 5, topics=topics)
    certs = [publish_certificate(r, team, 0.0) for r in (analyst, commander)]
    # The cut is 1 (counters are per topic): the first record of each topic stays.
    kept = [
        analyst.put(o.ANNOTATIONS, "/annotations/a1", {"text": "kept"}, 0.0),
        analyst.put(o.ALERTS, o.alert_key(REVOKED), {"active": True}, 0.0),
        analyst.put("zz-notes", "/n/1", {"text": "kept"}, 0.0),
    ]
    beyond = [  # in topics loaded before `team` and after it
        analyst.put(o.ANNOTATIONS, "/annotations/a2", {"text": "beyond"}, 0.0),
        analyst.put("zz-notes", "/n/2", {"text": "beyond"}, 0.0),
    ]
    revocation = publish(commander, revoke(team, {REVOKED: 1}), 0.0)
    # Saved by a node that did not purge them: here, one without a policy.
    path = tmp_path / "op1.db"
    plain = Replica(ReplicaConfig(node_id="op1", address=("10.0.2.3", 47070), topics=topics))
    deliver(plain, *certs, *kept, *beyond, revocation)
    with SqliteStorage(path) as storage:
        storage.save(plain.take_changes())
    node = member_replica(team, "op1", 3, topics=topics)
    with SqliteStorage(path) as storage:
        assert storage.load_into(node) == sorted(topics)
        assert node.stats.purged == {"revoked": 2}
        for record in kept:
            assert dots(node, record.topic) == {record.dot}
        assert all(node.store(r.topic).knowledge.contains(r.dot) for r in beyond)
        storage.save(node.take_changes())
    again = member_replica(team, "op1", 3, topics=topics)
    with SqliteStorage(path) as storage:
        storage.load_into(again)
    assert not again.stats.purged  # the file no longer holds them
    for record in kept:
        assert dots(again, record.topic) == {record.dot}
    assert all(again.store(r.topic).knowledge.contains(r.dot) for r in beyond)


# -- the hard case, exactly --------------------------------------------------------------------


def test_a_purged_record_that_superseded_an_honest_version_leaves_neither_there() -> None:
    """The analyst's record beyond the cut supersedes op1's annotation on the side that took
    it (mapper); the commander's side got the revocation first and refused it. After the heal
    every honest node agrees on what it knows, the commander and op1 hold op1's version,
    mapper holds nothing there, and no catch-up brings it back (its dot is known there). A
    write from mapper is then a sibling on the other side; a write that read op1's version
    settles the key everywhere. docs/replication.md, *Revocations learned late*."""
    team = make_team(MEMBERS)
    net = SimNetwork(seed=7, link=LinkProfile(delay=0.005))
    nodes = {name: member_replica(team, name, i) for i, name in enumerate(MEMBERS)}
    for replica in nodes.values():
        net.add(replica)
        publish_certificate(replica, team, net.now)
    key = "/annotations/a1"
    honest = [nodes[name] for name in HONEST]
    net.run_until_true(lambda: digests_agree(list(nodes.values())), timeout=30.0)
    h = nodes["op1"].put(o.ANNOTATIONS, key, {"text": "op1's"}, net.now)
    net.run_until_true(lambda: all(r.get(o.ANNOTATIONS, key) for r in nodes.values()), 10.0)
    net.partition([["commander", "op1"], ["mapper", REVOKED]])
    cut = {REVOKED: nodes[REVOKED].store(o.ANNOTATIONS).counter}
    r = nodes[REVOKED].put(o.ANNOTATIONS, key, {"text": "beyond the cut"}, net.now)
    assert r.context.covers(h.dot)  # it read (and supersedes) op1's version
    publish(nodes["commander"], revoke(team, cut), net.now)
    net.run_for(3.0)
    assert [v.dot for v in nodes["mapper"].get(o.ANNOTATIONS, key).versions] == [r.dot]  # type: ignore[union-attr]
    net.heal()
    assert net.run_until_true(lambda: digests_agree(honest), timeout=60.0)
    net.run_for(30.0)  # quiet: nothing more comes
    assert digests_agree(honest)
    assert held(nodes["commander"], o.ANNOTATIONS) == {key: {h.dot}}
    assert held(nodes["op1"], o.ANNOTATIONS) == {key: {h.dot}}
    assert nodes["mapper"].get(o.ANNOTATIONS, key) is None
    assert nodes["mapper"].stats.purged == {"revoked": 1}
    assert nodes["mapper"].store(o.ANNOTATIONS).knowledge.contains(h.dot)
    assert all(r.dot not in dots(x, o.ANNOTATIONS) for x in honest)
    # A blind write at mapper read nothing there: a sibling of op1's version on the other side.
    w = nodes["mapper"].put(o.ANNOTATIONS, key, {"text": "mapper's"}, net.now)
    assert not w.context.covers(h.dot)
    net.run_for(3.0)
    assert held(nodes["op1"], o.ANNOTATIONS)[key] == {h.dot, w.dot}
    assert held(nodes["mapper"], o.ANNOTATIONS)[key] == {w.dot}
    # A write that read both (op1 settling the conflict) supersedes them everywhere.
    entry = nodes["op1"].get(o.ANNOTATIONS, key)
    assert entry is not None and entry.conflict
    s = nodes["op1"].put(o.ANNOTATIONS, key, {"text": "settled"}, net.now, context=entry.context)
    net.run_for(3.0)
    assert all(held(x, o.ANNOTATIONS)[key] == {s.dot} for x in honest)


# -- in the simulator: any arrival order -------------------------------------------------------

WRITES = {  # what each member may write (topic, key), chosen by index
    "commander": [
        (o.OBJECTS, "/objects/o0"), (o.OBJECTS, "/objects/o1"),
        (o.ANNOTATIONS, "/annotations/a0"), (o.ALERTS, o.alert_key(REVOKED)),
    ],
    "op1": [(o.ANNOTATIONS, "/annotations/a0"), (o.ANNOTATIONS, "/annotations/a1")],
    "mapper": [(o.ANNOTATIONS, "/annotations/a1"), (o.ALERTS, o.alert_key("mapper"))],
    REVOKED: [
        (o.OBJECTS, "/objects/o0"), (o.OBJECTS, "/objects/o1"),
        (o.ANNOTATIONS, "/annotations/a0"), (o.ANNOTATIONS, "/annotations/a1"),
        (o.ALERTS, o.alert_key(REVOKED)),
    ],
}  # fmt: skip
ORDER = ("commander", "op1", "mapper", REVOKED)

step = st.one_of(
    st.tuples(st.just("write"), st.sampled_from(ORDER), st.integers(0, 4), st.integers(0, 9)),
    st.tuples(st.just("write"), st.just(REVOKED), st.integers(0, 4), st.integers(0, 9)),
    st.tuples(st.just("advance"), st.sampled_from([0.01, 0.2, 1.0])),
    st.tuples(st.just("partition"), st.lists(st.integers(0, 1), min_size=4, max_size=4)),
    st.tuples(st.just("heal")),
    st.tuples(st.just("revoke"), st.floats(0.0, 1.0)),
    st.tuples(st.just("republish")),
)


def value_for(writer: str, topic: str, n: int) -> dict:
    if topic == o.ALERTS:  # the commander only clears the analyst's alert
        return {"active": writer != "commander" and n % 2 == 0, "reason": f"{writer}{n}"}
    return {"text": f"{writer} {n}"}


def divergence(
    replicas: list[Replica], history: History, refused: set[tuple[str, Dot]]
) -> list[str]:
    """What the honest replicas hold that the documented behaviour does not allow (empty: as
    documented). Per key, from the history of every write: the honest versions are those no
    node takes (the refused ones left out); `expected`, those no honest version read. A node
    holds no refused version; it may lack an expected version, or hold one an honest version
    read, only when a refused version read it (it was superseded there by a record purged
    later: docs/replication.md, *Revocations learned late*)."""
    problems = []
    for (topic, key), versions in history.versions.items():
        honest = [v for v in versions if (topic, v.dot) not in refused]
        superseded = set().union(*(history.saw(topic, v.dot) for v in honest))
        expected = {v.dot for v in honest if v.dot not in superseded}
        lost = set().union(
            *(history.saw(topic, v.dot) for v in versions if (topic, v.dot) in refused)
        )
        for replica in replicas:
            have = held(replica, topic).get(key, set())
            bad = {d for d in have if (topic, d) in refused}
            missing = expected - have - lost
            extra = have - expected - lost
            if bad or missing or extra:
                problems.append(
                    f"{replica.node_id} {topic}{key}: holds {sorted(have)}, expected"
                    f" {sorted(expected)} (refused held {sorted(bad)}, lost allowed {sorted(lost)})"
                )
    return problems


@fewer_examples()
@given(
    steps=st.lists(step, min_size=3, max_size=30),
    loss=st.floats(0.0, 0.3),
    seed=st.integers(0, 2**32),
)
def test_records_beyond_the_cut_are_refused_by_every_node_in_any_arrival_order(
    steps: list[tuple], loss: float, seed: int
) -> None:
    team = make_team(MEMBERS)
    net = SimNetwork(seed=seed, link=LinkProfile(loss=loss, reorder=0.2, delay=0.005))
    nodes = {name: member_replica(team, name, i) for i, name in enumerate(ORDER)}
    honest = [nodes[name] for name in HONEST]
    history = History()
    for replica in nodes.values():
        net.add(replica)
        value = certificate_value(team.credentials[replica.node_id].certificate)
        history.put(replica, o.TEAM, certificate_key(replica.node_id), value, net.now)
    net.run_for(2.0)
    revocation: Revocation | None = None

    def publish_at(replica: Replica) -> None:
        assert revocation is not None
        value = revocation_value(revocation)
        # with the empty context, as `wmds team publish` writes it: a revocation that
        # supersedes another is refused (it could hide a tighter cut)
        nothing = Read(o.TEAM, revocation_key(REVOKED), None, frozenset())
        history.put(replica, o.TEAM, revocation_key(REVOKED), value, net.now, nothing)
        net.kick(replica.node_id)

    for action in [*steps, ("revoke", 0.5)]:  # revoked at the end if not before
        kind = action[0]
        if kind == "write":
            writer, index, n = action[1], action[2], action[3]
            topic, key = WRITES[writer][index % len(WRITES[writer])]
            try:
                history.put(nodes[writer], topic, key, value_for(writer, topic, n), net.now)
            except UnauthorizedError:  # the analyst's own node, once it knows it is revoked
                assert writer == REVOKED and nodes[writer].config.policy.revoked(REVOKED)
                continue
            net.kick(writer)
        elif kind == "advance":
            net.run_for(action[1])
        elif kind == "partition":
            groups: dict[int, list[str]] = {}
            for name, group in zip(ORDER, action[1], strict=True):
                groups.setdefault(group, []).append(name)
            net.partition(list(groups.values()))
        elif kind == "heal":
            net.heal()
        elif kind == "revoke" and revocation is None:
            # The cut keeps a random share of what the analyst wrote (its highest counter).
            last = max(nodes[REVOKED].store(t).counter for t in TOPICS)
            revocation = revoke(team, {REVOKED: int(action[1] * last)})
            publish_at(nodes["commander"])
        elif kind == "republish" and revocation is not None:
            publish_at(nodes["op1"])  # relayed again by another member: learned once
    # What every node refuses: judged by a policy that knows every certificate and the cut.
    judge = team.policy()
    for record in (r for versions in history.versions.values() for r in versions):
        judge.learn(record)
    refused = {
        (record.topic, record.dot)
        for versions in history.versions.values()
        for record in versions
        if judge.judge(record).verdict is Verdict.REJECT
    }
    net.heal()
    ok = net.run_until_true(
        lambda: digests_agree(honest) and not divergence(honest, history, refused), timeout=120.0
    )
    assert ok, "\n".join(divergence(honest, history, refused)[:10]) or "knowledge digests differ"
    for replica in honest:  # no honest node holds a record the revocation refuses
        for topic in replica.topics:
            held_dots = {(topic, r.dot) for r in replica.store(topic).records()}
            assert not held_dots & refused, held_dots & refused
