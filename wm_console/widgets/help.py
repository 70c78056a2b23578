"""`HelpPanel`: every key of the role's screen and of the map, in one table, over the screen.

A panel, not a screen of its own, for the reasons of `wm_console.widgets.prompt`: opening and
closing it repaints only the part of the terminal it covers. While it is open it is modal (the
screen's keys are off, the focus stays in its list); Esc, q, ? or F1 close it, in the order of
the keys (one typed right after goes to the screen)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rich.table import Table
from rich.text import Text
from textual import events
from textual.app import ComposeResult
from textual.containers import VerticalScroll
from textual.geometry import Size
from textual.strip import Strip
from textual.widget import Widget
from textual.widgets import Static

from wm_console.widgets.panel import OverPanel

MAP_KEYS: tuple[tuple[str, str], ...] = (
    ("arrows / h j k l", "move the map cursor"),
    ("Enter / click", "pick the point under the cursor"),
    ("shift+arrows / H J K L", "pan the map"),
    ("+ / -", "zoom in / out"),
    ("b", "braille / ASCII map"),
    ("f", "follow the next robot"),
    ("0", "fit the whole map"),
    ("Tab", "next panel"),
    ("ctrl+p", "command palette (every action)"),
    ("ctrl+q", "quit"),
)
CLOSE_KEYS = frozenset({"escape", "q", "question_mark", "f1"})


class HelpPanel(OverPanel):
    """Hidden until `open`. The keys, one per line: the key, then what it does (wrapped to the
    box's width, so a long line is read whole at 80 columns too); the list scrolls (arrows,
    PgUp / PgDn)."""

    def __init__(self) -> None:
        super().__init__(id="help-box", classes="dialog")
        self._shown: tuple[str, tuple[tuple[str, str], ...]] | None = None

    def compose(self) -> ComposeResult:
        yield Static(classes="dialog-title", id="help-title")
        with VerticalScroll(id="help-table"):
            yield KeyLines(id="help-keys")
        yield Static("Esc closes", classes="dialog-hint")

    @property
    def keys(self) -> tuple[tuple[str, str], ...]:
        """The role's keys shown (the map's follow them)."""
        return () if self._shown is None else self._shown[1]

    def open(self, title: str, keys: Sequence[tuple[str, str]]) -> None:
        shown = (title, tuple(keys))
        if shown != self._shown:  # (a role's keys do not change: built once)
            self._shown = shown
            self.query_one("#help-title", Static).update(Text(title, style="bold"))
            self.query_one(KeyLines).show(key_table([*keys, *MAP_KEYS]))
        self.focus_target().scroll_home(animate=False)
        self.show_and_focus()

    def focus_target(self) -> VerticalScroll:
        return self.query_one("#help-table", VerticalScroll)

    def close(self) -> None:
        self.hide_and_give_focus_back()

    def on_key(self, event: events.Key) -> None:
        if not self.is_open:  # typed after the key that closed it: the screen's
            event.stop()
            event.prevent_default()
            self.app.post_message(events.Key(event.key, event.character))
        elif event.key in CLOSE_KEYS:
            event.stop()
            event.prevent_default()
            self.close()


class KeyLines(Widget):
    """The key table, laid out once per width and kept as lines (laying out a rich `Table`
    is what made opening the help slow)."""

    DEFAULT_CSS = "KeyLines { height: auto; }"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._table: Table | None = None
        self._lines: list[Strip] = []
        self._width = -1  # the width `_lines` were laid out for

    def show(self, table: Table) -> None:
        self._table, self._width = table, -1
        self.refresh(layout=True)

    def lines(self, width: int) -> list[Strip]:
        if width != self._width:
            self._width = width
            self._lines = []
            if self._table is not None and width > 0:
                options = self.app.console.options.update_width(width)
                rendered = self.app.console.render_lines(self._table, options, pad=True)
                self._lines = [Strip(line, width) for line in rendered]
        return self._lines

    def get_content_height(self, container: Size, viewport: Size, width: int) -> int:
        return len(self.lines(width))

    def render_line(self, y: int) -> Strip:
        width = self.size.width
        lines = self.lines(width)
        line = lines[y] if 0 <= y < len(lines) else Strip.blank(width)
        return line.apply_style(self.rich_style)


def key_table(keys: Sequence[tuple[str, str]]) -> Table:
    """Two columns: the key (bold, never wrapped) and what it does (wrapped)."""
    table = Table.grid(padding=(0, 2), expand=True)
    table.add_column(no_wrap=True)
    table.add_column(ratio=1)
    for key, what in keys:
        table.add_row(Text(key, style="bold"), what)
    return table
