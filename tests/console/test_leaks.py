"""What a console keeps of the dialogs it opened: nothing that grows with their number
(`wm_console.leaks`, `wm_console.widgets.footer`)."""

from __future__ import annotations

from textual._styles_cache import StylesCache

from tests.console.fakes import FakeStore
from wm_console.app import ConsoleApp
from wm_console.roles import CommanderScreen
from wm_console.screens.help import HelpScreen
from wm_console.services import ConsoleSession
from wm_console.widgets.footer import ConsoleFooter

CYCLES = 12


async def test_dialogs_opened_and_closed_leave_no_watchers_nor_render_memo() -> None:
    session = ConsoleSession(
        FakeStore("cmdr-0001", "commander", "commander"), None, role="commander"
    )  # type: ignore[arg-type]
    app = ConsoleApp(session)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        footer = screen.query_one(ConsoleFooter)
        for _ in range(CYCLES):
            await pilot.press("question_mark")
            assert isinstance(app.screen, HelpScreen)
            await pilot.press("escape")
            await pilot.pause()
            assert app.screen is screen
            # the memo that kept closed widgets' caches is emptied when a dialog closes
            assert StylesCache.get_inner_outer.cache_info().currsize < 64
        await pilot.pause(0.2)
        keys = len(footer.children)
        watchers = getattr(footer, "__watchers", {}).get("compact", [])
        # one composition's keys, and at most the one before (closing): never one per dialog
        assert len(watchers) <= 2 * keys + 2, (len(watchers), keys)
