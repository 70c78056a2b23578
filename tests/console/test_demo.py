"""`make demo`'s launcher (`python -m wm_console.demo`): it starts both robots, keeps its state in
one data directory, and leaves nothing running when it stops."""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

TIMEOUT = 30.0


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is not running: read its state
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().split(") ", 1)[1][0] != "Z"


def run_demo(data: Path, *extra: str) -> tuple[subprocess.Popen[str], list[int]]:
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    port = str(40000 + random.randrange(20000))
    command = [sys.executable, "-m", "wm_console.demo", "--no-console", "--data", str(data)]
    proc = subprocess.Popen(
        [*command, "--group", group, "--port", port, *extra],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    pids: list[int] = []
    deadline = time.monotonic() + TIMEOUT
    while len(pids) < 2 and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        found = re.search(r"started \(pid (\d+)", line)
        if found:
            pids.append(int(found.group(1)))
    return proc, pids


def wait_up(log: Path) -> None:
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        if log.exists() and " up, role robot" in log.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"the robot did not come up; its log:\n{log.read_text()}")


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT])
def test_the_demo_starts_both_robots_and_stops_them(tmp_path: Path, stop: int) -> None:
    data = tmp_path / "demo"
    proc, pids = run_demo(data)
    try:
        assert len(pids) == 2, "the launcher did not start two robots"
        wait_up(data / "mapper.log")
        wait_up(data / "surveyor.log")
        assert (data / "team.key").stat().st_mode & 0o777 == 0o600
        proc.send_signal(stop)
        proc.wait(TIMEOUT)
        deadline = time.monotonic() + 10
        while any(alive(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(pid) for pid in pids), "a robot was left running"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in pids:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_the_demo_keeps_its_state_and_reset_keeps_the_key(tmp_path: Path) -> None:
    data = tmp_path / "demo"
    proc, _ = run_demo(data)
    wait_up(data / "mapper.log")
    wait_up(data / "surveyor.log")
    proc.send_signal(signal.SIGTERM)
    proc.wait(TIMEOUT)
    key = (data / "team.key").read_bytes()
    node_dirs = sorted(p.name for p in data.iterdir() if p.is_dir())
    assert node_dirs == ["mapper", "surveyor"]
    assert (data / "mapper" / "node.db").exists()

    proc, _ = run_demo(data, "--reset")
    wait_up(data / "mapper.log")
    wait_up(data / "surveyor.log")
    proc.send_signal(signal.SIGTERM)
    proc.wait(TIMEOUT)
    assert (data / "team.key").read_bytes() == key  # teammates keep the same key
    log = (data / "mapper.log").read_text()
    assert log.count(" up, role robot") == 1  # the old log went with the reset
