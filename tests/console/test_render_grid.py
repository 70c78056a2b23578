"""Braille and ASCII rendering of occupancy grids, the viewport and its coordinate mappings."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wm_console.rendering.grid import (
    CellKind,
    MapMode,
    MapStyles,
    Viewport,
    cell_to_char,
    cell_to_world,
    centered_on,
    char_block,
    char_to_cell,
    char_to_world,
    ensure_visible,
    fit_viewport,
    map_lines,
    pan,
    pool_max,
    render_grid,
    unknown_lines,
    world_to_cell,
    world_to_char,
    zoom_in,
    zoom_out,
)
from wm_console.rendering.overlay import compose_rows
from wmds.services.grid import GridMeta

# Standard braille dot bits, [dot row top..bottom][dot column left, right].
BITS = [[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]]


@dataclass(frozen=True)
class Geo:
    resolution: float
    origin_x: float
    origin_y: float


def free(rows: int, cols: int) -> np.ndarray:
    return np.zeros((rows, cols), dtype=np.int8)


def test_one_character_two_dots() -> None:
    g = free(4, 2)
    g[3, 0] = 100  # highest row (north), west column: dot 1
    g[0, 1] = 100  # lowest row (south), east column: dot 8
    out = render_grid(g, Viewport(1, 2, 1, 1))
    assert out.lines == ("\u2881",)  # '⢁'
    assert out.kinds.tolist() == [[CellKind.OCCUPIED]]


@pytest.mark.parametrize("dot_row", range(4))
@pytest.mark.parametrize("dot_col", range(2))
def test_each_dot_has_its_braille_bit(dot_row: int, dot_col: int) -> None:
    g = free(4, 2)
    g[3 - dot_row, dot_col] = 100  # north up: dot row 0 is the highest gy
    out = render_grid(g, Viewport(1, 2, 1, 1))
    assert out.lines == (chr(0x2800 + BITS[dot_row][dot_col]),)


def test_4x8_grid_exact_characters() -> None:
    g = free(8, 4)  # 8 rows (gy), 4 columns (gx): 2 x 2 characters
    g[4:8, 0:2] = 100  # north-west character full
    g[0, 3] = 100  # south-east corner cell: bottom-right dot of the south-east character
    g[5, 3] = 90  # north-east character, dot row 2 (gy 5 = 7 - 2), column 1
    vp = fit_viewport(g.shape, 2, 2)
    assert (vp.x0, vp.y0, vp.zoom) == (0, 0, 1)
    out = render_grid(g, vp)
    assert out.lines == ("\u28ff\u2820", "\u2800\u2880")  # '⣿⠠', '⠀⢀'
    assert out.kinds.tolist() == [[2, 2], [1, 2]]


def test_threshold() -> None:
    g = free(4, 2)
    g[3, 0] = 64
    g[3, 1] = 65
    vp = Viewport(1, 2, 1, 1)
    assert render_grid(g, vp).lines == (chr(0x2800 + 0x08),)
    assert render_grid(g, vp, threshold=50).lines == (chr(0x2800 + 0x09),)
    assert render_grid(g, vp, threshold=66).lines == ("\u2800",)
    assert render_grid(g, vp, threshold=66).kinds.tolist() == [[CellKind.FREE]]


def test_unknown_free_occupied_kinds_and_outside_is_unknown() -> None:
    g = np.full((4, 4), -1, dtype=np.int8)
    g[:, 2:] = 0  # east half known free
    vp = Viewport(4, 2, 4, 1)  # x0 = 0: characters 0-1 on the grid, 2-3 east of it
    out = render_grid(g, vp)
    assert out.kinds.tolist() == [[CellKind.UNKNOWN, CellKind.FREE, 0, 0]]
    assert out.lines == ("\u2800" * 4,)
    g[0, 0] = 100
    assert render_grid(g, vp).kinds.tolist() == [[2, 1, 0, 0]]


def test_north_up() -> None:
    g = free(8, 2)
    g[7, :] = 100  # the northmost row
    out = render_grid(g, Viewport(1, 4, 1, 2))
    assert out.lines == (chr(0x2800 + 0x09), "\u2800")


def test_zoom_two_max_pools() -> None:
    g = free(8, 4)
    g[0, 0] = 100  # south-west 2x2 block -> bottom-left dot
    g[7, 3] = 70  # north-east 2x2 block -> top-right dot
    g[4, 1] = 30  # free values do not set dots
    vp = Viewport(2, 4, 1, 1, zoom=2)
    assert (vp.x0, vp.y0, vp.cell_w, vp.cell_h) == (0, 0, 4, 8)
    assert render_grid(g, vp).lines == (chr(0x2800 + 0x40 + 0x08),)


def test_zoom_unknown_block_is_known_if_any_cell_known() -> None:
    g = np.full((8, 4), -1, dtype=np.int8)
    g[0, 0] = 0
    out = render_grid(g, Viewport(2, 4, 1, 1, zoom=2))
    assert out.kinds.tolist() == [[CellKind.FREE]]
    assert out.lines == ("\u2800",)


def test_pool_max() -> None:
    cells = np.array([[-1, -1, 0, 5], [-1, -1, 100, 1]], dtype=np.int8)
    assert pool_max(cells, 2).tolist() == [[-1, 100]]
    assert pool_max(cells, 1, 2).tolist() == [[-1, 5], [-1, 100]]


def test_ascii_mode() -> None:
    g = np.full((4, 3), -1, dtype=np.int8)
    g[2:4, 1] = 0  # north char of column 1: free
    g[2:4, 2] = 0
    g[3, 2] = 100  # north char of column 2: occupied
    g[0, 2] = 0  # south char of column 2: partly known -> free
    vp = Viewport(1, 2, 3, 2, mode=MapMode.ASCII)
    assert (vp.x0, vp.y0, vp.cell_w, vp.cell_h) == (0, 0, 1, 2)
    out = render_grid(g, vp)
    assert out.lines == (" .#", "  .")
    assert out.kinds.tolist() == [[0, 1, 2], [0, 0, 1]]


def test_ascii_zoom() -> None:
    g = free(4, 2)
    g[0, 1] = 100
    out = render_grid(g, Viewport(1, 2, 1, 1, zoom=2, mode=MapMode.ASCII))
    assert out.lines == ("#",)


def test_empty_viewport() -> None:
    out = render_grid(free(4, 4), Viewport(0, 0, 0, 3))
    assert out.lines == ("", "", "")
    assert out.kinds.shape == (3, 0)


def test_map_lines_styles_runs() -> None:
    g = np.full((4, 6), -1, dtype=np.int8)
    g[:, 2:] = 0
    g[0, 5] = 100
    styles = MapStyles(unknown="", free="on blue", occupied="red")
    (line,) = map_lines(render_grid(g, Viewport(3, 2, 3, 1)), styles)
    assert line.plain == "\u2800\u2800\u2880"
    assert [(s.start, s.end, str(s.style)) for s in line.spans] == [
        (1, 2, "on blue"),
        (2, 3, "red"),
    ]


def test_large_grid_shape() -> None:
    g = np.random.default_rng(1).integers(-1, 101, (400, 400)).astype(np.int8)
    for mode in MapMode:
        for zoom in (1, 3, 8):
            out = render_grid(g, Viewport(200, 200, 80, 24, zoom, mode))
            assert len(out.lines) == 24
            assert all(len(line) == 80 for line in out.lines)


def test_render_matches_naive_reference() -> None:
    rng = np.random.default_rng(7)
    g = rng.integers(-1, 101, (37, 29)).astype(np.int8)
    vp = Viewport(13, 20, 9, 5, zoom=3)
    out = render_grid(g, vp)
    for row in range(vp.height):
        for col in range(vp.width):
            gx0, _, _, gy1 = char_block(vp, col, row)
            bits = 0
            for dr in range(4):
                for dc in range(2):
                    vals = [
                        g[gy, gx]
                        for gy in range(gy1 - (dr + 1) * 3 + 1, gy1 - dr * 3 + 1)
                        for gx in range(gx0 + dc * 3, gx0 + (dc + 1) * 3)
                        if 0 <= gy < 37 and 0 <= gx < 29
                    ]
                    if vals and max(vals) >= 65:
                        bits |= BITS[dr][dc]
            assert out.lines[row][col] == chr(0x2800 + bits), (row, col)


# --- coordinates -------------------------------------------------------------------------------

viewports = st.builds(
    Viewport,
    center_gx=st.integers(-500, 500),
    center_gy=st.integers(-500, 500),
    width=st.integers(1, 120),
    height=st.integers(1, 60),
    zoom=st.integers(1, 16),
    mode=st.sampled_from(list(MapMode)),
)


@given(viewports)
def test_unknown_lines_are_what_an_unknown_grid_renders(vp: Viewport) -> None:
    """The blank map a console draws before it holds one, without numpy, is the one
    `render_grid` and `compose_rows` make of the unknown grid (on it and beyond it)."""
    unknown = np.full((200, 200), -1, dtype=np.int8)
    render = render_grid(unknown, vp)
    assert unknown_lines(vp) == render.lines
    rows = compose_rows(render, vp, Geo(0.1, -10.0, -10.0))
    assert rows == [(line, []) for line in unknown_lines(vp)]


@given(viewports, st.data())
def test_char_cell_char_round_trip(vp: Viewport, data: st.DataObject) -> None:
    col = data.draw(st.integers(0, vp.width - 1))
    row = data.draw(st.integers(0, vp.height - 1))
    gx, gy = char_to_cell(vp, col, row)
    assert cell_to_char(vp, gx, gy) == (col, row)
    gx0, gy0, gx1, gy1 = char_block(vp, col, row)
    assert (gx1 - gx0 + 1, gy1 - gy0 + 1) == (vp.cell_w, vp.cell_h)
    assert gx0 <= gx <= gx1 and gy0 <= gy <= gy1


@given(viewports, st.data())
def test_cell_char_block_contains_cell(vp: Viewport, data: st.DataObject) -> None:
    gx = data.draw(st.integers(vp.x0, vp.x0 + vp.span_x - 1))
    gy = data.draw(st.integers(vp.y0, vp.y0 + vp.span_y - 1))
    at = cell_to_char(vp, gx, gy)
    assert at is not None
    gx0, gy0, gx1, gy1 = char_block(vp, *at)
    assert gx0 <= gx <= gx1 and gy0 <= gy <= gy1


@given(viewports, st.integers(-3000, 3000), st.integers(-3000, 3000))
def test_cells_out_of_view_have_no_character(vp: Viewport, gx: int, gy: int) -> None:
    inside = vp.x0 <= gx < vp.x0 + vp.span_x and vp.y0 <= gy < vp.y0 + vp.span_y
    assert (cell_to_char(vp, gx, gy) is not None) == inside


@given(
    viewports,
    st.data(),
    st.sampled_from([0.05, 0.1, 0.25, 1.0]),
    st.floats(-100, 100),
    st.floats(-100, 100),
)
def test_world_round_trip(
    vp: Viewport, data: st.DataObject, res: float, ox: float, oy: float
) -> None:
    geo = Geo(res, ox, oy)
    col = data.draw(st.integers(0, vp.width - 1))
    row = data.draw(st.integers(0, vp.height - 1))
    x, y = char_to_world(vp, geo, col, row)
    assert world_to_char(vp, geo, x, y) == (col, row)


@given(st.integers(-10_000, 10_000), st.integers(-10_000, 10_000))
def test_cell_world_round_trip_with_grid_meta(gx: int, gy: int) -> None:
    meta = GridMeta(resolution=0.05, width=400, height=400, origin_x=-10.0, origin_y=-7.5)
    assert world_to_cell(meta, *cell_to_world(meta, gx, gy)) == (gx, gy)
    assert world_to_cell(meta, *cell_to_world(meta, gx, gy)) == meta.world_to_grid(
        *meta.grid_to_world(gx, gy)
    )


def test_world_to_char_example() -> None:
    geo = Geo(0.5, -4.0, -4.0)
    vp = Viewport(8, 8, 4, 2)  # cells x 4..11, y 4..11
    assert world_to_char(vp, geo, -0.75, 0.25) == (1, 0)  # cell (6, 8)
    assert world_to_char(vp, geo, -2.0, -2.0) == (0, 1)  # cell (4, 4): south-west corner
    assert world_to_char(vp, geo, -2.01, 0.0) is None


# --- pan and zoom -----------------------------------------------------------------------------


def test_pan_moves_by_characters() -> None:
    vp = Viewport(100, 100, 20, 10, zoom=2)
    moved = pan(vp, 3, -2)  # 3 east, 2 north
    assert moved.x0 == vp.x0 + 3 * 4
    assert moved.y0 == vp.y0 + 2 * 8
    assert cell_to_char(moved, *char_to_cell(vp, 5, 5)) == (2, 7)


def test_centered_on_and_ensure_visible() -> None:
    vp = Viewport(0, 0, 20, 10)
    c = centered_on(vp, 300, -40)
    assert cell_to_char(c, 300, -40) == (10, 4)
    assert ensure_visible(vp, 0, 0) is vp
    home = cell_to_char(vp, 0, 0)
    assert home == (10, 4)
    # Far east: panned just enough to be 2 characters inside the east edge, same row.
    assert cell_to_char(ensure_visible(vp, 100, 0, margin=2), 100, 0) == (17, 4)
    # Far north: 2 characters below the top edge, same column.
    assert cell_to_char(ensure_visible(vp, 0, 100, margin=2), 0, 100) == (10, 2)


@given(viewports, st.integers(-5000, 5000), st.integers(-5000, 5000), st.integers(0, 5))
def test_ensure_visible_property(vp: Viewport, gx: int, gy: int, margin: int) -> None:
    seen = ensure_visible(vp, gx, gy, margin)
    at = cell_to_char(seen, gx, gy)
    assert at is not None
    mx = min(margin, (vp.width - 1) // 2)
    my = min(margin, (vp.height - 1) // 2)
    assert mx <= at[0] <= vp.width - 1 - mx
    assert my <= at[1] <= vp.height - 1 - my


def test_zoom_steps_and_bounds() -> None:
    vp = Viewport(10, 10, 20, 10, zoom=3)
    assert zoom_in(vp).zoom == 1
    assert zoom_in(zoom_in(vp)).zoom == 1
    assert zoom_out(vp).zoom == 6
    assert zoom_out(Viewport(0, 0, 1, 1, zoom=64)).zoom == 64
    with pytest.raises(ValueError):
        Viewport(0, 0, 1, 1, zoom=0)
    with pytest.raises(ValueError):
        Viewport(0, 0, -1, 1)


@given(
    st.integers(1, 800),
    st.integers(1, 800),
    st.integers(1, 200),
    st.integers(1, 60),
    st.sampled_from(list(MapMode)),
)
def test_fit_viewport_covers_grid_at_least_zoom(
    rows: int, cols: int, width: int, height: int, mode: MapMode
) -> None:
    vp = fit_viewport((rows, cols), width, height, mode)
    assert (vp.width, vp.height, vp.mode) == (width, height, mode)

    def covers(v: Viewport) -> bool:
        return v.x0 <= 0 and v.y0 <= 0 and v.x0 + v.span_x >= cols and v.y0 + v.span_y >= rows

    if vp.zoom < 64:
        assert covers(vp)
    if vp.zoom > 1:
        smaller = Viewport(vp.center_gx, vp.center_gy, width, height, vp.zoom - 1, mode)
        assert not covers(smaller)


def test_fit_400_into_80x24() -> None:
    vp = fit_viewport((400, 400), 80, 24)
    assert vp.zoom == 5  # 24 rows x 4 dots x 5 = 480 >= 400; 4 would give 384
    out = render_grid(np.zeros((400, 400), np.int8), vp)
    assert len(out.lines) == 24
