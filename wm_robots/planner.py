"""Path planning on an occupancy grid: A* (8-connected, octile heuristic) on an obstacle-inflated
grid, then line-of-sight pruning of the cell path into a few world waypoints.

This module owns: world <-> grid conversion (`GridFrame`), obstacle inflation (`inflate`, a
vectorised numpy dilation), the traversal-cost map (`cost_map`: blocked, free, costly unknown and a
soft clearance band by the walls), the search (`plan`, `distance_field`) and path pruning
(`prune_path`). Pure functions over numpy arrays: no I/O, no asyncio, no world model.

Grid convention (the same as `wmds.services.grid`): ``grid[gy, gx]`` int8, -1 unknown, 0..100
occupancy in percent; cell (gx, gy) covers x in [origin_x + gx*res, origin_x + (gx+1)*res), and
likewise y. The result of `plan` is either a `Plan` or a `NoPath` naming the reason.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

UNKNOWN: Final = -1
SQRT2: Final = math.sqrt(2.0)

BoolGrid = npt.NDArray[np.bool_]
FloatGrid = npt.NDArray[np.float64]
Cell = tuple[int, int]  # (gx, gy)
Point = tuple[float, float]  # (x, y) in metres

# Move order: the 4 orthogonal moves, then the 4 diagonals: (dx, dy, step length in cells).
_MOVES: Final[tuple[tuple[int, int, float], ...]] = (
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, SQRT2),
    (-1, 1, SQRT2),
    (1, -1, SQRT2),
    (-1, -1, SQRT2),
)


# --------------------------------------------------------------------------------------- frames
@dataclass(frozen=True, slots=True)
class GridFrame:
    """Where a grid sits in the world: `resolution` m/cell, the world position of the outer corner
    of cell (0, 0), and the grid's size in cells."""

    resolution: float
    origin_x: float
    origin_y: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise ValueError(
                f"resolution must be a positive number of metres, got {self.resolution}"
            )
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"grid size must be positive, got {self.width}x{self.height}")

    @classmethod
    def for_grid(
        cls, grid: npt.NDArray[np.generic], resolution: float, origin_x: float, origin_y: float
    ) -> GridFrame:
        """The frame of `grid` (indexed ``[gy, gx]``)."""
        height, width = grid.shape
        return cls(resolution, origin_x, origin_y, int(width), int(height))

    def world_to_grid(self, x: float, y: float) -> Cell:
        return world_to_grid(x, y, self.resolution, self.origin_x, self.origin_y)

    def grid_to_world(self, gx: int, gy: int) -> Point:
        return grid_to_world(gx, gy, self.resolution, self.origin_x, self.origin_y)

    def contains(self, gx: int, gy: int) -> bool:
        return 0 <= gx < self.width and 0 <= gy < self.height

    def contains_point(self, x: float, y: float) -> bool:
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        return self.contains(*self.world_to_grid(x, y))


def world_to_grid(x: float, y: float, resolution: float, origin_x: float, origin_y: float) -> Cell:
    """The cell (gx, gy) that contains the world point (x, y); it may be outside the grid."""
    return (math.floor((x - origin_x) / resolution), math.floor((y - origin_y) / resolution))


def grid_to_world(gx: int, gy: int, resolution: float, origin_x: float, origin_y: float) -> Point:
    """The world position of the centre of cell (gx, gy)."""
    return (origin_x + (gx + 0.5) * resolution, origin_y + (gy + 0.5) * resolution)


# ------------------------------------------------------------------------------------ cost maps
def disk_offsets(radius_cells: float) -> list[Cell]:
    """Every offset (dx, dy) with dx^2 + dy^2 <= radius^2: the footprint of a round robot."""
    r = max(0.0, float(radius_cells)) + 1e-9
    n = math.floor(r)
    ys, xs = np.mgrid[-n : n + 1, -n : n + 1]
    keep = xs * xs + ys * ys <= r * r
    return [(int(dx), int(dy)) for dx, dy in zip(xs[keep], ys[keep], strict=True)]


def inflate(mask: BoolGrid, radius_cells: float) -> BoolGrid:
    """Dilate `mask` by a disk of `radius_cells`: every cell within that distance (centre to
    centre) of a True cell becomes True. Vectorised: one shifted OR per row of the disk, using a
    per-row run (a 1D dilation by a prefix sum), so the cost is O(rows of the disk) array ops."""
    mask = np.asarray(mask, dtype=bool)
    r = max(0.0, float(radius_cells)) + 1e-9
    n = math.floor(r)
    if n == 0 or not mask.any():
        return mask.copy()
    h, w = mask.shape
    out = np.zeros_like(mask)
    # Horizontal dilations by each half-width needed, computed once each with a prefix sum.
    padded = np.zeros((h, w + 2 * n + 1), dtype=np.int32)
    padded[:, n + 1 : n + 1 + w] = mask
    csum = np.cumsum(padded, axis=1)
    runs: dict[int, BoolGrid] = {}
    for dy in range(-n, n + 1):
        half = min(n, math.floor(math.sqrt(max(0.0, r * r - dy * dy))))
        row = runs.get(half)
        if row is None:
            # cells x with any True in [x - half, x + half]
            lo = np.arange(w) + n - half  # index into csum of x - half - 1 (shifted by n + 1)
            hi = np.arange(w) + n + 1 + half
            row = (csum[:, hi] - csum[:, lo]) > 0
            runs[half] = row
        # vertical shift by dy
        if dy >= 0:
            out[dy:, :] |= row[: h - dy, :]
        else:
            out[: h + dy, :] |= row[-dy:, :]
    return out


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """How a grid becomes traversal costs.

    `occupied_threshold`: cells at or above it (percent) are obstacles. `robot_radius_m`: obstacles
    grow by it (the robot is then a point). `unknown`: ``"blocked"``, ``"costly"`` (each unknown
    cell costs `unknown_cost` times a free one) or ``"free"``. `clearance_m` / `clearance_cost`:
    a soft band beyond the inflation where cells cost more, so paths keep off walls when they can.
    `goal_tolerance_m`: a goal inside the inflated band (not in an obstacle) moves to the nearest
    free cell within this distance; a start inside the band may leave it (the robot is there).
    """

    robot_radius_m: float = 0.2
    occupied_threshold: int = 50
    unknown: Literal["blocked", "costly", "free"] = "costly"
    unknown_cost: float = 4.0
    clearance_m: float = 0.15
    clearance_cost: float = 2.0
    goal_tolerance_m: float = 0.35
    prune: bool = True

    def __post_init__(self) -> None:
        if self.robot_radius_m < 0 or self.clearance_m < 0 or self.goal_tolerance_m < 0:
            raise ValueError("radii and tolerances must be >= 0")
        if self.unknown not in ("blocked", "costly", "free"):
            raise ValueError(f"unknown must be 'blocked', 'costly' or 'free', got {self.unknown!r}")
        if self.unknown_cost < 1 or self.clearance_cost < 1:
            raise ValueError("costs are multipliers of a free cell's cost and must be >= 1")


def obstacle_mask(grid: npt.NDArray[np.integer], occupied_threshold: int = 50) -> BoolGrid:
    """Cells that are obstacles (occupancy >= threshold)."""
    return np.asarray(grid) >= occupied_threshold


def cost_map(
    grid: npt.NDArray[np.integer], resolution: float, config: PlannerConfig | None = None
) -> FloatGrid:
    """Per-cell traversal cost multipliers: 1 free, > 1 costly, ``inf`` blocked (an obstacle, or
    within the robot radius of one, or unknown when `config.unknown` is ``"blocked"``)."""
    cfg = config or PlannerConfig()
    grid = np.asarray(grid)
    occupied = obstacle_mask(grid, cfg.occupied_threshold)
    unknown = grid == UNKNOWN
    r_cells = cfg.robot_radius_m / resolution
    blocked = inflate(occupied, r_cells)
    cost = np.ones(grid.shape, dtype=np.float64)
    if cfg.clearance_m > 0 and cfg.clearance_cost > 1:
        band = inflate(occupied, (cfg.robot_radius_m + cfg.clearance_m) / resolution)
        cost[band] = cfg.clearance_cost
    if cfg.unknown == "blocked":
        blocked |= unknown
    elif cfg.unknown == "costly":
        cost[unknown] = np.maximum(cost[unknown], cfg.unknown_cost)
    cost[blocked] = np.inf
    return cost


# ---------------------------------------------------------------------------------- the search
class NoPathReason(StrEnum):
    START_OUTSIDE = "start_outside_map"
    START_BLOCKED = "start_blocked"
    GOAL_OUTSIDE = "goal_outside_map"
    GOAL_BLOCKED = "goal_blocked"
    UNREACHABLE = "unreachable"


@dataclass(frozen=True, slots=True)
class Plan:
    """A path found: `path` the world waypoints from start to goal (pruned unless disabled),
    `cost` its cost in metres weighted by cell costs, `cells` the full cell path (gx, gy),
    `goal` the world point actually planned to (it differs from the one asked for when the goal
    was moved out of the inflated band), `expanded` the number of cells the search closed."""

    path: tuple[Point, ...]
    cost: float
    cells: tuple[Cell, ...] = ()
    goal: Point | None = None
    expanded: int = 0

    @property
    def length(self) -> float:
        """Euclidean length of `path` in metres."""
        return sum(math.dist(a, b) for a, b in zip(self.path, self.path[1:], strict=False))

    def __bool__(self) -> bool:
        return True


@dataclass(frozen=True, slots=True)
class NoPath:
    """No path: `reason` says why (for a status the operators see), `detail` in words."""

    reason: NoPathReason
    detail: str = ""

    def __bool__(self) -> bool:
        return False


PlanResult = Plan | NoPath


def _move_masks(passable: BoolGrid) -> npt.NDArray[np.uint8]:
    """Per cell, a bit per `_MOVES` entry set when that move is allowed: the target cell is
    passable and, for a diagonal, both cells it brushes are too (no corner cutting)."""
    h, w = passable.shape
    p = np.zeros((h + 2, w + 2), dtype=bool)
    p[1:-1, 1:-1] = passable

    def shifted(dx: int, dy: int) -> BoolGrid:
        return p[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]

    bits = np.zeros((h, w), dtype=np.uint8)
    for i, (dx, dy, _) in enumerate(_MOVES):
        ok = shifted(dx, dy)
        if dx and dy:
            ok = ok & shifted(dx, 0) & shifted(0, dy)
        bits |= ok.astype(np.uint8) << i
    return bits


def _search(
    cost: FloatGrid,
    passable: BoolGrid,
    start: Cell,
    goal: Cell | None,
) -> tuple[list[float], list[int], int]:
    """A* from `start` to `goal` (Dijkstra over everything reachable when `goal` is None).
    Returns (g scores, parents, expanded count) over flat indices ``gy * w + gx``."""
    h, w = cost.shape
    n = h * w
    moves = _move_masks(passable).ravel().tolist()
    cost_l = np.where(passable, cost, 0.0).ravel().tolist()
    if goal is not None:
        gx, gy = goal
        ys, xs = np.divmod(np.arange(n, dtype=np.int64), w)
        dx = np.abs(xs - gx)
        dy = np.abs(ys - gy)
        # Octile distance times the cheapest cell cost (1): admissible. A hair of extra weight
        # breaks ties towards the goal, which saves expansions on open floors.
        heur = ((dx + dy) + (SQRT2 - 2.0) * np.minimum(dx, dy)) * (1.0 + 1e-6)
        h_l = heur.tolist()
        goal_i = gy * w + gx
    else:
        h_l = None
        goal_i = -1
    offsets = [(1 << i, dy * w + dx, step) for i, (dx, dy, step) in enumerate(_MOVES)]
    inf = math.inf
    g = [inf] * n
    parent = [-1] * n
    closed = bytearray(n)
    s = start[1] * w + start[0]
    g[s] = 0.0
    heap: list[tuple[float, int]] = [(h_l[s] if h_l else 0.0, s)]
    pop, push = heapq.heappop, heapq.heappush
    expanded = 0
    while heap:
        _, cur = pop(heap)
        if closed[cur]:
            continue
        closed[cur] = 1
        expanded += 1
        if cur == goal_i:
            break
        gc = g[cur]
        m = moves[cur]
        for bit, off, step in offsets:
            if not m & bit:
                continue
            nb = cur + off
            if closed[nb]:
                continue
            ng = gc + step * cost_l[nb]
            if ng < g[nb]:
                g[nb] = ng
                parent[nb] = cur
                push(heap, (ng + h_l[nb] if h_l else ng, nb))
    return g, parent, expanded


def _nearest_passable(passable: BoolGrid, cell: Cell, radius_cells: float) -> Cell | None:
    """The passable cell nearest to `cell` within `radius_cells`, or None."""
    gx, gy = cell
    h, w = passable.shape
    n = math.ceil(radius_cells)
    x0, x1 = max(0, gx - n), min(w, gx + n + 1)
    y0, y1 = max(0, gy - n), min(h, gy + n + 1)
    ys, xs = np.nonzero(passable[y0:y1, x0:x1])
    if xs.size == 0:
        return None
    d2 = (xs + x0 - gx) ** 2 + (ys + y0 - gy) ** 2
    i = int(np.argmin(d2))
    if d2[i] > radius_cells * radius_cells + 1e-9:
        return None
    return (int(xs[i] + x0), int(ys[i] + y0))


def plan(
    grid: npt.NDArray[np.integer],
    frame: GridFrame,
    start: Point,
    goal: Point,
    config: PlannerConfig | None = None,
    *,
    costs: FloatGrid | None = None,
) -> PlanResult:
    """Plan from world point `start` to world point `goal` over `grid` (see the module doc).

    `costs` may be a precomputed `cost_map` of this grid (to plan often on an unchanged map).
    Returns a `Plan`, or `NoPath` when the start or goal is outside the map or in an obstacle,
    or the goal cannot be reached.
    """
    cfg = config or PlannerConfig()
    grid = np.asarray(grid)
    if grid.shape != (frame.height, frame.width):
        raise ValueError(
            f"grid shape {grid.shape} does not match frame {frame.width}x{frame.height}"
        )
    if not frame.contains_point(*start):
        return NoPath(NoPathReason.START_OUTSIDE, f"start {_fmt(start)} is outside the map")
    if not frame.contains_point(*goal):
        return NoPath(NoPathReason.GOAL_OUTSIDE, f"goal {_fmt(goal)} is outside the map")
    cost = cost_map(grid, frame.resolution, cfg) if costs is None else np.array(costs, float)
    occupied = obstacle_mask(grid, cfg.occupied_threshold)
    s = frame.world_to_grid(*start)
    t = frame.world_to_grid(*goal)
    if occupied[s[1], s[0]]:
        return NoPath(NoPathReason.START_BLOCKED, f"start {_fmt(start)} is in an obstacle")
    if occupied[t[1], t[0]]:
        return NoPath(NoPathReason.GOAL_BLOCKED, f"goal {_fmt(goal)} is in an obstacle")
    if cfg.unknown == "blocked" and grid[t[1], t[0]] == UNKNOWN:
        return NoPath(NoPathReason.GOAL_BLOCKED, f"goal {_fmt(goal)} is in unexplored space")
    passable = np.isfinite(cost)
    r_cells = cfg.robot_radius_m / frame.resolution
    if not passable[s[1], s[0]]:
        # The robot stands in the inflated band (e.g. teleoperated close to a wall): let it
        # leave through band cells near it, at a high cost, but never through obstacles.
        near = np.zeros_like(passable)
        sx, sy = s
        for dx, dy in disk_offsets(r_cells + 1.0):
            x, y = sx + dx, sy + dy
            if frame.contains(x, y):
                near[y, x] = True
        escape = near & ~passable & ~occupied
        if cfg.unknown == "blocked":
            escape &= grid != UNKNOWN
        cost[escape] = 10.0 * max(cfg.clearance_cost, cfg.unknown_cost)
        passable = passable | escape
    if not passable[t[1], t[0]]:
        moved = _nearest_passable(passable, t, cfg.goal_tolerance_m / frame.resolution)
        if moved is None:
            return NoPath(
                NoPathReason.GOAL_BLOCKED,
                f"goal {_fmt(goal)} is too close to an obstacle for the robot",
            )
        t = moved
    g, parent, expanded = _search(cost, passable, s, t)
    w = frame.width
    ti = t[1] * w + t[0]
    if not math.isfinite(g[ti]):
        return NoPath(NoPathReason.UNREACHABLE, f"no path from {_fmt(start)} to {_fmt(goal)}")
    flat: list[int] = [ti]
    while flat[-1] != s[1] * w + s[0]:
        flat.append(parent[flat[-1]])
    flat.reverse()
    cells = tuple((i % w, i // w) for i in flat)
    goal_used = goal if t == frame.world_to_grid(*goal) else frame.grid_to_world(*t)
    if cfg.prune:
        kept = prune_path(cells, cost)
        pts = [frame.grid_to_world(*c) for c in kept]
    else:
        pts = [frame.grid_to_world(*c) for c in cells]
    # Exact endpoints: the robot's own position and the goal, not the cell centres.
    pts[0] = (float(start[0]), float(start[1]))
    if len(pts) == 1:
        pts.append((float(goal_used[0]), float(goal_used[1])))
    else:
        pts[-1] = (float(goal_used[0]), float(goal_used[1]))
    return Plan(
        path=tuple(pts),
        cost=g[ti] * frame.resolution,
        cells=cells,
        goal=(float(goal_used[0]), float(goal_used[1])),
        expanded=expanded,
    )


def distance_field(
    costs: FloatGrid, start: Cell, resolution: float = 1.0, escape_cells: float = 4.0
) -> FloatGrid:
    """Cost-weighted geodesic distance (metres times cell cost) from cell `start` to every cell
    over the passable (finite-cost) cells of `costs`; ``inf`` where unreachable. A start that is
    not passable (a robot inside the inflated band by a wall) starts instead from the nearest
    passable cell within `escape_cells`, the straight step to it counted in."""
    costs = np.asarray(costs, dtype=np.float64)
    h, w = costs.shape
    passable = np.isfinite(costs)
    sx, sy = start
    if not (0 <= sx < w and 0 <= sy < h):
        return np.full((h, w), np.inf)
    extra = 0.0
    if not passable[sy, sx]:
        moved = _nearest_passable(passable, (sx, sy), escape_cells)
        if moved is None:
            return np.full((h, w), np.inf)
        extra = math.hypot(moved[0] - sx, moved[1] - sy)
        sx, sy = moved
    g, _, _ = _search(costs, passable, (sx, sy), None)
    return (np.asarray(g, dtype=np.float64).reshape(h, w) + extra) * resolution


# ------------------------------------------------------------------------------------- pruning
def line_cells(a: Cell, b: Cell) -> npt.NDArray[np.int64]:
    """The cells a straight line from the centre of `a` to the centre of `b` passes through
    (sampled at a quarter cell, so corners it grazes are included); shape (n, 2) of (gx, gy)."""
    ax, ay = a
    bx, by = b
    n = int(max(abs(bx - ax), abs(by - ay)) * 4) + 1
    t = np.linspace(0.0, 1.0, n + 1)
    xs = ax + 0.5 + (bx - ax) * t
    ys = ay + 0.5 + (by - ay) * t
    # Sample a hair either side too so a line exactly through a cell corner sees both cells.
    eps = 1e-6
    cx = np.floor(np.concatenate([xs - eps, xs + eps, xs - eps, xs + eps])).astype(np.int64)
    cy = np.floor(np.concatenate([ys - eps, ys + eps, ys + eps, ys - eps])).astype(np.int64)
    cells = np.unique(np.stack([cx, cy], axis=1), axis=0)
    return cells


def line_is_clear(costs: FloatGrid, a: Cell, b: Cell, max_cost: float = 1.0) -> bool:
    """True when every cell on the line a-b is inside the grid and costs at most `max_cost`."""
    cells = line_cells(a, b)
    h, w = costs.shape
    xs, ys = cells[:, 0], cells[:, 1]
    if xs.min() < 0 or ys.min() < 0 or xs.max() >= w or ys.max() >= h:
        return False
    return bool(np.all(costs[ys, xs] <= max_cost))


def prune_path(cells: Sequence[Cell], costs: FloatGrid) -> list[Cell]:
    """Shorten a cell path to the waypoints needed (string pulling): from each kept cell, jump to
    the farthest later cell in straight line of sight, where the line crosses no cell costlier
    than the costliest cell of the stretch of path it replaces (so a shortcut never goes through
    unknown or near-wall cells the search chose to avoid, nor any blocked cell)."""
    if len(cells) <= 2:
        return list(cells)
    cell_cost = np.array([costs[gy, gx] for gx, gy in cells], dtype=np.float64)
    last = len(cells) - 1

    def visible(i: int, j: int) -> bool:
        stretch = float(cell_cost[i : j + 1].max())
        return math.isfinite(stretch) and line_is_clear(costs, cells[i], cells[j], stretch)

    out = [cells[0]]
    i = 0
    while i < last:
        # Gallop forward (doubling steps) while the line stays clear, then bisect between the
        # last clear and the first blocked cell: O(log n) line checks per waypoint. Only lines
        # checked clear are ever kept, so the result is safe even where visibility is not
        # monotonic along the path.
        good, step = i + 1, 1
        bad = None
        while good < last:
            j = min(last, good + step)
            if visible(i, j):
                good = j
                step *= 2
            else:
                bad = j
                break
        if bad is not None:
            while bad - good > 1:
                mid = (good + bad) // 2
                if visible(i, mid):
                    good = mid
                else:
                    bad = mid
        out.append(cells[good])
        i = good
    return out


def _fmt(p: Point) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f})"
