"""`OperationIndicator`: red while the operation is stopped, green while it runs, with who
holds command; docked on every screen of the console."""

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
        holder = operation.command_holder_name
        if holder:
            mine = " (you)" if operation.holds_command else ""
            text.append(f" command: {holder}{mine} ")
        else:
            text.append(" command: nobody ")
        self.update(text)
