"""`make demo`: the simulated team on this machine, with the System Commander's console.

Starts the mapping robot (exploring on its own until an operator drives it) and the
surveillance robot as separate processes, each with its own node and data directory, then runs
`wm-console --role commander` in this terminal. Quitting the console (or SIGTERM / SIGHUP of this
launcher) stops the robots it started: nothing is left running. State is kept in one data
directory (default ``.demo`` in the current directory), so the demo can be run again and goes on
where it stopped; ``--reset`` starts from an empty world model.

The team key is ``DATA/team.key`` (made on first use); the robots and the console share it, and
other terminals join with ``--team-key DATA/team.key`` (see the README).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import FrameType

from wmds.node_options import add_network_options

STOP_WAIT = 5.0  # s a robot is given to stop on SIGTERM before it is killed
ROBOTS = (("mapper", "mapper", ("--explore",)), ("surveyor", "surveyor", ()))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wm-demo",
        description="Run the simulated team: two robot processes and the commander's console.",
    )
    parser.add_argument(
        "--data",
        default=".demo",
        metavar="DIR",
        help="where the demo keeps its state: team key, one data directory per node, robot"
        " logs (default ./.demo)",
    )
    parser.add_argument(
        "--reset", action="store_true", help="forget the previous run's world model first"
    )
    parser.add_argument(
        "--role",
        default="commander",
        choices=("commander", "operator", "analyst"),
        help="the console to open here (default commander)",
    )
    add_network_options(parser)  # the radio's address as --iface lets other machines join
    parser.add_argument(
        "--no-console",
        action="store_true",
        help="start the robots only, until Ctrl-C (join them from other terminals)",
    )
    return parser


def team_key(data: Path) -> Path:
    """The demo's team key, made on first use."""
    path = data / "team.key"
    if not path.exists():
        from wmds.security import generate_key_file

        generate_key_file(path)
    return path


def robot_command(
    kind: str, name: str, extra: Sequence[str], data: Path, key: Path, net: Sequence[str]
) -> list[str]:
    return [
        sys.executable,
        "-m",
        "wm_robots",
        kind,
        "--name",
        name,
        "--data",
        str(data / name),
        "--team-key",
        str(key),
        *net,
        *extra,
    ]


def console_command(role: str, data: Path, key: Path, net: Sequence[str]) -> list[str]:
    return [
        sys.executable,
        "-m",
        "wm_console",
        "--role",
        role,
        "--name",
        role,
        "--data",
        str(data / role),
        "--team-key",
        str(key),
        *net,
    ]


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


@contextlib.contextmanager
def robots(data: Path, key: Path, net: Sequence[str]) -> Iterator[list[subprocess.Popen[bytes]]]:
    """The robot processes, logging to DATA/NAME.log, stopped on leaving."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for kind, name, extra in ROBOTS:
            log = (data / f"{name}.log").open("ab")
            procs.append(
                subprocess.Popen(
                    robot_command(kind, name, extra, data, key, net),
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=log,
                    start_new_session=True,  # a Ctrl-C in the console is not theirs
                )
            )
            log.close()
            print(
                f"wm-demo: {name} started (pid {procs[-1].pid}, log {data / name}.log)",
                file=sys.stderr,
                flush=True,
            )
        yield procs
    finally:
        stop_all(procs)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    data = Path(args.data).expanduser()
    if args.reset and data.exists():
        key = data / "team.key"
        keep = key.read_bytes() if key.exists() else None
        shutil.rmtree(data)
        if keep is not None:  # teammates in other terminals keep the same key
            data.mkdir(parents=True)
            fd = os.open(key, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "wb") as file:
                file.write(keep)
    data.mkdir(parents=True, exist_ok=True)
    key = team_key(data)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        raise SystemExit(128 + signum)

    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, on_signal)
    print(f"wm-demo: state in {data}, team key {key}", file=sys.stderr, flush=True)
    net = ["--group", args.group, "--port", str(args.port), "--iface", args.iface]
    with robots(data, key, net) as procs:
        if args.no_console:
            print("wm-demo: robots running; Ctrl-C stops them", file=sys.stderr, flush=True)
            try:
                while all(proc.poll() is None for proc in procs):
                    time.sleep(0.5)
            except KeyboardInterrupt:
                return 0
            failed = [p for p in procs if p.returncode]
            for proc in failed:
                print(f"wm-demo: a robot stopped (exit {proc.returncode}); see the logs in {data}")
            return 1 if failed else 0
        console = subprocess.Popen(console_command(args.role, data, key, net))
        try:
            return console.wait()
        except KeyboardInterrupt:
            return console.wait()
        finally:
            if console.poll() is None:
                stop_all([console])


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
