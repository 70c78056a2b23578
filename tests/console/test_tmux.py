"""`wm-console` in a real terminal: tmux.

Runs ``python -m wm_console --role commander --insecure`` (an embedded node on a private random
multicast group and port of 127.0.0.1) as the only process of a pane of a private tmux server
(its own socket, no config file, 100x30), waits until the screen shows the console, types keys
through the real bindings (``a`` Assume Command, ``o`` Start Operation, ``?`` help and Esc),
reads the screen back with ``capture-pane``, then sends SIGHUP (what a dropped SSH link does)
to the console's process and checks that it exited (status 129) and restored the terminal: the
alternate screen is off, the cursor is visible, no mouse reporting is left on (tmux's
``alternate_on``, ``cursor_flag``, ``mouse_*_flag`` formats). The pane runs ``sh``, which runs
the console and stays afterwards, so the pane's state is what the console left behind (a dead
pane kept by ``remain-on-exit`` would not do: tmux hides the cursor of a dead pane).

tmux missing: when running as root with apt-get, the test tries ``apt-get install -y tmux``
once; otherwise (or when that fails) it is skipped with the reason. Bounded: about 5-10 s.
"""

from __future__ import annotations

import contextlib
import os
import random
import shlex
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
WIDTH, HEIGHT = 100, 30
READY_S = 20.0  # the first screen (a loaded machine: imports, node start)
STEP_S = 5.0  # one key's effect
EXIT_S = 8.0  # the process is gone after SIGHUP (it stops its node first)
INSTALL_S = 120.0
EXITED = "wm-console exited with status "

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

    def start(self, command: list[str], cwd: Path) -> None:
        """The session's pane runs ``sh``, which runs ``command`` and, once it has exited,
        prints `EXITED` with its status and sleeps: the pane (and the terminal state the
        command left behind) stays to be read. COLUMNS and LINES are unset: under pytest they
        can say 80x24, which would win over the pane's real size."""
        shell = (
            f"{shlex.join(['env', '-u', 'COLUMNS', '-u', 'LINES', *command])};"
            f' echo "{EXITED}$?"; exec sleep 300'
        )
        self.run(
            "start-server",
            ";", "set-option", "-g", "default-size", f"{WIDTH}x{HEIGHT}",
            ";", "new-session", "-d", "-s", "wmc", "-x", str(WIDTH), "-y", str(HEIGHT),
            "-c", str(cwd), shlex.join(["sh", "-c", shell]),
        )  # fmt: skip
        self.socket_path = self.run("display-message", "-p", "#{socket_path}").strip()

    def screen(self) -> str:
        return self.run("capture-pane", "-p", "-t", "wmc")

    def fmt(self, name: str) -> str:
        return self.run("display-message", "-p", "-t", "wmc", f"#{{{name}}}").strip()

    def keys(self, *keys: str) -> None:
        self.run("send-keys", "-t", "wmc", *keys)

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


def console_command(data: Path) -> list[str]:
    group = f"239.255.{random.randrange(100, 255)}.{random.randrange(1, 255)}"
    port = str(40000 + random.randrange(20000))
    return [
        sys.executable, "-m", "wm_console", "--role", "commander", "--insecure",
        "--data", str(data), "--group", group, "--port", port, "--iface", "127.0.0.1",
    ]  # fmt: skip


def test_console_in_tmux_keys_and_sighup_restore(tmux: Tmux, tmp_path: Path) -> None:
    started = time.monotonic()
    tmux.start(console_command(tmp_path / "commander"), REPO)

    screen = wait_for(
        tmux,
        "the commander's first screen",
        lambda s: "OPERATION STOPPED" in s and "Press a to Assume Command" in s,
        READY_S,
    )
    assert "command: nobody" in screen
    # While it runs the console owns the screen: the checks after SIGHUP are not vacuous.
    assert tmux.fmt("alternate_on") == "1"
    assert tmux.fmt("cursor_flag") in ("0", "")
    assert tmux.fmt("mouse_any_flag") in ("1", "")
    pid = child_pid(int(tmux.fmt("pane_pid")))  # the pane runs sh, which runs the console
    tmux.pids.append(pid)

    tmux.keys("a")
    screen = wait_for(
        tmux,
        "command held after a",
        lambda s: "command: you" in s and "you hold command" in s,
        STEP_S,
    )
    assert "OPERATION STOPPED" in screen

    tmux.keys("o")
    screen = wait_for(tmux, "the running indicator after o", lambda s: "OPERATION RUNNING" in s,
                      STEP_S)  # fmt: skip
    assert "OPERATION STOPPED" not in screen
    assert "operation STARTED" in screen  # the status line
    # who started it: this node, whose writes nothing verifies here (no team authority)
    assert "started by commander (unverified) · command: you" in screen
    assert "INSECURE: writers not verified" in screen  # the node view's title

    tmux.keys("?")
    screen = wait_for(tmux, "the help screen", lambda s: "Commander: keys" in s, STEP_S)
    for line in ("Assume Command", "Start Operation", "Designate POI", "Esc closes"):
        assert line in screen
    tmux.keys("Escape")
    screen = wait_for(tmux, "the help closed", lambda s: "Commander: keys" not in s, STEP_S)
    assert "OPERATION RUNNING" in screen  # still on the commander's screen
    lines = screen.splitlines()
    assert len(lines) == HEIGHT and "Quit" in lines[-1]  # the footer, on the last line
    assert tmux.fmt("window_width") == str(WIDTH)

    os.kill(pid, signal.SIGHUP)
    after = wait_for(tmux, "the console's exit after SIGHUP", lambda s: EXITED in s, EXIT_S)
    assert f"{EXITED}{128 + signal.SIGHUP}" in after  # the app's exit status for SIGHUP
    with pytest.raises(ProcessLookupError):  # exited and reaped by sh: gone, not a zombie
        os.kill(pid, 0)

    # The terminal as the console left it.
    assert tmux.fmt("alternate_on") == "0"
    assert tmux.fmt("cursor_flag") == "1"
    for flag in ("mouse_any_flag", "mouse_all_flag", "mouse_button_flag", "mouse_standard_flag",
                 "mouse_sgr_flag"):  # fmt: skip
        assert tmux.fmt(flag) in ("0", ""), flag  # "": this tmux has no such format
    assert tmux.fmt("wrap_flag") in ("1", "")  # Textual turns autowrap off while it runs
    assert "OPERATION" not in after  # the main screen is back, the console's is gone
    assert time.monotonic() - started < 40


def test_console_exits_after_terminal_hangup(tmux: Tmux, tmp_path: Path) -> None:
    """What a dropped SSH link does: the terminal itself goes away (not only a SIGHUP)."""
    tmux.start(console_command(tmp_path / "commander"), REPO)
    wait_for(tmux, "the first screen", lambda s: "OPERATION STOPPED" in s, READY_S)
    pid = child_pid(int(tmux.fmt("pane_pid")))
    tmux.pids.append(pid)
    tmux.keys("a")
    wait_for(tmux, "command held", lambda s: "command: you" in s, STEP_S)
    tmux.run("kill-session", "-t", "wmc")  # closes the pty: SIGHUP, then EIO on every write
    assert exits_within(pid, EXIT_S), "the console is still running after its terminal hung up"
