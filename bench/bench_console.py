"""Benchmark of `wm-console`; prints progress on stderr and one JSON object as its last line.

- ``map_render_ms``: median time to draw a 400x400-cell map into a 200x50-character region
  the way `MapView` composes a frame: `render_grid` (braille), then `compose_rows` with a few
  markers (2 robots with headings, 3 people, 5 POIs, 3 snapshots, 2 objects, 1 hazard) and
  the cursor: each row as its text and style spans (the widget then converts only the rows
  that changed into Textual strips). ``map_render_text_ms``: the same joined into one rich
  `Text` (`compose_map`, what `MapView.render` returns for tests; the measure of
  ``map_render_ms`` before the widget drew rows). The map is synthetic (rooms, walls with
  doors, graded occupancy, a quarter unknown), the view the one a new map gets (`fit_viewport`; the
  fastest run is ``map_render_ms_best``). Also:
  ``map_render_ms_zoom1`` (the same at zoom 1, a quarter of the map), ``map_lines_ms``
  (`render_grid` + `map_lines`, no overlays) and ``map_textual_ms``: what Textual does next
  with the `Text` the widget returns, `Content.from_rich_text` and `render_strips` for the
  200x50 region (outside a running app, with a plain style lookup: an approximation of
  Textual's own path, and not part of ``map_render_ms``).
- ``startup_s``: median time from starting ``python -m wm_console --role commander
  --insecure`` (an embedded node on a private group) in a private tmux server until
  ``capture-pane`` shows the operation indicator (``OPERATION STOPPED``); the console is
  quit with ctrl+q after each run; every run has a new data directory. Before the consoles
  run, the project is byte-compiled as `make demo` does (`byte_compile`).
- ``idle_cpu_fraction``: the console's CPU time (utime + stime of its process, its children
  included, from /proc) over wall time, with a live map: a mapper robot process
  (``python -m wm_robots mapper --explore``) on the same private group publishes its map while
  nobody touches the console; measured once the map is on the screen. Also
  ``idle_cpu_fraction_empty`` (the console alone, before the robot starts),
  ``idle_cpu_fraction_large`` (the same live map once the window is resized to 240x66, so
  the map widget is about three times larger) and ``mapper_cpu_fraction`` (the robot process
  over the first window, for scale).

The parts below run against the demo's team: both robots started as `wm_console.demo` starts
them (``python -m wm_robots mapper --explore`` and ``surveyor``, each its own node) on one
private group, and a console in the private tmux server once the map and both robots are on its
screen.

- ``busy_cpu_fraction``: the commander's console (as ``idle_cpu_fraction``) with both robots
  running, nobody touching it, over 20 s (60 s without --quick); also
  ``busy_mapper_cpu_fraction`` and ``busy_surveyor_cpu_fraction`` (the robots' processes,
  for scale) and ``busy_window_s``.
- Under load, the same console once it holds command (``a``), with two CPU-bound processes
  beside it (``python -c "while True: pass"``: on this 2-core machine the console, the robots,
  tmux and this script share what is left), ``load_trials`` rounds (20; 50 without --quick).
  Keys are sent with ``tmux send-keys`` and the screen read with ``capture-pane`` as fast as it
  returns (the polling costs CPU too); a time is from just before the ``send-keys`` call to
  the return of the first capture that shows the effect, so it holds one capture's cost
  (``capture_ms_p50`` / ``_p99``: its resolution; ``send_keys_ms_p50``: the cost of sending).
  A timeout (no effect within 10 s) counts as a sample of 10 s, and in ``*_timeouts``.
  Each round:

  - ``key_to_screen_ms_p99`` (and ``_p50``, ``_max``, ``_samples``, ``_timeouts``): ``u``
    until the Update Position prompt is on the status line, Esc until it says "cancelled",
    ``?`` until the help screen shows, Esc until it is gone (4 samples a round);
  - ``dialog_open_ms_p99`` (the same statistics): ``r`` until the alert reason dialog's title
    shows, and, after ``p`` and its pick prompt, Enter on the map until the POI label dialog's
    title shows (each closed with Esc; 2 samples a round);
  - ``keys_leaked``: ``p``, Enter and "corridor east" in one ``send-keys`` call, then ``r``
    and "smoke seen" in one call: the characters that did not land in the dialog's field (read
    from the screen once it shows all the text, or 10 s after the dialog showed; in order:
    a character that landed out of order counts as not landed), plus one for each
    thing the screen beneath did meanwhile (the top bar changed, e.g. the operation started;
    an alert raised; another dialog open; the status line not the one Esc leaves;
    a notification), each dialog then cancelled with Esc (and the screen put back if not);
    also ``keys_leaked_trials``, ``keys_leaked_typed`` (characters typed) and
    ``keys_leaked_side_effects`` (the first 10 seen).

  ``key_to_screen_ms_p50_by`` and ``dialog_open_ms_p50_by``: the median of each key. Also
  ``load_console_cpu_fraction`` (the console's CPU over the trials), ``load_s``,
  ``load_cpu_hogs`` and ``loadavg_1m_after_load``.
- ``soak_rss_growth_mb_per_h``: an operator's console (``--role operator --robot mapper``)
  with both robots running raises its alert (``r``, a reason, Enter) and clears it (``R``)
  10 s later, and so on (a raise every 20 s), each checked on its status line; VmRSS of its
  process (/proc/PID/status) every 5 s; the least-squares slope in MB (2^20 bytes) per hour
  over the window after a 60 s warm-up: ``soak_minutes`` long (10 with --quick, 30 without,
  or ``--soak-minutes``). Also ``soak_rss_start_mb``, ``soak_rss_end_mb``,
  ``soak_rss_max_mb`` (over the window), ``soak_cpu_fraction`` (the console's CPU over the
  window), ``soak_actions`` (raises and clears confirmed on screen, warm-up included) and
  ``soak_actions_not_confirmed``.

``goals`` are those of issue 14; ``met`` says, for each key measured, whether it meets its
goal (``keys_leaked``: 0). ``--only NAME[,NAME]`` runs some parts (render, startup, idle,
busy, load, soak; default all): the keys of the others are absent, and not in ``met``.

Everything runs on 127.0.0.1 with random 239.255.x.y groups and ports; the tmux server, the
robots, the CPU-bound processes, every console and the temporary directory are stopped and
removed at the end, also on Ctrl-C, SIGTERM or an error.

Usage: python bench/bench_console.py [--quick] [--only PARTS] [--soak-minutes M]
(with --quick: about 5 minutes before the soak on a loaded machine, then 11 of soak)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import random
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from console_load import CommanderLoad, Driver, soak  # noqa: E402
from rich.text import Text  # noqa: E402

from wm_console.rendering.grid import (  # noqa: E402
    MapMode,
    Viewport,
    fit_viewport,
    map_lines,
    render_grid,
)
from wm_console.rendering.overlay import (  # noqa: E402
    Cursor,
    Marker,
    MarkerKind,
    compose_map,
    compose_rows,
)
from wm_console.services import GridView  # noqa: E402

GOALS: dict[str, float] = {  # issue 14, points 2 and 3
    "map_render_ms": 3.0,
    "startup_s": 1.0,
    "idle_cpu_fraction": 0.03,
    "soak_rss_growth_mb_per_h": 5.0,
    "busy_cpu_fraction": 0.05,
    "key_to_screen_ms_p99": 100.0,
    "dialog_open_ms_p99": 50.0,
    "keys_leaked": 0,
}
PARTS = {  # part: its keys that have goals
    "render": ("map_render_ms",),
    "startup": ("startup_s",),
    "idle": ("idle_cpu_fraction",),
    "busy": ("busy_cpu_fraction",),
    "load": ("key_to_screen_ms_p99", "dialog_open_ms_p99", "keys_leaked"),
    "soak": ("soak_rss_growth_mb_per_h",),
}
TEAM_READY_S = 60.0  # the map and both robots on the console's screen
SOAK_WARMUP_S = 60.0
CPU_HOGS = 2
GRID_SIZE = 400
REGION = (200, 50)  # characters
TERM = (120, 40)  # the tmux window of the startup and CPU runs
LARGE = (240, 66)  # the window resized for the second CPU window
EXITED = "wm-console exited with status "
READY_TEXT = "OPERATION STOPPED"


def log(message: str) -> None:
    print(f"bench_console: {message}", file=sys.stderr, flush=True)


# -- map rendering -----------------------------------------------------------------------------


def synthetic_map(size: int = GRID_SIZE, seed: int = 3) -> npt.NDArray[np.int8]:
    """Rooms of 40 cells with 2-cell walls and doors, graded free/occupied values, the right
    quarter still unknown, some clutter."""
    rng = np.random.default_rng(seed)
    grid = rng.integers(2, 20, size=(size, size)).astype(np.int8)  # free, graded
    for k in range(0, size, 40):
        grid[k : k + 2, :] = rng.integers(80, 99, size=(min(2, size - k), size))
        grid[:, k : k + 2] = rng.integers(80, 99, size=(size, min(2, size - k)))
        for d in range(20, size, 40):  # doors
            grid[k : k + 2, d : d + 8] = 5
            grid[d : d + 8, k : k + 2] = 5
    clutter = rng.random((size, size)) < 0.01
    grid[clutter] = 90
    grid[:, size * 3 // 4 :] = -1
    grid[rng.random((size, size)) < 0.02] = -1
    return grid


def bench_markers() -> list[Marker]:
    m: list[Marker] = [
        Marker(MarkerKind.MAPPER, 3.0, 4.0, label="mapper", heading=0.7, pin=True, key="r1"),
        Marker(MarkerKind.SURVEYOR, 12.0, 9.0, label="surveyor", heading=2.0, pin=True, key="r2"),
        Marker(MarkerKind.COMMANDER, 1.0, 1.0, label="commander", key="p1"),
        Marker(MarkerKind.OPERATOR, 2.0, 15.0, label="op1", key="p2"),
        Marker(MarkerKind.ANALYST, 6.0, 18.0, label="analyst", style="bold white on red"),
    ]
    m += [Marker(MarkerKind.POI, 2.0 + 3 * i, 5.0 + 2 * i, label=str(i + 1)) for i in range(5)]
    m += [Marker(MarkerKind.SNAPSHOT, 4.0 + 2 * i, 7.0 + i, key=f"s{i}") for i in range(3)]
    m += [Marker(MarkerKind.OBJECT, 8.0 + i, 3.0, label=f"o{i}") for i in range(2)]
    m.append(Marker(MarkerKind.HAZARD, 14.0, 12.0, label="drum"))
    return m


def median_ms(fn: Callable[[], Any], repeat: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return round(statistics.median(times) * 1000, 3)


def textual_ms(text: Text, width: int, height: int, repeat: int) -> float | None:
    """Median ms of Textual turning a widget's rich `Text` into strips (None: the API of this
    Textual version differs)."""
    try:
        from textual.content import Content
        from textual.style import Style
        from textual.visual import RenderOptions

        styles: dict[Any, Style] = {}

        def get_style(name: Any) -> Style:
            if name not in styles:
                styles[name] = Style.parse(name) if isinstance(name, str) else name
            return styles[name]

        options = RenderOptions(get_style=get_style, rules={})  # type: ignore[arg-type]

        def to_strips() -> Any:
            return Content.from_rich_text(text).render_strips(width, height, Style(), options)

        if len(to_strips()) != height:
            return None
        return median_ms(to_strips, repeat)
    except (ImportError, TypeError, AttributeError) as exc:
        log(f"Textual's content path could not be measured: {exc!r}")
        return None


def best_ms(fn: Callable[[], Any], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return round(min(times) * 1000, 3)


def bench_render(repeat: int) -> dict[str, Any]:
    grid = synthetic_map()
    view = GridView(grid, 0.05, 0.0, 0.0, 64)
    markers = bench_markers()
    width, height = REGION
    fit = fit_viewport(grid.shape, width, height, MapMode.BRAILLE)
    zoom1 = Viewport(GRID_SIZE // 2, GRID_SIZE // 2, width, height, 1, MapMode.BRAILLE)
    cursor = Cursor(120, 200)

    def widget_rows(vp: Viewport) -> list[Any]:  # as MapView composes a frame
        return compose_rows(render_grid(grid, vp), vp, view, markers, (), cursor, unicode=True)

    def whole_text(vp: Viewport) -> Text:  # as MapView.render (one Text: tests, snapshots)
        lines = compose_map(render_grid(grid, vp), vp, view, markers, (), cursor, unicode=True)
        return Text("\n").join(lines)

    text = whole_text(fit)
    result = {
        "map_render_ms": median_ms(lambda: widget_rows(fit), repeat),
        "map_render_ms_best": best_ms(lambda: widget_rows(fit), repeat),
        "map_render_ms_zoom1": median_ms(lambda: widget_rows(zoom1), repeat),
        "map_render_text_ms": median_ms(lambda: whole_text(fit), repeat),
        "map_lines_ms": median_ms(lambda: map_lines(render_grid(grid, fit)), repeat),
        "map_textual_ms": textual_ms(text, width, height, max(20, repeat // 10)),
        "map_view": {"grid": [GRID_SIZE, GRID_SIZE], "region": list(REGION), "zoom": fit.zoom},
        "markers": len(markers),
        "render_repeats": repeat,
    }
    log(f"map render: {result}")
    return result


# -- processes -------------------------------------------------------------------------------


class Tmux:
    """A private tmux server (its own socket, no config): one session per console run."""

    def __init__(self, binary: str) -> None:
        self.binary = binary
        self.socket = f"wmc-bench-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.started = False
        self.pids: list[int] = []  # the consoles started: SIGKILLed at the end if still alive
        self.socket_path = ""

    def run(self, *args: str, check: bool = True) -> str:
        done = subprocess.run(
            [self.binary, "-L", self.socket, "-f", "/dev/null", *args],
            capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
        if check and done.returncode != 0:
            raise RuntimeError(f"tmux {' '.join(args)}: {done.stderr.strip()}")
        return done.stdout

    def start(self, session: str, command: list[str]) -> None:
        """``sh`` runs `command` in the session's pane, then says `EXITED` and sleeps."""
        shell = (
            f"{shlex.join(['env', '-u', 'COLUMNS', '-u', 'LINES', *command])};"
            f' echo "{EXITED}$?"; exec sleep 600'
        )
        width, height = TERM
        prefix = [] if self.started else [  # one server for every run, until `kill`
            "start-server", ";", "set-option", "-s", "exit-empty", "off",
            ";", "set-option", "-g", "default-size", f"{width}x{height}", ";",
        ]  # fmt: skip
        self.run(
            *prefix, "new-session", "-d", "-s", session, "-x", str(width), "-y", str(height),
            "-c", str(REPO), shlex.join(["sh", "-c", shell]),
        )  # fmt: skip
        if not self.started:
            self.socket_path = self.run("display-message", "-p", "#{socket_path}").strip()
        self.started = True

    def screen(self, session: str) -> str:
        return self.run("capture-pane", "-p", "-t", session)

    def pane_pid(self, session: str) -> int:
        return int(self.run("display-message", "-p", "-t", session, "#{pane_pid}").strip())

    def keys(self, session: str, *keys: str) -> None:
        self.run("send-keys", "-t", session, *keys)

    def kill(self) -> None:
        """Stop the server, then any console that outlived it by 3 s (a console can hang on
        a terminal hangup: see docs/performance.md)."""
        if self.started:
            self.run("kill-server", check=False)
        if self.socket_path:
            with contextlib.suppress(OSError):
                os.unlink(self.socket_path)  # tmux leaves it behind
        deadline = time.monotonic() + 3.0
        for pid in self.pids:
            while alive(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            if alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


@dataclass(frozen=True)
class Net:
    group: str
    port: int

    @classmethod
    def private(cls) -> Net:
        group = f"239.255.{random.randrange(100, 255)}.{random.randrange(1, 255)}"
        return cls(group, 40000 + random.randrange(20000))

    def options(self, data: Path) -> list[str]:
        return [
            "--insecure", "--data", str(data), "--group", self.group, "--port", str(self.port),
            "--iface", "127.0.0.1",
        ]  # fmt: skip


def console_command(net: Net, data: Path) -> list[str]:
    return [sys.executable, "-m", "wm_console", "--role", "commander", *net.options(data)]


def proc_stat(pid: int) -> list[str] | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat[stat.rindex(")") + 2 :].split()  # fields from "state" on


def alive(pid: int) -> bool:
    fields = proc_stat(pid)
    return fields is not None and fields[0] != "Z"


def children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = proc_stat(int(entry.name))
            if fields is not None and int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def descendants(pid: int) -> Iterator[int]:
    for child in children(pid):
        yield child
        yield from descendants(child)


def cpu_ticks(pid: int) -> dict[int, int]:
    """Per process of the tree under `pid` (itself included): utime + stime + the times of its
    reaped children (cutime + cstime), in clock ticks."""
    ticks = {}
    for p in [pid, *descendants(pid)]:
        fields = proc_stat(p)
        if fields is not None:  # fields[11:15]: utime stime cutime cstime
            ticks[p] = sum(int(v) for v in fields[11:15])
    return ticks


def cpu_fraction(pid: int, seconds: float) -> float:
    """CPU seconds of the process tree of `pid` per wall second over `seconds`."""
    hz = os.sysconf("SC_CLK_TCK")
    before, t0 = cpu_ticks(pid), time.monotonic()
    time.sleep(seconds)
    after, t1 = cpu_ticks(pid), time.monotonic()
    used = sum(after[p] - before.get(p, 0) for p in after)
    return round(used / hz / (t1 - t0), 4)


def child_pid(parent: int, timeout: float = 5.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = children(parent)
        if found:
            return found[0]
        time.sleep(0.02)
    raise RuntimeError(f"process {parent} has no child")


def wait_screen(
    tmux: Tmux, session: str, ok: Callable[[str], bool], timeout: float, poll: float = 0.01
) -> str:
    deadline = time.monotonic() + timeout
    screen = ""
    while time.monotonic() < deadline:
        screen = tmux.screen(session)
        if ok(screen):
            return screen
        if EXITED in screen:
            break
        time.sleep(poll)
    raise RuntimeError(f"timed out ({timeout} s) in session {session}; screen:\n{screen}")


def quit_console(tmux: Tmux, session: str) -> None:
    tmux.keys(session, "C-q")
    with contextlib.suppress(RuntimeError):
        wait_screen(tmux, session, lambda s: EXITED in s, 10.0, poll=0.05)
    tmux.run("kill-session", "-t", session, check=False)


def bench_startup(tmux: Tmux, work: Path, runs: int) -> dict[str, Any]:
    times = []
    for i in range(runs):
        net = Net.private()
        session = f"start{i}"
        t0 = time.monotonic()
        tmux.start(session, console_command(net, work / f"startup-{i}"))
        wait_screen(tmux, session, lambda s: READY_TEXT in s, 30.0)
        times.append(time.monotonic() - t0)
        tmux.pids.append(child_pid(tmux.pane_pid(session)))
        log(f"startup run {i + 1}/{runs}: {times[-1]:.3f} s")
        quit_console(tmux, session)
    return {"startup_s": round(statistics.median(times), 3),
            "startup_runs_s": [round(t, 3) for t in times]}  # fmt: skip


def has_map(screen: str) -> bool:
    """The map is drawn: no "no map yet" hint, and braille dots with bits set."""
    return "no map yet" not in screen and sum(0x2801 <= ord(c) <= 0x28FF for c in screen) > 20


def bench_idle(
    tmux: Tmux, work: Path, empty_s: float, live_s: float, large_s: float
) -> dict[str, Any]:
    net = Net.private()
    session = "idle"
    tmux.start(session, console_command(net, work / "idle-console"))
    wait_screen(tmux, session, lambda s: READY_TEXT in s, 30.0)
    pid = child_pid(tmux.pane_pid(session))
    tmux.pids.append(pid)
    time.sleep(1.0)  # the first screen's work is done
    empty = cpu_fraction(pid, empty_s)
    log(f"idle console alone over {empty_s:.0f} s: {empty}")
    robot_log = (work / "mapper.log").open("wb")
    mapper = subprocess.Popen(
        [sys.executable, "-m", "wm_robots", "mapper", "--name", "mapper", "--explore",
         *net.options(work / "mapper")],
        cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=robot_log,
        start_new_session=True,
    )  # fmt: skip
    try:
        t0 = time.monotonic()
        try:
            wait_screen(tmux, session, has_map, 30.0, poll=0.1)
        except RuntimeError:
            if mapper.poll() is not None:
                raise RuntimeError(
                    f"the mapper exited ({mapper.returncode}): "
                    + (work / "mapper.log").read_text(errors="replace")[-500:]
                ) from None
            raise
        arrived = time.monotonic() - t0
        log(f"the map is on the console's screen {arrived:.1f} s after the mapper started")
        time.sleep(1.0)
        hz = os.sysconf("SC_CLK_TCK")
        mapper_before = sum(cpu_ticks(mapper.pid).values())
        live = cpu_fraction(pid, live_s)
        mapper_after = sum(cpu_ticks(mapper.pid).values())
        mapper_fraction = round((mapper_after - mapper_before) / hz / live_s, 4)
        log(f"idle console with the live map over {live_s:.0f} s: {live}")
        tmux.run("resize-window", "-t", session, "-x", str(LARGE[0]), "-y", str(LARGE[1]))
        time.sleep(1.0)
        large = cpu_fraction(pid, large_s)
        log(f"the same at {LARGE[0]}x{LARGE[1]} over {large_s:.0f} s: {large}")
        screen = tmux.screen(session)
        still_mapping = has_map(screen) and mapper.poll() is None
    finally:
        stop(mapper)
        robot_log.close()
    quit_console(tmux, session)
    return {
        "idle_cpu_fraction": live,
        "idle_cpu_fraction_empty": empty,
        "idle_cpu_fraction_large": large,
        "large_terminal": f"{LARGE[0]}x{LARGE[1]}",
        "mapper_cpu_fraction": mapper_fraction,
        "map_arrived_s": round(arrived, 2),
        "idle_windows_s": {"empty": empty_s, "live": live_s, "large": large_s},
        "mapper_alive_at_end": still_mapping,
    }


# -- the demo's team: both robots, busy, under load, soak ------------------------------------


@contextlib.contextmanager
def team_robots(net: Net, work: Path) -> Iterator[dict[str, subprocess.Popen[bytes]]]:
    """The demo's robots, with its arguments (`wm_console.demo.ROBOTS`), on the private
    group, each logging to WORK/team-NAME.log; stopped on leaving."""
    from wm_console.demo import ROBOTS

    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        for kind, name, extra in ROBOTS:
            with (work / f"team-{name}.log").open("wb") as robot_log:
                procs[name] = subprocess.Popen(
                    [sys.executable, "-m", "wm_robots", kind, "--name", name, *extra,
                     *net.options(work / f"team-{name}")],
                    cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    stderr=robot_log, start_new_session=True,
                )  # fmt: skip
        yield procs
    finally:
        for proc in procs.values():
            stop(proc)


def check_robots(robots: dict[str, subprocess.Popen[bytes]], work: Path) -> None:
    """A robot that exited makes the part's figures meaningless: say so, with its log."""
    for name, proc in robots.items():
        if proc.poll() is not None:
            tail = (work / f"team-{name}.log").read_text(errors="replace")[-500:]
            raise RuntimeError(f"the {name} exited ({proc.returncode}): {tail}")


@contextlib.contextmanager
def cpu_hogs(count: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """`count` CPU-bound processes, each spinning on one core; stopped on leaving."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(count):
            hog = [sys.executable, "-c", "while True: pass"]
            procs.append(subprocess.Popen(hog, stdin=subprocess.DEVNULL, start_new_session=True))
        yield procs
    finally:
        for proc in procs:
            stop(proc)


def cpu_fractions(pids: Sequence[int], seconds: float) -> list[float]:
    """`cpu_fraction` of several process trees over the same window."""
    hz = os.sysconf("SC_CLK_TCK")
    before, t0 = [cpu_ticks(p) for p in pids], time.monotonic()
    time.sleep(seconds)
    after, t1 = [cpu_ticks(p) for p in pids], time.monotonic()
    return [
        round(sum(a[p] - b.get(p, 0) for p in a) / hz / (t1 - t0), 4)
        for b, a in zip(before, after, strict=True)
    ]


def cpu_seconds(pid: int) -> float:
    return sum(cpu_ticks(pid).values()) / os.sysconf("SC_CLK_TCK")


def start_team_console(
    tmux: Tmux, session: str, command: list[str], robots: dict[str, subprocess.Popen[bytes]],
    work: Path, ready: Callable[[str], bool],
) -> int:  # fmt: skip
    """Start a console; its pid once `ready` and the map and both robots are on screen."""
    t0 = time.monotonic()
    tmux.start(session, command)
    wait_screen(tmux, session, ready, 30.0)
    pid = child_pid(tmux.pane_pid(session))
    tmux.pids.append(pid)
    try:
        wait_screen(tmux, session, lambda s: has_map(s) and all(n in s for n in robots),
                    TEAM_READY_S, poll=0.1)  # fmt: skip
    except RuntimeError:
        check_robots(robots, work)
        raise
    log(f"{session}: the map and both robots on screen {time.monotonic() - t0:.1f} s after start")
    return pid


def bench_commander(
    tmux: Tmux, net: Net, work: Path, robots: dict[str, subprocess.Popen[bytes]],
    parts: set[str], busy_s: float, trials: int,
) -> dict[str, Any]:  # fmt: skip
    """``busy``: the commander's console untouched; ``load``: the key trials beside CPU
    hogs (see the module's docstring)."""
    session = "commander"
    command = console_command(net, work / "team-commander")
    pid = start_team_console(tmux, session, command, robots, work, lambda s: READY_TEXT in s)
    result: dict[str, Any] = {}
    if "busy" in parts:
        time.sleep(1.0)  # the first screen's work is done
        pids = [pid, robots["mapper"].pid, robots["surveyor"].pid]
        console, mapper, surveyor = cpu_fractions(pids, busy_s)
        check_robots(robots, work)
        log(f"busy console over {busy_s:.0f} s: {console} (mapper {mapper}, surveyor {surveyor})")
        result.update(busy_cpu_fraction=console, busy_mapper_cpu_fraction=mapper,
                      busy_surveyor_cpu_fraction=surveyor, busy_window_s=busy_s)  # fmt: skip
    if "load" in parts:
        result.update(bench_load(Driver(tmux, session), pid, trials))
        check_robots(robots, work)
    quit_console(tmux, session)
    return result


def bench_load(driver: Driver, pid: int, trials: int) -> dict[str, Any]:
    driver.send("a")
    screen, held = driver.wait(lambda s: "COMMAND HELD" in s.splitlines()[0])
    if held is None:
        raise RuntimeError(f"the commander did not take command; screen:\n{screen}")
    load = CommanderLoad(driver, log)
    with cpu_hogs(CPU_HOGS) as hogs:
        time.sleep(1.0)  # the hogs spinning
        t0, cpu0 = time.monotonic(), cpu_seconds(pid)
        for i in range(trials):
            load.keys_trial()
            load.dialog_trial()
            load.leaks_trial()
            if (i + 1) % 5 == 0 or i + 1 == trials:
                keys_ms = statistics.median(load.key_to_screen.samples)
                dialog_ms = statistics.median(load.dialog.samples)
                log(f"load round {i + 1}/{trials}: key p50 {keys_ms:.0f} ms,"
                    f" dialog p50 {dialog_ms:.0f} ms, leaked {load.leaked}")  # fmt: skip
        elapsed, cpu = time.monotonic() - t0, cpu_seconds(pid) - cpu0
        if any(hog.poll() is not None for hog in hogs):
            raise RuntimeError("a CPU hog exited during the load trials")
    result = load.result()
    result.update(
        load_trials=trials, load_s=round(elapsed, 1), load_cpu_hogs=CPU_HOGS,
        load_console_cpu_fraction=round(cpu / elapsed, 4),
        loadavg_1m_after_load=round(os.getloadavg()[0], 2),
    )  # fmt: skip
    log(f"under load: {result}")
    return result


def bench_soak(
    tmux: Tmux, net: Net, work: Path, robots: dict[str, subprocess.Popen[bytes]],
    window_s: float,
) -> dict[str, Any]:  # fmt: skip
    session = "soak"
    command = [sys.executable, "-m", "wm_console", "--role", "operator", "--robot", "mapper",
               *net.options(work / "soak-operator")]  # fmt: skip
    pid = start_team_console(
        tmux, session, command, robots, work, lambda s: "Operating mapper" in s
    )
    log(f"soak: {SOAK_WARMUP_S:.0f} s warm-up, then {window_s / 60:.1f} min")
    result = soak(Driver(tmux, session), pid, lambda: cpu_seconds(pid), SOAK_WARMUP_S,
                  window_s, log)  # fmt: skip
    check_robots(robots, work)
    log(f"soak: {result}")
    quit_console(tmux, session)
    return result


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def conditions(tmux_binary: str | None) -> dict[str, Any]:
    version = ""
    if tmux_binary:
        version = subprocess.run([tmux_binary, "-V"], capture_output=True, text=True).stdout
    return {
        "cpus": os.cpu_count(),
        "loadavg_1m_at_start": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "tmux": version.strip(),
        "terminal": f"tmux {TERM[0]}x{TERM[1]}",
        "network": "127.0.0.1, private multicast group, --insecure",
    }


def parts_option(text: str) -> set[str]:
    parts = {part.strip() for part in text.split(",") if part.strip()}
    unknown = parts - set(PARTS)
    if unknown or not parts:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give one or more of {', '.join(PARTS)}, comma-separated"
        )
    return parts


def minutes_option(text: str) -> float:
    try:
        minutes = float(text)
    except ValueError:
        minutes = -1.0
    if not 0 < minutes < 24 * 60:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of minutes > 0")
    return minutes


def on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)  # the finally blocks stop everything started


def run_tmux_parts(
    tmux: Tmux, work: Path, parts: set[str], quick: bool, soak_minutes: float
) -> dict[str, Any]:
    result: dict[str, Any] = {}
    if "startup" in parts:
        result.update(bench_startup(tmux, work, 3 if quick else 7))
    if "idle" in parts:
        windows = (5.0, 10.0, 5.0) if quick else (10.0, 30.0, 30.0)
        result.update(bench_idle(tmux, work, *windows))
    if parts & {"busy", "load", "soak"}:
        net = Net.private()
        with team_robots(net, work) as robots:
            if parts & {"busy", "load"}:
                busy_s, trials = (20.0, 20) if quick else (60.0, 50)
                result.update(bench_commander(tmux, net, work, robots, parts, busy_s, trials))
            if "soak" in parts:
                result.update(bench_soak(tmux, net, work, robots, soak_minutes * 60))
    return result


def byte_compile() -> None:
    """Byte-compile the project as `make demo` does (an editable install does not, and with
    PYTHONDONTWRITEBYTECODE set every console start would compile its modules again)."""
    subprocess.run(
        [sys.executable, "-m", "compileall", "-q", "wmds", "wm_console", "wm_robots"],
        cwd=REPO, check=True, stdout=subprocess.DEVNULL,
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs, shorter windows")
    parser.add_argument(
        "--only", type=parts_option, default=set(PARTS), metavar="NAME[,NAME]",
        help=f"run only these parts ({', '.join(PARTS)}; default all)",
    )  # fmt: skip
    parser.add_argument(
        "--soak-minutes", type=minutes_option, metavar="M",
        help="the soak's window after its 60 s warm-up (default 10 with --quick, else 30)",
    )  # fmt: skip
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, on_sigterm)
    parts: set[str] = args.only
    soak_minutes = args.soak_minutes or (10.0 if args.quick else 30.0)
    started = time.monotonic()
    tmux_binary = shutil.which("tmux")
    result: dict[str, Any] = {
        "quick": args.quick,
        "parts": [part for part in PARTS if part in parts],
        "conditions": conditions(tmux_binary),
    }
    if "render" in parts:
        result.update(bench_render(200 if args.quick else 1000))
    tmux_parts = parts - {"render"}
    if tmux_parts and tmux_binary is None:
        missing = [key for part in PARTS if part in tmux_parts for key in PARTS[part]]
        log(f"tmux is not installed: {', '.join(missing)} are not measured")
        result.update(dict.fromkeys(missing))
    elif tmux_parts:
        byte_compile()
        tmux = Tmux(tmux_binary)
        with tempfile.TemporaryDirectory(prefix="bench-console-") as tmp:
            try:
                result.update(run_tmux_parts(tmux, Path(tmp), tmux_parts, args.quick,
                                             soak_minutes))  # fmt: skip
            finally:
                tmux.kill()  # before the directory goes: the consoles write in it
    result["conditions"]["loadavg_1m_at_end"] = round(os.getloadavg()[0], 2)
    result["goals"] = GOALS
    result["met"] = {
        key: (result[key] is not None and result[key] <= goal)
        for key, goal in GOALS.items()
        if key in result
    }
    result["wall_s"] = round(time.monotonic() - started, 1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
