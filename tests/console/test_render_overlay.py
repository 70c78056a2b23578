"""Overlays over the rendered map: markers, heading arrows, highlights, the cursor."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from rich.console import Console
from rich.style import Style
from rich.text import Text

from wm_console.rendering.annotations import HATCH, AnnotationStyles, annotation_highlights
from wm_console.rendering.grid import MapMode, MapStyles, Viewport, render_grid
from wm_console.rendering.overlay import (
    MARKER_GLYPHS,
    Cursor,
    Highlight,
    Marker,
    MarkerKind,
    Thumbnail,
    compose_map,
    heading_arrow,
    markers_at,
    place_marker,
    place_snapshots,
    snapshots_at,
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
        (MarkerKind.TAK, "T"),
        (MarkerKind.PROPOSAL, "?"),
    ],
)
def test_glyph_per_kind(kind: MarkerKind, glyph: str) -> None:
    x, y = world(4, 4)  # south-west cell: col 0, row 1
    assert plain(compose(Marker(kind, x, y)))[1][0] == glyph


def test_tak_users_and_proposals_have_glyphs_and_styles_of_their_own() -> None:
    """A TAK user is neither a team member's nor a robot's glyph; a proposal (labelled) is
    its ``?``, not a POI's number, in its own style; both the same in the ASCII set."""
    x, y = world(4, 4)
    others = {
        MARKER_GLYPHS[k] for k in MarkerKind if k not in (MarkerKind.TAK, MarkerKind.PROPOSAL)
    }
    assert MARKER_GLYPHS[MarkerKind.TAK] not in others
    assert MARKER_GLYPHS[MarkerKind.PROPOSAL] not in others
    for unicode in (True, False):
        tak = compose(Marker(MarkerKind.TAK, x, y, label="Alpha"), unicode=unicode)
        assert plain(tak)[1][0] == "T" and STYLES.tak.split()[-1] in style_at(tak[1], 0)
        shown = compose(Marker(MarkerKind.PROPOSAL, x, y, label="door"), unicode=unicode)
        assert plain(shown)[1][0] == "?" and "door" not in plain(shown)[1]
        assert STYLES.proposal.split()[-1] in style_at(shown[1], 0)
    assert STYLES.tak not in {STYLES.commander, STYLES.operator, STYLES.analyst, STYLES.person}
    assert STYLES.proposal != STYLES.poi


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


# -- annotations ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Note:
    """An annotation as the console shows it (`AnnotationView` has these fields)."""

    x0: int
    y0: int
    x1: int
    y1: int
    label: str
    text: str = ""


def bg_at(line: Text, col: int) -> str:
    style = line.get_style_at_offset(CONSOLE, col)
    return "" if style.bgcolor is None else str(style.bgcolor.name)


def test_annotation_region_tinted_where_it_lies_beneath_the_markers() -> None:
    # cells 6..9 x 4..7: characters 1..2 of row 1 (2 x 4 cells per character)
    hazard = annotation_highlights([Note(6, 4, 9, 7, "hazard")])
    x, y = world(8, 5)  # col 2, row 1: inside the region
    lines = compose(Marker(MarkerKind.MAPPER, x, y), highlights=hazard)
    assert plain(lines) == [BLANK * 4, BLANK * 2 + "M" + BLANK]
    red = AnnotationStyles().hazard.split()[-1]
    assert [bg_at(lines[1], c) == red for c in range(4)] == [False, True, True, False]
    assert not any(bg_at(lines[0], c) == red for c in range(4))
    assert STYLES.mapper.split()[-1] in style_at(lines[1], 2)  # the robot's own colour, on red
    # A single cell tints the one character holding it.
    lines = compose(highlights=annotation_highlights([Note(11, 11, 11, 11, "hazard")]))
    assert [bg_at(lines[0], c) == red for c in range(4)] == [False, False, False, True]


def test_blocked_region_hatched_except_where_a_wall_shows() -> None:
    grid = np.zeros((16, 16), dtype=np.int8)
    grid[4, 6] = 100  # a wall dot in character (1, 1)
    render = render_grid(grid, VP)
    blocked = annotation_highlights([Note(4, 4, 11, 7, "blocked")])  # the whole bottom row
    lines = compose_map(render, VP, GEO, (), blocked)
    assert lines[0].plain == BLANK * 4
    assert lines[1].plain == f"{HATCH}{render.lines[1][1]}{HATCH}{HATCH}"
    assert render.lines[1][1] != BLANK  # the wall's braille dot is kept, hatch around it
    grey = AnnotationStyles().blocked.split()[-1]
    assert all(bg_at(lines[1], c) == grey for c in range(4))
    vp = Viewport(8, 8, 8, 4, mode=MapMode.ASCII)
    lines = compose_map(render_grid(grid, vp), vp, GEO, (), blocked, unicode=False)
    assert lines[3].plain == "//#/////"  # cells y 4..5: the wall at (6, 4) stays
    assert lines[2].plain == "/" * 8  # cells y 6..7


def test_text_annotation_letters_cut_to_its_width_beneath_markers() -> None:
    note = annotation_highlights([Note(4, 8, 7, 11, "text", "door   ahead")])  # cols 0..1, row 0
    lines = compose(highlights=note)
    assert plain(lines)[0] == "do" + BLANK * 2
    assert "#ffff5f" in style_at(lines[0], 0)
    x, y = world(4, 8)  # a POI on the first letter wins the character
    lines = compose(Marker(MarkerKind.POI, x, y, label="7"), highlights=note)
    assert plain(lines)[0] == "7o" + BLANK * 2
    # One character of room: the first letter.
    lines = compose(highlights=annotation_highlights([Note(4, 4, 4, 4, "text", "gas")]))
    assert plain(lines)[1][0] == "g"
    # A heading arrow is drawn over the letters too.
    x, y = world(10, 8)  # col 3, row 0, heading west: the arrow at col 2
    wide = annotation_highlights([Note(4, 8, 11, 11, "text", "loading bay")])
    lines = compose(Marker(MarkerKind.SURVEYOR, x, y, heading=math.pi), highlights=wide)
    assert plain(lines)[0] == "lo←S"


def test_overlapping_annotations_hazard_drawn_over_blocked_over_text() -> None:
    notes = [
        Note(4, 4, 11, 7, "hazard"),
        Note(4, 4, 11, 11, "text", "x"),
        Note(4, 4, 7, 7, "blocked"),
    ]
    lines = compose(highlights=annotation_highlights(notes))
    st = AnnotationStyles()
    assert bg_at(lines[1], 0) == st.hazard.split()[-1]  # all three: hazard on top
    assert bg_at(lines[0], 1) == st.text.split()[-1]  # text only
    assert [h.style for h in annotation_highlights(notes)] == [st.text, st.blocked, st.hazard]
    assert annotation_highlights([Note(0, 0, 1, 1, "graffiti")]) == []


# -- snapshots: never under a robot -------------------------------------------------------------


def test_snapshot_glyph_moves_off_the_robot_that_took_it() -> None:
    x, y = world(6, 8)  # col 1, row 0
    shot = Marker(MarkerKind.SNAPSHOT, x, y, key="s1")
    lines = compose(Marker(MarkerKind.SURVEYOR, x, y), shot)
    assert plain(lines)[0] == BLANK + "S◘" + BLANK  # east of the robot
    # Its arrow points east: the glyph goes west; a POI there too: north is off view, south.
    lines = compose(Marker(MarkerKind.SURVEYOR, x, y, heading=0.0), shot)
    assert plain(lines)[0] == "◘S→" + BLANK
    x2, y2 = world(4, 8)
    lines = compose(
        Marker(MarkerKind.SURVEYOR, x, y, heading=0.0),
        Marker(MarkerKind.POI, x2, y2, label="1"),
        shot,
    )
    assert plain(lines) == ["1S→" + BLANK, BLANK + "◘" + BLANK * 2]
    places = place_snapshots(VP, GEO, [Marker(MarkerKind.SURVEYOR, x, y), shot])
    assert [(p.col, p.row, p.moved) for p in places] == [(2, 0, True)]
    # Where it is drawn is where a click finds it; alone, it stays on its point.
    assert snapshots_at(VP, GEO, [Marker(MarkerKind.SURVEYOR, x, y), shot], 2, 0) == [shot]
    assert snapshots_at(VP, GEO, [Marker(MarkerKind.SURVEYOR, x, y), shot], 1, 0) == []
    assert [(p.col, p.row, p.moved) for p in place_snapshots(VP, GEO, [shot])] == [(1, 0, False)]


def test_snapshot_glyph_stays_when_every_neighbour_is_taken() -> None:
    vp = Viewport(8, 8, 3, 3, mode=MapMode.ASCII)  # 1 x 2 cells per character: x 7..9, y 5..10
    render = render_grid(np.zeros((16, 16), np.int8), vp)
    people = [
        Marker(MarkerKind.PERSON, *world(7 + c, 5 + 2 * (2 - r)))
        for r in range(3)
        for c in range(3)
        if (c, r) != (1, 1)
    ]
    centre = world(8, 7)
    shot = Marker(MarkerKind.SNAPSHOT, *centre)
    robot = Marker(MarkerKind.ROBOT, *centre)
    lines = compose_map(render, vp, GEO, [*people, robot, shot], unicode=False)
    assert [t.plain for t in lines] == ["@@@", "@R@", "@@@"]


def thumb(width: int, height: int, colour: str = "#ff0000") -> Thumbnail:
    style = Style.parse(f"{colour} on #0000ff")
    return Thumbnail(tuple(tuple(style for _ in range(width)) for _ in range(height)))


WIDE = Viewport(16, 8, 8, 3)  # braille: cells x 8..23, y 2..13; 8 x 3 characters
WIDE_RENDER = render_grid(np.zeros((16, 32), np.int8), WIDE)


def wide(*markers: Marker, thumbs: dict[str, Thumbnail] | None = None) -> list[str]:
    return plain(compose_map(WIDE_RENDER, WIDE, GEO, markers, thumbnails=thumbs))


def test_thumbnail_drawn_beside_its_snapshot_in_half_blocks() -> None:
    x, y = world(12, 7)  # col 2, row 1
    shot = Marker(MarkerKind.SNAPSHOT, x, y, key="s1")
    assert wide(shot, thumbs={"s1": thumb(3, 2)}) == [
        BLANK * 8,
        BLANK * 2 + "◘▀▀▀" + BLANK * 2,
        BLANK * 3 + "▀▀▀" + BLANK * 2,
    ]  # to the right, centred on its row (the lower half when the box is even)
    lines = compose_map(WIDE_RENDER, WIDE, GEO, [shot], thumbnails={"s1": thumb(3, 2)})
    assert "#ff0000" in style_at(lines[1], 3) and "#0000ff" in style_at(lines[1], 3)
    # No thumbnail given for it (zoomed out, or not decoded yet): the glyph.
    assert wide(shot, thumbs={"other": thumb(3, 2)})[1] == BLANK * 2 + "◘" + BLANK * 5


def test_thumbnail_never_under_a_robot_nor_over_one() -> None:
    x, y = world(12, 7)  # col 2, row 1
    shot = Marker(MarkerKind.SNAPSHOT, x, y, key="s1")
    robot = Marker(MarkerKind.MAPPER, x, y, heading=0.0)  # took it, looking east
    rows = wide(robot, shot, thumbs={"s1": thumb(2, 1)})
    assert rows[1] == "▀▀M→" + BLANK * 4  # its arrow takes the right: the image goes left
    # Right and left taken (a POI label on the left): above.
    x2, y2 = world(8, 7)
    poi = Marker(MarkerKind.POI, x2, y2, label="12")
    rows = wide(robot, poi, shot, thumbs={"s1": thumb(2, 1)})
    assert rows[:2] == [BLANK * 2 + "▀▀" + BLANK * 4, "12M→" + BLANK * 4]
    # At the right edge: the left.
    x3, y3 = world(23, 7)
    rows = wide(Marker(MarkerKind.SNAPSHOT, x3, y3, key="s1"), thumbs={"s1": thumb(3, 1)})
    assert rows[1] == BLANK * 4 + "▀▀▀◘"
    places = place_snapshots(WIDE, GEO, [robot, shot], {"s1": thumb(2, 1)})
    assert [(p.box_col, p.box_row, p.col, p.row) for p in places] == [(0, 1, 2, 1)]
    assert snapshots_at(WIDE, GEO, [robot, shot], 1, 1, {"s1": thumb(2, 1)}) == [shot]
    assert snapshots_at(WIDE, GEO, [robot, shot], 5, 1, {"s1": thumb(2, 1)}) == []


def test_thumbnails_prefer_not_to_cover_each_other() -> None:
    a = Marker(MarkerKind.SNAPSHOT, *world(12, 7), key="a")  # col 2, row 1
    b = Marker(MarkerKind.SNAPSHOT, *world(14, 7), key="b")  # col 3, row 1
    rows = wide(a, b, thumbs={"a": thumb(1, 1, "#ff0000"), "b": thumb(1, 1, "#00ff00")})
    assert rows[1] == BLANK + "▀◘◘▀" + BLANK * 3  # a's right is b's glyph: a's image goes left
