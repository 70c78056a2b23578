"""The `wm-robot` command: run a simulated robot as its own process with its own WMDS node.

``wm-robot mapper --name NAME [--world FILE] [--seed N] [--explore] [node options]`` and
``wm-robot surveyor --name NAME [--initial-pose X,Y,HEADING] ...``. The node options are the
ones of `wmds run` (`wmds.node_options`). A robot started again with the same data directory
resumes where it stopped (its stored pose; the mapper its map), unless given `--start` or
`--spawn`. Bad arguments (including a world file that does not load or a start pose in a
wall): one line on stderr, exit 2. Runtime failures: one line, exit 1.
SIGINT, SIGTERM and SIGHUP stop the robot cleanly (exit 0). Once up, it prints one line on
stdout: ``wm-robot KIND: node NODE_ID (NAME) up, role robot, ..., data DIR, START`` (START
says where it started: resumed at its stored pose, or at its spawn pose and why).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from wmds.core.errors import WmdsError
from wmds.node_options import NodeOptionError, add_node_options, node_config, sealed

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2
KINDS = ("mapper", "surveyor")
DEFAULT_JAUS = {"mapper": "1.2", "surveyor": "1.3"}

DESCRIPTION = """\
Run a simulated robot of the team: its ground-truth simulator, its agent and its own WMDS node.
It talks to people only through the world model (commands, teleop velocity, POIs in; status,
acks, self-location, map or snapshots out).
"""

EPILOG = """\
exit status: 0 stopped by a signal, 1 failed (one line on stderr), 2 bad command line.

example:
  wm-robot mapper --name mapper --explore --team-key team.key
  wm-robot surveyor --name surveyor --team-key team.key
"""


class UsageError(Exception):
    """A bad command line: exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def _pose(text: str) -> tuple[float, float, float]:
    parts = [part.strip() for part in text.split(",")]
    try:
        values = [float(part) for part in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y[,HEADING] (metres, radians)")
    if len(values) == 2:
        values.append(0.0)
    return values[0], values[1], values[2]


def _jaus_node(text: str) -> str:
    from wmds.services.jaus_messages import JausIdError, parse_node

    try:
        subsystem, node = parse_node(text)
    except JausIdError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return f"{subsystem}.{node}"


def _seed(text: str) -> int:
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer seed") from None
    if seed < 0:
        raise argparse.ArgumentTypeError(f"the seed must be >= 0, got {seed}")
    return seed


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="wm-robot",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    kinds = parser.add_subparsers(dest="kind", metavar="KIND", required=True)
    helps = {
        "mapper": "the mapping robot: teleoperated or exploring, builds and publishes the map",
        "surveyor": "the surveillance robot: localises in the map, goes to POIs, takes snapshots",
    }
    for kind in KINDS:
        sub = kinds.add_parser(
            kind,
            help=helps[kind],
            description=helps[kind][0].upper() + helps[kind][1:] + ".",
        )
        sub.add_argument(
            "--name",
            help=f"the robot's node name, e.g. {kind}-1 (required without --credential,"
            " which names it)",
        )
        sub.add_argument(
            "--world",
            metavar="FILE",
            help="the ground-truth world file (JSON; default: the shipped building)",
        )
        sub.add_argument(
            "--seed", type=_seed, default=1, help="seed of the simulator and agent (default 1)"
        )
        sub.add_argument(
            "--start",
            type=_pose,
            metavar="X,Y[,H]",
            help="true start pose (default: where it stopped last, as its data directory"
            " holds it, else the world's spawn pose for this robot)",
        )
        sub.add_argument(
            "--spawn",
            action="store_true",
            help="start at the world's spawn pose even when its data directory holds where it"
            " stopped (the mapper still starts from the map it holds)",
        )
        sub.add_argument(
            "--jaus-id",
            type=_jaus_node,
            default=DEFAULT_JAUS[kind],
            metavar="SUBSYSTEM.NODE",
            help=f"the node's JAUS address (default {DEFAULT_JAUS[kind]}; its Transport Service"
            " is component 1, the robot component 2)",
        )
        if kind == "mapper":
            sub.add_argument(
                "--explore",
                action="store_true",
                help="explore autonomously from the start (default: wait for teleoperation)",
            )
        else:
            sub.add_argument(
                "--initial-pose",
                type=_pose,
                metavar="X,Y[,H]",
                help="initial pose estimate (default: its start pose, as an operator would"
                " enter it); an operator can send another with an initial_pose command",
            )
        add_node_options(sub, rest_default=None)
        sub.add_argument("-v", "--verbose", action="store_true", help="log the robot's activity")
    return parser


def _fail(prog: str, message: str) -> None:
    print(f"{prog}: error: {message}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Run `wm-robot`; returns the exit status (0, 1 runtime, 2 usage)."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    prog = f"wm-robot {args_list[0]}" if args_list and args_list[0] in KINDS else "wm-robot"
    try:
        args = build_parser().parse_args(args_list)
    except UsageError as exc:
        _fail(prog, str(exc))
        return EXIT_USAGE
    except SystemExit as exc:  # --help
        return exc.code if isinstance(exc.code, int) else EXIT_OK
    prog = f"wm-robot {args.kind}"
    try:
        return _main(args, prog)
    except UsageError as exc:
        _fail(prog, str(exc))
        return EXIT_USAGE
    except (WmdsError, OSError) as exc:
        _fail(prog, str(exc) or type(exc).__name__)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return EXIT_OK


def _main(args: argparse.Namespace, prog: str) -> int:
    from wm_robots.world import WorldError, load_world

    try:
        world = load_world(args.world)
    except (WorldError, OSError) as exc:
        raise UsageError(f"cannot load the world: {exc}") from None
    from wm_robots.sim import SimConfig
    from wm_robots.world import spawn_pose

    try:
        start = args.start or spawn_pose(world, args.kind)
    except KeyError as exc:
        raise UsageError(str(exc).strip("'\"")) from None
    if not world.is_free(start[0], start[1], SimConfig().radius):
        raise UsageError(f"start pose {tuple(start)} collides with the world ({world.name})")
    try:
        config = node_config(args, args.name, "robot", jaus_id=f"{args.jaus_id}.1")
    except NodeOptionError as exc:
        raise UsageError(str(exc)) from None
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format=f"{prog}: %(message)s",
        stream=sys.stderr,
    )
    from wmds.aio.loop import run as run_loop  # asyncio's loop, or WMDS_LOOP's

    return run_loop(_run(args, prog, world, config))


async def _run(args: argparse.Namespace, prog: str, world: Any, config: Any) -> int:
    from wm_robots.runner import make_runner
    from wmds.aio import Node

    extra: dict[str, Any] = {
        "seed": args.seed,
        "start_pose": args.start,
        "resume": not args.spawn,
        "jaus_node": args.jaus_id,
    }
    if args.kind == "mapper":
        extra["explore"] = args.explore
    else:
        extra["initial_pose"] = args.initial_pose
    config, message, warning = sealed(config, args)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    handled = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
    for signum in handled:
        loop.add_signal_handler(signum, stop.set)
    try:
        try:
            node = Node(config)
        except (ValueError, KeyError) as exc:
            raise UsageError(str(exc)) from None
        print(f"{prog}: {message}", file=sys.stderr, flush=True)  # loud when insecure
        if warning:
            print(f"{prog}: warning: {warning}", file=sys.stderr, flush=True)
        async with node:
            try:
                runner = make_runner(args.kind, node, world, **extra)
            except (ValueError, KeyError) as exc:  # a start pose in a wall, no spawn pose
                raise UsageError(str(exc).strip("'\"")) from None
            async with runner:
                print(
                    f"{prog}: node {node.node_id} ({node.name}) up, role robot ({args.kind}),"
                    f" jaus {runner.jaus_transport}, group {config.group}:{config.port} via"
                    f" {config.iface}, data {config.data_dir}, {runner.start_at.note}",
                    flush=True,
                )
                await runner.run(stop)
                stats = runner.stats
            logging.getLogger("wm_robots.runner").info(
                "%d ticks, %d overruns, %d skipped, longest %.1f ms",
                stats.ticks,
                stats.overruns,
                stats.skipped,
                1000 * stats.max_tick_s,
            )
    finally:
        for signum in handled:
            loop.remove_signal_handler(signum)
    print(f"{prog}: stopped", file=sys.stderr, flush=True)
    return EXIT_OK
