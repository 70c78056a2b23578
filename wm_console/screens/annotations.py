"""`AnnotationDialog`: how a cell or a region picked on the map is annotated: its label
(hazard, blocked or text) and a text (needed for a text label, a note for the others).

It opens at once, on the key that ends the pick, and what is typed while it opens lands in
its text field (`TypeAhead`); up and down (or Tab) change the label at any time, Enter answers
in the order of the keys (the field handles it after the characters typed before it), Esc
(a priority key) cancels at once; the keys typed after either go to the screen beneath
(`KeyRelay`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from rich.text import Text
from textual import events
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Static

from wm_console.screens.common import KeyRelay, TypeAhead
from wm_console.screens.prompts import PromptInput
from wm_console.widgets.tables import LABEL_STYLES

LABELS = ("hazard", "blocked", "text")


@dataclass(frozen=True, slots=True)
class AnnotationInput:
    """What the dialog answers: the label chosen and the text typed (stripped)."""

    label: str
    text: str


class LabelChoice(Static):
    """The three labels on one line, the chosen one marked; a click chooses one."""

    def __init__(self, label: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.label = label

    def choose(self, label: str) -> None:
        self.label = label
        self.update(self._line())

    def on_mount(self) -> None:
        self.update(self._line())

    def _line(self) -> Text:
        line = Text(no_wrap=True)
        for label in LABELS:
            if label == self.label:
                line.append(f"▸{label} ", style=LABEL_STYLES[label])
            else:
                line.append(f" {label} ", style="dim")
            line.append(" ")
        return line

    def on_click(self, event: events.Click) -> None:
        offset = event.get_content_offset(self)
        if offset is None:
            return
        start = 0
        for label in LABELS:
            end = start + len(label) + 2
            if start <= offset.x < end:
                screen = self.screen
                if isinstance(screen, AnnotationDialog):
                    screen.choose(label)
                return
            start = end + 1


class AnnotationDialog(KeyRelay, TypeAhead, ModalScreen[AnnotationInput | None]):
    """Label and text of an annotation of `where` (e.g. "region 12..20 x 40..44")."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "cancel", "Cancel", priority=True),
        Binding("up,shift+tab", "cycle(-1)", "Label", show=False, priority=True),
        Binding("down,tab", "cycle(1)", "Label", show=False, priority=True),
    ]
    TYPE_AHEAD = "#annotation-text"

    def __init__(self, where: str, label: str = "hazard") -> None:
        super().__init__()
        self.where = where
        self.label = label if label in LABELS else LABELS[0]

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog prompt", id="annotation-box"):
            yield Static(Text("Annotate the map", style="bold"), classes="dialog-title")
            yield Static(self.where, classes="dialog-detail")
            yield LabelChoice(self.label, id="annotation-label")
            yield PromptInput(
                placeholder="text (needed for a text label; a note otherwise)",
                id="annotation-text",
            )
            yield Static("↑↓ label   Enter: OK   Esc: cancel", classes="dialog-hint")

    def on_mount(self) -> None:
        self.focus_type_ahead()

    def choose(self, label: str) -> None:
        self.label = label
        self.query_one(LabelChoice).choose(label)

    def action_cycle(self, step: int) -> None:
        self.choose(LABELS[(LABELS.index(self.label) + step) % len(LABELS)])

    def type_ahead_enter(self, field: Input) -> None:
        self.answer(field.value)

    def answer(self, text: str) -> None:
        if self.app.screen is not self:
            return  # answered already
        text = text.strip()
        if self.label == "text" and not text:
            self.notify("a text label needs a text (Esc cancels)", severity="warning")
            return
        self.dismiss(AnnotationInput(self.label, text))

    def action_cancel(self) -> None:
        self.dismiss(None)
