"""Small helpers shared by test packages: waiting for a condition, killing a subprocess mid-run,
`ip` commands for the network-namespace tests, the REST token of a node's data directory."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


async def eventually(
    condition: Callable[[], object], timeout: float = 5.0, what: str = "condition"
) -> None:
    """Wait until `condition()` is true, polling every 20 ms; fail after `timeout` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not reached within {timeout} s")
        await asyncio.sleep(0.02)


def run_and_kill(
    args: list[str], kill_after: int, delay: float, timeout: float = 30.0
) -> list[str]:
    """Run `python ARGS...`, read `kill_after` lines of its stdout, wait `delay` s, SIGKILL it
    (mid-burst) and return every line it printed before it died."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(
        [sys.executable, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    watchdog = threading.Timer(timeout, proc.kill)
    watchdog.start()
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        while len(lines) < kill_after:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
        if len(lines) < kill_after:
            proc.wait()
            errors = proc.stderr.read() if proc.stderr is not None else ""
            pytest.fail(f"{args[0]} stopped after {len(lines)} lines: {errors}")
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        lines.extend(proc.stdout.readlines())  # what it printed before it died
        proc.wait()
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
    assert proc.returncode == -signal.SIGKILL, f"{args[0]} exited {proc.returncode}"
    return lines


IP_TIMEOUT = 15.0  # s for one `ip` command


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``ip ARGS`` (iproute2); a failure is an AssertionError with its stderr if `check`."""
    result = subprocess.run(
        ["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT, check=False
    )
    if check and result.returncode != 0:
        raise AssertionError(f"ip {' '.join(args)} failed: {result.stderr.strip()}")
    return result


def namespaces() -> set[str]:
    """The network namespaces that exist now."""
    listed = ip("netns", "list", check=False).stdout
    return {line.split()[0] for line in listed.splitlines() if line.strip()}


def node_token(data_dir: Path) -> str:
    """The REST token a `wmds run` node keeps in ``DATA_DIR/node.json`` (field ``token``)."""
    token = json.loads((Path(data_dir) / "node.json").read_text(encoding="utf-8"))["token"]
    assert isinstance(token, str) and token, f"no token in {data_dir}/node.json"
    return token


def node_auth(data_dir: Path) -> dict[str, str]:
    """The ``Authorization`` header of requests to the node of `data_dir`."""
    return {"Authorization": f"Bearer {node_token(data_dir)}"}
