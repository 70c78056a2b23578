"""Overlays over the rendered map: markers, heading arrows, highlights, the cursor."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from rich.console import Console
from rich.text import Text

from wm_console.rendering.grid import MapMode, MapStyles, Viewport, render_grid
from wm_console.rendering.overlay import (
    Cursor,
    Highlight,
    Marker,
    MarkerKind,
    compose_map,
    heading_arrow,
    markers_at,
    place_marker,
)

BLANK = "\u2800"


@dataclass(frozen=True)
class Geo:
    resolution: float
    origin_x: float
    origin_y: float


GEO = Geo(0.5, -4.0, -4.0)  # cell (gx, gy) starts at world (-4 + gx/2, -4 + gy/2)
VP = Viewport(8, 8, 4, 2)  # braille, cells x 4..11 and y 4..11, 2 x 4 cells per character
GRID = np.zeros((16, 16), dtype=np.int8)
RENDER = render_grid(GRID, VP)
STYLES = MapStyles()


def world(gx: float, gy: float) -> tuple[float, float]:
    """The world centre of cell (gx, gy) in GEO."""
    return -4.0 + (gx + 0.5) * 0.5, -4.0 + (gy + 0.5) * 0.5


def compose(
    *markers: Marker,
    highlights: tuple[Highlight, ...] | list[Highlight] = (),
    cursor: Cursor | None = None,
    unicode: bool = True,
) -> list[Text]:
    return compose_map(
        RENDER, VP, GEO, markers, highlights=highlights, cursor=cursor, unicode=unicode
    )


CONSOLE = Console(width=80, color_system="truecolor")


def style_at(line: Text, col: int) -> str:
    return str(line.get_style_at_offset(CONSOLE, col))


def plain(lines: list[Text]) -> list[str]:
    return [t.plain for t in lines]


def test_marker_at_its_character() -> None:
    lines = compose(Marker(MarkerKind.OPERATOR, -0.75, 0.25))  # cell (6, 8): col 1, row 0
    assert plain(lines) == [BLANK + "O" + BLANK * 2, BLANK * 4]
    assert "bold" in style_at(lines[0], 1)
    assert STYLES.operator.split()[-1] in style_at(lines[0], 1)


@pytest.mark.parametrize(
    ("kind", "glyph"),
    [
        (MarkerKind.COMMANDER, "★"),
        (MarkerKind.OPERATOR, "O"),
        (MarkerKind.ANALYST, "A"),
        (MarkerKind.MAPPER, "M"),
        (MarkerKind.SURVEYOR, "S"),
        (MarkerKind.HAZARD, "!"),
        (MarkerKind.SNAPSHOT, "◘"),
        (MarkerKind.OBJECT, "◆"),
    ],
)
def test_glyph_per_kind(kind: MarkerKind, glyph: str) -> None:
    x, y = world(4, 4)  # south-west cell: col 0, row 1
    assert plain(compose(Marker(kind, x, y)))[1][0] == glyph


def test_ascii_glyphs() -> None:
    x, y = world(4, 4)
    lines = compose(Marker(MarkerKind.COMMANDER, x, y), unicode=False)
    assert plain(lines)[1][0] == "C"


def test_numbered_poi_and_label_tail() -> None:
    x, y = world(6, 11)  # col 1, row 0
    lines = compose(Marker(MarkerKind.POI, x, y, label="12"))
    assert plain(lines)[0] == BLANK + "12" + BLANK
    # A label running off the right edge is clipped.
    x, y = world(11, 11)
    assert plain(compose(Marker(MarkerKind.POI, x, y, label="12")))[0] == BLANK * 3 + "1"


def test_outside_viewport_skipped() -> None:
    x, y = world(12, 8)  # one cell east of the view
    lines = compose(Marker(MarkerKind.OPERATOR, x, y))
    assert plain(lines) == [BLANK * 4, BLANK * 4]
    assert place_marker(VP, GEO, Marker(MarkerKind.OPERATOR, x, y)) is None
    # A position that is not finite (no fix yet) is skipped, even when pinned.
    assert place_marker(VP, GEO, Marker(MarkerKind.OPERATOR, math.nan, 0.0, pin=True)) is None


def test_pinned_marker_clamped_to_edge_and_dimmed() -> None:
    x, y = world(100, -50)  # far south-east
    lines = compose(Marker(MarkerKind.MAPPER, x, y, pin=True, heading=0.0))
    assert plain(lines) == [BLANK * 4, BLANK * 3 + "M"]
    assert "dim" in style_at(lines[1], 3)
    assert place_marker(VP, GEO, Marker(MarkerKind.MAPPER, x, y, pin=True)) == (3, 1, True)


def test_priority_person_over_poi_over_snapshot() -> None:
    x, y = world(6, 8)
    lines = compose(
        Marker(MarkerKind.ANALYST, x, y),
        Marker(MarkerKind.POI, x, y, label="3"),
        Marker(MarkerKind.SNAPSHOT, x, y),
    )
    assert plain(lines)[0][1] == "A"
    lines = compose(Marker(MarkerKind.SNAPSHOT, x, y), Marker(MarkerKind.POI, x, y, label="3"))
    assert plain(lines)[0][1] == "3"
    hits = markers_at(
        VP,
        GEO,
        [Marker(MarkerKind.SNAPSHOT, x, y, key="s"), Marker(MarkerKind.COMMANDER, x, y, key="c")],
        1,
        0,
    )
    assert [m.key for m in hits] == ["c", "s"]
    assert markers_at(VP, GEO, [Marker(MarkerKind.SNAPSHOT, x, y)], 0, 0) == []


@pytest.mark.parametrize(
    ("heading", "offset", "arrow", "ascii_arrow"),
    [
        (0.0, (1, 0), "→", ">"),
        (math.pi / 2, (0, -1), "↑", "^"),
        (math.pi, (-1, 0), "←", "<"),
        (-math.pi / 2, (0, 1), "↓", "v"),
        (math.pi / 4, (1, -1), "↗", "/"),
        (-3 * math.pi / 4, (-1, 1), "↙", "/"),
        (2 * math.pi + 0.1, (1, 0), "→", ">"),
    ],
)
def test_heading_arrow(
    heading: float, offset: tuple[int, int], arrow: str, ascii_arrow: str
) -> None:
    assert heading_arrow(heading) == (*offset, arrow)
    assert heading_arrow(heading, unicode=False) == (*offset, ascii_arrow)


def test_robot_heading_arrow_drawn_next_to_it() -> None:
    x, y = world(6, 8)  # col 1, row 0
    lines = compose(Marker(MarkerKind.SURVEYOR, x, y, heading=0.0))
    assert plain(lines)[0] == BLANK + "S→" + BLANK
    lines = compose(Marker(MarkerKind.SURVEYOR, x, y, heading=-math.pi / 2))
    assert plain(lines) == [BLANK + "S" + BLANK * 2, BLANK + "↓" + BLANK * 2]
    # An arrow never hides another marker, and one pointing off the view is dropped.
    other_x, other_y = world(8, 8)
    lines = compose(
        Marker(MarkerKind.SURVEYOR, x, y, heading=0.0), Marker(MarkerKind.HAZARD, other_x, other_y)
    )
    assert plain(lines)[0] == BLANK + "S!" + BLANK
    lines = compose(Marker(MarkerKind.SURVEYOR, x, y, heading=math.pi / 2))
    assert plain(lines) == [BLANK + "S" + BLANK * 2, BLANK * 4]


def test_cursor_reverse_on_map_and_marker() -> None:
    lines = compose(cursor=Cursor(11, 4))  # col 3, row 1
    assert "reverse" in style_at(lines[1], 3)
    assert "reverse" not in style_at(lines[1], 2)
    x, y = world(11, 4)
    lines = compose(Marker(MarkerKind.HAZARD, x, y), cursor=Cursor(11, 4))
    assert plain(lines)[1][3] == "!"
    assert "reverse" in style_at(lines[1], 3)
    # A cursor out of view is not drawn.
    lines = compose(cursor=Cursor(50, 50))
    assert all("reverse" not in str(s.style) for t in lines for s in t.spans)


def test_highlight_spans_characters() -> None:
    hl = Highlight(6, 4, 9, 7, style="on green")  # cols 1..2, row 1 (gy 4..7)
    lines = compose(highlights=[hl])
    assert [(s.start, s.end, str(s.style)) for s in lines[1].spans if s.style == "on green"] == [
        (1, 3, "on green")
    ]
    assert not any(s.style == "on green" for s in lines[0].spans)
    # Corners in any order; partly out of view is clipped; fully out of view is skipped.
    lines = compose(highlights=[Highlight(100, 100, 10, 10, style="on green")])
    assert [(s.start, s.end) for s in lines[0].spans if s.style == "on green"] == [(3, 4)]
    lines = compose(highlights=[Highlight(-9, -9, -1, -1, style="on green")])
    assert not any(s.style == "on green" for t in lines for s in t.spans)


def test_default_annotation_style_and_marker_style_override() -> None:
    x, y = world(4, 11)
    lines = compose(
        Marker(MarkerKind.OBJECT, x, y, style="bold magenta", glyph="X"),
        highlights=[Highlight(4, 11, 4, 11)],
    )
    assert plain(lines)[0][0] == "X"
    styles = [str(s.style) for s in lines[0].spans]
    assert STYLES.annotation in styles
    assert "bold magenta" in styles


def test_overlay_keeps_map_characters_and_styles() -> None:
    g = np.full((16, 16), -1, dtype=np.int8)
    g[:, 8:] = 0
    g[11, 11] = 100  # north-east character, top-right dot
    render = render_grid(g, VP)
    x, y = world(4, 4)
    lines = compose_map(render, VP, GEO, [Marker(MarkerKind.OPERATOR, x, y)])
    assert plain(lines) == [BLANK * 3 + chr(0x2808), "O" + BLANK * 3]
    free_style = STYLES.free
    assert [(s.start, s.end, str(s.style)) for s in lines[0].spans] == [
        (2, 3, free_style),
        (3, 4, STYLES.occupied),
    ]


def test_ascii_map_mode_overlay() -> None:
    vp = Viewport(8, 8, 8, 4, mode=MapMode.ASCII)
    render = render_grid(np.zeros((16, 16), np.int8), vp)
    x, y = world(5, 5)  # x0 = 4, y0 = 4: col 1, row 3 - (1 // 2) = 3
    lines = compose_map(render, vp, GEO, [Marker(MarkerKind.OPERATOR, x, y)], unicode=False)
    assert plain(lines)[3] == ".O......"


def test_render_viewport_mismatch_raises() -> None:
    with pytest.raises(ValueError):
        compose_map(RENDER, Viewport(8, 8, 5, 2), GEO)
