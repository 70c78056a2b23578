"""`ReplicaConfig`: identity, subscriptions and every tunable of a replica, validated once."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from wmds.core.codec import TEXT_MAX
from wmds.core.errors import ValidationError
from wmds.core.ids import check_node_id, check_origin, check_topic
from wmds.core.messages import Address
from wmds.core.policy import RecordPolicy, Signer
from wmds.core.sendqueue import LEVELS

MiB = 1024 * 1024
# Topics held in all (their digests must fit 255 beacon parts), in three shares, so that
# neither a flood of topics announced by a peer nor one of subscriptions crowds out the
# others or the team's own topics (`reserved_topics`, always admitted).
TOPICS_MAX = 1000
RESERVED_TOPICS_MAX = 100  # `reserved_topics`
SUBSCRIPTIONS_MAX = 400  # subscribed here (configured, REST, local writes), reserved aside
REMOTE_TOPICS_MAX = TOPICS_MAX - RESERVED_TOPICS_MAX - SUBSCRIPTIONS_MAX  # 500, subscribe_all
BEACON_INTERVAL_MAX = 600.0  # s, however large the team

# The team (members' certificates), alerts and operation state first, then POIs and
# objects, then positions and commands, then map tiles, then snapshots (the team ontology
# names the topics).
TOPIC_PRIORITIES = {
    "team": 0,  # certificates: a node must know a writer before it can take its records
    "alerts": 0,
    "operation": 0,
    "pois": 1,
    "objects": 1,
    "positions": 2,
    "commands": 2,
    "teleop": 2,
    "map": 3,
    "annotations": 3,
    "snapshots": 4,
}
DEFAULT_PRIORITY = 2

# The topics of the team ontology (`wmds.services.ontology.TOPICS`, which the tests check
# against it; the core imports no service): the default `reserved_topics`.
TEAM_TOPICS = frozenset(TOPIC_PRIORITIES)

# Topics of the team ontology (docs/ontology.md) where only the latest version matters (a
# position, a map tile, a velocity command): siblings are resolved at once. Every node of a
# team must use the same set, so live nodes take it as their default.
TEAM_WINNER_ONLY = frozenset({"positions", "map", "teleop"})


@dataclass(frozen=True)
class ReplicaConfig:
    node_id: str
    # The origin of the dots this node writes; None: the node id. The storage layer gives a
    # node that stopped uncleanly a new one (`wmds.core.ids.origin_of`): a write it sent but
    # had not saved then can never share its dot with a later one.
    origin: str | None = None
    address: Address | None = None  # unicast address announced in beacons
    name: str = ""
    role: str = ""
    jaus_id: str = ""
    topics: frozenset[str] = frozenset()  # subscriptions
    subscribe_all: bool = False  # store every topic seen on the network
    winner_only: frozenset[str] = frozenset()  # topics resolved to one version at once
    # Topics never refused for the topic limits above, even when they are reached.
    reserved_topics: frozenset[str] = TEAM_TOPICS

    max_datagram: int = 1200  # bytes of one datagram payload
    max_value_bytes: int = 4 * MiB  # largest value accepted by put (and fragmented)
    batch_delay: float = 0.005  # s: local writes are batched this long before multicast
    beacon_interval: float = 1.0  # s, for a small team
    beacon_jitter: float = 0.25  # fraction of the interval
    beacon_team_scale: int = 20  # beyond this many nodes the interval grows with the team
    peer_timeout_beacons: float = 4.0  # a peer is lost after this many of its intervals
    request_jitter: float = 0.2  # s: random wait before a catch-up request
    request_min_interval: float = 0.5  # s between two requests for one topic
    request_timeout: float = 3.0  # s without answer traffic before a request is given up
    gap_delay: float = 0.1  # s a gap in live updates may last before a request
    send_budget: int = 250_000  # bytes/s this node sends in all (token bucket)
    send_burst: int = 24_000  # bytes the bucket holds
    max_answer_queue: int = 8 * MiB  # bytes of queued answers beyond which requests are refused
    # A request whose answer could not start within this many seconds (the paced queue ahead
    # of it, at `send_budget`) is refused with Busy, so the requester asks someone else at
    # once instead of timing out while a late answer is still on its way.
    answer_start_limit: float = 1.0
    fragment_cache_bytes: int = 16 * MiB  # sent fragments kept for gap requests
    fragment_cache_ttl: float = 30.0  # s
    reassembly_bytes: int = 64 * MiB  # partial messages being reassembled, in all
    nack_delay: float = 0.2  # s of silence before asking for missing fragments
    max_nacks: int = 6  # gap requests for one message before giving up on it
    # Send priority of each topic (0 first): paced datagrams (answers, fragments) of a topic
    # wait only behind those of its level and above. Unlisted topics get DEFAULT_PRIORITY.
    priorities: Mapping[str, int] = field(default_factory=lambda: dict(TOPIC_PRIORITIES))
    seed: int | None = None  # jitter source; None derives it from node id and incarnation
    # How many times this node's data has been opened before (the storage layer counts):
    # message and request ids start from it, so a restarted node never repeats its old ids.
    incarnation: int = 0
    # The verdict on every record received, and the signer of local writes
    # (`wmds.core.policy`); None: every well-formed record is accepted, writes are unsigned.
    policy: RecordPolicy | None = field(default=None, compare=False)
    signer: Signer | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        check_node_id(self.node_id)
        if self.origin is not None:
            check_origin(self.origin)
        for name in ("name", "role", "jaus_id"):
            if len(getattr(self, name)) > TEXT_MAX:
                raise ValidationError(f"{name} must be at most {TEXT_MAX} characters")
        if self.address is not None and len(self.address[0]) > TEXT_MAX:
            raise ValidationError(f"address host must be at most {TEXT_MAX} characters")
        if not 0 <= self.incarnation < 2**30:
            raise ValidationError("incarnation must be in 0..2**30")
        if len(self.reserved_topics) > RESERVED_TOPICS_MAX:
            raise ValidationError(f"at most {RESERVED_TOPICS_MAX} topics can be reserved")
        if len(self.topics - self.reserved_topics) > SUBSCRIPTIONS_MAX:
            raise ValidationError(
                f"at most {SUBSCRIPTIONS_MAX} topics can be subscribed"
                f" (besides the {len(self.reserved_topics)} reserved ones)"
            )
        for topic in self.topics | self.winner_only | self.reserved_topics:
            check_topic(topic)
        if self.max_datagram < 512:
            raise ValidationError("max_datagram must be at least 512 bytes")
        if self.max_value_bytes < 1024:
            raise ValidationError("max_value_bytes must be at least 1 KiB")
        for name in ("batch_delay", "beacon_interval", "request_timeout", "nack_delay"):
            if getattr(self, name) <= 0:
                raise ValidationError(f"{name} must be positive")
        for topic, level in self.priorities.items():
            if not 0 <= level < LEVELS:
                raise ValidationError(f"priority of {topic!r} must be in 0..{LEVELS - 1}")
        if self.send_budget <= 0 or self.send_burst < self.max_datagram:
            raise ValidationError("send_budget must be positive and send_burst >= max_datagram")

    def priority(self, topic: str) -> int:
        return self.priorities.get(topic, DEFAULT_PRIORITY)

    @property
    def max_message(self) -> int:
        """Largest reassembled message: one record at the value limit plus its envelope."""
        return self.max_value_bytes + 64 * 1024

    def subscribes(self, topic: str) -> bool:
        return self.subscribe_all or topic in self.topics
