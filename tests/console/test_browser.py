"""`wm-console --serve`: the console in a web browser (textual-serve), driven by headless Chromium.

The real thing end to end: a team made in a temporary directory (`init_team`, a commander's
credential), a ``wmds run`` node of that commander on a private multicast group and port of
127.0.0.1 with its REST API on a free port (its ``node.json`` holds the URL and token), and
``python -m wm_console --role commander --serve 127.0.0.1:PORT --attach DATA_DIR``. Debian's
Chromium (``/usr/bin/chromium``), driven by Playwright's sync API, opens the page; each browser
gets its own console process attached to the node.

Reading the page: textual-serve draws the terminal with xterm.js on a canvas, so the text is in
no DOM node. An init script catches the page's xterm ``Terminal`` as textual.js stores it
(``this.terminal = new Terminal(...)``, trapped by a setter on ``Object.prototype`` that
defines the property on the object it is set on, unchanged) and reads the screen through
xterm's public buffer API (``buffer.active.getLine(y).translateToString()``);
``page.wait_for_function`` polls it in the page, so nothing sleeps a fixed time. The test waits
for the commander's indicator ("OPERATION STOPPED"), presses ``a`` (Assume Command) in the page,
and sees "command: you" on the screen; a second page, open at the same time, shows the same
(two consoles over one node); the holder is in the node's store over REST, and the server,
stopped with SIGTERM, exits 0 having ended both consoles.

Around it, without a browser: the page answers loopback names only and its WebSocket its own
origin, a taken address is one line and status 1, ``--serve`` parsing (bad: one line, status 2),
the command each browser runs, the warning off loopback, and a console that ignores quit and
SIGTERM is killed.

No browser is ever downloaded: Playwright only launches ``/usr/bin/chromium``; without it (or
without Playwright) the test is skipped, saying so. Bounded: the file takes about 10 s on a quiet
machine, 25 s beside other test runs.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from wm_console.cli import build_parser
from wm_console.cli import main as console_cli
from wm_console.serve import ServeAddress, check_exposure, console_command, serve_address
from wmds.api.auth import auth_headers
from wmds.security.team_dir import add_member, credential_path, init_team

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
COMMANDER = "commander-aa0001"
START_S = 20.0  # the node, then the server, answer (a loaded machine: imports)
SCREEN_MS = 20_000  # the first screen in the page (a console process starts per browser)
STEP_MS = 5_000  # one key's effect
STOP_S = 15.0  # the server ends its consoles, then itself (SIGTERM)

# Catches textual.js's xterm Terminal, then reads its screen with xterm's public API.
TERMINAL_TRAP = """
Object.defineProperty(Object.prototype, 'terminal', {
  configurable: true,
  set(value) {
    Object.defineProperty(this, 'terminal',
      {value, writable: true, configurable: true, enumerable: true});
    if (value && value.buffer && value.buffer.active) { window.__wmTerminal = value; }
  },
});
window.__wmScreen = () => {
  const terminal = window.__wmTerminal;
  if (!terminal) { return ''; }
  const buffer = terminal.buffer.active, rows = [];
  for (let y = 0; y < terminal.rows; y++) {
    const line = buffer.getLine(buffer.viewportY + y);
    rows.push(line ? line.translateToString(true) : '');
  }
  return rows.join('\\n');
};
"""


@dataclass
class Served:
    url: str  # the console's page
    rest: str  # the node's REST API
    token: str
    server: subprocess.Popen[bytes]
    server_log: Path


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_until(check: object, what: str, timeout: float) -> object:
    deadline = time.monotonic() + timeout
    while True:
        got = check()  # type: ignore[operator]
        if got:
            return got
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting until {what}")
        time.sleep(0.05)


def stop(process: subprocess.Popen[bytes], timeout: float = STOP_S) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def answers(url: str, **kw: object) -> bool:
    try:
        return httpx.get(url, timeout=1.0, **kw).status_code == 200  # type: ignore[arg-type]
    except httpx.HTTPError:
        return False


def read_node_file(path: Path) -> dict[str, str] | None:
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return info if info.get("rest") and info.get("token") else None


@pytest.fixture
def served(tmp_path: Path) -> Iterator[Served]:
    team = tmp_path / "team"
    init_team(team)
    add_member(team, "commander", "commander", COMMANDER, issued_ms=1)
    data = tmp_path / "commander"
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("WMDS_TOKEN", None)
    node_log = (tmp_path / "node.log").open("wb")
    node = subprocess.Popen(
        [sys.executable, "-m", "wmds", "run", "--credential",
         str(credential_path(team, "commander")), "--team-key", str(team / "team.key"),
         "--data", str(data), "--group", group, "--port", str(40000 + random.randrange(20000)),
         "--iface", "127.0.0.1", "--rest", "127.0.0.1:0"],
        stdin=subprocess.DEVNULL, stdout=node_log, stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    server_log = tmp_path / "server.log"
    server: subprocess.Popen[bytes] | None = None
    try:
        info = wait_until(lambda: read_node_file(data / "node.json"), "node.json", START_S)
        assert isinstance(info, dict)
        rest, token = info["rest"], info["token"]
        wait_until(
            lambda: answers(f"{rest}/api/v1/node", headers=auth_headers(token)),
            "the node answers",
            START_S,
        )
        port = free_port()
        server = subprocess.Popen(
            [sys.executable, "-m", "wm_console", "--role", "commander",
             "--serve", f"127.0.0.1:{port}", "--attach", str(data)],
            stdin=subprocess.DEVNULL, stdout=server_log.open("wb"), stderr=subprocess.STDOUT,
            env=env,
        )  # fmt: skip
        url = f"http://127.0.0.1:{port}/"

        def serving() -> bool:
            if server.poll() is not None:
                raise AssertionError(f"the server exited: {server_log.read_text()}")
            return answers(url)

        wait_until(serving, "the console's page answers", START_S)
        yield Served(url, rest, token, server, server_log)
    finally:
        if server is not None:
            stop(server)
        stop(node)
        node_log.close()


def chromium_context(playwright: object, profile: Path) -> object:
    return playwright.chromium.launch_persistent_context(  # type: ignore[attr-defined]
        str(profile),
        executable_path=str(CHROMIUM),
        args=CHROMIUM_FLAGS,
        headless=True,
        viewport={"width": 1100, "height": 700},
    )


def wait_for_text(page: object, text: str, timeout_ms: int) -> None:
    try:
        page.wait_for_function(  # type: ignore[attr-defined]
            "text => window.__wmScreen().includes(text)", arg=text, timeout=timeout_ms
        )
    except Exception as exc:
        screen = page.evaluate("window.__wmScreen()")  # type: ignore[attr-defined]
        raise AssertionError(f"{text!r} never showed in the page; it shows:\n{screen}") from exc


@pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason=f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium);"
    " this test never downloads a browser",
)
def test_the_commander_s_console_in_headless_chromium(served: Served, tmp_path: Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as playwright:
        context = chromium_context(playwright, tmp_path / "chromium-profile")
        try:
            context.add_init_script(TERMINAL_TRAP)  # type: ignore[attr-defined]
            page = context.new_page()  # type: ignore[attr-defined]
            page.goto(served.url)
            wait_for_text(page, "OPERATION STOPPED", SCREEN_MS)
            wait_for_text(page, "command: nobody", STEP_MS)
            page.locator(".xterm-helper-textarea").focus()  # the terminal's keyboard input
            page.keyboard.press("a")  # Assume Command
            wait_for_text(page, "command: you", STEP_MS)
            # a second browser at the same time: its own console over the same node
            second = context.new_page()  # type: ignore[attr-defined]
            second.goto(served.url)
            wait_for_text(second, "OPERATION STOPPED", SCREEN_MS)
            wait_for_text(second, "command: you", STEP_MS)
        finally:
            context.close()  # type: ignore[attr-defined]
    holder = httpx.get(
        f"{served.rest}/api/v1/topics/operation/items/command",
        headers=auth_headers(served.token),
        timeout=5.0,
    ).json()["value"]
    assert holder["holder"] == COMMANDER  # the key pressed in the page wrote the node's store
    assert stop(served.server) == 0
    log = served.server_log.read_text()
    assert log.count("console started") == 2 and log.count("console ended") == 2, log


def test_the_page_answers_loopback_names_only_and_the_socket_its_own_origin(
    served: Served,
) -> None:
    port = served.url.rsplit(":", 1)[1].strip("/")
    assert answers(served.url, headers={"Host": f"localhost:{port}"})
    rebound = httpx.get(served.url, headers={"Host": f"evil.example:{port}"}, timeout=5.0)
    assert rebound.status_code == 403  # a DNS name rebound to 127.0.0.1 is refused
    page = httpx.get(served.url, timeout=5.0).text
    assert "googleapis" not in page  # nothing from the internet: a field network may have none
    assert f'data-session-websocket-url="ws://127.0.0.1:{port}/ws' in page
    ws = {"Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13"}
    ws["Sec-WebSocket-Key"] = "dGhlIHNhbXBsZSBub25jZQ=="
    other = httpx.get(
        served.url + "ws", headers={**ws, "Origin": "http://evil.example"}, timeout=5.0
    )
    assert other.status_code == 403  # another web site open in the same browser
    taken = subprocess.run(
        [sys.executable, "-m", "wm_console", "--role", "commander", "--serve", port,
         "--attach", served.rest],
        env={**os.environ, "WMDS_TOKEN": served.token}, capture_output=True, text=True,
        timeout=START_S,
    )  # fmt: skip
    assert taken.returncode == 1 and taken.stderr.count("\n") == 1, taken.stderr
    assert taken.stderr.startswith(f"wm-console: error: cannot serve on 127.0.0.1:{port}: ")


def test_serve_addresses() -> None:
    assert serve_address("8000") == ServeAddress("127.0.0.1", 8000)
    assert serve_address(":8000") == ServeAddress("127.0.0.1", 8000)
    assert serve_address("0.0.0.0:8000") == ServeAddress("0.0.0.0", 8000)
    assert serve_address("[::1]:8000").loopback
    assert serve_address("localhost:8000").loopback
    assert not serve_address("10.0.0.5:8000").loopback
    assert not serve_address("tablet-hub.local:8000").loopback
    for bad in ("abc", "host:", "1.2.3.4:0", "1.2.3.4:70000", "::1:80", "[::1:80", "a b:80"):
        with pytest.raises(argparse.ArgumentTypeError):
            serve_address(bad)


def test_only_loopback_is_quiet() -> None:
    assert check_exposure(ServeAddress("127.0.0.1", 8000), "member m") is None
    warning = check_exposure(ServeAddress("0.0.0.0", 8000), "member m (commander)")
    assert warning is not None and "anyone" in warning and "member m (commander)" in warning


def test_each_browser_runs_the_same_console_without_serve() -> None:
    parser = build_parser()
    for argv in (
        ["--role", "commander", "--serve", "8000", "--attach", "d"],
        ["--role", "commander", "--serve=8000", "--attach", "d"],
        ["--role", "commander", "--ser", "8000", "--attach", "d"],
        ["--serve", "0.0.0.0:8000", "--role", "commander", "--attach", "d"],
    ):
        command = console_command(argv, parser, executable="python")
        assert command[:3] == ["python", "-m", "wm_console.serve"]
        assert sorted(command[3:]) == sorted(["--role", "commander", "--attach", "d"]), argv


@pytest.mark.parametrize(
    "argv",
    [
        ["--role", "commander", "--serve", "8000"],  # no --attach
        ["--role", "commander", "--serve", "nowhere", "--attach", "d"],
        ["--role", "commander", "--serve", "127.0.0.1:99999", "--attach", "d"],
    ],
)
def test_bad_serve_arguments_are_one_line_and_status_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert console_cli(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("wm-console: error: ") and err.count("\n") == 1, err


def test_an_unreachable_node_is_one_line_and_status_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("WMDS_TOKEN", "t")
    port = free_port()  # nothing listens there
    code = console_cli(
        ["--role", "commander", "--serve", "8000", "--attach", f"http://127.0.0.1:{port}"]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert err.startswith("wm-console: error: ") and err.count("\n") == 1, err


HUNG_CONSOLE = (
    "import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN);"
    " sys.stdout.write('__GANGLION__\\n'); sys.stdout.flush(); time.sleep(60)"
)


async def test_a_console_that_does_not_quit_is_killed(monkeypatch: pytest.MonkeyPatch) -> None:
    from textual_serve.download_manager import DownloadManager

    from wm_console import serve

    monkeypatch.setattr(serve, "QUIT_GRACE", 0.2)
    monkeypatch.setattr(serve, "KILL_GRACE", 0.2)
    process_class, _ = serve._server_classes()

    async def nothing(*_: object) -> None:
        return None

    console = process_class(
        [sys.executable, "-c", HUNG_CONSOLE],
        write_bytes=nothing,
        write_str=nothing,
        close=nothing,
        download_manager=DownloadManager(),
    )
    await console.start(80, 24)
    started = time.monotonic()
    await asyncio.gather(console.stop(), console.stop())  # its browser left, and a shutdown
    assert console._process.returncode == -signal.SIGKILL  # it ignored quit and SIGTERM
    assert time.monotonic() - started < 3.0
