"""Images to terminal text: owns fitting a PIL image into a character box and its two renderings,
half blocks in true colour and a plain-ASCII greyscale fallback.

Half blocks: each character is one pixel wide and two pixels tall, drawn as ``▀`` with the upper
pixel as foreground and the lower pixel as background (a last odd pixel row gets no background).
Terminal characters are about twice as tall as wide, so such pixels are square: the image is
resized with its aspect ratio kept to fit ``width`` x ``2*height`` pixels (upscaled too unless
``upscale=False``). Transparent images are composited over ``background`` first. Runs of equal
colour pairs share one span or segment. Output is rich `Text` lines or rich `Segment` lines
(for a widget's ``render_line``). No Textual here; numpy is imported when an image is first
drawn.

ASCII: the image, fitted the same way, is sampled one grey value per character (its height
halved to keep the aspect) and mapped onto a brightness ramp (space = dark).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

from PIL import Image
from rich.color import Color, ColorType
from rich.color_triplet import ColorTriplet
from rich.segment import Segment
from rich.style import Style
from rich.text import Span, Text

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

__all__ = [
    "ASCII_RAMP",
    "HALF_BLOCK",
    "ascii_lines",
    "fit_size",
    "half_block_cells",
    "half_block_lines",
    "half_block_segments",
    "prepare",
]

HALF_BLOCK: Final = "▀"
ASCII_RAMP: Final = " .:-=+*#%@"
"""Dark to bright, for a dark terminal background."""

RGB = tuple[int, int, int]
_NO_COLOUR: Final = -1


def fit_size(
    image_w: int, image_h: int, width: int, height: int, *, upscale: bool = True
) -> tuple[int, int]:
    """The pixel size ``(w, h)`` of an ``image_w`` x ``image_h`` image fitted, aspect kept, into
    ``width`` x ``height`` characters of 1 x 2 pixels: ``w <= width``, ``h <= 2*height``.
    ``(0, 0)`` when the box or the image is empty; otherwise at least 1 x 1."""
    if width <= 0 or height <= 0 or image_w <= 0 or image_h <= 0:
        return 0, 0
    scale = min(width / image_w, 2 * height / image_h)
    if not upscale:
        scale = min(scale, 1.0)
    w = min(width, max(1, round(image_w * scale)))
    h = min(2 * height, max(1, round(image_h * scale)))
    return w, h


def prepare(image: Image.Image, background: RGB = (0, 0, 0)) -> Image.Image:
    """The image in RGB, transparent parts composited over ``background``."""
    has_alpha = "A" in image.getbands() or "transparency" in image.info
    if has_alpha:
        rgba = image.convert("RGBA")
        base = Image.new("RGBA", rgba.size, (*background, 255))
        return Image.alpha_composite(base, rgba).convert("RGB")
    return image if image.mode == "RGB" else image.convert("RGB")


def _fitted(
    image: Image.Image,
    size: tuple[int, int],
    resample: Image.Resampling,
    background: RGB,
) -> Image.Image:
    rgb = prepare(image, background)
    return rgb if rgb.size == size else rgb.resize(size, resample)


@dataclass(frozen=True, slots=True)
class _Run:
    start: int
    end: int
    upper: int
    lower: int


def _packed(pixels: npt.NDArray[np.uint8]) -> npt.NDArray[np.int64]:
    import numpy as np

    p = pixels.astype(np.int64)
    return (p[..., 0] << 16) | (p[..., 1] << 8) | p[..., 2]


def _runs(image: Image.Image) -> list[list[_Run]]:
    """Per character row, runs of equal (upper, lower) packed colours."""
    import numpy as np

    px = np.asarray(image, dtype=np.uint8)
    h, w = px.shape[:2]
    rows = (h + 1) // 2
    upper = _packed(px[0::2])
    lower = np.full((rows, w), _NO_COLOUR, dtype=np.int64)
    lower[: h // 2] = _packed(px[1::2])
    key = (upper << 25) | (lower & ((1 << 25) - 1))
    out: list[list[_Run]] = []
    for r in range(rows):
        k = key[r]
        starts = [0, *(np.flatnonzero(k[1:] != k[:-1]) + 1).tolist()]
        ends = [*starts[1:], w]
        up, lo = upper[r], lower[r]
        out.append([_Run(s, e, int(up[s]), int(lo[s])) for s, e in zip(starts, ends, strict=True)])
    return out


def _color(packed: int) -> Color:
    """A truecolor `Color` from ``0xRRGGBB`` (what ``Color.from_rgb`` makes, built cheaper)."""
    return Color(
        f"#{packed:06x}",
        ColorType.TRUECOLOR,
        triplet=ColorTriplet((packed >> 16) & 255, (packed >> 8) & 255, packed & 255),
    )


def _style(upper: int, lower: int, cache: dict[tuple[int, int], Style]) -> Style:
    style = cache.get((upper, lower))
    if style is None:
        bg = None if lower == _NO_COLOUR else _color(lower)
        style = cache[(upper, lower)] = Style.from_color(_color(upper), bg)
    return style


def _half_block_runs(
    image: Image.Image,
    width: int,
    height: int,
    upscale: bool,
    resample: Image.Resampling,
    background: RGB,
) -> tuple[int, list[list[_Run]]]:
    size = fit_size(image.width, image.height, width, height, upscale=upscale)
    if size == (0, 0):
        return 0, []
    return size[0], _runs(_fitted(image, size, resample, background))


def half_block_lines(
    image: Image.Image,
    width: int,
    height: int,
    *,
    upscale: bool = True,
    resample: Image.Resampling = Image.Resampling.BILINEAR,
    background: RGB = (0, 0, 0),
) -> list[Text]:
    """The image as at most ``height`` rich `Text` lines of at most ``width`` ``▀`` characters
    (fitted with the aspect kept; not padded to the box)."""
    w, runs = _half_block_runs(image, width, height, upscale, resample, background)
    cache: dict[tuple[int, int], Style] = {}
    return [
        Text(
            HALF_BLOCK * w,
            spans=[Span(r.start, r.end, _style(r.upper, r.lower, cache)) for r in row],
            no_wrap=True,
            end="",
        )
        for row in runs
    ]


def half_block_segments(
    image: Image.Image,
    width: int,
    height: int,
    *,
    upscale: bool = True,
    resample: Image.Resampling = Image.Resampling.BILINEAR,
    background: RGB = (0, 0, 0),
) -> list[list[Segment]]:
    """Like `half_block_lines`, as one list of rich `Segment` per line (one per colour run)."""
    _, runs = _half_block_runs(image, width, height, upscale, resample, background)
    cache: dict[tuple[int, int], Style] = {}
    return [
        [Segment(HALF_BLOCK * (r.end - r.start), _style(r.upper, r.lower, cache)) for r in row]
        for row in runs
    ]


def half_block_cells(
    image: Image.Image,
    width: int,
    height: int,
    *,
    upscale: bool = True,
    resample: Image.Resampling = Image.Resampling.BOX,
    background: RGB = (0, 0, 0),
) -> tuple[tuple[Style, ...], ...]:
    """Like `half_block_lines`, as the style of each ``▀`` (one tuple per line): for drawing
    the image over something else, one character at a time (a map's thumbnails). Shrinking
    averages boxes of pixels by default."""
    _, runs = _half_block_runs(image, width, height, upscale, resample, background)
    cache: dict[tuple[int, int], Style] = {}
    return tuple(
        tuple(
            style for r in row for style in (_style(r.upper, r.lower, cache),) * (r.end - r.start)
        )
        for row in runs
    )


def ascii_lines(
    image: Image.Image,
    width: int,
    height: int,
    *,
    ramp: str = ASCII_RAMP,
    invert: bool = False,
    upscale: bool = True,
    background: RGB = (0, 0, 0),
) -> list[str]:
    """The image in greyscale as at most ``height`` lines of at most ``width`` characters of
    ``ramp`` (dark to bright; ``invert`` for a light terminal), aspect kept."""
    if not ramp:
        raise ValueError("ramp must not be empty")
    w, h = fit_size(image.width, image.height, width, height, upscale=upscale)
    if w == 0:
        return []
    rows = max(1, round(h / 2))
    grey = prepare(image, background).convert("L")
    if grey.size != (w, rows):
        shrink = w <= grey.width and rows <= grey.height
        grey = grey.resize((w, rows), Image.Resampling.BOX if shrink else Image.Resampling.BILINEAR)
    import numpy as np

    values = np.asarray(grey, dtype=np.uint16)
    if invert:
        values = 255 - values
    index = values * (len(ramp) - 1) // 255
    table = np.array(list(ramp))
    return ["".join(row) for row in table[index].tolist()]
