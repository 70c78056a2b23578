"""`wm-console --serve HOST:PORT`: the console in a web browser, through `textual-serve`.

The web server runs here; every browser that opens the page gets a console process of its own
(``wm-console`` with the same arguments minus ``--serve``), driven over a WebSocket and shown
by xterm.js. Closing the tab, or a tablet going to sleep, ends that process; reloading the page
starts a new one.

**Sessions.** ``--serve`` requires ``--attach DIR|URL``: the consoles attach to a node that runs
on its own (``wmds run``), through its REST API. An embedded node would start and stop with
each page load (its member leaving and rejoining the team whenever a tablet sleeps), and two
browsers would start two nodes over one data directory, which the node refuses (or, with two
data directories, two nodes of one member). Attached, the node keeps its place in the team
between browser sessions, and any number of browsers may open the page at once, each a console
over the same node (the node serialises their writes; each reads the same world model).

**Who can drive it.** Only a port, or a loopback HOST, serves this machine only (127.0.0.1 by
default). Any other address serves everyone who can reach it, with no password, as the
member whose credential the node holds: `check_exposure` says so loudly at start. Two checks
guard even loopback: a page must be asked for by a loopback name (``Host: 127.0.0.1:PORT``, not
a DNS name that a hostile page rebinds to 127.0.0.1), and the WebSocket refuses an ``Origin``
other than the page's own, so no other web site open in the same browser can drive the
console.

Differences from textual-serve's own `Server`: the page's URLs come from the request's Host
(a tablet reaches ``http://10.0.0.5:8000`` even when the server binds 0.0.0.0), the page loads
nothing from the internet (textual-serve's template links a Google font; the font is also
served locally, and a field network may have no internet), each console is started without a
shell, and a console that does not quit within `QUIT_GRACE` after its browser left (or the
server stops: Ctrl+C, SIGTERM, SIGHUP) is terminated, then killed, never left running.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import re
import shlex
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # textual-serve (aiohttp) is imported only when serving
    from aiohttp import web

PROG = "wm-console"
SERVE_OPTION = "--serve"
DEFAULT_HOST = "127.0.0.1"
LOOPBACK_NAMES = ("localhost",)
SERVER_PID_ENV = "WM_CONSOLE_SERVER_PID"  # a browser's console ends when this process does
QUIT_GRACE = 5.0  # seconds a console has to quit after its browser left, then it is terminated
KILL_GRACE = 2.0  # seconds after SIGTERM, then SIGKILL
_GOOGLE_FONT = re.compile(r"<link[^>]*fonts\.googleapis\.com[^>]*>\s*", re.IGNORECASE)

SERVE_HELP = (
    "serve this console to web browsers at HOST:PORT (a port alone: 127.0.0.1, this machine"
    " only), e.g. for a tablet; needs --attach (every browser gets its own console over that"
    " running node, which stays in the team when a tablet sleeps). Another address than"
    " loopback lets anyone who reaches it drive the console as the node's member, with no"
    " password"
)


@dataclass(frozen=True)
class ServeAddress:
    """Where ``--serve`` listens."""

    host: str
    port: int

    @property
    def loopback(self) -> bool:
        if self.host.lower() in LOOPBACK_NAMES:
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False  # a host name: it may resolve to anything

    @property
    def netloc(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"

    @property
    def url(self) -> str:
        return f"http://{self.netloc}/"

    @property
    def where(self) -> str:
        """Where browsers find it, for people."""
        try:
            everywhere = ipaddress.ip_address(self.host).is_unspecified
        except ValueError:
            everywhere = False
        if everywhere:
            return f"http://ADDRESS:{self.port}/ (every interface: ADDRESS is this machine's)"
        return self.url


def serve_address(text: str) -> ServeAddress:
    """The argparse type of ``--serve``: HOST:PORT, [IPv6]:PORT, or PORT (on 127.0.0.1)."""
    example = "give HOST:PORT or PORT, e.g. 8000 (this machine only) or 0.0.0.0:8000"
    body = text.strip()
    host, sep, port_text = body.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HOST, body
    elif host.startswith("["):
        if not host.endswith("]"):
            raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT ({example})")
        host = host[1:-1]
    elif ":" in host:
        raise argparse.ArgumentTypeError(f"{text!r}: write an IPv6 address as [ADDR]:PORT")
    host = host or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT ({example})") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} of {text!r} is not in 1..65535")
    if any(char.isspace() or char in "/?#@" for char in host):
        raise argparse.ArgumentTypeError(f"{host!r} is not a host name or address ({example})")
    return ServeAddress(host, port)


def serve_requirement(args: argparse.Namespace) -> str | None:
    """Why these arguments cannot serve (one line), or None."""
    if getattr(args, "serve", None) is not None and not args.attach:
        return (
            "--serve needs --attach DIR|URL: start the member's node first (wmds run"
            " --credential FILE --data DIR), then serve consoles attached to it; every browser"
            " gets its own console, and an embedded node per browser would fight over one"
            " data directory"
        )
    return None


def console_command(
    argv: Sequence[str], parser: argparse.ArgumentParser, executable: str | None = None
) -> list[str]:
    """The command of one browser's console: `console_main` (``python -m wm_console.serve``)
    with `argv` minus ``--serve`` (``--serve X``, ``--serve=X`` or an abbreviation argparse
    takes for it)."""
    long_options = {
        option
        for action in parser._actions  # the option strings argparse resolves prefixes among
        for option in action.option_strings
        if option.startswith("--")
    }

    def is_serve(token: str) -> bool:
        name = token.split("=", 1)[0]
        if name == SERVE_OPTION:
            return True
        if len(name) < 3 or not SERVE_OPTION.startswith(name) or name in long_options:
            return False
        return [option for option in long_options if option.startswith(name)] == [SERVE_OPTION]

    kept: list[str] = []
    tokens = iter(argv)
    for token in tokens:
        if token == "--":
            kept.append(token)
            kept.extend(tokens)
            break
        if token.startswith("--") and is_serve(token):
            if "=" not in token:
                next(tokens, None)  # its value
            continue
        kept.append(token)
    return [executable or sys.executable, "-m", "wm_console.serve", *kept]


def check_exposure(address: ServeAddress, member: str) -> str | None:
    """The warning for an address other than loopback (one line), or None."""
    if address.loopback:
        return None
    return (
        f"serving on {address.netloc}, not loopback: anyone who can reach this address drives"
        f" this console as {member}, with no password. Serve only on the team's own network,"
        " or serve 127.0.0.1 and reach it through an SSH tunnel (see the user guide)"
    )


def fail(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)


def note(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def attached_member(attach: str) -> str:
    """Reach the node once, so a wrong --attach is one line now rather than one per browser;
    return how it names its member (raises `RestStoreError`)."""
    from wmds.api.client import RestStore

    how = "give its data directory or node.json with --attach DIR"
    with RestStore(attach, token_how=how) as store:
        member = store.member
        if member is not None:
            return f"member {member.name} ({member.role}) of node {store.node_id}"
        return f"node {store.name} ({store.role}, development mode: no credential)"


def serve(args: argparse.Namespace, argv: Sequence[str], parser: argparse.ArgumentParser) -> int:
    """Run the web server until Ctrl+C, SIGTERM or SIGHUP; the exit status."""
    from wmds.api.client import RestStoreError

    address: ServeAddress = args.serve
    try:
        member = attached_member(args.attach)
    except RestStoreError as exc:
        fail(str(exc))
        return 1
    command = console_command(argv, parser)
    _, server_class = _server_classes()
    server = server_class(command, address, title=f"wm-console: {args.role} {args.name}")
    warning = check_exposure(address, member)

    def announce() -> None:  # once it listens
        if warning:
            note(f"warning: {warning}")
        note(f"serving the {args.role} console of {member} at {address.where}")
        note(f"each browser runs: {shlex.join(command)}")
        note("Ctrl+C stops the server and every console it started")

    try:
        server.run(announce)
    except OSError as exc:  # the address is taken or not this machine's
        reason = os.strerror(exc.errno) if exc.errno else str(exc)
        fail(f"cannot serve on {address.netloc}: {reason}")
        return 1
    return 0


def _server_classes() -> tuple[type, type]:
    """`textual_serve`'s classes extended here (imported on first use: aiohttp is heavy)."""
    import asyncio
    import contextlib
    import logging
    from urllib.parse import urlsplit

    import aiohttp_jinja2
    from aiohttp import web
    from aiohttp.web_runner import GracefulExit
    from rich.console import Console
    from textual_serve.app_service import AppService
    from textual_serve.server import Server, to_int

    log = logging.getLogger("textual-serve")

    class ConsoleProcess(AppService):
        """One browser's console process: started without a shell, always reaped."""

        def __init__(self, argv: list[str], **kw: Any) -> None:
            super().__init__(shlex.join(argv), **kw)
            self._argv = argv
            self._stopping: asyncio.Future[None] | None = None

        async def _open_app_process(self, width: int = 80, height: int = 24) -> Any:
            environment = self._build_environment(width=width, height=height)
            environment[SERVER_PID_ENV] = str(os.getpid())
            pipe = asyncio.subprocess.PIPE
            self._process = process = await asyncio.create_subprocess_exec(
                *self._argv, stdin=pipe, stdout=pipe, stderr=pipe, env=environment
            )
            self._stdin = process.stdin
            return process

        async def stop(self) -> None:
            """Ask the console to quit; terminate it after `QUIT_GRACE`, kill it after
            `KILL_GRACE` more. Its browser's handler and the server's shutdown may both ask:
            one stop runs, both wait for it."""
            if self._stopping is None:
                self._stopping = asyncio.ensure_future(self._stop())
            await asyncio.shield(self._stopping)

        async def _stop(self) -> None:
            task, self._task = self._task, None
            if task is not None:
                await self._download_manager.cancel_app_downloads(
                    app_service_id=self.app_service_id
                )
                await self.send_meta({"type": "quit"})
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(asyncio.shield(task), QUIT_GRACE)
            await self._reap()
            if task is not None:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(task, KILL_GRACE)  # its output ends with it

        async def _reap(self) -> None:
            process = self._process
            if process is None or process.returncode is not None:
                return
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(process.wait(), 0.5)
                return
            log.warning("console %s did not quit: terminating it", process.pid)
            with contextlib.suppress(ProcessLookupError):
                process.terminate()
            try:
                await asyncio.wait_for(process.wait(), KILL_GRACE)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    process.kill()
                await process.wait()

    class ConsoleServer(Server):
        """textual-serve's `Server`, for consoles (see the module's docstring)."""

        def __init__(self, command: list[str], address: ServeAddress, *, title: str) -> None:
            super().__init__(shlex.join(command), host=address.host, port=address.port)
            self.argv = command
            self.address = address
            self.title = title
            self.console = Console(stderr=True)
            self.services: set[ConsoleProcess] = set()

        def _refusal(self, request: web.Request, *, websocket: bool) -> web.Response | None:
            host = request.host.lower()
            if self.address.loopback:
                port = self.address.port
                names = {self.address.netloc.lower()} | {
                    f"{name}:{port}" for name in ("127.0.0.1", "localhost", "[::1]")
                }
                if host not in names:
                    return web.Response(
                        status=403,
                        text=f"this console answers only at {self.address.url}"
                        f" (asked for as {request.host!r})\n",
                    )
            origin = request.headers.get("Origin")
            if websocket and origin is not None and urlsplit(origin).netloc.lower() != host:
                return web.Response(status=403, text=f"Origin {origin!r} refused\n")
            return None

        async def handle_index(self, request: web.Request) -> web.StreamResponse:
            refused = self._refusal(request, websocket=False)
            if refused is not None:
                return refused
            base = f"{request.scheme}://{request.host}"
            ws_scheme = "wss" if request.scheme == "https" else "ws"
            context = {
                "font_size": to_int(request.query.get("fontsize", "16"), 16),
                "app_websocket_url": f"{ws_scheme}://{request.host}"
                + str(request.app.router["websocket"].url_for()),
                "config": {"static": {"url": f"{base}/static/"}},
                "application": {"name": self.title},
            }
            page = aiohttp_jinja2.render_string("app_index.html", request, context)
            return web.Response(text=_GOOGLE_FONT.sub("", page), content_type="text/html")

        async def handle_websocket(self, request: web.Request) -> web.StreamResponse:
            refused = self._refusal(request, websocket=True)
            if refused is not None:
                return refused
            websocket = web.WebSocketResponse(heartbeat=15)
            width = to_int(request.query.get("width", "80"), 80)
            height = to_int(request.query.get("height", "24"), 24)
            service: ConsoleProcess | None = None
            try:
                await websocket.prepare(request)
                service = ConsoleProcess(
                    self.argv,
                    write_bytes=websocket.send_bytes,
                    write_str=websocket.send_str,
                    close=websocket.close,
                    download_manager=self.download_manager,
                    debug=self.debug,
                )
                self.services.add(service)
                log.info("browser %s: console started", request.remote)
                await service.start(width, height)
                await self._process_messages(websocket, service)
            except asyncio.CancelledError:
                await websocket.close()
            except Exception as error:
                log.exception(error)
            finally:
                if service is not None:
                    await service.stop()
                    self.services.discard(service)
                    log.info("browser %s: console ended", request.remote)
            return websocket

        def initialize_logging(self) -> None:
            """One plain line per browser session on stderr; no access log."""
            handler = logging.StreamHandler(sys.stderr)
            handler.setFormatter(logging.Formatter(f"{PROG}: %(asctime)s %(message)s", "%H:%M:%S"))
            log.addHandler(handler)
            log.setLevel(logging.INFO)
            log.propagate = False

        async def on_startup(self, app: web.Application) -> None:
            """Nothing printed: `serve` said where it serves."""

        async def on_shutdown(self, app: web.Application) -> None:
            await asyncio.gather(*(service.stop() for service in list(self.services)))

        def run(self, announce: Callable[[], None]) -> None:
            """Serve until Ctrl+C, SIGTERM or SIGHUP (a closed terminal); `announce` is
            called once the address is bound."""
            self.initialize_logging()
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)

            def request_exit() -> None:
                raise GracefulExit()

            for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.add_signal_handler(signum, request_exit)
            try:
                web.run_app(
                    self._make_app(),
                    host=self.host,
                    port=self.port,
                    handle_signals=False,
                    loop=loop,
                    print=lambda *_: announce(),
                    shutdown_timeout=QUIT_GRACE + KILL_GRACE + 1.0,
                )
            finally:
                loop.close()

    return ConsoleProcess, ConsoleServer


def _end_with_server(server_pid: int) -> None:
    """SIGTERM this process when the server `server_pid` ends, even by SIGKILL: a console
    under textual-serve does not notice that its input is gone and would run on, orphaned.
    Linux: the kernel sends it (``PR_SET_PDEATHSIG``); elsewhere a thread polls the parent."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
        if armed:
            if os.getppid() != server_pid:  # it ended before the signal was armed
                os.kill(os.getpid(), signal.SIGTERM)
            return

    def watch() -> None:
        while os.getppid() == server_pid:
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="end-with-server", daemon=True).start()


def console_main(argv: Sequence[str] | None = None) -> int:
    """One browser's console (``python -m wm_console.serve ARGS``, started by the server):
    `wm_console.cli.main`, ended with its server."""
    from wm_console.cli import main

    server_pid = os.environ.pop(SERVER_PID_ENV, "")
    if server_pid.isdigit():
        _end_with_server(int(server_pid))
    return main(argv)


if __name__ == "__main__":
    sys.exit(console_main())
