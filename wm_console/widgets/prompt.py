"""`PromptPanel`: the one-line questions (the alert reason, a POI's label, a robot's heading)
asked in a panel over the role's screen, not on a screen of their own.

A screen of its own cost Textual a layout and a repaint of the whole terminal twice (when it
opened, and when the screen beneath resumed) and a new set of widgets every time: 100-350 ms
under load, and memory that added up over hours. The panel is composed once, hidden; `ask`
fills it in, shows it and focuses its field in one call, so the next key read goes to the field.

While it is open the panel is modal: the screen's own keys are off (the role screen's
``check_action`` asks `is_open`) and the focus stays in it. Every key reaches the field in
the order typed: Enter answers with what was typed before it, Esc cancels and drops what was
typed before it, and the keys typed after either are handed back to the app, for the screen.
A question asked while another is open replaces it (the first is answered with None).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from rich.text import Text
from textual import events
from textual.app import ComposeResult
from textual.widgets import Input, Static

from wm_console.widgets.panel import OverPanel


@dataclass(frozen=True)
class Prompt:
    """What a question says: `kind` names it (tests, the e2e driver), `title` heads the panel."""

    kind: str
    title: str
    placeholder: str = ""
    allow_empty: bool = False


ALERT_REASON = Prompt("alert-reason", "Start alert: what is wrong?", "e.g. lost sight of the robot")
POI_LABEL = Prompt(
    "poi-label", "Designate POI: label", "e.g. door, stairs (may be empty)", allow_empty=True
)
HEADING = Prompt(
    "heading",
    "Initial pose: robot heading in degrees (0 = east, 90 = north)",
    "0",
    allow_empty=True,
)

Answer = Callable[[str | None], None]


class PromptField(Input):
    """The panel's field: Enter and Esc are handled in its own key queue, in order with the
    characters typed before them; a key reaching it once the panel closed goes back to the app."""

    async def _on_key(self, event: events.Key) -> None:
        panel = self.parent
        if not isinstance(panel, PromptPanel) or not panel.is_open:
            event.stop()
            event.prevent_default()
            self.app.post_message(events.Key(event.key, event.character))
            return
        if event.key in ("enter", "escape"):
            event.stop()
            event.prevent_default()
            if event.key == "enter":
                panel.answer(self.value)
            else:
                panel.cancel()
            return
        await super()._on_key(event)


class PromptPanel(OverPanel):
    """Hidden until `ask`; answers through the callback given to `ask`."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(classes="dialog prompt", **kwargs)
        self.prompt: Prompt | None = None  # the question open, None when closed
        self._answer: Answer | None = None

    def compose(self) -> ComposeResult:
        yield Static(classes="dialog-title", id="prompt-title")
        yield Static(classes="dialog-detail", id="prompt-detail")
        yield PromptField(id="prompt-input")
        yield Static("Enter: OK   Esc: cancel", classes="dialog-hint")

    @property
    def is_open(self) -> bool:
        return self.prompt is not None

    @property
    def field(self) -> PromptField:
        return self.query_one(PromptField)

    def focus_target(self) -> PromptField:
        return self.field

    def ask(self, prompt: Prompt, answer: Answer, detail: str = "", value: str = "") -> None:
        """Show `prompt` (with a line of `detail` and a default `value`) and focus its field;
        `answer` gets what is typed (stripped), or None on Esc."""
        if self._answer is not None:
            self._close(None)
        self.prompt, self._answer = prompt, answer
        self.query_one("#prompt-title", Static).update(Text(prompt.title, style="bold"))
        detail_line = self.query_one("#prompt-detail", Static)
        detail_line.update(detail)
        detail_line.display = bool(detail)
        field = self.field
        field.placeholder = prompt.placeholder
        field.value = value
        field.cursor_position = len(value)
        field.select_on_focus = bool(value)  # a default is replaced by what is typed
        self.show_and_focus()

    def answer(self, text: str) -> None:
        if self.prompt is None:
            return
        value = text.strip()
        if not value and not self.prompt.allow_empty:
            self.notify("please type something (Esc cancels)", severity="warning")
            return
        self._close(value)

    def cancel(self) -> None:
        self._close(None)

    def _close(self, value: str | None) -> None:
        answer = self._answer
        self.prompt = self._answer = None
        self.hide_and_give_focus_back()
        if answer is not None:
            answer(value)
