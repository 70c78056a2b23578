"""Pydantic models of the REST API: every request and response body, defined at module level.

They are the OpenAPI schema's components (`/openapi.json`); `wmds.api.app` fills them from the
node's state. Values appear as JSON objects in which bytes travel as ``{"$bytes": base64}``
(`wmds.api.values`); dots as ``"node:counter"`` strings.
"""

from typing import Any

from pydantic import BaseModel, Field

from wmds.api.paths import VALUE_INLINE_MAX
from wmds.core.ids import TOPIC_MAX

TOPIC_PATTERN = r"^[a-z][a-z0-9._-]*$"  # wmds.core.ids.check_topic

DOT_DESCRIPTION = "The write event that made this version: 'node-id:counter'."
CONTEXT_DESCRIPTION = (
    "The causal context of this read: an opaque, URL-safe token. Send it back as the"
    " WM-Context header of the write made from what you read."
)
VALUE_DESCRIPTION = (
    'A JSON object; bytes inside it travel as {"$bytes": "<base64>"}. null for a tombstone.'
)


class ErrorBody(BaseModel):
    """Every 4xx (and the unexpected 5xx) answer: one line that says what is wrong."""

    error: str = Field(description="What is wrong with the request, and what is allowed.")


class SyncState(BaseModel):
    caught_up: bool = Field(description="True when this node holds everything the peer has.")
    behind: int = Field(ge=0, description="Updates the peer has that this node may lack.")


class PeerModel(BaseModel):
    id: str
    name: str
    role: str
    address: str = Field(description="The peer's unicast address, 'host:port'.")
    last_heard_s: float = Field(ge=0, description="Seconds since anything was heard from it.")
    sync: dict[str, SyncState] = Field(description="Sync state per topic both subscribe.")


class RestInfo(BaseModel):
    """The node's REST server: where it serves, its watch streams and connections."""

    address: str = Field(description="HOST:PORT it serves on ('' when not served by wmds).")
    loopback: bool = Field(
        description="True when it serves on a loopback address only; false means anyone who"
        " can reach the address and holds the token can read and write this node."
    )
    watch_streams: int = Field(ge=0, description="Watch streams open now.")
    watch_streams_max: int = Field(ge=0, description="The most it serves at once.")
    watch_events_serialised: int = Field(
        ge=0, description="Changes serialised for watch streams (once each, however many)."
    )
    watch_events_omitted: int = Field(
        ge=0, description="Of those, events sent without their values (too large)."
    )
    watch_streams_closed: dict[str, int] = Field(
        description="Streams the node closed, by reason (slow, lost, stopping)."
    )
    connections: int = Field(default=0, ge=0, description="TCP connections open now.")
    connections_max: int = Field(default=0, ge=0, description="The most it keeps open.")
    connections_shed: int = Field(
        default=0, ge=0, description="Idle or unfinished connections closed to admit others."
    )
    header_timeouts: int = Field(
        default=0, ge=0, description="Connections closed for not sending a request in time."
    )
    accept_errors: int = Field(
        default=0, ge=0, description="Connections it could not accept (e.g. too many files)."
    )
    hosts_refused: int = Field(
        default=0, ge=0, description="Requests refused for a Host that is not loopback."
    )
    uptime_s: float = Field(default=0.0, ge=0, description="Seconds since it started serving.")
    loop_lag_max_ms: float = Field(
        default=0.0,
        ge=0,
        description="The longest event-loop stall since it started: how late a 10 ms timer"
        " fired (ms).",
    )
    loop_lag_per_s_ms: list[float] = Field(
        default_factory=list,
        description="The longest stall of the event loop in each of the latest seconds (ms;"
        " the last entry is the current second, whole seconds of uptime).",
    )


class WriterModel(BaseModel):
    """Who wrote a version: the member of its dot's origin."""

    id: str = Field(description="The writer's member (node) id.")
    name: str
    role: str
    verified: bool = Field(
        description="True when the name and role come from the member's certificate, checked"
        " against the team authority with the version's signature; false in the development"
        " mode (team key only), where they are what the writer announced."
    )


class MemberModel(BaseModel):
    id: str
    name: str
    role: str
    robot: str = Field(description="For an operator, the member id of the robot it commands.")
    team: str = Field(description="The team id (of its authority's public key).")


class NodeInfo(BaseModel):
    id: str
    name: str
    role: str
    address: str = Field(description="The unicast address (HOST:PORT) peers send catch-up to.")
    insecure: bool = Field(description="True when datagrams are neither sealed nor checked.")
    security: str = Field(description="One line about security; loud when insecure.")
    topics: list[str] = Field(description="The topics this node holds.")
    subscribe_all: bool = Field(description="True when every topic seen is stored.")
    peers: list[PeerModel]
    member: MemberModel | None = Field(
        description="The team member this node runs as (its credential); null in the"
        " development mode (team key only)."
    )
    trust: str = Field(description="One line on whose records this node believes.")
    counters: dict[str, Any] = Field(
        description="Datagram counters (sent, received, dropped), and records the team's"
        " policy refused (`rejected` by reason: bad_signature, unauthorized, revoked,"
        " unsigned; `rejected_from` by peer and reason) or holds for a certificate (`held`)."
    )
    rest: RestInfo


class TopicsBody(BaseModel):
    topics: list[str]
    subscribe_all: bool = Field(description="True when every topic seen is stored.")


class KeysBody(BaseModel):
    keys: list[str] = Field(description="Keys holding a value (not deleted), sorted.")


class SiblingModel(BaseModel):
    value: dict[str, Any] | None = Field(description=VALUE_DESCRIPTION)
    dot: str = Field(description=DOT_DESCRIPTION)
    tombstone: bool
    writer: WriterModel


class ItemBody(BaseModel):
    topic: str
    key: str = Field(description="The tree key, with its leading '/'.")
    value: dict[str, Any] | None = Field(
        description="The winning version's value (null when the winner is a tombstone)."
    )
    dot: str = Field(description="The winning version's dot, 'node-id:counter'.")
    tombstone: bool = Field(description="True when the winning version is a tombstone.")
    writer: WriterModel = Field(description="Who wrote the winning version.")
    siblings: list[SiblingModel] = Field(
        description="Every version held, winner first; more than one means concurrent writes."
    )
    context: str = Field(description=CONTEXT_DESCRIPTION)
    value_omitted: bool = Field(
        default=False,
        description="In the answer of a PUT or DELETE: true when the versions' values (each"
        f" counted once) encode to more than {VALUE_INLINE_MAX} bytes; they are then null"
        " (the writer has its value; a GET returns them all). Always false in a GET.",
    )
    written: str | None = Field(
        default=None,
        description="In the answer of a PUT or DELETE: the dot of the version this request"
        " wrote (it may be one of several siblings, or superseded at once in a winner-only"
        " topic); null in the answer of a GET.",
    )


class WatchEvent(BaseModel):
    """One `data:` line of the watch stream."""

    topic: str
    key: str
    value: dict[str, Any] | None = Field(
        description="The winning value; null when deleted, or when value_omitted."
    )
    value_omitted: bool = Field(
        description="True when the versions' values (each counted once) encode to more than"
        f" {VALUE_INLINE_MAX} bytes: then `value` and every sibling's `value` are null (dots,"
        " tombstones and the context are kept), and the client GETs the item for them."
    )
    dot: str | None = Field(description="The winning version's dot; null if nothing is held.")
    deleted: bool = Field(description="True when every version held is a tombstone.")
    writer: WriterModel | None = Field(description="Who wrote the winning version.")
    siblings: list[SiblingModel]
    local: bool = Field(description="True for this node's own writes.")
    context: str = Field(description=CONTEXT_DESCRIPTION)


class SubscribeBody(BaseModel):
    topic: str = Field(
        description="The topic to subscribe to, e.g. 'team'.",
        pattern=TOPIC_PATTERN,
        min_length=1,
        max_length=TOPIC_MAX,
    )
