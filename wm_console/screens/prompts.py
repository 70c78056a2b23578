"""`PromptInput`: the one-line field of a dialog screen (the annotation dialog), answering it on
Enter in the order of the keys.

The role screens' one-line questions (alert reason, POI label, heading) are not screens: they
are asked in `wm_console.widgets.prompt.PromptPanel`."""

from __future__ import annotations

from textual import events
from textual.widgets import Input

from wm_console.screens.common import relay_if_closed


class PromptInput(Input):
    """A dialog's one-line field: Enter answers the dialog (its ``answer(value)``) from the
    field's own key queue (in order with the characters before it); keys reaching it once the
    dialog closed are relayed."""

    async def _on_key(self, event: events.Key) -> None:
        if relay_if_closed(self, event):
            return
        if event.key == "enter":
            event.stop()
            event.prevent_default()  # not Input's binding, run later by the app
            answer = getattr(self.screen, "answer", None)
            if callable(answer):
                answer(self.value)
