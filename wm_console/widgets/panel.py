"""`OverPanel`: a panel shown over its role screen in place of a dialog screen (a question, the
help): hidden until opened, modal while open (Textual stops the screen's and the app's
bindings at it), holding the focus until it closes, then giving it back.

The widget that had the focus keeps looking focused meanwhile (class `HELD`), so that neither
it nor the screen is repainted for the focus moving into the panel and back."""

from __future__ import annotations

from typing import Any

from textual.containers import Vertical
from textual.widget import Widget

HELD = "-focus-held"  # the class of the widget whose focus a panel holds


class OverPanel(Vertical):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._return_focus: Widget | None = None
        self.display = False

    @property
    def is_open(self) -> bool:
        return self.display

    @property
    def is_modal(self) -> bool:  # Textual: the screen's and app's bindings stop here
        return self.is_open

    def focus_target(self) -> Widget:
        """The widget of the panel that has the focus while it is open."""
        raise NotImplementedError

    def show_and_focus(self) -> None:
        self.display = True
        target = self.focus_target()
        screen = self.screen
        focused = screen.focused
        self._return_focus = None if focused is None or focused is target else focused
        if self._return_focus is not None:
            self._return_focus.add_class(HELD)
        screen.set_focus(target)

    def hide_and_give_focus_back(self) -> None:
        back, self._return_focus = self._return_focus, None
        self.display = False
        screen = self.screen
        if back is not None and back.is_attached and back.focusable:
            screen.set_focus(back)
        else:
            screen.set_focus(None)
        if back is not None:  # once it has its focus back (the event queued before this)
            back.call_later(back.remove_class, HELD)

    def keep_focus(self, widget: Widget) -> None:
        """The focus moved to `widget` (a click, Tab): while open, it comes back here."""
        if self.is_open and self not in widget.ancestors_with_self:
            self.screen.set_focus(self.focus_target())
