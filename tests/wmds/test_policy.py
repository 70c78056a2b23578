"""The record policy seam of the core (wmds.core.policy): verdicts applied before storing,
held records judged again when the policy learns, local writes signed. A fake policy stands
in for the team's certificates: a writer is known once its "certificate" record (topic
``team``, key ``/members/<id>/cert``) has been taken in, and a signature is a keyed hash."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import pytest

from wmds.core import Dot, Record, Replica, ReplicaConfig, UnauthorizedError, VersionVector
from wmds.core.codec import encode_end, encode_records, signing_bytes
from wmds.core.messages import End
from wmds.core.policy import ACCEPTED, HeldRecords, Judgement, Verdict
from wmds.testing import LinkProfile, SimNetwork

TEAM, OBJECTS = "team", "objects"
ADDRESSES: dict[str, int] = {}


def fake_sign(secret: str, payload: bytes) -> bytes:
    return hashlib.sha512(secret.encode() + payload).digest()


class FakePolicy:
    """Writers are known from `/members/<id>/cert` records whose value names their secret."""

    def __init__(self) -> None:
        self.secrets: dict[str, str] = {}
        self.judged = 0

    def judge(self, record: Record) -> Judgement:
        self.judged += 1
        writer = record.dot.node
        if record.topic == TEAM and record.key == f"/members/{writer}/cert":
            secret = (record.value or {}).get("secret", "")
        elif writer in self.secrets:
            secret = self.secrets[writer]
        else:
            return Judgement(Verdict.HOLD, "unknown_writer")
        if record.signature is None:
            return Judgement(Verdict.REJECT, "unsigned")
        if record.signature != fake_sign(secret, signing_bytes(record)):
            return Judgement(Verdict.REJECT, "bad_signature")
        return ACCEPTED

    def refuse_write(self, topic: str, key: str, value: object) -> str | None:
        return "read-only key" if key == "/read-only" else None

    def learn(self, record: Record) -> bool:
        if record.topic == TEAM and record.value is not None and record.key.endswith("/cert"):
            writer = record.key.split("/")[2]
            if writer not in self.secrets:
                self.secrets[writer] = record.value["secret"]
                return True
        return False


def replica(node: str, policy: FakePolicy | None = None, secret: str | None = None) -> Replica:
    signer = None if secret is None else (lambda payload: fake_sign(secret, payload))
    return Replica(
        ReplicaConfig(
            node_id=node,
            address=(f"10.0.0.{ADDRESSES.setdefault(node, len(ADDRESSES) + 1)}", 47070),
            topics=frozenset({TEAM, OBJECTS}),
            policy=policy,
            signer=signer,
        )
    )


def signed(record: Record, secret: str) -> Record:
    return replace(record, signature=fake_sign(secret, signing_bytes(record)))


def deliver(to: Replica, *records: Record, sender: str = "relay", req_id: int = 0) -> None:
    by_topic: dict[str, list[Record]] = {}
    for record in records:
        by_topic.setdefault(record.topic, []).append(record)
    for topic, batch in by_topic.items():
        for data in encode_records(sender, topic, req_id, 0, batch, 60000):
            to.receive_datagram(data, ("10.9.9.9", 1), 0.0)


def cert(node: str, secret: str) -> Record:
    record = Record(
        TEAM, f"/members/{node}/cert", {"secret": secret}, Dot(node, 1), VersionVector()
    )
    return signed(record, secret)


def obj(node: str, counter: int, value: dict | None = None) -> Record:
    return Record(OBJECTS, "/o/1", value or {"by": node}, Dot(node, counter), VersionVector())


def events(r: Replica) -> list[object]:
    out = []
    while (event := r.next_event()) is not None:
        out.append(event)
    return out


def test_local_writes_are_signed_and_the_signature_travels() -> None:
    a = replica("alpha", secret="s-alpha")
    record = a.put(OBJECTS, "/o/1", {"x": 1}, 0.0)
    assert record.signature == fake_sign("s-alpha", signing_bytes(record))
    assert a.get(OBJECTS, "/o/1").winner.signature == record.signature  # type: ignore[union-attr]
    b = replica("bravo")
    deliver(b, record)
    assert b.get(OBJECTS, "/o/1").winner == record  # type: ignore[union-attr]


def test_unsigned_and_forged_records_are_rejected_counted_and_not_learned() -> None:
    policy = FakePolicy()
    b = replica("bravo", policy)
    deliver(b, cert("alpha", "s-alpha"))
    good = signed(obj("alpha", 2), "s-alpha")
    unsigned = obj("alpha", 3, {"forged": True})
    forged = replace(signed(obj("alpha", 4), "s-alpha"), value={"altered": True})
    deliver(b, good, unsigned, forged, sender="mallory")
    entry = b.get(OBJECTS, "/o/1")
    assert entry is not None and [v.dot for v in entry.versions] == [good.dot]
    assert b.stats.rejected == {"unsigned": 1, "bad_signature": 1}
    assert b.stats.rejected_from[("mallory", "bad_signature")] == 1
    knowledge = b.store(OBJECTS).knowledge
    assert good.dot in knowledge and unsigned.dot not in knowledge and forged.dot not in knowledge


def test_a_record_whose_writer_is_not_known_yet_is_held_until_its_certificate() -> None:
    policy = FakePolicy()
    b = replica("bravo", policy)
    early = signed(obj("alpha", 2), "s-alpha")
    deliver(b, early)
    assert b.get(OBJECTS, "/o/1") is None and b.stats.held == {"unknown_writer": 1}
    assert early.dot not in b.store(OBJECTS).knowledge
    events(b)
    deliver(b, cert("alpha", "s-alpha"))  # the certificate arrives: the held record is taken in
    entry = b.get(OBJECTS, "/o/1")
    assert entry is not None and entry.winner == early
    changed = [e for e in events(b) if getattr(e, "topic", None) == OBJECTS]
    assert len(changed) == 1 and changed[0].key == "/o/1"  # type: ignore[attr-defined]
    assert early.dot in b.store(OBJECTS).knowledge


def test_the_order_of_arrival_does_not_change_the_outcome() -> None:
    records = [
        cert("alpha", "s-alpha"),
        signed(obj("alpha", 2), "s-alpha"),
        signed(obj("alpha", 3, {"v": 3}), "s-alpha"),
        cert("carol", "s-carol"),
        signed(obj("carol", 2, {"c": 1}), "s-carol"),
        replace(signed(obj("carol", 3), "s-carol"), signature=b"\x00" * 64),
    ]
    outcomes = set()
    for order in (records, list(reversed(records)), records[1:] + records[:1]):
        b = replica("bravo", FakePolicy())
        for record in order:
            deliver(b, record)
        held = {r.dot for topic in (TEAM, OBJECTS) for r in b.store(topic).records()}
        outcomes.add((frozenset(held), b.stats.rejected["bad_signature"]))
    assert len(outcomes) == 1


def test_a_catch_up_answer_does_not_teach_the_dot_of_a_record_still_held() -> None:
    policy = FakePolicy()
    b = replica("bravo", policy)
    early = signed(obj("alpha", 2), "s-alpha")
    deliver(b, early)
    knowledge = b.store(OBJECTS).knowledge.copy()
    knowledge.add(early.dot)
    b.handle_timer(0.0)
    b._schedule_request(OBJECTS, "alpha", ("10.0.0.5", 1), 0.0)  # a request to alpha
    b.handle_timer(0.0)
    b.datagrams_to_send(0.0)
    pending = b._outstanding[OBJECTS]
    end = End("alpha", OBJECTS, pending.req_id, 0, knowledge)
    b.receive_datagram(encode_end(end), ("10.0.0.5", 1), 0.1)
    assert early.dot not in b.store(OBJECTS).knowledge  # so the next catch-up brings it again


def test_held_records_are_bounded() -> None:
    held = HeldRecords(max_records=3, max_bytes=100)
    for counter in range(1, 6):
        held.add(obj("alpha", counter), 10)
    assert len(held) == 3 and held.evicted == 2
    held.add(obj("alpha", 9), 95)
    assert len(held) == 1 and held.evicted == 5
    assert [r.dot for r in held.take()] == [Dot("alpha", 9)] and len(held) == 0


def test_signed_team_converges_in_the_simulator_and_a_forger_gets_nowhere() -> None:
    """Three members sign; a fourth node holds a copied certificate but not the secret: its
    records are rejected everywhere, the members' writes converge."""
    net = SimNetwork(seed=4, link=LinkProfile(loss=0.1, delay=0.005))
    members = {"alpha": "s-alpha", "bravo": "s-bravo", "carol": "s-carol"}
    replicas = [replica(n, FakePolicy(), secret) for n, secret in members.items()]
    mallory = replica("mallory", FakePolicy(), secret="wrong")
    for r in [*replicas, mallory]:
        net.add(r)
    for r, (name, secret) in zip(replicas, members.items(), strict=True):
        r.put(TEAM, f"/members/{name}/cert", {"secret": secret}, net.now)
    mallory.put(TEAM, "/members/mallory/cert", {"secret": "claimed"}, net.now)
    net.run_for(3.0)
    for i, r in enumerate(replicas):
        r.put(OBJECTS, f"/o/{i}", {"by": r.node_id}, net.now)
    mallory.put(OBJECTS, "/o/0", {"by": "mallory"}, net.now)
    net.kick()
    net.run_for(10.0)
    for r in replicas:
        keys = r.keys(OBJECTS)
        assert keys == ["/o/0", "/o/1", "/o/2"]
        assert all(v.dot.node != "mallory" for k in keys for v in r.get(OBJECTS, k).versions)  # type: ignore[union-attr]
        assert r.stats.rejected["bad_signature"] >= 1


def test_a_write_the_policy_refuses_is_not_made() -> None:
    a = replica("alpha", FakePolicy(), secret="s-alpha")
    with pytest.raises(UnauthorizedError, match="read-only key"):
        a.put(OBJECTS, "/read-only", {"x": 1}, 0.0)
    with pytest.raises(UnauthorizedError):
        a.delete(OBJECTS, "/read-only", 0.0, VersionVector())
    with pytest.raises(UnauthorizedError):
        a.put_many(OBJECTS, [("/fine", {"x": 1}), ("/read-only", {"x": 2})], 0.0)
    assert a.keys(OBJECTS) == [] and a.store(OBJECTS).counter == 0
