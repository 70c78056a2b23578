"""One-line prompts: the alert reason, a POI's label, a robot's initial heading.

What is typed while one opens lands in its field (`TypeAhead`). Enter answers in the order of
the keys (the field handles it itself, after the characters typed before it: none typed after
it joins the answer), Esc (a priority key) at once; the keys typed after either go to the
screen beneath (`KeyRelay`)."""

from __future__ import annotations

from rich.text import Text
from textual import events
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Static

from wm_console.screens.common import KeyRelay, TypeAhead, relay_if_closed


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


class TextPrompt(KeyRelay, TypeAhead, ModalScreen[str | None]):
    """Ask for one line; Enter gives it, Esc gives None."""

    BINDINGS: list[BindingType] = [Binding("escape", "cancel", "Cancel", priority=True)]
    TYPE_AHEAD = "#prompt-input"
    TITLE_TEXT = "Enter a value"
    PLACEHOLDER = ""
    ALLOW_EMPTY = False

    def __init__(self, detail: str = "", value: str = "") -> None:
        super().__init__()
        self.detail = detail
        self.value = value

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog prompt"):
            yield Static(Text(self.TITLE_TEXT, style="bold"), classes="dialog-title")
            if self.detail:
                yield Static(self.detail, classes="dialog-detail")
            yield PromptInput(value=self.value, placeholder=self.PLACEHOLDER, id="prompt-input")
            yield Static("Enter: OK   Esc: cancel", classes="dialog-hint")

    def on_mount(self) -> None:
        self.focus_type_ahead()

    def type_ahead_enter(self, field: Input) -> None:
        self.answer(field.value)

    def answer(self, text: str) -> None:
        if self.app.screen is not self:
            return  # answered already
        value = text.strip()
        if not value and not self.ALLOW_EMPTY:
            self.notify("please type something (Esc cancels)", severity="warning")
            return
        self.dismiss(value)

    def action_cancel(self) -> None:
        self.dismiss(None)


class AlertReasonDialog(TextPrompt):
    TITLE_TEXT = "Start alert: what is wrong?"
    PLACEHOLDER = "e.g. lost sight of the robot"


class PoiLabelDialog(TextPrompt):
    TITLE_TEXT = "Designate POI: label"
    PLACEHOLDER = "e.g. door, stairs (may be empty)"
    ALLOW_EMPTY = True


class HeadingDialog(TextPrompt):
    TITLE_TEXT = "Initial pose: robot heading in degrees (0 = east, 90 = north)"
    PLACEHOLDER = "0"
    ALLOW_EMPTY = True
