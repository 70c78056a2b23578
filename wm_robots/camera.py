"""Synthetic camera of the surveillance robot: a simple 3D view rendered with numpy and pillow.

This module owns: the camera model (`CameraConfig`: image size, horizontal field of view,
camera and wall heights, colours), the renderer (`render_view`: one ray per image column cast
against the walls at once with numpy, wall slices shaded by distance and orientation, floor and
ceiling shaded by distance, objects of interest drawn as sprites scaled by distance and hidden by
nearer walls or objects through a per-pixel depth buffer), the list of objects actually seen
(`visible_objects`, from the same depth buffer) and the JPEG encoding of snapshots (`to_jpeg`,
`thumbnail`). Plain data in (pose tuple, wall segments, objects), PIL image out; no I/O.

Geometry: pose (x, y, heading) in metres and radians, heading counter-clockwise from +x; walls
are segments ((x1, y1), (x2, y2)); objects stand on the floor. Image column 0 is the left edge.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from PIL import Image

Pose = tuple[float, float, float]
Segment = tuple[tuple[float, float], tuple[float, float]]
RGB = tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class CameraObject:
    """An object a camera can see: a ``circle`` (a ball of `radius` resting on the floor) or a
    ``square`` (an upright box `2 * radius` wide and `height` tall, default as wide)."""

    id: str
    x: float
    y: float
    radius: float
    colour: RGB
    shape: Literal["circle", "square"] = "circle"
    height: float | None = None

    @classmethod
    def from_any(cls, obj: CameraObject | Mapping[str, Any] | Any) -> CameraObject:
        """Accept a `CameraObject`, a dict, or any object with those attributes (``color`` is
        also accepted for ``colour``)."""
        if isinstance(obj, CameraObject):
            return obj
        get = obj.get if isinstance(obj, Mapping) else lambda k, d=None: getattr(obj, k, d)
        colour = get("colour", None)
        if colour is None:
            colour = get("color", (255, 0, 0))
        shape = str(get("shape", "circle"))
        if shape not in ("circle", "square"):
            raise ValueError(f"object shape must be 'circle' or 'square', got {shape!r}")
        height = get("height", None)
        r, g, b = (int(c) for c in colour)
        return cls(
            id=str(get("id")),
            x=float(get("x")),
            y=float(get("y")),
            radius=float(get("radius", 0.2)),
            colour=(r, g, b),
            shape=shape,  # type: ignore[arg-type]
            height=None if height is None else float(height),
        )

    @property
    def top(self) -> float:
        """Height of the object's top above the floor."""
        if self.shape == "circle":
            return 2.0 * self.radius
        return self.height if self.height is not None else 2.0 * self.radius


@dataclass(frozen=True, slots=True)
class CameraConfig:
    width: int = 320
    height: int = 240
    fov_deg: float = 60.0
    camera_height_m: float = 0.35
    wall_height_m: float = 2.5
    max_range_m: float = 25.0
    near_m: float = 0.05
    wall_colour: RGB = (178, 170, 158)
    floor_colour: RGB = (92, 84, 76)
    ceiling_colour: RGB = (205, 212, 222)
    fog_colour: RGB = (40, 40, 46)
    fog_falloff_m: float = 12.0

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image size too small: {self.width}x{self.height}")
        if not 1.0 <= self.fov_deg < 179.0:
            raise ValueError(f"field of view must be in [1, 179) degrees, got {self.fov_deg}")
        if not 0 < self.camera_height_m < self.wall_height_m:
            raise ValueError("the camera must be above the floor and below the wall tops")

    @property
    def focal_px(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)


@dataclass(frozen=True, slots=True)
class CameraView:
    """A rendering: the `image`, the per-column wall `wall_depth` (m along the optical axis,
    ``inf`` where no wall within range) and `visible`: object id -> pixels showing it."""

    image: Image.Image
    wall_depth: npt.NDArray[np.float64]
    visible: dict[str, int]


def _walls_array(walls: Iterable[Segment] | npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    arr = np.asarray(list(walls) if not isinstance(walls, np.ndarray) else walls, dtype=float)
    return arr.reshape(-1, 4)


def cast_rays(
    origin: tuple[float, float],
    angles: npt.NDArray[np.float64],
    walls: Iterable[Segment] | npt.NDArray[np.float64],
    max_range: float = math.inf,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Distance along each ray (world angles) to the nearest wall segment, all rays against all
    walls at once: (distances, wall index), ``inf`` / -1 where nothing is hit within `max_range`."""
    angles = np.asarray(angles, dtype=np.float64)
    segs = _walls_array(walls)
    n = angles.shape[0]
    if segs.shape[0] == 0:
        return np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
    ox, oy = origin
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    ax, ay = segs[:, 0][None, :], segs[:, 1][None, :]
    ex, ey = (segs[:, 2] - segs[:, 0])[None, :], (segs[:, 3] - segs[:, 1])[None, :]
    denom = dx * ey - dy * ex  # cross(d, e)
    wx, wy = ax - ox, ay - oy
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / denom  # along the ray
        u = (wx * dy - wy * dx) / denom  # along the segment
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0) & (t <= max_range)
    t = np.where(hit, t, np.inf)
    idx = np.argmin(t, axis=1)
    dist = t[np.arange(n), idx]
    idx = np.where(np.isfinite(dist), idx, -1)
    return dist, idx


def _column_angles(cfg: CameraConfig) -> npt.NDArray[np.float64]:
    """Angle of each column's ray relative to the heading (positive = left of the heading)."""
    cols = np.arange(cfg.width, dtype=np.float64) + 0.5
    return np.arctan((cfg.width / 2.0 - cols) / cfg.focal_px)


def _fog(
    colour: npt.NDArray[np.float64], depth: npt.NDArray[np.float64], cfg: CameraConfig
) -> npt.NDArray[np.float64]:
    """Blend `colour` (..., 3) towards the fog colour with distance: near full, far dim."""
    k = np.exp(-np.clip(depth, 0.0, None) / cfg.fog_falloff_m)[..., None]
    return colour * k + np.asarray(cfg.fog_colour, dtype=np.float64) * (1.0 - k)


def render_view(
    pose: Pose,
    walls: Iterable[Segment] | npt.NDArray[np.float64],
    objects: Iterable[CameraObject | Mapping[str, Any]] = (),
    config: CameraConfig | None = None,
) -> CameraView:
    """Render what a camera at `pose` sees (see the module doc) and which objects show."""
    cfg = config or CameraConfig()
    W, H, f = cfg.width, cfg.height, cfg.focal_px
    x, y, heading = (float(v) for v in pose)
    rel = _column_angles(cfg)
    segs = _walls_array(walls)
    dist, widx = cast_rays((x, y), heading + rel, segs, cfg.max_range_m)
    depth_col = dist * np.cos(rel)  # perpendicular depth: no fish-eye
    horizon = H / 2.0
    rows = np.arange(H, dtype=np.float64)[:, None] + 0.5  # (H, 1)

    # Floor and ceiling: the depth a row sees on the floor (below the horizon) or ceiling.
    with np.errstate(divide="ignore"):
        below = rows - horizon
        floor_d = np.where(below > 0, f * cfg.camera_height_m / below, np.inf)
        ceil_d = np.where(below < 0, f * (cfg.wall_height_m - cfg.camera_height_m) / -below, np.inf)
    img = np.empty((H, W, 3), dtype=np.float64)
    floor_rgb = _fog(np.asarray(cfg.floor_colour, float) * np.ones((H, 1, 3)), floor_d, cfg)
    ceil_rgb = _fog(np.asarray(cfg.ceiling_colour, float) * np.ones((H, 1, 3)), ceil_d, cfg)
    img[:] = np.where((rows > horizon)[..., None], floor_rgb, ceil_rgb)
    depth = np.where(rows > horizon, floor_d, ceil_d) * np.ones((1, W))

    # Walls: a vertical slice per column, from the floor line to the wall top.
    has_wall = np.isfinite(depth_col)
    safe_d = np.where(has_wall, np.maximum(depth_col, cfg.near_m), 1.0)
    top = horizon - f * (cfg.wall_height_m - cfg.camera_height_m) / safe_d
    bottom = horizon + f * cfg.camera_height_m / safe_d
    wall_px = has_wall[None, :] & (rows >= top[None, :]) & (rows < bottom[None, :])
    if segs.shape[0]:
        # Lambert-like shading by the angle between ray and wall: walls seen edge-on are darker.
        e = segs[np.maximum(widx, 0)]
        ex, ey = e[:, 2] - e[:, 0], e[:, 3] - e[:, 1]
        elen = np.maximum(np.hypot(ex, ey), 1e-12)
        ang = heading + rel
        lam = np.abs(np.cos(ang) * ey / elen - np.sin(ang) * ex / elen)  # |cross(d, e_hat)|
        shade = 0.55 + 0.45 * lam
        wall_rgb = np.asarray(cfg.wall_colour, float)[None, :] * shade[:, None]
        # Darken the columns where one wall meets another, so corners and wall ends read.
        edge = np.zeros(W, dtype=bool)
        edge[1:] = widx[1:] != widx[:-1]
        edge[:-1] |= edge[1:]
        wall_rgb = np.where(edge[:, None], wall_rgb * 0.6, wall_rgb)
        wall_rgb = _fog(wall_rgb, depth_col, cfg)  # (W, 3)
        img = np.where(wall_px[..., None], wall_rgb[None, :, :], img)
        depth = np.where(wall_px, depth_col[None, :], depth)

    # Objects: sprites, drawn where nearer than what the depth buffer already holds.
    ids = np.full((H, W), -1, dtype=np.int64)
    objs = [CameraObject.from_any(o) for o in objects]
    ch, sh = math.cos(heading), math.sin(heading)
    cols = np.arange(W, dtype=np.float64)[None, :] + 0.5  # (1, W)
    for k, ob in enumerate(objs):
        dx, dy = ob.x - x, ob.y - y
        fwd = dx * ch + dy * sh
        left = -dx * sh + dy * ch
        if fwd <= cfg.near_m + ob.radius * 0.5 or fwd > cfg.max_range_m:
            continue  # behind the camera (or touching it), or too far
        u = W / 2.0 - f * left / fwd
        half_w = f * ob.radius / fwd
        v_top = horizon - f * (ob.top - cfg.camera_height_m) / fwd
        v_bot = horizon + f * cfg.camera_height_m / fwd
        c0, c1 = max(0, math.floor(u - half_w)), min(W, math.ceil(u + half_w) + 1)
        r0, r1 = max(0, math.floor(v_top)), min(H, math.ceil(v_bot) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        rr = rows[r0:r1]
        cc = cols[:, c0:c1]
        if ob.shape == "circle":
            vc = (v_top + v_bot) / 2.0
            rad_v = max((v_bot - v_top) / 2.0, 1e-6)
            inside = ((cc - u) / max(half_w, 1e-6)) ** 2 + ((rr - vc) / rad_v) ** 2 <= 1.0
        else:
            inside = (np.abs(cc - u) <= half_w) & (rr >= v_top) & (rr < v_bot)
        # The object's depth: its centre's, less the radius (its near face).
        od = max(cfg.near_m, fwd - ob.radius)
        nearer = inside & (od < depth[r0:r1, c0:c1])
        if not nearer.any():
            continue
        colour = np.asarray(ob.colour, dtype=np.float64)
        if ob.shape == "circle":
            # a little spherical shading so balls read as round; centre keeps the true colour
            vc = (v_top + v_bot) / 2.0
            rad_v = max((v_bot - v_top) / 2.0, 1e-6)
            rn = ((cc - u) / max(half_w, 1e-6)) ** 2 + ((rr - vc) / rad_v) ** 2
            lum = (1.0 - 0.35 * np.clip(rn, 0.0, 1.0) ** 2)[..., None]
            patch = colour * lum
        else:
            patch = colour * np.ones((r1 - r0, c1 - c0, 1))
        sub = img[r0:r1, c0:c1]
        img[r0:r1, c0:c1] = np.where(nearer[..., None], patch, sub)
        depth[r0:r1, c0:c1] = np.where(nearer, od, depth[r0:r1, c0:c1])
        ids[r0:r1, c0:c1] = np.where(nearer, k, ids[r0:r1, c0:c1])

    visible: dict[str, int] = {}
    if objs:
        counts = np.bincount(ids[ids >= 0], minlength=len(objs))
        for k, n in enumerate(counts.tolist()):
            if n > 0:
                visible[objs[k].id] = visible.get(objs[k].id, 0) + int(n)
    pixels = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return CameraView(Image.fromarray(pixels), depth_col, visible)


def render(
    pose: Pose,
    walls: Iterable[Segment] | npt.NDArray[np.float64],
    objects: Iterable[CameraObject | Mapping[str, Any]] = (),
    config: CameraConfig | None = None,
) -> Image.Image:
    """The camera image at `pose` (an RGB `PIL.Image` of `config.width` x `config.height`)."""
    return render_view(pose, walls, objects, config).image


def visible_objects(
    pose: Pose,
    walls: Iterable[Segment] | npt.NDArray[np.float64],
    objects: Iterable[CameraObject | Mapping[str, Any]],
    config: CameraConfig | None = None,
    min_pixels: int = 4,
) -> list[str]:
    """Ids of the objects showing on at least `min_pixels` pixels of the image at `pose`, most
    visible first (in the field of view, in range, not hidden by walls or nearer objects)."""
    seen = render_view(pose, walls, objects, config).visible
    return [i for i, n in sorted(seen.items(), key=lambda kv: (-kv[1], kv[0])) if n >= min_pixels]


def to_jpeg(image: Image.Image, quality: int = 85) -> bytes:
    """`image` as JPEG bytes."""
    if not 1 <= quality <= 95:
        raise ValueError(f"JPEG quality must be in 1..95, got {quality}")
    buf = io.BytesIO()
    image.convert("RGB").save(buf, format="JPEG", quality=quality, optimize=True)
    return buf.getvalue()


def thumbnail(image: Image.Image, max_size: Sequence[int] = (160, 120), quality: int = 70) -> bytes:
    """A JPEG thumbnail of `image` fitting in `max_size`, aspect ratio kept."""
    thumb = image.convert("RGB").copy()
    thumb.thumbnail((int(max_size[0]), int(max_size[1])), Image.Resampling.LANCZOS)
    return to_jpeg(thumb, quality)
