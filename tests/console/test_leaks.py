"""What a console keeps of the dialogs it opened: nothing that grows with their number
(`wm_console.leaks`, `wm_console.widgets.footer`)."""

from __future__ import annotations

from textual._styles_cache import StylesCache

from tests.console.fakes import FakeStore
from wm_console.app import ConsoleApp
from wm_console.roles import CommanderScreen
from wm_console.screens.annotations import AnnotationDialog
from wm_console.services import ConsoleSession
from wm_console.widgets.footer import ConsoleFooter
from wm_console.widgets.help import HelpPanel
from wm_console.widgets.prompt import PromptPanel

CYCLES = 12


async def test_dialogs_opened_and_closed_leave_no_watchers_nor_render_memo() -> None:
    session = ConsoleSession(
        FakeStore("cmdr-0001", "commander", "commander"), None, role="commander"
    )  # type: ignore[arg-type]
    session.assume_command()
    app = ConsoleApp(session)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, CommanderScreen)
        footer = screen.query_one(ConsoleFooter)
        widgets = len(list(screen.walk_children()))
        for _ in range(CYCLES):
            await pilot.press("n", "enter", "enter")  # the annotation dialog: a screen
            assert isinstance(app.screen, AnnotationDialog)
            await pilot.press("escape")
            await pilot.pause()
            assert app.screen is screen
            # the memo that kept closed widgets' caches is emptied when a dialog closes
            assert StylesCache.get_inner_outer.cache_info().currsize < 64
            await pilot.press("question_mark")  # the help and a question: panels, reused
            assert screen.query_one(HelpPanel).is_open
            await pilot.press("escape", "r")
            assert screen.query_one(PromptPanel).is_open
            await pilot.press("escape")
            await pilot.pause()
            assert len(list(screen.walk_children())) == widgets  # nothing mounted, ever
        await pilot.pause(0.2)
        keys = len(footer.children)
        watchers = getattr(footer, "__watchers", {}).get("compact", [])
        # one composition's keys, and at most the one before (closing): never one per dialog
        assert len(watchers) <= 2 * keys + 2, (len(watchers), keys)
