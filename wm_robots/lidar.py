"""Simulated 2D lidar: owns the sensor description (`LidarSpec`), the `Scan` it produces,
vectorised ray casting against line segments and circles (`cast_rays`, every beam against every
segment at once), scan simulation with range noise (`simulate_scan`), and a vectorised ray caster
on an occupancy grid (`cast_rays_grid`), used for expected ranges (particle filter beam model,
tests).

Ranges are metres along each beam; a beam that hits nothing within `max_range` reads exactly
`max_range` ("no return"), so ``ranges < max_range`` marks the hits.
Beam angles in a `Scan` are relative to the robot's heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from wm_robots.world import World

FloatArray = npt.NDArray[np.float64]
BoolGrid = npt.NDArray[np.bool_]

_PARALLEL = 1e-12
_ENDS = 1e-9  # segment parameter slack, so a ray through a corner meets one of its segments


@dataclass(frozen=True)
class LidarSpec:
    """A planar lidar: `n_beams` spread evenly over `fov` (radians, centred on the heading; a
    full turn when `fov` is 2*pi), ranges from `min_range` to `max_range`, Gaussian range noise
    of `range_sigma` metres on hits."""

    n_beams: int = 360
    fov: float = 2.0 * math.pi
    max_range: float = 8.0
    min_range: float = 0.05
    range_sigma: float = 0.01

    def __post_init__(self) -> None:
        if not (isinstance(self.n_beams, int) and self.n_beams >= 1):
            raise ValueError(f"n_beams must be an int >= 1, got {self.n_beams!r}")
        if not (0 < self.fov <= 2.0 * math.pi):
            raise ValueError(f"fov must be in (0, 2*pi], got {self.fov}")
        if not (0 <= self.min_range < self.max_range and math.isfinite(self.max_range)):
            raise ValueError(
                f"need 0 <= min_range < max_range < inf, got {self.min_range}, {self.max_range}"
            )
        if not (self.range_sigma >= 0):
            raise ValueError(f"range_sigma must be >= 0, got {self.range_sigma}")

    def angles(self) -> FloatArray:
        """Beam angles relative to the heading, (n_beams,), increasing."""
        if math.isclose(self.fov, 2.0 * math.pi):
            return -math.pi + np.arange(self.n_beams) * (2.0 * math.pi / self.n_beams)
        if self.n_beams == 1:
            return np.zeros(1)
        return np.linspace(-0.5 * self.fov, 0.5 * self.fov, self.n_beams)


@dataclass(frozen=True, eq=False)
class Scan:
    """One sweep: `ranges[i]` along relative angle `angles[i]`; `max_range` means no return."""

    ranges: FloatArray
    angles: FloatArray
    max_range: float
    hits: npt.NDArray[np.bool_] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.ranges.shape != self.angles.shape or self.ranges.ndim != 1:
            raise ValueError(
                f"ranges {self.ranges.shape} and angles {self.angles.shape} must be equal 1-D"
            )
        object.__setattr__(self, "hits", self.ranges < self.max_range)

    def subsample(self, n: int) -> Scan:
        """Every k-th beam so that about `n` remain (for the particle filter)."""
        k = max(1, len(self.ranges) // max(1, n))
        return Scan(self.ranges[::k].copy(), self.angles[::k].copy(), self.max_range)

    def endpoints(self, pose: tuple[float, float, float]) -> tuple[FloatArray, FloatArray]:
        """World coordinates of every beam's end (hit or `max_range` point) seen from `pose`."""
        x, y, theta = pose
        a = theta + self.angles
        return x + self.ranges * np.cos(a), y + self.ranges * np.sin(a)


def cast_rays(
    x: float,
    y: float,
    angles: npt.ArrayLike,
    segments: FloatArray,
    circles: FloatArray | None = None,
    max_range: float = math.inf,
) -> FloatArray:
    """Exact distance from (x, y) along each world-frame angle to the nearest segment
    ([x0, y0, x1, y1] rows) or circle ([x, y, r] rows), capped at `max_range` (no hit).

    All beams against all segments at once: (B, S) arrays; 360 beams x 100 segments take well
    under a millisecond.
    """
    a = np.asarray(angles, dtype=np.float64).ravel()
    dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]
    best = np.full(a.shape, max_range, dtype=np.float64)
    if len(segments):
        ax, ay = segments[:, 0][None, :], segments[:, 1][None, :]
        ex = (segments[:, 2] - segments[:, 0])[None, :]
        ey = (segments[:, 3] - segments[:, 1])[None, :]
        qx, qy = ax - x, ay - y  # from the ray origin to the segment start
        den = dx * ey - dy * ex  # cross(d, e)
        parallel = np.abs(den) < _PARALLEL
        safe = np.where(parallel, 1.0, den)
        t = (qx * ey - qy * ex) / safe  # along the ray
        u = (qx * dy - qy * dx) / safe  # along the segment, 0..1
        valid = ~parallel & (t >= 0.0) & (u >= -_ENDS) & (u <= 1.0 + _ENDS)
        t = np.where(valid, t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    if circles is not None and len(circles):
        cx, cy, cr = (circles[:, i][None, :] for i in range(3))
        fx, fy = cx - x, cy - y
        b = dx * fx + dy * fy  # projection of the centre on the ray
        disc = b * b - (fx * fx + fy * fy - cr * cr)
        root = np.sqrt(np.maximum(disc, 0.0))
        near, far = b - root, b + root
        t = np.where(near >= 0.0, near, far)  # from inside a circle: its far side
        t = np.where((disc >= 0.0) & (t >= 0.0), t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    return best


def simulate_scan(
    world: World,
    pose: tuple[float, float, float],
    spec: LidarSpec,
    rng: np.random.Generator | None = None,
) -> Scan:
    """A lidar sweep from `pose` in `world`: exact ranges plus N(0, range_sigma) on hits
    (noise-free without `rng`); readings below `min_range` or at/after `max_range` read
    `max_range` (no return)."""
    rel = spec.angles()
    x, y, theta = pose
    ranges = cast_rays(x, y, theta + rel, world.segments, world.circles, spec.max_range)
    hit = ranges < spec.max_range
    if rng is not None and spec.range_sigma > 0:
        ranges = ranges + np.where(hit, rng.normal(0.0, spec.range_sigma, ranges.shape), 0.0)
    bad = ~hit | (ranges >= spec.max_range) | (ranges < spec.min_range)
    ranges = np.where(bad, spec.max_range, ranges)
    return Scan(ranges, rel, spec.max_range)


def cast_rays_grid(
    occupied: BoolGrid,
    resolution: float,
    origin: tuple[float, float],
    xs: npt.ArrayLike,
    ys: npt.ArrayLike,
    angles: npt.ArrayLike,
    max_range: float,
    step: float | None = None,
    chunk: int = 16,
) -> FloatArray:
    """Distance along each ray (xs[i], ys[i], world-frame angles[i], all the same shape) to the
    first occupied cell of `occupied` (bool ``[gy, gx]``, origin = outer corner of cell (0, 0)),
    capped at `max_range`. Cells outside the grid are free.

    Rays are marched in samples of `step` metres (default resolution/2), `chunk` samples at a
    time for all still-unresolved rays together; the result is the distance of the first sample
    inside an occupied cell, so it is accurate to about one `step` (it may cut a cell's corner).
    """
    x = np.asarray(xs, dtype=np.float64)
    shape = x.shape
    x = x.ravel()
    y = np.asarray(ys, dtype=np.float64).ravel()
    a = np.asarray(angles, dtype=np.float64).ravel()
    if not (x.shape == y.shape == a.shape):
        raise ValueError("xs, ys and angles must have the same shape")
    step = 0.5 * resolution if step is None else step
    rows, cols = occupied.shape
    flat = occupied.ravel()
    ox, oy = origin
    # grid coordinates in cell units; rays start in cell space
    gx0, gy0 = (x - ox) / resolution, (y - oy) / resolution
    cdx, cdy = np.cos(a) * (step / resolution), np.sin(a) * (step / resolution)
    out = np.full(x.shape, max_range, dtype=np.float64)
    active = np.arange(x.size)
    n_steps = math.ceil(max_range / step)
    k0 = 0
    offsets = np.arange(chunk, dtype=np.float64)
    while active.size and k0 <= n_steps:
        ks = k0 + offsets[: min(chunk, n_steps + 1 - k0)]
        px = np.floor(gx0[active, None] + cdx[active, None] * ks[None, :]).astype(np.int64)
        py = np.floor(gy0[active, None] + cdy[active, None] * ks[None, :]).astype(np.int64)
        inside = (px >= 0) & (px < cols) & (py >= 0) & (py < rows)
        idx = np.where(inside, py * cols + px, 0)
        hit = inside & flat[idx]
        any_hit = hit.any(axis=1)
        first = hit.argmax(axis=1)
        found = active[any_hit]
        out[found] = np.minimum(max_range, (k0 + first[any_hit]) * step)
        active = active[~any_hit]
        k0 += chunk
    return out.reshape(shape)
