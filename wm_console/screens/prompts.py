"""One-line prompts: the alert reason, a POI's label, a robot's initial heading."""

from __future__ import annotations

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Static


class TextPrompt(ModalScreen[str | None]):
    """Ask for one line; Enter gives it, Esc gives None."""

    BINDINGS: list[BindingType] = [Binding("escape", "cancel", "Cancel")]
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
            yield Input(value=self.value, placeholder=self.PLACEHOLDER, id="prompt-input")
            yield Static("Enter: OK   Esc: cancel", classes="dialog-hint")

    def on_mount(self) -> None:
        self.query_one(Input).focus()

    @on(Input.Submitted)
    def submitted(self, event: Input.Submitted) -> None:
        event.stop()
        value = event.value.strip()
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
