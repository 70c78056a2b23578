"""The correctness oracle of the replication tests.

After the network heals and goes quiet, every replica holds, for every key of a topic it
subscribes to, exactly the maximal versions (causal order) of all versions ever written:
nothing older and nothing lost. In a winner-only topic it holds the one winner among them.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable

from wmds.core import Dot, Record, Replica


class History:
    """Every version ever written, by (topic, key)."""

    def __init__(self) -> None:
        self.versions: dict[tuple[str, str], list[Record]] = defaultdict(list)

    def add(self, record: Record | None) -> None:
        if record is not None:
            self.versions[(record.topic, record.key)].append(record)

    def expected(self, topic: str, winner_only: bool) -> dict[str, set[Dot]]:
        out: dict[str, set[Dot]] = {}
        for (t, key), versions in self.versions.items():
            if t != topic:
                continue
            maximal = [v for v in versions if not any(o.supersedes(v) for o in versions)]
            if winner_only:
                maximal = [max(maximal, key=lambda v: v.rank)]
            out[key] = {v.dot for v in maximal}
        return out


def held(replica: Replica, topic: str) -> dict[str, set[Dot]]:
    store = replica.store(topic)
    out: dict[str, set[Dot]] = defaultdict(set)
    for record in store.records():
        out[record.key].add(record.dot)
    return dict(out)


def mismatches(replicas: Iterable[Replica], history: History) -> list[str]:
    """Human-readable differences between what replicas hold and the oracle (empty: correct)."""
    problems = []
    for replica in replicas:
        for topic in replica.topics:
            winner_only = topic in replica.config.winner_only
            want = history.expected(topic, winner_only)
            have = held(replica, topic)
            for key in sorted(set(want) | set(have)):
                if want.get(key, set()) != have.get(key, set()):
                    problems.append(
                        f"{replica.node_id} {topic}{key}: holds {sorted(have.get(key, ()))},"
                        f" expected {sorted(want.get(key, ()))}"
                    )
    return problems


def digests_agree(replicas: list[Replica]) -> bool:
    """True when every pair of replicas sharing a topic has the same knowledge of it."""
    by_topic: dict[str, set[tuple[int, bytes]]] = defaultdict(set)
    for replica in replicas:
        for topic in replica.topics:
            by_topic[topic].add(replica.store(topic).knowledge.digest())
    return all(len(digests) == 1 for digests in by_topic.values())
