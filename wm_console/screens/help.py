"""`HelpScreen`: every key of the role's screen and of the map, in one table."""

from __future__ import annotations

from collections.abc import Sequence

from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical, VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

from wm_console.screens.common import KeyRelay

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


class HelpScreen(KeyRelay, ModalScreen[None]):
    """The keys, one per line: the key, then what it does (wrapped to the box's width, so a
    long line is read whole at 80 columns too); the list scrolls (arrows, PgUp / PgDn)."""

    BINDINGS: list[BindingType] = [
        Binding("escape,q,question_mark,f1", "dismiss", "Close", priority=True),
    ]

    def __init__(self, title: str, keys: Sequence[tuple[str, str]]) -> None:
        super().__init__()
        self.title_text = title
        self.keys = list(keys)

    def compose(self) -> ComposeResult:
        with Vertical(id="help-box", classes="dialog"):
            yield Static(Text(self.title_text, style="bold"), classes="dialog-title")
            with VerticalScroll(id="help-table"):
                yield Static(key_table([*self.keys, *MAP_KEYS]), id="help-keys")
            yield Static("Esc closes", classes="dialog-hint")

    def on_mount(self) -> None:
        self.query_one("#help-table", VerticalScroll).focus()

    def action_dismiss(self, result: None = None) -> None:  # type: ignore[override]
        self.dismiss(None)


def key_table(keys: Sequence[tuple[str, str]]) -> Table:
    """Two columns: the key (bold, never wrapped) and what it does (wrapped)."""
    table = Table.grid(padding=(0, 2), expand=True)
    table.add_column(no_wrap=True)
    table.add_column(ratio=1)
    for key, what in keys:
        table.add_row(Text(key, style="bold"), what)
    return table
