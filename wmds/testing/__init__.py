"""Test and benchmark harness: the simulated network (`sim`) and the correctness oracle."""

from wmds.testing.oracle import History, Read, digests_agree, held, mismatches
from wmds.testing.sim import LinkProfile, NodeStats, SimNetwork, SimReplica, SimStats, VirtualClock

__all__ = [
    "History",
    "LinkProfile",
    "NodeStats",
    "Read",
    "SimNetwork",
    "SimReplica",
    "SimStats",
    "VirtualClock",
    "digests_agree",
    "held",
    "mismatches",
]
