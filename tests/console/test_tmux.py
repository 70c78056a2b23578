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

The tmux server is the `tmux` fixture of conftest.py (skipped with the reason when tmux is
missing and cannot be installed). Bounded: about 5-10 s.
"""

from __future__ import annotations

import os
import random
import signal
import sys
import time
from pathlib import Path

import pytest

from tests.console.conftest import (
    EXITED,
    REPO,
    Tmux,
    child_pid,
    exits_within,
    wait_for,
)

WIDTH, HEIGHT = 100, 30
READY_S = 20.0  # the first screen (a loaded machine: imports, node start)
STEP_S = 5.0  # one key's effect
EXIT_S = 8.0  # the process is gone after SIGHUP (it stops its node first)


def console_command(data: Path) -> list[str]:
    group = f"239.255.{random.randrange(100, 255)}.{random.randrange(1, 255)}"
    port = str(40000 + random.randrange(20000))
    return [
        sys.executable, "-m", "wm_console", "--role", "commander", "--insecure",
        "--data", str(data), "--group", group, "--port", port, "--iface", "127.0.0.1",
    ]  # fmt: skip


def test_console_in_tmux_keys_and_sighup_restore(tmux: Tmux, tmp_path: Path) -> None:
    started = time.monotonic()
    tmux.start(console_command(tmp_path / "commander"), REPO, (WIDTH, HEIGHT))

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
    tmux.start(console_command(tmp_path / "commander"), REPO, (WIDTH, HEIGHT))
    wait_for(tmux, "the first screen", lambda s: "OPERATION STOPPED" in s, READY_S)
    pid = child_pid(int(tmux.fmt("pane_pid")))
    tmux.pids.append(pid)
    tmux.keys("a")
    wait_for(tmux, "command held", lambda s: "command: you" in s, STEP_S)
    tmux.run("kill-session", "-t", "wmc")  # closes the pty: SIGHUP, then EIO on every write
    assert exits_within(pid, EXIT_S), "the console is still running after its terminal hung up"
