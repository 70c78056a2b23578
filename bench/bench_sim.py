"""Replication benchmark in the simulator; prints one JSON object as its last line.

Scenarios:
- convergence: N nodes split in two halves that write apart (objects with siblings and
  winner-only positions), then heal; virtual seconds until every node holds exactly the
  oracle's state, and the idle bandwidth once quiet;
- catch-up size: bytes on the wire for a peer to catch up 10 changed keys out of 1000
  (100-byte values), and all 1000 keys, against pycrdt (Yjs) updates for the same change
  measured in the same run;
- signed records (issue 13): a team with an authority (real Ed25519 credentials, the
  ontology's rules) runs the same workload once signed (every replica with its member's
  signer and `TeamPolicy`) and once unsigned (no signer, no policy): the wire bytes signing
  adds per record on the wire; and a run with a malicious member holding a valid operator
  credential (`wmds.testing.team`): the forged and unauthorized records honest nodes hold at
  the end.

Usage: python bench/bench_sim.py [--quick] [--seed N]
"""

from __future__ import annotations

import argparse
import json
import random
import string
import sys
import time
from typing import Any

from wmds.core import Replica, ReplicaConfig
from wmds.core.codec import decode, peek_type
from wmds.core.messages import Address
from wmds.security.authority import certificate_key, certificate_value
from wmds.services import ontology as o
from wmds.testing import History, LinkProfile, SimNetwork, digests_agree, mismatches
from wmds.testing.team import (
    ATTACKS,
    HONEST,
    TEAM_MEMBERS,
    Team,
    allowed_write,
    rogue_attack,
    team_replica,
)
from wmds.testing.team import make_team as make_signed_team

OBJECTS, POSITIONS = "objects", "positions"
CATCHUP_TYPES = ("request", "records", "end", "fragment", "nack")
GOALS = {
    "delta_ratio": 1.1,
    "full_ratio": 1.05,
    "signed_bytes_per_record_overhead": 80,
    "forged_accepted": 0,
}


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def make_team(size: int, seed: int) -> tuple[SimNetwork, list[Replica]]:
    link = LinkProfile(loss=0.02, delay=0.005, jitter=0.005)
    net = SimNetwork(seed=seed, link=link)
    replicas = []
    for i in range(size):
        config = ReplicaConfig(
            node_id=f"n{i}",
            address=(f"10.{i // 250}.{i % 250}.1", 47070),
            topics=frozenset({OBJECTS, POSITIONS}),
            winner_only=frozenset({POSITIONS}),
        )
        replica = Replica(config)
        replicas.append(replica)
        net.add(replica)
    return net, replicas


def convergence(size: int, seed: int, idle_seconds: float) -> dict[str, Any]:
    started = time.perf_counter()
    net, replicas = make_team(size, seed)
    history = History()
    net.run_for(5.0)  # discovery
    half = [r.node_id for r in replicas[: size // 2]]
    net.partition([half])
    rng = random.Random(seed)
    for step in range(3):
        for replica in replicas:
            history.put(
                replica,
                POSITIONS,
                f"/nodes/{replica.node_id}/location",
                {"x": rng.random(), "y": rng.random(), "step": step},
                net.now,
            )
            key = f"/objects/{rng.randrange(max(4, size // 2))}"
            history.put(replica, OBJECTS, key, {"notes": f"{replica.node_id} {step}"}, net.now)
        net.kick()
        net.run_for(2.0)
    net.heal()
    healed = net.now
    ok = net.run_until_true(lambda: digests_agree(replicas), timeout=300.0, check_every=0.25)
    seconds = net.now - healed
    problems = mismatches(replicas, history)
    converged = ok and not problems
    net.run_for(10.0)  # let pending timers and answers drain
    net.reset_stats()
    net.run_for(idle_seconds)
    idle = net.stats.sent_bytes / size / idle_seconds
    idle_by_type = {
        kind: round(sent / size / idle_seconds, 2)
        for kind, sent in sorted(net.stats.sent_bytes_by_type.items())
    }
    wall = time.perf_counter() - started
    log(
        f"nodes={size}: converged={converged} in {seconds:.2f} virtual s, idle {idle:.1f} B/s"
        f" per node, {wall:.1f} s wall"
    )
    return {
        "converged": converged,
        "seconds": round(seconds, 3),
        "idle": round(idle, 2),
        "idle_by_type": idle_by_type,
        "wall_seconds": round(wall, 2),
        "problems": problems[:5],
    }


def random_value(rng: random.Random) -> dict[str, str]:
    """A JSON object holding 100 bytes of text (the same objects go to pycrdt)."""
    return {"v": "".join(rng.choice(string.ascii_letters) for _ in range(100))}


def catchup_bytes(keys: list[str], before: dict, after: dict, seed: int) -> dict[str, int]:
    """Bytes on the wire for B to catch up from A: B holds `before`, A holds `before` then
    `after` (written while B was away). Beacons are left out: they are sent anyway."""
    net = SimNetwork(seed=seed, link=LinkProfile(delay=0.001))
    a = Replica(ReplicaConfig(node_id="a", address=("10.0.0.1", 47070), topics=frozenset({"t"})))
    b = Replica(ReplicaConfig(node_id="b", address=("10.0.0.2", 47070), topics=frozenset({"t"})))
    net.add(a)
    net.add(b)
    for key in keys:
        if key in before:
            a.put("t", key, before[key], net.now)
    net.run_for(3.0)
    net.partition([["a"], ["b"]])
    for key, value in after.items():
        a.put("t", key, value, net.now)
    net.run_for(3.0)
    net.reset_stats()
    net.heal()
    ok = net.run_until_true(lambda: a.store("t").knowledge == b.store("t").knowledge, timeout=60.0)
    net.run_for(1.0)
    if not ok or len(b.keys("t")) != len(keys):
        raise SystemExit("catch-up scenario did not converge")
    by_type = net.stats.sent_bytes_by_type
    out = {kind: by_type.get(kind, 0) for kind in CATCHUP_TYPES}
    out["total"] = sum(out.values())
    return out


def pycrdt_bytes(keys: list[str], before: dict, after: dict) -> tuple[int, int]:
    """(delta update size, full update size) of pycrdt for the same change."""
    import pycrdt

    doc = pycrdt.Doc()
    shared = doc.get("t", type=pycrdt.Map)
    with doc.transaction():
        for key in keys:
            if key in before:
                shared[key] = before[key]
    state = doc.get_state()
    with doc.transaction():
        for key, value in after.items():
            shared[key] = value
    return len(doc.get_update(state)), len(doc.get_update())


# -- signed records (issue 13) -------------------------------------------------------------


class Counted:
    """A replica as the simulator sees it, counting the records in the datagrams it sends."""

    def __init__(self, replica: Replica) -> None:
        self.replica = replica
        self.records = 0
        self.fragments = 0

    @property
    def node_id(self) -> str:
        return self.replica.node_id

    @property
    def address(self) -> Address:
        return self.replica.address

    def datagrams_to_send(self, now: float) -> list[tuple[bytes, Address | None]]:
        out = self.replica.datagrams_to_send(now)
        for data, _ in out:
            kind = peek_type(data)
            if kind == "records":
                self.records += len(decode(data, len(data)).records)  # type: ignore[union-attr]
            elif kind == "fragment":
                self.fragments += 1
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.replica, name)


def publish_certificates(team: Team, replicas: list[Replica], history: History, now: float) -> None:
    """Each member puts its certificate in `team` (unsigned in the baseline run, so that both
    runs hold the same topics and dots)."""
    for replica in replicas:
        name = replica.node_id
        value = certificate_value(team.credentials[name].certificate)
        history.put(replica, o.TEAM, certificate_key(name), value, now)


def team_workload(team: Team, signed: bool, seed: int, rounds: int, bursts: int) -> dict[str, Any]:
    """The honest team (commander, operator, robot, analyst) on a lossless link: `rounds` of
    one allowed write by every member 0.1 s apart (one record per datagram and origin), then
    `bursts` of 20 POIs by the commander and 20 objects by the analyst at once (many records
    per datagram). Bytes and records on the wire from the end of discovery until quiet."""
    net = SimNetwork(seed=seed, link=LinkProfile(delay=0.005))
    replicas = [team_replica(team, name, i, signed=signed) for i, name in enumerate(HONEST)]
    counted = [Counted(replica) for replica in replicas]
    history = History()
    for wrapper in counted:
        net.add(wrapper)
    publish_certificates(team, replicas, history, net.now)
    net.run_for(3.0)  # discovery: every certificate everywhere
    net.reset_stats()
    for wrapper in counted:
        wrapper.records = 0
    by_name = {replica.node_id: replica for replica in replicas}
    for n in range(rounds):
        for replica in replicas:
            history.put(replica, *allowed_write(replica.node_id, n), net.now)
        net.kick()
        net.run_for(0.1)
    for b in range(bursts):
        for i in range(20):
            poi = {"x": float(i), "y": float(b), "label": f"poi {b}.{i}", "designated_by": "c"}
            history.put(by_name["commander"], o.POIS, f"/pois/p{b}_{i}", poi, net.now)
            thing = {"title": f"object {b}.{i}", "notes": "seen by the mapper", "hazard": False}
            history.put(by_name["analyst"], o.OBJECTS, f"/objects/b{b}_{i}", thing, net.now)
        net.kick()
        net.run_for(0.5)
    net.run_for(3.0)  # quiet
    problems = mismatches(replicas, history)
    if not digests_agree(replicas) or problems:
        raise SystemExit(f"signed={signed} workload did not converge: {problems[:3]}")
    rejected = sum(sum(r.stats.rejected.values()) + sum(r.stats.held.values()) for r in replicas)
    if rejected:
        raise SystemExit(f"signed={signed} workload: {rejected} records rejected or held")
    return {
        "bytes": net.stats.sent_bytes,
        "bytes_by_type": dict(sorted(net.stats.sent_bytes_by_type.items())),
        "datagrams_by_type": dict(sorted(net.stats.sent_by_type.items())),
        "records_on_wire": sum(w.records for w in counted),
        "fragments": sum(w.fragments for w in counted),
    }


def signed_overhead(seed: int, rounds: int = 50, bursts: int = 5) -> dict[str, Any]:
    """The same workload signed and unsigned: (bytes signed - bytes unsigned) / records on
    the wire (every datagram sent in the window counts, beacons included)."""
    started = time.perf_counter()
    team = make_signed_team(TEAM_MEMBERS)
    signed = team_workload(team, True, seed, rounds, bursts)
    plain = team_workload(team, False, seed, rounds, bursts)
    if signed["records_on_wire"] != plain["records_on_wire"] or signed["fragments"]:
        raise SystemExit(f"signed and unsigned runs differ in records: {signed} {plain}")
    records = signed["records_on_wire"]
    overhead = (signed["bytes"] - plain["bytes"]) / records
    by_type = signed["bytes_by_type"]["records"] - plain["bytes_by_type"]["records"]
    records_only = by_type / records
    wall = time.perf_counter() - started
    log(
        f"signed records: {overhead:.1f} B per record over unsigned ({records} records on the"
        f" wire, {signed['bytes']} B against {plain['bytes']} B), {wall:.1f} s wall"
    )
    return {
        "bytes_per_record": round(overhead, 2),
        "records_datagrams_bytes_per_record": round(records_only, 2),
        "records_on_wire": records,
        "signed": signed,
        "unsigned": plain,
        "wall_seconds": round(wall, 2),
    }


def forged_run(seed: int, rounds: int) -> dict[str, Any]:
    """Four honest members and a rogue holding a valid operator credential that skips its own
    check, on lossy reordering links with partitions: every round each honest member makes
    an allowed write and the rogue makes every attack of `wmds.testing.team.ATTACKS`
    (commander-only keys, others' own keys, another operator's robot, altered copies of
    honest records, bad signatures); then the network heals. Counts the forbidden records
    held by honest nodes (each node's holding counts)."""
    started = time.perf_counter()
    team = make_signed_team({**TEAM_MEMBERS, "rogue": ("operator", "mapper")})
    link = LinkProfile(loss=0.05, reorder=0.2, delay=0.005, jitter=0.005)
    net = SimNetwork(seed=seed, link=link)
    honest = [team_replica(team, name, i) for i, name in enumerate(HONEST)]
    rogue = team_replica(team, "rogue", 9, check_own=False)
    everyone = [*honest, rogue]
    history = History()
    for replica in everyone:
        net.add(replica)
    publish_certificates(team, everyone, history, net.now)
    net.run_for(2.0)
    rng = random.Random(seed)
    forbidden: set[tuple[str, Any]] = set()  # (topic, dot): dots are per topic
    for n in range(rounds):
        for replica in honest:
            history.put(replica, *allowed_write(replica.node_id, n), net.now)
        for attack in ATTACKS:
            forbidden |= rogue_attack(rogue, honest, attack, history, net.now)
        net.kick()
        if n % 10 == 3:  # the rogue with some of the honest, the others apart
            ids = [replica.node_id for replica in everyone]
            rng.shuffle(ids)
            net.partition([ids[:2], ids[2:]])
        elif n % 10 == 7:
            net.heal()
        net.run_for(0.25)
    net.heal()
    healed = net.now
    ok = net.run_until_true(
        lambda: digests_agree(honest) and not mismatches(honest, history),
        timeout=120.0,
        check_every=0.25,
    )
    seconds = net.now - healed
    net.run_for(5.0)  # answers and relays in flight land too
    accepted = 0
    for replica in honest:
        for topic in replica.topics:
            held = {(topic, record.dot) for record in replica.store(topic).records()}
            accepted += len(held & forbidden)
    rejected: dict[str, int] = {}
    for replica in honest:
        for reason, count in replica.stats.rejected.items():
            rejected[reason] = rejected.get(reason, 0) + count
    wall = time.perf_counter() - started
    log(
        f"malicious member: {len(forbidden)} forged records, {accepted} held by honest nodes;"
        f" honest writes converged={ok} in {seconds:.2f} virtual s; {wall:.1f} s wall"
    )
    return {
        "forged_accepted": accepted,
        "forged_made": len(forbidden),
        "honest_converged": ok,
        "seconds_to_converge": round(seconds, 3),
        "rejected_by_reason": dict(sorted(rejected.items())),
        "wall_seconds": round(wall, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="sizes 10, 50, 200 (CI budget)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    sizes = [10, 50, 200] if args.quick else [10, 50, 200, 1000]
    idle_seconds = 30.0 if args.quick else 60.0

    runs = {size: convergence(size, args.seed, idle_seconds) for size in sizes}

    rng = random.Random(args.seed)
    keys = [f"/k/{i:04d}" for i in range(1000)]
    values = {key: random_value(rng) for key in keys}
    changed = {key: random_value(rng) for key in keys[:10]}
    delta = catchup_bytes(keys, values, changed, args.seed)
    full = catchup_bytes(keys, {}, values, args.seed)
    y_delta, _ = pycrdt_bytes(keys, values, changed)
    _, y_full = pycrdt_bytes(keys, {}, values)
    log(f"catch-up 10 of 1000: {delta}; pycrdt {y_delta}")
    log(f"catch-up 1000: {full}; pycrdt {y_full}")
    overhead = signed_overhead(args.seed)
    forged = forged_run(args.seed, rounds=40)

    result = {
        "converged": all(run["converged"] for run in runs.values()),
        "nodes": sizes,
        "seconds_to_converge": {str(s): r["seconds"] for s, r in runs.items()},
        "bytes_per_node_per_s_idle": {str(s): r["idle"] for s, r in runs.items()},
        "idle_bytes_by_type": {str(s): r["idle_by_type"] for s, r in runs.items()},
        "wall_seconds": {str(s): r["wall_seconds"] for s, r in runs.items()},
        "delta_bytes_10_of_1000": delta["total"],
        "pycrdt_delta_bytes_10_of_1000": y_delta,
        "delta_ratio": round(delta["total"] / y_delta, 4),
        "full_bytes_1000": full["total"],
        "pycrdt_full_bytes_1000": y_full,
        "full_ratio": round(full["total"] / y_full, 4),
        "catchup_bytes_by_type": {"delta": delta, "full": full},
        "signed_bytes_per_record_overhead": overhead["bytes_per_record"],
        "forged_accepted": forged["forged_accepted"],
        "signed_overhead": overhead,
        "forged_run": forged,
    }
    result["goals"] = GOALS
    result["goals_met"] = {key: result[key] <= goal for key, goal in GOALS.items()}
    result["method"] = (
        "delta_ratio, full_ratio: unsigned replicas (no signer, no policy), UDP payload bytes"
        " of the catch-up datagrams against len(pycrdt update) for the same change;"
        " signed_bytes_per_record_overhead: a team of 4 (commander, operator, robot, analyst;"
        " real Ed25519 credentials, the ontology's rules) on a lossless simulated link runs"
        " the same workload twice, signed (each member's signer and TeamPolicy) and unsigned"
        " (same certificates put unsigned in `team`): 50 rounds of one write per member"
        " 0.1 s apart, then 5 bursts of 20 POIs and 20 objects at once; every byte sent after"
        " discovery, signed minus unsigned, divided by the records in the records datagrams"
        " on the wire (decoded; equal in both runs); forged_accepted: the same four and a"
        " rogue with a valid operator credential that skips its own check, 5% loss, 20%"
        " reordering, partitions; in each of 40 rounds (0.25 s) every honest member writes"
        " and the rogue makes every attack of wmds.testing.team.ATTACKS; after the heal and"
        " the convergence of the honest writes, the forbidden records (topic, dot) in honest"
        " nodes' stores, summed over the nodes"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
