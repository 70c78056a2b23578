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
    """Also composes its keys again only when what it shows changed (Textual's recomposes them
    whenever the focus moves), and keeps them while the focus is in a modal panel (a question
    asked over the screen: its keys are the panel's)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._shown: tuple[object, ...] | None = None  # what the last composition showed

    async def recompose(self) -> None:
        if not self.is_attached or self.in_modal_panel():
            return
        shown = self.keys_shown()
        if shown == self._shown:
            return
        self._shown = shown
        self.drop_dead_watchers()
        await super().recompose()

    def in_modal_panel(self) -> bool:
        screen = self.screen
        focused = screen.focused
        if focused is None:
            return False
        return any(node.is_modal for node in focused.ancestors_with_self if node is not screen)

    def keys_shown(self) -> tuple[object, ...]:
        palette = self.app.COMMAND_PALETTE_BINDING
        return tuple(
            (key, binding.description, binding.action, enabled, tooltip)
            for key, (_, binding, enabled, tooltip) in self.screen.active_bindings.items()
            if binding.show or key == palette
        )

    def drop_dead_watchers(self) -> None:
        """Forget the watchers of widgets that have left the DOM."""
        watchers: dict[str, list[tuple[Any, Any]]] = getattr(self, _WATCHERS, {})
        for entries in watchers.values():
            entries[:] = [
                (node, callback)
                for node, callback in entries
                if not (getattr(node, "_closing", False) or getattr(node, "_closed", False))
            ]
