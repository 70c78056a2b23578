"""Shared by the live benchmarks (bench_live, bench_scale, bench_demo): nodes on a private group,
stats, and child processes that talk in JSON lines."""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

IFACE = "127.0.0.1"


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[index]


def private_group() -> tuple[str, int]:
    """A multicast group and port of this run's own, so parallel runs never cross."""
    return f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}", 40000 + random.randrange(
        20000
    )


def make_node(args: argparse.Namespace, name: str, data_dir: Path) -> Any:
    """A Node on 127.0.0.1 and `args.group`/`args.port`, sealed with `args.team_key` if set."""
    from wmds.aio import Node, NodeConfig

    sealer: Any = None
    if args.team_key:
        from wmds.security import make_sealer, resolve_team_key

        resolved = resolve_team_key(args.team_key, False)

        def sealer(node_id: str, path: Path) -> Any:
            return make_sealer(resolved, node_id, path)

    credential = rules = None
    team_dir = getattr(args, "team_dir", None)
    if team_dir:  # a signed team: the member credential `name` of the team directory
        from wmds.security.team_dir import load_credential
        from wmds.services.rules import team_rules

        credential = load_credential(Path(team_dir) / "members" / f"{name}.cred")
        rules = team_rules
    config = NodeConfig(
        name=name,
        role=credential.role if credential is not None else "",
        data_dir=data_dir,
        iface=IFACE,
        group=args.group,
        port=args.port,
        sealer=sealer,
        beacon_interval=1.0,
        synchronous="NORMAL" if getattr(args, "sync", "full") == "normal" else "FULL",
        credential=credential,
        rules=rules,
    )
    return Node(config)


def make_team(directory: Path, names: list[str], role: str = "operator") -> None:
    """A team in `directory` (`wmds team init`) with a member credential for each name."""
    from wmds.aio.config import new_node_id
    from wmds.security.team_dir import add_member, init_team

    init_team(directory)
    for name in names:
        add_member(directory, name, role, new_node_id(name), issued_ms=int(time.time() * 1000))


class ChildProcess:
    """A child process whose stdout lines a thread moves into a queue: `expect` waits for the
    line ``WORD {json}``, `send` writes one JSON line to its stdin."""

    def __init__(
        self, command: list[str], *, cwd: Path, label: str = "a child", new_session: bool = False
    ) -> None:
        self.label = label
        self.proc = subprocess.Popen(
            command,
            cwd=cwd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,
            text=True,
            bufsize=1,
            start_new_session=new_session,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def expect(self, word: str, timeout: float, *, also: tuple[str, ...] = ()) -> dict[str, Any]:
        """The JSON of the next line starting with `word` (or one of `also`)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                line = self.lines.get(timeout=max(left, 0.001))
            except queue.Empty:
                raise RuntimeError(f"{self.label} gave no {word} line in {timeout:.0f} s") from None
            if line is None:
                raise RuntimeError(f"{self.label} exited (rc {self.proc.poll()}) before {word}")
            if any(line.startswith(w + " ") for w in (word, *also)):
                return json.loads(line.split(" ", 1)[1])  # type: ignore[no-any-return]

    def send(self, obj: dict[str, Any]) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(obj) + "\n")
        self.proc.stdin.flush()

    def close(self, timeout: float = 5.0) -> None:
        """Terminate the child if it still runs (kill it after `timeout` s); close its pipes."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for stream in (self.proc.stdin, self.proc.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()


def run_parent(
    run: Callable[[argparse.Namespace], dict[str, Any]],
    args: argparse.Namespace,
    log: Callable[[str], None],
    signals: tuple[int, ...] = (signal.SIGTERM,),
) -> int:
    """The parent side of a benchmark: `run` it, print its JSON as the last line of stdout.

    `signals` unwind like Ctrl-C, so `run`'s cleanup terminates the children and removes the
    temporary directory; a `RuntimeError` of `run` is one logged line and exit status 1."""
    for signum in signals:
        signal.signal(signum, lambda *_: sys.exit(143))
    started = time.monotonic()
    try:
        out = run(args)
    except RuntimeError as exc:
        log(f"failed: {exc}")
        return 1
    log(f"done in {time.monotonic() - started:.1f} s")
    print(json.dumps(out), flush=True)
    return 0
