"""`make demo`'s launcher (`python -m wm_console.demo`): it makes the demo's team and every
member's credential the first time, starts both robots with theirs, keeps its state in one data
directory (an older demo's migrated), and leaves nothing running when it stops."""

from __future__ import annotations

import os
import random
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wm_console import demo
from wmds.security import generate_key_file, load_key
from wmds.security.team_dir import list_members, load_credential
from wmds.storage.sqlite import SqliteStorage

TIMEOUT = 30.0
MEMBERS = ["analyst", "commander", "cot", "mapper", "operator-1", "operator-2", "surveyor"]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is not running: read its state
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().split(") ", 1)[1][0] != "Z"


def run_demo(data: Path, *extra: str, started: int = 2) -> tuple[subprocess.Popen[str], list[int]]:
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
    while len(pids) < started and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        found = re.search(r"started \(pid (\d+)", line)
        if found:
            pids.append(int(found.group(1)))
    return proc, pids


def cmdline(pid: int) -> list[str]:
    with open(f"/proc/{pid}/cmdline", "rb") as file:
        return file.read().decode().split("\0")


def wait_up(log: Path) -> None:
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        if log.exists() and " up, role robot" in log.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"the robot did not come up; its log:\n{log.read_text()}")


def stop_demo(proc: subprocess.Popen[str], pids: list[int], signum: int) -> None:
    """Stop the launcher with `signum`: every process it started must be gone soon after."""
    proc.send_signal(signum)
    proc.wait(TIMEOUT)
    deadline = time.monotonic() + 10
    while any(alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(pid) for pid in pids), "a process it started was left running"


def kill_left(proc: subprocess.Popen[str], pids: list[int]) -> None:
    if proc.poll() is None:
        proc.kill()
    for pid in pids:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT])
def test_the_demo_starts_both_robots_and_stops_them(tmp_path: Path, stop: int) -> None:
    data = tmp_path / "demo"
    proc, pids = run_demo(data)
    try:
        assert len(pids) == 2, "the launcher did not start two robots"
        wait_up(data / "mapper.log")
        wait_up(data / "surveyor.log")
        team = data / "team"
        for path in [team / "authority.key", team / "team.key", *team.glob("members/*")]:
            assert path.stat().st_mode & 0o777 == 0o600, path
        assert sorted(p.stem for p in (team / "members").glob("*.cred")) == MEMBERS
        for pid, name in zip(pids, ["mapper", "surveyor"], strict=True):
            command = cmdline(pid)  # each robot runs as its member
            cred = team / "members" / f"{name}.cred"
            assert command[command.index("--credential") + 1] == str(cred)
            assert command[command.index("--data") + 1] == str(data / "nodes" / name)
            member = load_credential(cred).member
            assert f"node {member} ({name}) up" in (data / f"{name}.log").read_text()
        stop_demo(proc, pids, stop)
    finally:
        kill_left(proc, pids)


def test_with_cot_the_demo_runs_the_gateway_and_a_tak_client_sees_the_robots(
    tmp_path: Path,
) -> None:
    data = tmp_path / "demo"
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc, pids = run_demo(data, "--cot", "--cot-listen", f"tcp://127.0.0.1:{port}", started=3)
    try:
        assert len(pids) == 3, "the launcher did not start both robots and the gateway"
        deadline = time.monotonic() + TIMEOUT
        while " up, role gateway" not in _text(data / "cot.log"):
            assert time.monotonic() < deadline, _text(data / "cot.log")
            time.sleep(0.1)
        assert f"listening tcp://127.0.0.1:{port}" in _text(data / "cot.log")
        with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT) as client:
            received = b""
            while received.count(b'type="a-f-G-E-V"') < 2:  # both robots, as TAK shows them
                assert time.monotonic() < deadline + TIMEOUT, received[-300:]
                received += client.recv(65536)
        stop_demo(proc, pids, signal.SIGTERM)
    finally:
        kill_left(proc, pids)


def _text(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def team_files(data: Path) -> dict[str, bytes]:
    team = data / "team"
    return {str(p.relative_to(team)): p.read_bytes() for p in team.rglob("*") if p.is_file()}


def test_the_demo_keeps_its_state_and_reset_keeps_the_team(tmp_path: Path) -> None:
    data = tmp_path / "demo"
    proc, _ = run_demo(data)
    wait_up(data / "mapper.log")
    wait_up(data / "surveyor.log")
    proc.send_signal(signal.SIGTERM)
    proc.wait(TIMEOUT)
    team = team_files(data)
    assert sorted(p.name for p in (data / "nodes").iterdir()) == ["mapper", "surveyor"]
    assert (data / "nodes" / "mapper" / "node.db").exists()

    proc, _ = run_demo(data, "--reset")
    wait_up(data / "mapper.log")
    wait_up(data / "surveyor.log")
    proc.send_signal(signal.SIGTERM)
    proc.wait(TIMEOUT)
    assert team_files(data) == team  # teammates keep their credentials and the key
    log = (data / "mapper.log").read_text()
    assert log.count(" up, role robot") == 1  # the old log went with the reset


# -- the launcher's preparation, in-process (no processes started) ------------------------------


def test_a_second_run_reuses_the_team_and_the_node_directories(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "demo"
    ids = demo.prepare(data, False)
    assert "made the demo's team" in capsys.readouterr().err
    assert sorted(ids) == MEMBERS
    assert data.stat().st_mode & 0o777 == 0o700
    entries = {e.name: e for e in list_members(data / "team")}
    assert entries["operator-1"].robot == ids["mapper"]
    assert entries["operator-2"].robot == ids["surveyor"]
    assert {name: e.role for name, e in entries.items()} == {
        "analyst": "analyst",
        "commander": "commander",
        "cot": "gateway",
        "mapper": "robot",
        "operator-1": "operator",
        "operator-2": "operator",
        "surveyor": "robot",
    }
    (data / "nodes" / "mapper").mkdir()
    with SqliteStorage(data / "nodes" / "mapper" / "node.db") as storage:
        storage.claim_node_id(ids["mapper"])  # as the mapper's node does
    before = team_files(data)

    assert demo.prepare(data, False) == ids
    assert capsys.readouterr().err == ""  # nothing made, nothing moved
    assert team_files(data) == before
    assert (data / "nodes" / "mapper" / "node.db").exists()


def test_a_missing_credential_is_issued_again(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "demo"
    ids = demo.prepare(data, False)
    (data / "team" / "members" / "analyst.cred").unlink()
    again = demo.prepare(data, False)
    assert "issued the missing credentials of analyst" in capsys.readouterr().err
    assert again["mapper"] == ids["mapper"] and again["analyst"] != ids["analyst"]


def test_the_started_commands_carry_the_credentials(tmp_path: Path) -> None:
    data = tmp_path / "demo"
    net = ["--group", "239.255.1.2", "--port", "47001", "--iface", "127.0.0.1"]
    robot = demo.robot_command("mapper", "mapper", ["--explore"], data, net)
    assert robot[robot.index("--credential") + 1] == str(data / "team/members/mapper.cred")
    assert robot[robot.index("--data") + 1] == str(data / "nodes/mapper")
    assert "--name" not in robot  # the credential names it
    for role, member in [("commander", "commander"), ("operator", "operator-1")]:
        console = demo.console_command(role, data, net)
        assert console[console.index("--role") + 1] == role
        assert console[console.index("--credential") + 1] == str(
            data / f"team/members/{member}.cred"
        )
        assert console[console.index("--data") + 1] == str(data / f"nodes/{member}")


def test_the_launcher_says_how_the_others_join(tmp_path: Path) -> None:
    data = tmp_path / "demo"
    args = demo.build_parser().parse_args(["--data", str(data), "--port", "47001"])
    lines = demo.join_hints(data, args, "commander")
    assert len(lines) == 3  # operator-1, operator-2, the analyst: not the commander here
    for line, member in zip(lines, ["operator-1", "operator-2", "analyst"], strict=True):
        assert f"--credential {data / 'team/members' / member}.cred" in line
        assert f"--data {data / 'nodes' / member}" in line
        assert "--port 47001" in line and "--team-key" not in line and "--group" not in line
    assert "--role operator" in lines[0] and "--role analyst" in lines[2]


def test_an_old_demo_directory_is_migrated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The demo before credentials: DATA/team.key, and node directories DATA/NAME whose
    stores belong to node ids that are no members (a member's node would refuse them)."""
    data = tmp_path / "demo"
    data.mkdir()
    key = generate_key_file(data / "team.key")
    for name in ("mapper", "operator-1"):
        (data / name).mkdir()
        with SqliteStorage(data / name / "node.db") as storage:
            storage.claim_node_id(f"{name}-0a0b0c")
    (data / "mapper.log").write_text("old log\n")

    ids = demo.prepare(data, False)
    err = capsys.readouterr().err
    assert err.count("\n") == 2  # one line for the migration, one for the new team
    assert "made by the demo before team credentials" in err
    assert load_key(data / "team" / "team.key") == key  # old terminals still hear the team
    assert not (data / "team.key").exists()
    assert sorted(p.name for p in (data / "old").iterdir()) == ["mapper", "operator-1"]
    assert not (data / "mapper").exists() and not (data / "operator-1").exists()
    assert (data / "mapper.log").read_text() == "old log\n"
    assert sorted(ids) == MEMBERS

    demo.prepare(data, True)  # --reset: the old data goes too, the team stays
    assert "reset: removed" in capsys.readouterr().err
    assert not (data / "old").exists() and not (data / "mapper.log").exists()
    assert load_key(data / "team" / "team.key") == key


def test_a_node_directory_of_another_team_is_moved_aside(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "demo"
    demo.prepare(data, False)
    (data / "nodes" / "surveyor").mkdir()
    with SqliteStorage(data / "nodes" / "surveyor" / "node.db") as storage:
        storage.claim_node_id("surveyor-123456")  # a member of a team made before
    ids = demo.prepare(data, False)
    err = capsys.readouterr().err
    assert f"held node surveyor-123456, not member surveyor ({ids['surveyor']})" in err
    assert (data / "old" / "surveyor-123456" / "node.db").exists()
    assert not (data / "nodes" / "surveyor").exists()


def test_an_unusable_team_is_one_line_and_no_traceback(tmp_path: Path) -> None:
    data = tmp_path / "demo"
    demo.prepare(data, False)
    (data / "team" / "authority.key").unlink()
    result = subprocess.run(
        [sys.executable, "-m", "wm_console.demo", "--no-console", "--data", str(data)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "no authority key" in result.stderr and "move" in result.stderr
