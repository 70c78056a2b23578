"""`wm-console`: parse the options, make the store (an embedded node, or ``--attach DIR|URL`` to
a running node's REST API), run the `ConsoleApp`.

``wm-console --role commander|operator|analyst [--robot NAME] [--name NAME] [node options]``;
``--serve HOST:PORT`` (with ``--attach``) serves it to web browsers instead (`wm_console.serve`);
the node options are those of ``wmds run`` (`wmds.node_options`). Bad arguments: one line on
stderr, exit status 2. A node that cannot start: one line, exit status 1.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from wm_console.serve import SERVE_HELP, serve_address, serve_requirement
from wmds.node_options import (
    NodeOptionError,
    add_node_options,
    load_node_credential,
    node_config,
    sealed,
)

PROG = "wm-console"
EXIT_USAGE = 2
EXIT_FAIL = 1
DEFAULT_NAMES = {"commander": "commander", "operator": "operator", "analyst": "analyst"}


class UsageError(Exception):
    """Bad arguments (the message is one line)."""


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG,
        description="The World Model console of the human-robot team (Textual).",
    )
    parser.add_argument(
        "--role",
        required=True,
        choices=("commander", "operator", "analyst"),
        help="whose console: the system commander, a robot operator (with --robot), the analyst",
    )
    parser.add_argument("--robot", metavar="NAME", help="the robot an operator commands")
    parser.add_argument(
        "--name",
        metavar="NAME",
        help="this console's name (default: its role); not with --attach: the node's is shown",
    )
    parser.add_argument(
        "--attach",
        metavar="DIR|URL",
        help="use a running node's REST API instead of an embedded node: its data directory"
        " or node.json (they hold its URL and token), or its URL http://HOST:PORT (then the"
        " token comes from $WMDS_TOKEN, which also wins over the file's when set)",
    )
    parser.add_argument("--serve", type=serve_address, metavar="HOST:PORT", help=SERVE_HELP)
    add_node_options(parser, rest_default=None)
    return parser


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    if args.attach and args.name is not None:
        raise UsageError(
            "--name names an embedded node: an attached console shows its node's own name"
            " (the one it was started with: wmds run --name NAME)"
        )
    if args.credential and not args.attach:
        credential = load_node_credential(args.credential)
        if args.name is None:
            args.name = credential.name
        if args.robot is None and credential.robot:
            args.robot = credential.robot  # the robot its certificate binds it to
    if args.name is None:
        args.name = DEFAULT_NAMES[args.role] + (f"-{args.robot}" if args.robot else "")
    if not args.name.strip():
        raise UsageError("--name must not be empty")
    if args.robot is not None and args.role != "operator":
        raise UsageError("--robot is for --role operator only")
    if (why := serve_requirement(args)) is not None:
        raise UsageError(why)
    return args


def fail(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = parse_args(argv)
        config = None if args.attach else node_config(args, args.name, args.role)
    except (UsageError, NodeOptionError) as exc:
        fail(str(exc))
        return EXIT_USAGE
    if args.serve is not None:
        from wm_console.serve import serve

        return serve(args, sys.argv[1:] if argv is None else argv, build_parser())
    try:
        return asyncio.run(run_console(args, config))
    except KeyboardInterrupt:
        return 130


async def run_console(args: argparse.Namespace, config: Any) -> int:
    from wm_console.app import ConsoleApp
    from wm_console.services import ConsoleSession
    from wmds.core.errors import WmdsError

    node: Any = None
    if args.attach:
        from wmds.api.client import RestStore, RestStoreError

        try:
            store: Any = RestStore(
                args.attach, token_how="give its data directory or node.json with --attach DIR"
            )
            store.node_id  # noqa: B018 - reach the node now: a clear error before the screen
        except RestStoreError as exc:
            fail(str(exc))
            return EXIT_FAIL
        # The node's own name (never --name: the console does not rename the node it
        # attaches to), and the node's own peers, heard times included.
        session = ConsoleSession(store, store, role=args.role, robot=args.robot)

        async def stop() -> None:
            store.close()

    else:
        from wmds.aio import Node

        try:
            config, message, warning = sealed(config, args)
            node = Node(config)
            await node.start()
        except (WmdsError, OSError) as exc:
            fail(str(exc) or type(exc).__name__)
            return EXIT_FAIL
        print(f"{PROG}: {message}", file=sys.stderr, flush=True)  # loud when insecure
        if warning:
            print(f"{PROG}: warning: {warning}", file=sys.stderr, flush=True)
        session = ConsoleSession(node, node, role=args.role, robot=args.robot, name=args.name)

        async def stop() -> None:
            await node.stop()

    app = ConsoleApp(session, on_exit=stop)
    try:
        code = await app.run_async()
    finally:
        await app.shutdown()
    return code or 0
