"""`TeamPolicy` with the ontology's rules (wmds.services.rules), on real Ed25519 credentials:
unit verdicts, and teams in the simulator with a malicious member that holds a valid operator
credential. Honest nodes must never hold a record the rules or the signatures forbid, whatever
the loss, reordering and partitions, and honest writes still converge."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from hypothesis import given
from hypothesis import strategies as st

from tests.wmds.strategies import fewer_examples
from wmds.core import Dot, Record, Replica, ReplicaConfig, UnauthorizedError, VersionVector
from wmds.core.codec import signing_bytes
from wmds.core.config import TEAM_WINNER_ONLY
from wmds.core.policy import Verdict
from wmds.security.authority import (
    Credential,
    TeamAuthority,
    certificate_key,
    certificate_value,
    public_key_of,
)
from wmds.security.team_policy import TeamPolicy
from wmds.services import ontology as o
from wmds.services.rules import team_rules
from wmds.testing import History, LinkProfile, SimNetwork, digests_agree, mismatches

SERIALS = itertools.count(1)


@dataclass
class Team:
    authority: TeamAuthority
    credentials: dict[str, Credential]

    def policy(self, name: str | None = None) -> TeamPolicy:
        me = self.credentials[name] if name is not None else None
        return TeamPolicy(self.authority.public_key, rules=team_rules, me=me)


def make_team(members: dict[str, tuple[str, str]]) -> Team:
    """members: name -> (role, robot name or "")."""
    authority = TeamAuthority.generate()
    credentials: dict[str, Credential] = {}
    for name, (role, robot) in members.items():
        key = Ed25519PrivateKey.generate()
        certificate = authority.issue(
            name, name, role, public_key_of(key), robot=robot, serial=next(SERIALS), issued_ms=1
        )
        credentials[name] = Credential(key, certificate, authority.public_key)
    return Team(authority, credentials)


TEAM_MEMBERS = {
    "commander": ("commander", ""),
    "op1": ("operator", "mapper"),
    "mapper": ("robot", ""),
    "analyst": ("analyst", ""),
}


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

HONEST = ("commander", "op1", "mapper", "analyst")
TOPICS = frozenset({o.TEAM, o.OPERATION, o.ALERTS, o.POSITIONS, o.POIS, o.COMMANDS, o.OBJECTS})


def team_replica(team: Team, name: str, index: int, *, check_own: bool = True) -> Replica:
    """A member's replica; `check_own` False makes the rogue: it skips its own check and signs
    whatever it is told (its certificate is a valid operator's)."""
    policy = team.policy(name)
    if not check_own:
        policy.refuse_write = lambda topic, key, value: None  # type: ignore[method-assign]
    return Replica(
        ReplicaConfig(
            node_id=name,
            address=(f"10.0.1.{index}", 47070),
            topics=TOPICS,
            winner_only=TEAM_WINNER_ONLY & TOPICS,
            policy=policy,
            signer=team.credentials[name].sign,
        )
    )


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


def allowed_write(name: str, n: int) -> tuple[str, str, dict]:
    """A write the rules allow `name`, at a key of its role."""
    return {
        "commander": (o.OPERATION, o.STATE_KEY, {"running": n % 2 == 0, "changed_by": name}),
        "op1": (o.COMMANDS, o.command_key("mapper"), {"id": f"c{n}", "kind": "stop"}),
        "mapper": (o.POSITIONS, o.location_key("mapper"), {"x": float(n), "y": 0.0}),
        "analyst": (o.OBJECTS, f"/objects/o{n % 3}", {"title": f"t{n}"}),
        "rogue": (o.POSITIONS, o.location_key("rogue"), {"x": float(n), "y": 1.0}),
    }[name]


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


def rogue_attack(
    rogue: Replica, honest: list[Replica], action: tuple, history: History, now: float
) -> set[tuple[str, Dot]]:
    """The rogue's attack; the dots of the records it made that no honest node may hold."""
    kind = action[0]
    if kind == "commander_only":
        value = (
            {"running": True, "changed_by": "commander"}
            if action[1] == o.STATE_KEY
            else {"holder": "commander", "holder_name": "commander"}
        )
        return {(o.OPERATION, rogue.put(o.OPERATION, action[1], value, now).dot)}
    if kind == "others_own":
        key = o.location_key(action[1])
        return {(o.POSITIONS, rogue.put(o.POSITIONS, key, {"x": 9.9, "y": 9.9}, now).dot)}
    if kind == "foreign_robot":
        key = o.command_key("surveyor")
        return {(o.COMMANDS, rogue.put(o.COMMANDS, key, {"id": "x", "kind": "stop"}, now).dot)}
    # A record under an honest member's origin with its value altered (the signature copied),
    # or one of its own with a broken signature: put straight into its store, so that it
    # relays them like any record it holds (and claims their dots in its knowledge).
    if kind == "altered_copy":
        records = (r for h in honest for r in h.store(o.POSITIONS).records())
        source = next((r for r in records if r.dot.node != "rogue"), None)
        if source is None:
            return set()
        # A dot of the honest origin far above any it uses, so that no honest write has it.
        dot = Dot(source.dot.node, source.dot.counter + 10_000)
        record = replace(source, value={"x": -1.0, "y": -1.0}, dot=dot)
    else:
        history.put(rogue, *allowed_write("rogue", 1), now)  # allowed: kept everywhere
        store = rogue.store(o.ALERTS)
        record = Record(
            o.ALERTS, o.alert_key("rogue"), {"active": True, "set_by": "rogue"},
            Dot("rogue", store.counter + 5), VersionVector(), bytes(64),
        )  # fmt: skip
    rogue.store(record.topic).apply(record)
    return {(record.topic, record.dot)}
