"""Synthetic camera: ray casting, objects in view shown, occluded or behind ones not, JPEGs."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from wm_robots.camera import (
    CameraConfig,
    CameraObject,
    cast_rays,
    render,
    render_view,
    thumbnail,
    to_jpeg,
    visible_objects,
)

# A 10 m x 10 m room with a 6 m wall across the middle at x = 5 (from y = 2 to y = 8).
ROOM = [
    ((0.0, 0.0), (10.0, 0.0)),
    ((10.0, 0.0), (10.0, 10.0)),
    ((10.0, 10.0), (0.0, 10.0)),
    ((0.0, 10.0), (0.0, 0.0)),
    ((5.0, 2.0), (5.0, 8.0)),
]
RED = (220, 30, 30)
BLUE = (30, 40, 220)
GREEN = (30, 200, 40)


def colour_fraction(img: Image.Image, rgb: tuple[int, int, int], box=None, tol: int = 60) -> float:
    """Share of pixels (in `box` = (x0, y0, x1, y1) if given) close to `rgb`, hue-wise: each channel
    within `tol` after scaling the pixel to the colour's brightness (shading keeps the hue)."""
    a = np.asarray(img.crop(box) if box else img, dtype=np.float64).reshape(-1, 3)
    target = np.asarray(rgb, dtype=np.float64)
    scale = target.sum() / np.maximum(a.sum(axis=1, keepdims=True), 1.0)
    close = np.all(np.abs(a * scale - target) <= tol, axis=1) & (a.max(axis=1) > 60)
    return float(close.mean())


def test_cast_rays_against_known_geometry() -> None:
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.atan2(1.0, 4.0)])
    d, idx = cast_rays((1.0, 5.0), angles, ROOM)
    assert d[0] == pytest.approx(4.0) and idx[0] == 4  # the middle wall
    assert d[1] == pytest.approx(5.0) and idx[1] == 2
    assert d[2] == pytest.approx(1.0) and idx[2] == 3
    assert d[3] == pytest.approx(5.0) and idx[3] == 0
    assert d[4] == pytest.approx(math.hypot(4.0, 1.0))
    d, idx = cast_rays((1.0, 5.0), np.array([0.0]), ROOM, max_range=3.0)
    assert math.isinf(d[0]) and idx[0] == -1
    d, idx = cast_rays((0.0, 0.0), np.array([0.0, 1.0]), [])
    assert np.all(np.isinf(d))


def test_object_in_view_is_drawn_in_its_colour() -> None:
    cfg = CameraConfig(width=320, height=240, fov_deg=60)
    objs = [{"id": "barrel", "x": 3.0, "y": 5.0, "radius": 0.3, "colour": RED, "shape": "circle"}]
    view = render_view((1.0, 5.0, 0.0), ROOM, objs, cfg)
    assert view.image.size == (320, 240) and view.image.mode == "RGB"
    assert view.visible.get("barrel", 0) > 500
    # straight ahead: in the centre region, absent from the left and right edges
    assert colour_fraction(view.image, RED, (130, 80, 190, 160)) > 0.5
    assert colour_fraction(view.image, RED, (0, 0, 60, 240)) == 0.0
    assert colour_fraction(view.image, RED, (260, 0, 320, 240)) == 0.0
    assert visible_objects((1.0, 5.0, 0.0), ROOM, objs, cfg) == ["barrel"]
    # the wall ahead at 4 m fills the columns: its depth is what was cast
    assert view.wall_depth[160] == pytest.approx(4.0, abs=0.01)


def test_object_behind_a_wall_or_behind_the_camera_is_not_seen() -> None:
    objs = [
        CameraObject("hidden", 7.0, 5.0, 0.4, BLUE, "square"),  # behind the middle wall
        CameraObject("behind", 0.5, 5.0, 0.2, GREEN, "circle"),  # behind the camera
        CameraObject("side", 2.0, 9.0, 0.3, RED, "circle"),  # 76 degrees to the left: out of view
        CameraObject("beside", 1.0, 6.0, 0.3, RED, "square"),  # level with the lens, 1 m left
    ]
    view = render_view((1.0, 5.0, 0.0), ROOM, objs)
    assert view.visible == {}
    assert visible_objects((1.0, 5.0, 0.0), ROOM, objs) == []
    for rgb in (BLUE, GREEN, RED):
        assert colour_fraction(view.image, rgb) == 0.0
    # seen from the other side of the wall the hidden box shows, in the right colour
    view = render_view((9.0, 5.0, math.pi), ROOM, objs)
    assert "hidden" in view.visible and colour_fraction(view.image, BLUE) > 0.01
    # turning round shows the one that was behind
    assert "behind" in visible_objects((1.0, 5.0, math.pi), ROOM, objs)


def test_left_and_right_and_partial_occlusion() -> None:
    cfg = CameraConfig(width=200, height=150, fov_deg=90)
    left = {"id": "L", "x": 3.0, "y": 6.5, "radius": 0.3, "colour": RED}
    right = {"id": "R", "x": 3.0, "y": 3.5, "radius": 0.3, "colour": BLUE, "shape": "square"}
    img = render((1.0, 5.0, 0.0), ROOM, [left, right], cfg)
    assert colour_fraction(img, RED, (0, 0, 100, 150)) > 0.01
    assert colour_fraction(img, RED, (100, 0, 200, 150)) == 0.0
    assert colour_fraction(img, BLUE, (100, 0, 200, 150)) > 0.01
    assert colour_fraction(img, BLUE, (0, 0, 100, 150)) == 0.0
    # a near object in front of a far one hides it (per-pixel depth), whatever the list order
    near = {"id": "near", "x": 2.0, "y": 5.0, "radius": 0.25, "colour": GREEN, "shape": "square"}
    far = {"id": "far", "x": 4.0, "y": 5.0, "radius": 0.2, "colour": RED, "shape": "square"}
    for objs in ([near, far], [far, near]):
        view = render_view((1.0, 5.0, 0.0), ROOM, objs, cfg)
        assert set(view.visible) == {"near"}
    # a bigger far object peeks out: visible, but less than the near one
    big = {**far, "radius": 1.2, "height": 0.3}
    assert visible_objects((1.0, 5.0, 0.0), ROOM, [near, big], cfg) == ["near", "far"]


def test_wall_shading_far_is_darker_and_floor_differs_from_ceiling() -> None:
    cfg = CameraConfig(width=160, height=120, fov_deg=60)
    near = np.asarray(render((4.0, 5.0, 0.0), ROOM, (), cfg), dtype=float)
    far = np.asarray(render((0.5, 5.0, 0.0), ROOM, (), cfg), dtype=float)
    assert near[60, 80].sum() > far[60, 80].sum()  # the wall at 1 m vs at 4.5 m
    assert not np.array_equal(near[2, 80], near[-2, 80])  # ceiling vs floor


def test_object_accepts_mappings_and_rejects_bad_shapes() -> None:
    o = CameraObject.from_any({"id": 7, "x": 1, "y": 2, "radius": 0.5, "color": [1, 2, 3]})
    assert o == CameraObject("7", 1.0, 2.0, 0.5, (1, 2, 3), "circle")
    with pytest.raises(ValueError):
        CameraObject.from_any({"id": "x", "x": 0, "y": 0, "shape": "triangle"})
    with pytest.raises(ValueError):
        CameraConfig(fov_deg=200)


def test_jpeg_and_thumbnail() -> None:
    img = render((1.0, 5.0, 0.0), ROOM, [{"id": "b", "x": 3, "y": 5, "radius": 0.3, "colour": RED}])
    jpg = to_jpeg(img, quality=80)
    assert jpg[:2] == b"\xff\xd8" and len(jpg) < 60_000
    back = Image.open(io.BytesIO(jpg))
    assert back.size == (320, 240)
    assert colour_fraction(back.convert("RGB"), RED, (130, 80, 190, 160)) > 0.4
    th = Image.open(io.BytesIO(thumbnail(img)))
    assert th.format == "JPEG" and th.size == (160, 120)
    th2 = Image.open(io.BytesIO(thumbnail(img, max_size=(50, 50))))
    assert max(th2.size) <= 50
    with pytest.raises(ValueError):
        to_jpeg(img, quality=0)
