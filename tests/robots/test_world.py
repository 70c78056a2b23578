"""Ground-truth world: loading and validating world files, free-space queries, rasterizing."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wm_robots.world import World, WorldError, load_world, spawn_pose, world_from_dict

ROBOT_RADIUS = 0.25


def room(**extra: Any) -> dict[str, Any]:
    """A 4 m x 4 m closed room."""
    data: dict[str, Any] = {
        "bounds": [0, 0, 4, 4],
        "walls": [[0, 0, 4, 0], [4, 0, 4, 4], [4, 4, 0, 4], [0, 4, 0, 0]],
    }
    data.update(extra)
    return data


@pytest.fixture(scope="module")
def building() -> World:
    return load_world()


def test_shipped_building_loads(building: World) -> None:
    assert building.bounds == (0.0, 0.0, 20.0, 20.0)
    assert len(building.walls) >= 10
    assert len(building.objects) >= 5
    assert any(o.hazard for o in building.objects)
    assert any(not o.hazard for o in building.objects)
    assert {o.shape for o in building.objects} == {"circle", "square"}
    assert {"mapper", "surveyor"} <= set(building.spawn)
    assert building.object("red-barrel").colour == (200, 30, 30)
    with pytest.raises(KeyError):
        building.object("nope")


def test_spawns_are_free_and_objects_approachable(building: World) -> None:
    for role in building.spawn:
        x, y, _ = spawn_pose(building, role)
        assert building.is_free(x, y, ROBOT_RADIUS), role
    angles = np.linspace(0, 2 * math.pi, 36, endpoint=False)
    for obj in building.objects:
        assert not building.is_free(obj.x, obj.y), obj.id  # objects are solid
        # somewhere within 1 m of the object's edge the robot fits
        d = obj.radius + ROBOT_RADIUS + 0.3
        ok = building.free_mask(obj.x + d * np.cos(angles), obj.y + d * np.sin(angles), 0.25)
        assert ok.any(), obj.id
    with pytest.raises(KeyError, match="no spawn pose"):
        spawn_pose(building, "commander")


def test_doors_are_gaps(building: World) -> None:
    # the door of the store room at x 3..4 on y = 8, and the wall beside it
    assert building.is_free(3.5, 8.0, 0.3)
    assert not building.is_free(2.0, 8.0, 0.3)


def test_is_free_in_a_room() -> None:
    world = world_from_dict(room(boxes=[[1, 1, 2, 2]], cylinders=[[3, 3, 0.25]]))
    assert world.is_free(3.0, 1.0, 0.3)
    assert not world.is_free(1.5, 1.5)  # inside the box
    assert not world.is_free(2.1, 1.5, 0.2)  # touching the box
    assert not world.is_free(3.0, 3.0)  # in the cylinder
    assert not world.is_free(3.0, 2.6, 0.2)
    assert world.is_free(3.0, 2.4, 0.1)
    assert not world.is_free(0.1, 2.0, 0.2)  # reaches the wall
    assert not world.is_free(5.0, 2.0)  # outside
    mask = world.free_mask(np.array([[3.0, 1.5]]), np.array([[1.0, 1.5]]), 0.1)
    assert mask.tolist() == [[True, False]]


def test_rasterize_square_room() -> None:
    world = world_from_dict(room(boxes=[[1.0, 1.0, 2.0, 2.0]]))
    grid = world.rasterize(0.1)
    assert grid.shape == (40, 40) and grid.dtype == bool
    # outer walls: the cells along the border (the outer side is outside the grid)
    assert grid[0, :].all() and grid[-1, :].all() and grid[:, 0].all() and grid[:, -1].all()
    assert not grid[1:-1, 1:-1][~_box_cells(10, 20, 40)[1:-1, 1:-1]].any()
    # the box fills the cells it covers, and its edges on cell borders mark both sides
    assert grid[10:20, 10:20].all()
    assert grid[9, 10] and grid[20, 10] and grid[15, 9] and grid[15, 20]
    assert not grid[8, 15] and not grid[21, 15]


def _box_cells(lo: int, hi: int, n: int) -> np.ndarray:
    mask = np.zeros((n, n), dtype=bool)
    mask[lo - 1 : hi + 1, lo - 1 : hi + 1] = True
    return mask


def test_rasterize_with_origin_sees_both_sides_of_outer_walls() -> None:
    world = world_from_dict(room())
    grid = world.rasterize(0.1, origin=(-0.5, -0.5), shape=(50, 50))
    # the wall x = 0 lies on the border between columns 4 and 5
    assert grid[10:40, 4].all() and grid[10:40, 5].all()
    assert not grid[10:40, 3].any() and not grid[10:40, 6].any()


def test_rasterize_circles_and_objects() -> None:
    world = world_from_dict(
        room(
            cylinders=[[1.0, 3.0, 0.3]],
            objects=[
                {"id": "a", "x": 3.0, "y": 1.0, "radius": 0.25, "colour": [1, 2, 3]},
                {"id": "b", "x": 1.0, "y": 1.0, "radius": 0.25, "colour": [1, 2, 3],
                 "shape": "square"},
            ],
        )
    )  # fmt: skip
    grid = world.rasterize(0.05)
    assert grid[60, 20] and grid[20, 60] and grid[20, 20]
    assert grid[20, 60 + 4] and not grid[20, 60 + 6]  # circle of radius 5 cells
    assert grid[20 + 4, 20 + 4] and not grid[20 + 6, 20]  # square of half side 5 cells


@settings(max_examples=60)
@given(st.floats(0.0, 20.0), st.floats(0.0, 20.0))
def test_rasterize_agrees_with_is_free(x: float, y: float) -> None:
    world = _building()
    res = 0.1
    grid = _building_grid()
    gx, gy = min(199, math.floor(x / res)), min(199, math.floor(y / res))
    if world.is_free(x, y, 1.5 * res):
        assert not grid[gy, gx]
    if grid[gy, gx]:
        assert not world.is_free(x, y, 1.5 * res)


_CACHE: dict[str, Any] = {}


def _building() -> World:
    if "world" not in _CACHE:
        _CACHE["world"] = load_world()
    return _CACHE["world"]


def _building_grid() -> np.ndarray:
    if "grid" not in _CACHE:
        _CACHE["grid"] = _building().rasterize(0.1)
    return _CACHE["grid"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"walls": None}, "missing required key 'walls'"),
        ({"walls": [[0, 0, 1]]}, r"walls\[0\]: expected 4 finite numbers"),
        ({"walls": [[0, 0, 1, 1], [0, 0, 1, "x"]]}, r"walls\[1\]"),
        ({"bounds": [0, 0, 0, 4]}, "bounds: need xmin < xmax"),
        ({"boxes": [[2, 2, 1, 3]]}, r"boxes\[0\]: need xmin < xmax"),
        ({"cylinders": [[1, 1, -1]]}, r"cylinders\[0\]: radius must be positive"),
        ({"units": "ft"}, "units: only 'm'"),
        ({"colour": "red"}, "unknown keys"),
        ({"objects": [{"id": "a", "x": 1, "y": 1, "radius": 0.2, "colour": [0, 0, 300]}]},
         r"objects\[0\] \(a\)\.colour"),
        ({"objects": [{"id": "a", "x": 1, "y": 1, "radius": 0.2, "colour": [0, 0, 0],
                       "shape": "star"}]}, r"objects\[0\] \(a\)\.shape"),
        ({"objects": [{"id": "a", "x": 1, "y": 1, "radius": 0.2}]}, r"missing \['colour'\]"),
        ({"objects": [{"id": "a", "x": 1, "y": 1, "radius": 0.2, "colour": [0, 0, 0]},
                      {"id": "a", "x": 2, "y": 1, "radius": 0.2, "colour": [0, 0, 0]}]},
         "duplicate ids"),
        ({"spawn": {"mapper": [1, 1]}}, r"spawn\.mapper: expected 3"),
        ({"walls": [[0, 0, 1, math.inf]]}, "finite"),
    ],
)  # fmt: skip
def test_bad_world_files_name_the_problem(
    tmp_path: Path, change: dict[str, Any], message: str
) -> None:
    data = room()
    for key, value in change.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(WorldError, match=message) as info:
        load_world(path)
    assert str(path) in str(info.value)


def test_bad_json_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(WorldError, match="not valid JSON"):
        load_world(path)
    with pytest.raises(WorldError, match="top level must be an object"):
        world_from_dict([1, 2])
    with pytest.raises(FileNotFoundError):
        load_world(tmp_path / "missing.json")


def test_load_another_world(tmp_path: Path) -> None:
    path = tmp_path / "room.json"
    path.write_text(json.dumps(room(name="cell", spawn={"mapper": [2, 2, 0.5]})))
    world = load_world(path)
    assert world.name == "cell" and world.spawn["mapper"] == (2.0, 2.0, 0.5)
    assert world.segments.shape == (4, 4) and world.circles.shape == (0, 3)
