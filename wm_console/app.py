"""`ConsoleApp`: the thin Textual app of `wm-console`: one mode per role, lifecycle, signals.

The app owns no business logic. It starts the `ConsoleSession` it is given (a session over an
embedded `wmds.aio.Node` started in this loop, or over an injected store in tests), switches to
the role's mode, and runs one worker that turns `ConsoleSession.changes()` into `WorldChanged`
messages for every screen of the stack. SIGTERM and SIGHUP, and a terminal that goes away (a
dropped SSH link, a closed window: EOF, EIO or POLLHUP on the tty, with or without a SIGHUP),
make it exit through ``App.exit``, which restores a terminal still there and stops the node
(`on_exit`); if that takes over `EXIT_GRACE` seconds the process ends at once
(`wm_console.hangup`).
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Awaitable, Callable
from typing import Any, ClassVar

from textual import work
from textual.app import App
from textual.binding import Binding, BindingType
from textual.driver import Driver

from wm_console.driver import driver_class_for
from wm_console.hangup import EXIT_GRACE, ExitGuard
from wm_console.leaks import release_render_caches
from wm_console.rendering import preload
from wm_console.roles import SCREENS
from wm_console.services import ConsoleSession
from wm_console.widgets.events import WorldChanged

EXIT_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
# After the first screen, what drawing the first map needs is imported in a thread (numpy: a
# pause of 0.15-0.2 s of the screen when the first map came, imported then).
PRELOAD_S = 0.5
RELEASE_EVERY_S = 60.0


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
        self._guard = ExitGuard(self._exit_on_signal, EXIT_GRACE)
        self.sub_title = f"{session.role}: {session.name}"

    def get_driver_class(self) -> type[Driver]:
        return driver_class_for(super().get_driver_class())

    async def on_mount(self) -> None:
        self._install_guard()  # first: a SIGTERM or a hang-up while the session starts works
        await self.session.start()
        screen_class = SCREENS[self.role]
        self.add_mode(self.role, lambda: screen_class(self.session))
        await self.switch_mode(self.role)
        self.pump_changes()
        self.set_timer(PRELOAD_S, self._preload)
        # Notifications and panels come and go without a screen closing: what Textual's memo
        # kept of their widgets is let go now and then, too (wm_console.leaks).
        self.set_interval(RELEASE_EVERY_S, release_render_caches)

    def _preload(self) -> None:
        self.run_worker(preload, thread=True, group="preload", exit_on_error=False)

    def _install_guard(self) -> None:
        wanted = self._handle_signals
        if wanted is None:
            wanted = not self.is_headless
        if wanted or not self.is_headless:
            signals = EXIT_SIGNALS if wanted else ()
            self._guard.install(asyncio.get_running_loop(), signals)

    def terminal_gone(self) -> None:
        """The terminal went away (`HangupDriver`, from its thread): exit as on SIGHUP."""
        self._guard.hang_up()

    def _exit_on_signal(self, code: int) -> None:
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
        """Close the session, run `on_exit` (once), restore the signal handlers (a signal
        meanwhile still ends the process within `EXIT_GRACE`)."""
        try:
            if self._close_session:
                self._close_session = False
                await self.session.close()
            on_exit, self._on_exit = self._on_exit, None
            if on_exit is not None:
                await on_exit()
        finally:
            self._guard.uninstall()
