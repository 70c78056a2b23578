"""Replication benchmark in the simulator; prints one JSON object as its last line.

Scenarios:
- convergence: N nodes split in two halves that write apart (objects with siblings and
  winner-only positions), then heal; virtual seconds until every node holds exactly the
  oracle's state, and the idle bandwidth once quiet;
- catch-up size: bytes on the wire for a peer to catch up 10 changed keys out of 1000
  (100-byte values), and all 1000 keys, against pycrdt (Yjs) updates for the same change
  measured in the same run.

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
from wmds.testing import History, LinkProfile, SimNetwork, digests_agree, mismatches

OBJECTS, POSITIONS = "objects", "positions"
CATCHUP_TYPES = ("request", "records", "end", "fragment", "nack")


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
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
