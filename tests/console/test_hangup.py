"""Hang-ups end cleanly (issue 14, point 7): real processes in a private tmux server.

Killing the tmux server closes every pane's pty: the hang-up of a terminal that went away (an
SSH link that drops). The kernel sends SIGHUP to the session leader only; a leader that
survives it and waits (``make``, here also ``sh`` with ``trap '' HUP``) leaves the console
nothing but the tty's EOF / EIO / POLLHUP. In every case the console must exit within 3 s
after stopping its node (saved: the store is no longer marked as in use; left the team: a peer
forgets it at once, long before the peer timeout), and ``make demo``'s launcher must stop the
robots it started: no process left, none spinning. SIGTERM ends a console in a live terminal
(restored) and one whose output is blocked (a pty nobody reads) within 3 s too.

Bounded: every wait polls with a deadline; about 25 s in all on a quiet 2-core machine.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import os
import pty
import random
import shlex
import shutil
import signal
import sqlite3
import struct
import subprocess
import sys
import termios
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.aio.conftest import MakeNode, Net

REPO = Path(__file__).resolve().parents[2]
WIDTH, HEIGHT = 120, 40
READY_S = 40.0  # the first screen (the demo: two robots and the console start on 2 cores)
EXIT_S = 3.0  # the console is gone this long after its terminal went away (the goal)
ALL_S = 12.0  # everything is gone (the launcher gives each robot up to 5 s after SIGTERM)
LEAVE_LAST_HEARD_S = 3.0  # a peer dropped before this silence left (the timeout is 4 s)
EXITED = "console exited with status "

pytestmark = pytest.mark.skipif(
    shutil.which("tmux") is None or sys.platform != "linux", reason="needs tmux and Linux /proc"
)


class Tmux:
    """A private tmux server (``-L NAME -f /dev/null``) with one session running `shell`."""

    def __init__(self) -> None:
        self.socket = f"wmc-hup-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.socket_path = ""

    def run(self, *args: str, check: bool = True) -> str:
        done = subprocess.run(
            ["tmux", "-L", self.socket, "-f", "/dev/null", *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        if check and done.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: {done.stderr.strip()}")
        return done.stdout

    def start(self, shell: str) -> None:
        """The pane runs ``sh -c shell`` (COLUMNS and LINES unset: the pane's size wins)."""
        self.run(
            "new-session", "-d", "-s", "hup", "-x", str(WIDTH), "-y", str(HEIGHT), "-c",
            str(REPO), f"env -u COLUMNS -u LINES sh -c {shlex.quote(shell)}",
        )  # fmt: skip
        self.socket_path = self.run("display-message", "-p", "#{socket_path}").strip()

    def screen(self) -> str:
        return self.run("capture-pane", "-p", "-t", "hup", check=False)

    def fmt(self, name: str) -> str:
        return self.run("display-message", "-p", "-t", "hup", f"#{{{name}}}").strip()

    def kill_server(self) -> None:
        self.run("kill-server", check=False)
        if self.socket_path:
            with contextlib.suppress(OSError):
                os.unlink(self.socket_path)  # tmux leaves it behind


@pytest.fixture
def tmux() -> Iterator[Tmux]:
    server = Tmux()
    try:
        yield server
    finally:
        server.kill_server()


@pytest.fixture
def leftovers(tmp_path: Path) -> Iterator[None]:
    """At teardown, SIGKILL every process still running that names this test's directory."""
    yield
    for pid in processes(str(tmp_path)):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def processes(token: str) -> dict[int, str]:
    """The live processes (not zombies) whose command line contains `token`, the tmux server
    (whose command line names the pane's) aside: pid -> line."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            line = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if token in line and stat[stat.rindex(")") + 2] != "Z" and "(tmux" not in stat:
            found[int(entry.name)] = line.strip()
    return found


def cpu_ticks(pid: int) -> int:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return int(fields[11]) + int(fields[12])  # utime + stime


def describe(left: dict[int, str]) -> str:
    """The processes left, each with the share of a core it used over 0.5 s."""
    before = {pid: cpu_ticks(pid) for pid in left}
    time.sleep(0.5)
    hz = os.sysconf("SC_CLK_TCK")
    return "\n".join(
        f"  {pid} {(cpu_ticks(pid) - before[pid]) / hz / 0.5:.0%} cpu: {line}"
        for pid, line in left.items()
    )


def gone_within(
    pids: Callable[[], dict[int, str]], timeout: float, since: float | None = None
) -> float | None:
    """Seconds from `since` (default now) until `pids()` is empty, or None if it is not
    `timeout` s after `since`."""
    started = time.monotonic() if since is None else since
    while pids():
        if time.monotonic() - started > timeout:
            return None
        time.sleep(0.05)
    return time.monotonic() - started


def wait_screen(tmux: Tmux, what: str, ok: Callable[[str], bool], timeout: float) -> str:
    deadline = time.monotonic() + timeout
    screen = ""
    while time.monotonic() < deadline:
        screen = tmux.screen()
        if ok(screen):
            return screen
        if EXITED in screen:
            break
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}; the screen was:\n{screen}")


def store_in_use(directory: Path) -> bool:
    """Whether the node store in `directory` is still marked as used by a running node (a
    node that stopped cleanly saved last and unmarked it: wmds.storage.sqlite)."""
    conn = sqlite3.connect(f"file:{directory / 'node.db'}?mode=ro", uri=True, timeout=2.0)
    try:
        row = conn.execute("SELECT value FROM meta WHERE name = 'running'").fetchone()
    finally:
        conn.close()
    return bool(row and row[0])


def console_args(data: Path, group: str, port: int) -> list[str]:
    return [
        sys.executable, "-m", "wm_console", "--role", "commander", "--insecure",
        "--data", str(data), "--group", group, "--port", str(port), "--iface", "127.0.0.1",
    ]  # fmt: skip


def private_net() -> tuple[str, int]:
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    return group, 40000 + random.randrange(20000)


# -- (1) a console alone ----------------------------------------------------------------------


async def test_a_console_whose_terminal_goes_away_saves_leaves_and_exits(
    tmux: Tmux, tmp_path: Path, net: Net, make_node: MakeNode, leftovers: None
) -> None:
    """The pane's shell ignores SIGHUP and waits (as make does): no signal reaches the
    console, only the hang-up of its tty."""
    data = tmp_path / "commander"
    command = shlex.join(console_args(data, net.group, net.port))
    tmux.start(f"trap '' HUP; {command}; echo \"{EXITED}$?\"")
    watcher = await make_node("watcher")
    deadline = time.monotonic() + READY_S
    while not any(p.name == "commander" for p in watcher.peers()):
        assert time.monotonic() < deadline, f"no console; the screen was:\n{tmux.screen()}"
        await asyncio.sleep(0.1)
    await asyncio.to_thread(wait_screen, tmux, "the console", lambda s: "OPERATION" in s, READY_S)
    ours = processes(str(tmp_path))
    assert len(ours) == 2, ours  # the shell and the console

    killed = time.monotonic()
    tmux.kill_server()
    last_heard = 0.0
    while peer := next((p for p in watcher.peers() if p.name == "commander"), None):
        last_heard = peer.last_heard_s
        assert time.monotonic() - killed < EXIT_S + 2, "the watcher never lost the console"
        await asyncio.sleep(0.02)
    assert last_heard < LEAVE_LAST_HEARD_S, f"timed out, not left: silent {last_heard:.2f} s"
    took = await asyncio.to_thread(gone_within, lambda: processes(str(tmp_path)), EXIT_S, killed)
    left = processes(str(tmp_path))
    assert took is not None, f"left {EXIT_S} s after the hang-up:\n{describe(left)}"
    assert not store_in_use(data), "the console's node did not stop cleanly (save, close)"


# -- (2) make demo --------------------------------------------------------------------------------


@pytest.mark.parametrize("leader", ["make", "launcher"])
def test_the_demo_whose_terminal_goes_away_stops_everything(
    tmux: Tmux, tmp_path: Path, leftovers: None, leader: str
) -> None:
    """``make demo`` (make leads the session: it alone gets SIGHUP, and waits), and the
    launcher itself as the session leader (it gets SIGHUP)."""
    data = tmp_path / "demo"
    group, port = private_net()
    launcher = [
        sys.executable, "-m", "wm_console.demo", "--data", str(data),
        "--group", group, "--port", str(port), "--iface", "127.0.0.1",
    ]  # fmt: skip
    if leader == "make":
        makefile = tmp_path / "Makefile"
        makefile.write_text(f"demo:\n\t{shlex.join(launcher)}\n")
        tmux.start(f"exec make -s -f {shlex.quote(str(makefile))} demo")
    else:
        tmux.start(f"exec {shlex.join(launcher)}")
    wait_screen(tmux, "the commander's console", lambda s: "OPERATION" in s, READY_S)
    for name in ("mapper", "surveyor"):
        log = data / f"{name}.log"
        deadline = time.monotonic() + READY_S
        while not (log.exists() and " up, role robot" in log.read_text()):
            assert time.monotonic() < deadline, f"{name} did not come up"
            time.sleep(0.1)
    ours = processes(str(tmp_path))
    consoles = {pid for pid, line in ours.items() if "-m wm_console --role" in line}
    robots = {pid for pid, line in ours.items() if "-m wm_robots" in line}
    assert len(consoles) == 1 and len(robots) == 2, ours
    assert len(ours) == (5 if leader == "make" else 4), ours  # (make,) launcher, 3 children

    killed = time.monotonic()
    tmux.kill_server()
    took = gone_within(lambda: {p: ln for p, ln in processes(str(tmp_path)).items()
                                if p in consoles}, EXIT_S, killed)  # fmt: skip
    left = processes(str(tmp_path))
    assert took is not None, f"the console was left {EXIT_S} s after the hang-up:\n{describe(left)}"
    took = gone_within(lambda: processes(str(tmp_path)), ALL_S, killed)
    left = processes(str(tmp_path))
    assert took is not None, f"left {ALL_S} s after the hang-up:\n{describe(left)}"
    for name in ("commander", "mapper", "surveyor"):
        assert not store_in_use(data / "nodes" / name), f"{name}'s node did not stop cleanly"


# -- (3) SIGTERM ----------------------------------------------------------------------------------


def test_sigterm_ends_a_console_and_restores_its_terminal(
    tmux: Tmux, tmp_path: Path, leftovers: None
) -> None:
    data = tmp_path / "commander"
    command = shlex.join(console_args(data, *private_net()))
    tmux.start(f'{command}; echo "{EXITED}$?"; exec sleep 60')
    wait_screen(tmux, "the console", lambda s: "OPERATION" in s, READY_S)
    assert tmux.fmt("alternate_on") == "1"
    (pid,) = (p for p, line in processes(str(data)).items() if line.startswith(sys.executable))

    os.kill(pid, signal.SIGTERM)
    took = gone_within(lambda: {pid: ""} if pid in processes(str(data)) else {}, EXIT_S)
    assert took is not None, f"left {EXIT_S} s after SIGTERM:\n{describe(processes(str(data)))}"
    screen = wait_screen(tmux, "the exit status", lambda s: EXITED in s, 2.0)
    assert f"{EXITED}{128 + signal.SIGTERM}" in screen
    assert tmux.fmt("alternate_on") == "0" and tmux.fmt("cursor_flag") == "1"
    assert not store_in_use(data), "the console's node did not stop cleanly"


def test_sigterm_ends_a_console_whose_output_is_blocked(tmp_path: Path, leftovers: None) -> None:
    """A terminal that stopped reading (an SSH link that stalls): the console's writes block,
    and with them its event loop; SIGTERM still ends it within 3 s."""
    data = tmp_path / "commander"
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 100, 400, 0, 0))  # big frames
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    proc = subprocess.Popen(
        console_args(data, *private_net()),
        stdin=slave,
        stdout=slave,
        stderr=slave,
        cwd=REPO,
        env={**env, "TERM": "xterm-256color"},
        start_new_session=True,
    )
    os.close(slave)
    try:
        # Read nothing: wait until the console has filled the pty and is stuck writing.
        deadline = time.monotonic() + READY_S
        while not blocked_writing(proc.pid):
            assert proc.poll() is None, f"the console exited ({proc.returncode})"
            assert time.monotonic() < deadline, "the console never blocked on its output"
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        started = time.monotonic()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(EXIT_S)
        took = time.monotonic() - started
        assert proc.returncode is not None, f"left {EXIT_S} s after SIGTERM"
        assert proc.returncode == 128 + signal.SIGTERM, (proc.returncode, took)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)


def blocked_writing(pid: int) -> bool:
    """Whether a thread of `pid` sleeps in a tty write (its wchan: ``wait_woken`` in
    ``n_tty_write``; the console never blocks reading, it reads what ``select`` said is
    there, and nobody types here)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            if (task / "wchan").read_text() in ("wait_woken", "n_tty_write"):
                return True
    return False
