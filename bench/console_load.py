"""The console driven in tmux, for `bench_console.py`: what a person's keys do on its screen.

`Driver` sends keys (``send-keys``) and reads the screen (``capture-pane``) of one tmux
session, timing both calls. `CommanderLoad` runs the trials on a commander's console: cheap
keys until their effect shows (``key_to_screen_ms``), a key until its dialog shows
(``dialog_open_ms``), and a label typed in the same ``send-keys`` call as the keys that open
its dialog: what did not land in the field, and what the screen beneath did with it
(``keys_leaked``). `soak` has an operator raise and clear its alert while the console's RSS is
sampled. Timings are from just before the ``send-keys`` call to the return of the first
``capture-pane`` whose screen shows the effect (an upper bound: the capture's own cost is in
it). The texts looked for are the console's own (its dialogs' titles are imported)."""

from __future__ import annotations

import difflib
import re
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from wm_console.widgets.prompt import ALERT_REASON, POI_LABEL, Prompt

WAIT_S = 10.0  # an effect not on screen by then is a timeout (its sample: WAIT_S)
HELP_TITLE = "Commander: keys"
PICK_PROMPT = "Update Position: move the cursor"
PICK_CANCELLED = "cancelled: nothing picked"
POI_PICK_PROMPT = "Designate POI: move the cursor"
POI_CANCELLED = "no POI designated (Esc)"
DIALOG_HINTS = ("Enter: OK   Esc: cancel", "Esc closes")  # every dialog of the console shows one
TOAST_EDGE = "▌"  # the left edge of a Textual notification: nothing else on these screens
FIELD = re.compile(r"▊(.*)▎")  # an Input's line; its borders are all ▔ or ▁
LEAK_LABEL = "corridor east"  # typed right after p, Enter (the POI label dialog)
LEAK_REASON = "smoke seen"  # typed right after r (the alert reason dialog)
SOAK_SAMPLE_S = 5.0
SOAK_ACTION_S = 10.0  # raise, 10 s later clear, 10 s later raise...: a raise every 20 s
SOAK_CONFIRM_S = 5.0


class Terminal(Protocol):
    def screen(self, session: str) -> str: ...

    def keys(self, session: str, *keys: str) -> None: ...


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))]


def summary(name: str, samples: list[float], timeouts: int) -> dict[str, Any]:
    """``NAME_p99``, ``_p50``, ``_max`` (ms), ``_samples`` and ``_timeouts``."""
    if not samples:
        return {f"{name}_p99": None, f"{name}_samples": 0, f"{name}_timeouts": timeouts}
    return {
        f"{name}_p99": round(percentile(samples, 99), 1),
        f"{name}_p50": round(statistics.median(samples), 1),
        f"{name}_max": round(max(samples), 1),
        f"{name}_samples": len(samples),
        f"{name}_timeouts": timeouts,
    }


def status_line(screen: str) -> str:
    """The role screen's status line (above the footer), without a notification over it."""
    lines = screen.splitlines()
    return lines[-2].split(TOAST_EDGE)[0].strip() if len(lines) >= 2 else ""


def dialog_open(screen: str) -> bool:
    return any(hint in screen for hint in DIALOG_HINTS)


def field_text(screen: str, placeholder: str) -> str | None:
    """What the open dialog's field shows ("" for its placeholder); None: no field."""
    for line in screen.splitlines():
        match = FIELD.search(line)
        if match and not set(match.group(1)) <= {"▔", "▁"}:
            text = match.group(1).strip()
            return "" if text == placeholder else text
    return None


def landed(typed: str, shown: str) -> int:
    """How many of the characters `typed` are in `shown`, in order."""
    blocks = difflib.SequenceMatcher(None, typed, shown, autojunk=False).get_matching_blocks()
    return sum(block.size for block in blocks)


@dataclass
class Driver:
    """One tmux session's keys and screen, with the cost of each call kept."""

    tmux: Terminal
    session: str
    capture_ms: list[float] = field(default_factory=list)
    send_ms: list[float] = field(default_factory=list)

    def screen(self) -> str:
        t0 = time.perf_counter()
        screen = self.tmux.screen(self.session)
        self.capture_ms.append((time.perf_counter() - t0) * 1000)
        return screen

    def send(self, *keys: str) -> float:
        """Send `keys` in one ``send-keys`` call; the time just before it."""
        t0 = time.perf_counter()
        self.tmux.keys(self.session, *keys)
        self.send_ms.append((time.perf_counter() - t0) * 1000)
        return t0

    def wait(
        self, ok: Callable[[str], bool], timeout: float = WAIT_S, poll: float = 0.0
    ) -> tuple[str, float | None]:
        """Capture until `ok`: the screen and when that capture returned (None: timed out),
        polling as fast as capture-pane returns unless `poll` says otherwise."""
        deadline = time.perf_counter() + timeout
        while True:
            screen = self.screen()
            now = time.perf_counter()
            if ok(screen):
                return screen, now
            if now > deadline:
                return screen, None
            if poll:
                time.sleep(poll)

    def timed(self, keys: tuple[str, ...], ok: Callable[[str], bool]) -> float | None:
        """Ms from just before sending `keys` until a screen shows `ok`; None: timed out."""
        t0 = self.send(*keys)
        _, seen = self.wait(ok)
        return None if seen is None else (seen - t0) * 1000

    def calm(self, timeout: float = WAIT_S) -> str:
        """Wait until no notification is shown (they last a few seconds)."""
        screen, _ = self.wait(lambda s: TOAST_EDGE not in s, timeout, poll=0.1)
        return screen


@dataclass
class Timing:
    """Samples of one kind (ms); a timeout counts as a sample of `WAIT_S`."""

    name: str
    samples: list[float] = field(default_factory=list)
    timeouts: int = 0
    by_what: dict[str, list[float]] = field(default_factory=dict)

    def add(self, what: str, ms: float | None) -> bool:
        ok = ms is not None
        if ms is None:
            self.timeouts += 1
            ms = WAIT_S * 1000
        self.samples.append(ms)
        self.by_what.setdefault(what, []).append(ms)
        return ok

    def result(self) -> dict[str, Any]:
        medians = {what: round(statistics.median(v), 1) for what, v in self.by_what.items()}
        return {**summary(self.name, self.samples, self.timeouts), f"{self.name}_p50_by": medians}


@dataclass
class CommanderLoad:
    """The trials on a commander's console that holds command (see `bench_console`)."""

    driver: Driver
    log: Callable[[str], None]
    key_to_screen: Timing = field(default_factory=lambda: Timing("key_to_screen_ms"))
    dialog: Timing = field(default_factory=lambda: Timing("dialog_open_ms"))
    leaked: int = 0
    leak_trials: int = 0
    typed: int = 0
    side_effects: list[str] = field(default_factory=list)

    def press(
        self, timing: Timing, what: str, keys: tuple[str, ...], ok: Callable[[str], bool]
    ) -> None:
        if not timing.add(what, self.driver.timed(keys, ok)):
            self.log(f"{what}: no effect on screen within {WAIT_S} s")
            self.recover()

    def keys_trial(self) -> None:
        """u until the pick prompt, Esc until cancelled, ? until the help, Esc until gone."""
        d = self.key_to_screen
        self.press(d, "u prompt", ("u",), lambda s: PICK_PROMPT in status_line(s))
        self.press(d, "Esc cancelled", ("Escape",), lambda s: PICK_CANCELLED in status_line(s))
        self.press(d, "? help", ("?",), lambda s: HELP_TITLE in s)
        self.press(d, "Esc help gone", ("Escape",),
                   lambda s: HELP_TITLE not in s and not dialog_open(s))  # fmt: skip

    def dialog_trial(self) -> None:
        """r until the alert reason dialog; p (until its pick prompt), then Enter until the
        POI label dialog; each closed with Esc."""
        self.press(self.dialog, "r alert", ("r",), lambda s: ALERT_REASON.title in s)
        self.close(None)
        self.driver.send("p")
        _, seen = self.driver.wait(lambda s: POI_PICK_PROMPT in status_line(s))
        if seen is None:
            self.log("p: no pick prompt")
            self.recover()
            return
        self.press(self.dialog, "Enter POI label", ("Enter",),
                   lambda s: POI_LABEL.title in s)  # fmt: skip
        self.close(POI_CANCELLED)

    def close(self, status: str | None) -> None:
        """Esc, until no dialog is open and the status line says `status` (None: any)."""
        self.driver.send("Escape")
        screen, seen = self.driver.wait(
            lambda s: not dialog_open(s) and (status is None or status in status_line(s))
        )
        if seen is None:
            self.log(f"Esc did not close the dialog: {status_line(screen)!r}")
            self.recover()

    def leaks_trial(self) -> None:
        """The POI label typed right after p, Enter; the alert reason right after r."""
        self.leak_trial(("p", "Enter"), LEAK_LABEL, POI_LABEL, POI_CANCELLED)
        self.leak_trial(("r",), LEAK_REASON, ALERT_REASON, None)

    def leak_trial(self, keys: tuple[str, ...], text: str, dialog: Prompt,
                   cancelled: str | None) -> None:  # fmt: skip
        """`keys` (opening `dialog`) and `text` in one send-keys call: what landed in the
        field, and what the screen beneath did. After Esc the status line says `cancelled`
        (None: what it said before)."""
        before = self.driver.calm()
        status_before = status_line(before)
        self.driver.send(*keys, text)
        self.leak_trials += 1
        self.typed += len(text)
        screen, seen = self.driver.wait(lambda s: dialog.title in s)
        shown = ""
        if seen is not None:
            shown, screen = self.settled_field(dialog.placeholder, text)
        missing = len(text) - landed(text, shown)
        expected = status_before if cancelled is None else cancelled

        def cancelled_now(screen: str) -> bool:
            return not dialog_open(screen) and expected in status_line(screen)

        self.driver.send("Escape")
        after, closed = self.driver.wait(cancelled_now, 3.0)
        effects = side_effects(before, after, expected)
        if closed is None and not effects:
            effects.append(f"after Esc: status line {status_line(after)!r}")
        if missing or effects:
            dialog_lines = [line.strip("│⠀ ") for line in screen.splitlines() if "█" in line]
            self.log(f"leak: typed {text!r}, field {shown!r}, side effects {effects};"
                     f" the dialog: {dialog_lines}")  # fmt: skip
            self.side_effects.extend(effects)
            self.recover()
        self.leaked += missing + len(effects)

    def settled_field(self, placeholder: str, text: str) -> tuple[str, str]:
        """What the field shows once it shows `text`, or after `WAIT_S`; and that screen."""
        screen, _ = self.driver.wait(lambda s: field_text(s, placeholder) == text, poll=0.02)
        return field_text(screen, placeholder) or "", screen

    def recover(self) -> None:
        """Back to the commander's screen, command held, operation stopped, no own alert,
        no notification."""
        d = self.driver
        for _ in range(4):
            screen = d.screen()
            if not dialog_open(screen) and HELP_TITLE not in screen:
                break
            d.send("Escape")
            d.wait(lambda s: not dialog_open(s) and HELP_TITLE not in s, 3.0)
        screen = d.screen()
        if "OPERATION RUNNING" in screen.splitlines()[0]:
            d.send("x")
            d.wait(lambda s: "OPERATION STOPPED" in s.splitlines()[0], 3.0)
        if own_alert(d.screen()):
            d.send("R")
            d.wait(lambda s: not own_alert(s), 3.0)
        if "COMMAND HELD" not in d.screen().splitlines()[0]:
            d.send("a")
            d.wait(lambda s: "COMMAND HELD" in s.splitlines()[0], 3.0)
        d.calm()

    def result(self) -> dict[str, Any]:
        d = self.driver
        return {
            **self.key_to_screen.result(),
            **self.dialog.result(),
            "keys_leaked": self.leaked,
            "keys_leaked_trials": self.leak_trials,
            "keys_leaked_typed": self.typed,
            "keys_leaked_side_effects": self.side_effects[:10],
            "capture_ms_p50": round(statistics.median(d.capture_ms), 2),
            "capture_ms_p99": round(percentile(d.capture_ms, 99), 2),
            "send_keys_ms_p50": round(statistics.median(d.send_ms), 2),
        }


def own_alert(screen: str) -> bool:
    """The commander's row of the node view (``commander *``) shows an alert."""
    for line in screen.splitlines():
        if "commander *" in line:
            rest = line.split("commander *", 1)[1].split()
            return bool(rest) and rest[0] != "ok"
    return False


def side_effects(before: str, after: str, status: str) -> list[str]:
    """What the screen beneath did between `before` and `after` (a dialog cancelled, after
    which the status line says `status`)."""
    found = []
    top_before, top_after = before.splitlines()[0], after.splitlines()[0]
    if top_before != top_after:
        found.append(f"top bar {top_before.strip()!r} -> {top_after.strip()!r}")
    if own_alert(after) and not own_alert(before):
        found.append("an alert was raised")
    if dialog_open(after) or HELP_TITLE in after:
        found.append("another dialog opened")
    if status not in status_line(after):
        found.append(f"status line {status_line(after)!r}")
    if TOAST_EDGE in after:
        found.append("a notification: " + " ".join(
            line.split(TOAST_EDGE, 1)[1].strip() for line in after.splitlines()
            if TOAST_EDGE in line
        ).strip())  # fmt: skip
    return found


def rss_mb(pid: int) -> float:
    """VmRSS of `pid` in MB (2^20 bytes)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        raise RuntimeError(f"the console (process {pid}) exited during the soak") from None
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"process {pid} has no VmRSS")


def slope_per_h(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (seconds, MB) points, in MB per hour."""
    n = len(points)
    mean_t = sum(t for t, _ in points) / n
    mean_v = sum(v for _, v in points) / n
    var = sum((t - mean_t) ** 2 for t, _ in points)
    cov = sum((t - mean_t) * (v - mean_v) for t, v in points)
    return cov / var * 3600 if var else 0.0


def soak(
    driver: Driver,
    pid: int,
    cpu_seconds: Callable[[], float],
    warmup_s: float,
    window_s: float,
    log: Callable[[str], None],
) -> dict[str, Any]:
    """Raise the operator's alert (``r``, a reason, Enter), clear it (``R``) 10 s later,
    and so on, each checked on the status line; VmRSS every 5 s; after `warmup_s`, the
    slope over `window_s`."""
    start = time.monotonic()
    window_from, end = start + warmup_s, start + warmup_s + window_s
    points: list[tuple[float, float]] = []  # (s since start, MB)
    raises = clears = failed = 0
    next_sample, next_action, next_log = start, start + SOAK_ACTION_S / 2, start + 60.0
    cpu_from: tuple[float, float] | None = None
    while True:
        now = time.monotonic()
        if cpu_from is None and now >= window_from:
            cpu_from = (now, cpu_seconds())
        if now >= next_sample:
            points.append((now - start, rss_mb(pid)))
            next_sample += SOAK_SAMPLE_S
            if now >= end:
                break
        if now >= next_action:
            if raises == clears:
                reason = f"soak check {raises + 1}"
                ok = confirm(driver, ("r", reason, "Enter"), f"alert started: {reason}")
                raises += ok
            else:
                ok = confirm(driver, ("R",), "your alert is cleared")
                clears += ok
            if not ok:
                failed += 1
                log(f"soak: an action was not confirmed: {status_line(driver.screen())!r}")
                driver.send("Escape")
            next_action += SOAK_ACTION_S
        if now >= next_log:
            log(f"soak: {(now - start) / 60:.1f} min, RSS {points[-1][1]:.1f} MB,"
                f" {raises} raises, {clears} clears, {failed} not confirmed")  # fmt: skip
            next_log += 60.0
        time.sleep(max(0.0, min(next_sample, next_action, next_log) - time.monotonic()))
    assert cpu_from is not None
    cpu = (cpu_seconds() - cpu_from[1]) / (time.monotonic() - cpu_from[0])
    window = [(t, v) for t, v in points if t >= warmup_s]
    return {
        "soak_rss_growth_mb_per_h": round(slope_per_h(window), 2),
        "soak_minutes": round((window[-1][0] - window[0][0]) / 60, 2),
        "soak_warmup_s": warmup_s,
        "soak_rss_start_mb": round(window[0][1], 1),
        "soak_rss_end_mb": round(window[-1][1], 1),
        "soak_rss_max_mb": round(max(v for _, v in window), 1),
        "soak_rss_samples": len(window),
        "soak_cpu_fraction": round(cpu, 4),
        "soak_actions": raises + clears,
        "soak_actions_not_confirmed": failed,
    }


def confirm(driver: Driver, keys: tuple[str, ...], status: str) -> bool:
    """Send `keys`; True once the status line says `status`."""
    driver.send(*keys)
    _, seen = driver.wait(lambda s: status_line(s) == status, SOAK_CONFIRM_S, poll=0.05)
    return seen is not None
