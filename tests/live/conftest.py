"""Fixtures of the live team tests: real `wmds run` processes on 127.0.0.1.

Each test gets its own multicast group (239.255.x.y) and port (40000 + random), a team key
made with `wmds keygen` in its tmp_path, and `WMDS_CONFIG_DIR` in its tmp_path, so nothing it
does reaches another test, another run, or the user's configuration. Every process started is
SIGKILLed at teardown if it still runs.
"""

from __future__ import annotations

import json
import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import httpx
import pytest

from tests.helpers import node_auth

START_TIMEOUT = 20.0  # s for a node to print its REST URL
STOP_TIMEOUT = 10.0
API = "/api/v1"
TOPIC = "team"


@dataclass(frozen=True)
class Net:
    group: str
    port: int


def keygen(path: Path, env: dict[str, str]) -> Path:
    made = subprocess.run(
        [sys.executable, "-m", "wmds", "keygen", str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=START_TIMEOUT,
    )
    assert made.returncode == 0, made.stderr
    return path


class LiveNode:
    """A `wmds run` process on a data directory; `restart()` starts it again on the same one."""

    def __init__(self, name: str, args: list[str], data: Path, env: dict[str, str], cwd: Path):
        self.name = name
        self.args = args
        self.data = data
        self.env = env
        self.cwd = cwd
        self.proc: subprocess.Popen[str] | None = None
        self.url = ""
        self.stderr_path = cwd / f"{name}.stderr"
        self.client = httpx.Client(timeout=5.0)  # with the node's token once it serves

    # -- process --------------------------------------------------------------------------

    def start(self) -> LiveNode:
        assert self.proc is None or self.proc.poll() is not None, "already running"
        err = self.stderr_path.open("a")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "wmds", "run", *self.args],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=self.env,
            cwd=self.cwd,
        )
        err.close()
        lines: queue.Queue[str | None] = queue.Queue()
        proc = self.proc

        def read() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.put(line)
            lines.put(None)

        threading.Thread(target=read, daemon=True).start()
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            if line.startswith("REST "):
                self.url = line.split()[1].rstrip("/")
                self.client.headers.update(node_auth(self.data))  # kept across restarts
                return self
        self.kill()
        raise AssertionError(f"{self.name} did not serve; stderr:\n{self.stderr()}")

    def stderr(self) -> str:
        return self.stderr_path.read_text() if self.stderr_path.exists() else ""

    def signal(self, signum: int) -> int:
        """Send `signum` and wait for the process to end; its exit status."""
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
        try:
            return self.proc.wait(timeout=STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"{self.name} did not stop on signal {signum}") from None

    def kill(self) -> int:
        return self.signal(signal.SIGKILL)

    def terminate(self) -> int:
        return self.signal(signal.SIGTERM)

    def restart(self, net: Net | None = None) -> LiveNode:
        """Start it again on the same data directory (SIGTERM first if it runs); with `net`,
        on that group and port from now on (e.g. one of its own, to isolate it)."""
        if self.proc is not None and self.proc.poll() is None:
            self.terminate()
        if net is not None:
            args = list(self.args)
            args[args.index("--group") + 1] = net.group
            args[args.index("--port") + 1] = str(net.port)
            self.args = args
        return self.start()

    def args_net(self) -> tuple[str, int]:
        return self.args[self.args.index("--group") + 1], int(
            self.args[self.args.index("--port") + 1]
        )

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    # -- REST -----------------------------------------------------------------------------

    def info(self) -> dict[str, Any]:
        response = self.client.get(f"{self.url}{API}/node")
        response.raise_for_status()
        return response.json()

    def file_info(self) -> dict[str, Any]:
        return json.loads((self.data / "node.json").read_text())

    def put(self, key: str, value: dict[str, Any], topic: str = TOPIC) -> httpx.Response:
        return self.client.put(f"{self.url}{API}/topics/{topic}/items{key}", json=value)

    def get(self, key: str, topic: str = TOPIC) -> dict[str, Any] | None:
        response = self.client.get(f"{self.url}{API}/topics/{topic}/items{key}")
        if response.status_code == 404:
            return None
        response.raise_for_status()
        return response.json()["value"]

    def keys(self, prefix: str = "/", topic: str = TOPIC) -> list[str]:
        response = self.client.get(
            f"{self.url}{API}/topics/{topic}/keys", params={"prefix": prefix}
        )
        if response.status_code == 404:
            return []
        response.raise_for_status()
        return list(response.json()["keys"])

    def dropped(self) -> dict[str, int]:
        return dict(self.info()["counters"]["dropped"])

    def close(self) -> None:
        self.client.close()


class Spawn(Protocol):
    def __call__(
        self, name: str, *, key: Path | None = None, data: Path | None = None
    ) -> LiveNode: ...


def random_net() -> Net:
    return Net(
        f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}",
        40000 + random.randrange(20000),
    )


@pytest.fixture
def net() -> Net:
    """A multicast group and port of this test only."""
    return random_net()


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["WMDS_CONFIG_DIR"] = str(tmp_path / "config")
    for name in ("WMDS_NODE", "WMDS_TEAM_KEY_FILE", "WMDS_DATA_DIR"):
        env.pop(name, None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def team_key(tmp_path: Path, env: dict[str, str]) -> Path:
    return keygen(tmp_path / "team.key", env)


@pytest.fixture
def spawn(tmp_path: Path, env: dict[str, str], net: Net, team_key: Path) -> Iterator[Spawn]:
    """``spawn("alpha")``: a started node of the team (or with `key`: of another team)."""
    started: list[LiveNode] = []

    def start(name: str, *, key: Path | None = None, data: Path | None = None) -> LiveNode:
        data_dir = data or tmp_path / name
        args = [
            "--name", name,
            "--data", str(data_dir),
            "--iface", "127.0.0.1",
            "--group", net.group,
            "--port", str(net.port),
            "--rest", "127.0.0.1:0",
            "--team-key", str(key or team_key),
        ]  # fmt: skip
        node = LiveNode(name, args, data_dir, env, tmp_path)
        started.append(node)
        return node.start()

    yield start
    for node in started:
        if node.running:
            node.kill()
        node.close()


def eventually(check: Callable[[], bool], what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.1)
