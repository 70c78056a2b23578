"""`make demo`: the simulated team on this machine, with the System Commander's console.

Starts the mapping robot (exploring on its own until an operator drives it) and the
surveillance robot as separate processes, each with its own node and data directory, then runs
`wm-console --role commander` in this terminal. Quitting the console (or SIGTERM / SIGHUP of this
launcher) stops the robots it started: nothing is left running. So does a terminal that goes
away (a dropped SSH link), with or without a SIGHUP for the launcher (under ``make demo`` only
make gets one, and waits): the console ends itself on the hang-up, the launcher then stops the
robots; should the console not end, the launcher, which watches the terminal too, stops it.
State is kept in one data directory (default ``.demo`` in the current directory), so the demo
can be run again and goes on where it stopped; ``--reset`` starts from an empty world model,
keeping the team.

The demo's team has an authority (docs/security.md, section 6), made by the launcher itself the
first time, as `wmds team init` and `wmds team add` would make it:

    DATA/team/authority.key          the authority (only the launcher uses it)
    DATA/team/team.key               the datagram key every member holds
    DATA/team/members/NAME.cred      one credential per member: mapper, surveyor (robots),
                                     commander, operator-1 (the mapper's), operator-2 (the
                                     surveyor's), analyst
    DATA/nodes/NAME/                 each member's node data directory
    DATA/NAME.log                    the robots' logs

Every process it starts runs with its member's credential (``--credential``), so it signs its
writes and checks everyone's. Other terminals join as the other members with
``wm-console --role ROLE --credential DATA/team/members/NAME.cred --data DATA/nodes/NAME``: the
launcher prints these lines, and the README has them.

A data directory of an older demo (``DATA/team.key`` and node directories ``DATA/NAME`` of
nodes without credentials) is migrated on the first run, with one line saying so: its team key
becomes the team's (``DATA/team/team.key``), and its node directories, written by nodes that
are no members (a member's node takes no unsigned record), are moved to ``DATA/old/``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from wmds.node_options import add_network_options

STOP_WAIT = 5.0  # s a robot is given to stop on SIGTERM before it is killed
HANGUP_WAIT = 4.0  # s the console is given to end by itself after the terminal went away
WATCH_S = 0.5  # s between two looks at the console and the terminal (when no pidfd)
TEAM_DIR = "team"  # DATA/team: the demo's team directory (authority, team key, members)
NODES_DIR = "nodes"  # DATA/nodes/NAME: the members' node data directories
OLD_DIR = "old"  # DATA/old/...: node directories the members cannot use, moved aside
AUTHORITY = "authority.key"
NODE_DB = "node.db"  # a node data directory's store (wmds.storage)
NETWORK_DEFAULTS = {"iface": "127.0.0.1", "group": "239.255.70.70", "port": 47070}


@dataclass(frozen=True)
class DemoMember:
    name: str
    role: str
    robot: str = ""  # an operator's robot: the name of a member of role robot


# Robots first: an operator's certificate names its robot's member id.
MEMBERS = (
    DemoMember("mapper", "robot"),
    DemoMember("surveyor", "robot"),
    DemoMember("commander", "commander"),
    DemoMember("operator-1", "operator", "mapper"),
    DemoMember("operator-2", "operator", "surveyor"),
    DemoMember("analyst", "analyst"),
    DemoMember("cot", "gateway"),  # the CoT gateway (`--cot`)
)
ROBOTS = (("mapper", "mapper", ("--explore",)), ("surveyor", "surveyor", ()))  # kind, name, args
GATEWAY = "cot"
DEMO_ORIGIN = "52.0907,5.1214,0"  # where the demo's map is on the earth (TAK needs one)
DEMO_COT_LISTEN = "tcp://127.0.0.1:8087"
CONSOLE_MEMBER = {"commander": "commander", "operator": "operator-1", "analyst": "analyst"}


class DemoError(Exception):
    """The demo cannot start (one line, no traceback)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wm-demo",
        description="Run the simulated team: two robot processes and the commander's console,"
        " each its own member of the demo's team (made on first use: DATA/team holds its"
        " authority key, team key and every member's credential).",
    )
    parser.add_argument(
        "--data",
        default=".demo",
        metavar="DIR",
        help="where the demo keeps its state: the team (DATA/team), one data directory per"
        " member's node (DATA/nodes), the robots' logs (default ./.demo)",
    )
    parser.add_argument(
        "--reset",
        action="store_true",
        help="start from an empty world model: delete every node's data (DATA/nodes, and"
        " DATA/old), and the robots' logs; the team (DATA/team: keys and credentials) is"
        " kept, so consoles of other terminals stay members",
    )
    parser.add_argument(
        "--role",
        default="commander",
        choices=tuple(CONSOLE_MEMBER),
        help="the console to open here (default commander; operator: operator-1, who"
        " commands the mapper)",
    )
    add_network_options(parser)  # the radio's address as --iface lets other machines join
    parser.add_argument(
        "--cot",
        action="store_true",
        help="start the CoT gateway too (wm-cot), so that TAK clients (ATAK, WinTAK) see the"
        f" team and the team sees them: it listens on --cot-listen (default {DEMO_COT_LISTEN})",
    )
    parser.add_argument(
        "--cot-listen",
        default=DEMO_COT_LISTEN,
        metavar="tcp://HOST:PORT",
        help="where the gateway serves TAK clients (tcp://0.0.0.0:8087 lets phones on the"
        " network connect: anyone who reaches it sees the team's picture)",
    )
    parser.add_argument(
        "--cot-origin",
        default=DEMO_ORIGIN,
        metavar="LAT,LON[,HEADING]",
        help=f"where the demo's map is on the earth, for TAK (default {DEMO_ORIGIN}; only"
        " used until the team holds one)",
    )
    parser.add_argument(
        "--no-console",
        action="store_true",
        help="start the robots only, until Ctrl-C (join them from other terminals)",
    )
    return parser


def say(message: str) -> None:
    with contextlib.suppress(OSError, ValueError):  # the terminal may be gone (EIO)
        print(f"wm-demo: {message}", file=sys.stderr, flush=True)


# -- the team ----------------------------------------------------------------------------------


def team_dir(data: Path) -> Path:
    return data / TEAM_DIR


def credential_file(data: Path, name: str) -> Path:
    return team_dir(data) / "members" / f"{name}.cred"


def node_dir(data: Path, name: str) -> Path:
    return data / NODES_DIR / name


def ensure_team(data: Path) -> dict[str, str]:
    """Make the demo's team in DATA/team, or complete it (a credential missing): its
    members' ids by name. `DemoError` when the directory holds a team that is not usable."""
    from wmds.aio.config import new_node_id
    from wmds.core.errors import WmdsError
    from wmds.security.team_dir import (
        add_member,
        authority_path,
        credential_path,
        init_team,
        list_members,
        load_authority,
    )

    directory = team_dir(data)
    made: list[str] = []
    try:
        if authority_path(directory).exists():
            authority = load_authority(directory)
            new_team = False
        elif any((directory / "members").glob("*.cred")):
            raise DemoError(f"it holds member credentials but no authority key ({AUTHORITY})")
        else:
            authority = init_team(directory).authority
            new_team = True
        entries = {entry.name: entry for entry in list_members(directory, authority)}
        ids: dict[str, str] = {}
        for member in MEMBERS:
            entry = entries.get(member.name)
            if entry is not None and entry.credential is None and entry.credential_path.exists():
                raise DemoError(f"member {member.name}: {entry.error}")
            if entry is not None and entry.credential is not None:
                ids[member.name] = entry.member
                continue
            robot = ids[member.robot] if member.robot else ""
            credential = add_member(
                directory,
                member.name,
                member.role,
                new_node_id(member.name),
                robot=robot,
                issued_ms=time.time_ns() // 1_000_000,
            )
            ids[member.name] = credential.member
            made.append(member.name)
        for member in MEMBERS:
            entry = entries.get(member.name)
            if entry is None or entry.credential is None:
                continue
            if entry.role != member.role or (member.robot and entry.robot != ids[member.robot]):
                bound = f" bound to {member.robot}" if member.robot else ""
                article = "an" if member.role[0] in "aeiou" else "a"
                raise DemoError(
                    f"{credential_path(directory, member.name)} is not the demo's"
                    f" {member.name} ({article} {member.role}{bound})"
                )
            if entry.revoked:
                say(f"note: member {member.name} is revoked: the team refuses its writes")
    except DemoError as exc:
        raise DemoError(f"{directory}: {exc}; move {directory} away for a new team") from None
    except (WmdsError, OSError) as exc:
        raise DemoError(f"{exc}; move {directory} away for a new team") from None
    if new_team:
        say(
            f"made the demo's team {authority.team_id} in {directory}: its authority key,"
            f" team key and a credential for each member ({', '.join(made)})"
        )
    elif made:
        say(f"issued the missing credentials of {', '.join(made)} in {directory / 'members'}")
    return ids


# -- data directories --------------------------------------------------------------------------


def stored_node_id(directory: Path) -> str | None:
    """The node id the store in `directory` belongs to; None when there is no store, it
    is not readable now (a node has it open) or it names no node."""
    path = directory / NODE_DB
    if not path.is_file():
        return None
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.2)
    except sqlite3.Error:
        return None
    try:
        row = conn.execute("SELECT value FROM meta WHERE name = 'node_id'").fetchone()
    except sqlite3.Error:
        return None
    finally:
        conn.close()
    return row[0] if row and isinstance(row[0], str) else None


def move_aside(source: Path, data: Path, name: str) -> Path:
    """Move `source` to DATA/old/NAME (NAME-2, ... if taken); the new path."""
    old = data / OLD_DIR
    old.mkdir(mode=0o700, exist_ok=True)
    target = old / name
    number = 2
    while target.exists():
        target = old / f"{name}-{number}"
        number += 1
    source.rename(target)
    return target


def migrate_old_layout(data: Path) -> None:
    """Bring a data directory of the demo before credentials (DATA/team.key, node
    directories DATA/NAME) to this layout, saying what was done in one line."""
    old_key = data / "team.key"
    skip = {TEAM_DIR, NODES_DIR, OLD_DIR}
    node_dirs = sorted(
        p for p in data.iterdir() if p.is_dir() and p.name not in skip and (p / NODE_DB).exists()
    )
    if not old_key.exists() and not node_dirs:
        return
    done: list[str] = []
    if old_key.exists():
        directory = team_dir(data)
        new_key = directory / "team.key"
        if new_key.exists():
            done.append(f"its team key moved to {move_aside(old_key, data, 'team.key')}")
        else:
            directory.mkdir(mode=0o700, exist_ok=True)
            old_key.rename(new_key)  # kept: terminals with the old key still hear the team
            done.append(f"its team key is now the team's, {new_key}")
    moved = [move_aside(p, data, p.name).name for p in node_dirs]
    if moved:
        done.append(
            f"the data of its nodes ({', '.join(moved)}), written without credentials and so"
            f" never taken by a member, moved to {data / OLD_DIR} (delete it when done)"
        )
    say(f"{data} was made by the demo before team credentials: {'; '.join(done)}")


def check_node_dirs(data: Path, ids: dict[str, str]) -> None:
    """Move aside a member's node directory that holds another node's store (a node refuses
    it: "holds node X, not member Y"), e.g. after DATA/team was made anew."""
    for name, member in ids.items():
        directory = node_dir(data, name)
        owner = stored_node_id(directory)
        if owner is not None and owner != member:
            target = move_aside(directory, data, owner)
            say(
                f"{directory} held node {owner}, not member {name} ({member}) of the team:"
                f" moved to {target}; {name} starts with an empty store"
            )


def reset(data: Path) -> None:
    """Forget the world model: every node's data and the robots' logs; the team stays."""
    removed = []
    for directory in (data / NODES_DIR, data / OLD_DIR):
        if directory.exists():
            shutil.rmtree(directory)
            removed.append(directory.name)
    for log in sorted(data.glob("*.log")):
        log.unlink()
        removed.append(log.name)
    if removed:
        kept = team_dir(data)
        say(f"reset: removed {', '.join(removed)} from {data}; the team in {kept} is kept")


def prepare(data: Path, do_reset: bool) -> dict[str, str]:
    """The demo's data directory, ready: migrated, reset if asked, the team made, the
    members' node directories usable. The members' ids by name."""
    try:
        data.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not data.is_dir():
            raise DemoError(f"{data} is not a directory")
        migrate_old_layout(data)
        if do_reset:
            reset(data)
        ids = ensure_team(data)
        check_node_dirs(data, ids)
        (data / NODES_DIR).mkdir(mode=0o700, exist_ok=True)
    except OSError as exc:
        raise DemoError(f"cannot prepare {data}: {exc.strerror or exc}") from None
    return ids


# -- the processes -----------------------------------------------------------------------------


def member_options(data: Path, name: str) -> list[str]:
    """What a member's node is started with: its credential, data directory and team key
    (named, so that a $WMDS_TEAM_KEY_FILE of this shell does not change the demo's)."""
    return [
        "--credential",
        str(credential_file(data, name)),
        "--data",
        str(node_dir(data, name)),
        "--team-key",
        str(team_dir(data) / "team.key"),
    ]


def robot_command(
    kind: str, name: str, extra: Sequence[str], data: Path, net: Sequence[str]
) -> list[str]:
    return [sys.executable, "-m", "wm_robots", kind, *member_options(data, name), *net, *extra]


def console_command(role: str, data: Path, net: Sequence[str]) -> list[str]:
    name = CONSOLE_MEMBER[role]
    return [sys.executable, "-m", "wm_console", "--role", role, *member_options(data, name), *net]


def network_args(args: argparse.Namespace) -> list[str]:
    return ["--group", args.group, "--port", str(args.port), "--iface", args.iface]


def join_hints(data: Path, args: argparse.Namespace, here: str | None) -> list[str]:
    """How the members without a process here join, one command each."""
    exe = Path(sys.executable).parent / "wm-console"
    command = "wm-console"
    if exe.exists():
        with contextlib.suppress(ValueError):
            command = str(exe.relative_to(Path.cwd()))
    net = [
        f"--{option} {getattr(args, option)}"
        for option, default in NETWORK_DEFAULTS.items()
        if getattr(args, option) != default
    ]
    lines = []
    for member in MEMBERS:
        if member.role in ("robot", "gateway") or member.name == here:
            continue
        parts = [
            command,
            f"--role {member.role}",
            f"--credential {credential_file(data, member.name)}",
            f"--data {node_dir(data, member.name)}",
            *net,
        ]
        lines.append(" ".join(parts))
    return lines


def stop_all(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    """SIGTERM every process still running, wait, then SIGKILL what is left."""
    for proc in procs:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_WAIT
    for proc in procs:
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class TerminalWatch:
    """Whether this process's terminal (stdin, stderr) went away, and a wait for a child
    process or that, whichever comes first: ``poll`` for ``POLLHUP``/``POLLERR`` on the
    terminal (a hung-up tty reports them), and on the child's pidfd (readable once it ended;
    without pidfds the child is looked at every `WATCH_S`)."""

    def __init__(self) -> None:
        self.gone = False
        self._poller = select.poll()
        self._fds: list[int] = []
        for fd in (0, 2):
            with contextlib.suppress(OSError, ValueError):
                if os.isatty(fd):
                    self._poller.register(fd, 0)  # nothing asked: only HUP / ERR come
                    self._fds.append(fd)

    def wait(self, proc: subprocess.Popen[bytes] | None, timeout: float) -> bool:
        """Wait up to `timeout` s for `proc` to end (None: just wait) or the terminal to go
        away; True once the terminal is gone (then it is no longer watched)."""
        pidfd = None
        if proc is not None and hasattr(os, "pidfd_open"):
            with contextlib.suppress(OSError):
                pidfd = os.pidfd_open(proc.pid)
                self._poller.register(pidfd, select.POLLIN)
        try:
            step = timeout if pidfd is not None or proc is None else min(timeout, WATCH_S)
            deadline = time.monotonic() + timeout
            while not (proc is not None and proc.poll() is not None):
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                for fd, events in self._poller.poll(min(step, left) * 1000):
                    if fd in self._fds and events & (select.POLLHUP | select.POLLERR):
                        self._unwatch()
                        self.gone = True
                        return True
        finally:
            if pidfd is not None:
                self._poller.unregister(pidfd)
                os.close(pidfd)
        return self.gone

    def _unwatch(self) -> None:
        for fd in self._fds:  # level-triggered: polling a hung-up tty again would spin
            self._poller.unregister(fd)
        self._fds.clear()


def wait_console(console: subprocess.Popen[bytes], watch: TerminalWatch) -> int:
    """The console's exit status, once it ended; if the terminal goes away first, it is
    given `HANGUP_WAIT` s to end by itself (it does, on the hang-up), then stopped."""
    while console.poll() is None:
        if watch.wait(console, 3600.0):
            try:
                return console.wait(HANGUP_WAIT)
            except subprocess.TimeoutExpired:
                say("the terminal went away and the console did not end: stopping it")
                stop_all([console])
    return console.returncode


@dataclass(frozen=True)
class Started:
    """A process the demo runs beside the console: its name (and log DATA/NAME.log)."""

    name: str
    command: list[str]


def gateway_command(args: argparse.Namespace, data: Path, net: Sequence[str]) -> list[str]:
    origin = ["--origin", args.cot_origin] if args.cot_origin else []
    return [sys.executable, "-m", "wm_cot", *member_options(data, GATEWAY), *net,
            "--listen", args.cot_listen, *origin]  # fmt: skip


def background(args: argparse.Namespace, data: Path, net: Sequence[str]) -> list[Started]:
    """What runs beside the console: the robots, and the gateway with ``--cot``."""
    found = [Started(name, robot_command(kind, name, extra, data, net))
             for kind, name, extra in ROBOTS]  # fmt: skip
    if args.cot:
        found.append(Started(GATEWAY, gateway_command(args, data, net)))
    return found


@contextlib.contextmanager
def robots(data: Path, started: Sequence[Started]) -> Iterator[list[subprocess.Popen[bytes]]]:
    """The processes beside the console, logging to DATA/NAME.log, stopped on leaving."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for item in started:
            name = item.name
            log = (data / f"{name}.log").open("ab")
            procs.append(
                subprocess.Popen(
                    item.command,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=log,
                    start_new_session=True,  # a Ctrl-C in the console is not theirs
                )
            )
            log.close()
            say(f"{name} started (pid {procs[-1].pid}, log {data / name}.log)")
        yield procs
    finally:
        stop_all(procs)


def report_failed(
    procs: Sequence[subprocess.Popen[bytes]], data: Path, started: Sequence[Started]
) -> bool:
    """Say which of them stopped by themselves with an error (and the last line of their
    log); True if any did."""
    failed = False
    for name, proc in zip((item.name for item in started), procs, strict=True):
        if proc.returncode:
            failed = True
            log = data / f"{name}.log"
            lines = log.read_text(errors="replace").splitlines() if log.exists() else []
            last = f": {lines[-1]}" if lines else ""
            say(f"{name} stopped (exit {proc.returncode}){last} (log {log})")
    return failed


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    data = Path(args.data).expanduser()
    try:
        prepare(data, args.reset)
    except DemoError as exc:
        say(f"error: {exc}")
        return 1

    stopping: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if stopping:  # already stopping: a second signal must not cut the robots' stop short
            return
        stopping.append(signum)
        raise SystemExit(128 + signum)

    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, on_signal)
    watch = TerminalWatch()
    here = None if args.no_console else CONSOLE_MEMBER[args.role]
    say(f"state in {data}, team {team_dir(data)} (team key {team_dir(data) / 'team.key'})")
    where = "" if data.is_absolute() else " (from this directory)"
    say(f"the other members join from other terminals{where}:")
    for line in join_hints(data, args, here):
        print(f"  {line}", file=sys.stderr, flush=True)
    net = network_args(args)
    started = background(args, data, net)
    if args.cot:
        say(f"CoT gateway on {args.cot_listen}: point ATAK at it (docs/cot.md)")
    with robots(data, started) as procs:
        if args.no_console:
            say("robots running; Ctrl-C stops them")
            try:
                while all(proc.poll() is None for proc in procs):
                    if watch.wait(None, WATCH_S):
                        return 128 + int(signal.SIGHUP)  # the terminal went away
            except KeyboardInterrupt:
                return 0
            return 1 if report_failed(procs, data, started) else 0
        console = subprocess.Popen(console_command(args.role, data, net))
        try:
            code = wait_console(console, watch)
        except KeyboardInterrupt:
            code = console.wait()
        finally:
            if console.poll() is None:
                stop_all([console])
        for proc in procs:
            proc.poll()
        report_failed(procs, data, started)
        return code


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
