"""A team with an authority in the simulator, and a malicious member: shared by the security
property tests (tests/security/test_team_policy.py) and `bench/bench_sim.py`.

`make_team` issues real Ed25519 credentials; `team_replica` builds a member's replica with the
team's `TeamPolicy` (the ontology's rules) and its signer; `check_own=False` makes the rogue, a
member holding a valid credential that skips its own check and signs whatever it is told.
`rogue_attack` makes one of its attacks and returns the (topic, dot) of every record it made
that no honest node may hold.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from wmds.core import Dot, Record, Replica, ReplicaConfig, VersionVector
from wmds.core.config import TEAM_WINNER_ONLY
from wmds.security.authority import Credential, TeamAuthority, public_key_of
from wmds.security.team_policy import TeamPolicy
from wmds.services import ontology as o
from wmds.services.rules import team_rules
from wmds.testing.oracle import History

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
HONEST = ("commander", "op1", "mapper", "analyst")
TOPICS = frozenset({o.TEAM, o.OPERATION, o.ALERTS, o.POSITIONS, o.POIS, o.COMMANDS, o.OBJECTS})


def team_replica(
    team: Team, name: str, index: int, *, check_own: bool = True, signed: bool = True
) -> Replica:
    """A member's replica; `check_own` False makes the rogue: it skips its own check and signs
    whatever it is told (its certificate is a valid operator's). `signed` False: the same
    replica without policy nor signer (the team-key-only mode), for a baseline."""
    policy = team.policy(name)
    if not check_own:
        policy.refuse_write = lambda topic, key, value: None  # type: ignore[method-assign]
    return Replica(
        ReplicaConfig(
            node_id=name,
            address=(f"10.0.1.{index}", 47070),
            topics=TOPICS,
            winner_only=TEAM_WINNER_ONLY & TOPICS,
            policy=policy if signed else None,
            signer=team.credentials[name].sign if signed else None,
        )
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


ATTACKS = (
    ("commander_only", o.STATE_KEY),
    ("commander_only", o.COMMAND_KEY),
    ("others_own", "commander"),
    ("others_own", "mapper"),
    ("others_own", "analyst"),
    ("altered_copy",),
    ("bad_signature",),
    ("foreign_robot",),
)
"""Every attack `rogue_attack` knows, each with every argument it takes."""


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
