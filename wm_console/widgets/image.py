"""`ImageView`: a picture drawn with half blocks (true colour), as large as its box allows."""

from __future__ import annotations

from dataclasses import dataclass

from PIL import Image
from rich.text import Text
from textual.widget import Widget

from wm_console.rendering.image import half_block_lines
from wmds.services.snapshots import ImageTooLarge, SnapshotError, open_jpeg


@dataclass(frozen=True, slots=True)
class Picture:
    """A snapshot's image decoded for display, or why there is none to show."""

    image: Image.Image | None
    problem: str = ""  # e.g. "image too large: 14000x14000 pixels, ..."; "" if fine or absent


def decode_jpeg(data: bytes | None) -> Picture:
    """The image in `data`, never decoding one above the snapshot pixel limit."""
    if not data:
        return Picture(None)
    try:
        return Picture(open_jpeg(data).convert("RGB"))
    except ImageTooLarge as exc:
        return Picture(None, str(exc))
    except (SnapshotError, ValueError):
        return Picture(None, "the image cannot be read (not a JPEG)")


class ImageView(Widget):
    """Shows one image fitted to the widget (aspect kept), or a placeholder text."""

    def __init__(
        self, image: Image.Image | None = None, *, placeholder: str = "no image",
        id: str | None = None, classes: str | None = None,
    ) -> None:  # fmt: skip
        super().__init__(id=id, classes=classes)
        self.image = image
        self.placeholder = placeholder
        self._cache: tuple[tuple[int, int], Text] | None = None

    def set_image(self, image: Image.Image | None, *, placeholder: str | None = None) -> None:
        self.image = image
        if placeholder is not None:
            self.placeholder = placeholder
        self._cache = None
        self.refresh()

    def render(self) -> Text:
        if self.image is None:
            return Text(self.placeholder, style="dim italic")
        size = (self.size.width, self.size.height)
        if self._cache is not None and self._cache[0] == size:
            return self._cache[1]
        lines = half_block_lines(self.image, *size)
        text = Text("\n").join(lines)
        self._cache = (size, text)
        return text
