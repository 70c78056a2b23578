"""The gateway's links to TAK (asyncio): a streaming CoT port, a TAK server, the SA mesh.

- `CotServer` (``--listen tcp://HOST:PORT``): TAK clients connect, as to a TAK server's
  streaming port, receive every event the gateway sends and send theirs;
- `TakServerLink` (``--tak-server tcp://HOST:PORT``): one connection out to a TAK server, made
  again (with a growing pause) whenever it drops;
- `MeshLink` (``--mesh udp://GROUP:PORT``): the SA multicast, joined and sent on the
  gateway's interface only (`wm_cot.mesh_socket`).

Each hands what it receives, decoded by `wm_cot.framing`, to one callback, ``received(event,
source)``, and counts what it refused (``malformed``) or could not send. A client that does not
read what it is sent (more than `SEND_BUFFER_MAX` waiting) is dropped: the gateway never
waits on TAK. Nothing here knows the world model.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter
from collections.abc import Callable

from wm_cot.cot import CotError, CotEvent
from wm_cot.framing import StreamDecoder, decode_datagram
from wm_cot.mesh_socket import open_mesh_sockets
from wm_cot.proto import ControlOnly

log = logging.getLogger("wm_cot")

Received = Callable[[CotEvent, str], None]  # (event, where it came from: "tcp", "tak", "mesh")

READ_SIZE = 65536
SEND_BUFFER_MAX = 1024 * 1024  # bytes waiting for one client before it is dropped as slow
STREAM_READ_RATE = 256 * 1024  # bytes/s read from one connection at most (TCP then holds it)
MESH_READ_RATE = 512 * 1024  # bytes/s taken from the mesh at most (beyond: dropped unread)
CLIENTS_MAX = 64
RECONNECT_MIN_S = 1.0
RECONNECT_MAX_S = 30.0


class _Budget:
    """A token bucket of bytes per second (one second's worth of burst)."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.tokens = rate
        self.at = asyncio.get_running_loop().time()

    def _refill(self) -> None:
        now = asyncio.get_running_loop().time()
        self.tokens = min(self.rate, self.tokens + (now - self.at) * self.rate)
        self.at = now

    def take(self, size: int) -> float:
        """Take `size` bytes (in debt if need be); the seconds to wait before reading more."""
        self._refill()
        self.tokens -= size
        return 0.0 if self.tokens >= 0 else -self.tokens / self.rate

    def allow(self, size: int) -> bool:
        """Take `size` bytes if there are that many (else take nothing)."""
        self._refill()
        if self.tokens < size:
            return False
        self.tokens -= size
        return True


class _Stream:
    """One TCP connection carrying CoT both ways."""

    def __init__(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        source: str,
        received: Received,
        counters: Counter[str],
    ) -> None:
        self.reader = reader
        self.writer = writer
        self.source = source
        self.received = received
        self.counters = counters
        self.decoder = StreamDecoder()
        self.budget = _Budget(STREAM_READ_RATE)
        self.allowance = 0  # bytes of the picture sent at connection, beyond SEND_BUFFER_MAX
        peer = writer.get_extra_info("peername")
        self.peer = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)

    def send(self, data: bytes) -> bool:
        """Queue `data`; False (and the connection closed) when the client is too slow."""
        if self.writer.is_closing():
            return False
        transport = self.writer.transport
        if transport.get_write_buffer_size() > SEND_BUFFER_MAX + self.allowance:
            self.counters["clients_dropped_slow"] += 1
            log.warning("dropping %s: it does not read what it is sent", self.peer)
            self.abort()  # (close() would wait for the buffer to drain: it never does)
            return False
        self.writer.write(data)
        self.counters["bytes_sent"] += len(data)
        return True

    async def read_all(self) -> None:
        """Read and hand on events until the connection ends."""
        with contextlib.suppress(ConnectionError, OSError):
            while data := await self.reader.read(READ_SIZE):
                self.counters["bytes_received"] += len(data)
                wait = self.budget.take(len(data))
                if wait > 0:  # a flood: read it no faster (TCP holds the rest at the sender)
                    self.counters["reads_paused"] += 1
                    await asyncio.sleep(wait)
                for item in self.decoder.feed(data):
                    if isinstance(item, ControlOnly):
                        self.counters["control"] += 1  # TAK protocol negotiation: not data
                    elif isinstance(item, CotError):
                        self.counters["malformed"] += 1
                        log.info("%s sent a malformed event: %s", self.peer, item)
                    else:
                        self.counters["events_received"] += 1
                        self.received(item, self.source)
                if self.decoder.closed:
                    log.warning("closing %s: its stream cannot be read as CoT", self.peer)
                    break

    def welcome(self, data: bytes) -> bool:
        """Queue `data` of the picture sent at connection: however large the picture, a
        client is dropped as slow only for what it leaves unread beyond it."""
        self.allowance += len(data)
        return self.send(data)

    def close(self) -> None:
        if not self.writer.is_closing():
            self.writer.close()

    def abort(self) -> None:
        """End the connection now, whatever is still unsent."""
        self.writer.transport.abort()


class CotServer:
    """A streaming CoT port: ``server = await CotServer.start(host, port, received)``."""

    def __init__(self, received: Received, counters: Counter[str]) -> None:
        self.received = received
        self.counters = counters
        self.clients: set[_Stream] = set()
        self.on_connect: Callable[[Callable[[bytes], bool]], None] | None = None
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    @classmethod
    async def start(
        cls, host: str, port: int, received: Received, counters: Counter[str]
    ) -> CotServer:
        server = cls(received, counters)
        server._server = await asyncio.start_server(server._serve, host, port)
        return server

    @property
    def address(self) -> tuple[str, int]:
        assert self._server is not None
        host, port = self._server.sockets[0].getsockname()[:2]
        return host, port

    def broadcast(self, data: bytes) -> None:
        for client in list(self.clients):
            client.send(data)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        stream = _Stream(reader, writer, "tcp", self.received, self.counters)
        if len(self.clients) >= CLIENTS_MAX:
            self.counters["clients_refused"] += 1
            stream.close()
            return
        self.clients.add(stream)
        self.counters["clients_accepted"] += 1
        log.info("TAK client %s connected", stream.peer)
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        try:
            if self.on_connect is not None:
                self.on_connect(stream.welcome)  # what it must see at once
            await stream.read_all()
        finally:
            self.clients.discard(stream)
            stream.close()
            if task is not None:
                self._tasks.discard(task)
            log.info("TAK client %s left", stream.peer)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for client in list(self.clients):
            client.abort()  # each handler then ends by itself (cancelled, asyncio logs errors)
        tasks = set(self._tasks)
        if tasks:
            _, pending = await asyncio.wait(tasks, timeout=2.0)
            for task in pending:
                task.cancel()
            for task in pending:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)


class TakServerLink:
    """A connection out to a TAK server, made again whenever it drops."""

    def __init__(self, host: str, port: int, received: Received, counters: Counter[str]) -> None:
        self.host, self.port = host, port
        self.received = received
        self.counters = counters
        self.on_connect: Callable[[Callable[[bytes], bool]], None] | None = None
        self._stream: _Stream | None = None
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run())

    @property
    def connected(self) -> bool:
        return self._stream is not None

    def send(self, data: bytes) -> None:
        if self._stream is not None:
            self._stream.send(data)

    async def _run(self) -> None:
        pause = RECONNECT_MIN_S
        while True:
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.host, self.port), 10.0
                )
            except (OSError, TimeoutError) as exc:
                self.counters["tak_server_connect_failed"] += 1
                log.warning(
                    "cannot reach the TAK server %s:%d (%s); again in %.0f s",
                    self.host, self.port, exc, pause,
                )  # fmt: skip
                await asyncio.sleep(pause)
                pause = min(RECONNECT_MAX_S, pause * 2)
                continue
            pause = RECONNECT_MIN_S
            self.counters["tak_server_connected"] += 1
            log.info("connected to the TAK server %s:%d", self.host, self.port)
            self._stream = _Stream(reader, writer, "tak", self.received, self.counters)
            try:
                if self.on_connect is not None:
                    self.on_connect(self._stream.welcome)
                await self._stream.read_all()
            finally:
                self._stream.close()
                self._stream = None
            log.warning("the TAK server %s:%d closed the connection", self.host, self.port)
            await asyncio.sleep(pause)

    async def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task


class MeshLink:
    """The SA multicast group: datagrams in (read until empty), events out."""

    def __init__(
        self, group: str, port: int, iface: str, received: Received, counters: Counter[str]
    ) -> None:
        self.group, self.port = group, port
        self.received = received
        self.counters = counters
        self._receive, self._send = open_mesh_sockets(group, port, iface)
        self.budget = _Budget(MESH_READ_RATE)
        asyncio.get_running_loop().add_reader(self._receive.fileno(), self._read)

    def _read(self) -> None:
        for _ in range(256):  # then let the loop breathe
            try:
                data = self._receive.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.counters["mesh_receive_errors"] += 1
                log.warning("mesh receive failed: %s", exc)
                return
            self.counters["bytes_received"] += len(data)
            if not self.budget.allow(len(data)):
                self.counters["mesh_over_budget"] += 1  # a flood: dropped before parsing
                continue
            try:
                event = decode_datagram(data)
            except ControlOnly:
                self.counters["control"] += 1  # a mesh client's TakControl, every minute
                continue
            except CotError as exc:
                self.counters["malformed"] += 1
                log.info("a malformed mesh datagram: %s", exc)
                continue
            self.counters["events_received"] += 1
            self.received(event, "mesh")

    def send(self, data: bytes) -> None:
        try:
            self._send.sendto(data, (self.group, self.port))
            self.counters["bytes_sent"] += len(data)
        except (BlockingIOError, InterruptedError):
            self.counters["mesh_send_dropped"] += 1
        except OSError as exc:
            self.counters["mesh_send_errors"] += 1
            log.warning("mesh send failed: %s", exc)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            asyncio.get_running_loop().remove_reader(self._receive.fileno())
        for sock in (self._receive, self._send):
            with contextlib.suppress(OSError):
                sock.close()
