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
        self.add_class("-stopped")

    def on_mount(self) -> None:
        self.show(self.operation)

    def show(self, operation: OperationView) -> None:
        self.operation = operation
        self.set_class(operation.running, "-running")
        self.set_class(not operation.running, "-stopped")
        label = " ● OPERATION RUNNING " if operation.running else " ■ OPERATION STOPPED "
        text = Text(label, style="bold")
        text.append(f" {operation.summary} ")
        self.update(text)
