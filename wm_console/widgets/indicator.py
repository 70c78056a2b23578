"""`OperationIndicator`: red while the operation is stopped, green while it runs, with who
started or stopped it and who holds command (the writers of those records, as the session
names them: `OperationView.summary`); docked on every screen of the console."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

from wm_console.services import OperationView


class OperationIndicator(Static):
    """The operation state as a coloured badge (``-running`` / ``-stopped`` classes)."""

    def __init__(self, *, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.operation = OperationView()
        self.shown: Text | None = None  # the text shown
        self.add_class("-stopped")

    def on_mount(self) -> None:
        self.show(self.operation)

    def show(self, operation: OperationView) -> None:
        """Show `operation`; the same text again does nothing (no repaint, no layout)."""
        self.operation = operation
        self.set_class(operation.running, "-running")
        self.set_class(not operation.running, "-stopped")
        label = " ● OPERATION RUNNING " if operation.running else " ■ OPERATION STOPPED "
        text = Text(label, style="bold")
        text.append(f" {operation.summary} ")
        shown, self.shown = self.shown, text
        if shown is not None and shown.markup == text.markup:
            return
        # as wide as its text (app.tcss): only a longer or shorter text needs a layout
        self.update(text, layout=shown is None or shown.cell_len != text.cell_len)
