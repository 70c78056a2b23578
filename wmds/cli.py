"""The `wmds` command: `wmds run` (a headless node serving the REST API), the REST clients
`put`, `get`, `keys`, `rm`, `watch` and `status`, `keygen`, and `team` (`wmds.team_cli`).

It owns argument parsing and checking (bad arguments: one line on stderr, exit 2; the node
options themselves are `wmds.node_options`, shared with `wm-robot` and `wm-console`), the
assembly of a node with its REST server and ``node.json``,
signal handling of `run` (SIGINT, SIGTERM and SIGHUP stop it cleanly, exit 0), and the
client side over HTTP with httpx. Runtime failures are one line on stderr and exit 1; no
command prints a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn
from urllib.parse import quote

import httpx

from wmds.api.auth import (
    DEFAULT_URL,
    ENV_NODE,
    ENV_TOKEN,
    TOKEN_FIELD,
    NodeFileError,
    NodeTarget,
    auth_headers,
    is_loopback_address,
    node_token,
    refusal_message,
    resolve_node,
    write_node_file,
)
from wmds.api.context_token import HEADER as CONTEXT_HEADER
from wmds.api.paths import API_PREFIX, item_path
from wmds.core.errors import ValidationError, WmdsError
from wmds.core.ids import check_key, check_prefix, check_topic, format_bytes
from wmds.node_options import (
    NODE_FILE,
    NodeOptionError,
    add_node_options,
    node_config,
    sealed,
)

DEFAULT_REST = "127.0.0.1:47080"
CLIENT_TIMEOUT = 10.0  # s for one request of a client command

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2
COMMANDS = ("run", "put", "get", "keys", "rm", "watch", "status", "keygen", "team")

DESCRIPTION = """\
WMDS: the peer-to-peer world model data store of a human-robot team.

`wmds run` starts a headless node that serves the REST API; the other commands are clients
of a running node, through that API.
"""

EPILOG = f"""\
clients find their node with --node URL|DIR, else ${ENV_NODE}, else ./{NODE_FILE}, else
{DEFAULT_URL}, and send its token: ${ENV_TOKEN} if set, else the '{TOKEN_FIELD}' of the
{NODE_FILE} they found the node by (a bare URL has none: give the data directory). Keys are
tree paths (/nodes/o1/location; the leading '/' may be left out);
values are JSON objects, with bytes as {{"$bytes": "<base64>"}}.

exit status: 0 done, 1 failed (one line on stderr), 2 bad command line.

example:
  wmds keygen team.key
  wmds run --name op1 --data op1 --team-key team.key --rest 127.0.0.1:0 &
  wmds put --node op1 team /nodes/o1/location '{{"x": 1.5, "y": 2.0}}'
  wmds get --node op1 team /nodes/o1/location
  wmds status --node op1

read-modify-write without losing a concurrent edit (get prints the value, then the token):
  token=$(wmds get --node op1 --context team /pois/p1 | sed -n 's/^context: //p')
  wmds put --node op1 --context "$token" team /pois/p1 '{{"label": "door, open"}}'
"""

NODE_HELP = (
    "the node to talk to: its data directory or node.json file (written by `wmds run`; it"
    " holds the node's URL and token), or its REST URL (http://HOST:PORT; then the token comes"
    f" from ${ENV_TOKEN}). Default: ${ENV_NODE} (same forms), else ./{NODE_FILE}, else"
    f" {DEFAULT_URL}. ${ENV_TOKEN}, when set, is the token sent"
)
TOKEN_HOW = "give its data directory or node.json with --node DIR"


CONTEXT_READ_HELP = (
    "also print the context of this read: after the value line, a line 'context: TOKEN'"
    " (also when the key is not held, exit 1). Hand TOKEN to put/rm --context; with --json"
    " it is the JSON's 'context' field"
)
CONTEXT_WRITE_HELP = (
    "the context TOKEN of the read this write was made from (`wmds get --context`): the"
    " write then replaces exactly the versions that read saw, and a version written"
    " meanwhile is kept beside it (a warning says so). Without it the write is blind and"
    " replaces every version the node holds"
)


class UsageError(Exception):
    """A bad command line: exit 2."""


class CommandError(Exception):
    """A command that cannot be done (node unreachable, key absent, ...): exit 1."""


class Refused(CommandError):
    """The node refused the request (4xx): its one-line error, with the answer's headers."""

    def __init__(self, message: str, headers: httpx.Headers) -> None:
        super().__init__(message)
        self.headers = headers


class _Parser(argparse.ArgumentParser):
    """Argument errors are one line, raised (not printed with the whole usage and exited)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def _fail(prog: str, message: str) -> None:
    print(f"{prog}: error: {message}", file=sys.stderr, flush=True)


# -- argument types ---------------------------------------------------------------------------


def _topic(text: str) -> str:
    try:
        return check_topic(text)
    except ValidationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _key(text: str) -> str:
    """A key, with or without its leading '/'."""
    key = text if text.startswith("/") else "/" + text
    try:
        return check_key(key)
    except ValidationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _token(text: str) -> str:
    """A context token as `wmds get --context` printed it; the node checks the rest."""
    token = text.strip()
    if any(not "!" <= char <= "~" for char in token):
        raise argparse.ArgumentTypeError(
            "not a context token (pass the token `wmds get --context` printed, unchanged)"
        )
    return token


def _prefix(text: str) -> str:
    prefix = text if text.startswith("/") else "/" + text
    try:
        return check_prefix(prefix)
    except ValidationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


# -- the parser -------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="wmds",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = commands.add_parser(
        "run",
        help="run a headless node serving the REST API",
        description="Run a headless node. It prints `REST http://HOST:PORT` on stdout once it"
        f" serves, writes DIR/{NODE_FILE} (id, name, REST URL and the token its clients send;"
        " mode 0600), and stops cleanly on SIGINT, SIGTERM or SIGHUP. A --rest address other"
        " than loopback serves anyone who can reach it and holds the token.",
    )
    run.add_argument(
        "--name",
        help="the node's name, e.g. operator-1 or mapper (required without --credential,"
        " which names it)",
    )
    run.add_argument(
        "--role", help="its role, e.g. operator, commander, robot (a credential's by default)"
    )
    add_node_options(run, rest_default=DEFAULT_REST)
    run.add_argument("-v", "--verbose", action="store_true", help="log the node's activity")
    run.set_defaults(handler=cmd_run)

    def client(name: str, help_text: str, handler: Callable[[argparse.Namespace], int]) -> Any:
        sub = commands.add_parser(
            name, help=help_text, description=help_text[0].upper() + help_text[1:] + "."
        )
        sub.add_argument("--node", metavar="URL|DIR", help=NODE_HELP)
        sub.set_defaults(handler=handler)
        return sub

    put = client("put", "write a value (a JSON object) at a key", cmd_put)
    put.add_argument("topic", type=_topic, metavar="TOPIC")
    put.add_argument("key", type=_key, metavar="KEY", help="e.g. /nodes/o1/location")
    put.add_argument(
        "value",
        metavar="JSON",
        help='a JSON object, e.g. \'{"x": 1.5}\' (bytes as {"$bytes": "<base64>"}); - reads stdin',
    )
    put.add_argument("--json", action="store_true", help="print the stored item as JSON")
    put.add_argument("--context", type=_token, metavar="TOKEN", help=CONTEXT_WRITE_HELP)

    get = client("get", "print the value of a key", cmd_get)
    get.add_argument("topic", type=_topic, metavar="TOPIC")
    get.add_argument("key", type=_key, metavar="KEY", help="e.g. /nodes/o1/location")
    get.add_argument(
        "--json",
        action="store_true",
        help="print the whole item: value, dot, siblings and context",
    )
    get.add_argument("--context", action="store_true", help=CONTEXT_READ_HELP)

    keys = client("keys", "list the keys of a topic", cmd_keys)
    keys.add_argument("topic", type=_topic, metavar="TOPIC")
    keys.add_argument("--prefix", type=_prefix, default="/", help="a key subtree, e.g. /nodes")
    keys.add_argument("--json", action="store_true", help="print a JSON list")

    rm = client("rm", "delete a key", cmd_rm)
    rm.add_argument("topic", type=_topic, metavar="TOPIC")
    rm.add_argument("key", type=_key, metavar="KEY", help="e.g. /nodes/o1/location")
    rm.add_argument("--context", type=_token, metavar="TOKEN", help=CONTEXT_WRITE_HELP)

    watch = client("watch", "print one JSON line per change until Ctrl-C", cmd_watch)
    watch.add_argument("topic", type=_topic, metavar="TOPIC")
    watch.add_argument("--prefix", type=_prefix, default="/", help="a key subtree, e.g. /nodes")

    status = client("status", "show the node, its peers and sync state, and counters", cmd_status)
    status.add_argument("--json", action="store_true", help="print the node's state as JSON")

    keygen = commands.add_parser(
        "keygen",
        help="write a new team key file",
        description="Write a new random team key to FILE (mode 0600); copy it to every"
        " teammate and start nodes with --team-key FILE.",
    )
    keygen.add_argument("file", metavar="FILE")
    keygen.add_argument("--force", action="store_true", help="overwrite an existing key file")
    keygen.set_defaults(handler=cmd_keygen)

    from wmds.team_cli import add_team_commands  # here: wmds.team_cli imports this module

    add_team_commands(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the `wmds` command line; returns the exit status (0, 1 runtime, 2 usage)."""
    parser = build_parser()
    args_list = list(sys.argv[1:] if argv is None else argv)
    prog = "wmds"
    if args_list and args_list[0] in COMMANDS:
        prog = f"wmds {args_list[0]}"
    try:
        args = parser.parse_args(args_list)
    except UsageError as exc:
        _fail(prog, str(exc))
        return EXIT_USAGE
    except SystemExit as exc:  # --help
        return exc.code if isinstance(exc.code, int) else EXIT_OK
    prog = f"wmds {args.command}"
    try:
        handler: Callable[[argparse.Namespace], int] = args.handler
        return handler(args)
    except UsageError as exc:
        _fail(prog, str(exc))
        return EXIT_USAGE
    except BrokenPipeError:  # `wmds watch ... | head -1`: the reader is gone, nothing to say
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except (CommandError, WmdsError, OSError) as exc:
        _fail(prog, str(exc) or type(exc).__name__)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return EXIT_OK if args.command == "watch" else 130


# -- wmds run ---------------------------------------------------------------------------------


def cmd_run(args: argparse.Namespace) -> int:

    try:
        config = node_config(args, args.name, args.role)
    except NodeOptionError as exc:
        raise UsageError(str(exc)) from None
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="wmds run: %(message)s",
        stream=sys.stderr,
    )
    from wmds.aio.loop import run as run_loop  # asyncio's loop, or WMDS_LOOP's

    return run_loop(_run(args, config))


async def _run(args: argparse.Namespace, config: Any) -> int:
    from wmds.aio import Node
    from wmds.api import RestServer, create_app
    from wmds.api.server import raise_open_files_limit

    config, message, warning = sealed(config, args)
    print(f"wmds run: {message}", file=sys.stderr, flush=True)  # loud when insecure
    if warning:
        print(f"wmds run: warning: {warning}", file=sys.stderr, flush=True)
    before, now = raise_open_files_limit()  # many clients (or an attack) need descriptors
    if now != before:
        logging.getLogger("wmds.cli").info("open files limit raised from %d to %d", before, now)

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    handled = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
    for signum in handled:
        loop.add_signal_handler(signum, stop.set)
    try:
        async with Node(config) as node:
            host, port = args.rest
            token = node_token(config.data_dir)  # the one of the last run, or a new one
            server = RestServer(create_app(node, token=token), host, port)
            await server.start()
            try:
                if not is_loopback_address(host):
                    print(f"wmds run: warning: {exposed_warning(server.url)}", file=sys.stderr)
                write_node_file(
                    config.data_dir / NODE_FILE,
                    {
                        "id": node.node_id,
                        "name": node.name,
                        "role": node.role,
                        "rest": server.url,
                        "pid": os.getpid(),
                        "insecure": node.insecure,
                        "data_dir": str(config.data_dir.resolve()),
                        "group": f"{config.group}:{config.port}",
                        "iface": config.iface,
                        TOKEN_FIELD: token,
                    },
                )
                topics = ",".join(sorted(config.topics)) if config.topics is not None else "all"
                print(
                    f"wmds run: node {node.node_id} ({node.name}) up: topics {topics}, group"
                    f" {config.group}:{config.port} via {config.iface}, data {config.data_dir}",
                    file=sys.stderr,
                    flush=True,
                )
                # Everything built at start (modules, the app, the stores) lives as long as
                # the node: out of the collector's view, a full collection costs a few ms
                # instead of 60 (measured with a 3 MiB put on this machine's 2 cores).
                gc.freeze()
                print(f"wmds run: {node.trust}", file=sys.stderr, flush=True)
                print(f"REST {server.url}", flush=True)
                waiter = asyncio.ensure_future(stop.wait())
                served = asyncio.ensure_future(server.wait())
                await asyncio.wait({waiter, served}, return_when=asyncio.FIRST_COMPLETED)
                waiter.cancel()
                if served.done() and not stop.is_set():
                    problem = served.exception() if not served.cancelled() else None
                    raise CommandError(f"the REST server stopped unexpectedly: {problem!r}")
                served.cancel()
            finally:
                await server.stop()
    finally:
        for signum in handled:
            loop.remove_signal_handler(signum)
    print("wmds run: stopped", file=sys.stderr, flush=True)
    return EXIT_OK


# -- the client commands -------------------------------------------------------------------


def node_target(option: str | None, env: dict[str, str] | None = None) -> NodeTarget:
    """The node a client talks to and its token (see `NODE_HELP` for the order)."""
    try:
        return resolve_node(option, env)
    except NodeFileError as exc:
        raise UsageError(str(exc)) from None


def node_url(option: str | None, env: dict[str, str] | None = None) -> str:
    """The REST URL a client talks to (see `NODE_HELP` for the order)."""
    return node_target(option, env).url


def exposed_warning(url: str) -> str:
    return (
        f"REST is served on {url}, not on loopback: anyone who can reach that address and"
        " holds the token can read and write this node's world model"
    )


class Client:
    """A few calls to one node's REST API; every failure is a `CommandError` line."""

    def __init__(self, target: NodeTarget, timeout: float = CLIENT_TIMEOUT) -> None:
        self.target = target
        self.url = target.url
        self._http = httpx.Client(
            base_url=target.url, timeout=timeout, headers=auth_headers(target.token)
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextlib.contextmanager
    def _errors(self) -> Iterator[None]:
        try:
            yield
        except httpx.ConnectError:
            raise CommandError(f"cannot reach node at {self.url}: is `wmds run` running?") from None
        except httpx.TimeoutException:
            raise CommandError(f"node at {self.url} did not answer in time") from None
        except httpx.HTTPError as exc:
            raise CommandError(f"talking to node at {self.url} failed: {exc}") from None

    def request(
        self, method: str, path: str, body: Any = None, headers: dict[str, str] | None = None
    ) -> Any:
        with self._errors():
            if body is None:
                response = self._http.request(method, path, headers=headers)
            else:
                response = self._http.request(method, path, json=body, headers=headers)
        return self._answer(response)

    def _answer(self, response: httpx.Response) -> Any:
        try:
            data = response.json()
        except ValueError:
            data = None
        if response.status_code == 401:
            raise CommandError(refusal_message(self.target, TOKEN_HOW))
        if response.status_code >= 400:
            message = data.get("error") if isinstance(data, dict) else None
            if not isinstance(message, str):
                message = f"node at {self.url} answered {response.status_code}"
            raise Refused(message, response.headers)
        if data is None:
            raise CommandError(f"node at {self.url} answered something that is not JSON")
        return data

    def stream_events(self, path: str) -> Iterator[dict[str, Any]]:
        """The `data:` events of a server-sent event stream, decoded."""
        from wmds.api.client import SseDecoder

        with (
            self._errors(),
            self._http.stream(
                "GET", path, timeout=httpx.Timeout(CLIENT_TIMEOUT, read=None)
            ) as response,
        ):
            if response.status_code >= 400:
                response.read()
                self._answer(response)
            decoder = SseDecoder()
            for line in response.iter_lines():
                event = decoder.feed(line)
                if event is not None:
                    yield event


def _dump(data: Any, *, pretty: bool = False) -> str:
    if pretty:
        return json.dumps(data, indent=2, ensure_ascii=False)
    return json.dumps(data, separators=(",", ":"), ensure_ascii=False)


def _read_value(text: str) -> dict[str, Any]:
    if text == "-":
        text = sys.stdin.read()
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise UsageError(f"JSON argument is not valid JSON: {exc}") from None
    if not isinstance(value, dict):
        raise UsageError(
            f"JSON argument must be a JSON object ({{...}}), not {type(value).__name__}"
        )
    return value


def _context_headers(args: argparse.Namespace) -> dict[str, str] | None:
    return None if args.context is None else {CONTEXT_HEADER: args.context}


def _warn_conflict(command: str, item: dict[str, Any]) -> None:
    """One line on stderr when a write left versions written meanwhile beside its own."""
    siblings = item.get("siblings") or []
    if command == "put" and len(siblings) > 1:
        print(
            f"wmds put: warning: {item['key']} now holds {len(siblings)} versions (someone"
            " changed it meanwhile); `wmds get --json` shows them all",
            file=sys.stderr,
            flush=True,
        )
    live = [sibling for sibling in siblings if not sibling.get("tombstone")]
    if command == "rm" and live:
        print(
            f"wmds rm: warning: {item['key']} still holds {len(live)} live version(s)"
            " (someone changed it meanwhile, and the delete kept it); `wmds get --json`"
            " shows every version",
            file=sys.stderr,
            flush=True,
        )


def cmd_put(args: argparse.Namespace) -> int:
    value = _read_value(args.value)
    with Client(node_target(args.node)) as client:
        item = client.request("PUT", item_path(args.topic, args.key), value, _context_headers(args))
    if args.json:
        print(_dump(item), flush=True)
    else:
        print(f"{args.topic} {item['key']} = {item.get('written') or item['dot']}", flush=True)
    _warn_conflict("put", item)
    return EXIT_OK


def cmd_get(args: argparse.Namespace) -> int:
    with Client(node_target(args.node)) as client:
        try:
            item = client.request("GET", item_path(args.topic, args.key))
        except Refused as exc:  # a key not held: its context still lets a write keep others
            token = exc.headers.get(CONTEXT_HEADER)
            if args.context and not args.json and token:
                print(f"context: {token}", flush=True)
            raise
    if args.json:
        print(_dump(item), flush=True)
        return EXIT_OK
    print(_dump(item["value"]), flush=True)
    if args.context:
        print(f"context: {item['context']}", flush=True)
    siblings = item.get("siblings") or []
    if len(siblings) > 1:
        print(
            f"wmds get: note: {len(siblings)} concurrent versions of {item['key']} are held;"
            " --json shows them all",
            file=sys.stderr,
        )
    return EXIT_OK


def cmd_keys(args: argparse.Namespace) -> int:
    with Client(node_target(args.node)) as client:
        path = f"{API_PREFIX}/topics/{quote(args.topic, safe='')}/keys"
        keys = client.request("GET", f"{path}?prefix={quote(args.prefix, safe='/')}")["keys"]
    if args.json:
        print(_dump(keys), flush=True)
    else:
        for key in keys:
            print(key)
        sys.stdout.flush()
    return EXIT_OK


def cmd_rm(args: argparse.Namespace) -> int:
    with Client(node_target(args.node)) as client:
        item = client.request(
            "DELETE", item_path(args.topic, args.key), headers=_context_headers(args)
        )
    print(f"{args.topic} {item['key']} deleted ({item.get('written') or item['dot']})", flush=True)
    _warn_conflict("rm", item)
    return EXIT_OK


def cmd_watch(args: argparse.Namespace) -> int:
    topic, prefix = quote(args.topic, safe=""), quote(args.prefix, safe="/")
    path = f"{API_PREFIX}/topics/{topic}/watch?prefix={prefix}"
    with Client(node_target(args.node)) as client:
        for event in client.stream_events(path):
            if isinstance(event, dict) and "closed" in event and "topic" not in event:
                raise CommandError(f"the node at {client.url} closed the watch: {event['closed']}")
            print(_dump(event), flush=True)
    raise CommandError(f"the node at {client.url} ended the watch (it is stopping)")


def cmd_status(args: argparse.Namespace) -> int:
    with Client(node_target(args.node)) as client:
        info = client.request("GET", f"{API_PREFIX}/node")
    if args.json:
        print(_dump(info, pretty=True), flush=True)
    else:
        print(format_status(info, client.url), flush=True)
    return EXIT_OK


def format_status(info: dict[str, Any], url: str) -> str:
    """A readable summary of `GET /api/v1/node`."""
    lines = []
    if info.get("insecure"):
        lines.append(f"!!! {info.get('security', 'INSECURE')} !!!")
    rest = info.get("rest") or {}
    if rest.get("address") and rest.get("loopback") is False:
        lines.append(f"!!! {exposed_warning(rest['address'])} !!!")
    role = f", role {info['role']}" if info.get("role") else ""
    lines.append(f"node      {info['id']} ({info['name']}{role}) at {url}")
    if not info.get("insecure"):
        lines.append(f"security  {info.get('security', '')}")
    if info.get("trust"):
        lines.append(f"trust     {info['trust']}")
    topics = ", ".join(info.get("topics") or []) or "none yet"
    every = " (storing every topic seen)" if info.get("subscribe_all") else ""
    lines.append(f"topics    {topics}{every}")
    peers = info.get("peers") or []
    lines.append(f"peers     {len(peers)}")
    for peer in peers:
        role = f" ({peer['role']})" if peer.get("role") else ""
        sync = []
        for topic, state in sorted((peer.get("sync") or {}).items()):
            behind = state.get("behind", 0)
            if state.get("caught_up"):
                sync.append(f"{topic} caught up")
            else:
                sync.append(f"{topic} behind {behind}" if behind else f"{topic} syncing")
        lines.append(
            f"  {peer['id']}  {peer['name']}{role}  {peer['address']}"
            f"  heard {peer['last_heard_s']:.1f} s ago  {', '.join(sync) or 'no common topic'}"
        )
    counters = info.get("counters") or {}
    sent, received = counters.get("datagrams_sent", 0), counters.get("datagrams_received", 0)
    lines.append(
        f"traffic   sent {sent} datagrams ({format_bytes(int(counters.get('bytes_sent', 0)))}),"
        f" received {received} ({format_bytes(int(counters.get('bytes_received', 0)))})"
    )
    for name in ("dropped", "refused", "errors", "rejected", "held", "purged"):
        group = counters.get(name) or {}
        if isinstance(group, dict) and any(group.values()):
            parts = ", ".join(
                f"{reason} {count}" for reason, count in sorted(group.items()) if count
            )
            lines.append(f"{name:<9} {parts}")
    rejected_from = counters.get("rejected_from") or {}
    if isinstance(rejected_from, dict):
        for peer, reasons in sorted(rejected_from.items()):
            if isinstance(reasons, dict):
                parts = ", ".join(f"{reason} {count}" for reason, count in sorted(reasons.items()))
                lines.append(f"  from {peer}: {parts}")
    if info.get("insecure"):
        lines.append("!!! INSECURE: run nodes with a team key (wmds keygen FILE) !!!")
    return "\n".join(lines)


# -- wmds keygen ------------------------------------------------------------------------------


def cmd_keygen(args: argparse.Namespace) -> int:
    from wmds.security import generate_key_file, key_id

    path = Path(args.file).expanduser()
    key = generate_key_file(path, force=args.force)
    print(
        f"wrote team key {path} (id {key_id(key).hex()}): copy it to every teammate and run"
        f" `wmds run --team-key {path} ...`",
        flush=True,
    )
    return EXIT_OK
