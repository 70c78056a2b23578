"""`SnapshotViewer`: one snapshot as large as the terminal allows (half blocks), with where and
when it was taken; the commander marks it as an object of interest from here (``m``)."""

from __future__ import annotations

from collections.abc import Callable

from PIL import Image
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.widgets import Static

from wm_console.screens.common import ConsoleScreen, ImageLoader, KeyRelay
from wm_console.services import SnapshotView
from wm_console.widgets.footer import ConsoleFooter
from wm_console.widgets.image import ImageView
from wm_console.widgets.indicator import OperationIndicator
from wm_console.widgets.tables import clock


class SnapshotViewer(KeyRelay, ImageLoader, ConsoleScreen[str | None]):
    """Dismissed with ``"mark"`` when the person asks to mark it as an object of interest;
    `on_mark`, if given, is called right then (it opens the editor before the next key is
    read). The image is `image`, or read with `load_image` once the viewer is shown."""

    BINDINGS: list[BindingType] = [
        Binding("escape,q", "close", "Back", priority=True),  # closes before the next key
        Binding("m", "mark", "Mark as object of interest", priority=True),  # opens the editor
    ]
    image_placeholder = "the image is not held here"

    def __init__(
        self, shot: SnapshotView, image: Image.Image | None, *, poi_label: str = "",
        can_mark: bool = True, image_problem: str = "",
        load_image: Callable[[], bytes | None] | None = None,
        on_mark: Callable[[], None] | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.shot = shot
        self.on_mark = on_mark
        self.image = image
        self.load_image = load_image
        self.image_problem = image_problem  # why `image` is None, if it is held
        self.poi_label = poi_label
        self.can_mark = can_mark

    def compose(self) -> ComposeResult:
        yield OperationIndicator(id="operation")
        placeholder = self.image_problem or "the image is not held here"
        yield ImageView(self.image, placeholder=placeholder, id="snapshot-image")
        s = self.shot
        info = Text()
        info.append("Snapshot ", style="bold")
        info.append(
            f"by {s.taken_by_text} at {clock(s.taken_ms)} UTC, ({s.pose.x:.1f}, {s.pose.y:.1f})"
        )
        if self.poi_label:
            info.append(f", {self.poi_label}")
        info.append(f", {s.width}x{s.height}")
        yield Static(info, id="snapshot-info")
        yield ConsoleFooter()

    def on_mount(self) -> None:
        super().on_mount()
        self.start_image_load()

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "mark" and not self.can_mark:
            return None
        return True

    def action_close(self) -> None:
        self.dismiss(None)

    def action_mark(self) -> None:
        self.dismiss("mark")
        if self.on_mark is not None:
            self.on_mark()
