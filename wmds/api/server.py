"""`RestServer`: the REST app served by uvicorn as a task inside the running event loop.

The node and its REST interface share one loop (and one thread), so route handlers call the
node directly. This module owns the listening socket (bound here, so a port in use is a clear
`RestError` instead of uvicorn's ``sys.exit``), the uvicorn configuration (no logging setup:
``log_config=None``, no access log, no lifespan, and no signal handlers of its own: the
program that runs the loop owns SIGINT and SIGTERM), and a clean stop that first ends the
open watch streams.

It also keeps the server up under abuse:

* **connections** (`ConnectionGuard`, in uvicorn's h11 protocol): a connection must send its
  request head within `HEADER_TIMEOUT_S` of connecting (or of its previous answer), idle
  keep-alive connections close after `KEEPALIVE_IDLE_S`, and at most `connections_max` stay
  open (`CONNECTIONS_MAX`, lowered to fit the open-files limit with the `ACCEPT_BATCH`
  accepted a turn, so that accepting never runs out of descriptors): past it, the oldest
  connection still waiting for a request head is closed to admit the new one, so half-open
  connections cannot lock legitimate clients out (uvicorn's ``limit_concurrency`` backs
  this up);
* **accept errors** (out of file descriptors): counted, and logged at most once a second
  instead of a traceback per attempt;
* **the Host header**: on a loopback bind, a request whose ``Host`` is not a loopback name
  or address is refused (421, one line; `wmds.api.auth.host_is_loopback`), against DNS
  rebinding;
* **the event loop**: a monitor measures how late a 10 ms timer fires (its longest lag, and
  the longest of each of the last `LAG_SECONDS_KEPT` seconds), shown with the rest in
  ``GET /api/v1/node`` (``rest``).

`raise_open_files_limit` lifts the soft RLIMIT_NOFILE to the hard one (`wmds run` calls it).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import logging
import resource
import socket
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from types import TracebackType
from typing import Any

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from wmds.api.auth import host_is_loopback, is_loopback_address
from wmds.core.errors import WmdsError

log = logging.getLogger("wmds.api")

DEFAULT_HOST = "127.0.0.1"
GRACEFUL_S = 2.0  # s the server waits for open requests when stopping
HEADER_TIMEOUT_S = 10.0  # s a connection has to send a whole request head
KEEPALIVE_IDLE_S = 5  # s an idle keep-alive connection stays open (uvicorn's, whole seconds)
CONNECTIONS_MAX = 2048  # TCP connections kept open at most
ACCEPT_BATCH = 32  # connections asyncio accepts in one turn of the loop (its "backlog")
LISTEN_BACKLOG = 2048  # connections the kernel queues for the server to accept
FD_RESERVE = 64  # file descriptors left to the node (store, sockets, logs) below the limit
LOG_EVERY_S = 1.0  # s between two log lines about refused or failed connections
SWEEP_BATCH = 64  # connections dropped for a late request head per turn of the loop
LAG_PERIOD_S = 0.01  # s between two wake-ups of the loop monitor
LAG_SECONDS_KEPT = 120  # the per-second maxima of the loop's lag kept (the latest seconds)
_ACCEPT_ERRNOS = frozenset({errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM})


class RestError(WmdsError):
    """The REST interface cannot be served (address not local, port in use)."""


class _QuietServer(uvicorn.Server):
    """A uvicorn server that leaves the process's signal handlers alone."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield

    def install_signal_handlers(self) -> None:  # uvicorn < 0.29
        pass


def raise_open_files_limit() -> tuple[int, int]:
    """Lift the soft limit of open files to the hard one; (soft before, soft now)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or hard > soft:
        target = hard if hard != resource.RLIM_INFINITY else max(soft, 1 << 20)
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
    return soft, resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def connection_limits(wanted: int = CONNECTIONS_MAX) -> int:
    """The connections kept open at most, `wanted` lowered to fit the soft limit of open files.

    asyncio accepts up to `ACCEPT_BATCH` connections a turn before the guard can shed any, and
    a connection shed frees its descriptor a turn later, so ``connections + 2 ACCEPT_BATCH +
    FD_RESERVE`` must fit: the server's own connections never exhaust the process's
    descriptors (accept would fail with EMFILE)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return wanted
    return max(16, min(wanted, soft - FD_RESERVE - 2 * ACCEPT_BATCH))


class _RateLog:
    """A warning at most every `LOG_EVERY_S`, saying how many times it happened meanwhile."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.count = 0
        self._unlogged = 0
        self._last = float("-inf")

    def hit(self, detail: str) -> None:
        self.count += 1
        self._unlogged += 1
        now = time.monotonic()
        if now - self._last >= LOG_EVERY_S:
            times = f" ({self._unlogged} times since the last report)" if self._unlogged > 1 else ""
            log.warning("REST: %s: %s%s", self.what, detail, times)
            self._last, self._unlogged = now, 0


class ServerStats:
    """What `RestServer` counts; the app shows it in ``GET /api/v1/node`` (``rest``)."""

    def __init__(self, address: str, loopback: bool, connections_max: int) -> None:
        self.address = address
        self.loopback = loopback
        self.connections_max = connections_max
        self.connections = 0
        self.shed = _RateLog("too many connections, closed the oldest unfinished one")
        self.header_timeouts = 0
        self.accept = _RateLog("cannot accept a connection")
        self.hosts = _RateLog("refused a request whose Host is not loopback (DNS rebinding?)")
        self.started = time.monotonic()
        self.loop_lag_max_ms = 0.0
        self.lag_seconds: deque[float] = deque(maxlen=LAG_SECONDS_KEPT)  # the latest last
        self._second = 0

    def uptime(self) -> float:
        return time.monotonic() - self.started

    def lag(self, ms: float) -> None:
        """A wake-up of the loop monitor `ms` late (counted in the second it ended in)."""
        self.loop_lag_max_ms = max(self.loop_lag_max_ms, ms)
        second = int(self.uptime())
        if not self.lag_seconds or second > self._second:
            for _ in range(min(second - self._second, LAG_SECONDS_KEPT) - 1):
                self.lag_seconds.append(ms)  # seconds without a wake-up: inside this stall
            self.lag_seconds.append(ms)
            self._second = second
        else:
            self.lag_seconds[-1] = max(self.lag_seconds[-1], ms)

    def as_json(self) -> dict[str, Any]:
        return {
            "address": self.address,
            "loopback": self.loopback,
            "connections": self.connections,
            "connections_max": self.connections_max,
            "connections_shed": self.shed.count,
            "header_timeouts": self.header_timeouts,
            "accept_errors": self.accept.count,
            "hosts_refused": self.hosts.count,
            "uptime_s": round(self.uptime(), 3),
            "loop_lag_max_ms": round(self.loop_lag_max_ms, 1),
            "loop_lag_per_s_ms": [round(ms, 1) for ms in self.lag_seconds],
        }


class ConnectionGuard:
    """The connections of one server: a deadline for each request head, a cap on how many
    stay open (shedding the oldest one that waits for a request head), and a way for the app
    to drop one (a watch stream whose client stopped reading)."""

    def __init__(self, stats: ServerStats, *, connections_max: int, header_timeout: float):
        self.stats = stats
        self.connections_max = connections_max
        self.header_timeout = header_timeout
        self.open: set[GuardedH11Protocol] = set()
        self.waiting: OrderedDict[GuardedH11Protocol, None] = OrderedDict()  # oldest first
        self.by_client: dict[tuple[str, int], GuardedH11Protocol] = {}
        self.expired: deque[GuardedH11Protocol] = deque()
        self._sweeping = False

    def protocol_class(self) -> type[GuardedH11Protocol]:
        return type("WmdsH11Protocol", (GuardedH11Protocol,), {"guard": self})

    def opened(self, protocol: GuardedH11Protocol) -> None:
        self.open.add(protocol)
        if protocol.client is not None:
            self.by_client[protocol.client] = protocol
        while len(self.open) > self.connections_max:
            victim = next(iter(self.waiting), protocol)
            self.stats.shed.hit(f"{len(self.open)} open, at most {self.connections_max}")
            victim.drop()
            if victim is protocol:
                break
        self.stats.connections = len(self.open)

    def closed(self, protocol: GuardedH11Protocol) -> None:
        self.open.discard(protocol)
        self.waiting.pop(protocol, None)
        if protocol.client is not None and self.by_client.get(protocol.client) is protocol:
            del self.by_client[protocol.client]
        self.stats.connections = len(self.open)

    def expire(self, protocol: GuardedH11Protocol) -> None:
        """Drop `protocol` (its request head is late), at most `SWEEP_BATCH` a loop turn: the
        connections of a burst time out together, and closing a thousand at once would stall
        the loop for tens of milliseconds."""
        self.expired.append(protocol)
        if not self._sweeping:
            self._sweeping = True
            protocol.loop.call_soon(self._sweep, protocol.loop)

    def _sweep(self, loop: asyncio.AbstractEventLoop) -> None:
        for _ in range(min(SWEEP_BATCH, len(self.expired))):
            protocol = self.expired.popleft()
            if protocol.conn.their_state is h11.IDLE and protocol in self.open:
                self.stats.header_timeouts += 1
                protocol.drop()
        if self.expired:
            loop.call_soon(self._sweep, loop)
        else:
            self._sweeping = False

    def abort(self, scope: dict[str, Any]) -> bool:
        """Drop the connection of a request now (by its scope's client address)."""
        client = scope.get("client")
        protocol = self.by_client.get(tuple(client)) if client else None  # type: ignore[arg-type]
        if protocol is None:
            return False
        protocol.drop()
        return True


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol, under a `ConnectionGuard` (set on the subclass it makes)."""

    guard: ConnectionGuard

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._head_timer: asyncio.TimerHandle | None = None
        self._await_head()
        self.guard.opened(self)

    def connection_lost(self, exc: Exception | None) -> None:
        self._got_head()
        self.guard.closed(self)
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self.conn.their_state is not h11.IDLE:
            self._got_head()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
            self._await_head()

    def _await_head(self) -> None:
        if getattr(self, "_head_timer", None) is None:
            self._head_timer = self.loop.call_later(self.guard.header_timeout, self._too_slow)
        self.guard.waiting[self] = None

    def _got_head(self) -> None:
        timer = getattr(self, "_head_timer", None)
        if timer is not None:
            timer.cancel()
            self._head_timer = None
        self.guard.waiting.pop(self, None)

    def _too_slow(self) -> None:
        self._head_timer = None
        if self.conn.their_state is h11.IDLE:
            self.guard.expire(self)

    def drop(self) -> None:
        """Close the connection now, without flushing what waits to be sent."""
        self._got_head()
        self.guard.closed(self)
        if not self.transport.is_closing():
            self.transport.abort()


class HostGuard:
    """Refuse (421, one line) requests whose ``Host`` header is not a loopback name or
    address: the app of a loopback bind (`RestServer` wraps it)."""

    def __init__(self, app: Any, stats: ServerStats, url: str) -> None:
        self.app = app
        self.stats = stats
        self.url = url

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            host = next((v for k, v in scope.get("headers", ()) if k == b"host"), None)
            if host is not None and not host_is_loopback(host.decode("latin-1")):
                shown = host.decode("latin-1")[:80]
                self.stats.hosts.hit(f"Host {shown!r}")
                message = (
                    f"refused: Host {shown!r} is not this node's address; it serves only"
                    f" local clients, at {self.url} (a guard against DNS rebinding)"
                )
                await _json_answer(send, 421, {"error": message})
                return
        await self.app(scope, receive, send)


async def _json_answer(send: Any, status: int, body: dict[str, Any]) -> None:
    data = json.dumps(body).encode("utf-8")
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(data)).encode("ascii")),
    ]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": data})


async def _monitor_loop(stats: ServerStats, period: float = LAG_PERIOD_S) -> None:
    """Record how late the loop wakes a `period` timer (its stalls), until cancelled."""
    loop = asyncio.get_running_loop()
    expected = loop.time() + period
    while True:
        await asyncio.sleep(period)
        now = loop.time()
        stats.lag(max(0.0, now - expected) * 1000.0)
        expected = now + period


def format_url(host: str, port: int) -> str:
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def bind_socket(host: str, port: int) -> socket.socket:
    """A TCP socket bound to (host, port) (0: any free port), not yet listening."""
    if not 0 <= port <= 65535:
        raise RestError(f"REST port must be in 0..65535 (0: any free port), got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise RestError(f"cannot serve REST on {host}:{port}: {exc.strerror}") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
    except OSError as exc:
        sock.close()
        hint = (
            " (choose another port, or 0 for any free one)"
            if exc.errno == errno.EADDRINUSE
            else " (use an address of this machine, e.g. 127.0.0.1)"
        )
        raise RestError(
            f"cannot serve REST on {host}:{port}: {exc.strerror or exc}{hint}"
        ) from None
    sock.setblocking(False)
    return sock


class RestServer:
    """``async with RestServer(app, "127.0.0.1", 0) as server: print(server.url)``.

    `start()` returns once the server accepts connections; `port` is then the bound port
    (the one picked when 0 was asked). `stop()` ends the watch streams of apps made by
    `wmds.api.create_app`, then stops uvicorn, waiting at most `graceful` seconds for
    requests in progress.

    `connections_max` (default `CONNECTIONS_MAX`; lowered to fit the open-files limit),
    `header_timeout` and `keepalive_idle` bound the connections (see the module's text).
    While it runs, the server handles the loop's accept errors (counted, logged at most once
    a second) and monitors the loop's stalls; `stats` is what it counts.
    """

    def __init__(
        self,
        app: Any,
        host: str = DEFAULT_HOST,
        port: int = 0,
        *,
        graceful: float = GRACEFUL_S,
        connections_max: int | None = None,
        header_timeout: float = HEADER_TIMEOUT_S,
        keepalive_idle: int = KEEPALIVE_IDLE_S,
    ) -> None:
        self.app = app
        self.host = host
        self.requested_port = port
        self.graceful = graceful
        self.port = port
        self.connections_max = connections_max
        self.header_timeout = header_timeout
        self.keepalive_idle = keepalive_idle
        self.loopback = is_loopback_address(host)
        self.stats: ServerStats | None = None
        self._server: _QuietServer | None = None
        self._task: asyncio.Task[None] | None = None
        self._monitor: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._previous_handler: Any = None

    @property
    def url(self) -> str:
        return format_url(self.host, self.port)

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    async def start(self) -> str:
        if self._task is not None:
            raise RestError("the REST server was already started")
        sock = bind_socket(self.host, self.requested_port)
        self.port = int(sock.getsockname()[1])
        cap = connection_limits(self.connections_max or CONNECTIONS_MAX)
        stats = self.stats = ServerStats(f"{self.host}:{self.port}", self.loopback, cap)
        guard = ConnectionGuard(stats, connections_max=cap, header_timeout=self.header_timeout)
        served = HostGuard(self.app, stats, self.url) if self.loopback else self.app
        config = uvicorn.Config(
            served,
            host=self.host,
            port=self.requested_port,
            http=guard.protocol_class(),
            log_config=None,
            access_log=False,
            lifespan="off",
            timeout_graceful_shutdown=max(0.1, self.graceful),  # type: ignore[arg-type]
            timeout_keep_alive=self.keepalive_idle,
            limit_concurrency=cap + 1,  # a backstop: the guard keeps at most `cap` open
            backlog=ACCEPT_BATCH,  # asyncio accepts this many per turn (and listens with it)
        )
        state = getattr(self.app, "state", None)
        if state is not None:
            state.server_stats = stats
            hub = getattr(state, "watches", None)
            if hub is not None:
                hub.abort_connection = guard.abort
        loop = self._loop = asyncio.get_running_loop()
        self._previous_handler = loop.get_exception_handler()
        loop.set_exception_handler(self._on_loop_exception)
        server = _QuietServer(config)
        self._server = server
        self._task = asyncio.create_task(server.serve(sockets=[sock]), name="wmds-rest")
        while not server.started:
            if self._task.done():
                sock.close()
                self._restore_handler()
                exc = self._task.exception()
                raise RestError(f"the REST server did not start: {exc!r}")
            await asyncio.sleep(0.01)
        # asyncio listened with its accept batch: let the kernel queue more than that (a burst
        # of connections waits there, accepted a batch per turn, instead of retrying SYNs).
        sock.listen(LISTEN_BACKLOG)
        self.port = int(server.servers[0].sockets[0].getsockname()[1])
        stats.started = time.monotonic()
        self._monitor = asyncio.create_task(_monitor_loop(stats), name="wmds-rest-loop-monitor")
        return self.url

    def _on_loop_exception(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        message = str(context.get("message", ""))
        stats = self.stats
        if (
            stats is not None
            and isinstance(exc, OSError)
            and exc.errno in _ACCEPT_ERRNOS
            and "accept" in message
        ):
            stats.accept.hit(
                f"{exc.strerror or exc}, with {stats.connections} connections open (raise the"
                " limit of open files: ulimit -n)"
            )
            return
        if self._previous_handler is not None:
            self._previous_handler(loop, context)
        else:
            loop.default_exception_handler(context)

    def _restore_handler(self) -> None:
        loop = self._loop
        if loop is not None and loop.get_exception_handler() == self._on_loop_exception:
            loop.set_exception_handler(self._previous_handler)

    async def stop(self) -> None:
        server, task = self._server, self._task
        if server is None or task is None:
            return
        close_streams = getattr(getattr(self.app, "state", None), "close_streams", None)
        if close_streams is not None:
            await close_streams()
        server.should_exit = True
        with contextlib.suppress(asyncio.CancelledError):
            try:
                await asyncio.wait_for(asyncio.shield(task), self.graceful + 2.0)
            except TimeoutError:
                server.force_exit = True
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
        if self._monitor is not None:
            self._monitor.cancel()
            await asyncio.gather(self._monitor, return_exceptions=True)
        self._restore_handler()

    async def wait(self) -> None:
        """Until the server task ends (it only ends by itself when it fails)."""
        if self._task is not None:
            await asyncio.shield(self._task)

    async def __aenter__(self) -> RestServer:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.stop()
