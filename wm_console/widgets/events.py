"""`WorldChanged`: a `ConsoleSession` change notice as a Textual message.

The app's change worker posts one to every screen of the stack for each notice of
`ConsoleSession.changes()`; for high-rate kinds (positions, robots, map tiles, the nodes and
their sync state) a newer pending message supersedes the one not yet handled (`can_replace`)
and carries the merged notice, so a busy screen handles one.
"""

from __future__ import annotations

from textual.message import Message

from wm_console.services import (
    MapChanged,
    NodesChanged,
    Notice,
    PositionsChanged,
    RobotsChanged,
)

COALESCED: tuple[type[Notice], ...] = (MapChanged, NodesChanged, PositionsChanged, RobotsChanged)


class WorldChanged(Message, bubble=False):
    """Something the console shows changed in the world model."""

    def __init__(self, notice: Notice) -> None:
        super().__init__()
        self.notice = notice

    def can_replace(self, message: Message) -> bool:
        """Textual asks the message being handled whether the next pending `message` may
        supersede it: yes for a high-rate kind of the same notice, which then carries both."""
        if (
            isinstance(message, WorldChanged)
            and type(message.notice) is type(self.notice)
            and isinstance(self.notice, COALESCED)
        ):
            message.notice = self.notice.merge(message.notice)
            return True
        return False
