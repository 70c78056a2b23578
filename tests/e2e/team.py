"""The six processes of the demonstration team for the end-to-end tests, and their network.

`Team` starts two robots (`python -m wm_robots`) and four consoles
(`python -m tests.e2e.console_driver`, a real `ConsoleApp` under Textual's headless pilot),
each a separate process with its own node and data directory, on a private multicast group and
port of the test, with a team key made by `wmds keygen` in the test's directory.

Two networks:

- `LoopbackNet`: every process on 127.0.0.1 (no privileges needed);
- `NamespaceNet`: a private network of network namespaces made by the test and removed after
  it (as tests/netns does): a "switch" namespace with a bridge, a "team" namespace (the
  robots, both operators and the commander) and an "analyst" namespace, each joined to the
  bridge by a veth pair made inside namespaces (nothing is added to the machine's own stack);
  `cut("analyst")` sets the analyst's link down, `heal("analyst")` up again. Needs root and
  `ip netns`.

Every process is killed at `close()` (SIGTERM, then SIGKILL), namespaces are deleted.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import random
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from tests.helpers import ip, namespaces

ROOT = Path(__file__).resolve().parents[2]
UP_TIMEOUT = 30.0  # s for a process to say it is up
CALL_TIMEOUT = 15.0  # s for one driver command
# s more per key: the pilot waits for the app to be idle after each key (at most about 2 s)
KEY_TIMEOUT = 2.5
STOP_TIMEOUT = 5.0
DEV = "eth0"  # the host side of each veth pair, inside its host namespace


# -- networks ----------------------------------------------------------------------------------


class TeamNet(Protocol):
    group: str
    port: int

    def iface(self, member: str) -> str: ...

    def prefix(self, member: str) -> list[str]: ...

    def close(self) -> None: ...


@dataclass
class LoopbackNet:
    """Every member on 127.0.0.1, a private group and port."""

    group: str = field(
        default_factory=lambda: f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    )
    port: int = field(default_factory=lambda: 40000 + random.randrange(20000))

    def iface(self, member: str) -> str:
        return "127.0.0.1"

    def prefix(self, member: str) -> list[str]:
        return []

    def close(self) -> None:
        pass


def namespaces_unavailable() -> str | None:
    """Why namespaces cannot be used here (None if they can)."""
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed"
    return None


class NamespaceNet:
    """A switch namespace with a bridge; one namespace per host ("team", "analyst")."""

    HOSTS = ("team", "analyst")

    def __init__(self) -> None:
        suffix = secrets.token_hex(2)
        subnet = f"10.214.{random.randrange(256)}"
        self.group = f"239.255.214.{random.randrange(1, 255)}"
        self.port = 40000 + random.randrange(20000)
        self.switch = f"wme2e-sw-{suffix}"
        self.ns = {host: f"wme2e-{host}-{suffix}" for host in self.HOSTS}
        self.addr = {host: f"{subnet}.{n}" for n, host in enumerate(self.HOSTS, start=1)}
        self.created: list[str] = []
        try:
            probe = ip("netns", "add", self.switch, check=False)
            if probe.returncode != 0:
                raise RuntimeError(f"`ip netns add` does not work here: {probe.stderr.strip()}")
            self.created.append(self.switch)
            ip("-n", self.switch, "link", "set", "lo", "up")
            ip("-n", self.switch, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
            ip("-n", self.switch, "link", "set", "br0", "up")
            for host in self.HOSTS:
                ns = self.ns[host]
                ip("netns", "add", ns)
                self.created.append(ns)
                port = f"port-{host}"
                ip("-n", self.switch, "link", "add", port, "type", "veth", "peer", "name", DEV,
                   "netns", ns)  # fmt: skip
                ip("-n", self.switch, "link", "set", port, "master", "br0")
                ip("-n", self.switch, "link", "set", port, "up")
                ip("-n", ns, "link", "set", "lo", "up")
                ip("-n", ns, "addr", "add", f"{self.addr[host]}/24", "dev", DEV)
                ip("-n", ns, "link", "set", DEV, "up")
                ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", DEV)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def host_of(member: str) -> str:
        return "analyst" if member == "analyst" else "team"

    def iface(self, member: str) -> str:
        return self.addr[self.host_of(member)]

    def prefix(self, member: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[self.host_of(member)]]

    def cut(self, member: str) -> None:
        ip("-n", self.ns[self.host_of(member)], "link", "set", DEV, "down")

    def heal(self, member: str) -> None:
        ns = self.ns[self.host_of(member)]
        ip("-n", ns, "link", "set", DEV, "up")
        # The link going down removed its routes; the multicast one is ours to put back.
        ip("-n", ns, "route", "replace", "224.0.0.0/4", "dev", DEV)

    def close(self) -> None:
        for ns in reversed(self.created):
            ip("netns", "delete", ns, check=False)
        left = namespaces() & set(self.created)
        self.created = []
        assert not left, f"namespaces left behind: {left}"


# -- processes ---------------------------------------------------------------------------------


class Proc:
    """A child process whose stdout lines are read by a thread; stderr goes to a file."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], logs: Path) -> None:
        self.name = name
        self.stderr_path = logs / f"{name}.stderr"
        with self.stderr_path.open("wb") as err:
            self.proc = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True,
                env=env, cwd=ROOT, bufsize=1,
            )  # fmt: skip
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.reader = threading.Thread(target=self._read, name=f"read-{name}", daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def line(self, timeout: float, what: str) -> str:
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(
                f"{self.name}: no answer within {timeout} s to {what}\n{self.stderr_tail()}"
            ) from None
        if line is None:
            self.proc.wait(timeout=STOP_TIMEOUT)
            raise AssertionError(
                f"{self.name} exited ({self.proc.returncode}) during {what}\n{self.stderr_tail()}"
            )
        return line

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def stderr_tail(self, lines: int = 25) -> str:
        tail = self.stderr().splitlines()[-lines:]
        return f"--- {self.name} stderr (last {len(tail)} lines) ---\n" + "\n".join(tail)

    def terminate(self) -> None:
        """Ask it to stop (EOF on stdin, SIGTERM) without waiting."""
        if self.proc.poll() is None:
            with contextlib.suppress(Exception):
                if self.proc.stdin is not None:
                    self.proc.stdin.close()
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)

    def stop(self, deadline: float | None = None) -> None:
        """Terminate it, wait until `deadline` (monotonic; default STOP_TIMEOUT from now),
        then SIGKILL it."""
        self.terminate()
        deadline = time.monotonic() + STOP_TIMEOUT if deadline is None else deadline
        try:
            self.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=STOP_TIMEOUT)
        self.reader.join(timeout=STOP_TIMEOUT)


class Robot(Proc):
    def wait_up(self) -> str:
        line = self.line(UP_TIMEOUT, "start-up")
        assert " up, role robot" in line, f"{self.name}: unexpected first line {line!r}"
        self.node_id = line.split()[3]
        return self.node_id


class Console(Proc):
    """A console driver: JSON commands in, JSON answers out."""

    node_id = ""

    def wait_up(self) -> str:
        ready = json.loads(self.line(UP_TIMEOUT, "start-up"))
        assert ready.get("ready"), f"{self.name}: unexpected first line {ready!r}"
        self.node_id = str(ready["node_id"])
        return self.node_id

    def call(self, command: dict[str, Any], timeout: float = CALL_TIMEOUT) -> Any:
        assert self.proc.stdin is not None
        if self.proc.poll() is not None:
            raise AssertionError(f"{self.name} is not running\n{self.stderr_tail()}")
        self.proc.stdin.write(json.dumps(command) + "\n")
        self.proc.stdin.flush()
        answer = json.loads(self.line(timeout, json.dumps(command)))
        if not answer.get("ok"):
            raise AssertionError(f"{self.name}: {command} failed: {answer.get('error')}")
        return answer.get("result")

    def press(self, *keys: str) -> None:
        self.call({"press": list(keys)}, timeout=CALL_TIMEOUT + KEY_TIMEOUT * len(keys))

    def type(self, text: str) -> None:
        self.call({"type": text}, timeout=CALL_TIMEOUT + KEY_TIMEOUT * len(text))

    def query(self, what: str) -> Any:
        return self.call({"query": what})


def keygen(path: Path, env: dict[str, str]) -> Path:
    made = subprocess.run(
        [sys.executable, "-m", "wmds", "keygen", str(path)],
        capture_output=True, text=True, env=env, timeout=UP_TIMEOUT, cwd=ROOT,
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    return path


# (member, kind, extra arguments): the roles of the seed's Table 1
ROBOTS = (("mapper", "mapper", ()), ("surveyor", "surveyor", ("--seed", "2")))
CONSOLES = (
    ("o1", ("--role", "operator", "--robot", "mapper", "--name", "operator-1")),
    ("o2", ("--role", "operator", "--robot", "surveyor", "--name", "operator-2")),
    ("commander", ("--role", "commander", "--name", "commander")),
    ("analyst", ("--role", "analyst", "--name", "analyst")),
)


class Team:
    """``team = Team(tmp_path, net); team.start()``; `team.close()` stops everything."""

    def __init__(self, base: Path, net: TeamNet) -> None:
        self.base = base
        self.net = net
        self.logs = base / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env["WMDS_CONFIG_DIR"] = str(base / "config")
        for name in ("WMDS_NODE", "WMDS_TEAM_KEY_FILE", "WMDS_DATA_DIR"):
            env.pop(name, None)
        env["PYTHONUNBUFFERED"] = "1"
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
        self.env = env
        self.key = keygen(base / "team.key", env)
        self.robots: dict[str, Robot] = {}
        self.consoles: dict[str, Console] = {}

    def node_args(self, member: str) -> list[str]:
        return [
            "--data", str(self.base / "data" / member),
            "--iface", self.net.iface(member),
            "--group", self.net.group,
            "--port", str(self.net.port),
            "--team-key", str(self.key),
            "--sync", "normal",
        ]  # fmt: skip

    def start(self) -> None:
        try:
            for member, kind, extra in ROBOTS:
                argv = [*self.net.prefix(member), sys.executable, "-m", "wm_robots", kind,
                        "--name", member, *extra, *self.node_args(member)]  # fmt: skip
                self.robots[member] = Robot(member, argv, self.env, self.logs)
            for member, extra in CONSOLES:
                argv = [*self.net.prefix(member), sys.executable, "-m",
                        "tests.e2e.console_driver", *extra, *self.node_args(member)]  # fmt: skip
                self.consoles[member] = Console(member, argv, self.env, self.logs)
            for proc in [*self.robots.values(), *self.consoles.values()]:
                proc.wait_up()
        except BaseException:
            self.close()
            raise

    def all(self) -> Iterable[Proc]:
        return [*self.consoles.values(), *self.robots.values()]

    def close(self) -> None:
        """Stop every process (all asked at once, SIGKILL after STOP_TIMEOUT), then remove
        the network."""
        procs = list(self.all())
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.terminate()
        deadline = time.monotonic() + STOP_TIMEOUT
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.stop(deadline)
        self.net.close()

    def tracebacks(self) -> list[str]:
        return [p.stderr_tail(60) for p in self.all() if "Traceback" in p.stderr()]


# -- waiting -----------------------------------------------------------------------------------


def eventually(
    check: Callable[[], tuple[bool, Any]], step: str, who: str, what: str, timeout: float
) -> Any:
    """Poll `check` (returns (ok, what was seen)) until ok; fail naming step, node and what."""
    deadline = time.monotonic() + timeout
    seen: Any = None
    while True:
        ok, seen = check()
        if ok:
            return seen
        if time.monotonic() > deadline:
            shown = json.dumps(seen, default=str)
            if len(shown) > 1500:
                shown = shown[:1500] + "..."
            raise AssertionError(f"step {step}: on {who}: {what}: not within {timeout} s;"
                                 f" last seen: {shown}")  # fmt: skip
        time.sleep(0.2)
