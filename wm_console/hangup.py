"""Ending the console when its terminal goes away, or on SIGTERM / SIGHUP, always and fast.

A dropped SSH link or a closed terminal window hangs up the console's tty. No SIGHUP need reach
the console: the kernel sends it to the session leader only, and a leader such as
``make`` (``make demo``) catches it and waits for its children. What the console sees is the
tty itself: reads give EOF, writes fail with EIO, ``poll`` reports ``POLLHUP``. Textual's
Linux driver does not expect this: its input thread spins on the EOF (a core burnt), its
writer thread dies on the first EIO, and the app's next writes block on the dead writer's
full queue, freezing the event loop, so that a signal handler of the loop never runs either.

Two parts end that:

- `HangupDriver`, the Linux driver with a watch on the tty (a thread blocked in ``poll`` on
  stdin and the output, woken only by ``POLLHUP``/``POLLERR``) and an output that never
  raises: on a hang-up (seen by the watch or as a write error) it stops the input thread and
  tells the app (`ExitGuard.hang_up`), and drops all further output, pointing the process's
  stdout/stderr at /dev/null (later prints and the final flush go nowhere instead of failing).
  When only the input ended (stdin a pipe that closed) the output stays: the app exits as
  well, restoring the terminal.
- `ExitGuard`, which turns a signal or a hang-up into ``App.exit`` on the event loop and ends
  the process with ``os._exit`` if the clean exit (the node's stop: save, Leave) has not
  finished `EXIT_GRACE` seconds later. Its monitor thread learns of signals through the
  signal wakeup fd, which the C-level handler writes on whichever thread takes the signal, so
  neither the exit nor the watchdog depends on the main thread being free; the Python-level
  handler writes the same pipe too (lock-free: one ``os.write``), for when the wakeup fd was
  someone else's.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import select
import signal
import stat
import threading
import time
from collections.abc import Callable, Iterable
from typing import IO, Any

from textual.drivers.linux_driver import LinuxDriver

# After a signal or a hang-up the app has this long to exit cleanly (stop its node: save and
# multicast the Leave), then the process ends at once: within 3 s in all. Nothing is lost by
# ending it: local writes are on disk when made, received records are saved within 50 ms or
# fetched again from peers.
EXIT_GRACE = 2.5
HANGUP_CODE = 128 + int(signal.SIGHUP)  # the exit status of a console whose terminal went away

_STOP = 0  # monitor pipe messages: 1..64 a signal number (as the wakeup fd writes them),
_HANGUP = 255  # _HANGUP the terminal went away, _STOP the app ended (the monitor stops)
_GONE = select.POLLHUP | select.POLLERR
_GONE_ERRNOS = frozenset({errno.EIO, errno.EPIPE, errno.ENXIO, errno.ENODEV, errno.EBADF})


def _write_byte(fd: int, value: int) -> None:
    with contextlib.suppress(OSError):  # full (it is read at once) or closed (exiting)
        os.write(fd, bytes((value,)))


class ExitGuard:
    """``guard = ExitGuard(app.exit)``; ``guard.install(loop, signals)`` in the loop's thread
    (the main one); ``guard.hang_up()`` from any thread; ``guard.uninstall()`` at exit.

    The first signal of `signals` (or hang-up) calls ``exit(code)`` in the loop (code 128 +
    the signal, `HANGUP_CODE` for a hang-up) and arms the watchdog; later ones change nothing.
    A hang-up before `install` is acted on then."""

    def __init__(self, exit: Callable[[int], object], grace: float = EXIT_GRACE) -> None:
        self._exit = exit
        self.grace = grace
        self._write: int | None = None  # the monitor pipe's write end (kept open: see below)
        self._pending = False  # a hang-up before install
        self._signals: dict[int, Any] = {}  # signal -> the handler it had
        self._wakeup: int | None = None  # the wakeup fd there was before ours
        self._loop: asyncio.AbstractEventLoop | None = None
        self.code: int | None = None  # the exit code, once triggered

    def install(self, loop: asyncio.AbstractEventLoop, signals: Iterable[int] = ()) -> None:
        if self._write is not None:
            return
        self._loop = loop
        read, write = os.pipe()
        os.set_blocking(write, False)  # as the wakeup fd must be
        for signum in signals:
            with contextlib.suppress(ValueError, OSError):  # not the main thread: no signals
                self._signals[signum] = signal.signal(signum, self._on_signal)
        if self._signals:
            with contextlib.suppress(ValueError):
                previous = signal.set_wakeup_fd(write, warn_on_full_buffer=False)
                if previous == -1:
                    self._wakeup = previous
                else:  # someone's (an event loop's signal handlers): leave it theirs
                    signal.set_wakeup_fd(previous)
        threading.Thread(target=self._watch, args=(read,), name="exit-guard", daemon=True).start()
        self._write = write  # never closed: a late write must not reach a reused fd number
        if self._pending:
            _write_byte(write, _HANGUP)

    def uninstall(self) -> None:
        """Restore the signal handlers; the monitor ends unless the guard was triggered (then
        it stays, to end the process if the exit hangs)."""
        if self._wakeup is not None:
            with contextlib.suppress(ValueError):
                signal.set_wakeup_fd(self._wakeup)
            self._wakeup = None
        for signum, handler in self._signals.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(signum, handler)
        self._signals.clear()
        if self._write is not None:
            _write_byte(self._write, _STOP)

    def hang_up(self) -> None:
        """The terminal is gone (any thread)."""
        if self._write is None:
            self._pending = True
        else:
            _write_byte(self._write, _HANGUP)

    def _on_signal(self, signum: int, frame: object) -> None:
        # Runs in the main thread when it gets to it; the wakeup fd has usually told the
        # monitor already (a duplicate changes nothing).
        if self._write is not None:
            _write_byte(self._write, signum)

    def _watch(self, read: int) -> None:
        wanted = set(self._signals)
        deadline: float | None = None
        poller = select.poll()
        poller.register(read, select.POLLIN)
        try:
            while True:
                timeout = None
                if deadline is not None:
                    timeout = deadline - time.monotonic()
                    if timeout <= 0:
                        os._exit(self.code or HANGUP_CODE)  # the clean exit took too long
                if not poller.poll(None if timeout is None else timeout * 1000):
                    continue
                data = os.read(read, 64)
                if not data:  # (never: the write end stays open)
                    return
                for value in data:
                    if value == _STOP and deadline is None:
                        return
                    if deadline is not None or (value != _HANGUP and value not in wanted):
                        continue  # already exiting, or a signal of others (SIGWINCH, SIGINT)
                    self.code = HANGUP_CODE if value == _HANGUP else 128 + value
                    deadline = time.monotonic() + self.grace
                    with contextlib.suppress(RuntimeError):  # the loop closed: the watchdog
                        assert self._loop is not None
                        self._loop.call_soon_threadsafe(self._exit, self.code)
        finally:
            os.close(read)


class _Output:
    """The driver's output file (its writer thread's): after a write error saying the terminal
    is gone (EIO, EPIPE, ...) it calls `on_gone` and drops everything, so the writer never dies
    and the app never blocks on its queue. Another error (EAGAIN: someone made the terminal
    non-blocking) loses that one write, not the writer."""

    def __init__(self, file: IO[str], on_gone: Callable[[], None]) -> None:
        self._file = file
        self._on_gone = on_gone
        self.dropping = False

    def write(self, text: str) -> int:
        if not self.dropping:
            try:
                return self._file.write(text)
            except (OSError, ValueError) as exc:
                self._failed(exc)
        return len(text)

    def flush(self) -> None:
        if not self.dropping:
            try:
                self._file.flush()
            except (OSError, ValueError) as exc:
                self._failed(exc)

    def fileno(self) -> int:
        return self._file.fileno()

    def _failed(self, exc: Exception) -> None:
        if isinstance(exc, ValueError) or exc.errno in _GONE_ERRNOS:  # ValueError: closed
            self.dropping = True
            self._on_gone()


class HangupDriver(LinuxDriver):
    """Textual's Linux driver, ending the app when its terminal goes away (module doc): the
    app is told through its ``terminal_gone()`` method if it has one (called from a thread),
    else by ``exit`` in its loop."""

    def __init__(self, app: Any, **kwargs: Any) -> None:
        super().__init__(app, **kwargs)
        self._output = _Output(self._file, lambda: self._terminal_gone(output=True))
        self._file = self._output  # type: ignore[assignment]  # what the writer thread uses
        self._lock = threading.Lock()  # (never taken in the main thread)
        self._input_gone = self._output_gone = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop_watch: int | None = None  # the write end of the watch's stop pipe
        self._watch: threading.Thread | None = None

    @property
    def hung_up(self) -> bool:
        return self._input_gone or self._output_gone

    def start_application_mode(self) -> None:
        self._loop = asyncio.get_running_loop()
        super().start_application_mode()
        if self._watch is None and not self.hung_up:
            read, self._stop_watch = os.pipe()
            self._watch = threading.Thread(
                target=self._run_watch, args=(read,), name="tty-watch", daemon=True
            )
            self._watch.start()

    def stop_application_mode(self) -> None:
        super().stop_application_mode()
        watch, self._watch = self._watch, None
        if self._stop_watch is not None:
            with contextlib.suppress(OSError):
                os.close(self._stop_watch)  # the watch sees POLLHUP on its pipe and ends
            self._stop_watch = None
        if watch is not None and watch is not threading.current_thread():
            watch.join(1.0)

    def _run_watch(self, stop: int) -> None:
        output = self._output.fileno()
        poller = select.poll()
        poller.register(stop, select.POLLIN)
        for fd in {self.fileno, output}:
            poller.register(fd, 0)  # nothing asked: only POLLHUP / POLLERR / POLLNVAL come
        try:
            while True:
                for fd, events in poller.poll():
                    if fd == stop:
                        return
                    if events & _GONE:
                        self._terminal_gone(output=fd == output or same_tty(fd, output))
                        return
                    poller.unregister(fd)  # POLLNVAL: closed, nothing more to learn from it
        finally:
            os.close(stop)

    def _terminal_gone(self, output: bool) -> None:
        """Any thread but the main one. The input is gone (EOF: a pipe closed) or the whole
        terminal (`output`): once, stop the input thread (it would spin on the EOF) and tell
        the app; when the output is gone, drop it and point the process's stdout and stderr
        on that terminal at /dev/null (later prints and the final flush go nowhere)."""
        with self._lock:
            if output and not self._output_gone:
                self._output_gone = True
                self._output.dropping = True
                _quiet_terminal_fds(self._output.fileno())
            if self._input_gone:
                return
            self._input_gone = True
        self.exit_event.set()  # Textual's input thread ends its loop
        gone = getattr(self._app, "terminal_gone", None)
        if gone is not None:
            gone()
        elif self._loop is not None:
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._app.exit, HANGUP_CODE)


def same_tty(a: int, b: int) -> bool:
    """Whether file descriptors `a` and `b` are the same terminal."""
    try:
        first, second = os.fstat(a), os.fstat(b)
    except OSError:
        return False
    same = first.st_rdev == second.st_rdev
    return same and stat.S_ISCHR(first.st_mode) and stat.S_ISCHR(second.st_mode)


def _quiet_terminal_fds(fd: int) -> None:
    """Point stdout and stderr, where they are the terminal of `fd`, at /dev/null."""
    targets = [target for target in (1, 2) if same_tty(target, fd)]
    if not targets:
        return
    try:
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return
    try:
        for target in targets:
            with contextlib.suppress(OSError):
                os.dup2(null, target)
    finally:
        os.close(null)
