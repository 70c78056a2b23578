"""Snapshot thumbnails on the map (issue 14, point 6): a snapshot's JPEG thumbnail decoded once
into a few half-block characters, drawn beside its snapshot when the map is zoomed in (``t``
toggles them), the glyph otherwise, never hidden under the robot that took it; the decoding
runs in a thread, never where the map is drawn.

Real JPEGs (made by `wmds.services.snapshots.SnapshotStore`, pillow), a real `MapView` in a
headless app, and the commander's console over the in-memory stores of tests/console/fakes.py
(the fixed team, whose surveyor stands where it took its snapshot)."""

from __future__ import annotations

import io
import threading

import numpy as np
import pytest
from PIL import Image
from textual.app import App, ComposeResult

from tests.console.fakes import FakeStore, sample_image
from tests.console.test_app import until
from tests.console.test_feedback import commander_app
from wm_console.rendering.grid import MapMode, Viewport, char_to_cell
from wm_console.rendering.overlay import Marker, MarkerKind
from wm_console.rendering.thumbnails import (
    THUMB_COLS,
    THUMB_ROWS,
    ThumbnailCache,
    decode_thumbnail,
    thumbnails_fit,
)
from wm_console.screens.snapshot import SnapshotViewer
from wm_console.services import GridView
from wm_console.widgets import mapview
from wm_console.widgets.mapview import MapView
from wmds.services.snapshots import SnapshotStore

HALF = "▀"


def thumb_jpeg() -> bytes:
    """The thumbnail a robot's snapshot carries (160 x 120, made by the snapshot store)."""
    robot = FakeStore("surveyor-01", "surveyor", "robot")
    shot = SnapshotStore(robot).store(sample_image().resize((640, 480)), x=1.0, y=2.0, heading=0.0)
    return shot.thumb


def jpeg(image: Image.Image) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, "JPEG", quality=90)
    return buffer.getvalue()


def test_a_thumbnail_becomes_a_few_half_blocks_of_its_colours() -> None:
    left_red = Image.new("RGB", (160, 120), (0, 0, 255))
    left_red.paste((255, 0, 0), (0, 0, 80, 120))
    thumb = decode_thumbnail(jpeg(left_red))
    assert thumb is not None
    assert (thumb.width, thumb.height) == (8, 3)  # 160 x 120 fitted into 8 x 8 pixels: 8 x 6
    assert thumb.width <= THUMB_COLS and thumb.height <= THUMB_ROWS
    first, last = thumb.rows[1][0], thumb.rows[1][-1]
    assert first.color is not None and last.color is not None and first.bgcolor is not None
    r, g, b = first.color.get_truecolor()
    assert r > 200 and g < 60 and b < 60  # upper pixel red on the left
    r, g, b = last.color.get_truecolor()
    assert b > 200 and r < 60  # blue on the right
    made = decode_thumbnail(thumb_jpeg())
    assert made is not None and made.height == 3


def test_what_is_not_a_readable_jpeg_stays_a_glyph() -> None:
    png = io.BytesIO()
    Image.new("RGB", (16, 16)).save(png, "PNG")
    assert decode_thumbnail(png.getvalue()) is None
    assert decode_thumbnail(b"\xff\xd8\xff\xe0 not really") is None
    assert decode_thumbnail(b"") is None
    huge = jpeg(Image.new("RGB", (2600, 1600), (10, 10, 10)))  # 4.16 million pixels
    assert decode_thumbnail(huge) is None


def test_the_cache_decodes_each_snapshot_once() -> None:
    cache = ThumbnailCache(size=2)
    data = thumb_jpeg()
    assert cache.lookup("s1", data) == (False, None)
    first = cache.get("s1", data)
    assert first is not None and cache.lookup("s1", data) == (True, first)
    assert cache.get("s1", data) is first  # not decoded again
    other = jpeg(Image.new("RGB", (40, 30), (0, 255, 0)))
    assert cache.get("s1", other) is not first  # the bytes changed: decoded again
    cache.get("s2", data)
    cache.get("s3", b"junk")  # remembered as none
    assert len(cache) == 2 and cache.lookup("s3", b"junk") == (True, None)
    assert cache.lookup("s1", other) == (False, None)  # the least recently used went


def test_thumbnails_only_when_zoomed_in_in_braille() -> None:
    assert thumbnails_fit(Viewport(0, 0, 80, 20, zoom=1))
    assert not thumbnails_fit(Viewport(0, 0, 80, 20, zoom=2))
    assert not thumbnails_fit(Viewport(0, 0, 80, 20, zoom=1, mode=MapMode.ASCII))


class MapApp(App[None]):
    def compose(self) -> ComposeResult:
        yield MapView(id="map")


GRID = GridView(np.zeros((60, 100), dtype=np.int8), 0.1, 0.0, 0.0, 16)


def drawn(view: MapView) -> str:
    return view.render().plain


async def test_the_map_view_decodes_in_a_thread_and_draws_beside_the_snapshot(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    threads: list[str] = []
    decode = mapview.decode_thumbnail

    def recording(data: bytes) -> object:
        threads.append(threading.current_thread().name)
        return decode(data)

    monkeypatch.setattr(mapview, "decode_thumbnail", recording)
    app = MapApp()
    async with app.run_test(size=(60, 20)) as pilot:
        view = app.query_one(MapView)
        view.set_grid(GRID)
        shot = Marker(MarkerKind.SNAPSHOT, 5.0, 3.0, key="s1")
        robot = Marker(MarkerKind.SURVEYOR, 5.0, 3.0, heading=0.0, key="r1")
        view.set_markers([robot, shot], (), {"s1": thumb_jpeg()})
        await pilot.pause()
        assert view.viewport().zoom == 1  # 100 x 60 cells fit at zoom 1
        await until(pilot, lambda: HALF in drawn(view))
        assert threads and threading.main_thread().name not in threads
        rows = drawn(view).splitlines()
        (row,) = [r for r in rows if "S" in r]
        assert "S→" in row  # the robot and its arrow stay in sight
        assert sum(r.count(HALF) for r in rows) == 8 * 3
        # Drawn again (a new map copy, the same snapshot): never decoded again.
        view.set_grid(GRID)
        view.set_markers([robot, shot], (), {"s1": thumb_jpeg()})
        await pilot.pause()
        assert HALF in drawn(view) and len(threads) == 1

        await pilot.press("t")  # toggled off: the glyph, beside the robot
        assert HALF not in drawn(view) and "◘S→" in drawn(view)
        await pilot.press("t", "minus")  # on again, zoomed out: the glyph
        assert view.viewport().zoom == 2
        assert HALF not in drawn(view) and "◘S→" in drawn(view)


async def test_the_commanders_map_shows_the_surveyors_snapshot_beside_it() -> None:
    app, _ = commander_app()  # the surveyor stands where it took snap-0001
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        view = app.screen.query_one(MapView)
        assert view.viewport().zoom == 2  # the fitted view: glyphs
        row = next(r for r in drawn(view).splitlines() if "S" in r)
        assert "S◘" in row  # the glyph moved east of the robot, not under it
        await pilot.press("plus")  # zoomed in: the thumbnail, beside the robot
        await until(pilot, lambda: HALF in drawn(view))
        rows = drawn(view).splitlines()
        assert any("S" in r for r in rows)
        assert sum(r.count(HALF) for r in rows) == 8 * 3
        # Enter on the image opens the snapshot, as on its glyph.
        row, line = next((r, text) for r, text in enumerate(rows) if HALF in text)
        view.cursor = char_to_cell(view.viewport(), line.index(HALF), row)
        await pilot.press("enter")
        assert isinstance(app.screen, SnapshotViewer)
        assert app.screen.shot.snapshot_id == "snap-0001"
        await pilot.press("escape", "t")
        assert HALF not in drawn(view)
