"""`wmds team`: the team authority's commands, `init`, `add`, `list`, `revoke`, `publish`.

`wmds.cli` registers them (`add_team_commands`); the files and the cryptography are
`wmds.security.team_dir` and `wmds.security.authority`. This layer adds what those leave to
it: the roles (the team ontology's, `wmds.services.ontology.Role`), the rule that an operator
names the robot it commands, member ids made as a node makes its id (`new_node_id`), and the
clock. Errors follow `wmds.cli`: `UsageError` (exit 2) for a bad command line, `CommandError`
or a `WmdsError` (exit 1) for a failure, one line each.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, get_args

from wmds.cli import EXIT_OK, CommandError, UsageError
from wmds.core.errors import ValidationError
from wmds.core.ids import check_origin

OPERATOR_ROLE = "operator"
ROBOT_ROLES = ("robot", "sim")  # the roles a robot's node runs as (ontology: NodeInfo)

TEAM_DESCRIPTION = """\
Set up a team with an authority: a key that certifies every member. `init` makes the team
directory, `add` issues a member's credential, `list` shows the members, `revoke` revokes
one. The directory is the authority's: keep DIR/authority.key with whoever sets up the team;
DIR/team.key goes to every member, DIR/members/NAME.cred to member NAME only.
"""

TEAM_EPILOG = """\
example:
  wmds team init team
  wmds team add team mapper --role robot
  wmds team add team operator-1 --role operator --robot mapper
  wmds team add team commander --role commander
  wmds team list team
  wmds team revoke team operator-1

docs/security.md ("Team authority and member credentials") says what each file is.
"""


class _Roles:
    """The team ontology's roles, read when first needed: importing the ontology (pydantic)
    costs a quarter of a second, which no other `wmds` command should pay for."""

    def _roles(self) -> tuple[str, ...]:
        from wmds.services.ontology import Role

        # `tak` is no member's: the TAK users a gateway brings in (wmds.services.rules)
        return tuple(role for role in get_args(Role) if role != "tak")

    def __contains__(self, role: object) -> bool:
        return role in self._roles()

    def __iter__(self) -> Iterator[str]:
        return iter(self._roles())


ROLES = _Roles()


def team_roles() -> tuple[str, ...]:
    """The roles a member may have: the team ontology's."""
    return tuple(ROLES)


# -- argument types ----------------------------------------------------------------------------


def _member_name(text: str) -> str:
    from wmds.security.team_dir import TeamFileError, check_member_name

    try:
        return check_member_name(text)
    except TeamFileError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _cut(text: str) -> tuple[str, int]:
    origin, sep, counter = text.rpartition("=")
    if not sep or not origin:
        raise argparse.ArgumentTypeError(f"{text!r} is not ORIGIN=COUNTER (e.g. mapper-1a2b3c=120)")
    try:
        check_origin(origin)
    except ValidationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not counter.isascii() or not counter.isdecimal() or int(counter) >= 2**63:
        raise argparse.ArgumentTypeError(
            f"counter {counter[:20]!r} of {origin!r} is not a whole number in 0..2**63-1"
        )
    return origin, int(counter)


# -- the parser --------------------------------------------------------------------------------


def add_team_commands(commands: Any) -> None:
    """Add `team` and its subcommands to `commands` (the `wmds` parser's subparsers)."""
    team = commands.add_parser(
        "team",
        help="make a team authority and its members' credentials",
        description=TEAM_DESCRIPTION,
        epilog=TEAM_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    subs = team.add_subparsers(dest="team_command", metavar="SUBCOMMAND", required=True)

    init = subs.add_parser(
        "init",
        help="make a team: its authority key, team key and members directory",
        description="Make a team in DIR: DIR/authority.key (the authority's Ed25519 key, mode"
        " 0600: keep it with whoever sets up the team), DIR/team.key (the datagram key, as"
        " `wmds keygen` makes it; an existing one is kept) and DIR/members/ (mode 0700). An"
        " existing team is never overwritten without --force.",
    )
    init.add_argument("dir", metavar="DIR", help="the team directory (made if missing)")
    init.add_argument(
        "--force",
        action="store_true",
        help="replace an existing team: a new authority key and team key, and the old"
        " team's credentials and revocations removed (every member then needs a new"
        " credential and the new team key)",
    )
    init.set_defaults(handler=cmd_team_init)

    add = subs.add_parser(
        "add",
        help="issue a member's credential",
        description="Issue the credential of member NAME: DIR/members/NAME.cred (mode 0600),"
        " its own key pair and a certificate signed by the authority (member id, name, role,"
        " for an operator its robot). The member id is the node id its node runs as: NAME's"
        " slug and 6 random hex digits. Give the file to that member only, with"
        " DIR/team.key; its node then runs with --credential FILE.",
    )
    add.add_argument("dir", metavar="DIR", help="the team directory (`wmds team init DIR`)")
    add.add_argument(
        "name",
        metavar="NAME",
        type=_member_name,
        help="the member's name, e.g. operator-1 or mapper (letters, digits, '_', '-')",
    )
    add.add_argument(
        "--role",
        required=True,
        choices=ROLES,
        metavar="ROLE",
        help="its role, one of the team ontology's: %(choices)s",
    )
    add.add_argument(
        "--robot",
        metavar="R",
        type=_member_name,
        help="for an operator (required): the NAME of the member of role robot it commands",
    )
    add.set_defaults(handler=cmd_team_add)

    listing = subs.add_parser(
        "list",
        help="list the members: name, member id, role, robot, revoked or not",
        description="List the members of the team in DIR: name, member id, role, the robot"
        " of an operator, and whether it is revoked.",
    )
    listing.add_argument("dir", metavar="DIR", help="the team directory")
    listing.add_argument("--json", action="store_true", help="print the team as JSON")
    listing.set_defaults(handler=cmd_team_list)

    revoke = subs.add_parser(
        "revoke",
        help="revoke a member: write its signed revocation",
        description="Revoke member NAME: write DIR/members/NAME.revoked, the authority's"
        " signed revocation. It names the cut: for each of the member's origins ('<member"
        " id>.<epoch>': a member's node writes in a random epoch of its data directory, one"
        " more after each unclean stop; `wmds get --json` shows each version's dot,"
        " origin:counter), the last counter of its records that stays valid, in every topic"
        " (counters run per topic); all it wrote beyond, and under any other origin of its,"
        " is refused. Without --cut nothing it wrote stays valid. The file does nothing"
        " by itself: the revocation takes effect once a member's node publishes it to the"
        " `team` topic (`wmds team publish`; docs/user-guide.md, 'Setting up a team').",
    )
    revoke.add_argument("dir", metavar="DIR", help="the team directory")
    revoke.add_argument("name", metavar="NAME", type=_member_name, help="the member to revoke")
    revoke.add_argument(
        "--cut",
        metavar="ORIGIN=COUNTER",
        type=_cut,
        action="append",
        default=[],
        help="keep the member's records of ORIGIN up to COUNTER valid (repeatable; default:"
        " none valid)",
    )
    revoke.add_argument(
        "--force",
        action="store_true",
        help="replace an existing revocation file (one already published stays in force)",
    )
    revoke.set_defaults(handler=cmd_team_revoke)

    from wmds.cli import NODE_HELP  # here: wmds.cli imports this module

    publish = subs.add_parser(
        "publish",
        help="publish revocations to the team through a member's running node",
        description="Put the revocations of DIR (all, or those of the NAMEs) in the `team`"
        " topic of a running node (--node), from where every node of the team learns them"
        " and refuses the revoked members' records beyond their cut. The node must run with"
        " a member credential of the team (`wmds run --credential`): the team takes no"
        " write of a node without one. Publishing again is harmless.",
    )
    publish.add_argument("dir", metavar="DIR", help="the team directory")
    publish.add_argument(
        "names", metavar="NAME", nargs="*", type=_member_name, help="members (default: all revoked)"
    )
    publish.add_argument("--node", metavar="URL|DIR", help=NODE_HELP)
    publish.set_defaults(handler=cmd_team_publish)


# -- the commands ------------------------------------------------------------------------------


def now_ms() -> int:
    return time.time_ns() // 1_000_000


def cmd_team_init(args: argparse.Namespace) -> int:
    from wmds.security import key_id
    from wmds.security.team_dir import authority_path, init_team, team_key_path

    made = init_team(args.dir, force=args.force)
    directory = made.directory
    key_note = "kept" if made.team_key_kept else "made"
    print(
        f"made team {made.authority.team_id} in {directory}: authority key"
        f" {authority_path(directory)} (keep it safe: whoever holds it can make members);"
        f" team key {team_key_path(directory)} ({key_note}, id {key_id(made.team_key).hex()}:"
        " copy it to every member)",
        flush=True,
    )
    if made.removed:
        count = len(made.removed)
        print(f"removed {count} member file{'s' * (count != 1)} of the old team", flush=True)
    print(f"next: wmds team add {directory} NAME --role ROLE", flush=True)
    return EXIT_OK


def cmd_team_add(args: argparse.Namespace) -> int:
    from wmds.aio.config import new_node_id
    from wmds.security.team_dir import add_member, credential_path, find_member, team_key_path

    if args.role == OPERATOR_ROLE and not args.robot:
        raise UsageError("an operator commands a robot: give --robot R, the robot member's NAME")
    if args.role != OPERATOR_ROLE and args.robot:
        raise UsageError(f"--robot is for an operator only, not for role {args.role}")
    robot = ""
    if args.robot:
        entry = find_member(args.dir, args.robot)
        if entry.role not in ROBOT_ROLES:
            raise CommandError(
                f"member {args.robot!r} is a {entry.role}, not a robot: --robot names a member"
                f" of role {' or '.join(ROBOT_ROLES)}"
            )
        if entry.revoked:
            raise CommandError(f"robot {args.robot!r} is revoked")
        robot = entry.member
    credential = add_member(
        args.dir, args.name, args.role, new_node_id(args.name), robot=robot, issued_ms=now_ms()
    )
    path = credential_path(args.dir, args.name)
    commands = f", commands {args.robot} ({robot})" if robot else ""
    print(
        f"issued {path}: member {credential.name} ({credential.role}{commands}) with member id"
        f" {credential.member}, team {credential.team}. Give it to that member only, with"
        f" {team_key_path(args.dir)}; its node runs with --credential {path}",
        flush=True,
    )
    return EXIT_OK


def cmd_team_list(args: argparse.Namespace) -> int:
    from wmds.security.team_dir import list_members, load_authority

    authority = load_authority(args.dir)
    entries = list_members(args.dir, authority)
    names = {entry.member: entry.name for entry in entries if entry.member}
    rows = [
        {
            "name": entry.name,
            "member": entry.member,
            "role": entry.role,
            "robot": entry.robot,
            "robot_name": names.get(entry.robot, ""),
            "revoked": entry.revoked,
            "cut": dict(entry.revocation.cut) if entry.revocation is not None else None,
            "serial": entry.certificate.serial if entry.certificate is not None else None,
            "issued_ms": entry.certificate.issued_ms if entry.certificate is not None else None,
            "public_key": entry.credential.public_key.hex() if entry.credential else "",
            "credential": str(entry.credential_path),
            "error": entry.error,
        }
        for entry in entries
    ]
    if args.json:
        team = {"team": authority.team_id, "directory": str(Path(args.dir)), "members": rows}
        print(json.dumps(team, indent=2), flush=True)
    else:
        print(_table(authority.team_id, args.dir, rows), flush=True)
    for row in rows:
        if row["error"]:
            print(f"wmds team: warning: {row['name']}: {row['error']}", file=sys.stderr)
    return EXIT_OK


def _table(team: str, directory: str, rows: list[dict[str, Any]]) -> str:
    count = len(rows)
    lines = [f"team {team} in {directory}: {count} member{'s' * (count != 1)}"]
    if not rows:
        return "\n".join([*lines, f"(none yet: wmds team add {directory} NAME --role ROLE)"])
    table = [("NAME", "MEMBER ID", "ROLE", "ROBOT", "STATUS")]
    for row in rows:
        status = "invalid" if row["error"] else "revoked" if row["revoked"] else "active"
        robot = row["robot_name"] or row["robot"]
        table.append((row["name"], row["member"], row["role"], robot, status))
    widths = [max(len(cells[i]) for cells in table) for i in range(len(table[0]))]
    for cells in table:
        lines.append("  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)).rstrip())
    return "\n".join(lines)


def cmd_team_revoke(args: argparse.Namespace) -> int:
    from wmds.security.team_dir import revocation_path, revoke_member

    cut: dict[str, int] = {}
    for origin, counter in args.cut:
        if origin in cut:
            raise UsageError(f"--cut names origin {origin!r} twice")
        cut[origin] = counter
    revocation = revoke_member(
        args.dir, args.name, cut or None, issued_ms=now_ms(), force=args.force
    )
    kept = [f"{origin} up to {counter}" for origin, counter in revocation.cut.items() if counter]
    valid = "records kept valid: " + ", ".join(kept) if kept else "none of its records stay valid"
    print(
        f"revoked {args.name} ({revocation.member}): wrote {revocation_path(args.dir, args.name)}"
        f" ({valid}). It takes effect once a member's node publishes it: wmds team publish"
        f" {args.dir} --node NODE",
        flush=True,
    )
    return EXIT_OK


def cmd_team_publish(args: argparse.Namespace) -> int:
    from wmds.api.context_token import HEADER as CONTEXT_HEADER
    from wmds.api.context_token import context_token
    from wmds.api.paths import API_PREFIX, item_path
    from wmds.api.values import to_json
    from wmds.cli import Client, node_target
    from wmds.core.vclock import VersionVector
    from wmds.security.authority import revocation_key, revocation_value
    from wmds.security.team_dir import list_members

    entries = [entry for entry in list_members(args.dir) if entry.revocation is not None]
    if args.names:
        by_name = {entry.name: entry for entry in entries}
        missing = [name for name in args.names if name not in by_name]
        if missing:
            raise CommandError(f"no revocation of {', '.join(missing)} in {args.dir}")
        entries = [by_name[name] for name in args.names]
    if not entries:
        raise CommandError(f"no revocation in {args.dir} (wmds team revoke {args.dir} NAME)")
    with Client(node_target(args.node)) as client:
        info = client.request("GET", f"{API_PREFIX}/node")
        member = info.get("member")
        if not member:
            raise CommandError(
                f"the node at {client.url} runs without a member credential: the team takes"
                " none of its writes; publish through a member's node (wmds run --credential)"
            )
        for entry in entries:
            revocation = entry.revocation
            assert revocation is not None
            if member.get("team") != revocation.team:
                raise CommandError(
                    f"the node at {client.url} is a member of team {member.get('team')}, not"
                    f" of {revocation.team} (the team of {args.dir})"
                )
            key = revocation_key(revocation.member)
            value = to_json(revocation_value(revocation))
            if value in _published(client, item_path("team", key)):
                print(f"the revocation of {entry.name} is published already", flush=True)
                continue
            # With the empty context: a revocation published before (another cut) stays
            # as a sibling, so every node learns both, whatever it heard first.
            empty = {CONTEXT_HEADER: context_token("team", key, VersionVector())}
            client.request("PUT", item_path("team", key), value, empty)
            print(
                f"published the revocation of {entry.name} ({revocation.member}) through"
                f" {member.get('name')} at {client.url}",
                flush=True,
            )
    return EXIT_OK


def _published(client: Any, path: str) -> list[Any]:
    """The values held at `path` (every sibling's), none when the key is not there."""
    from wmds.cli import Refused

    try:
        item = client.request("GET", path)
    except Refused:
        return []
    return [sibling.get("value") for sibling in item.get("siblings", [])]
