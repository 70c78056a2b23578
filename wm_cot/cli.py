"""The `wm-cot` command: a Cursor-on-Target gateway between the team and TAK clients.

``wm-cot --credential FILE --team-key FILE [--origin LAT,LON[,HEADING]] [--listen
tcp://HOST:PORT] [--mesh udp://GROUP:PORT] [--tak-server tcp://HOST:PORT] [--proto
xml|protobuf] [node options]``: a member of its own (role ``gateway``) with its own WMDS
node (the node options of `wmds run`), and at least one link to TAK. Once up it prints one line
on stdout, ``wm-cot: node ID (NAME) up, role gateway, origin ..., listening tcp://HOST:PORT,
...``, and logs what it drops. Bad arguments, or a team without a map origin: one line on
stderr, exit 2; runtime failures: one line, exit 1. SIGINT, SIGTERM and SIGHUP stop it
cleanly (exit 0), with its counters on stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import signal
import sys
from collections.abc import Sequence
from typing import Any, NoReturn
from urllib.parse import urlsplit

from wm_cot.geo import MapOrigin, OriginError
from wm_cot.mesh_socket import SA_GROUP, SA_PORT
from wmds.core.errors import WmdsError
from wmds.node_options import NodeOptionError, add_node_options, node_config, sealed

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2
PROG = "wm-cot"

DESCRIPTION = """\
Run a Cursor-on-Target gateway: TAK clients (ATAK, WinTAK, iTAK) see the team's members, POIs,
alerts, objects and snapshots, and the team sees TAK users, their markers (as POI proposals for
the commander) and their emergencies (as alerts). It is a member of the team with the role
gateway (a credential from `wmds team add NAME --role gateway`).
"""

EPILOG = f"""\
links (give at least one):
  --listen tcp://0.0.0.0:8087   TAK clients connect here, as to a TAK server's streaming port
  --mesh udp://{SA_GROUP}:{SA_PORT}  the SA multicast of TAK clients on the same network (--iface)
  --tak-server tcp://HOST:8087  connect to a TAK server (plain TCP; TLS is not supported yet)

exit status: 0 stopped by a signal, 1 failed (one line on stderr), 2 bad command line or no
map origin.

example:
  wm-cot --credential team/members/cot.cred --team-key team/team.key \\
         --origin 48.8566,2.3522 --listen tcp://0.0.0.0:8087
"""


class UsageError(Exception):
    """A bad command line: exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def _origin(text: str) -> MapOrigin:
    try:
        return MapOrigin.parse(text)
    except OriginError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _address(scheme: str, default_host: str | None = None) -> Any:
    def parse(text: str) -> tuple[str, int]:
        example = f"{scheme}://{default_host or 'HOST'}:PORT"
        try:
            parts = urlsplit(text if "://" in text else f"{scheme}://{text}")
            host, port = parts.hostname, parts.port
        except ValueError:
            host = port = None
        else:
            if parts.scheme != scheme or parts.path not in ("", "/"):
                host = port = None
        if not host or port is None:
            raise argparse.ArgumentTypeError(f"{text!r} is not {example}")
        return host, port

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--name", help="the gateway's node name, e.g. cot (required without --credential)"
    )
    add_node_options(parser, rest_default=None)
    parser.add_argument(
        "--origin",
        type=_origin,
        metavar="LAT,LON[,HEADING]",
        help="where the map frame's 0,0 is on the earth (decimal degrees, WGS 84; HEADING the"
        " compass bearing of the map's +y, default 0); stored in the world model for the whole"
        " team; without it the team's is used, and a team without one refuses to start",
    )
    parser.add_argument(
        "--listen",
        type=_address("tcp"),
        metavar="tcp://HOST:PORT",
        help="serve a streaming CoT port for TAK clients (port 0: any free port)",
    )
    parser.add_argument(
        "--mesh",
        type=_address("udp"),
        metavar="udp://GROUP:PORT",
        help=f"join the SA multicast (TAK's is udp://{SA_GROUP}:{SA_PORT}) on --iface only",
    )
    parser.add_argument(
        "--tak-server",
        type=_address("tcp"),
        metavar="tcp://HOST:PORT",
        help="connect to a TAK server's streaming port (plain TCP, e.g. port 8087)",
    )
    parser.add_argument(
        "--proto",
        choices=("xml", "protobuf"),
        default="xml",
        help="what the gateway sends: CoT XML (default) or TAK protocol v1 (it reads both)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log what comes and goes")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `wm-cot`; returns the exit status."""
    try:
        args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
        if not (args.listen or args.mesh or args.tak_server):
            raise UsageError(
                "give at least one link to TAK: --listen, --mesh or --tak-server"
                f" (see `{PROG} --help`)"
            )
        try:
            # with a credential, its role (checked below: the error then names the member)
            config = node_config(args, args.name, None if args.credential else "gateway")
        except NodeOptionError as exc:
            raise UsageError(str(exc)) from None
        if config.role != "gateway":
            article = "an" if config.role[:1] in tuple("aeiou") else "a"
            raise UsageError(
                f"{args.credential} is {article} {config.role}'s credential, not a gateway's"
                " (issue one with `wmds team add DIR NAME --role gateway`)"
            )
        from wm_cot.gateway import TOPICS

        if config.topics is None:
            config = dataclasses.replace(config, topics=TOPICS)
        elif not config.topics >= TOPICS:
            raise UsageError(f"--topics must include {','.join(sorted(TOPICS))}")
        logging.basicConfig(
            level=logging.INFO if args.verbose else logging.WARNING,
            format=f"{PROG}: %(message)s",
            stream=sys.stderr,
        )
        from wmds.aio.loop import run as run_loop  # asyncio's loop, or WMDS_LOOP's

        return run_loop(_run(args, config))
    except UsageError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as exc:  # --help
        return exc.code if isinstance(exc.code, int) else EXIT_OK
    except (WmdsError, OSError) as exc:
        print(f"{PROG}: {exc or type(exc).__name__}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return 130


async def _run(args: argparse.Namespace, config: Any) -> int:
    from wm_cot.gateway import Gateway, GatewayError, resolve_origin
    from wm_cot.transport import CotServer, MeshLink, TakServerLink
    from wmds.aio import Node
    from wmds.aio.sockets import is_loopback

    config, message, warning = sealed(config, args)
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)
    if warning:
        print(f"{PROG}: warning: {warning}", file=sys.stderr, flush=True)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    handled = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
    for signum in handled:
        loop.add_signal_handler(signum, stop.set)
    links: list[str] = []
    try:
        async with Node(config) as node:
            node_world_info(node)
            try:
                origin = await resolve_origin(node, args.origin)
            except GatewayError as exc:
                raise UsageError(str(exc)) from None
            team = team_name(node, config)
            gateway = Gateway(node, origin, team, proto=args.proto)
            server = link = mesh = None
            try:
                if args.listen:
                    server = await CotServer.start(*args.listen, gateway.received, gateway.counters)
                    server.on_connect = gateway.welcome
                    gateway.streams.append(server.broadcast)
                    host, port = server.address
                    links.append(f"listening tcp://{host}:{port}")
                    if not is_loopback(host):
                        print(
                            f"{PROG}: warning: anyone who can reach {host}:{port} sees the team's"
                            " picture and can send it PLIs and markers (plain TCP: no"
                            " authentication, no encryption)",
                            file=sys.stderr,
                            flush=True,
                        )
                if args.mesh:
                    mesh = MeshLink(*args.mesh, config.iface, gateway.received, gateway.counters)
                    gateway.datagrams.append(mesh.send)
                    links.append(f"mesh udp://{args.mesh[0]}:{args.mesh[1]} via {config.iface}")
                if args.tak_server:
                    link = TakServerLink(*args.tak_server, gateway.received, gateway.counters)
                    link.on_connect = gateway.welcome
                    link.start()
                    gateway.streams.append(link.send)
                    links.append(f"tak-server tcp://{args.tak_server[0]}:{args.tak_server[1]}")
                print(
                    f"{PROG}: node {node.node_id} ({node.name}) up, role gateway, origin"
                    f" {origin.lat:.7f},{origin.lon:.7f},{origin.heading:g}, team {team},"
                    f" {', '.join(links)}, proto {args.proto}, group"
                    f" {config.group}:{config.port} via {config.iface}, data {config.data_dir}",
                    flush=True,
                )
                await gateway.run(stop)
            finally:
                if server is not None:
                    await server.close()
                if link is not None:
                    await link.close()
                if mesh is not None:
                    mesh.close()
            counts = ", ".join(f"{k} {v}" for k, v in sorted(gateway.counters.items()))
            intake = ", ".join(f"{k} {v}" for k, v in sorted(gateway.intake.counters.items()))
            print(f"{PROG}: {counts or 'nothing sent'}; from TAK: {intake or 'nothing'}",
                  file=sys.stderr)  # fmt: skip
    finally:
        for signum in handled:
            loop.remove_signal_handler(signum)
    print(f"{PROG}: stopped", file=sys.stderr, flush=True)
    return EXIT_OK


def node_world_info(node: Any) -> None:
    """The gateway's own info in the team topic (who it is, for every console)."""
    from wmds.services.world import WorldModel

    WorldModel(node).set_info("gateway", jaus_id="0.0.1")


def team_name(node: Any, config: Any) -> str:
    """The team part of every uid sent: stable across restarts, distinct between teams."""
    credential = config.credential
    if credential is not None:
        return str(credential.certificate.team)[:8]
    return f"{config.group.replace('.', '-')}-{config.port}"
