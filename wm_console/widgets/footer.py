"""`ConsoleFooter`: Textual's `Footer` without its leak on every screen change.

`Footer` recomposes its keys whenever the screen's bindings change (a dialog opened or closed,
the focus moved). Each `FooterKey` it composes is data-bound to the footer's ``compact``
reactive, which leaves a ``(key, callback)`` watcher on the footer; Textual prunes those only
when ``compact`` changes, which never happens here (Textualize/textual#6666). A console that
opens a dialog every few seconds grew by about 130 kB a cycle, some 90 MB an hour. This
footer drops the watchers of the keys its last composition left behind before it composes
again.
"""

from __future__ import annotations

from typing import Any

from textual.widgets import Footer

_WATCHERS = "__watchers"  # where `textual.reactive._watch` keeps an object's watchers


class ConsoleFooter(Footer):
    async def recompose(self) -> None:
        self.drop_dead_watchers()
        await super().recompose()

    def drop_dead_watchers(self) -> None:
        """Forget the watchers of widgets that have left the DOM."""
        watchers: dict[str, list[tuple[Any, Any]]] = getattr(self, _WATCHERS, {})
        for entries in watchers.values():
            entries[:] = [
                (node, callback)
                for node, callback in entries
                if not (getattr(node, "_closing", False) or getattr(node, "_closed", False))
            ]
