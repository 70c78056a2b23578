"""Overlays over the rendered map: owns the marker model (people by role, robots with a heading
arrow, numbered POIs, snapshots, objects of interest, hazards), cell highlights (annotations), the
map cursor, their glyphs and priorities, and the composition of a `MapRender` with them into rich
`Text` lines. Also the reverse question: which markers are under a character (mouse, cursor).

Markers sit at world points (metres) and are placed through a `GridGeometry`; highlights and the
cursor are in grid cells (as `wmds.services.annotations` stores them). A marker out of view is
skipped, unless it asks to be pinned: then it is drawn at the nearest edge character, dimmed.
When several markers share a character the highest priority wins (people > robots > hazards >
POIs > objects > snapshots > heading arrows); highlights only add a background; the cursor is
drawn last, as a style over whatever is there.

Every glyph is one terminal cell wide. The Unicode set uses a few East Asian "ambiguous" width
symbols (star, arrows, diamond) that some CJK-locale terminals draw double wide: pass
``unicode=False`` for the pure ASCII set there (and with the ASCII map mode). No Textual here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

from rich.text import Span, Text

from wm_console.rendering.grid import (
    GridGeometry,
    MapRender,
    MapStyles,
    Viewport,
    cell_to_char,
    cell_to_char_unclamped,
    run_spans,
    world_to_cell,
)

__all__ = [
    "ASCII_MARKER_GLYPHS",
    "MARKER_GLYPHS",
    "PRIORITY",
    "Cursor",
    "Highlight",
    "Marker",
    "MarkerKind",
    "compose_map",
    "heading_arrow",
    "markers_at",
    "place_marker",
]


class MarkerKind(StrEnum):
    """What a marker stands for (chooses its glyph, style and priority)."""

    COMMANDER = "commander"
    OPERATOR = "operator"
    ANALYST = "analyst"
    PERSON = "person"  # a person of another or unknown role
    MAPPER = "mapper"
    SURVEYOR = "surveyor"
    ROBOT = "robot"  # a robot of another or unknown kind
    POI = "poi"
    SNAPSHOT = "snapshot"
    OBJECT = "object"  # an object of interest
    HAZARD = "hazard"


MARKER_GLYPHS: Final[dict[MarkerKind, str]] = {
    MarkerKind.COMMANDER: "★",
    MarkerKind.OPERATOR: "O",
    MarkerKind.ANALYST: "A",
    MarkerKind.PERSON: "@",
    MarkerKind.MAPPER: "M",
    MarkerKind.SURVEYOR: "S",
    MarkerKind.ROBOT: "R",
    MarkerKind.POI: "P",  # used only when a POI has no label (its number)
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
    MarkerKind.HAZARD: 5,
    MarkerKind.MAPPER: 6,
    MarkerKind.SURVEYOR: 6,
    MarkerKind.ROBOT: 6,
    MarkerKind.COMMANDER: 7,
    MarkerKind.OPERATOR: 7,
    MarkerKind.ANALYST: 7,
    MarkerKind.PERSON: 7,
}
_ARROW_PRIORITY: Final = 1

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
    """Cells ``gx0..gx1`` x ``gy0..gy1`` (inclusive, any order) shown with a background style."""

    gx0: int
    gy0: int
    gx1: int
    gy1: int
    style: str | None = None


@dataclass(frozen=True, slots=True)
class Cursor:
    """The map cursor, at cell ``(gx, gy)``."""

    gx: int
    gy: int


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


def _marker_text(marker: Marker, unicode: bool) -> str:
    if marker.glyph is not None:
        return marker.glyph
    if marker.kind is MarkerKind.POI and marker.label:
        return marker.label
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
    priority first (pinned edge markers included)."""
    hits = []
    for i, m in enumerate(markers):
        at = place_marker(vp, geometry, m)
        if at is not None and at[:2] == (col, row):
            hits.append((-PRIORITY[m.kind], i, m))
    return [m for _, _, m in sorted(hits, key=lambda h: (h[0], h[1]))]


def _highlight_spans(
    vp: Viewport, highlights: Iterable[Highlight], styles: MapStyles
) -> list[list[Span]]:
    spans: list[list[Span]] = [[] for _ in range(vp.height)]
    for h in highlights:
        style = h.style if h.style is not None else styles.annotation
        if not style:
            continue
        c0, r1 = cell_to_char_unclamped(vp, min(h.gx0, h.gx1), min(h.gy0, h.gy1))
        c1, r0 = cell_to_char_unclamped(vp, max(h.gx0, h.gx1), max(h.gy0, h.gy1))
        c0, c1 = max(c0, 0), min(c1, vp.width - 1)
        r0, r1 = max(r0, 0), min(r1, vp.height - 1)
        if c0 > c1 or r0 > r1:
            continue
        for r in range(r0, r1 + 1):
            spans[r].append(Span(c0, c1 + 1, style))
    return spans


def compose_map(
    render: MapRender,
    vp: Viewport,
    geometry: GridGeometry,
    markers: Sequence[Marker] = (),
    highlights: Sequence[Highlight] = (),
    cursor: Cursor | None = None,
    styles: MapStyles | None = None,
    unicode: bool = True,
) -> list[Text]:
    """The map with its overlays as one rich `Text` per row (``vp.height`` lines of
    ``vp.width`` cells). ``render`` must come from `render_grid` with the same viewport."""
    if (render.height, render.width) != (vp.height, vp.width):
        raise ValueError(
            f"render is {render.width}x{render.height}, viewport {vp.width}x{vp.height}"
        )
    st = styles or MapStyles()
    base = run_spans(render.kinds, (st.unknown, st.free, st.occupied))
    extra = _highlight_spans(vp, highlights, st)

    # (col, row) -> (priority, order, char, style); the best placement wins each character.
    cells: dict[tuple[int, int], tuple[int, int, str, str]] = {}

    def put(col: int, row: int, prio: int, order: int, char: str, style: str) -> None:
        if not (0 <= col < vp.width and 0 <= row < vp.height):
            return
        old = cells.get((col, row))
        if old is None or (prio, order) > old[:2]:
            cells[(col, row)] = (prio, order, char, style)

    for order, m in enumerate(markers):
        at = place_marker(vp, geometry, m)
        if at is None:
            continue
        col, row, pinned = at
        style = _marker_style(m, st)
        if pinned and st.off_view:
            style = f"{style} {st.off_view}".strip()
        prio = PRIORITY[m.kind]
        for i, char in enumerate(_marker_text(m, unicode)):
            put(col + i, row, prio, order, char, style)
        if m.heading is not None and not pinned and math.isfinite(m.heading):
            dcol, drow, arrow = heading_arrow(m.heading, unicode)
            put(col + dcol, row + drow, _ARROW_PRIORITY, order, arrow, st.heading or style)

    by_row: dict[int, list[tuple[int, str, str]]] = {}
    for (col, row), (_, _, char, style) in cells.items():
        by_row.setdefault(row, []).append((col, char, style))

    cursor_at = cell_to_char(vp, cursor.gx, cursor.gy) if cursor is not None else None
    lines = []
    for r, line in enumerate(render.lines):
        spans = base[r] + extra[r]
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
        lines.append(Text(line, spans=spans, no_wrap=True, end=""))
    return lines
