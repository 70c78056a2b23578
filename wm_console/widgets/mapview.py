"""`MapView`: the operational map (occupancy grid in braille or ASCII, overlays, a cursor).

The map cursor is how a person "clicks the map": arrows or ``hjkl`` move it one character,
Enter (or a mouse click) selects the point under it (`MapView.CellSelected`). ``HJKL`` /
shift+arrows pan, ``+``/``-`` zoom, ``b`` toggles braille/ASCII, ``f`` follows the next robot,
``0`` fits the whole map, ``t`` toggles the snapshots' thumbnails (drawn when zoomed in, see
`wm_console.rendering.thumbnails`; the glyph otherwise). All drawing is
`wm_console.rendering`; this widget only keeps the viewport state, turns keys and clicks into
it, and has the thumbnails it is given decoded in a thread, once each (their glyphs are drawn
until then). A region being picked (`anchor`: its first corner) is drawn from that corner to
the cursor.

Only what changed is redrawn (Textual's line API): the map is composed into one `Text` per row
as a frame; after a change the new frame is compared with the one shown, row by row (text and
spans), and only the rows that differ are converted to `Strip`s and repainted; the others keep
their Strips. A new viewport (resize, zoom, pan, mode, fit) repaints the whole widget. Markers
or a map equal to those shown change nothing.

Before any map is held, and while nothing is drawn over it, the view is blank rows made without
numpy (`unknown_lines`): the console's first screen does not import it (issue 14); the first
map, marker or cursor does (`empty_grid`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from functools import cache
from typing import Self

from rich.text import Span, Text
from textual import events, work
from textual.binding import Binding, BindingType
from textual.content import Content
from textual.content import Span as ContentSpan
from textual.geometry import Region
from textual.message import Message
from textual.strip import Strip
from textual.style import Style as VisualStyle
from textual.visual import Visual
from textual.widget import Widget

from wm_console.rendering.grid import (
    MapMode,
    MapRender,
    Viewport,
    cell_to_char,
    cell_to_world,
    centered_on,
    char_block,
    char_to_cell,
    ensure_visible,
    fit_viewport,
    pan,
    render_grid,
    unknown_lines,
    world_to_cell,
    zoom_in,
    zoom_out,
)
from wm_console.rendering.overlay import (
    CellStyle,
    Cursor,
    Highlight,
    MapRow,
    Marker,
    MarkerKind,
    Thumbnail,
    compose_rows,
    map_spans,
    markers_at,
    place_marker,
    snapshots_at,
)
from wm_console.rendering.thumbnails import ThumbnailCache, decode_thumbnail, thumbnails_fit
from wm_console.services import GridView

ROBOT_KINDS = (MarkerKind.MAPPER, MarkerKind.SURVEYOR, MarkerKind.ROBOT)
# Before any map is held: 20 m x 20 m of unknown around the origin, so points can be picked.
EMPTY_SHAPE = (200, 200)
PICKING_STYLE = "on #005f87"  # the region being picked, from its first corner to the cursor
NO_MAP_HINT = " no map yet "
STYLE_CACHE_SIZE = 4096  # converted styles kept (thumbnails bring one or two per pixel pair)
Block = tuple[int, int, int, int]  # cells gx0, gy0, gx1, gy1 (inclusive)


@cache
def empty_grid() -> GridView:
    """The unknown grid shown before any map is held (made, with numpy, when first needed)."""
    import numpy as np

    cells = np.full(EMPTY_SHAPE, -1, dtype=np.int8)
    cells.flags.writeable = False
    return GridView(cells, 0.1, -10.0, -10.0, 16)


class MapView(Widget, can_focus=True):
    """The map with its markers; posts `CellSelected` and `CursorMoved`."""

    BINDINGS: list[BindingType] = [
        Binding("left,h", "cursor(-1, 0)", "Cursor", show=False, priority=True),
        Binding("right,l", "cursor(1, 0)", "Cursor", show=False, priority=True),
        Binding("up,k", "cursor(0, -1)", "Cursor", show=False, priority=True),
        Binding("down,j", "cursor(0, 1)", "Cursor", show=False, priority=True),
        Binding("shift+left,H", "pan(-4, 0)", "Pan", show=False, priority=True),
        Binding("shift+right,L", "pan(4, 0)", "Pan", show=False, priority=True),
        Binding("shift+up,K", "pan(0, -2)", "Pan", show=False, priority=True),
        Binding("shift+down,J", "pan(0, 2)", "Pan", show=False, priority=True),
        Binding("plus,equals_sign", "zoom(1)", "Zoom in", show=False, priority=True),
        Binding("minus", "zoom(-1)", "Zoom out", show=False, priority=True),
        Binding("b", "toggle_mode", "Braille/ASCII", show=False, priority=True),
        Binding("f", "follow", "Follow robot", show=False, priority=True),
        Binding("0", "fit", "Fit map", show=False, priority=True),
        Binding("t", "toggle_thumbnails", "Thumbnails", show=False, priority=True),
        Binding("enter", "select", "Select point", show=False, priority=True),
    ]

    class CellSelected(Message):
        """The person picked the point ``(x, y)`` (metres; cell ``(gx, gy)``) on the map."""

        def __init__(self, map_view: MapView, x: float, y: float, gx: int, gy: int) -> None:
            super().__init__()
            self.map_view = map_view
            self.x, self.y, self.gx, self.gy = x, y, gx, gy

        @property
        def control(self) -> MapView:
            return self.map_view

    class CursorMoved(Message):
        """The cursor moved to ``(x, y)`` (metres)."""

        def __init__(self, map_view: MapView, x: float, y: float) -> None:
            super().__init__()
            self.map_view = map_view
            self.x, self.y = x, y

    def __init__(self, *, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self._grid: GridView | None = None  # None: no map held (`empty_grid` is shown)
        self.has_map = False
        self.markers: tuple[Marker, ...] = ()
        self.highlights: tuple[Highlight, ...] = ()
        self.mode = MapMode.BRAILLE
        self.zoom = 1
        self.center: tuple[int, int] | None = None  # None: fit the map at the next render
        self.cursor: tuple[int, int] | None = None
        self.follow: str | None = None  # marker key of the robot followed
        self.thumbnails_on = True  # draw snapshots' thumbnails when the zoom leaves room
        self.thumbnail_data: Mapping[str, bytes] = {}  # JPEG thumbnails by snapshot key
        self.anchor: Block | None = None  # the first corner of a region being picked
        self._thumbnails = ThumbnailCache()
        self._decoding: set[str] = set()  # snapshot keys being decoded now
        # The frame shown: its rows, composed for `_frame_vp`, and their Strips (None: not
        # converted yet), made with `_strip_style` and the styles converted in `_styles`.
        self._lines: list[MapRow] = []
        self._strips: list[Strip | None] = []
        self._frame_vp: Viewport | None = None
        self._strip_style: VisualStyle | None = None
        self._styles: dict[CellStyle, VisualStyle] = {}
        self._stale = True  # the state changed since the frame was composed
        self._update_pending = False
        # The map drawn for a grid and view, with its spans, kept while only the overlays
        # change (a robot moving): (grid, viewport, render, spans).
        self._drawn: tuple[GridView, Viewport, MapRender, list[list[Span]]] | None = None
        self.repainted: tuple[int, ...] | None = None  # the rows last repainted (None: all)

    # -- model -------------------------------------------------------------------------------

    @property
    def grid(self) -> GridView:
        """The map shown (`empty_grid` before any is held)."""
        return self._grid if self._grid is not None else empty_grid()

    def _shape(self) -> tuple[int, int]:
        shape = self._grid.grid.shape if self._grid is not None else EMPTY_SHAPE
        return int(shape[0]), int(shape[1])

    def set_grid(self, grid: GridView | None) -> None:
        """Show a new copy of the map (None: no map held yet)."""
        if grid is None and not self.has_map:
            return
        new = grid if grid is not None else empty_grid()
        old = self.grid
        if (grid is not None) == self.has_map and _same_grid(new, old):
            return  # (the session gives a new copy each time: mostly the same cells)
        geometry_changed = (new.resolution, new.origin_x, new.origin_y, new.grid.shape) != (
            old.resolution,
            old.origin_x,
            old.origin_y,
            old.grid.shape,
        )
        if geometry_changed:
            if self.cursor is not None:
                self.cursor = world_to_cell(new, *cell_to_world(old, *self.cursor))
            empty = empty_grid()
            if old is empty or new is empty or new.resolution != old.resolution:
                self.center = None  # fit the (new) map at the next render
            elif self.center is not None:  # the map grew: keep the view where it was
                self.center = world_to_cell(new, *cell_to_world(old, *self.center))
        self._grid = grid
        self.has_map = grid is not None
        self._changed()

    def set_markers(
        self,
        markers: Sequence[Marker],
        highlights: Sequence[Highlight] = (),
        thumbnails: Mapping[str, bytes] | None = None,
    ) -> None:
        """What the map shows over the grid; `thumbnails`: JPEG thumbnails by snapshot key."""
        markers, highlights = tuple(markers), tuple(highlights)
        if (
            markers == self.markers
            and highlights == self.highlights
            and (thumbnails is None or thumbnails == self.thumbnail_data)
        ):
            return
        self.markers = markers
        self.highlights = highlights
        if thumbnails is not None:
            self.thumbnail_data = thumbnails
        if self.follow is not None:
            self._follow_now()
        self._changed()

    @property
    def cursor_world(self) -> tuple[float, float]:
        """The world point under the cursor (the view's centre when it has none yet)."""
        cell = self.cursor if self.cursor is not None else self._center_cell()
        return cell_to_world(self.grid, *cell)

    def move_cursor_to(self, x: float, y: float) -> None:
        """Put the cursor on world point ``(x, y)`` (and scroll it into view)."""
        self.cursor = world_to_cell(self.grid, x, y)
        self._reveal_cursor()
        self._changed()

    def viewport(self) -> Viewport:
        width, height = self.size.width, self.size.height
        if self.center is None:
            vp = fit_viewport(self._shape(), width, height, self.mode)
            if width and height:  # not laid out yet (a tab not shown): fit it once it is
                self.center, self.zoom = (vp.center_gx, vp.center_gy), vp.zoom
            return vp
        return Viewport(self.center[0], self.center[1], width, height, self.zoom, self.mode)

    def _center_cell(self) -> tuple[int, int]:
        vp = self.viewport()
        if vp.width == 0 or vp.height == 0:
            return vp.center_gx, vp.center_gy
        return char_to_cell(vp, vp.width // 2, vp.height // 2)

    def _set_viewport(self, vp: Viewport) -> None:
        self.center, self.zoom, self.mode = (vp.center_gx, vp.center_gy), vp.zoom, vp.mode

    def _reveal_cursor(self) -> None:
        if self.cursor is not None and self.size.width and self.size.height:
            self._set_viewport(ensure_visible(self.viewport(), *self.cursor))

    def _robots(self) -> list[Marker]:
        return [m for m in self.markers if m.kind in ROBOT_KINDS and m.key]

    def _follow_now(self) -> None:
        robot = next((m for m in self._robots() if m.key == self.follow), None)
        if robot is not None and self.size.width:
            vp = centered_on(self.viewport(), *world_to_cell(self.grid, robot.x, robot.y))
            self._set_viewport(vp)

    # -- rendering ---------------------------------------------------------------------------

    def render(self) -> Text:
        """The whole map as one `Text` (Textual paints it row by row: `render_line`)."""
        rows = self._compose_lines(self.viewport())
        return Text("\n").join(
            Text(line, spans=spans, no_wrap=True, end="") for line, spans in rows
        )

    def _compose_lines(self, vp: Viewport) -> list[MapRow]:
        """The map in `vp`, row by row."""
        if vp.width == 0 or vp.height == 0:
            return []
        cursor = Cursor(*self.cursor) if self.cursor is not None else None
        highlights = self.highlights
        picking = self.picking_region()
        if picking is not None:
            highlights = (*highlights, Highlight(*picking, style=PICKING_STYLE))
        lines: list[MapRow]
        if not self.has_map and not self.markers and not highlights and cursor is None:
            lines = [(line, []) for line in unknown_lines(vp)]  # what compose_rows gives
        else:
            lines = self._compose_rows(vp, highlights, cursor)
        if not self.has_map and lines:
            lines[0] = (NO_MAP_HINT, [Span(0, len(NO_MAP_HINT), "dim italic")])
        return lines

    def _compose_rows(
        self, vp: Viewport, highlights: Sequence[Highlight], cursor: Cursor | None
    ) -> list[MapRow]:
        grid, drawn = self.grid, self._drawn
        if drawn is None or drawn[0] is not grid or drawn[1] != vp:
            render = render_grid(grid.grid, vp)
            drawn = self._drawn = (grid, vp, render, map_spans(render))
        return compose_rows(
            drawn[2],
            vp,
            grid,
            self.markers,
            highlights,
            cursor,
            unicode=self.mode is MapMode.BRAILLE,
            thumbnails=self.shown_thumbnails(vp),
            base_spans=drawn[3],
        )

    def refresh(
        self, *regions: Region, repaint: bool = True, layout: bool = False,
        recompose: bool = False,
    ) -> Self:  # fmt: skip
        """As `Widget.refresh`; a whole repaint (Textual's or a caller's) composes the map
        again first, in case what it shows changed without `_changed`."""
        if repaint and not regions:
            self._stale = True
        return super().refresh(*regions, repaint=repaint, layout=layout, recompose=recompose)

    # Textual's `Widget` repaints a widget whole when it gains or loses the focus (a question
    # asked over the map: 14 kB to the terminal, twice). Nothing the map draws depends on the
    # focus; its border does, a style, which Textual repaints when it changes. These do what
    # Widget's handlers do, but that repaint.
    def _on_focus(self, event: events.Focus) -> None:
        event.prevent_default()  # (not Widget's handler)
        self.has_focus = True
        if self.parent is not None:
            self.parent.post_message(events.DescendantFocus(self))

    def _on_blur(self, event: events.Blur) -> None:
        event.prevent_default()
        self.has_focus = False
        if self.parent is not None:
            self.parent.post_message(events.DescendantBlur(self))

    def _changed(self) -> None:
        """What the map shows may have changed: compare and repaint once, after this event
        (several changes in one event compose the map once)."""
        self._stale = True
        if not self._update_pending:
            self._update_pending = True
            self.call_next(self._update_frame)

    def _update_frame(self) -> None:
        """Compose the frame; repaint the rows that differ from the one shown (all of them
        for a new viewport)."""
        self._update_pending = False
        if not self._stale:
            return
        changed = self._compose_frame()
        if changed is None:
            self.repainted = None
            super().refresh()
            return
        if changed:
            self.repainted = tuple(changed)
        width = self.size.width
        for y0, y1 in _runs(changed):
            super().refresh(Region(0, y0, width, y1 - y0))

    def _compose_frame(self) -> list[int] | None:
        """Make the frame the current state's: the rows that changed, None for all of them
        (a new viewport or no frame yet). Unchanged rows keep their Strips."""
        vp = self.viewport()
        lines = self._compose_lines(vp)
        self._stale = False
        old_vp, old = self._frame_vp, self._lines
        self._frame_vp = vp
        if old_vp != vp or len(old) != len(lines):
            self._lines, self._strips = lines, [None] * len(lines)
            return None
        changed = [y for y, (a, b) in enumerate(zip(old, lines, strict=True)) if a != b]
        for y in changed:
            old[y] = lines[y]
            self._strips[y] = None
        return changed

    def render_line(self, y: int) -> Strip:
        """Row `y` of the frame as a Strip, converted once while the row stays the same."""
        frame = self._frame_vp
        if self._stale or frame is None or (frame.width, frame.height) != tuple(self.size):
            # Painted before `_update_frame` ran (a whole repaint, a new size; the viewport's
            # other parts change only through `_changed`): compose now; rows that changed but
            # are not painted in this pass are repainted after it.
            changed = self._compose_frame()
            if changed is None:
                self.repainted = None
            elif changed:
                width = self.size.width
                regions = [Region(0, y0, width, y1 - y0) for y0, y1 in _runs(changed)]
                self.call_later(super().refresh, *regions)
        style = self.visual_style
        if style != self._strip_style or self.text_selection is not None:
            self._strips = [None] * len(self._lines)
            self._strip_style = style if self.text_selection is None else None
            self._styles.clear()  # (a new theme)
        width = self.size.width
        if not 0 <= y < len(self._lines):
            return Strip.blank(width, style.rich_style)
        strip = self._strips[y]
        if strip is None:
            line, spans = self._lines[y]
            content_spans = [ContentSpan(a, b, self._content_style(s)) for a, b, s in spans]
            # (as `Content.from_rich_text` would, with each style converted once)
            content = Content(line, content_spans, strip_control_codes=False)
            strips = Visual.to_strips(self, content, width, 1, style)
            # (made as row 0: the offsets text selection reads are put right)
            strip = (
                strips[0].apply_offsets(0, y) if strips else Strip.blank(width, style.rich_style)
            )
            self._strips[y] = strip
        return strip

    def _content_style(self, style: CellStyle) -> VisualStyle:
        """A rich style (or its text) as Textual's, converted once."""
        converted = self._styles.get(style)
        if converted is None:
            if len(self._styles) >= STYLE_CACHE_SIZE:
                self._styles.clear()
            rich_style = self.app.console.get_style(style) if isinstance(style, str) else style
            converted = VisualStyle.from_rich_style(rich_style, self.app.ansi_theme)
            self._styles[style] = converted
        return converted

    def shown_thumbnails(self, vp: Viewport | None = None) -> dict[str, Thumbnail]:
        """The thumbnails drawn now, by snapshot key: none unless they are on and the zoom
        leaves room; those not decoded yet are sent to be (their glyphs are drawn meanwhile)."""
        vp = self.viewport() if vp is None else vp
        if not self.thumbnails_on or not self.thumbnail_data or not thumbnails_fit(vp):
            return {}
        shown: dict[str, Thumbnail] = {}
        missing: dict[str, bytes] = {}
        for m in self.markers:
            data = self.thumbnail_data.get(m.key) if m.kind is MarkerKind.SNAPSHOT else None
            if not data or place_marker(vp, self.grid, m) is None:
                continue
            known, thumb = self._thumbnails.lookup(m.key, data)
            if thumb is not None:
                shown[m.key] = thumb
            elif not known and m.key not in self._decoding:
                missing[m.key] = data
        if missing:
            self._decoding.update(missing)
            self._decode(missing)
        return shown

    @work(thread=True, group="thumbnails", exit_on_error=False)
    def _decode(self, wanted: dict[str, bytes]) -> None:
        done = [(key, data, decode_thumbnail(data)) for key, data in wanted.items()]
        self.app.call_from_thread(self._decoded, done)  # (the app ended meanwhile: no-op)

    def _decoded(self, done: list[tuple[str, bytes, Thumbnail | None]]) -> None:
        for key, data, thumb in done:
            self._thumbnails.store(key, data, thumb)
            self._decoding.discard(key)
        self._changed()

    def cursor_block(self) -> Block:
        """The cells under the cursor's character (the view's centre when it has none)."""
        vp = self.viewport()
        cell = self.cursor if self.cursor is not None else self._center_cell()
        at = cell_to_char(vp, *cell)
        if at is None:
            return (*cell, *cell)
        return char_block(vp, *at)

    def set_anchor(self, anchor: Block | None) -> None:
        """Draw the region from `anchor` (a first corner's cells) to the cursor; None stops."""
        self.anchor = anchor
        self._changed()

    def picking_region(self) -> Block | None:
        """The cells from the anchor to the cursor's character, None when not picking."""
        if self.anchor is None:
            return None
        a, b = self.anchor, self.cursor_block()
        return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])

    def markers_under(self, col: int, row: int) -> list[Marker]:
        """What is drawn at character ``(col, row)``: the markers there (highest priority
        first), then the snapshots whose glyph or thumbnail is there (wherever it moved)."""
        vp = self.viewport()
        unicode = self.mode is MapMode.BRAILLE
        found = [
            m for m in markers_at(vp, self.grid, self.markers, col, row)
            if m.kind is not MarkerKind.SNAPSHOT
        ]  # fmt: skip
        thumbs = self.shown_thumbnails(vp)
        found += snapshots_at(vp, self.grid, self.markers, col, row, thumbs, unicode)
        return found

    # -- actions -----------------------------------------------------------------------------

    def action_cursor(self, dcol: int, drow: int) -> None:
        vp = self.viewport()
        if self.cursor is None:
            self.cursor = self._center_cell()
        at = cell_to_char(vp, *self.cursor)
        if at is None and vp.width and vp.height:  # off view: start from the middle of it
            self.cursor = self._center_cell()
        gx, gy = self.cursor
        self.cursor = (gx + dcol * vp.cell_w, gy - drow * vp.cell_h)
        self.follow = None
        self._reveal_cursor()
        self._changed()
        self.post_message(self.CursorMoved(self, *self.cursor_world))

    def action_pan(self, dcol: int, drow: int) -> None:
        self.follow = None
        self._set_viewport(pan(self.viewport(), dcol, drow))
        self._changed()

    def action_zoom(self, direction: int) -> None:
        vp = self.viewport()
        self._set_viewport(zoom_in(vp) if direction > 0 else zoom_out(vp))
        if self.cursor is not None:
            self._reveal_cursor()
        self._changed()

    def action_toggle_mode(self) -> None:
        vp = self.viewport()
        mode = MapMode.ASCII if self.mode is MapMode.BRAILLE else MapMode.BRAILLE
        self._set_viewport(replace(vp, mode=mode))
        self._changed()

    def action_toggle_thumbnails(self) -> None:
        self.thumbnails_on = not self.thumbnails_on
        if not self.thumbnails_on:
            self.notify("snapshot thumbnails off: t shows them", timeout=2)
        elif thumbnails_fit(self.viewport()):
            self.notify("snapshot thumbnails on", timeout=2)
        else:
            self.notify("snapshot thumbnails on: zoom in (+) to see them", timeout=2)
        self._changed()

    def action_fit(self) -> None:
        self.center = None
        self.follow = None
        self._changed()

    def action_follow(self) -> None:
        """Follow the next robot on the map (after the last one: stop following)."""
        robots = self._robots()
        keys = [m.key for m in robots]
        if not keys:
            self.follow = None
            self.notify("no robot on the map to follow", severity="warning")
            return
        if self.follow in keys:
            index = keys.index(self.follow) + 1
            self.follow = keys[index] if index < len(keys) else None
        else:
            self.follow = keys[0]
        if self.follow is not None:
            name = next(m.label or m.key for m in robots if m.key == self.follow)
            self.notify(f"following {name}", timeout=2)
            self._follow_now()
        else:
            self.notify("not following a robot", timeout=2)
        self._changed()

    def select_point(self) -> tuple[float, float, int, int]:
        """The point under the cursor, ``(x, y, gx, gy)`` (the view's centre puts the cursor
        there when it has none): what Enter selects. Screens that must act on Enter before
        the next key is read call this instead of waiting for `CellSelected`."""
        if self.cursor is None:
            self.cursor = self._center_cell()
        x, y = self.cursor_world
        self._changed()
        return x, y, *self.cursor

    def action_select(self) -> None:
        self.post_message(self.CellSelected(self, *self.select_point()))

    # -- mouse -------------------------------------------------------------------------------

    def on_click(self, event: events.Click) -> None:
        offset = event.get_content_offset(self)
        if offset is None:
            return
        vp = self.viewport()
        if not vp.contains_char(offset.x, offset.y):
            return
        self.focus()
        self.cursor = char_to_cell(vp, offset.x, offset.y)
        self.follow = None
        self._changed()
        x, y = self.cursor_world
        self.post_message(self.CellSelected(self, x, y, *self.cursor))

    def on_mouse_scroll_up(self, event: events.MouseScrollUp) -> None:
        event.stop()
        self.action_zoom(1)

    def on_mouse_scroll_down(self, event: events.MouseScrollDown) -> None:
        event.stop()
        self.action_zoom(-1)

    def on_resize(self, event: events.Resize) -> None:
        self._changed()


def _same_grid(a: GridView, b: GridView) -> bool:
    """The same geometry and cells (an array comparison: well under a millisecond for the
    maps a team holds, against a few for composing the map)."""
    import numpy as np

    return (a.resolution, a.origin_x, a.origin_y, a.tile_size) == (
        b.resolution,
        b.origin_x,
        b.origin_y,
        b.tile_size,
    ) and (a.grid is b.grid or (a.grid.shape == b.grid.shape and np.array_equal(a.grid, b.grid)))


def _runs(rows: Sequence[int]) -> list[tuple[int, int]]:
    """Ascending `rows` as runs of consecutive rows ``(first, last + 1)``."""
    runs: list[tuple[int, int]] = []
    for y in rows:
        if runs and runs[-1][1] == y:
            runs[-1] = (runs[-1][0], y + 1)
        else:
            runs.append((y, y + 1))
    return runs
