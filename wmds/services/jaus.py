"""The JAUS-style Transport Service with the World Model PUBSUB extension, and the control channel.

This is the thin asyncio shell; validation and routing decisions are made by the sans-IO core in
`wmds.services.jaus_core`, the message set and wire format live in `wmds.services.jaus_messages`.

- `TransportService`: one node's Transport Service over a live `wmds.aio.Node` (the PUBSUB
  transport *is* the WMDS replication: Subscribe is ``node.subscribe`` plus a watch,
  Publish is the topic's ``put``). Local services `connect` a `LocalComponent`, send it
  messages, and read replies and ReportPublication messages from it. ``subscribers(topic)``
  lists the remote nodes whose beacons announce a subscription to the topic (Figure 2).
- `ControlChannel`: the standard JAUS control channel, a UDP endpoint on its own multicast
  group and port (239.255.70.71:3794, pinned to 127.0.0.1, TTL 1 by default), with its own
  QoS (rate budget, burst, DSCP priority), distinct from the node's WM group and port.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import socket
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

from wmds.aio.errors import NodeError
from wmds.aio.node import Node
from wmds.aio.sockets import DEFAULT_IFACE, NodeSockets, SocketOptions, open_sockets
from wmds.aio.watch import Watch
from wmds.core.errors import ValidationError, WmdsError
from wmds.core.events import KeyChanged
from wmds.core.messages import Address
from wmds.core.pacing import TokenBucket
from wmds.core.record import Entry
from wmds.services import ontology
from wmds.services.jaus_core import (
    CONTROL_DATAGRAM_MAX,
    DEFAULT_CONTROL_GROUP,
    DEFAULT_CONTROL_PORT,
    TEAM_TOPICS,
    TRANSPORT_COMPONENT,
    Action,
    ControlCore,
    Decision,
    Grant,
    Local,
    Permissions,
    Publish,
    QuerySubscribers,
    SendQueue,
    Subscribe,
    TransportCore,
    Unsubscribe,
    answers,
)
from wmds.services.jaus_messages import (
    BROADCAST,
    SEQ_MODULO,
    SPECS,
    Code,
    JausId,
    JausIdError,
    Message,
    Reason,
    encode,
    make,
    parse_node,
)

log = logging.getLogger("wmds.services.jaus")


# -- control channel shell -----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ControlQoS:
    """QoS of the control channel: a rate budget (bytes/s, burst), the queue length, and the
    IP priority (DSCP, default CS6 "network control"; the WM channel sends with DSCP 0)."""

    rate: int = 64_000
    burst: int = 8_000
    queue_limit: int = 256
    dscp: int = 48

    def check(self) -> None:
        if self.rate <= 0 or self.burst < CONTROL_DATAGRAM_MAX:
            raise ValueError(
                f"control rate must be positive and burst at least {CONTROL_DATAGRAM_MAX} bytes"
            )
        if not 0 <= self.dscp <= 63:
            raise ValueError(f"DSCP must be in 0..63, got {self.dscp}")
        if self.queue_limit < 1:
            raise ValueError("the control send queue holds at least one datagram")


@dataclass(frozen=True, slots=True)
class ControlConfig:
    """Where the control channel talks: its own group and port, never the WM node's."""

    iface: str = DEFAULT_IFACE
    group: str = DEFAULT_CONTROL_GROUP
    port: int = DEFAULT_CONTROL_PORT
    ttl: int = 1
    loopback: bool = True
    qos: ControlQoS = field(default_factory=ControlQoS)

    def socket_options(self) -> SocketOptions:
        return SocketOptions(
            iface=self.iface, group=self.group, port=self.port, ttl=self.ttl, loopback=self.loopback
        )


class ControlChannel:
    """A control-channel endpoint for the component (or node transport) `jaus_id`.

    ``async with ControlChannel("1.2.1", config) as ch: report = await ch.request(msg)``.
    Messages to a known peer go unicast to where it was last heard from, others multicast to
    the group. Queries of heartbeat and identification are answered automatically; other
    messages for this node go to `handler` if set, else to `receive()`.
    """

    def __init__(
        self,
        jaus_id: JausId | str,
        config: ControlConfig | None = None,
        *,
        identification: str = "",
        handler: Callable[[Message], None] | None = None,
    ) -> None:
        self.own = JausId.parse(jaus_id)
        self.config = config or ControlConfig()
        self.config.qos.check()
        self.config.socket_options().check()
        self.core = ControlCore(self.own, identification)
        self.handler = handler
        self.bucket = TokenBucket(self.config.qos.rate, self.config.qos.burst)
        self.queue = SendQueue(self.config.qos.queue_limit)
        self.counters: Counter[str] = Counter()
        self._sockets: NodeSockets | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._drain_handle: asyncio.TimerHandle | None = None
        self._inbox: asyncio.Queue[Message] = asyncio.Queue(maxsize=1024)
        self._waiters: list[tuple[Message, asyncio.Future[Message]]] = []
        self._where: dict[JausId, Address] = {}
        self._seq = itertools.count()

    @property
    def group_address(self) -> Address:
        return self.config.group, self.config.port

    @property
    def unicast_address(self) -> Address:
        if self._sockets is None:
            raise NodeError("the control channel is not started")
        return self._sockets.unicast_address

    @property
    def send_socket(self) -> socket.socket:
        if self._sockets is None:
            raise NodeError("the control channel is not started")
        return self._sockets.unicast

    def next_seq(self) -> int:
        return next(self._seq) % SEQ_MODULO

    async def start(self) -> None:
        if self._sockets is not None:
            raise NodeError("the control channel is already started")
        loop = asyncio.get_running_loop()
        sockets = open_sockets(self.config.socket_options())
        tos = self.config.qos.dscp << 2
        with contextlib.suppress(OSError):
            sockets.unicast.setsockopt(socket.IPPROTO_IP, socket.IP_TOS, tos)
        self._loop, self._sockets = loop, sockets
        loop.add_reader(sockets.multicast, self._on_readable, sockets.multicast)
        loop.add_reader(sockets.unicast, self._on_readable, sockets.unicast)

    async def stop(self) -> None:
        sockets, loop = self._sockets, self._loop
        if sockets is None or loop is None:
            return
        self._sockets = None
        if self._drain_handle is not None:
            self._drain_handle.cancel()
            self._drain_handle = None
        for sock in (sockets.multicast, sockets.unicast):
            loop.remove_reader(sock)
        sockets.close()
        for _, future in self._waiters:
            if not future.done():
                future.cancel()
        self._waiters.clear()

    async def __aenter__(self) -> ControlChannel:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.stop()

    # -- sending --

    def send(self, message: Message) -> bool:
        """Queue `message` within the rate budget; False when it cannot go (too large, WM
        message, queue full)."""
        if self._sockets is None:
            raise NodeError("the control channel is not started")
        spec = SPECS.get(message.code)
        if spec is not None and spec.wm:
            self.counters["refused_wm"] += 1
            return False
        data = encode(message)
        if len(data) > CONTROL_DATAGRAM_MAX:
            self.counters["refused_oversize"] += 1
            return False
        dest = self._where.get(message.destination, self.group_address)
        if not self.queue.push(message.priority, data, dest):
            self.counters["dropped_queue_full"] += 1
            return False
        self._drain()
        return True

    async def request(self, message: Message, timeout: float = 2.0) -> Message:
        """Send a query and wait for its reply (matched by code, source and sequence)."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[Message] = loop.create_future()
        entry = (message, future)
        self._waiters.append(entry)
        try:
            if not self.send(message):
                raise NodeError(f"cannot send {message.name} on the control channel")
            return await asyncio.wait_for(future, timeout)
        finally:
            if entry in self._waiters:
                self._waiters.remove(entry)

    async def receive(self, timeout: float | None = None) -> Message:
        return await asyncio.wait_for(self._inbox.get(), timeout)

    def _drain(self) -> None:
        sockets, loop = self._sockets, self._loop
        if sockets is None or loop is None:
            return
        now = loop.time()
        for data, dest in self.queue.pop_ready(self.bucket, now):
            try:
                sockets.unicast.sendto(data, dest)
            except OSError:
                self.counters["send_error"] += 1
            else:
                self.counters["sent"] += 1
        wait = self.queue.wait(self.bucket, now)
        if wait is not None and self._drain_handle is None:
            self.counters["paced"] += 1
            self._drain_handle = loop.call_later(max(wait, 0.001), self._drained)

    def _drained(self) -> None:
        self._drain_handle = None
        self._drain()

    # -- receiving --

    def _on_readable(self, sock: socket.socket) -> None:
        sockets = self._sockets
        if sockets is None:
            return
        own = sockets.unicast_address
        for _ in range(256):
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters["recv_error"] += 1
                break
            if addr[:2] == own:
                self.counters["ignored_own"] += 1
                continue
            self._receive(data, (str(addr[0]), int(addr[1])))

    def _receive(self, data: bytes, addr: Address) -> None:
        result = self.core.receive(data)
        for reply in result.replies:
            self._send_to(reply, addr)
        if result.dropped is not None:
            self.counters[f"dropped_{result.dropped}"] += 1
        message = result.deliver
        if message is None:
            return
        self.counters["received"] += 1
        self._where[message.source] = addr
        for request, future in list(self._waiters):
            if not future.done() and answers(request, message):
                future.set_result(message)
                return
        if self.handler is not None:
            self.handler(message)
            return
        try:
            self._inbox.put_nowait(message)
        except asyncio.QueueFull:
            self.counters["dropped_inbox_full"] += 1

    def _send_to(self, message: Message, addr: Address) -> None:
        data = encode(message)
        if self.queue.push(message.priority, data, addr):
            self._drain()


# -- the Transport Service shell -----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Subscriber:
    """A remote node whose beacons announce it holds a topic."""

    node_id: str
    name: str
    jaus_id: str

    def as_body(self) -> dict[str, str]:
        return {"node_id": self.node_id, "name": self.name, "jaus_id": self.jaus_id}


class LocalComponent:
    """A local service's connection to the Transport Service.

    ``send`` returns the immediate reply (a confirm, a report or a RejectRequest); publications
    for the component's subscriptions arrive in its inbox (``await receive()``).
    """

    def __init__(self, service: TransportService, jaus_id: JausId, inbox_limit: int) -> None:
        self.service = service
        self.id = jaus_id
        self.inbox: asyncio.Queue[Message] = asyncio.Queue(maxsize=inbox_limit)
        self.dropped = 0
        self._seq = itertools.count()

    def next_seq(self) -> int:
        return next(self._seq) % SEQ_MODULO

    def message(self, code: int, destination: JausId | None = None, **body: Any) -> Message:
        """A message from this component (to the Transport Service unless told otherwise)."""
        return make(code, self.id, destination or self.service.id, self.next_seq(), **body)

    def send(self, message: Message | bytes) -> Message | None:
        return self.service.handle(self.id, message)

    def request(self, code: int, destination: JausId | None = None, **body: Any) -> Message | None:
        return self.send(self.message(code, destination, **body))

    def subscribe(self, topic: str, prefix: str = "/", *, initial: bool = True) -> Message | None:
        return self.request(Code.SUBSCRIBE, topic=topic, prefix=prefix, initial=initial)

    def unsubscribe(self, topic: str) -> Message | None:
        return self.request(Code.UNSUBSCRIBE, topic=topic)

    def publish(self, topic: str, key: str, value: dict[str, Any] | None) -> Message | None:
        return self.request(Code.PUBLISH, topic=topic, key=key, value=value)

    async def receive(self, timeout: float | None = None) -> Message:
        return await asyncio.wait_for(self.inbox.get(), timeout)

    def _deliver(self, message: Message) -> None:
        try:
            self.inbox.put_nowait(message)
        except asyncio.QueueFull:
            self.dropped += 1

    def close(self) -> None:
        self.service.disconnect(self)


class TransportService:
    """One node's Transport Service: ``async with TransportService(node, "1.2.1") as ts``.

    The id defaults to the node's configured JAUS id with component `TRANSPORT_COMPONENT`.
    `published` is the team's topic catalogue, `permissions` the permission table (default:
    open), `control` an optional `ControlChannel` for standard JAUS messages, which must use
    another group or port than the node.
    """

    def __init__(
        self,
        node: Node,
        jaus_id: JausId | str | None = None,
        *,
        published: Iterable[str] | None = TEAM_TOPICS,
        permissions: Permissions | None = None,
        control: ControlChannel | None = None,
        inbox_limit: int = 10_000,
    ) -> None:
        if jaus_id is None:
            if not node.config.jaus_id:
                raise JausIdError("the Transport Service needs a JAUS id (or the node's jaus_id)")
            subsystem, node_number = parse_node(node.config.jaus_id)
            jaus_id = JausId(subsystem, node_number, TRANSPORT_COMPONENT)
        self.id = JausId.parse(jaus_id)
        self.node = node
        if control is not None:
            wm = (node.config.group, node.config.port)
            if control.group_address == wm:
                raise ValueError(
                    f"the control channel must not share the WM channel's group and port {wm}"
                )
        self.control = control
        self.core = TransportCore(
            self.id, published=published, permissions=permissions, control=control is not None
        )
        self._inbox_limit = inbox_limit
        self._components: dict[JausId, LocalComponent] = {}
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._ours: set[str] = set()  # topics this service subscribed the node to
        if control is not None and control.handler is None:
            control.handler = self._from_control

    async def __aenter__(self) -> TransportService:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop delivering (the node and the control channel are the caller's to stop)."""
        if self.control is not None and self.control.handler == self._from_control:
            self.control.handler = None
        tasks = list(self._tasks.values())
        self._tasks.clear()
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task

    # -- components --

    def connect(self, jaus_id: JausId | str) -> LocalComponent:
        component = JausId.parse(jaus_id)
        self.core.attach(component)
        local = LocalComponent(self, component, self._inbox_limit)
        self._components[component] = local
        return local

    def disconnect(self, local: LocalComponent) -> None:
        if self._components.get(local.id) is not local:
            return
        del self._components[local.id]
        for topic in self.core.detach(local.id):
            self._release(topic)

    # -- handling --

    def handle(self, sender: JausId, data: Message | bytes) -> Message | None:
        """Validate and carry out one message from `sender`; returns the reply to it."""
        decision = self.core.decide(sender, data)
        action = decision.action
        if action is None:
            return decision.reply
        try:
            reply = self._carry_out(decision, action)
        except (ValidationError, ontology.OntologyError) as exc:  # LimitError too
            return self.core.failed(decision, Reason.INVALID_VALUE, str(exc)).reply
        except (WmdsError, OSError) as exc:  # NodeError, NotSubscribedError, StorageError
            log.warning("the PUBSUB transport failed on %r: %s", decision.request, exc)
            return self.core.failed(decision, Reason.TRANSPORT_FAILURE, str(exc)).reply
        return reply

    def _carry_out(self, decision: Decision, action: Action) -> Message | None:
        node = self.node
        if isinstance(action, Publish):
            self._hold(action.topic, release=False)
            handle = node.topic(action.topic)
            if action.value is None:
                handle.delete(action.key)
            else:
                if action.topic in ontology.TOPICS:  # a topic of the team: its schema holds
                    ontology.check(action.topic, action.key, action.value)
                handle.put(action.key, action.value)
            return decision.reply
        if isinstance(action, Subscribe):
            self._hold(action.topic, release=True)
            self._watch(action.topic)
            self.core.commit(action)
            if action.initial:
                self._initial(action)
            return decision.reply
        if isinstance(action, Unsubscribe):
            self.core.commit(action)
            if action.last:
                self._release(action.topic)
            return decision.reply
        if isinstance(action, QuerySubscribers):
            assert decision.request is not None
            nodes = [s.as_body() for s in self.subscribers(action.topic)]
            return self.core.report_subscribers(decision.request, nodes)
        if isinstance(action, Local):
            self._route(action.message)
            return None
        assert self.control is not None
        if not self.control.send(action.message):
            return self.core.failed(
                decision, Reason.TRANSPORT_FAILURE, "the control channel refused the message"
            ).reply
        return None

    def _hold(self, topic: str, *, release: bool) -> None:
        """Make the node store (and so replicate) `topic`. A topic held for a subscription
        only is released with its last local subscriber; one published through this service
        stays held (the node keeps what it published)."""
        node = self.node
        if topic not in node.topics:
            node.subscribe(topic)
            if release and not node.subscribes_all:
                self._ours.add(topic)
        elif not release:
            self._ours.discard(topic)

    def _release(self, topic: str) -> None:
        task = self._tasks.pop(topic, None)
        if task is not None:
            task.cancel()
        if topic in self._ours:
            self._ours.discard(topic)
            if self.node.started:
                self.node.unsubscribe(topic)

    def _watch(self, topic: str) -> None:
        if topic in self._tasks:
            return
        watch = self.node.topic(topic).watch("/")
        self._tasks[topic] = asyncio.get_running_loop().create_task(
            self._pump(topic, watch), name=f"jaus-deliver-{topic}"
        )

    async def _pump(self, topic: str, watch: Watch) -> None:
        try:
            async for change in watch:
                self._deliver_change(change)
        finally:
            watch.close()

    def _deliver_change(self, change: KeyChanged) -> None:
        for message in self._publication(change.topic, change.key, change.entry, change.local):
            self._route(message)

    def _publication(
        self, topic: str, key: str, entry: Entry | None, local: bool, only: JausId | None = None
    ) -> list[Message]:
        if entry is None:
            return self.core.deliveries(topic, key, None, origin="", local=local, only=only)
        return self.core.deliveries(
            topic,
            key,
            entry.value,
            origin=entry.winner.dot.node,
            local=local,
            conflict=entry.conflict,
            only=only,
        )

    def _initial(self, action: Subscribe) -> None:
        handle = self.node.topic(action.topic)
        for key in handle.keys(action.prefix):
            entry = handle.get(key)
            if entry is None or entry.deleted:
                continue
            for message in self._publication(action.topic, key, entry, False, action.component):
                self._route(message)

    def _route(self, message: Message) -> None:
        local = self._components.get(message.destination)
        if local is not None:
            local._deliver(message)

    def _from_control(self, message: Message) -> None:
        """A standard JAUS message from the control channel for a component of this node."""
        local = self._components.get(message.destination)
        if local is not None:
            local._deliver(message)
        elif message.destination.is_broadcast:
            for component in self._components.values():
                component._deliver(message)

    # -- the publisher's view (Figure 2) --

    def subscribers(self, topic: str) -> list[Subscriber]:
        """Remote nodes whose beacons announce they hold `topic` (their subscription reached
        this node through inter-WM communications)."""
        return sorted(
            (
                Subscriber(peer.node_id, peer.name, peer.jaus_id)
                for peer in self.node.replica.peers()
                if topic in peer.topics
            ),
            key=lambda s: s.node_id,
        )

    def channels(self) -> dict[str, dict[str, Any]]:
        """The two channels and their QoS, for display and for checking they are apart."""
        config = self.node.config
        out: dict[str, dict[str, Any]] = {
            "wm": {
                "group": config.group,
                "port": config.port,
                "iface": config.iface,
                "ttl": config.ttl,
                "budget": config.budget,
                "priorities": dict(self.node.replica.config.priorities),
            }
        }
        if self.control is not None:
            c = self.control.config
            out["control"] = {
                "group": c.group,
                "port": c.port,
                "iface": c.iface,
                "ttl": c.ttl,
                "budget": c.qos.rate,
                "burst": c.qos.burst,
                "dscp": c.qos.dscp,
            }
        return out


__all__ = [
    "BROADCAST",
    "Code",
    "ControlChannel",
    "ControlConfig",
    "ControlCore",
    "ControlQoS",
    "Decision",
    "Grant",
    "JausId",
    "Local",
    "LocalComponent",
    "Message",
    "Permissions",
    "Reason",
    "SendQueue",
    "Subscriber",
    "TransportCore",
    "TransportService",
    "answers",
]
