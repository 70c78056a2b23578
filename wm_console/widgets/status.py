"""`StatusLine`: one line at the bottom of a role screen: what the console waits for (a point
to pick on the map), the robot's acks, the result of the last action."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static


class StatusLine(Static):
    """A one-line message with a severity (``-prompt``, ``-ok``, ``-warning``, ``-error``)."""

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.message = ""

    def say(self, message: str, kind: str = "info") -> None:
        self.message = message
        for name in ("-prompt", "-ok", "-warning", "-error"):
            self.remove_class(name)
        if kind != "info":
            self.add_class(f"-{kind}")
        self.update(Text(message, no_wrap=True, overflow="ellipsis"))
