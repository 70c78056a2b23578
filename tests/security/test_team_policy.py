"""`TeamPolicy` with the ontology's rules (wmds.services.rules), on real Ed25519 credentials:
unit verdicts, and teams in the simulator with a malicious member that holds a valid operator
credential. Honest nodes must never hold a record the rules or the signatures forbid, whatever
the loss, reordering and partitions, and honest writes still converge."""

from __future__ import annotations

from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.wmds.strategies import fewer_examples
from wmds.core import Dot, Record, Replica, ReplicaConfig, UnauthorizedError, VersionVector
from wmds.core.codec import signing_bytes
from wmds.core.policy import Verdict
from wmds.security.authority import Credential, certificate_key, certificate_value
from wmds.security.team_policy import TeamPolicy
from wmds.services import ontology as o
from wmds.testing import History, LinkProfile, SimNetwork, digests_agree, mismatches
from wmds.testing.team import (
    HONEST,
    TEAM_MEMBERS,
    Team,
    allowed_write,
    make_team,
    rogue_attack,
    team_replica,
)


def signed(record: Record, credential: Credential) -> Record:
    return replace(record, signature=credential.sign(signing_bytes(record)))


def rec(topic: str, key: str, value: dict | None, node: str, counter: int = 2) -> Record:
    return Record(topic, key, value, Dot(node, counter), VersionVector())


def cert_record(team: Team, name: str) -> Record:
    credential = team.credentials[name]
    record = rec(o.TEAM, certificate_key(name), certificate_value(credential.certificate), name, 1)
    return signed(record, credential)


# -- verdicts ----------------------------------------------------------------------------------


def test_verdicts_on_signatures_certificates_and_rules() -> None:
    team = make_team(TEAM_MEMBERS)
    policy = team.policy("analyst")
    commander, op1 = team.credentials["commander"], team.credentials["op1"]
    start = rec(o.OPERATION, o.STATE_KEY, {"running": True, "changed_by": "commander"}, "op1")
    # The operator's certificate is not held yet: held, not refused.
    assert policy.judge(signed(start, op1)).reason == "unknown_writer"
    assert policy.learn(cert_record(team, "op1")) and policy.learn(cert_record(team, "commander"))
    assert policy.judge(cert_record(team, "op1")).verdict is Verdict.ACCEPT
    # An operator may not start the operation, whatever the value says of who changed it.
    assert policy.judge(signed(start, op1)).reason == "unauthorized"
    by_commander = rec(o.OPERATION, o.STATE_KEY, {"running": True, "changed_by": "c"}, "commander")
    assert policy.judge(signed(by_commander, commander)).verdict is Verdict.ACCEPT
    # Signed by someone else than the origin's member, altered, unsigned.
    assert policy.judge(signed(by_commander, op1)).reason == "bad_signature"
    altered = replace(signed(by_commander, commander), value={"running": False, "changed_by": "c"})
    assert policy.judge(altered).reason == "bad_signature"
    assert policy.judge(by_commander).reason == "unsigned"
    # An operator commands its own robot only; the robot acks its own commands.
    command = {"id": "c1", "kind": "stop", "issued_by": "op1"}
    assert (
        policy.judge(signed(rec(o.COMMANDS, o.command_key("mapper"), command, "op1"), op1)).verdict
        is Verdict.ACCEPT
    )
    assert (
        policy.judge(signed(rec(o.COMMANDS, o.command_key("surveyor"), command, "op1"), op1)).reason
        == "unauthorized"
    )
    # Own keys: an operator writes its own alert and location, not the commander's.
    alert = {"active": True, "reason": "stuck", "set_by": "op1"}
    assert (
        policy.judge(signed(rec(o.ALERTS, o.alert_key("op1"), alert, "op1"), op1)).verdict
        is Verdict.ACCEPT
    )
    assert (
        policy.judge(signed(rec(o.ALERTS, o.alert_key("commander"), alert, "op1"), op1)).reason
        == "unauthorized"
    )
    # The commander clears others' alerts, but does not raise them.
    cleared = {"active": False, "reason": "", "set_by": "commander"}
    assert (
        policy.judge(
            signed(rec(o.ALERTS, o.alert_key("op1"), cleared, "commander"), commander)
        ).verdict
        is Verdict.ACCEPT
    )
    assert (
        policy.judge(
            signed(rec(o.ALERTS, o.alert_key("op1"), alert, "commander"), commander)
        ).reason
        == "unauthorized"
    )
    # Topics outside the ontology are open to every member.
    free = signed(rec("notes", "/any/thing", {"x": 1}, "op1"), op1)
    assert policy.judge(free).verdict is Verdict.ACCEPT


def test_a_certificate_must_be_its_members_and_the_authoritys() -> None:
    team = make_team(TEAM_MEMBERS)
    other = make_team({"op1": ("operator", "mapper")})
    policy = team.policy()
    foreign = cert_record(other, "op1")  # a certificate of another team's authority
    assert policy.judge(foreign).reason == "bad_certificate" and not policy.learn(foreign)
    # op1 publishing the commander's (valid) certificate: not its own to publish.
    theirs = signed(
        rec(o.TEAM, certificate_key("commander"),
            certificate_value(team.credentials["commander"].certificate), "op1", 3),
        team.credentials["op1"],
    )  # fmt: skip
    assert policy.judge(theirs).reason == "unauthorized"


def test_a_revocation_supersedes_nothing_and_a_revoked_member_is_told_so() -> None:
    from wmds.security.authority import revocation_key, revocation_value

    team = make_team(TEAM_MEMBERS)
    policy = team.policy("op1")  # knows its own certificate
    assert policy.learn(cert_record(team, "commander"))
    revocation = team.authority.revoke("op1", {"op1": 0}, serial=1, issued_ms=2)
    value = revocation_value(revocation)
    plain = signed(
        rec(o.TEAM, revocation_key("op1"), value, "commander", 5), team.credentials["commander"]
    )
    assert policy.judge(plain).verdict is Verdict.ACCEPT
    # relayed with a context: it would hide the revocations it covers from late nodes
    covering = signed(
        replace(plain, dot=Dot("commander", 6), context=VersionVector({"commander": 5})),
        team.credentials["commander"],
    )
    assert policy.judge(covering).reason == "unauthorized"
    assert policy.refuse_write(o.POSITIONS, "/nodes/op1/location", {"x": 0.0}) is None
    assert policy.learn(plain) and policy.revoked("op1")
    why = policy.refuse_write(o.POSITIONS, "/nodes/op1/location", {"x": 0.0})
    assert why is not None and "is revoked" in why


def test_refuse_write_says_why_before_anything_is_written() -> None:
    team = make_team(TEAM_MEMBERS)
    replica = Replica(
        ReplicaConfig(
            node_id="op1",
            address=("10.0.0.2", 1),
            subscribe_all=True,
            policy=team.policy("op1"),
            signer=team.credentials["op1"].sign,
        )
    )
    with pytest.raises(UnauthorizedError, match="only the commander writes the operation state"):
        replica.put(o.OPERATION, o.STATE_KEY, {"running": True, "changed_by": "op1"}, 0.0)
    with pytest.raises(UnauthorizedError, match="only commander writes its own location"):
        replica.put(o.POSITIONS, o.location_key("commander"), {"x": 1}, 0.0)
    record = replica.put(o.ALERTS, o.alert_key("op1"), {"active": True, "set_by": "op1"}, 0.0)
    assert record.signature is not None
    assert TeamPolicy(team.authority.public_key).refuse_write(o.POIS, "/pois/x", {}) is not None


# -- a malicious member in the simulator -------------------------------------------------------

attack = st.one_of(
    st.tuples(st.just("commander_only"), st.sampled_from([o.STATE_KEY, o.COMMAND_KEY])),
    st.tuples(st.just("others_own"), st.sampled_from(["commander", "mapper", "analyst"])),
    st.tuples(st.just("altered_copy")),
    st.tuples(st.just("bad_signature")),
    st.tuples(st.just("foreign_robot")),
)
honest_op = st.tuples(st.just("honest"), st.integers(0, 3), st.integers(0, 99))
step = st.one_of(
    attack,
    honest_op,
    honest_op,
    st.tuples(st.just("advance"), st.sampled_from([0.01, 0.2, 1.0])),
    st.tuples(st.just("partition"), st.lists(st.integers(0, 1), min_size=5, max_size=5)),
    st.tuples(st.just("heal")),
)


@fewer_examples()
@given(
    steps=st.lists(step, min_size=3, max_size=30),
    loss=st.floats(0.0, 0.3),
    seed=st.integers(0, 2**32),
)
def test_a_malicious_operator_never_gets_a_forbidden_record_held(
    steps: list[tuple], loss: float, seed: int
) -> None:
    team = make_team({**TEAM_MEMBERS, "rogue": ("operator", "mapper")})
    net = SimNetwork(seed=seed, link=LinkProfile(loss=loss, reorder=0.2, delay=0.005))
    honest = [team_replica(team, name, i) for i, name in enumerate(HONEST)]
    rogue = team_replica(team, "rogue", 9, check_own=False)
    history = History()
    for replica in [*honest, rogue]:
        net.add(replica)
        name = replica.node_id
        value = certificate_value(team.credentials[name].certificate)
        history.put(replica, o.TEAM, certificate_key(name), value, net.now)
    forbidden: set[tuple[str, Dot]] = set()  # (topic, dot): dots are per topic
    net.run_for(2.0)
    for action in steps:
        kind = action[0]
        if kind == "honest":
            replica = honest[action[1]]
            history.put(replica, *allowed_write(replica.node_id, action[2]), net.now)
            net.kick(replica.node_id)
        elif kind == "advance":
            net.run_for(action[1])
        elif kind == "partition":
            groups: dict[int, list[str]] = {}
            for replica, group in zip([*honest, rogue], action[1], strict=True):
                groups.setdefault(group, []).append(replica.node_id)
            net.partition(list(groups.values()))
        elif kind == "heal":
            net.heal()
        else:
            forbidden |= rogue_attack(rogue, honest, action, history, net.now)
            net.kick(rogue.node_id)
    net.heal()
    ok = net.run_until_true(
        lambda: digests_agree(honest) and not mismatches(honest, history), timeout=120.0
    )
    # Honest writes converge, and no honest node holds a record the rogue may not write.
    assert ok, "\n".join(mismatches(honest, history)[:10]) or "knowledge digests differ"
    for replica in honest:
        for topic in replica.topics:
            held = {(topic, r.dot) for r in replica.store(topic).records()}
            assert not held & forbidden, held & forbidden
