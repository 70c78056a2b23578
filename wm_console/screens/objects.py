"""`ObjectEditor` (an object of interest: image, title, notes, hazard checkbox, Store/Save) and
`ConflictView` (an object's concurrent versions side by side with their authors: keep one, or
merge them). Both hand what the person chose to the role screen's callback, which calls the
session; they stay open when it refuses (the callback has said why).

The object each was opened with carries the context of that read: the callback saves over
exactly what the screen showed. The conflict view also says, while it is open, when a version
arrives that it does not show (it will stay after the resolution)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from PIL import Image
from rich.text import Text
from textual import events, on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.widgets import Button, Checkbox, Input, Label, Static, TextArea

from wm_console.screens.common import (
    ConsoleScreen,
    ImageLoader,
    KeyRelay,
    TypeAhead,
    app_session,
)
from wm_console.services import ObjectsChanged, SnapshotView, StoredObject
from wm_console.widgets.events import WorldChanged
from wm_console.widgets.footer import ConsoleFooter
from wm_console.widgets.image import ImageView
from wm_console.widgets.indicator import OperationIndicator
from wm_console.widgets.tables import clock

COMPACT_BELOW = 32  # lines: a shorter terminal gets the conflict view's compact layout


@dataclass(frozen=True, slots=True)
class ObjectEdit:
    """What the editor's form holds."""

    title: str
    notes: str
    hazard: bool


class ObjectEditor(KeyRelay, TypeAhead, ImageLoader, ConsoleScreen[None]):
    """Create (``obj`` None: from ``shot``) or edit an object of interest.

    ``on_save(edit)`` returns True when done (the editor closes). It opens with the focus on
    the title, for a new object as for an existing one (Enter there goes on to the notes);
    the image is `image`, or read with `load_image` once the editor is shown."""

    BINDINGS: list[BindingType] = [
        Binding("escape", "close", "Back", priority=True),  # closes before the next key
        Binding("ctrl+s", "save", "Store/Save"),
    ]
    TYPE_AHEAD = "#title"

    def __init__(
        self, obj: StoredObject | None, shot: SnapshotView | None, image: Image.Image | None,
        on_save: Callable[[ObjectEdit], bool], *, title: str = "", image_problem: str = "",
        load_image: Callable[[], bytes | None] | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.obj = obj
        self.shot = shot
        self.image = image
        self.image_problem = image_problem  # why `image` is None, if it is held
        self.load_image = load_image
        self.on_save = on_save
        self.default_title = title

    @property
    def creating(self) -> bool:
        return self.obj is None

    def compose(self) -> ComposeResult:
        obj = self.obj
        yield OperationIndicator(id="operation")
        with Horizontal(id="editor-body"):
            yield ImageView(
                self.image, placeholder=self.image_problem or "no image held", id="editor-image"
            )
            with VerticalScroll(id="editor-form"):
                heading = "New object of interest" if obj is None else "Object of interest"
                yield Static(Text(heading, style="bold"), classes="form-title")
                if obj is not None:
                    about = f"edited by {obj.edited_by_text} at {clock(obj.edited_ms)} UTC"
                    if obj.conflict:
                        about += f"\n⚠ {len(obj.versions)} concurrent versions: Save opens them"
                    yield Static(about, id="editor-about")
                elif self.shot is not None:
                    s = self.shot
                    yield Static(
                        f"from {s.taken_by_text}'s snapshot at ({s.pose.x:.1f}, {s.pose.y:.1f})"
                    )
                yield Label("Title")
                yield Input(
                    obj.title if obj is not None else self.default_title,
                    placeholder="what is it?", id="title",
                )  # fmt: skip
                yield Label("Notes")
                yield TextArea(obj.notes if obj is not None else "", id="notes")
                yield Checkbox("Hazard", obj.hazard if obj is not None else False, id="hazard")
                yield Button("Store" if obj is None else "Save", variant="primary", id="save")
        yield ConsoleFooter()

    def on_mount(self) -> None:
        super().on_mount()
        self.focus_type_ahead()
        self.start_image_load()

    def edit(self) -> ObjectEdit:
        return ObjectEdit(
            title=self.query_one("#title", Input).value,
            notes=self.query_one("#notes", TextArea).text,
            hazard=self.query_one("#hazard", Checkbox).value,
        )

    @on(Button.Pressed, "#save")
    def pressed_save(self, event: Button.Pressed) -> None:
        event.stop()
        self.action_save()

    @on(Input.Submitted, "#title")
    def title_submitted(self, event: Input.Submitted) -> None:
        event.stop()
        self.set_focus(self.query_one("#notes", TextArea))  # now, not after keys typed since

    def action_save(self) -> None:
        if self.on_save(self.edit()):
            self.dismiss(None)

    def action_close(self) -> None:
        self.dismiss(None)


def merged_fields(obj: StoredObject) -> dict[str, Any]:
    """A first merge of the versions: the winner's title, every distinct note, hazard if any
    version says so (the safe side)."""
    live = [v for v in obj.versions if not v.deleted and not v.error]
    notes: list[str] = []
    for v in live:
        if v.notes.strip() and v.notes.strip() not in notes:
            notes.append(v.notes.strip())
    return {
        "title": obj.title or next((v.title for v in live if v.title), ""),
        "notes": "\n".join(notes),
        "hazard": any(v.hazard for v in live) or obj.hazard,
    }


class ConflictView(KeyRelay, ConsoleScreen[None]):
    """Both (all) versions of an object with their authors; keep one or save a merge.

    ``on_resolve(choose_dot, merge_fields)`` (exactly one is not None) returns True when done.
    """

    BINDINGS: list[BindingType] = [
        Binding("escape", "close", "Back", priority=True),  # closes before the next key
        Binding("1", "keep(0)", "Keep 1"),
        Binding("2", "keep(1)", "Keep 2"),
        Binding("ctrl+s", "merge", "Save merge"),
    ]

    def __init__(
        self, obj: StoredObject,
        on_resolve: Callable[[str | None, Mapping[str, Any] | None], bool],
    ) -> None:  # fmt: skip
        super().__init__()
        self.obj = obj
        self.on_resolve = on_resolve

    def compose(self) -> ComposeResult:
        obj = self.obj
        yield OperationIndicator(id="operation")
        with VerticalScroll(id="conflict-body"):
            yield Static(
                Text(
                    f"“{obj.title}” was edited concurrently: {len(obj.versions)} versions."
                    " Keep one, or merge them below. Nothing is lost until you choose.",
                    style="bold yellow",
                ),
                id="conflict-title",
            )
            arrived = Static(id="conflict-arrived")
            arrived.display = False  # until a version arrives that this view does not show
            yield arrived
            with Horizontal(id="versions"):
                for i, v in enumerate(obj.versions):
                    with Vertical(classes="version"):
                        head = Text(f"{i + 1}. by {v.author_text}", style="bold")
                        head.append(f" at {clock(v.edited_ms)}", style="dim")
                        yield Static(head)
                        if v.deleted:
                            yield Static(Text("deleted", style="bold red"))
                        elif v.error:
                            yield Static(Text(f"unreadable: {v.error}", style="red"))
                        else:
                            hazard = (
                                Text("HAZARD", style="bold white on red")
                                if v.hazard
                                else "no hazard"
                            )
                            yield Static(Text.assemble(Text(v.title, style="bold"), "  ", hazard))
                            yield Static(v.notes or "(no notes)", classes="version-notes")
                        yield Button(f"Keep {i + 1}", id=f"keep-{i}", classes="keep")
            merge = merged_fields(obj)
            yield Label("Merged title")
            yield Input(merge["title"], id="merge-title")
            yield Label("Merged notes")
            yield TextArea(merge["notes"], id="merge-notes")
            with Horizontal(id="merge-row"):
                yield Checkbox("Hazard", merge["hazard"], id="merge-hazard")
                yield Button("Save merge", variant="primary", id="merge")
        yield ConsoleFooter()

    def on_mount(self) -> None:
        super().on_mount()
        self.fit_height(self.app.size.height)

    def on_resize(self, event: events.Resize) -> None:
        self.fit_height(event.size.height)

    def fit_height(self, lines: int) -> None:
        """On a short terminal the fields and buttons lose their borders (Textual's compact
        style): every version, field and button fits in 24 lines."""
        compact = lines < COMPACT_BELOW
        for widget in self.query("Input, TextArea, Button, Checkbox"):
            widget.compact = compact  # type: ignore[attr-defined]

    def on_world_changed(self, message: WorldChanged) -> None:
        notice = message.notice
        if isinstance(notice, ObjectsChanged) and self.obj.object_id in notice.objects:
            session = app_session(self)
            if session is not None:
                self.arrived(session.object(self.obj.object_id))

    def arrived(self, now: StoredObject | None) -> None:
        """Say which versions are held now that this view does not show (they stay)."""
        shown = {v.dot for v in self.obj.versions}
        new = [v for v in now.versions if v.dot not in shown] if now is not None else []
        line = self.query_one("#conflict-arrived", Static)
        line.display = bool(new)
        if not new:
            return
        who = ", ".join(dict.fromkeys(v.author_text for v in new))
        line.update(
            Text(
                f"⚠ {who} changed it after this view opened: that version is not shown here"
                " and stays after you choose (Esc, then c, shows every version).",
                style="bold red",
            )
        )

    def action_keep(self, index: int) -> None:
        versions = self.obj.versions
        if 0 <= index < len(versions) and self.on_resolve(versions[index].dot, None):
            self.dismiss(None)

    def action_merge(self) -> None:
        fields = {
            "title": self.query_one("#merge-title", Input).value,
            "notes": self.query_one("#merge-notes", TextArea).text,
            "hazard": self.query_one("#merge-hazard", Checkbox).value,
        }
        if self.on_resolve(None, fields):
            self.dismiss(None)

    @on(Button.Pressed, ".keep")
    def pressed_keep(self, event: Button.Pressed) -> None:
        event.stop()
        assert event.button.id is not None
        self.action_keep(int(event.button.id.removeprefix("keep-")))

    @on(Button.Pressed, "#merge")
    def pressed_merge(self, event: Button.Pressed) -> None:
        event.stop()
        self.action_merge()

    def action_close(self) -> None:
        self.dismiss(None)
