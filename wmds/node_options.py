"""The options of a live node, shared by every command that runs one (`wmds run`, `wm-robot`,
`wm-console`): data directory, topics, interface, group, port, REST address, team key or
``--insecure``, send budget and durability; their checking (argparse types whose errors say what
is wrong), the `NodeConfig` they make, and the sealer of the team key they name.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
from typing import Any

from wmds.core.errors import ValidationError
from wmds.core.ids import check_topic

ENV_DATA_DIR = "WMDS_DATA_DIR"
ENV_CREDENTIAL = "WMDS_CREDENTIAL"
NODE_FILE = "node.json"


class NodeOptionError(ValueError):
    """Options that make no node (the message says which and why)."""


def port_number(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is not in 1..65535")
    return port


def byte_rate(text: str) -> int:
    """Bytes per second: an integer, optionally with k (1000) or M (1000000)."""
    scale = 1
    body = text.strip()
    if body[-1:] in ("k", "K"):
        scale, body = 1000, body[:-1]
    elif body[-1:] == "M":
        scale, body = 1_000_000, body[:-1]
    try:
        value = round(float(body) * scale)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a byte rate (e.g. 250000, 250k or 1M)"
        ) from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"the send budget must be positive, got {text!r}")
    return value


def topic_list(text: str) -> frozenset[str] | None:
    if text.strip() == "all":
        return None
    topics = [part.strip() for part in text.split(",") if part.strip()]
    if not topics:
        raise argparse.ArgumentTypeError("give topics as t1,t2 or 'all'")
    for topic in topics:
        try:
            check_topic(topic)
        except ValidationError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return frozenset(topics)


def rest_address(text: str) -> tuple[str, int]:
    """HOST:PORT, [IPv6]:PORT, or PORT alone (on 127.0.0.1); port 0 picks a free one."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = "127.0.0.1", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not HOST:PORT (e.g. 127.0.0.1:47080, or 127.0.0.1:0 for any port)"
        ) from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"REST port {port} is not in 0..65535")
    return host, port


def add_network_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--iface``, ``--group`` and ``--port``: where the team's datagrams go."""
    parser.add_argument(
        "--iface",
        default="127.0.0.1",
        metavar="ADDR",
        help="address of the interface all datagrams use (default 127.0.0.1: this machine)",
    )
    parser.add_argument(
        "--group",
        default="239.255.70.70",
        metavar="ADDR",
        help="multicast group (default 239.255.70.70)",
    )
    parser.add_argument(
        "--port", type=port_number, default=47070, help="multicast port (default 47070)"
    )


def add_node_options(parser: argparse.ArgumentParser, *, rest_default: str | None) -> None:
    """Add the node options to `parser`; `rest_default` None leaves out ``--rest``."""
    parser.add_argument(
        "--data",
        metavar="DIR",
        help=f"its data directory (node id, SQLite store, nonce counter, {NODE_FILE});"
        f" default ${ENV_DATA_DIR}/NAME, else ~/.local/share/wmds/NAME",
    )
    parser.add_argument(
        "--topics",
        type=topic_list,
        default=None,
        metavar="t1,t2|all",
        help="topics to store and relay (default: all topics seen)",
    )
    add_network_options(parser)
    if rest_default is not None:
        parser.add_argument(
            "--rest",
            type=rest_address,
            default=rest_address(rest_default),
            metavar="HOST:PORT",
            help=f"where to serve the REST API (default {rest_default}; port 0: any free port)",
        )
    parser.add_argument(
        "--credential",
        metavar="FILE",
        default=os.environ.get(ENV_CREDENTIAL) or None,
        help="this member's credential (wmds team add wrote it; default $WMDS_CREDENTIAL):"
        " the node's id, name and role come from it, it signs its writes and checks everyone's"
        " (without it: the development mode, team key only, writers not verified)",
    )
    security = parser.add_mutually_exclusive_group()
    security.add_argument(
        "--team-key",
        metavar="FILE",
        help="the team key file (default $WMDS_TEAM_KEY_FILE, else the default location,"
        " ~/.config/wmds/team.key, created on first use)",
    )
    security.add_argument(
        "--insecure",
        action="store_true",
        help="send datagrams unencrypted and unauthenticated (anyone on the network can read"
        " and change the world model)",
    )
    parser.add_argument(
        "--budget",
        type=byte_rate,
        default=250_000,
        metavar="BYTES_PER_S",
        help="send budget for catch-up and large values, bytes/s (default 250k; k and M work)",
    )
    parser.add_argument(
        "--sync",
        choices=("full", "normal"),
        default="full",
        help="full (default): a write is sent to the team first, then fsynced before put"
        " returns, so a put that returned survives power loss; normal: no fsync per write"
        " (about 1 ms faster per put), safe against a crash of the process, but on power loss"
        " the last writes may be lost from this disk (peers that got them send them back)",
    )


def default_data_dir(name: str, env: dict[str, str] | None = None) -> Path:
    from wmds.aio.config import slug

    env = dict(os.environ) if env is None else env
    base = env.get(ENV_DATA_DIR)
    if base:
        return Path(base).expanduser() / slug(name)
    xdg = env.get("XDG_DATA_HOME")
    root = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".local" / "share"
    return root / "wmds" / slug(name)


def node_config(args: argparse.Namespace, name: str | None, role: str | None, **extra: Any) -> Any:
    """The `NodeConfig` of parsed node options (`NodeOptionError` if they make none).

    With ``--credential`` the name and role are the credential's: `name` or `role` None
    takes them from it, and one given must match it. Without, both must be given."""
    from wmds.aio import NodeConfig
    from wmds.aio.errors import NodeError

    credential = load_node_credential(args.credential) if args.credential else None
    if credential is not None:
        name = credential.name if name is None else name
        role = credential.role if role is None else role
        extra.setdefault("rules", _team_rules())
    if name is None:
        raise NodeOptionError("give the node's --name (or a --credential that names it)")
    role = "" if role is None else role
    data_dir = Path(args.data).expanduser() if args.data else default_data_dir(name)
    try:
        return NodeConfig(
            name=name,
            role=role,
            data_dir=data_dir,
            topics=args.topics,
            iface=args.iface,
            group=args.group,
            port=args.port,
            budget=args.budget,
            synchronous="FULL" if args.sync == "full" else "NORMAL",
            credential=credential,
            **extra,
        )
    except (NodeError, ValidationError) as exc:
        raise NodeOptionError(str(exc)) from None


def load_node_credential(path: str) -> Any:
    """The member credential in file `path`, checked (`NodeOptionError` saying why not)."""
    from wmds.core.errors import WmdsError
    from wmds.security.team_dir import load_credential

    try:
        return load_credential(path)
    except (WmdsError, OSError) as exc:
        raise NodeOptionError(f"--credential: {exc}") from None


def credential_warning(path: str | None) -> str | None:
    """A warning when a credential file is readable by other users (None when fine)."""
    if not path:
        return None
    from wmds.security.team_dir import private_file_warning

    return private_file_warning(path)


def _team_rules() -> Any:
    from wmds.services.rules import team_rules

    return team_rules


def sealed(config: Any, args: argparse.Namespace) -> tuple[Any, str, str | None]:
    """`config` with the sealer of the team key the options name (or none if ``--insecure``),
    what to tell the user about the key (loud when insecure), and a warning if any.

    The node calls the sealer factory at start, once its id is known, and closes the nonce
    file at stop. A missing or bad key file raises `WmdsError` (a `SecurityError`).
    """
    from wmds.security import make_sealer, resolve_team_key

    resolved = resolve_team_key(
        args.team_key, args.insecure, credential_file=getattr(args, "credential", None)
    )
    config = dataclasses.replace(
        config, sealer=lambda node_id, data_dir: make_sealer(resolved, node_id, data_dir)
    )
    warnings = [resolved.warning, credential_warning(getattr(args, "credential", None))]
    return config, resolved.message, "; ".join(w for w in warnings if w) or None
