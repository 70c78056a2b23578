"""The sans-IO core of the JAUS-style Transport Service and of the control channel.

Plain classes, no sockets, no clocks (time is the argument ``now``); the asyncio shell is
`wmds.services.jaus`, the message set and wire format `wmds.services.jaus_messages`.

- `Permissions` / `Grant`: the per-component permission table (which topics a component may
  subscribe to and publish on, as glob patterns).
- `TransportCore`: validation and routing for one node's Transport Service. ``decide(sender,
  data)`` validates a local component's message (header, code, body, destination, topic,
  permission) and returns a `Decision`: a reply (a confirm, a report, or a `RejectRequest`
  with its `Reason`), and the action for the PUBSUB transport or the control channel to carry
  out; ``commit`` records a carried-out subscription. ``deliveries`` says which local
  components get a publication, as ReportPublication messages.
- `SendQueue` and `ControlCore`: the control channel's priority queue under a rate budget
  (`wmds.core.pacing.TokenBucket`), and its handling of received datagrams (answering Query
  Heartbeat Pulse and Query Identification, refusing WM messages, filtering by destination).
"""

from __future__ import annotations

import fnmatch
import heapq
import itertools
import logging
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from wmds.core.messages import Address
from wmds.core.pacing import TokenBucket
from wmds.services import ontology
from wmds.services.jaus_messages import (
    HEADER_SIZE,
    REPLIES,
    SEQ_MODULO,
    SPECS,
    Code,
    JausId,
    JausIdError,
    Kind,
    Message,
    MessageError,
    Reason,
    decode,
    encode,
    make,
    reject,
)

log = logging.getLogger("wmds.services.jaus")


TRANSPORT_COMPONENT = 1  # the Transport Service is component 1 of its node
# The topics of the team ontology: what a team publishes unless told otherwise.
TEAM_TOPICS = ontology.TOPICS

DEFAULT_CONTROL_GROUP = "239.255.70.71"
DEFAULT_CONTROL_PORT = 3794  # the JUDP port (AS5669A)
CONTROL_DATAGRAM_MAX = 1200
COMPONENT_TYPE_TRANSPORT = 1

Operation = Literal["subscribe", "publish"]


# -- permissions ---------------------------------------------------------------------------


ANY = frozenset({"*"})


@dataclass(frozen=True, slots=True)
class Grant:
    """What one component may do: topic glob patterns it may subscribe to and publish on."""

    subscribe: frozenset[str] = ANY
    publish: frozenset[str] = ANY

    def allows(self, operation: Operation, topic: str) -> bool:
        patterns = self.subscribe if operation == "subscribe" else self.publish
        return any(fnmatch.fnmatchcase(topic, pattern) for pattern in patterns)


READ_ONLY = Grant(publish=frozenset())
NOTHING = Grant(subscribe=frozenset(), publish=frozenset())


class Permissions:
    """The permission table: a `Grant` per component id, and `default` for the others.

    ``Permissions.open()`` lets every component do everything; ``Permissions({"1.1.5":
    Grant(publish=frozenset({"objects"}))})`` lets 1.1.5 subscribe to anything and publish on
    ``objects`` only, and every other component nothing (the default default).
    """

    def __init__(
        self, grants: Mapping[JausId | str, Grant] | None = None, default: Grant = NOTHING
    ) -> None:
        self.grants = {JausId.parse(k): v for k, v in (grants or {}).items()}
        self.default = default

    @classmethod
    def open(cls) -> Permissions:
        return cls(default=Grant())

    def grant(self, component: JausId) -> Grant:
        return self.grants.get(component, self.default)

    def allows(self, component: JausId, operation: Operation, topic: str) -> bool:
        return self.grant(component).allows(operation, topic)


# -- the Transport Service core ------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Subscribe:
    """Subscribe the node to `topic` (when `first`) and register `component` for delivery."""

    topic: str
    prefix: str
    component: JausId
    initial: bool
    first: bool


@dataclass(frozen=True, slots=True)
class Unsubscribe:
    """Remove `component`'s subscription; `last` when no local component keeps the topic."""

    topic: str
    component: JausId
    last: bool


@dataclass(frozen=True, slots=True)
class Publish:
    topic: str
    key: str
    value: dict[str, Any] | None


@dataclass(frozen=True, slots=True)
class QuerySubscribers:
    topic: str


@dataclass(frozen=True, slots=True)
class Forward:
    """Carry a standard JAUS message over the control channel."""

    message: Message


@dataclass(frozen=True, slots=True)
class Local:
    """Deliver a standard JAUS message to another component of this node."""

    message: Message


Action = Subscribe | Unsubscribe | Publish | QuerySubscribers | Forward | Local


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do with one message from a local component.

    `reply` goes back to the sender (None only for a forwarded message); `action`, if any, is
    for the PUBSUB transport or the control channel. `request` is the decoded message (None
    when it could not be decoded).
    """

    request: Message | None
    reply: Message | None
    action: Action | None = None

    @property
    def rejected(self) -> Reason | None:
        reply = self.reply
        if reply is not None and reply.code == Code.REJECT_REQUEST:
            return Reason(reply["reason"])
        return None


class TransportCore:
    """Validation, routing and subscription state of one node's Transport Service (sans-IO).

    `published` is the topic catalogue (None: any well-formed topic); `control` says whether
    a control channel is attached (standard JAUS messages are forwarded only then).
    """

    def __init__(
        self,
        own: JausId,
        *,
        published: Iterable[str] | None = TEAM_TOPICS,
        permissions: Permissions | None = None,
        control: bool = False,
    ) -> None:
        self.own = own
        self.published = None if published is None else frozenset(published)
        self.permissions = permissions if permissions is not None else Permissions.open()
        self.control = control
        self.identification = "WMDS Transport Service"
        self.components: set[JausId] = set()
        # topic -> component -> key prefix
        self.subscriptions: dict[str, dict[JausId, str]] = {}
        self.rejected: Counter[str] = Counter()
        self._seq = itertools.count()

    # -- components --

    def attach(self, component: JausId) -> None:
        if component.is_broadcast or component == self.own:
            raise JausIdError(f"{component} cannot be a local component's id")
        if not component.same_node(self.own):
            raise JausIdError(
                f"component {component} is not on this node ({self.own.subsystem}"
                f".{self.own.node}.*): local components share the Transport Service's node"
            )
        if component in self.components:
            raise JausIdError(f"component {component} is already connected")
        self.components.add(component)

    def detach(self, component: JausId) -> list[str]:
        """Forget a component; returns the topics no local component subscribes to any more."""
        self.components.discard(component)
        emptied = []
        for topic, subs in list(self.subscriptions.items()):
            if subs.pop(component, None) is not None and not subs:
                del self.subscriptions[topic]
                emptied.append(topic)
        return emptied

    def topics_of(self, component: JausId) -> list[str]:
        return sorted(t for t, subs in self.subscriptions.items() if component in subs)

    def next_seq(self) -> int:
        return next(self._seq) % SEQ_MODULO

    # -- deciding --

    def decide(self, sender: JausId, data: bytes | Message) -> Decision:
        """Validate one message from the local component `sender` and route it."""
        if isinstance(data, Message):
            try:
                data = encode(data)
            except MessageError as exc:
                return self._reject(sender, None, exc.reason, exc.detail, 0, 0)
        try:
            message = decode(data)
        except MessageError as exc:
            return self._reject(sender, None, exc.reason, exc.detail, exc.code or 0, exc.seq or 0)
        if sender not in self.components:
            return self._reject(sender, message, Reason.NOT_PERMITTED, f"{sender} not connected")
        if message.source != sender:
            return self._reject(
                sender,
                message,
                Reason.SOURCE_MISMATCH,
                f"source {message.source} is not the sending component {sender}",
            )
        spec = SPECS[message.code]
        if not spec.wm:
            return self._standard(message)
        if message.destination != self.own:
            return self._reject(
                sender,
                message,
                Reason.WRONG_DESTINATION,
                f"{spec.name} goes to the Transport Service {self.own}, not {message.destination}",
            )
        if spec.kind == Kind.INFORM:
            return self._reject(
                sender, message, Reason.NOT_A_REQUEST, f"{spec.name} is not a request"
            )
        code = message.code
        if code == Code.QUERY_SUBSCRIPTIONS:
            return Decision(
                message,
                self._reply(message, Code.REPORT_SUBSCRIPTIONS, topics=self.topics_of(sender)),
            )
        topic: str = message["topic"]
        if code == Code.UNSUBSCRIBE:
            subs = self.subscriptions.get(topic, {})
            if sender not in subs:
                return self._reject(
                    sender, message, Reason.NOT_SUBSCRIBED, f"{sender} is not subscribed to {topic}"
                )
            return Decision(
                message,
                self._reply(
                    message, Code.CONFIRM_UNSUBSCRIBE, topic=topic, request_seq=message.seq
                ),
                Unsubscribe(topic, sender, last=len(subs) == 1),
            )
        if self.published is not None and topic not in self.published:
            return self._reject(
                sender,
                message,
                Reason.UNKNOWN_TOPIC,
                f"topic {topic!r} is not published on this team"
                f" (known: {', '.join(sorted(self.published))})",
            )
        if code == Code.QUERY_SUBSCRIBERS:
            return Decision(message, None, QuerySubscribers(topic))
        operation: Operation = "subscribe" if code == Code.SUBSCRIBE else "publish"
        if not self.permissions.allows(sender, operation, topic):
            return self._reject(
                sender, message, Reason.NOT_PERMITTED, f"{sender} may not {operation} {topic!r}"
            )
        if code == Code.SUBSCRIBE:
            first = not self.subscriptions.get(topic)
            return Decision(
                message,
                self._reply(message, Code.CONFIRM_SUBSCRIBE, topic=topic, request_seq=message.seq),
                Subscribe(topic, message["prefix"], sender, message["initial"], first),
            )
        assert code == Code.PUBLISH
        return Decision(
            message,
            self._reply(
                message,
                Code.CONFIRM_PUBLISH,
                topic=topic,
                key=message["key"],
                request_seq=message.seq,
            ),
            Publish(topic, message["key"], message["value"]),
        )

    def _standard(self, message: Message) -> Decision:
        """A standard JAUS message: answered here when it queries the Transport Service,
        otherwise carried by the control channel."""
        if message.destination == self.own:
            if message.code == Code.QUERY_HEARTBEAT_PULSE:
                pulse = make(Code.REPORT_HEARTBEAT_PULSE, self.own, message.source, message.seq)
                return Decision(message, pulse)
            if message.code == Code.QUERY_IDENTIFICATION:
                return Decision(message, identify(self.own, message, self.identification))
        if message.destination in self.components:
            return Decision(message, None, Local(message))
        if not self.control:
            return self._reject(
                message.source,
                message,
                Reason.WRONG_CHANNEL,
                f"{message.name} travels on the control channel, and none is attached",
            )
        return Decision(message, None, Forward(message))

    def failed(self, decision: Decision, reason: Reason, detail: str) -> Decision:
        """The decision's action could not be carried out: reject instead."""
        request = decision.request
        assert request is not None
        return self._reject(request.source, request, reason, detail)

    def commit(self, action: Action) -> None:
        """Record a subscription change once the transport has carried it out."""
        if isinstance(action, Subscribe):
            self.subscriptions.setdefault(action.topic, {})[action.component] = action.prefix
        elif isinstance(action, Unsubscribe):
            subs = self.subscriptions.get(action.topic, {})
            subs.pop(action.component, None)
            if not subs:
                self.subscriptions.pop(action.topic, None)

    def report_subscribers(self, request: Message, nodes: Iterable[Mapping[str, str]]) -> Message:
        topic = request["topic"]
        local = sorted(self.subscriptions.get(topic, {}))
        return self._reply(
            request,
            Code.REPORT_SUBSCRIBERS,
            topic=topic,
            nodes=[dict(n) for n in nodes],
            local=[str(c) for c in local],
        )

    # -- delivering --

    def deliveries(
        self,
        topic: str,
        key: str,
        value: dict[str, Any] | None,
        *,
        origin: str,
        local: bool,
        conflict: bool = False,
        only: JausId | None = None,
    ) -> list[Message]:
        """ReportPublication messages for every local subscriber of `topic` whose prefix
        covers `key` (or only for `only`)."""
        out = []
        for component, prefix in sorted(self.subscriptions.get(topic, {}).items()):
            if only is not None and component != only:
                continue
            if prefix != "/" and key != prefix and not key.startswith(prefix + "/"):
                continue
            out.append(
                Message(
                    Code.REPORT_PUBLICATION,
                    self.own,
                    component,
                    self.next_seq(),
                    {
                        "topic": topic,
                        "key": key,
                        "value": value,
                        "origin": origin,
                        "local": local,
                        "conflict": conflict,
                    },
                )
            )
        return out

    # -- helpers --

    def _reply(self, request: Message, code: Code, **body: Any) -> Message:
        return make(code, self.own, request.source, self.next_seq(), request.priority, **body)

    def _reject(
        self,
        sender: JausId,
        message: Message | None,
        reason: Reason,
        detail: str,
        code: int = 0,
        seq: int = 0,
    ) -> Decision:
        self.rejected[reason.name.lower()] += 1
        if message is not None:
            code, seq = message.code, message.seq
        reply = reject(
            code,
            seq,
            reason,
            detail,
            source=self.own,
            destination=sender,
            seq=self.next_seq(),
            priority=message.priority if message is not None else 1,
        )
        return Decision(message, reply)


def identify(own: JausId, request: Message, identification: str) -> Message:
    """A ReportIdentification answering a QueryIdentification."""
    return make(
        Code.REPORT_IDENTIFICATION,
        own,
        request.source,
        request.seq,
        query_type=request["query_type"],
        type=COMPONENT_TYPE_TRANSPORT,
        identification=identification[:255],
    )


# -- control channel core ------------------------------------------------------------------


class SendQueue:
    """Datagrams waiting for the rate budget, highest JAUS priority first, FIFO within one."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._heap: list[tuple[int, int, bytes, Address]] = []
        self._order = itertools.count()
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, priority: int, data: bytes, dest: Address) -> bool:
        if len(self._heap) >= self.limit:
            self.dropped += 1
            return False
        heapq.heappush(self._heap, (-priority, next(self._order), data, dest))
        return True

    def pop_ready(self, bucket: TokenBucket, now: float) -> list[tuple[bytes, Address]]:
        out = []
        while self._heap and bucket.take(len(self._heap[0][2]), now):
            _, _, data, dest = heapq.heappop(self._heap)
            out.append((data, dest))
        return out

    def wait(self, bucket: TokenBucket, now: float) -> float | None:
        if not self._heap:
            return None
        return max(0.0, bucket.ready_at(len(self._heap[0][2])) - now)


@dataclass(frozen=True, slots=True)
class Received:
    """What `ControlCore.receive` makes of a datagram: replies to send back (unicast to the
    sender), a message to deliver, or the reason it was dropped."""

    replies: tuple[Message, ...] = ()
    deliver: Message | None = None
    dropped: str | None = None


class ControlCore:
    """The sans-IO part of a control-channel endpoint serving the node of `own`."""

    def __init__(self, own: JausId, identification: str = "") -> None:
        self.own = own
        self.identification = identification or f"JAUS component {own}"

    def receive(self, data: bytes) -> Received:
        try:
            message = decode(data, CONTROL_DATAGRAM_MAX - HEADER_SIZE)
        except MessageError as exc:
            return Received(dropped=exc.reason.name.lower())
        if message.source == self.own:
            return Received(dropped="own")
        dest = message.destination
        if not (dest.is_broadcast or dest.same_node(self.own)):
            return Received(dropped="not_for_us")
        spec = SPECS[message.code]
        to_me = dest == self.own or dest.is_broadcast
        if spec.wm:
            # The WM extension travels on the inter-WM channel only: refuse, loudly.
            replies: tuple[Message, ...] = ()
            if spec.kind != Kind.INFORM and not dest.is_broadcast:
                replies = (
                    reject(
                        message.code,
                        message.seq,
                        Reason.WRONG_CHANNEL,
                        "World Model PUBSUB messages go to the Transport Service, not the"
                        " control channel",
                        source=self.own,
                        destination=message.source,
                    ),
                )
            return Received(replies=replies, dropped="wrong_channel")
        if to_me and message.code == Code.QUERY_HEARTBEAT_PULSE:
            return Received(
                replies=(make(Code.REPORT_HEARTBEAT_PULSE, self.own, message.source, message.seq),)
            )
        if to_me and message.code == Code.QUERY_IDENTIFICATION:
            return Received(replies=(identify(self.own, message, self.identification),))
        return Received(deliver=message)


def answers(request: Message, reply: Message) -> bool:
    """True when `reply` answers `request` (code, source and sequence number match)."""
    if reply.code not in REPLIES.get(request.code, ()):
        return False
    if not (request.destination.is_broadcast or reply.source == request.destination):
        return False
    if reply.code == Code.REJECT_REQUEST:
        return bool(reply["request_code"] == request.code and reply["request_seq"] == request.seq)
    return reply.seq == request.seq
