"""`RestServer`: the REST app served by uvicorn as a task inside the running event loop.

The node and its REST interface share one loop (and one thread), so route handlers call the
node directly. This module owns the listening socket (bound here, so a port in use is a clear
`RestError` instead of uvicorn's ``sys.exit``), the uvicorn configuration (no logging setup:
``log_config=None``, no access log, no lifespan, and no signal handlers of its own: the
program that runs the loop owns SIGINT and SIGTERM), and a clean stop that first ends the
open watch streams.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import socket
from collections.abc import Iterator
from types import TracebackType
from typing import Any

import uvicorn

from wmds.core.errors import WmdsError

DEFAULT_HOST = "127.0.0.1"
GRACEFUL_S = 2.0  # s the server waits for open requests when stopping


class RestError(WmdsError):
    """The REST interface cannot be served (address not local, port in use)."""


class _QuietServer(uvicorn.Server):
    """A uvicorn server that leaves the process's signal handlers alone."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield

    def install_signal_handlers(self) -> None:  # uvicorn < 0.29
        pass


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
    """

    def __init__(
        self, app: Any, host: str = DEFAULT_HOST, port: int = 0, *, graceful: float = GRACEFUL_S
    ) -> None:
        self.app = app
        self.host = host
        self.requested_port = port
        self.graceful = graceful
        self.port = port
        self._server: _QuietServer | None = None
        self._task: asyncio.Task[None] | None = None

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
        config = uvicorn.Config(
            self.app,
            host=self.host,
            port=self.requested_port,
            log_config=None,
            access_log=False,
            lifespan="off",
            timeout_graceful_shutdown=max(0.1, self.graceful),
        )
        server = _QuietServer(config)
        self._server = server
        self._task = asyncio.create_task(server.serve(sockets=[sock]), name="wmds-rest")
        while not server.started:
            if self._task.done():
                sock.close()
                exc = self._task.exception()
                raise RestError(f"the REST server did not start: {exc!r}")
            await asyncio.sleep(0.01)
        self.port = int(server.servers[0].sockets[0].getsockname()[1])
        return self.url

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
