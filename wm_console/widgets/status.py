"""`StatusLine`: one line at the bottom of a role screen: what the console waits for (a point
to pick on the map), the robot's acks, the result of the last action. Each message may be
tagged with what it is about, so the screen can replace it when it stops being true (an alert
"started" that was cleared since). A new message repaints the line only (never a layout of the
screen); the same message again does nothing."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

KINDS = ("prompt", "ok", "warning", "error")  # their classes: ``-prompt``...; "info" has none


class StatusLine(Static):
    """A one-line message with a severity (``-prompt``, ``-ok``, ``-warning``, ``-error``)."""

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.message = ""
        self.kind = "info"
        self.about = ""  # what the message is about ("alert", "pick", "command"...), or ""

    def say(self, message: str, kind: str = "info", about: str = "") -> None:
        """Show `message`; `about` tags it, so the screen can replace it once it is stale."""
        self.about = about
        if (message, kind) == (self.message, self.kind):
            return
        self.message = message
        self.kind = kind
        for name in KINDS:
            self.set_class(kind == name, f"-{name}")
        # one line whatever it says (app.tcss): a repaint of the line, no layout of the screen
        self.update(Text(message, no_wrap=True, overflow="ellipsis"), layout=False)
