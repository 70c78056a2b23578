"""`HelpScreen`: every key of the role's screen and of the map, in one table."""

from __future__ import annotations

from collections.abc import Sequence

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import DataTable, Static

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
            yield DataTable(id="help-table", cursor_type="row", show_header=False)
            yield Static("Esc closes", classes="dialog-hint")

    def on_mount(self) -> None:
        table = self.query_one(DataTable)
        table.add_columns("Key", "Action")
        for key, what in [*self.keys, *MAP_KEYS]:
            table.add_row(Text(key, style="bold"), what)
        table.focus()

    def action_dismiss(self, result: None = None) -> None:  # type: ignore[override]
        self.dismiss(None)
