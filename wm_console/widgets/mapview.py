"""`MapView`: the operational map (occupancy grid in braille or ASCII, overlays, a cursor).

The map cursor is how a person "clicks the map": arrows or ``hjkl`` move it one character,
Enter (or a mouse click) selects the point under it (`MapView.CellSelected`). ``HJKL`` /
shift+arrows pan, ``+``/``-`` zoom, ``b`` toggles braille/ASCII, ``f`` follows the next robot,
``0`` fits the whole map. All drawing is `wm_console.rendering`; this widget only keeps the
viewport state and turns keys and clicks into it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from rich.text import Text
from textual import events
from textual.binding import Binding, BindingType
from textual.message import Message
from textual.widget import Widget

from wm_console.rendering.grid import (
    MapMode,
    Viewport,
    cell_to_char,
    cell_to_world,
    centered_on,
    char_to_cell,
    ensure_visible,
    fit_viewport,
    pan,
    render_grid,
    world_to_cell,
    zoom_in,
    zoom_out,
)
from wm_console.rendering.overlay import Cursor, Highlight, Marker, MarkerKind, compose_map
from wm_console.services import GridView

ROBOT_KINDS = (MarkerKind.MAPPER, MarkerKind.SURVEYOR, MarkerKind.ROBOT)
# Before any map is held: 20 m x 20 m of unknown around the origin, so points can be picked.
EMPTY_GRID = GridView(np.full((200, 200), -1, dtype=np.int8), 0.1, -10.0, -10.0, 16)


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
        self.grid: GridView = EMPTY_GRID
        self.has_map = False
        self.markers: tuple[Marker, ...] = ()
        self.highlights: tuple[Highlight, ...] = ()
        self.mode = MapMode.BRAILLE
        self.zoom = 1
        self.center: tuple[int, int] | None = None  # None: fit the map at the next render
        self.cursor: tuple[int, int] | None = None
        self.follow: str | None = None  # marker key of the robot followed

    # -- model -------------------------------------------------------------------------------

    def set_grid(self, grid: GridView | None) -> None:
        """Show a new copy of the map (None: no map held yet)."""
        new = grid if grid is not None else EMPTY_GRID
        old = self.grid
        geometry_changed = (new.resolution, new.origin_x, new.origin_y, new.grid.shape) != (
            old.resolution,
            old.origin_x,
            old.origin_y,
            old.grid.shape,
        )
        if geometry_changed:
            if self.cursor is not None:
                self.cursor = world_to_cell(new, *cell_to_world(old, *self.cursor))
            if old is EMPTY_GRID or new is EMPTY_GRID or new.resolution != old.resolution:
                self.center = None  # fit the (new) map at the next render
            elif self.center is not None:  # the map grew: keep the view where it was
                self.center = world_to_cell(new, *cell_to_world(old, *self.center))
        self.grid = new
        self.has_map = grid is not None
        self.refresh()

    def set_markers(self, markers: Sequence[Marker], highlights: Sequence[Highlight] = ()) -> None:
        self.markers = tuple(markers)
        self.highlights = tuple(highlights)
        if self.follow is not None:
            self._follow_now()
        self.refresh()

    @property
    def cursor_world(self) -> tuple[float, float]:
        """The world point under the cursor (the view's centre when it has none yet)."""
        cell = self.cursor if self.cursor is not None else self._center_cell()
        return cell_to_world(self.grid, *cell)

    def move_cursor_to(self, x: float, y: float) -> None:
        """Put the cursor on world point ``(x, y)`` (and scroll it into view)."""
        self.cursor = world_to_cell(self.grid, x, y)
        self._reveal_cursor()
        self.refresh()

    def viewport(self) -> Viewport:
        width, height = self.size.width, self.size.height
        if self.center is None:
            vp = fit_viewport(self.grid.grid.shape, width, height, self.mode)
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
        vp = self.viewport()
        if vp.width == 0 or vp.height == 0:
            return Text("")
        cursor = Cursor(*self.cursor) if self.cursor is not None else None
        lines = compose_map(
            render_grid(self.grid.grid, vp),
            vp,
            self.grid,
            self.markers,
            self.highlights,
            cursor,
            unicode=self.mode is MapMode.BRAILLE,
        )
        if not self.has_map and lines:
            hint = " no map yet "
            lines[0] = Text(hint, style="dim italic", no_wrap=True, end="")
        return Text("\n").join(lines)

    # -- actions -----------------------------------------------------------------------------

    def action_cursor(self, dcol: int, drow: int) -> None:
        vp = self.viewport()
        if self.cursor is None:
            self.cursor = self._center_cell()
        at = cell_to_char(vp, *self.cursor)
        if at is None:  # off view: start from the middle of the view
            self.cursor = self._center_cell()
        gx, gy = self.cursor
        self.cursor = (gx + dcol * vp.cell_w, gy - drow * vp.cell_h)
        self.follow = None
        self._reveal_cursor()
        self.refresh()
        self.post_message(self.CursorMoved(self, *self.cursor_world))

    def action_pan(self, dcol: int, drow: int) -> None:
        self.follow = None
        self._set_viewport(pan(self.viewport(), dcol, drow))
        self.refresh()

    def action_zoom(self, direction: int) -> None:
        vp = self.viewport()
        self._set_viewport(zoom_in(vp) if direction > 0 else zoom_out(vp))
        if self.cursor is not None:
            self._reveal_cursor()
        self.refresh()

    def action_toggle_mode(self) -> None:
        vp = self.viewport()
        mode = MapMode.ASCII if self.mode is MapMode.BRAILLE else MapMode.BRAILLE
        self._set_viewport(replace(vp, mode=mode))
        self.refresh()

    def action_fit(self) -> None:
        self.center = None
        self.follow = None
        self.refresh()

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
        self.refresh()

    def select_point(self) -> tuple[float, float, int, int]:
        """The point under the cursor, ``(x, y, gx, gy)`` (the view's centre puts the cursor
        there when it has none): what Enter selects. Screens that must act on Enter before
        the next key is read call this instead of waiting for `CellSelected`."""
        if self.cursor is None:
            self.cursor = self._center_cell()
        x, y = self.cursor_world
        self.refresh()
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
        self.refresh()
        x, y = self.cursor_world
        self.post_message(self.CellSelected(self, x, y, *self.cursor))

    def on_mouse_scroll_up(self, event: events.MouseScrollUp) -> None:
        event.stop()
        self.action_zoom(1)

    def on_mouse_scroll_down(self, event: events.MouseScrollDown) -> None:
        event.stop()
        self.action_zoom(-1)

    def on_resize(self, event: events.Resize) -> None:
        self.refresh()
