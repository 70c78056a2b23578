"""Frontier-based exploration: where the known free space meets the unknown, and which frontier
the mapping robot should drive to next in autonomous mode.

This module owns: frontier detection (`frontier_mask`, vectorised with numpy), grouping frontier
cells into frontiers (`label_components`, a hand-written flood fill over the few frontier cells;
`find_frontiers`), the information gain of a frontier (unknown cells within sensor range, read
from an integral image in O(1) per frontier) and the choice of a target (`choose_frontier`:
reachable frontiers only when a geodesic distance field is given, scored by gain against travel
distance). Pure functions over int8 occupancy grids (``[gy, gx]``, -1 unknown, 0..100 percent,
as in `wmds.services.grid`); no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

UNKNOWN: Final = -1

BoolGrid = npt.NDArray[np.bool_]
Point = tuple[float, float]
Cell = tuple[int, int]  # (gx, gy)

_N4: Final = ((1, 0), (-1, 0), (0, 1), (0, -1))
_N8: Final = (*_N4, (1, 1), (-1, 1), (1, -1), (-1, -1))


def _shift_any(mask: BoolGrid, offsets: Iterable[tuple[int, int]]) -> BoolGrid:
    """Cells with a True neighbour at any of `offsets` (dx, dy); outside the grid counts False."""
    h, w = mask.shape
    p = np.zeros((h + 2, w + 2), dtype=bool)
    p[1:-1, 1:-1] = mask
    out = np.zeros((h, w), dtype=bool)
    for dx, dy in offsets:
        out |= p[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
    return out


def free_mask(grid: npt.NDArray[np.integer], free_threshold: int = 25) -> BoolGrid:
    """Known cells believed free (0 <= occupancy < `free_threshold`)."""
    g = np.asarray(grid)
    return (g != UNKNOWN) & (g >= 0) & (g < free_threshold)


def frontier_mask(
    grid: npt.NDArray[np.integer], free_threshold: int = 25, connectivity: int = 4
) -> BoolGrid:
    """Frontier cells: known free cells with an unknown neighbour (4- or 8-connected)."""
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    g = np.asarray(grid)
    unknown = g == UNKNOWN
    near_unknown = _shift_any(unknown, _N4 if connectivity == 4 else _N8)
    return free_mask(g, free_threshold) & near_unknown


def label_components(mask: BoolGrid, connectivity: int = 8) -> tuple[npt.NDArray[np.int32], int]:
    """Connected components of `mask`: (labels, count), labels 1..count on True cells, 0
    elsewhere; numbered in row-major order of each component's first cell. A flood fill over the
    True cells only, so its cost follows the number of True cells, not the grid size."""
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    labels = np.zeros((h, w), dtype=np.int32)
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return labels, 0
    flat = (ys * w + xs).tolist()
    todo = set(flat)
    offs = _N4 if connectivity == 4 else _N8
    out = labels.ravel()
    count = 0
    for seed in flat:  # row-major order
        if seed not in todo:
            continue
        count += 1
        todo.discard(seed)
        stack = [seed]
        while stack:
            cur = stack.pop()
            out[cur] = count
            cy, cx = divmod(cur, w)
            for dx, dy in offs:
                nx, ny = cx + dx, cy + dy
                if 0 <= nx < w and 0 <= ny < h:
                    nb = ny * w + nx
                    if nb in todo:
                        todo.discard(nb)
                        stack.append(nb)
    return labels, count


@dataclass(frozen=True, slots=True)
class Frontier:
    """One frontier: its cells (an (n, 2) array of (gx, gy)), the world centroid of those cells,
    a `target` cell on the frontier itself (the one nearest the centroid: a centroid may fall in
    unknown space or in a wall) with its world point, and the `gain` (unknown cells within the
    sensor range of the target; 0 until computed)."""

    label: int
    cells: npt.NDArray[np.int64]
    centroid: Point
    target_cell: Cell
    target: Point
    gain: int = 0

    @property
    def size(self) -> int:
        return int(self.cells.shape[0])


def _integral(mask: BoolGrid) -> npt.NDArray[np.int64]:
    h, w = mask.shape
    ii = np.zeros((h + 1, w + 1), dtype=np.int64)
    ii[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0, dtype=np.int64), axis=1)
    return ii


def _box_count(ii: npt.NDArray[np.int64], cell: Cell, half: int) -> int:
    """True cells of the mask in the square of half-size `half` around `cell` (clipped)."""
    h, w = ii.shape[0] - 1, ii.shape[1] - 1
    gx, gy = cell
    x0, x1 = max(0, gx - half), min(w, gx + half + 1)
    y0, y1 = max(0, gy - half), min(h, gy + half + 1)
    if x0 >= x1 or y0 >= y1:
        return 0
    return int(ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0])


def find_frontiers(
    grid: npt.NDArray[np.integer],
    resolution: float,
    origin_x: float,
    origin_y: float,
    *,
    min_size: int = 3,
    free_threshold: int = 25,
    sensor_range_m: float = 3.0,
) -> list[Frontier]:
    """The frontiers of `grid` with at least `min_size` cells, largest first, each with its
    information gain (unknown cells within a `sensor_range_m` square around its target)."""
    g = np.asarray(grid)
    fmask = frontier_mask(g, free_threshold)
    labels, count = label_components(fmask, connectivity=8)
    if count == 0:
        return []
    ii = _integral(g == UNKNOWN)
    half = max(1, round(sensor_range_m / resolution))
    ys, xs = np.nonzero(labels)
    ls = labels[ys, xs]
    order = np.argsort(ls, kind="stable")
    ys, xs, ls = ys[order], xs[order], ls[order]
    bounds = np.searchsorted(ls, np.arange(1, count + 2))
    out: list[Frontier] = []
    for k in range(count):
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        if hi - lo < min_size:
            continue
        cx, cy = xs[lo:hi], ys[lo:hi]
        mx, my = float(cx.mean()), float(cy.mean())
        i = int(np.argmin((cx - mx) ** 2 + (cy - my) ** 2))
        tcell = (int(cx[i]), int(cy[i]))
        out.append(
            Frontier(
                label=k + 1,
                cells=np.stack([cx, cy], axis=1).astype(np.int64),
                centroid=(origin_x + (mx + 0.5) * resolution, origin_y + (my + 0.5) * resolution),
                target_cell=tcell,
                target=(
                    origin_x + (tcell[0] + 0.5) * resolution,
                    origin_y + (tcell[1] + 0.5) * resolution,
                ),
                gain=_box_count(ii, tcell, half),
            )
        )
    out.sort(key=lambda f: (-f.size, f.label))
    return out


@dataclass(frozen=True, slots=True)
class FrontierChoice:
    """The chosen frontier, the point to drive to, its travel distance (geodesic when a distance
    field was given, else straight-line) and its score."""

    frontier: Frontier
    target: Point
    distance_m: float
    score: float


def choose_frontier(
    frontiers: Iterable[Frontier],
    robot_xy: Point,
    resolution: float,
    origin_x: float,
    origin_y: float,
    *,
    distance_field: npt.NDArray[np.float64] | None = None,
    gain_weight: float = 0.0,
    min_distance_m: float = 0.5,
    exclude: Iterable[Point] = (),
    exclude_radius_m: float = 0.5,
) -> FrontierChoice | None:
    """Pick where to explore next, or None when no frontier qualifies (exploration is done).

    With `distance_field` (metres from the robot over the inflated grid, ``inf`` unreachable,
    e.g. `wm_robots.planner.distance_field`), a frontier's distance is that of its nearest
    reachable cell, which becomes the target; unreachable frontiers are skipped. Without it, the
    straight-line distance to the frontier's target. Score = `gain_weight` * gain * cell area
    (m^2 of unknown in view) minus distance: with the default weight 0 this is "nearest
    reachable". Frontiers closer than `min_distance_m` (the robot is already there and they did
    not go away) and those within `exclude_radius_m` of an `exclude` point (targets that failed
    before) are skipped.
    """
    rx, ry = robot_xy
    bad = [(float(x), float(y)) for x, y in exclude]
    best: FrontierChoice | None = None
    area = resolution * resolution
    for f in frontiers:
        if distance_field is not None:
            d = distance_field[f.cells[:, 1], f.cells[:, 0]]
            i = int(np.argmin(d))
            dist = float(d[i])
            if not math.isfinite(dist):
                continue
            cx, cy = int(f.cells[i, 0]), int(f.cells[i, 1])
            target = (origin_x + (cx + 0.5) * resolution, origin_y + (cy + 0.5) * resolution)
        else:
            target = f.target
            dist = math.hypot(target[0] - rx, target[1] - ry)
        if math.hypot(target[0] - rx, target[1] - ry) < min_distance_m:
            continue
        if any(math.hypot(target[0] - x, target[1] - y) < exclude_radius_m for x, y in bad):
            continue
        score = gain_weight * f.gain * area - dist
        if best is None or score > best.score:
            best = FrontierChoice(f, target, dist, score)
    return best


def explored_fraction(grid: npt.NDArray[np.integer]) -> float:
    """Share of cells that are known (not unknown)."""
    g = np.asarray(grid)
    return float(np.count_nonzero(g != UNKNOWN)) / max(1, g.size)
