"""Occupancy grid to terminal text: owns the map viewport, its pan/zoom helpers, the mapping
between terminal character cells and grid cells / world points, and the braille and ASCII
renderings of an occupancy grid.

The grid is an int8 array indexed ``[gy, gx]``: -1 unknown, 0..100 occupancy (percent), row 0 the
lowest y (world y grows upward, as in `wmds.services.grid`). It is drawn north up: screen row 0
shows the highest ``gy`` of the view.

Geometry. A `Viewport` is ``width`` x ``height`` characters around a centre cell, at a `zoom` of
``zoom`` x ``zoom`` grid cells per dot. In braille mode a character holds 2 x 4 dots, so it covers
``2*zoom`` x ``4*zoom`` cells; in ASCII mode a character is one dot wide and two dots tall
(``zoom`` x ``2*zoom`` cells), which keeps world squares square on a terminal whose characters
are about twice as tall as wide. The view's window of cells is aligned to multiples of ``zoom`` so
that down-sampled blocks do not change shape while panning. Cells outside the grid are unknown.

Down-sampling is max pooling: since unknown (-1) is below every known value, the maximum of a
block is occupied (>= threshold) when any cell is occupied and known when any cell is known.

Rendering returns a `MapRender` (plain lines plus one `CellKind` per character); `map_lines`
styles it as rich `Text` lines. Overlays (markers, cursor, highlights) live in
`wm_console.rendering.overlay`. Nothing here imports Textual. numpy is imported when a grid is
first rendered, not with this module: a console's first screen shows no map (issue 14).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum, StrEnum
from functools import cache
from typing import TYPE_CHECKING, Final, Protocol

from rich.text import Span, Text

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    Grid = npt.NDArray[np.int8]

__all__ = [
    "ASCII_GLYPHS",
    "BRAILLE_BASE",
    "DEFAULT_THRESHOLD",
    "ZOOM_MAX",
    "CellKind",
    "GridGeometry",
    "MapMode",
    "MapRender",
    "MapStyles",
    "Viewport",
    "cell_to_char",
    "cell_to_char_unclamped",
    "cell_to_world",
    "centered_on",
    "char_block",
    "char_to_cell",
    "char_to_world",
    "ensure_visible",
    "fit_viewport",
    "map_lines",
    "pan",
    "pool_max",
    "render_grid",
    "run_spans",
    "unknown_lines",
    "world_to_cell",
    "world_to_char",
    "zoom_in",
    "zoom_out",
]

BRAILLE_BASE: Final = 0x2800
DEFAULT_THRESHOLD: Final = 65
"""A cell is drawn occupied when its occupancy (percent) is at least this."""
ZOOM_MAX: Final = 64
UNKNOWN: Final = -1

# Bit of each braille dot, indexed [dot row 0..3 (top to bottom), dot column 0..1].
_BRAILLE_BITS: Final = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))


class MapMode(StrEnum):
    """How the grid is drawn: braille (2 x 4 dots per character) or one ASCII glyph each."""

    BRAILLE = "braille"
    ASCII = "ascii"


class CellKind(IntEnum):
    """What a character of the map shows (drives its style)."""

    UNKNOWN = 0
    """Every cell under the character is unknown (or outside the grid)."""
    FREE = 1
    """Some cell is known and none is occupied."""
    OCCUPIED = 2
    """Some cell is occupied."""


ASCII_GLYPHS: Final[dict[CellKind, str]] = {
    CellKind.UNKNOWN: " ",
    CellKind.FREE: ".",
    CellKind.OCCUPIED: "#",
}


class GridGeometry(Protocol):
    """Where a grid lies in the world (`wmds.services.grid.GridMeta` is one)."""

    @property
    def resolution(self) -> float: ...  # metres per cell

    @property
    def origin_x(self) -> float: ...  # world x of the outer corner of cell (0, 0)

    @property
    def origin_y(self) -> float: ...


@dataclass(frozen=True, slots=True)
class Viewport:
    """A ``width`` x ``height`` character view of a grid, centred on cell
    ``(center_gx, center_gy)``."""

    center_gx: int
    center_gy: int
    width: int
    height: int
    zoom: int = 1
    mode: MapMode = MapMode.BRAILLE

    def __post_init__(self) -> None:
        if self.width < 0 or self.height < 0:
            raise ValueError(f"viewport size must be >= 0, got {self.width}x{self.height}")
        if not 1 <= self.zoom <= ZOOM_MAX:
            raise ValueError(f"zoom must be in 1..{ZOOM_MAX}, got {self.zoom}")

    @property
    def dots_x(self) -> int:
        """Dots per character across."""
        return 2 if self.mode is MapMode.BRAILLE else 1

    @property
    def dots_y(self) -> int:
        """Dots per character down."""
        return 4 if self.mode is MapMode.BRAILLE else 2

    @property
    def cell_w(self) -> int:
        """Grid cells per character across."""
        return self.dots_x * self.zoom

    @property
    def cell_h(self) -> int:
        """Grid cells per character down."""
        return self.dots_y * self.zoom

    @property
    def span_x(self) -> int:
        """Grid cells across the whole view."""
        return self.width * self.cell_w

    @property
    def span_y(self) -> int:
        """Grid cells down the whole view."""
        return self.height * self.cell_h

    @property
    def x0(self) -> int:
        """The lowest ``gx`` in view (the left edge), a multiple of ``zoom``."""
        return _align(self.center_gx - self.span_x // 2, self.zoom)

    @property
    def y0(self) -> int:
        """The lowest ``gy`` in view (the bottom edge), a multiple of ``zoom``."""
        return _align(self.center_gy - self.span_y // 2, self.zoom)

    def contains_char(self, col: int, row: int) -> bool:
        return 0 <= col < self.width and 0 <= row < self.height


def _align(value: int, step: int) -> int:
    return (value // step) * step


# --- coordinates ---------------------------------------------------------------------------


def cell_to_char(vp: Viewport, gx: int, gy: int) -> tuple[int, int] | None:
    """The character ``(col, row)`` showing cell ``(gx, gy)``, or None when it is out of view."""
    col = (gx - vp.x0) // vp.cell_w
    row = vp.height - 1 - (gy - vp.y0) // vp.cell_h
    return (col, row) if vp.contains_char(col, row) else None


def cell_to_char_unclamped(vp: Viewport, gx: int, gy: int) -> tuple[int, int]:
    """Like `cell_to_char` but also for cells out of view (columns/rows may be < 0 or too big)."""
    return (gx - vp.x0) // vp.cell_w, vp.height - 1 - (gy - vp.y0) // vp.cell_h


def char_block(vp: Viewport, col: int, row: int) -> tuple[int, int, int, int]:
    """The cells under character ``(col, row)``: ``(gx0, gy0, gx1, gy1)``, inclusive."""
    gx0 = vp.x0 + col * vp.cell_w
    gy0 = vp.y0 + (vp.height - 1 - row) * vp.cell_h
    return gx0, gy0, gx0 + vp.cell_w - 1, gy0 + vp.cell_h - 1


def char_to_cell(vp: Viewport, col: int, row: int) -> tuple[int, int]:
    """The cell at the middle of character ``(col, row)`` (what a click or the cursor picks)."""
    gx0, gy0, _, _ = char_block(vp, col, row)
    return gx0 + vp.cell_w // 2, gy0 + vp.cell_h // 2


def world_to_cell(geometry: GridGeometry, x: float, y: float) -> tuple[int, int]:
    """The cell ``(gx, gy)`` holding world point ``(x, y)``; it may lie outside the grid."""
    res = geometry.resolution
    return math.floor((x - geometry.origin_x) / res), math.floor((y - geometry.origin_y) / res)


def cell_to_world(geometry: GridGeometry, gx: float, gy: float) -> tuple[float, float]:
    """The world position of the centre of cell ``(gx, gy)``."""
    res = geometry.resolution
    return geometry.origin_x + (gx + 0.5) * res, geometry.origin_y + (gy + 0.5) * res


def world_to_char(
    vp: Viewport, geometry: GridGeometry, x: float, y: float
) -> tuple[int, int] | None:
    """The character showing world point ``(x, y)``, or None when it is out of view."""
    return cell_to_char(vp, *world_to_cell(geometry, x, y))


def char_to_world(vp: Viewport, geometry: GridGeometry, col: int, row: int) -> tuple[float, float]:
    """The world point at the middle of the cells under character ``(col, row)``."""
    gx0, gy0, _, _ = char_block(vp, col, row)
    return cell_to_world(geometry, gx0 + (vp.cell_w - 1) / 2, gy0 + (vp.cell_h - 1) / 2)


# --- pan and zoom ----------------------------------------------------------------------------


def pan(vp: Viewport, dcol: int, drow: int) -> Viewport:
    """Move the view by characters: ``dcol`` > 0 east (right), ``drow`` > 0 south (down)."""
    return replace(
        vp, center_gx=vp.center_gx + dcol * vp.cell_w, center_gy=vp.center_gy - drow * vp.cell_h
    )


def centered_on(vp: Viewport, gx: int, gy: int) -> Viewport:
    """The same view centred on cell ``(gx, gy)`` (follow-a-robot)."""
    return replace(vp, center_gx=gx, center_gy=gy)


def ensure_visible(vp: Viewport, gx: int, gy: int, margin: int = 2) -> Viewport:
    """Pan the least whole characters so cell ``(gx, gy)`` is at least ``margin`` characters
    inside the edges (the margin shrinks on views too small for it); unchanged if it already is."""
    col, row = cell_to_char_unclamped(vp, gx, gy)
    mx = min(margin, max(0, (vp.width - 1) // 2))
    my = min(margin, max(0, (vp.height - 1) // 2))
    dcol = min(0, col - mx) + max(0, col - (vp.width - 1 - mx))
    drow = min(0, row - my) + max(0, row - (vp.height - 1 - my))
    return vp if dcol == 0 and drow == 0 else pan(vp, dcol, drow)


def zoom_in(vp: Viewport) -> Viewport:
    """Halve the cells per dot (not below 1), keeping the centre."""
    return replace(vp, zoom=max(1, vp.zoom // 2))


def zoom_out(vp: Viewport) -> Viewport:
    """Double the cells per dot (not above `ZOOM_MAX`), keeping the centre."""
    return replace(vp, zoom=min(ZOOM_MAX, vp.zoom * 2))


def fit_viewport(
    grid_shape: tuple[int, int], width: int, height: int, mode: MapMode = MapMode.BRAILLE
) -> Viewport:
    """The view of ``width`` x ``height`` characters showing the whole grid (``(rows, cols)``)
    at the smallest zoom that fits, centred on the grid."""
    rows, cols = grid_shape
    vp = Viewport(cols // 2, rows // 2, width, height, 1, mode)
    if width == 0 or height == 0:
        return vp
    while vp.zoom < ZOOM_MAX and not _covers(vp, rows, cols):
        vp = replace(vp, zoom=vp.zoom + 1)
    return vp


def _covers(vp: Viewport, rows: int, cols: int) -> bool:
    return vp.x0 <= 0 and vp.y0 <= 0 and vp.x0 + vp.span_x >= cols and vp.y0 + vp.span_y >= rows


# --- rendering -------------------------------------------------------------------------------


def _window(grid: Grid, gx0: int, gy0: int, cols: int, rows: int) -> Grid:
    """Cells ``[gy0, gy0+rows) x [gx0, gx0+cols)`` of the grid, unknown where outside it."""
    import numpy as np

    h, w = grid.shape
    if gx0 >= 0 and gy0 >= 0 and gx0 + cols <= w and gy0 + rows <= h:
        return grid[gy0 : gy0 + rows, gx0 : gx0 + cols]
    out = np.full((rows, cols), UNKNOWN, dtype=np.int8)
    sx0, sy0 = max(gx0, 0), max(gy0, 0)
    sx1, sy1 = min(gx0 + cols, w), min(gy0 + rows, h)
    if sx0 < sx1 and sy0 < sy1:
        out[sy0 - gy0 : sy1 - gy0, sx0 - gx0 : sx1 - gx0] = grid[sy0:sy1, sx0:sx1]
    return out


def pool_max(cells: npt.NDArray[np.int8], fy: int, fx: int | None = None) -> npt.NDArray[np.int8]:
    """Max pooling of ``fy`` x ``fx`` blocks (``fx`` defaults to ``fy``); the sides must be
    multiples of the block. Strided maxima: much faster than ``reshape(...).max`` for int8."""
    import numpy as np

    fx = fy if fx is None else fx
    out = cells[0::fy]
    for i in range(1, fy):
        out = np.maximum(out, cells[i::fy])
    res = out[:, 0::fx]
    for j in range(1, fx):
        res = np.maximum(res, out[:, j::fx])
    return res


def _view_dots(grid: Grid, vp: Viewport) -> npt.NDArray[np.int8]:
    """One value per dot of the view, row 0 the top (north) row: the max of its cells."""
    import numpy as np

    if grid.ndim != 2:
        raise ValueError(f"grid must be 2-D, got shape {grid.shape}")
    z = vp.zoom
    h, w = grid.shape
    x0, y0 = vp.x0, vp.y0
    dots = np.full((vp.span_y // z, vp.span_x // z), UNKNOWN, dtype=np.int8)
    # Dots that meet the grid: x0 is a multiple of z, so is max(x0, 0); the far end rounds up.
    j0, i0 = (max(x0, 0) - x0) // z, (max(y0, 0) - y0) // z
    j1 = min(dots.shape[1], -(-(w - x0) // z))
    i1 = min(dots.shape[0], -(-(h - y0) // z))
    if j0 < j1 and i0 < i1:
        cells = _window(grid, x0 + j0 * z, y0 + i0 * z, (j1 - j0) * z, (i1 - i0) * z)
        dots[i0:i1, j0:j1] = pool_max(cells, z)
    return dots[::-1]


@dataclass(frozen=True, slots=True)
class MapRender:
    """A rendered map: ``lines[row]`` has ``width`` characters, ``kinds[row, col]`` a `CellKind`."""

    lines: tuple[str, ...]
    kinds: npt.NDArray[np.uint8] = field(repr=False)

    @property
    def width(self) -> int:
        return int(self.kinds.shape[1])

    @property
    def height(self) -> int:
        return int(self.kinds.shape[0])


def _decode_rows(codes: npt.NDArray[np.uint32]) -> tuple[str, ...]:
    """Rows of code points to strings (one decode for the whole block)."""
    import numpy as np

    rows, cols = codes.shape
    if rows == 0 or cols == 0:
        return ("",) * rows
    text = np.ascontiguousarray(codes, dtype="<u4").tobytes().decode("utf-32-le")
    return tuple(text[r * cols : (r + 1) * cols] for r in range(rows))


@cache
def _ascii_table() -> npt.NDArray[np.uint32]:
    import numpy as np

    return np.array(
        [ord(ASCII_GLYPHS[k]) for k in (CellKind.UNKNOWN, CellKind.FREE, CellKind.OCCUPIED)],
        np.uint32,
    )


def render_grid(grid: Grid, vp: Viewport, threshold: int = DEFAULT_THRESHOLD) -> MapRender:
    """Render the view of ``grid`` (braille or ASCII as ``vp.mode`` says).

    Braille: a dot is set when the max of its cells is >= ``threshold``. ASCII: ``#`` when a cell
    under the character is occupied, ``.`` when some are known and none occupied, space when all
    are unknown. A character's `CellKind` is computed the same way in both modes.
    """
    import numpy as np

    if vp.width == 0 or vp.height == 0:
        return MapRender(("",) * vp.height, np.zeros((vp.height, vp.width), np.uint8))
    dots = _view_dots(grid, vp)  # (height*dots_y, width*dots_x)
    block = pool_max(dots, vp.dots_y, vp.dots_x)
    kinds = (block >= 0).view(np.uint8) + (block >= threshold).view(np.uint8)
    if vp.mode is MapMode.BRAILLE:
        occ = (dots >= threshold).view(np.uint8)
        bits = np.zeros(kinds.shape, np.uint32)
        for r in range(4):
            for c in range(2):
                bits |= occ[r::4, c::2].astype(np.uint32) * np.uint32(_BRAILLE_BITS[r][c])
        codes = bits + np.uint32(BRAILLE_BASE)
    else:
        codes = _ascii_table()[kinds]
    return MapRender(_decode_rows(codes), kinds)


def unknown_lines(vp: Viewport) -> tuple[str, ...]:
    """The lines `render_grid` draws for a view of unknown cells only (all of the view: no
    numpy needed). Their `CellKind` is `CellKind.UNKNOWN` throughout."""
    blank = chr(BRAILLE_BASE) if vp.mode is MapMode.BRAILLE else ASCII_GLYPHS[CellKind.UNKNOWN]
    return (blank * vp.width,) * vp.height


@dataclass(frozen=True, slots=True)
class MapStyles:
    """rich style strings of the map and its overlays (empty string: terminal default)."""

    unknown: str = ""
    free: str = "on #1c2630"
    occupied: str = "bold #e8e8e8"
    commander: str = "bold #ffd75f"
    operator: str = "bold #5fd7ff"
    analyst: str = "bold #d787ff"
    person: str = "bold #ffffff"
    tak: str = "bold #000000 on #5fafff"  # TAK users: a tile of their own
    mapper: str = "bold #87ff5f"
    surveyor: str = "bold #5fffd7"
    robot: str = "bold #87ff87"
    heading: str = "#87ff87"
    poi: str = "bold #ffaf00"
    proposal: str = "bold #ffaf00 on #3a3a3a"  # a POI proposed on TAK (not one yet)
    snapshot: str = "bold #87afff"
    object: str = "bold #ff87d7"
    hazard: str = "bold #ffffff on #d70000"
    annotation: str = "on #5f5f00"
    cursor: str = "reverse"
    off_view: str = "dim"
    """Added to the style of a marker pinned to the edge because it is out of view."""

    def for_kind(self, kind: CellKind) -> str:
        return (self.unknown, self.free, self.occupied)[kind]


def run_spans(kinds: npt.NDArray[np.uint8], styles: Sequence[str]) -> list[list[Span]]:
    """Per row, spans of the runs of equal value in ``kinds`` styled ``styles[value]``; runs
    whose style is empty are left out. Run boundaries are found for all rows at once."""
    import numpy as np

    rows, cols = kinds.shape
    spans: list[list[Span]] = [[] for _ in range(rows)]
    if rows == 0 or cols == 0:
        return spans
    change = np.ones((rows, cols), dtype=bool)
    np.not_equal(kinds[:, 1:], kinds[:, :-1], out=change[:, 1:])
    rr, cc = np.nonzero(change)
    ends = np.full(cc.shape, cols, dtype=cc.dtype)
    same_row = rr[1:] == rr[:-1]
    ends[:-1][same_row] = cc[1:][same_row]
    values = kinds[rr, cc]
    keep = np.array([bool(s) for s in styles], dtype=bool)[values]
    for r, start, end, v in zip(
        rr[keep].tolist(),
        cc[keep].tolist(),
        ends[keep].tolist(),
        values[keep].tolist(),
        strict=True,
    ):
        spans[r].append(Span(start, end, styles[v]))
    return spans


def map_lines(render: MapRender, styles: MapStyles | None = None) -> list[Text]:
    """The map as rich `Text` lines, styled by `CellKind` (no overlays)."""
    st = styles or MapStyles()
    spans = run_spans(render.kinds, (st.unknown, st.free, st.occupied))
    return [
        Text(line, spans=row_spans, no_wrap=True, end="")
        for line, row_spans in zip(render.lines, spans, strict=True)
    ]
