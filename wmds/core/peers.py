"""`PeerTable`: what a replica knows of the other nodes, learned from their beacons.

It is bounded whatever peers announce: at most `PEERS_MAX` peers (the beacons of further new
ones are ignored until some are lost, so a flood of new ids never pushes out the team already
known), at most `TOPICS_MAX` topic digests per peer, and an announced beacon interval counts
for expiry as at most `PEER_INTERVAL_FACTOR` of our own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from wmds.core.config import BEACON_INTERVAL_MAX, TOPICS_MAX
from wmds.core.knowledge import Knowledge
from wmds.core.messages import Address, Beacon, TopicDigest

PEERS_MAX = 1024
PEER_INTERVAL_FACTOR = 8.0


@dataclass
class PeerInfo:
    node_id: str
    name: str
    role: str
    jaus_id: str
    address: Address
    last_heard: float
    interval: float  # the peer's beacon interval (s)
    topics: dict[str, TopicDigest] = field(default_factory=dict)

    def sync_state(self, topic: str, mine: Knowledge) -> tuple[bool, int]:
        """(caught up, how many updates the peer has that we may lack) for one topic.

        From the peer's last beacon: equal digests are caught up; a peer that announced more
        dots than we know is ahead by the difference (at least 1 when the counts are equal but
        the sets differ). One that announced fewer is not ahead: its beacon is older than the
        live updates we have had from it since, or it is the one catching up.
        """
        digest = self.topics.get(topic)
        if digest is None:
            return True, 0
        count, hash_ = mine.digest()
        if hash_ == digest.hash or digest.count < count:
            return True, 0
        return False, max(1, digest.count - count)


class PeerTable:
    def __init__(self, timeout_beacons: float, max_peers: int = PEERS_MAX) -> None:
        self._peers: dict[str, PeerInfo] = {}
        self._timeout_beacons = timeout_beacons
        self._max_peers = max_peers

    def __len__(self) -> int:
        return len(self._peers)

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(list(self._peers.values()))

    def get(self, node_id: str) -> PeerInfo | None:
        return self._peers.get(node_id)

    def heard_beacon(
        self, beacon: Beacon, source: Address, now: float
    ) -> tuple[PeerInfo, bool] | None:
        """Update (or create) the peer; returns it and whether it is new, or None for a new
        peer when the table is full."""
        address = beacon.address or source
        interval = min(max(beacon.interval_ms / 1000.0, 0.001), BEACON_INTERVAL_MAX)
        peer = self._peers.get(beacon.sender)
        new = peer is None
        if peer is None:
            if len(self._peers) >= self._max_peers:
                return None
            peer = PeerInfo(
                beacon.sender, beacon.name, beacon.role, beacon.jaus_id, address, now, interval
            )
            self._peers[beacon.sender] = peer
        else:
            peer.name, peer.role, peer.jaus_id = beacon.name, beacon.role, beacon.jaus_id
            peer.address, peer.last_heard, peer.interval = address, now, interval
        if beacon.part == 0:
            peer.topics = {}
        for digest in beacon.topics:
            if digest.topic in peer.topics or len(peer.topics) < TOPICS_MAX:
                peer.topics[digest.topic] = digest
        return peer, new

    def forget(self, node_id: str) -> bool:
        """Drop a peer (it said it leaves); True if it was known."""
        return self._peers.pop(node_id, None) is not None

    def heard(self, node_id: str, now: float) -> None:
        peer = self._peers.get(node_id)
        if peer is not None:
            peer.last_heard = now

    def heard_since(self, since: float) -> int:
        """How many peers were heard at `since` or later."""
        return sum(1 for p in self._peers.values() if p.last_heard >= since)

    def expire(self, now: float, own_interval: float) -> list[str]:
        """Forget peers unheard for `timeout_beacons` of their interval, or of ours.

        A peer's interval grows with the team, so the one it announced while it was just
        starting may be far shorter than its next one: our own interval (we see about the
        same team) is the floor that keeps a large team from flapping. It also bounds the
        interval a peer may claim: one that announced an hour is lost within 4 x 8 of ours.
        """
        floor = max(self._timeout_beacons * own_interval, 3.0)
        ceiling = PEER_INTERVAL_FACTOR * own_interval
        lost = [
            p.node_id
            for p in self._peers.values()
            if now - p.last_heard > max(self._timeout_beacons * min(p.interval, ceiling), floor)
        ]
        for node_id in lost:
            del self._peers[node_id]
        return lost
