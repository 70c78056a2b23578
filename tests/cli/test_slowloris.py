"""Slowloris against a real `wmds run` process (issue 12): many half-open connections (connect,
send part of a request line, never finish) while a legitimate client sends a GET.

The node starts with a low soft limit of open files (256, as a shell with `ulimit -n 256`
would give it): it raises the limit to the hard one at start, so 300 half-open connections
do not exhaust its descriptors. With the hard limit low too, it keeps fewer connections than
it has descriptors and sheds the oldest unfinished ones. Either way the GET is answered, the
node's CPU stays low, and it logs no traceback (before: the GET timed out, and asyncio logged
a traceback per failed accept, thousands a second).
"""

from __future__ import annotations

import json
import os
import resource
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.cli.test_cli import NodeProcess, private_net
from tests.helpers import node_auth

HALF_OPEN = 300
SOFT = 256


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["WMDS_CONFIG_DIR"] = str(tmp_path / "config")
    for name in ("WMDS_NODE", "WMDS_TEAM_KEY_FILE", "WMDS_TOKEN"):
        env.pop(name, None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def opened() -> Iterator[list[socket.socket]]:
    sockets: list[socket.socket] = []
    yield sockets
    for sock in sockets:
        sock.close()


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def half_open(url: str, count: int, opened: list[socket.socket]) -> None:
    host, port = url.removeprefix("http://").rsplit(":", 1)
    for _ in range(count):
        sock = socket.create_connection((host, int(port)), timeout=5)
        sock.sendall(b"GET /api/v1/node HT")
        opened.append(sock)


def slowloris(
    tmp_path: Path, env: dict[str, str], opened: list[socket.socket], limits: tuple[int, int]
) -> tuple[NodeProcess, float, float, dict[str, object]]:
    """Start a node with `limits`, hold `HALF_OPEN` half-open connections, time a GET; the
    node, the GET's time, the node's CPU seconds over 3 s of holding, and its REST stats."""
    args = ["--name", "target", "--data", "t", "--insecure", "--rest", "127.0.0.1:0"]
    node = NodeProcess([*args, *private_net()], env, tmp_path, open_files=limits)
    url = node.wait_serving()
    half_open(url, HALF_OPEN, opened)
    time.sleep(0.5)
    started = time.monotonic()
    response = httpx.get(f"{url}/api/v1/node", headers=node_auth(node.data), timeout=10)
    get_s = time.monotonic() - started
    assert response.status_code == 200, response.text
    before = cpu_seconds(node.proc.pid)
    time.sleep(3.0)
    cpu = cpu_seconds(node.proc.pid) - before
    rest = httpx.get(f"{url}/api/v1/node", headers=node_auth(node.data), timeout=10).json()["rest"]
    return node, get_s, cpu, rest


def test_half_open_connections_with_a_low_soft_limit(
    tmp_path: Path, env: dict[str, str], opened: list[socket.socket]
) -> None:
    hard = resource.getrlimit(resource.RLIMIT_NOFILE)[1]
    if hard != resource.RLIM_INFINITY and hard < 2 * HALF_OPEN:
        pytest.skip(f"the hard limit of open files ({hard}) is too low for this probe")
    node, get_s, cpu, rest = slowloris(tmp_path, env, opened, (SOFT, hard))
    try:
        assert get_s < 1.0, f"the GET took {get_s:.2f} s"
        assert cpu < 0.5, f"the node used {cpu:.2f} s of CPU in 3 s"
        assert rest["accept_errors"] == 0, rest  # the limit was raised: no descriptor ran out
        assert rest["connections"] >= HALF_OPEN, rest  # all held: there was room for them
    finally:
        assert node.stop(signal.SIGTERM) == 0
    assert "Traceback" not in node.stderr, node.stderr[-2000:]
    assert len(node.stderr.splitlines()) <= 10, node.stderr[-2000:]


def test_half_open_connections_with_a_low_hard_limit(
    tmp_path: Path, env: dict[str, str], opened: list[socket.socket]
) -> None:
    node, get_s, cpu, rest = slowloris(tmp_path, env, opened, (SOFT, SOFT))
    try:
        assert get_s < 1.0, f"the GET took {get_s:.2f} s"
        assert cpu < 0.5, f"the node used {cpu:.2f} s of CPU in 3 s"
        assert rest["connections_max"] == SOFT - 64 - 64, rest  # room for one accept batch
        assert rest["accept_errors"] == 0, rest  # never out of descriptors
        assert rest["connections"] <= rest["connections_max"], rest
        assert rest["connections_shed"] >= 1, rest
    finally:
        assert node.stop(signal.SIGTERM) == 0
    assert "Traceback" not in node.stderr, node.stderr[-2000:]
    assert len(node.stderr.splitlines()) <= 20, node.stderr[-2000:]
    print(json.dumps({"get_s": get_s, "cpu_s": cpu, "rest": rest}))
