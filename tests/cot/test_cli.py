"""The `wm-cot` command as a user runs it: a real process, its one-line errors and exit codes,
its up line, a TAK client served, a clean stop on SIGTERM."""

from __future__ import annotations

import os
import random
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from wm_cot.cli import main
from wmds.security.team_dir import add_member, credential_path, init_team

TIMEOUT = 20.0


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("team")
    init_team(directory)
    add_member(directory, "cot", "gateway", "cot-g1", issued_ms=1)
    add_member(directory, "analyst", "analyst", "analyst-a1", issued_ms=1)
    return directory


def net() -> list[str]:
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    return ["--group", group, "--port", str(40000 + random.randrange(20000)), "--iface",
            "127.0.0.1"]  # fmt: skip


def member(team: Path, name: str, data: Path) -> list[str]:
    return ["--credential", str(credential_path(team, name)), "--team-key",
            str(team / "team.key"), "--data", str(data)]  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give at least one link to TAK: --listen, --mesh or --tak-server"),
        (["--listen", "tcp://127.0.0.1:0", "--origin", "91,0"], "--origin"),
        (["--listen", "udp://127.0.0.1:8087"], "is not tcp://HOST:PORT"),
        (["--mesh", "239.2.3.1"], "is not udp://HOST:PORT"),
        (["--listen", "tcp://127.0.0.1:0", "--proto", "json"], "invalid choice: 'json'"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--name", "cot", "--insecure", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_a_member_that_is_not_a_gateway_is_refused(
    team: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [*member(team, "analyst", tmp_path / "a"), "--listen", "tcp://127.0.0.1:0"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "analyst.cred is an analyst's credential, not a gateway's" in err, err


def test_it_serves_tak_clients_and_stops_cleanly_on_sigterm(team: Path, tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "wm_cot", *member(team, "cot", tmp_path / "cot"), *net(),
         "--origin", "52.0907,5.1214,15", "--listen", "tcp://127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        up = proc.stdout.readline()
        found = re.search(r"listening tcp://127\.0\.0\.1:(\d+)", up)
        assert found is not None, up + proc.stderr.read() if proc.stderr else up
        assert "role gateway, origin 52.0907000,5.1214000,15" in up
        with socket.create_connection(("127.0.0.1", int(found.group(1))), timeout=TIMEOUT):
            pass  # served (there is nothing to show yet)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=TIMEOUT)
        assert proc.returncode == 0, err
        assert err.rstrip().endswith("wm-cot: stopped") and "Traceback" not in err
        assert "anyone who can reach" not in err  # loopback only: no exposure warning
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_a_team_without_an_origin_refuses_to_start_the_gateway(team: Path, tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "wm_cot", *member(team, "cot", tmp_path / "cot"), *net(),
         "--listen", "tcp://127.0.0.1:0"],
        capture_output=True, text=True, timeout=TIMEOUT,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "the team has no map origin on the earth yet: give --origin LAT,LON" in done.stderr
    assert "Traceback" not in done.stderr
