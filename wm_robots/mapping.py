"""Occupancy mapping in log-odds: owns the mapping robot's map (`OccupancyMap`): the inverse
sensor model that integrates lidar scans (free cells along each beam, an occupied cell at each
hit, clamped log-odds), growth of the grid by whole tiles when the robot's scans leave its
bounds, export to the grid service's cell format (`to_occupancy`: int8, -1 unknown, 0..100) and
tracking of changed tiles (`take_changed_tiles`) so the publisher sends only those.

Geometry follows `wmds.services.grid.GridMeta` (this module does not import it, to stay free of
the service's I/O): `resolution` m/cell, `width` x `height` cells, `origin_x`, `origin_y` the
world position of the outer corner of cell (0, 0); arrays are indexed ``[gy, gx]``; tiles are
`tile_size` squares counted from cell (0, 0), indexed (tx, ty) = (column, row). Growth keeps old
cells at the same place in their tile (it shifts by whole tiles), like
`OccupancyGrid.grown_to_include`; `generation` counts growths, so a publisher knows when to send
a new meta.

A map can start from cells published earlier (`merge_known`, e.g. a restarted robot's held
map): a cell known there and unknown here takes that value back as log-odds (its percentage's
logit, clamped); a cell known here keeps its own. The known cells never shrink, so a map
merged with a grid and published never has fewer known cells than that grid.

One update per cell per scan: a cell crossed by several beams of a scan gets `l_free` once, a
hit cell gets `l_occ` once, and a cell both hit and crossed in one scan counts as hit.

Two optional refinements of the inverse sensor model (`LogOddsParams`, off by default): free
updates stop a margin before each hit that grows at grazing incidence (beams skimming a wall do
not carve it free), and a hit next to a confidently occupied cell along its beam is credited to
that cell (range noise does not grow walls a cell thicker). See docs/robots.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolGrid = npt.NDArray[np.bool_]
Int8Grid = npt.NDArray[np.int8]
TileIndex = tuple[int, int]

UNKNOWN: Final = -1
SIDE_MAX: Final = 1 << 15  # cells along one side (as the grid service)


@dataclass(frozen=True)
class LogOddsParams:
    """Inverse sensor model: log-odds added to a free / hit cell per scan, and the clamp."""

    l_free: float = -0.4
    l_occ: float = 0.85
    l_min: float = -2.0
    l_max: float = 3.5
    free_on_no_return: bool = True  # a beam without return clears cells up to max_range
    # Hit-aware free space (all off by default, the plain model above): a beam clears cells
    # only up to ``range - margin`` with ``margin = max(free_margin_cells, grazing_cells /
    # sin(incidence)) * resolution``, capped at `max_free_margin_m`, so that beams skimming
    # along a wall do not carve its cells free (incidence estimated from the neighbouring
    # beams' endpoints).
    free_margin_cells: float = 0.0
    grazing_cells: float = 0.0
    max_free_margin_m: float = 1.0
    # Hit association: a hit falling in a cell below `snap_logodds` while the cell one step
    # before or after it along the beam is at or above it is credited to that confident cell
    # (range noise and small pose errors then do not grow walls a cell thicker). None: off.
    # Meant with free_margin_cells >= 1, so the beam does not clear the cell it was moved from.
    snap_logodds: float | None = None

    def __post_init__(self) -> None:
        if not (self.l_free < 0 < self.l_occ):
            raise ValueError(f"need l_free < 0 < l_occ, got {self.l_free}, {self.l_occ}")
        if not (self.l_min < 0 < self.l_max):
            raise ValueError(f"need l_min < 0 < l_max, got {self.l_min}, {self.l_max}")
        if not (self.free_margin_cells >= 0 and self.grazing_cells >= 0):
            raise ValueError("free_margin_cells and grazing_cells must be >= 0")
        if not (self.max_free_margin_m >= 0):
            raise ValueError(f"max_free_margin_m must be >= 0, got {self.max_free_margin_m}")


class OccupancyMap:
    """A growing log-odds occupancy grid (float32 ``logodds[gy, gx]`` plus a `known` mask)."""

    def __init__(
        self,
        resolution: float = 0.05,
        width: int = 64,
        height: int = 64,
        origin_x: float = 0.0,
        origin_y: float = 0.0,
        tile_size: int = 64,
        params: LogOddsParams | None = None,
    ) -> None:
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ValueError(f"resolution must be a positive number of metres, got {resolution}")
        if not (1 <= width <= SIDE_MAX and 1 <= height <= SIDE_MAX):
            raise ValueError(f"width and height must be 1..{SIDE_MAX}, got {width}x{height}")
        if tile_size < 1:
            raise ValueError(f"tile_size must be >= 1, got {tile_size}")
        self.resolution = float(resolution)
        self.origin_x = float(origin_x)
        self.origin_y = float(origin_y)
        self.tile_size = int(tile_size)
        self.params = params or LogOddsParams()
        self.logodds = np.zeros((height, width), dtype=np.float32)
        self.known = np.zeros((height, width), dtype=bool)
        self.generation = 0
        self._changed: set[TileIndex] = set()

    @classmethod
    def centred(
        cls,
        x: float,
        y: float,
        size: float = 12.8,
        resolution: float = 0.05,
        tile_size: int = 64,
        params: LogOddsParams | None = None,
        cell_offset: float = 0.5,
    ) -> OccupancyMap:
        """A map of about `size` metres square (whole tiles) centred near (x, y), its origin on a
        multiple of the tile's side in metres less `cell_offset` cells, so maps started by
        different robots line up. The default half-cell offset puts walls that lie on round
        coordinates (multiples of the cell size) in the middle of a cell rather than on a cell
        border, where sensor noise would smear each wall over two cells."""
        tile_m = tile_size * resolution
        tiles = max(1, math.ceil(size / tile_m))
        shift = cell_offset * resolution
        ox = math.floor((x - 0.5 * tiles * tile_m) / tile_m) * tile_m - shift
        oy = math.floor((y - 0.5 * tiles * tile_m) / tile_m) * tile_m - shift
        cells = (tiles + 1) * tile_size
        return cls(resolution, cells, cells, ox, oy, tile_size, params)

    # --------------------------------------------------------------------------- geometry
    @property
    def width(self) -> int:
        return int(self.logodds.shape[1])

    @property
    def height(self) -> int:
        return int(self.logodds.shape[0])

    @property
    def origin(self) -> tuple[float, float]:
        return (self.origin_x, self.origin_y)

    @property
    def tiles_x(self) -> int:
        return -(-self.width // self.tile_size)

    @property
    def tiles_y(self) -> int:
        return -(-self.height // self.tile_size)

    def meta(self) -> dict[str, float | int]:
        """Keyword arguments of `wmds.services.grid.GridMeta` (without `frame`)."""
        return {
            "resolution": self.resolution,
            "width": self.width,
            "height": self.height,
            "origin_x": self.origin_x,
            "origin_y": self.origin_y,
            "tile_size": self.tile_size,
        }

    def world_to_grid(self, x: float, y: float) -> tuple[int, int]:
        """Cell (gx, gy) holding world point (x, y) (possibly outside the grid)."""
        return (
            math.floor((x - self.origin_x) / self.resolution),
            math.floor((y - self.origin_y) / self.resolution),
        )

    def grid_to_world(self, gx: int, gy: int) -> tuple[float, float]:
        """World position of the centre of cell (gx, gy)."""
        return (
            self.origin_x + (gx + 0.5) * self.resolution,
            self.origin_y + (gy + 0.5) * self.resolution,
        )

    def ensure_contains(self, xmin: float, ymin: float, xmax: float, ymax: float) -> bool:
        """Grow (by whole tiles, unknown cells) so the world box lies inside; True if it grew.
        Every tile holding a known cell is then reported changed (the layout moved)."""
        gx0, gy0 = self.world_to_grid(xmin, ymin)
        gx1, gy1 = self.world_to_grid(xmax, ymax)
        size = self.tile_size
        shift_x = -(-max(0, -gx0) // size) * size
        shift_y = -(-max(0, -gy0) // size) * size
        width = max(self.width + shift_x, _round_up(gx1 + 1 + shift_x, size))
        height = max(self.height + shift_y, _round_up(gy1 + 1 + shift_y, size))
        if (shift_x, shift_y, width, height) == (0, 0, self.width, self.height):
            return False
        if width > SIDE_MAX or height > SIDE_MAX:
            raise ValueError(f"map would grow to {width}x{height} cells, over {SIDE_MAX} a side")
        logodds = np.zeros((height, width), dtype=np.float32)
        known = np.zeros((height, width), dtype=bool)
        logodds[shift_y : shift_y + self.height, shift_x : shift_x + self.width] = self.logodds
        known[shift_y : shift_y + self.height, shift_x : shift_x + self.width] = self.known
        self.logodds, self.known = logodds, known
        self.origin_x -= shift_x * self.resolution
        self.origin_y -= shift_y * self.resolution
        self.generation += 1
        self._changed = set(_tiles_of(np.argwhere(known), 0, 0, size))
        return True

    # ---------------------------------------------------------------------------- updates
    def integrate_scan(
        self,
        pose: tuple[float, float, float],
        ranges: npt.ArrayLike,
        angles: npt.ArrayLike,
        max_range: float,
    ) -> None:
        """Apply one scan taken at `pose` (beam `angles` relative to the heading; a range at or
        beyond `max_range`, or not finite, is no return). Grows the map first if needed."""
        x, y, theta = (float(v) for v in pose)
        r = np.asarray(ranges, dtype=np.float64).ravel()
        a = np.asarray(angles, dtype=np.float64).ravel() + theta
        if r.shape != a.shape:
            raise ValueError(f"ranges {r.shape} and angles {a.shape} differ")
        hit = np.isfinite(r) & (r < max_range) & (r >= 0)
        p = self.params
        cos, sin = np.cos(a), np.sin(a)
        hit_r = np.where(hit, r, 0.0)
        end_x, end_y = x + hit_r * cos, y + hit_r * sin
        margin = self._free_margins(hit, hit_r, end_x, end_y, a, cos, sin)
        clear = np.where(hit, np.maximum(0.0, hit_r - margin),
                         max_range if p.free_on_no_return else 0.0)  # fmt: skip
        far_x, far_y = x + np.maximum(clear, hit_r) * cos, y + np.maximum(clear, hit_r) * sin
        pad = self.resolution  # room for a hit credited one cell further along its beam
        box_x0, box_x1 = float(far_x.min(initial=x)) - pad, float(far_x.max(initial=x)) + pad
        box_y0, box_y1 = float(far_y.min(initial=y)) - pad, float(far_y.max(initial=y)) + pad
        self.ensure_contains(box_x0, box_y0, box_x1, box_y1)
        res = self.resolution
        # Window of the grid this scan can touch.
        gx_lo, gy_lo = self.world_to_grid(box_x0, box_y0)
        gx_hi, gy_hi = self.world_to_grid(box_x1, box_y1)
        gx_lo, gy_lo = max(0, gx_lo), max(0, gy_lo)
        gx_hi, gy_hi = min(self.width - 1, gx_hi), min(self.height - 1, gy_hi)
        win_w, win_h = gx_hi - gx_lo + 1, gy_hi - gy_lo + 1
        ox = self.origin_x + gx_lo * res
        oy = self.origin_y + gy_lo * res
        # Free cells: samples every half cell along each beam, strictly before its end.
        step = 0.5 * res
        n = math.ceil(float(clear.max(initial=0.0)) / step)
        free = np.zeros(win_h * win_w, dtype=bool)
        if n:
            t = np.arange(n) * step
            keep = t[None, :] < clear[:, None]
            tt = np.broadcast_to(t[None, :], keep.shape)[keep]
            cc = np.broadcast_to(cos[:, None], keep.shape)[keep]
            ss = np.broadcast_to(sin[:, None], keep.shape)[keep]
            free[_window_index(x + tt * cc, y + tt * ss, ox, oy, res, win_w, win_h)] = True
        hx, hy = self._associate_hits(end_x[hit], end_y[hit], cos[hit], sin[hit])
        occ = np.zeros(win_h * win_w, dtype=bool)
        occ[_window_index(hx, hy, ox, oy, res, win_w, win_h)] = True
        free &= ~occ
        free, occ = free.reshape(win_h, win_w), occ.reshape(win_h, win_w)
        view = (slice(gy_lo, gy_hi + 1), slice(gx_lo, gx_hi + 1))
        lo, kn = self.logodds[view], self.known[view]
        before = _export(lo, kn)
        lo += np.where(free, np.float32(p.l_free), np.float32(0.0))
        lo += np.where(occ, np.float32(p.l_occ), np.float32(0.0))
        np.clip(lo, p.l_min, p.l_max, out=lo)
        kn |= free | occ
        after = _export(lo, kn)
        self._changed.update(_tiles_of(np.argwhere(before != after), gy_lo, gx_lo, self.tile_size))

    def _free_margins(
        self,
        hit: npt.NDArray[np.bool_],
        r: FloatArray,
        ex: FloatArray,
        ey: FloatArray,
        a: FloatArray,
        cos: FloatArray,
        sin: FloatArray,
    ) -> FloatArray:
        """Per beam, how far before its hit the free updates stop (m): at least
        `free_margin_cells`, and `grazing_cells / sin(incidence)` cells, where the incidence is
        the angle between the beam and the surface through its endpoint and the nearer
        neighbouring endpoint (`r`: the hit ranges; a beam without a usable neighbour counts as
        at 30 degrees), capped at `max_free_margin_m`."""
        p, res = self.params, self.resolution
        n = len(ex)
        if n == 0 or (p.free_margin_cells == 0.0 and p.grazing_cells == 0.0):
            return np.zeros(n)
        sin_inc = np.full(n, 0.5)
        if n >= 2 and p.grazing_cells > 0.0:
            gap = np.abs((a - np.roll(a, 1) + math.pi) % (2 * math.pi) - math.pi)
            link = hit & np.roll(hit, 1) & (gap < math.radians(5.0))  # beam i and i-1
            dx, dy = ex - np.roll(ex, 1), ey - np.roll(ey, 1)
            seg = np.where(link, np.hypot(dx, dy), np.inf)  # segment (i-1, i)
            # Same surface when the gap between the two endpoints is what a surface at 3
            # degrees of incidence or more would give (or under 0.3 m).
            near = np.maximum(0.3, 20.0 * np.minimum(r, np.roll(r, 1)) * gap)
            seg = np.where(seg < near, seg, np.inf)
            seg_next = np.roll(seg, -1)  # segment (i, i+1)
            use_prev = seg <= seg_next
            tx = np.where(use_prev, dx, np.roll(dx, -1))
            ty = np.where(use_prev, dy, np.roll(dy, -1))
            length = np.minimum(seg, seg_next)
            ok = np.isfinite(length) & (length > 0)
            cross = np.abs(cos * ty - sin * tx) / np.where(ok, length, 1.0)
            sin_inc = np.where(ok, np.minimum(1.0, cross), sin_inc)
        cells = np.maximum(p.free_margin_cells, p.grazing_cells / np.maximum(sin_inc, 1e-3))
        return np.minimum(p.max_free_margin_m, cells * res)

    def _associate_hits(
        self, hx: FloatArray, hy: FloatArray, cos: FloatArray, sin: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Hit points, each moved one cell back or forth along its beam when its own cell is
        not confidently occupied but that neighbour is (`LogOddsParams.snap_logodds`)."""
        snap = self.params.snap_logodds
        if snap is None or len(hx) == 0:
            return hx, hy
        res = self.resolution
        bx, by = hx - res * cos, hy - res * sin
        fx, fy = hx + res * cos, hy + res * sin
        here, back, fwd = (self._logodds_at(*xy) for xy in ((hx, hy), (bx, by), (fx, fy)))
        weak = here < snap
        to_back = weak & (back >= snap) & (back >= fwd)
        to_fwd = weak & ~to_back & (fwd >= snap)
        return (np.where(to_back, bx, np.where(to_fwd, fx, hx)),
                np.where(to_back, by, np.where(to_fwd, fy, hy)))  # fmt: skip

    def _logodds_at(self, xs: FloatArray, ys: FloatArray) -> npt.NDArray[np.float32]:
        """Log-odds of the cells holding the points (0 outside the grid)."""
        gx = np.floor((xs - self.origin_x) / self.resolution).astype(np.int64)
        gy = np.floor((ys - self.origin_y) / self.resolution).astype(np.int64)
        ok = (gx >= 0) & (gx < self.width) & (gy >= 0) & (gy < self.height)
        out = np.zeros(len(xs), dtype=np.float32)
        out[ok] = self.logodds[gy[ok], gx[ok]]
        return out

    def merge_known(
        self, cells: npt.ArrayLike, origin_x: float, origin_y: float, resolution: float
    ) -> int:
        """Take the cells of a grid (int8 ``[gy, gx]``, -1 unknown, 0..100, outer corner of
        cell (0, 0) at the origin) where this map knows nothing, growing it by whole tiles to
        hold them; cells known here stay as they are. The grid must share the resolution and
        lie on this map's cell lattice (`ValueError` otherwise). Returns the cells taken; their
        tiles are reported changed."""
        grid = np.asarray(cells)
        if grid.ndim != 2:
            raise ValueError(f"cells must be a 2-D grid, got shape {grid.shape}")
        if grid.size and (grid.min() < UNKNOWN or grid.max() > 100):
            raise ValueError("cells must be -1 (unknown) or 0..100")
        if not math.isclose(resolution, self.resolution, rel_tol=1e-9):
            raise ValueError(f"resolution {resolution} m is not this map's {self.resolution} m")
        shift = ((origin_x - self.origin_x) / self.resolution,
                 (origin_y - self.origin_y) / self.resolution)  # fmt: skip
        if not all(math.isfinite(v) and abs(v - round(v)) < 1e-6 for v in shift):
            raise ValueError(
                f"origin ({origin_x}, {origin_y}) is not on this map's cell lattice"
                f" (offset {shift[0]:.3f}, {shift[1]:.3f} cells)"
            )
        known = np.argwhere(grid >= 0)
        if len(known) == 0:
            return 0
        res = self.resolution
        (gy0, gx0), (gy1, gx1) = known.min(axis=0), known.max(axis=0)
        dx, dy = round(shift[0]), round(shift[1])
        if dx + gx0 < 0 or dy + gy0 < 0 or dx + gx1 >= self.width or dy + gy1 >= self.height:
            lo = (origin_x + (gx0 + 0.5) * res, origin_y + (gy0 + 0.5) * res)
            hi = (origin_x + (gx1 + 0.5) * res, origin_y + (gy1 + 0.5) * res)
            self.ensure_contains(lo[0], lo[1], hi[0], hi[1])
            dx = round((origin_x - self.origin_x) / res)  # growth moved the origin
            dy = round((origin_y - self.origin_y) / res)
        # The overlap of the grid with this map, in both index spaces.
        x0, y0 = max(0, dx), max(0, dy)
        x1, y1 = min(self.width, dx + grid.shape[1]), min(self.height, dy + grid.shape[0])
        if x0 >= x1 or y0 >= y1:
            return 0
        src = grid[y0 - dy : y1 - dy, x0 - dx : x1 - dx]
        view = (slice(y0, y1), slice(x0, x1))
        take = (src >= 0) & ~self.known[view]
        taken = int(np.count_nonzero(take))
        if taken:
            self.logodds[view][take] = self._logodds_of(src[take])
            self.known[view][take] = True
            self._changed.update(_tiles_of(np.argwhere(take), y0, x0, self.tile_size))
        return taken

    def _logodds_of(self, percent: npt.NDArray[np.generic]) -> npt.NDArray[np.float32]:
        """Log-odds of exported cells (0..100), clamped: `to_occupancy` gives them back."""
        p = np.clip(percent.astype(np.float64) / 100.0, 1e-6, 1.0 - 1e-6)
        lo = np.log(p / (1.0 - p))
        return np.clip(lo, self.params.l_min, self.params.l_max).astype(np.float32)

    def take_changed_tiles(self) -> set[TileIndex]:
        """Tiles (tx, ty) whose exported cells changed since the last call (all tiles holding
        known cells after a growth); resets the record."""
        changed, self._changed = self._changed, set()
        return changed

    # ----------------------------------------------------------------------------- export
    def to_occupancy(self) -> Int8Grid:
        """Cells as the grid service wants them: int8, -1 unknown, else round(100 * p)."""
        return _export(self.logodds, self.known)

    def probabilities(self) -> FloatArray:
        """Occupancy probability of every cell (0.5 where unknown)."""
        return 1.0 / (1.0 + np.exp(-self.logodds.astype(np.float64)))

    def occupied_mask(self, threshold: float = 0.65) -> BoolGrid:
        """Known cells with probability above `threshold`."""
        return self.known & (self.probabilities() > threshold)

    def free_mask(self, threshold: float = 0.35) -> BoolGrid:
        """Known cells with probability below `threshold`."""
        return self.known & (self.probabilities() < threshold)

    def tile_slices(self, tx: int, ty: int) -> tuple[slice, slice]:
        """Rows and columns of tile (tx, ty): ``to_occupancy()[tile_slices(tx, ty)]``."""
        s = self.tile_size
        return (slice(ty * s, min((ty + 1) * s, self.height)),
                slice(tx * s, min((tx + 1) * s, self.width)))  # fmt: skip

    def __repr__(self) -> str:
        return (
            f"OccupancyMap({self.width}x{self.height} @ {self.resolution} m, "
            f"origin=({self.origin_x}, {self.origin_y}), {int(self.known.sum())} known)"
        )


def _round_up(value: int, step: int) -> int:
    return -(-value // step) * step


def _export(logodds: npt.NDArray[np.float32], known: BoolGrid) -> Int8Grid:
    p = 1.0 / (1.0 + np.exp(-logodds.astype(np.float64)))
    return np.where(known, np.rint(100.0 * p), UNKNOWN).astype(np.int8)


def _window_index(
    xs: FloatArray, ys: FloatArray, ox: float, oy: float, res: float, w: int, h: int
) -> npt.NDArray[np.int64]:
    gx = np.floor((xs - ox) / res).astype(np.int64)
    gy = np.floor((ys - oy) / res).astype(np.int64)
    ok = (gx >= 0) & (gx < w) & (gy >= 0) & (gy < h)
    return gy[ok] * w + gx[ok]


def _tiles_of(cells: npt.NDArray[np.int64], gy0: int, gx0: int, size: int) -> set[TileIndex]:
    """Tiles (tx, ty) of cells given as (gy, gx) rows offset by (gy0, gx0)."""
    if len(cells) == 0:
        return set()
    ty = (cells[:, 0] + gy0) // size
    tx = (cells[:, 1] + gx0) // size
    span = int(tx.max()) + 1
    # One integer per tile: a 1-D unique is much faster than np.unique(axis=0).
    return {(int(i % span), int(i // span)) for i in np.unique(ty * span + tx)}
