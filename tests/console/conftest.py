"""Fixtures of the console tests: live nodes (the same as tests/aio: a private group per
test), and a private tmux server to run a console in a real terminal (`tmux`).

`Tmux` is a tmux server of its own (``-L NAME -f /dev/null``: its own socket, no config
file) with one session and one pane of the size asked. tmux missing: when running as root
with apt-get, the fixture tries ``apt-get install -y tmux`` once; otherwise (or when that
fails) the test is skipped with the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shlex
import shutil
import signal
import subprocess
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.aio.conftest import make_node, net

__all__ = ["make_node", "net", "tmux"]

REPO = Path(__file__).resolve().parents[2]
EXITED = "wm-console exited with status "
INSTALL_S = 120.0

_install_tried: list[str | None] = []  # the result of the one install attempt


def find_tmux() -> str | None:
    """tmux's path; installs it with apt-get (once, as root) where it is missing."""
    path = shutil.which("tmux")
    if path is not None:
        return path
    if not _install_tried:
        _install_tried.append(None)
        apt = shutil.which("apt-get")
        if apt is not None and hasattr(os, "geteuid") and os.geteuid() == 0:
            env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
            with contextlib.suppress(OSError, subprocess.SubprocessError):
                subprocess.run(
                    [apt, "install", "-y", "-q", "tmux"],
                    env=env,
                    capture_output=True,
                    timeout=INSTALL_S,
                    check=False,
                )
            _install_tried[0] = shutil.which("tmux")
    return _install_tried[0]


class Tmux:
    """A private tmux server (``-L NAME -f /dev/null``): one session, one pane."""

    def __init__(self, binary: str) -> None:
        self.binary = binary
        self.socket = f"wmc-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.pids: list[int] = []  # consoles started: killed at teardown if still running
        self.socket_path = ""

    def run(self, *args: str, check: bool = True) -> str:
        done = subprocess.run(
            [self.binary, "-L", self.socket, "-f", "/dev/null", *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        if check and done.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: {done.stderr.strip()}")
        return done.stdout

    def start(self, command: list[str], cwd: Path, size: tuple[int, int] = (100, 30)) -> None:
        """The session's pane (`size` columns x lines) runs ``sh``, which runs ``command``
        and, once it has exited, prints `EXITED` with its status and sleeps: the pane (and the
        terminal state the command left behind) stays to be read. COLUMNS and LINES are
        unset: under pytest they can say 80x24, which would win over the pane's real size."""
        width, height = size
        shell = (
            f"{shlex.join(['env', '-u', 'COLUMNS', '-u', 'LINES', *command])};"
            f' echo "{EXITED}$?"; exec sleep 300'
        )
        self.run(
            "start-server",
            ";", "set-option", "-g", "default-size", f"{width}x{height}",
            ";", "new-session", "-d", "-s", "wmc", "-x", str(width), "-y", str(height),
            "-c", str(cwd), shlex.join(["sh", "-c", shell]),
        )  # fmt: skip
        self.socket_path = self.run("display-message", "-p", "#{socket_path}").strip()

    def screen(self) -> str:
        return self.run("capture-pane", "-p", "-t", "wmc")

    def fmt(self, name: str) -> str:
        return self.run("display-message", "-p", "-t", "wmc", f"#{{{name}}}").strip()

    def keys(self, *keys: str) -> None:
        self.run("send-keys", "-t", "wmc", *keys)

    def resize(self, width: int, height: int) -> None:
        """Resize the window (the console gets a SIGWINCH, as from a terminal resized)."""
        self.run("resize-window", "-t", "wmc", "-x", str(width), "-y", str(height))

    def kill(self) -> None:
        """Stop the server (a hangup of every pane), then SIGKILL a console that outlived it
        by more than a few seconds."""
        self.run("kill-server", check=False)
        if self.socket_path:
            with contextlib.suppress(OSError):
                os.unlink(self.socket_path)  # tmux leaves it behind
        for pid in self.pids:
            if not exits_within(pid, 3.0):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


@pytest.fixture
def tmux() -> Iterator[Tmux]:
    binary = find_tmux()
    if binary is None:
        pytest.skip(
            "tmux is not installed (and could not be installed: needs root and apt-get);"
            " install it (apt-get install tmux) to run the terminal test"
        )
    server = Tmux(binary)
    try:
        yield server
    finally:
        server.kill()


def running(pid: int) -> bool:
    """Whether `pid` is a live process (a zombie has exited)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def exits_within(pid: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while running(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def child_pid(parent: int, timeout: float = 5.0) -> int:
    """The pid of the (one) child process of ``parent`` (Linux /proc)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
            if int(fields[1]) == parent:
                return int(entry.name)
        time.sleep(0.05)
    raise AssertionError(f"process {parent} has no child")


def wait_for(tmux: Tmux, what: str, ok: Callable[[str], bool], timeout: float) -> str:
    """The screen once ``ok(screen)``; fails with the last screen after ``timeout``."""
    deadline = time.monotonic() + timeout
    screen = ""
    while time.monotonic() < deadline:
        screen = tmux.screen()
        if ok(screen):
            return screen
        if EXITED in screen:  # the console is gone: no use waiting
            break
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}; the screen was:\n{screen}")


async def wait_for_async(tmux: Tmux, what: str, ok: Callable[[str], bool], timeout: float) -> str:
    """`wait_for` for a test whose event loop runs nodes: the loop keeps running meanwhile."""
    deadline = time.monotonic() + timeout
    screen = ""
    while time.monotonic() < deadline:
        screen = await asyncio.to_thread(tmux.screen)
        if ok(screen):
            return screen
        if EXITED in screen:
            break
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}; the screen was:\n{screen}")
