"""The map redraws only what changed (issue 14, point 2): `MapView` paints row by row (Textual's
line API), keeps the Strips of the rows that did not change, repaints only the rows a change
touches, the whole map for a new viewport (zoom, resize), and nothing at all for markers or a
map equal to those shown. The rows it paints are those Textual makes of the whole map's Text.

A real `MapView` in a headless Textual app; the rows repainted are those the widget records
(`MapView.repainted`), the Strips kept are checked by identity."""

from __future__ import annotations

import numpy as np
from textual.app import App, ComposeResult
from textual.strip import Strip
from textual.visual import Visual, visualize

from tests.console.test_app import until
from wm_console.rendering.grid import MapMode, render_grid
from wm_console.rendering.overlay import Highlight, Marker, MarkerKind, compose_rows, place_marker
from wm_console.services import GridView
from wm_console.widgets.mapview import MapView

SIZE = (62, 22)  # the map's content: 60 x 20 (a round border)


class MapApp(App[None]):
    CSS = "MapView { border: round $primary; }"  # as the console's: rows are inside a border

    def compose(self) -> ComposeResult:
        yield MapView(id="map")


def room() -> GridView:
    """A 6 m x 4 m room (0.1 m cells): free inside, walls around."""
    cells = np.zeros((40, 60), dtype=np.int8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 100
    return GridView(cells, 0.1, 0.0, 0.0, 16)


def painted(view: MapView) -> list[Strip]:
    return [view.render_line(y) for y in range(view.size.height)]


def row_of(view: MapView, marker: Marker) -> int:
    at = place_marker(view.viewport(), view.grid, marker)
    assert at is not None
    return at[1]


async def test_a_marker_moved_repaints_only_the_rows_it_left_and_entered() -> None:
    app = MapApp()
    async with app.run_test(size=SIZE) as pilot:
        view = app.query_one(MapView)
        view.set_grid(room())
        robot = Marker(MarkerKind.MAPPER, 1.0, 1.0, key="r1")  # no heading: one character
        poi = Marker(MarkerKind.POI, 4.0, 3.0, label="1", key="p1")
        view.set_markers([robot, poi])
        await pilot.pause()
        before = painted(view)
        moved = Marker(MarkerKind.MAPPER, 3.0, 2.5, key="r1")
        old_row, new_row = row_of(view, robot), row_of(view, moved)
        assert old_row != new_row
        view.set_markers([moved, poi])
        await pilot.pause()
        assert view.repainted == tuple(sorted({old_row, new_row}))
        after = painted(view)
        for y, (a, b) in enumerate(zip(before, after, strict=True)):
            if y in (old_row, new_row):
                assert a is not b and a != b
            else:
                assert a is b  # converted once, kept
        assert "M" in after[new_row].text and "M" not in after[old_row].text
        # What Textual paints (its cache of the widget's lines, in the border): the moved rows.
        shown = [s.text for s in view.render_lines(view.outer_size.region)]
        assert "M" in shown[1 + new_row] and "M" not in shown[1 + old_row]

        # Within one row: that row only; a cell of the map changed: the row it is drawn in.
        view.set_markers([Marker(MarkerKind.MAPPER, 3.5, 2.5, key="r1"), poi])
        await pilot.pause()
        assert view.repainted == (new_row,)
        cells = view.grid.grid.copy()
        cells[20, 30] = 100
        view.set_grid(GridView(cells, 0.1, 0.0, 0.0, 16))
        await pilot.pause()
        assert view.repainted is not None and len(view.repainted) == 1


async def test_a_zoom_a_pan_or_a_resize_repaints_the_whole_map() -> None:
    app = MapApp()
    async with app.run_test(size=SIZE) as pilot:
        view = app.query_one(MapView)
        view.set_grid(room())
        view.set_markers([Marker(MarkerKind.MAPPER, 1.0, 1.0, key="r1")])
        view.focus()
        await pilot.pause()
        for keys in (["minus"], ["plus"], ["L"], ["b"]):
            before = painted(view)
            view.repainted = ()
            await pilot.press(*keys)
            await pilot.pause()
            assert view.repainted is None, keys
            after = painted(view)
            assert all(a is not b for a, b in zip(before, after, strict=False))
        view.repainted = ()
        await pilot.resize_terminal(80, 30)
        await until(pilot, lambda: view.size.height == 28)
        await pilot.pause()
        assert view.repainted is None
        assert len(painted(view)) == 28 and all(s.cell_length == 78 for s in painted(view))


async def test_markers_or_a_map_equal_to_those_shown_change_nothing() -> None:
    app = MapApp()
    async with app.run_test(size=SIZE) as pilot:
        view = app.query_one(MapView)
        view.set_grid(room())
        robot = Marker(MarkerKind.MAPPER, 1.0, 1.0, heading=0.5, key="r1")
        tint = Highlight(10, 10, 20, 20, text="wet")
        view.set_markers([robot], [tint], {})
        await pilot.pause()
        before = painted(view)
        view.repainted = (-1,)  # what nothing repainted leaves
        # The session gives new copies each time: equal markers, an equal copy of the map.
        view.set_markers([Marker(MarkerKind.MAPPER, 1.0, 1.0, heading=0.5, key="r1")], [tint], {})
        copy = room()
        view.set_grid(GridView(copy.grid.copy(), 0.1, 0.0, 0.0, 16))
        assert not view._stale and not view._update_pending  # nothing to compose
        await pilot.pause()
        assert view.repainted == (-1,)
        assert all(a is b for a, b in zip(before, painted(view), strict=True))


async def test_the_rows_painted_are_those_textual_makes_of_the_whole_map() -> None:
    app = MapApp()
    async with app.run_test(size=SIZE) as pilot:
        view = app.query_one(MapView)
        assert "no map yet" in painted(view)[0].text
        view.set_grid(room())
        markers = [
            Marker(MarkerKind.MAPPER, 1.0, 1.0, heading=0.5, key="r1"),
            Marker(MarkerKind.POI, 4.0, 3.0, label="12", key="p1"),
            Marker(MarkerKind.HAZARD, 2.0, 3.0, key="h1"),
            Marker(MarkerKind.SNAPSHOT, 1.0, 1.0, key="s1"),
        ]
        view.set_markers(markers, [Highlight(10, 10, 20, 20, text="wet\x07", fill="x")])
        view.move_cursor_to(2.5, 2.0)
        await pilot.pause()
        width, height = view.size
        whole = Visual.to_strips(
            view, visualize(view, view.render()), width, height, view.visual_style
        )
        assert painted(view) == whole
        assert "\x07" not in "".join(s.text for s in painted(view))  # (a control character)


async def test_the_blank_map_before_any_is_held_is_the_unknown_grid_drawn() -> None:
    """Before a map is held, with nothing over it, the widget draws blank rows made without
    numpy (the console's first screen does not import it: tests/console/test_startup.py);
    they are the rows of the unknown grid drawn as soon as something is over it (a marker
    out of view: nothing of it shows), in braille and in ASCII."""
    app = MapApp()
    async with app.run_test(size=SIZE) as pilot:
        view = app.query_one(MapView)
        view.focus()
        for keys in ([], ["b"]):  # braille, then ASCII
            await pilot.press(*keys)
            view.set_markers([])
            await pilot.pause()
            blank = painted(view)
            assert "no map yet" in blank[0].text
            view.set_markers([Marker(MarkerKind.MAPPER, 500.0, 500.0, key="far")])
            await pilot.pause()
            assert painted(view) == blank, keys


async def test_the_map_drawn_is_kept_while_only_markers_move_and_redone_for_a_new_map() -> None:
    """A robot moving recomposes the markers over the map drawn before (not the map: most of
    composing a frame); a new copy of the map with other cells, or a new view, is drawn anew."""
    app = MapApp()
    async with app.run_test(size=SIZE) as pilot:
        view = app.query_one(MapView)
        view.set_grid(room())
        robot = Marker(MarkerKind.MAPPER, 1.0, 1.0, heading=0.5, key="r1")
        view.set_markers([robot])
        await pilot.pause()

        def expected() -> list[tuple[str, list[object]]]:
            vp = view.viewport()
            fresh = compose_rows(
                render_grid(view.grid.grid, vp), vp, view.grid, view.markers,
                unicode=vp.mode is MapMode.BRAILLE,
            )  # fmt: skip
            return [(line, list(spans)) for line, spans in fresh]

        kept = view._drawn
        view.set_markers([Marker(MarkerKind.MAPPER, 3.0, 2.5, heading=1.0, key="r1")])
        await pilot.pause()
        assert view._drawn is kept  # the map itself was not drawn again
        assert view._lines == expected()

        walled = room().grid.copy()
        walled[20, 5:55] = 100  # a new wall across the room
        view.set_grid(GridView(walled, 0.1, 0.0, 0.0, 16))
        await pilot.pause()
        assert view._drawn is not kept
        assert view._lines == expected()
        await pilot.press("b")  # a new view (ASCII): drawn anew too
        await pilot.pause()
        assert view._lines == expected()
