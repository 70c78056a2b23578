"""Overlays over the rendered map: owns the marker model (people by role, TAK users, robots with
a heading arrow, numbered POIs, POI proposals from TAK, snapshots, objects of interest,
hazards), cell highlights (annotations: a tint, letters, a hatch), snapshot thumbnails, the
map cursor, their glyphs and priorities, and the composition of a `MapRender` with them into
rich `Text` lines (or, cheaper, rows of plain text with their spans: `compose_rows`). Also the
reverse question: which markers are under a character (mouse, cursor).

Markers sit at world points (metres) and are placed through a `GridGeometry`; highlights and the
cursor are in grid cells (as `wmds.services.annotations` stores them). A marker out of view is
skipped, unless it asks to be pinned: then it is drawn at the nearest edge character, dimmed.
When several markers share a character the highest priority wins (people and TAK users >
robots > hazards > POIs and proposals > objects > snapshots > heading arrows > a highlight's
letters and hatch); a highlight's
tint only adds a background; the cursor is drawn last, as a style over whatever is there.

Snapshots are never hidden under another marker (a robot takes its snapshots where it stands,
so its glyph would cover theirs). The rule, applied after every other marker is placed:

- As a glyph: a snapshot whose character holds another marker's glyph or label moves to the
  first free neighbouring character, in the order east, west, north, south, north-east,
  north-west, south-east, south-west (free: no marker, label or heading arrow there, and in
  view); only when all eight are taken does it stay, beneath. Snapshots do not push each
  other: two at one character share one glyph.
- As a thumbnail (`Thumbnail`, given per snapshot key to `compose_map`; the caller decides
  when the zoom leaves room, see `wm_console.rendering.thumbnails`): the image is drawn beside
  the snapshot's character, never on it: to its right, else its left, above, below (each
  centred on it), the first place in view that covers no other marker's glyph, label or arrow,
  preferring one that covers no other snapshot's glyph or image; if every place covers a
  marker, the one covering the fewest, and those markers are drawn over the image (a later
  snapshot's image over an earlier one's where they must overlap). The snapshot's own
  character keeps its glyph, not moved: beneath a marker standing there, beside the image.

`place_snapshots` gives where each snapshot went (for clicks and the cursor: `snapshots_at`).

Every glyph is one terminal cell wide. The Unicode set uses a few East Asian "ambiguous" width
symbols (star, arrows, diamond) that some CJK-locale terminals draw double wide: pass
``unicode=False`` for the pure ASCII set there (and with the ASCII map mode). No Textual here;
numpy only once a map is drawn (as `wm_console.rendering.grid`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Final

from rich.style import Style
from rich.text import Span, Text

from wm_console.rendering.grid import (
    CellKind,
    GridGeometry,
    MapRender,
    MapStyles,
    Viewport,
    cell_to_char,
    cell_to_char_unclamped,
    run_spans,
    world_to_cell,
)

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

__all__ = [
    "ASCII_MARKER_GLYPHS",
    "MARKER_GLYPHS",
    "PRIORITY",
    "Cursor",
    "Highlight",
    "MapRow",
    "Marker",
    "MarkerKind",
    "SnapshotPlace",
    "Thumbnail",
    "compose_map",
    "compose_rows",
    "heading_arrow",
    "map_spans",
    "markers_at",
    "place_marker",
    "place_snapshots",
    "snapshots_at",
]


class MarkerKind(StrEnum):
    """What a marker stands for (chooses its glyph, style and priority)."""

    COMMANDER = "commander"
    OPERATOR = "operator"
    ANALYST = "analyst"
    PERSON = "person"  # a person of another or unknown role
    TAK = "tak"  # a TAK user (an ATAK phone) a gateway brings in
    MAPPER = "mapper"
    SURVEYOR = "surveyor"
    ROBOT = "robot"  # a robot of another or unknown kind
    POI = "poi"
    PROPOSAL = "proposal"  # a POI proposed on TAK, not accepted yet
    SNAPSHOT = "snapshot"
    OBJECT = "object"  # an object of interest
    HAZARD = "hazard"


MARKER_GLYPHS: Final[dict[MarkerKind, str]] = {
    MarkerKind.COMMANDER: "★",
    MarkerKind.OPERATOR: "O",
    MarkerKind.ANALYST: "A",
    MarkerKind.PERSON: "@",
    MarkerKind.TAK: "T",
    MarkerKind.MAPPER: "M",
    MarkerKind.SURVEYOR: "S",
    MarkerKind.ROBOT: "R",
    MarkerKind.POI: "P",  # used only when a POI has no label (its number)
    MarkerKind.PROPOSAL: "?",
    MarkerKind.SNAPSHOT: "◘",
    MarkerKind.OBJECT: "◆",
    MarkerKind.HAZARD: "!",
}
ASCII_MARKER_GLYPHS: Final[dict[MarkerKind, str]] = {
    **MARKER_GLYPHS,
    MarkerKind.COMMANDER: "C",
    MarkerKind.SNAPSHOT: "s",
    MarkerKind.OBJECT: "*",
}

PRIORITY: Final[dict[MarkerKind, int]] = {
    MarkerKind.SNAPSHOT: 2,
    MarkerKind.OBJECT: 3,
    MarkerKind.POI: 4,
    MarkerKind.PROPOSAL: 4,
    MarkerKind.HAZARD: 5,
    MarkerKind.MAPPER: 6,
    MarkerKind.SURVEYOR: 6,
    MarkerKind.ROBOT: 6,
    MarkerKind.COMMANDER: 7,
    MarkerKind.OPERATOR: 7,
    MarkerKind.ANALYST: 7,
    MarkerKind.PERSON: 7,
    MarkerKind.TAK: 7,
}
_ARROW_PRIORITY: Final = 1
_HIGHLIGHT_PRIORITY: Final = 0  # a highlight's letters: beneath every marker and arrow

# Heading sectors counter-clockwise from east: (dcol, drow) on screen, unicode, ascii.
_ARROWS: Final = (
    (1, 0, "→", ">"),
    (1, -1, "↗", "/"),
    (0, -1, "↑", "^"),
    (-1, -1, "↖", "\\"),
    (-1, 0, "←", "<"),
    (-1, 1, "↙", "/"),
    (0, 1, "↓", "v"),
    (1, 1, "↘", "\\"),
)
# Where a snapshot's glyph goes when its character is taken: E, W, N, S, NE, NW, SE, SW.
_NEIGHBOURS: Final = ((1, 0), (-1, 0), (0, -1), (0, 1), (1, -1), (-1, -1), (1, 1), (-1, 1))

CellStyle = str | Style
# One row of the composed map: its characters (printable, one cell each) and their styles.
MapRow = tuple[str, list[Span]]


@dataclass(frozen=True, slots=True)
class Marker:
    """A thing at world point ``(x, y)`` (metres).

    ``label``: a POI's number (drawn instead of the glyph, left to right from its character) or a
    name for `markers_at`; ``heading``: radians counter-clockwise from east (+x), drawn as an arrow
    in the neighbouring character; ``glyph``/``style`` override the defaults of the kind; ``pin``:
    draw at the nearest edge when out of view instead of skipping; ``key``: the caller's id.
    """

    kind: MarkerKind
    x: float
    y: float
    label: str = ""
    heading: float | None = None
    glyph: str | None = None
    style: str | None = None
    pin: bool = False
    key: str = ""


@dataclass(frozen=True, slots=True)
class Highlight:
    """Cells ``gx0..gx1`` x ``gy0..gy1`` (inclusive, any order) shown with a background style.

    ``text``: drawn left to right from the first character of the region's top row, cut to
    the region's width (``text_style``); ``fill``: a character drawn on every character of
    the region that shows no occupied cell (a hatch, ``fill_style``; ``ascii_fill`` instead
    with the ASCII set). Both are beneath every marker and arrow."""

    gx0: int
    gy0: int
    gx1: int
    gy1: int
    style: str | None = None
    text: str = ""
    text_style: str = ""
    fill: str = ""
    fill_style: str = ""
    ascii_fill: str = ""


@dataclass(frozen=True, slots=True)
class Cursor:
    """The map cursor, at cell ``(gx, gy)``."""

    gx: int
    gy: int


@dataclass(frozen=True, slots=True)
class Thumbnail:
    """A small image as half blocks: ``rows[r][c]`` is the style (upper pixel as foreground,
    lower as background) of the ``▀`` at character ``(c, r)`` of the image."""

    rows: tuple[tuple[CellStyle, ...], ...]
    char: str = "▀"

    @property
    def width(self) -> int:
        return len(self.rows[0]) if self.rows else 0

    @property
    def height(self) -> int:
        return len(self.rows)


@dataclass(frozen=True, slots=True)
class SnapshotPlace:
    """Where a snapshot marker is drawn: its glyph at ``(col, row)`` (moved off another
    marker: `moved`), and its thumbnail's box from ``(box_col, box_row)`` when it has one."""

    marker: Marker
    col: int
    row: int
    moved: bool = False
    thumbnail: Thumbnail | None = None
    box_col: int = 0
    box_row: int = 0

    def covers(self, col: int, row: int) -> bool:
        """The glyph or the thumbnail is at character ``(col, row)``."""
        if (col, row) == (self.col, self.row):
            return True
        t = self.thumbnail
        return (
            t is not None
            and self.box_col <= col < self.box_col + t.width
            and self.box_row <= row < self.box_row + t.height
        )


def heading_arrow(heading: float, unicode: bool = True) -> tuple[int, int, str]:
    """``(dcol, drow, glyph)``: the neighbour character (screen offsets, row down) that a
    heading (radians counter-clockwise from east) points to, and its arrow."""
    sector = round(heading / (math.pi / 4)) % 8
    dcol, drow, uni, asc = _ARROWS[sector]
    return dcol, drow, uni if unicode else asc


def _marker_style(marker: Marker, styles: MapStyles) -> str:
    if marker.style is not None:
        return marker.style
    return str(getattr(styles, marker.kind.value))


def _printable(text: str) -> str:
    """`text` with each control character as a space (rows are not scanned for them)."""
    return text if text.isprintable() else "".join(c if c.isprintable() else " " for c in text)


def _marker_text(marker: Marker, unicode: bool) -> str:
    if marker.glyph is not None:
        return _printable(marker.glyph)
    if marker.kind is MarkerKind.POI and marker.label:
        return _printable(marker.label)
    return (MARKER_GLYPHS if unicode else ASCII_MARKER_GLYPHS)[marker.kind]


def place_marker(
    vp: Viewport, geometry: GridGeometry, marker: Marker
) -> tuple[int, int, bool] | None:
    """``(col, row, pinned)`` where the marker is drawn, or None when it is out of view and not
    pinned (or the view is empty, or the position not finite). ``pinned`` is True when clamped
    to the edge."""
    if vp.width == 0 or vp.height == 0 or not (math.isfinite(marker.x) and math.isfinite(marker.y)):
        return None
    gx, gy = world_to_cell(geometry, marker.x, marker.y)
    at = cell_to_char(vp, gx, gy)
    if at is not None:
        return at[0], at[1], False
    if not marker.pin:
        return None
    col, row = cell_to_char_unclamped(vp, gx, gy)
    return min(max(col, 0), vp.width - 1), min(max(row, 0), vp.height - 1), True


def markers_at(
    vp: Viewport, geometry: GridGeometry, markers: Iterable[Marker], col: int, row: int
) -> list[Marker]:
    """The markers whose own character (not label tail or arrow) is ``(col, row)``, highest
    priority first (pinned edge markers included). Snapshots are where they would be without
    the rule that moves them off other markers: `snapshots_at` says where they are drawn."""
    hits = []
    for i, m in enumerate(markers):
        at = place_marker(vp, geometry, m)
        if at is not None and at[:2] == (col, row):
            hits.append((-PRIORITY[m.kind], i, m))
    return [m for _, _, m in sorted(hits, key=lambda h: (h[0], h[1]))]


# (col, row) -> (priority, order, char, style); the best placement wins each character.
_Cells = dict[tuple[int, int], tuple[int, int, str, CellStyle]]


def _put(
    cells: _Cells, vp: Viewport, col: int, row: int, prio: int, order: int, char: str,
    style: CellStyle,
) -> None:  # fmt: skip
    if not (0 <= col < vp.width and 0 <= row < vp.height):
        return
    old = cells.get((col, row))
    if old is None or (prio, order) > old[:2]:
        cells[(col, row)] = (prio, order, char, style)


def _place_others(
    vp: Viewport, geometry: GridGeometry, markers: Sequence[Marker], st: MapStyles,
    unicode: bool,
) -> tuple[_Cells, set[tuple[int, int]], list[tuple[int, Marker, int, int]]]:  # fmt: skip
    """Every marker but the snapshots into cells; the characters they take (glyphs, labels,
    arrows); and the snapshots in view, with their order and character."""
    cells: _Cells = {}
    taken: set[tuple[int, int]] = set()
    snapshots = []
    for order, m in enumerate(markers):
        at = place_marker(vp, geometry, m)
        if at is None:
            continue
        col, row, pinned = at
        if m.kind is MarkerKind.SNAPSHOT and not pinned:
            snapshots.append((order, m, col, row))
            continue
        style = _marker_style(m, st)
        if pinned and st.off_view:
            style = f"{style} {st.off_view}".strip()
        prio = PRIORITY[m.kind]
        for i, char in enumerate(_marker_text(m, unicode)):
            _put(cells, vp, col + i, row, prio, order, char, style)
            taken.add((col + i, row))
        if m.heading is not None and not pinned and math.isfinite(m.heading):
            dcol, drow, arrow = heading_arrow(m.heading, unicode)
            _put(
                cells,
                vp,
                col + dcol,
                row + drow,
                _ARROW_PRIORITY,
                order,
                arrow,
                st.heading or style,
            )
            taken.add((col + dcol, row + drow))
    return cells, taken, snapshots


def _glyph_place(vp: Viewport, col: int, row: int, taken: set[tuple[int, int]]) -> tuple[int, int]:
    if (col, row) not in taken:
        return col, row
    for dcol, drow in _NEIGHBOURS:
        c, r = col + dcol, row + drow
        if vp.contains_char(c, r) and (c, r) not in taken:
            return c, r
    return col, row


def _box_place(
    vp: Viewport, col: int, row: int, thumb: Thumbnail, taken: set[tuple[int, int]],
    boxes: set[tuple[int, int]],
) -> tuple[int, int]:  # fmt: skip
    """The top-left character of a thumbnail's box beside ``(col, row)``."""
    w, h = thumb.width, thumb.height
    candidates = (
        (col + 1, row - (h - 1) // 2),  # right
        (col - w, row - (h - 1) // 2),  # left
        (col - (w - 1) // 2, row - h),  # above
        (col - (w - 1) // 2, row + 1),  # below
    )
    best: tuple[tuple[int, int, int, int], tuple[int, int]] | None = None
    for i, (c0, r0) in enumerate(candidates):
        inside = c0 >= 0 and r0 >= 0 and c0 + w <= vp.width and r0 + h <= vp.height
        chars = [(c, r) for r in range(r0, r0 + h) for c in range(c0, c0 + w)]
        covered = sum(1 for at in chars if at in taken)
        overlap = sum(1 for at in chars if at in boxes)
        score = (covered, 0 if inside else 1, overlap, i)
        if best is None or score < best[0]:
            best = (score, (c0, r0))
        if score[:3] == (0, 0, 0):
            break
    assert best is not None
    return best[1]


def _snapshot_places(
    vp: Viewport, taken: set[tuple[int, int]], snapshots: Sequence[tuple[int, Marker, int, int]],
    thumbnails: Mapping[str, Thumbnail] | None,
) -> list[tuple[int, SnapshotPlace]]:  # fmt: skip
    places = []
    boxes = {(col, row) for _, _, col, row in snapshots}  # images avoid glyphs and images
    for order, m, col, row in snapshots:
        thumb = thumbnails.get(m.key) if thumbnails and m.key else None
        if thumb is not None and thumb.width and thumb.height:  # the image shows beside
            bc, br = _box_place(vp, col, row, thumb, taken, boxes)
            boxes.update(
                (x, y) for y in range(br, br + thumb.height) for x in range(bc, bc + thumb.width)
            )
            places.append((order, SnapshotPlace(m, col, row, False, thumb, bc, br)))
        else:
            c, r = _glyph_place(vp, col, row, taken)
            places.append((order, SnapshotPlace(m, c, r, (c, r) != (col, row))))
    return places


def place_snapshots(
    vp: Viewport,
    geometry: GridGeometry,
    markers: Sequence[Marker],
    thumbnails: Mapping[str, Thumbnail] | None = None,
    unicode: bool = True,
) -> list[SnapshotPlace]:
    """Where each snapshot marker in view is drawn (see the rule in the module's text)."""
    _, taken, snapshots = _place_others(vp, geometry, markers, MapStyles(), unicode)
    return [place for _, place in _snapshot_places(vp, taken, snapshots, thumbnails)]


def snapshots_at(
    vp: Viewport,
    geometry: GridGeometry,
    markers: Sequence[Marker],
    col: int,
    row: int,
    thumbnails: Mapping[str, Thumbnail] | None = None,
    unicode: bool = True,
) -> list[Marker]:
    """The snapshot markers whose glyph or thumbnail is drawn at ``(col, row)``, the one
    drawn on top first."""
    places = place_snapshots(vp, geometry, markers, thumbnails, unicode)
    return [p.marker for p in reversed(places) if p.covers(col, row)]


def _highlight_box(vp: Viewport, h: Highlight) -> tuple[int, int, int, int] | None:
    """The characters ``(c0, r0, c1, r1)`` (inclusive, clipped to the view) of a highlight."""
    c0, r1 = cell_to_char_unclamped(vp, min(h.gx0, h.gx1), min(h.gy0, h.gy1))
    c1, r0 = cell_to_char_unclamped(vp, max(h.gx0, h.gx1), max(h.gy0, h.gy1))
    c0, c1 = max(c0, 0), min(c1, vp.width - 1)
    r0, r1 = max(r0, 0), min(r1, vp.height - 1)
    if c0 > c1 or r0 > r1:
        return None
    return c0, r0, c1, r1


def _highlight_spans(
    vp: Viewport, highlights: Iterable[Highlight], styles: MapStyles, unicode: bool
) -> tuple[list[list[Span]], dict[int, list[tuple[int, int, str, str]]]]:
    """Per row, the tint spans; and per row, the hatch runs ``(c0, c1, char, style)``."""
    spans: list[list[Span]] = [[] for _ in range(vp.height)]
    fills: dict[int, list[tuple[int, int, str, str]]] = {}
    for h in highlights:
        style = h.style if h.style is not None else styles.annotation
        fill = h.fill if unicode or not h.ascii_fill else h.ascii_fill
        if not style and not fill:
            continue
        box = _highlight_box(vp, h)
        if box is None:
            continue
        c0, r0, c1, r1 = box
        for r in range(r0, r1 + 1):
            if style:
                spans[r].append(Span(c0, c1 + 1, style))
            if fill:
                fills.setdefault(r, []).append((c0, c1 + 1, fill, h.fill_style))
    return spans, fills


def _put_letters(cells: _Cells, vp: Viewport, highlights: Sequence[Highlight]) -> None:
    for order, h in enumerate(highlights):
        if not h.text:
            continue
        box = _highlight_box(vp, h)
        if box is None:
            continue
        c0, r0, c1, _ = box
        for i, char in enumerate(_printable(h.text[: c1 - c0 + 1])):
            _put(cells, vp, c0 + i, r0, _HIGHLIGHT_PRIORITY, order, char, h.text_style)


def _hatch(
    line: str, kinds_row: npt.NDArray[np.uint8], runs: Sequence[tuple[int, int, str, str]],
    spans: list[Span],
) -> str:  # fmt: skip
    """`line` with each run's character on its characters that show no occupied cell (its
    style over the whole run: a wall there keeps its glyph, in the hatch's colour)."""
    import numpy as np

    codes = np.frombuffer(line.encode("utf-32-le"), dtype="<u4").copy()
    for c0, c1, char, style in runs:
        segment = codes[c0:c1]
        segment[kinds_row[c0:c1] != CellKind.OCCUPIED] = ord(char)
        if style:
            spans.append(Span(c0, c1, style))
    return codes.tobytes().decode("utf-32-le")


def compose_map(
    render: MapRender,
    vp: Viewport,
    geometry: GridGeometry,
    markers: Sequence[Marker] = (),
    highlights: Sequence[Highlight] = (),
    cursor: Cursor | None = None,
    styles: MapStyles | None = None,
    unicode: bool = True,
    thumbnails: Mapping[str, Thumbnail] | None = None,
) -> list[Text]:
    """The map with its overlays as one rich `Text` per row (``vp.height`` lines of
    ``vp.width`` cells). ``render`` must come from `render_grid` with the same viewport.
    ``thumbnails`` (by snapshot marker key) are drawn beside their snapshots."""
    rows = compose_rows(
        render, vp, geometry, markers, highlights, cursor, styles, unicode, thumbnails
    )
    return [Text(line, spans=spans, no_wrap=True, end="") for line, spans in rows]


def map_spans(render: MapRender, styles: MapStyles | None = None) -> list[list[Span]]:
    """Per row, the spans of the map itself (free and occupied runs) that `compose_rows`
    puts beneath the overlays."""
    st = styles or MapStyles()
    return run_spans(render.kinds, (st.unknown, st.free, st.occupied))


def compose_rows(
    render: MapRender,
    vp: Viewport,
    geometry: GridGeometry,
    markers: Sequence[Marker] = (),
    highlights: Sequence[Highlight] = (),
    cursor: Cursor | None = None,
    styles: MapStyles | None = None,
    unicode: bool = True,
    thumbnails: Mapping[str, Thumbnail] | None = None,
    base_spans: Sequence[Sequence[Span]] | None = None,
) -> list[MapRow]:
    """As `compose_map`, each row as its text and spans (making `Text`s of rows that did not
    change is most of the cost of composing the map: a caller that keeps the rows it drew
    makes them only for the rows that changed). `base_spans`: the map's own spans, as
    `map_spans` gives them for `render` and `styles`, from a caller that keeps them while
    the map and the view stay (only markers moved): not made again."""
    if (render.height, render.width) != (vp.height, vp.width):
        raise ValueError(
            f"render is {render.width}x{render.height}, viewport {vp.width}x{vp.height}"
        )
    st = styles or MapStyles()
    base = map_spans(render, st) if base_spans is None else base_spans
    extra, fills = _highlight_spans(vp, highlights, st, unicode)

    cells, taken, snapshots = _place_others(vp, geometry, markers, st, unicode)
    if snapshots:
        glyph = (MARKER_GLYPHS if unicode else ASCII_MARKER_GLYPHS)[MarkerKind.SNAPSHOT]
        prio = PRIORITY[MarkerKind.SNAPSHOT]
        for order, place in _snapshot_places(vp, taken, snapshots, thumbnails):
            m, thumb = place.marker, place.thumbnail
            if thumb is not None:
                for r, row in enumerate(thumb.rows):
                    for c, style in enumerate(row):
                        col, line = place.box_col + c, place.box_row + r
                        _put(cells, vp, col, line, prio, order, thumb.char, style)
            text = _printable(m.glyph) if m.glyph is not None else glyph
            _put(cells, vp, place.col, place.row, prio, order, text[:1], _marker_style(m, st))
    if any(h.text for h in highlights):
        _put_letters(cells, vp, highlights)

    by_row: dict[int, list[tuple[int, str, CellStyle]]] = {}
    for (col, row), (_, _, char, style) in cells.items():
        by_row.setdefault(row, []).append((col, char, style))

    cursor_at = cell_to_char(vp, cursor.gx, cursor.gy) if cursor is not None else None
    lines: list[MapRow] = []
    for r, line in enumerate(render.lines):
        spans = [*base[r], *extra[r]]
        hatch = fills.get(r)
        if hatch:
            line = _hatch(line, render.kinds[r], hatch, spans)
        placed = by_row.get(r)
        if placed:
            chars = list(line)
            for col, char, style in placed:
                chars[col] = char
                if style:
                    spans.append(Span(col, col + 1, style))
            line = "".join(chars)
        if cursor_at is not None and cursor_at[1] == r and st.cursor:
            spans.append(Span(cursor_at[0], cursor_at[0] + 1, st.cursor))
        lines.append((line, spans))
    return lines
