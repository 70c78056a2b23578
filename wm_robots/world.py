"""Ground-truth world of the robot simulation: owns the building geometry (walls as line
segments, clutter as axis-aligned boxes and cylinders), the objects of interest a camera can
see, spawn poses, loading and validating world files (`load_world`), and ground-truth queries
(`World.is_free`, `World.rasterize`).

Units are metres and radians; the frame is the building's: x east, y north. Only the simulator
sees a `World`; robots perceive it through their sensors (`wm_robots.lidar`, the camera).

Grids produced here follow the Annotated 2D Grid conventions (`wmds.services.grid`): arrays are
indexed ``[gy, gx]``, cell (gx, gy) covers x in [origin_x + gx*res, origin_x + (gx+1)*res),
likewise y, and the origin is the outer corner of cell (0, 0).

World file (JSON)::

    {"name": str, "units": "m", "bounds": [xmin, ymin, xmax, ymax],
     "walls": [[x0, y0, x1, y1], ...],          # segments; doors are gaps between them
     "boxes": [[xmin, ymin, xmax, ymax], ...],  # solid clutter
     "cylinders": [[x, y, r], ...],             # solid clutter (pillars, bins)
     "rooms": [{"name": str, "rect": [xmin, ymin, xmax, ymax]}, ...],   # labels only
     "objects": [{"id", "label", "x", "y", "radius", "colour": [r, g, b],
                  "shape": "circle" | "square", "hazard": bool}, ...],  # solid too
     "spawn": {"<robot role>": [x, y, theta], ...}}

Only ``bounds`` and ``walls`` are required. A ``square`` object is an axis-aligned square of
half side ``radius``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolGrid = npt.NDArray[np.bool_]

DEFAULT_WORLD: Final = "building.json"
SHAPES: Final = ("circle", "square")
_BORDER: Final = 1e-6  # in cells: a point this close to a cell border lies on it


class WorldError(ValueError):
    """A world file or world definition is invalid; the message names the offending entry."""


@dataclass(frozen=True)
class ObjectOfInterest:
    """Something a camera can see and an operator may command a robot to: a solid object."""

    id: str
    label: str
    x: float
    y: float
    radius: float
    colour: tuple[int, int, int]
    shape: Literal["circle", "square"] = "circle"
    hazard: bool = False

    def segments(self) -> FloatArray:
        """Edges of a square object, (4, 4) [x0, y0, x1, y1]; empty for a circle."""
        if self.shape != "square":
            return np.zeros((0, 4))
        return _box_edges(
            np.array([[self.x - self.radius, self.y - self.radius,
                       self.x + self.radius, self.y + self.radius]])
        )  # fmt: skip


@dataclass(frozen=True)
class Room:
    """A named rectangle (a label for people, not geometry)."""

    name: str
    rect: tuple[float, float, float, float]


@dataclass(frozen=True, eq=False)
class World:
    """A building: static geometry, objects of interest, named rooms and spawn poses.

    `walls` (N, 4), `boxes` (M, 4) and `cylinders` (K, 3) are float64 arrays; `segments` and
    `circles` gather everything a lidar ray can hit (walls, box edges, square objects; cylinders
    and circular objects).
    """

    bounds: tuple[float, float, float, float]
    walls: FloatArray
    boxes: FloatArray = field(default_factory=lambda: np.zeros((0, 4)))
    cylinders: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    objects: tuple[ObjectOfInterest, ...] = ()
    rooms: tuple[Room, ...] = ()
    spawn: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)
    name: str = "world"
    segments: FloatArray = field(init=False, repr=False)
    circles: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        walls = _as_array(self.walls, 4, "walls")
        boxes = _as_array(self.boxes, 4, "boxes")
        cylinders = _as_array(self.cylinders, 3, "cylinders")
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmin < xmax and ymin < ymax):
            raise WorldError(f"bounds: need xmin < xmax and ymin < ymax, got {self.bounds}")
        ids = [o.id for o in self.objects]
        if len(set(ids)) != len(ids):
            raise WorldError(f"objects: duplicate ids in {ids}")
        parts = [walls, _box_edges(boxes)] + [o.segments() for o in self.objects]
        segments = np.concatenate(parts, axis=0)
        round_objects = [[o.x, o.y, o.radius] for o in self.objects if o.shape == "circle"]
        circles = np.concatenate([cylinders, np.array(round_objects).reshape(-1, 3)], axis=0)
        for name, value in (
            ("walls", walls),
            ("boxes", boxes),
            ("cylinders", cylinders),
            ("segments", segments),
            ("circles", circles),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    # ----------------------------------------------------------------------------- queries
    def object(self, object_id: str) -> ObjectOfInterest:
        """The object of interest with id `object_id` (KeyError if none)."""
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(object_id)

    def in_bounds(self, x: float, y: float) -> bool:
        xmin, ymin, xmax, ymax = self.bounds
        return xmin <= x <= xmax and ymin <= y <= ymax

    def is_free(self, x: float, y: float, radius: float = 0.0) -> bool:
        """Whether a disc of `radius` centred at (x, y) lies inside the bounds and touches no
        wall, box, cylinder or object (touching counts as a collision)."""
        return bool(self.free_mask(np.array([x]), np.array([y]), radius)[0])

    def free_mask(self, xs: npt.ArrayLike, ys: npt.ArrayLike, radius: float = 0.0) -> BoolGrid:
        """Vectorised `is_free` for points `xs`, `ys` (same shape); returns a bool array."""
        px = np.asarray(xs, dtype=np.float64)
        py = np.asarray(ys, dtype=np.float64)
        shape = np.broadcast(px, py).shape
        px, py = np.broadcast_to(px, shape).ravel(), np.broadcast_to(py, shape).ravel()
        xmin, ymin, xmax, ymax = self.bounds
        free = (px - radius >= xmin) & (px + radius <= xmax)
        free &= (py - radius >= ymin) & (py + radius <= ymax)
        if len(self.segments):
            free &= _point_segment_distance(px, py, self.segments).min(axis=1) > radius
        if len(self.circles):
            cx, cy, cr = self.circles.T
            dist = np.hypot(px[:, None] - cx[None, :], py[:, None] - cy[None, :])
            free &= (dist > cr[None, :] + radius).all(axis=1)
        solids = self._solid_boxes()
        if len(solids):
            bx0, by0, bx1, by1 = solids.T
            inside = (px[:, None] >= bx0) & (px[:, None] <= bx1)
            inside &= (py[:, None] >= by0) & (py[:, None] <= by1)
            free &= ~inside.any(axis=1)
        return free.reshape(shape)

    def rasterize(
        self,
        resolution: float,
        origin: tuple[float, float] | None = None,
        shape: tuple[int, int] | None = None,
    ) -> BoolGrid:
        """Ground-truth occupancy, bool ``[gy, gx]``: True where a cell meets a wall, or lies in
        (or meets the outline of) a box, cylinder or object.

        `origin` (default: the lower corner of the bounds) is the world position of the outer
        corner of cell (0, 0); `shape` (rows, cols) defaults to cover the bounds.
        """
        if not (resolution > 0 and math.isfinite(resolution)):
            raise WorldError(f"resolution must be a positive number of metres, got {resolution!r}")
        xmin, ymin, xmax, ymax = self.bounds
        ox, oy = (xmin, ymin) if origin is None else origin
        if shape is None:
            shape = (
                math.ceil((ymax - oy) / resolution - 1e-9),
                math.ceil((xmax - ox) / resolution - 1e-9),
            )
        rows, cols = shape
        grid = np.zeros((rows, cols), dtype=bool)
        # Lines: sample each segment densely and mark the cells the samples fall in.
        segs = self.segments
        if len(segs):
            lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
            counts = np.maximum(2, np.ceil(lengths / (resolution * 0.25)).astype(int) + 1)
            which = np.repeat(np.arange(len(segs)), counts)
            starts = np.cumsum(counts) - counts
            along = np.arange(counts.sum()) - np.repeat(starts, counts)
            t = along / np.repeat(counts - 1, counts)
            sx = segs[which, 0] + t * (segs[which, 2] - segs[which, 0])
            sy = segs[which, 1] + t * (segs[which, 3] - segs[which, 1])
            _mark(grid, sx, sy, ox, oy, resolution)
        # Solids: cells whose centre lies inside (their outlines are marked above or below).
        cx = ox + (np.arange(cols) + 0.5) * resolution
        cy = oy + (np.arange(rows) + 0.5) * resolution
        for bx0, by0, bx1, by1 in self._solid_boxes():
            c0, c1 = np.searchsorted(cx, bx0, "left"), np.searchsorted(cx, bx1, "right")
            r0, r1 = np.searchsorted(cy, by0, "left"), np.searchsorted(cy, by1, "right")
            grid[r0:r1, c0:c1] = True
        for x, y, r in self.circles:
            c0, c1 = np.searchsorted(cx, [x - r, x + r])
            r0, r1 = np.searchsorted(cy, [y - r, y + r])
            if c1 > c0 and r1 > r0:
                inside = np.hypot(cx[None, c0:c1] - x, cy[r0:r1, None] - y) <= r
                grid[r0:r1, c0:c1] |= inside
            angles = np.linspace(0.0, 2 * math.pi, max(8, int(2 * math.pi * r / resolution * 4)))
            _mark(grid, x + r * np.cos(angles), y + r * np.sin(angles), ox, oy, resolution)
        return grid

    def _solid_boxes(self) -> FloatArray:
        squares = [
            [o.x - o.radius, o.y - o.radius, o.x + o.radius, o.y + o.radius]
            for o in self.objects
            if o.shape == "square"
        ]
        return np.concatenate([self.boxes, np.array(squares).reshape(-1, 4)], axis=0)


# --------------------------------------------------------------------------------- loading
def load_world(path: str | Path | None = None) -> World:
    """Load a world file (JSON, see the module docstring); the shipped building by default.

    Raises `WorldError` naming the file and the bad entry, or `FileNotFoundError`.
    """
    if path is None:
        text = resources.files("wm_robots.worlds").joinpath(DEFAULT_WORLD).read_text("utf-8")
        where = f"<wm_robots.worlds/{DEFAULT_WORLD}>"
    else:
        text = Path(path).read_text("utf-8")
        where = str(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WorldError(f"{where}: not valid JSON: {exc}") from exc
    try:
        return world_from_dict(data)
    except WorldError as exc:
        raise WorldError(f"{where}: {exc}") from exc


def world_from_dict(data: Any) -> World:
    """Build a `World` from the decoded JSON of a world file (raises `WorldError`)."""
    if not isinstance(data, dict):
        raise WorldError(f"top level must be an object, got {type(data).__name__}")
    known = {"name", "units", "bounds", "walls", "boxes", "cylinders", "rooms", "objects", "spawn"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise WorldError(f"unknown keys {unknown}; expected some of {sorted(known)}")
    if data.get("units", "m") != "m":
        raise WorldError(f"units: only 'm' is supported, got {data['units']!r}")
    for required in ("bounds", "walls"):
        if required not in data:
            raise WorldError(f"missing required key {required!r}")
    bounds = _numbers(data["bounds"], 4, "bounds", "[xmin, ymin, xmax, ymax]")
    walls = _rows(data["walls"], 4, "walls", "[x0, y0, x1, y1]")
    boxes = _rows(data.get("boxes", []), 4, "boxes", "[xmin, ymin, xmax, ymax]")
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        if not (x0 < x1 and y0 < y1):
            raise WorldError(f"boxes[{i}]: need xmin < xmax and ymin < ymax, got {boxes[i]}")
    cylinders = _rows(data.get("cylinders", []), 3, "cylinders", "[x, y, r]")
    for i, (_, _, r) in enumerate(cylinders):
        if r <= 0:
            raise WorldError(f"cylinders[{i}]: radius must be positive, got {r}")
    rooms = tuple(_room(entry, i) for i, entry in enumerate(_list(data.get("rooms", []), "rooms")))
    objects = tuple(
        _object(entry, i) for i, entry in enumerate(_list(data.get("objects", []), "objects"))
    )
    spawn_data = data.get("spawn", {})
    if not isinstance(spawn_data, dict):
        raise WorldError("spawn: must be an object {role: [x, y, theta]}")
    spawn = {
        str(role): _pose3(pose, f"spawn.{role}", "[x, y, theta]")
        for role, pose in spawn_data.items()
    }
    name = data.get("name", "world")
    if not isinstance(name, str):
        raise WorldError(f"name: must be a string, got {name!r}")
    return World(
        bounds=(bounds[0], bounds[1], bounds[2], bounds[3]),
        walls=np.array(walls).reshape(-1, 4),
        boxes=np.array(boxes).reshape(-1, 4),
        cylinders=np.array(cylinders).reshape(-1, 3),
        objects=objects,
        rooms=rooms,
        spawn=spawn,
        name=name,
    )


def _pose3(value: Any, where: str, form: str) -> tuple[float, float, float]:
    x, y, theta = _numbers(value, 3, where, form)
    return (x, y, theta)


def _list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list):
        raise WorldError(f"{where}: must be a list, got {type(value).__name__}")
    return value


def _numbers(value: Any, n: int, where: str, form: str) -> list[float]:
    if (
        not isinstance(value, list)
        or len(value) != n
        or not all(_is_number(v) for v in value)
        or not all(math.isfinite(v) for v in value)
    ):
        raise WorldError(f"{where}: expected {n} finite numbers {form}, got {value!r}")
    return [float(v) for v in value]


def _rows(value: Any, n: int, where: str, form: str) -> list[list[float]]:
    return [_numbers(v, n, f"{where}[{i}]", form) for i, v in enumerate(_list(value, where))]


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _room(entry: Any, i: int) -> Room:
    where = f"rooms[{i}]"
    if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
        raise WorldError(f"{where}: expected {{'name': str, 'rect': [xmin, ymin, xmax, ymax]}}")
    x0, y0, x1, y1 = _numbers(entry.get("rect"), 4, f"{where}.rect", "[xmin, ymin, xmax, ymax]")
    return Room(entry["name"], (x0, y0, x1, y1))


def _object(entry: Any, i: int) -> ObjectOfInterest:
    where = f"objects[{i}]"
    if not isinstance(entry, dict):
        raise WorldError(f"{where}: must be an object")
    fields = {"id", "label", "x", "y", "radius", "colour", "shape", "hazard"}
    missing = sorted({"id", "x", "y", "radius", "colour"} - set(entry))
    if missing:
        raise WorldError(f"{where}: missing {missing}")
    unknown = sorted(set(entry) - fields)
    if unknown:
        raise WorldError(f"{where}: unknown keys {unknown}; expected some of {sorted(fields)}")
    oid = entry["id"]
    if not isinstance(oid, str) or not oid:
        raise WorldError(f"{where}.id: must be a non-empty string, got {oid!r}")
    where = f"{where} ({oid})"
    label = entry.get("label", oid)
    if not isinstance(label, str):
        raise WorldError(f"{where}.label: must be a string, got {label!r}")
    x, y, radius = _numbers([entry["x"], entry["y"], entry["radius"]], 3, where, "x, y, radius")
    if radius <= 0:
        raise WorldError(f"{where}.radius: must be positive, got {radius}")
    colour = entry["colour"]
    if (
        not isinstance(colour, list)
        or len(colour) != 3
        or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in colour)
    ):
        raise WorldError(f"{where}.colour: expected [r, g, b] integers 0..255, got {colour!r}")
    shape = entry.get("shape", "circle")
    if shape not in SHAPES:
        raise WorldError(f"{where}.shape: expected one of {list(SHAPES)}, got {shape!r}")
    hazard = entry.get("hazard", False)
    if not isinstance(hazard, bool):
        raise WorldError(f"{where}.hazard: must be true or false, got {hazard!r}")
    return ObjectOfInterest(
        id=oid,
        label=label,
        x=x,
        y=y,
        radius=radius,
        colour=(colour[0], colour[1], colour[2]),
        shape=shape,
        hazard=hazard,
    )


# --------------------------------------------------------------------------------- helpers
def _as_array(value: npt.ArrayLike, cols: int, name: str) -> FloatArray:
    array = np.array(value, dtype=np.float64).reshape(-1, cols)
    if not np.isfinite(array).all():
        raise WorldError(f"{name}: values must be finite")
    return array


def _box_edges(boxes: FloatArray) -> FloatArray:
    """The four edges of each axis-aligned box [xmin, ymin, xmax, ymax], as (4M, 4) segments."""
    if len(boxes) == 0:
        return np.zeros((0, 4))
    x0, y0, x1, y1 = boxes.T
    edges = np.stack(
        [
            np.stack([x0, y0, x1, y0], axis=1),
            np.stack([x1, y0, x1, y1], axis=1),
            np.stack([x1, y1, x0, y1], axis=1),
            np.stack([x0, y1, x0, y0], axis=1),
        ],
        axis=1,
    )
    return edges.reshape(-1, 4)


def _point_segment_distance(px: FloatArray, py: FloatArray, segs: FloatArray) -> FloatArray:
    """Distances (P, S) from points to segments."""
    ax, ay, bx, by = (segs[:, i][None, :] for i in range(4))
    ex, ey = bx - ax, by - ay
    length2 = ex * ex + ey * ey
    t = ((px[:, None] - ax) * ex + (py[:, None] - ay) * ey) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(t, 0.0, 1.0)
    return np.hypot(px[:, None] - (ax + t * ex), py[:, None] - (ay + t * ey))


def _mark(grid: BoolGrid, xs: FloatArray, ys: FloatArray, ox: float, oy: float, res: float) -> None:
    """Mark the cells holding points (xs, ys); a point on a cell border marks both sides."""
    fx, fy = (xs - ox) / res, (ys - oy) / res
    rows, cols = grid.shape
    for ex in (-_BORDER, _BORDER):
        for ey in (-_BORDER, _BORDER):
            gx = np.floor(fx + ex).astype(np.int64)
            gy = np.floor(fy + ey).astype(np.int64)
            ok = (gx >= 0) & (gx < cols) & (gy >= 0) & (gy < rows)
            grid[gy[ok], gx[ok]] = True


def spawn_pose(world: World, role: str) -> tuple[float, float, float]:
    """The spawn pose of `role` (KeyError naming the roles the world defines)."""
    try:
        return world.spawn[role]
    except KeyError:
        raise KeyError(f"world {world.name!r} has no spawn pose for {role!r}; "
                       f"it has {sorted(world.spawn)}") from None  # fmt: skip


__all__ = [
    "ObjectOfInterest",
    "Room",
    "World",
    "WorldError",
    "load_world",
    "spawn_pose",
    "world_from_dict",
]
