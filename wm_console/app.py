"""`ConsoleApp`: the thin Textual app of `wm-console`: one mode per role, lifecycle, signals.

The app owns no business logic. It starts the `ConsoleSession` it is given (a session over an
embedded `wmds.aio.Node` started in this loop, or over an injected store in tests), switches to
the role's mode, and runs one worker that turns `ConsoleSession.changes()` into `WorldChanged`
messages for every screen of the stack. SIGTERM and SIGHUP (a dropped SSH link) make it exit
through `loop.add_signal_handler`, so the terminal is always restored.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any, ClassVar

from textual import work
from textual.app import App
from textual.binding import Binding, BindingType

from wm_console.roles import SCREENS
from wm_console.services import ConsoleSession
from wm_console.widgets.events import WorldChanged

EXIT_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
# After SIGTERM or SIGHUP the app has this long to exit cleanly, then the process ends at once.
# When the terminal itself went away (a dropped SSH link closes the pty), Textual's writer
# thread can die on EIO and the app's exit then waits forever on its output queue. Nothing is
# lost by ending the process: local writes are on disk when made, and received records are
# saved within 50 ms or fetched again from peers.
EXIT_GRACE = 3.0


class ConsoleApp(App[int]):
    """``ConsoleApp(session).run()``; `on_exit` (awaited once at exit) stops what the caller
    started for it (the embedded node)."""

    CSS_PATH = "app.tcss"
    TITLE = "wm-console"
    MODES: ClassVar[dict[str, Any]] = {}  # filled at mount: the role's screen needs the session
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("ctrl+q", "quit", "Quit", priority=True),
    ]

    def __init__(
        self, session: ConsoleSession, *, close_session: bool = True,
        on_exit: Callable[[], Awaitable[None]] | None = None,
        handle_signals: bool | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.session = session
        self.role = session.role
        self._close_session = close_session
        self._on_exit = on_exit
        self._handle_signals = handle_signals
        self._signals: list[signal.Signals] = []
        self.sub_title = f"{session.role}: {session.name}"

    async def on_mount(self) -> None:
        await self.session.start()
        self._install_signals()
        screen_class = SCREENS[self.role]
        self.add_mode(self.role, lambda: screen_class(self.session))
        await self.switch_mode(self.role)
        self.pump_changes()

    def _install_signals(self) -> None:
        wanted = self._handle_signals
        if wanted is None:
            wanted = not self.is_headless
        if not wanted:
            return
        loop = asyncio.get_running_loop()
        for signum in EXIT_SIGNALS:
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(signum, self._signalled, signum)
                self._signals.append(signum)

    def _signalled(self, signum: signal.Signals) -> None:
        code = 128 + int(signum)
        threading.Thread(
            target=_end_after, args=(EXIT_GRACE, code), name="exit-watchdog", daemon=True
        ).start()
        self.exit(code)

    @work(exclusive=True, group="changes")
    async def pump_changes(self) -> None:
        feed = self.session.changes()
        try:
            async for notice in feed:
                for screen in list(self.screen_stack):
                    screen.post_message(WorldChanged(notice))
        finally:
            feed.close()

    async def on_unmount(self) -> None:
        await self.shutdown()

    async def shutdown(self) -> None:
        """Remove the signal handlers, close the session, run `on_exit` (once)."""
        loop = asyncio.get_running_loop()
        for signum in self._signals:
            with contextlib.suppress(Exception):
                loop.remove_signal_handler(signum)
        self._signals.clear()
        if self._close_session:
            self._close_session = False
            await self.session.close()
        on_exit, self._on_exit = self._on_exit, None
        if on_exit is not None:
            await on_exit()


def _end_after(seconds: float, code: int) -> None:
    """End the process with `code` if it is still running after `seconds` (a daemon thread:
    a clean exit before then ends it first)."""
    time.sleep(seconds)
    os._exit(code)
