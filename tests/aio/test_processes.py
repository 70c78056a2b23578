"""Nodes in separate processes: a team of three converges, and a put that returned survives
SIGKILL of its process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from tests.aio.conftest import Net
from wmds.core import ReplicaConfig
from wmds.storage import SqliteStorage, open_replica

ROOT = Path(__file__).resolve().parents[2]


def spawn(mode: str, name: str, data: Path, net: Net, *extra: str) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "tests.aio.node_proc", mode, "--name", name]
    command += ["--data", str(data), "--group", net.group, "--port", str(net.port), *extra]
    return subprocess.Popen(
        command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def stored_keys(path: Path, topic: str) -> tuple[str, list[str]]:
    """The node id and the keys of `topic` in a node's data file."""
    with SqliteStorage(path) as peek:
        node_id = peek.node_id
    assert node_id is not None
    replica, storage = open_replica(path, ReplicaConfig(node_id=node_id, subscribe_all=True))
    storage.close()
    return node_id, replica.keys(topic)


def test_three_processes_converge(tmp_path: Path, net: Net) -> None:
    names = ["alpha", "bravo", "charlie"]
    procs = [spawn("team", n, tmp_path / n, net, "--team", ",".join(names)) for n in names]
    try:
        results = [proc.communicate(timeout=20) for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    for proc, (out, err) in zip(procs, results, strict=True):
        assert proc.returncode == 0, (out, err)
        assert "converged" in out
    for name in names:  # and each kept the team's keys on disk
        node_id, keys = stored_keys(tmp_path / name / "node.db", "team")
        assert node_id.startswith(name + "-")
        assert keys == [f"/from/{n}" for n in names]


def test_a_put_that_returned_survives_sigkill(tmp_path: Path, net: Net) -> None:
    proc = spawn("writer", "writer", tmp_path / "w", net)
    last = -1
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            last = int(line.split()[1])
            if last >= 30:
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.communicate(timeout=5)
    assert last >= 30, proc.stderr
    _, keys = stored_keys(tmp_path / "w" / "node.db", "log")
    held = {int(key.rsplit("/", 1)[1]) for key in keys}
    assert set(range(last + 1)) <= held  # every put that had returned, maybe one more
