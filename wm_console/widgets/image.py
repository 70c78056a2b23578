"""`ImageView`: a picture drawn with half blocks (true colour), as large as its box allows."""

from __future__ import annotations

import io

from PIL import Image
from rich.text import Text
from textual.widget import Widget

from wm_console.rendering.image import half_block_lines


def decode_jpeg(data: bytes | None) -> Image.Image | None:
    """The image in `data` (None if there is none or it cannot be read)."""
    if not data:
        return None
    try:
        with Image.open(io.BytesIO(data)) as image:
            image.load()
            return image.convert("RGB")
    except (OSError, ValueError):
        return None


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

    def set_image(self, image: Image.Image | None) -> None:
        self.image = image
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
