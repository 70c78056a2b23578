"""Per-tick robot agents: owns the decision logic of the two robots, as plain objects stepped by
the caller (`tick(now, ...)`), with no asyncio, no node, no clock and no ground truth.

`MapperAgent` (the mapping robot): modes ``teleop`` / ``explore`` / ``stopped``; takes per tick
the odometry pose, a lidar scan and, in teleop, the latest velocity command with its age (it
stops when commands stop arriving, after `MapperConfig.teleop_timeout_s`); localises with a
particle filter against the map it is building (SLAM-lite: each scan is integrated at the
filter's estimate); builds the `OccupancyMap`; explores frontiers autonomously in ``explore``
mode. Each tick returns the command, its pose estimate, the changed map tiles and a status.
A restarted mapper resumes from the map it published (`resume_map`) and takes in cells of
received maps it does not know (`merge_map`): its map only ever grows.

`SurveyorAgent` (the surveillance robot): receives a map (int8 occupancy cells plus meta) and an
initial pose estimate; localises with a particle filter in the received map; on `goto_poi` plans
with A* on the obstacle-inflated grid, follows the path with pure pursuit, replans when the map
changes or it is blocked, and reports progress and arrival; `teleop` overrides the plan while
commands arrive; `snapshot` makes the next tick emit a `SnapshotRequest` (the runner renders the
image from the simulator). Bad commands (unreachable goal, out-of-map pose) are refused with a
reason. Time is the caller's `now` (seconds); ticks come every `dt` seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from wm_robots.control import FollowerConfig, PathFollower
from wm_robots.exploration import choose_frontier, find_frontiers
from wm_robots.kinematics import Pose, clamp_twist, relative_pose
from wm_robots.lidar import Scan
from wm_robots.localisation import LikelihoodField, MotionNoise, ParticleFilter, SensorModel
from wm_robots.mapping import LogOddsParams, OccupancyMap, TileIndex
from wm_robots.planner import GridFrame, NoPath, PlannerConfig, cost_map, distance_field, plan

Int8Grid = npt.NDArray[np.int8]
PoseLike = tuple[float, float, float]

OCCUPIED = 65  # percent: cells at or above are obstacles for localisation and blocked checks

# Defaults of the configs (module constants: frozen, shared).
_SENSOR = SensorModel(sigma=0.05, max_beams=80, exponent=0.5)
_MOTION = MotionNoise(0.05, 0.02, 0.05, 0.01)
_LOG_ODDS = LogOddsParams(
    l_occ=0.85, l_free=-0.4, free_margin_cells=1.0, grazing_cells=1.5, snap_logodds=1.5
)
_MAPPER_PLANNER = PlannerConfig(robot_radius_m=0.28, unknown="blocked")
_MAPPER_FOLLOWER = FollowerConfig(max_speed=0.45, lookahead_m=0.4, goal_tolerance_m=0.2)
_SURVEYOR_PLANNER = PlannerConfig(robot_radius_m=0.30, unknown="blocked")
_SURVEYOR_FOLLOWER = FollowerConfig(max_speed=0.45, lookahead_m=0.4, goal_tolerance_m=0.15)


# ------------------------------------------------------------------------------------ helpers
def _front_clearance(scan: Scan, v: float, half_width: float, cone: float = 0.6) -> float:
    """Distance to the nearest lidar hit in the direction of travel (sign of `v`), within a
    corridor of `half_width` either side of the robot's axis; ``inf`` when clear."""
    if v == 0.0:
        return math.inf
    a = scan.angles if v > 0 else scan.angles + math.pi
    a = (a + math.pi) % (2 * math.pi) - math.pi
    r = scan.ranges
    sel = scan.hits & (np.abs(a) < cone + math.pi / 2)
    if not np.any(sel):
        return math.inf
    x, y = r[sel] * np.cos(a[sel]), r[sel] * np.sin(a[sel])
    ahead = (x > 0) & (np.abs(y) < half_width)
    return float(x[ahead].min()) if np.any(ahead) else math.inf


def _safe_command(
    v: float, w: float, scan: Scan, radius: float, stop_m: float, slow_m: float
) -> tuple[float, float, bool]:
    """Limit forward/backward speed by what the lidar sees ahead: full speed beyond `slow_m`
    of free space in front of the body, zero under `stop_m`. Returns (v, w, stopped)."""
    clear = _front_clearance(scan, v, radius + 0.03) - radius
    if clear <= stop_m:
        return 0.0, w, v != 0.0
    if clear < slow_m:
        v *= (clear - stop_m) / (slow_m - stop_m)
    return v, w, False


def _coarsen(
    grid: Int8Grid, resolution: float, origin_x: float, origin_y: float, k: int
) -> tuple[Int8Grid, float, float, float]:
    """`grid` on cells `k` times larger: each coarse cell takes the most occupied known value
    of its fine cells (unknown only if all are unknown), so obstacles are never lost. The
    origin stays; the fine grid is padded with unknown to a multiple of `k`."""
    if k <= 1:
        return grid, resolution, origin_x, origin_y
    h, w = grid.shape
    hp, wp = -(-h // k) * k, -(-w // k) * k
    padded = np.full((hp, wp), -1, dtype=np.int8)
    padded[:h, :w] = grid
    coarse = padded.reshape(hp // k, k, wp // k, k).max(axis=(1, 3))
    return coarse.astype(np.int8), resolution * k, origin_x, origin_y


def _moved(a: PoseLike, b: PoseLike, lin: float, ang: float) -> bool:
    d = relative_pose(a, b)
    return math.hypot(d.x, d.y) >= lin or abs(d.theta) >= ang


# ------------------------------------------------------------------------------------- mapper
class MapperMode(StrEnum):
    TELEOP = "teleop"
    EXPLORE = "explore"
    STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class MapperConfig:
    """Tuning of the mapping robot. Rates: one tick every `dt` s (10 Hz); the likelihood field
    of the growing map is rebuilt every `field_every` ticks over a window of `field_window_m`
    around the robot; exploration re-chooses its frontier every `explore_replan_s`."""

    dt: float = 0.1
    teleop_timeout_s: float = 0.5
    max_v: float = 0.5
    max_w: float = 1.5
    resolution: float = 0.05
    map_size_m: float = 12.8
    tile_size: int = 64
    n_particles: int = 300
    sensor: SensorModel = _SENSOR
    motion: MotionNoise = _MOTION
    log_odds: LogOddsParams = _LOG_ODDS
    init_sigma: tuple[float, float, float] = (0.02, 0.02, 0.02)
    field_every: int = 3
    field_window_m: float = 9.0
    update_min_move: tuple[float, float] = (0.02, 0.03)
    robot_radius: float = 0.18
    planner: PlannerConfig = _MAPPER_PLANNER
    follower: FollowerConfig = _MAPPER_FOLLOWER
    explore_replan_s: float = 3.0
    stuck_s: float = 6.0
    frontier_min_size: int = 4
    explore_coarsen: int = 2
    done_after_s: float = 3.0
    retry_failed_s: float = 20.0
    blocked_fail_s: float = 1.5
    backoff_s: float = 1.0
    backoff_speed: float = 0.1
    stop_m: float = 0.08
    slow_m: float = 0.4


@dataclass(frozen=True, slots=True)
class MapperOutput:
    """One mapper tick: the velocity command, the pose estimate (map frame), the tiles whose
    cells changed this tick, the mode and a status line for the operators."""

    v: float
    w: float
    pose: Pose
    changed_tiles: frozenset[TileIndex]
    mode: MapperMode
    status: str
    exploration_done: bool = False
    map_generation: int = 0


class MapperAgent:
    """The mapping robot's brain. `tick` once per `config.dt`."""

    def __init__(
        self,
        start_pose: PoseLike,
        rng: np.random.Generator,
        config: MapperConfig | None = None,
        mode: MapperMode | str = MapperMode.TELEOP,
    ) -> None:
        self.config = cfg = config or MapperConfig()
        self.rng = rng
        self.mode = MapperMode(mode)
        self.map = OccupancyMap.centred(
            start_pose[0], start_pose[1], cfg.map_size_m, cfg.resolution, cfg.tile_size,
            cfg.log_odds,
        )  # fmt: skip
        self.pf = ParticleFilter(cfg.n_particles, rng, motion=cfg.motion, sensor=cfg.sensor)
        self.pf.seed(start_pose, cfg.init_sigma)
        self.pose = Pose(*(float(v) for v in start_pose))
        self._odom_prev: PoseLike | None = None
        self._odom_at_update: PoseLike | None = None
        self._ticks = 0
        self._last_update_t = -math.inf
        # exploration state
        self._follower: PathFollower | None = None
        self._target: tuple[float, float] | None = None
        self._plan_t = -math.inf
        self._progress_t = 0.0
        self._progress_s = 0.0
        self._failed: list[tuple[float, float]] = []
        self._failed_reset_t = -math.inf
        self._blocked_since: float | None = None
        self._backoff_until = -math.inf
        self.exploration_done = False
        self._no_frontier_since: float | None = None
        self._force_replan = False
        self.status = "starting"

    # ------------------------------------------------------------------------ commands
    def set_mode(self, mode: MapperMode | str) -> None:
        self.mode = MapperMode(mode)
        self._follower = None
        self._target = None
        self.exploration_done = False
        self._no_frontier_since = None
        self._failed.clear()
        self._blocked_since = None
        self._backoff_until = -math.inf

    # ----------------------------------------------------------------------- held map
    def resume_map(self, cells: npt.ArrayLike, meta: dict[str, Any]) -> int:
        """Start from a map published earlier (int8 cells ``[gy, gx]`` and their GridMeta
        fields): the map takes that grid's geometry (resolution, origin, size, tiles) and its
        cells; what this agent has mapped already is kept over them. Returns the cells taken
        from the grid. `ValueError` for a grid that does not fit its meta."""
        grid = np.asarray(cells)
        res, ox, oy = float(meta["resolution"]), float(meta["origin_x"]), float(meta["origin_y"])
        width, height = int(meta["width"]), int(meta["height"])
        if grid.shape != (height, width):
            raise ValueError(f"cells {grid.shape} do not match meta {width}x{height}")
        old = self.map
        new = OccupancyMap(res, width, height, ox, oy, int(meta["tile_size"]), old.params)
        if old.known.any():  # mapped before the held map came: these cells are newer
            new.merge_known(old.to_occupancy(), old.origin_x, old.origin_y, old.resolution)
        taken = new.merge_known(grid, ox, oy, res)
        new.generation = old.generation + 1  # a new layout: the publisher re-sends the meta
        self.map = new
        self.pf.field = None  # rebuilt from the new map at the next update
        return taken

    def merge_map(self, cells: npt.ArrayLike, meta: dict[str, Any]) -> int:
        """Take the cells of a (received) map that this agent's map does not know yet
        (`OccupancyMap.merge_known`); returns how many."""
        return self.map.merge_known(
            cells, float(meta["origin_x"]), float(meta["origin_y"]), float(meta["resolution"])
        )

    # --------------------------------------------------------------------------- tick
    def tick(
        self,
        now: float,
        odom: PoseLike,
        scan: Scan,
        teleop: tuple[float, float] | None = None,
        teleop_age: float = 0.0,
    ) -> MapperOutput:
        """One control period: localise, map, decide. `teleop` is the latest velocity
        command received and `teleop_age` how old it is (s)."""
        self._localise(now, odom, scan)
        self.map.integrate_scan(self.pose, scan.ranges, scan.angles, scan.max_range)
        self._ticks += 1
        v, w = self._decide(now, scan, teleop, teleop_age)
        return MapperOutput(
            v,
            w,
            self.pose,
            frozenset(self.map.take_changed_tiles()),
            self.mode,
            self.status,
            self.exploration_done,
            self.map.generation,
        )

    def _localise(self, now: float, odom: PoseLike, scan: Scan) -> None:
        cfg = self.config
        if self._odom_prev is None:  # first tick: the start pose is known, map from it
            self._odom_prev = self._odom_at_update = tuple(odom)  # type: ignore[assignment]
            return
        self.pf.predict(self._odom_prev, odom)
        self._odom_prev = tuple(odom)  # type: ignore[assignment]
        assert self._odom_at_update is not None
        moved = _moved(self._odom_at_update, odom, *cfg.update_min_move)
        if moved or now - self._last_update_t > 1.0:
            if self.pf.field is None or self._ticks % cfg.field_every == 0:
                self.pf.set_field(self._window_field())
            self.pf.update(scan.ranges, scan.angles, scan.max_range)
            self._odom_at_update = tuple(odom)  # type: ignore[assignment]
            self._last_update_t = now
        self.pose = self.pf.estimate().pose

    def _window_field(self) -> LikelihoodField:
        m, cfg = self.map, self.config
        half = cfg.field_window_m
        gx0, gy0 = m.world_to_grid(self.pose.x - half, self.pose.y - half)
        gx1, gy1 = m.world_to_grid(self.pose.x + half, self.pose.y + half)
        gx0, gy0 = max(0, gx0), max(0, gy0)
        gx1, gy1 = min(m.width, gx1 + 1), min(m.height, gy1 + 1)
        occ = m.occupied_mask(OCCUPIED / 100.0)[gy0:gy1, gx0:gx1]
        origin = (m.origin_x + gx0 * m.resolution, m.origin_y + gy0 * m.resolution)
        return LikelihoodField(occ, m.resolution, origin, max_dist=0.5)

    def _decide(
        self, now: float, scan: Scan, teleop: tuple[float, float] | None, teleop_age: float
    ) -> tuple[float, float]:
        cfg = self.config
        if self.mode is MapperMode.STOPPED:
            self.status = "stopped"
            return 0.0, 0.0
        if self.mode is MapperMode.TELEOP:
            if teleop is None or not (teleop_age <= cfg.teleop_timeout_s):
                self.status = "teleop: no recent command, stopped"
                return 0.0, 0.0
            v, w = clamp_twist(teleop[0], teleop[1], cfg.max_v, cfg.max_w)
            v, w, blocked = _safe_command(v, w, scan, cfg.robot_radius, cfg.stop_m, cfg.slow_m)
            self.status = "teleop: obstacle ahead, stopped" if blocked else "teleop"
            return v, w
        return self._explore(now, scan)

    # -------------------------------------------------------------------- exploration
    def _explore(self, now: float, scan: Scan) -> tuple[float, float]:
        cfg = self.config
        if self.exploration_done:
            self.status = "explore: done"
            return 0.0, 0.0
        if now < self._backoff_until:
            v, _, rear_blocked = _safe_command(-cfg.backoff_speed, 0.0, scan, cfg.robot_radius,
                                               cfg.stop_m, cfg.slow_m)  # fmt: skip
            if not rear_blocked:
                return v, 0.0
            self._backoff_until = -math.inf
        stuck = self._follower is not None and now - self._progress_t > cfg.stuck_s
        if stuck and self._target is not None:
            self._failed.append(self._target)
        if (
            self._follower is None
            or self._follower.arrived
            or stuck
            or now - self._plan_t >= cfg.explore_replan_s
        ):
            if self._follower is not None or now - self._plan_t >= 0.5:
                self._choose_target(now)
            if self._follower is None:
                return 0.0, 0.0
        assert self._follower is not None
        cmd = self._follower.step(self.pose)
        if self._follower.s > self._progress_s + 0.05 or (cmd.v == 0.0 and cmd.w != 0.0):
            self._progress_s = max(self._progress_s, self._follower.s)
            self._progress_t = now
        if cmd.arrived:
            self._choose_target(now)
            return 0.0, 0.0
        v, w, blocked = _safe_command(cmd.v, cmd.w, scan, cfg.robot_radius, cfg.stop_m, cfg.slow_m)
        if blocked:
            if self._blocked_since is None:
                self._blocked_since = now
            if now - self._blocked_since >= cfg.blocked_fail_s and self._target is not None:
                # Wedged (e.g. a gap the coarse plan thought passable, or a door jamb): give
                # up this target, back off a little and choose another.
                self._failed.append(self._target)
                self._blocked_since = None
                self._backoff_until = now + cfg.backoff_s
                self._follower, self._target = None, None
                self.status = "explore: blocked, backing off"
                return 0.0, 0.0
            # Replan soon with the fresh map (not every tick: each choice costs a plan).
            self._plan_t = min(self._plan_t, now + 0.5 - cfg.explore_replan_s)
            self._force_replan = True
            self.status = "explore: blocked, replanning"
            return 0.0, w
        self._blocked_since = None
        self.status = (
            f"explore: to frontier ({self._target[0]:.1f}, {self._target[1]:.1f})"
            if (self._target)
            else "explore"
        )
        return v, w

    def _target_still_open(self) -> bool:
        """Whether the current frontier target still borders unknown space (cheap check)."""
        if self._target is None:
            return False
        m = self.map
        gx, gy = m.world_to_grid(*self._target)
        r = 3
        win = m.known[max(0, gy - r) : gy + r + 1, max(0, gx - r) : gx + r + 1]
        return bool(win.size) and not bool(win.all())

    def _path_blocked(self) -> bool:
        """Whether newly mapped obstacles lie on the path ahead."""
        if self._follower is None:
            return False
        m = self.map
        occ = m.occupied_mask(OCCUPIED / 100.0)
        return self._follower.blocked(occ, m.resolution, m.origin_x, m.origin_y, 1.5)

    def _choose_target(self, now: float) -> None:
        cfg, m = self.config, self.map
        self._plan_t = now
        force, self._force_replan = self._force_replan, False
        if (
            not force
            and self._follower is not None
            and not self._follower.arrived
            and now - self._progress_t < cfg.stuck_s
            and self._target_still_open()
            and not self._path_blocked()
        ):
            return  # the periodic check: the current target is still worth going to
        grid, res, ox, oy = _coarsen(m.to_occupancy(), m.resolution, m.origin_x, m.origin_y,
                                     cfg.explore_coarsen)  # fmt: skip
        # On the coarse grid an obstacle may lie anywhere in its cell: inflate by half the
        # extra cell size too, so gaps the fine map cannot pass are not planned through.
        coarse = replace(cfg.planner, robot_radius_m=cfg.planner.robot_radius_m
                         + 0.5 * (res - m.resolution))  # fmt: skip
        costs = cost_map(grid, res, coarse)
        cell = (math.floor((self.pose.x - ox) / res), math.floor((self.pose.y - oy) / res))
        dist = distance_field(costs, cell, res)
        frontiers = find_frontiers(grid, res, ox, oy, min_size=cfg.frontier_min_size)
        for _ in range(4):
            choice = choose_frontier(
                frontiers, (self.pose.x, self.pose.y), res, ox, oy,
                distance_field=dist, exclude=self._failed,
            )  # fmt: skip
            if choice is None and self._failed and now - self._failed_reset_t >= cfg.retry_failed_s:
                # Targets that failed earlier (often while the map around a door was still
                # thin) get another chance before exploration is declared done.
                self._failed.clear()
                self._failed_reset_t = now
                continue
            if choice is None:
                self._follower = None
                self._target = None
                if self._no_frontier_since is None:
                    self._no_frontier_since = now
                if now - self._no_frontier_since >= cfg.done_after_s:
                    self.exploration_done = True
                    self.status = "explore: done (no reachable frontier)"
                else:
                    self.status = "explore: looking for frontiers"
                return
            self._no_frontier_since = None
            frame = GridFrame.for_grid(grid, res, ox, oy)
            result = plan(grid, frame, (self.pose.x, self.pose.y), choice.target, coarse,
                          costs=costs)  # fmt: skip
            if isinstance(result, NoPath):
                self._failed.append(choice.target)
                continue
            if self._target is None or math.dist(self._target, choice.target) > 0.3:
                self._progress_t = now
            self._target = choice.target
            self._follower = PathFollower(result.path, cfg.follower)
            self._progress_s = 0.0
            return
        self._follower = None
        self._target = None


# ----------------------------------------------------------------------------------- surveyor
class SurveyorState(StrEnum):
    IDLE = "idle"
    NAVIGATING = "navigating"
    ARRIVED = "arrived"
    TELEOP = "teleop"
    STOPPED = "stopped"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class CommandResult:
    """Whether a command was accepted, and why not (a status the operators see)."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True, slots=True)
class SnapshotRequest:
    """Ask the runner to render and publish a snapshot taken now at `pose` (the estimate)."""

    pose: Pose
    poi: str | None
    requested_at: float


@dataclass(frozen=True, slots=True)
class SurveyorOutput:
    """One surveyor tick: the command, the pose estimate, the navigation state, a status
    line, the progress (0..1) along the current path, the goal, and at most one snapshot
    request. `events` lists what happened this tick ("arrived", "replanned", "failed: ...")."""

    v: float
    w: float
    pose: Pose
    state: SurveyorState
    status: str
    progress: float
    goal: tuple[float, float] | None
    poi: str | None
    snapshot: SnapshotRequest | None
    events: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class SurveyorConfig:
    """Tuning of the surveillance robot: one tick every `dt` s (10 Hz)."""

    dt: float = 0.1
    teleop_timeout_s: float = 0.5
    max_v: float = 0.5
    max_w: float = 1.5
    n_particles: int = 300
    sensor: SensorModel = _SENSOR
    motion: MotionNoise = _MOTION
    init_sigma: tuple[float, float, float] = (0.1, 0.1, 0.05)
    update_min_move: tuple[float, float] = (0.02, 0.03)
    robot_radius: float = 0.18
    planner: PlannerConfig = _SURVEYOR_PLANNER
    follower: FollowerConfig = _SURVEYOR_FOLLOWER
    stuck_s: float = 6.0
    max_replans: int = 5
    blocked_replan_s: float = 2.0
    backoff_s: float = 1.5
    backoff_speed: float = 0.1
    snapshot_on_arrival: bool = True
    stop_m: float = 0.08
    slow_m: float = 0.4


class SurveyorAgent:
    """The surveillance robot's brain. Give it a map, then `tick` once per `config.dt`."""

    def __init__(
        self,
        cells: npt.ArrayLike,
        meta: dict[str, Any],
        initial_pose: PoseLike,
        rng: np.random.Generator,
        config: SurveyorConfig | None = None,
    ) -> None:
        self.config = cfg = config or SurveyorConfig()
        self.rng = rng
        self.pf = ParticleFilter(cfg.n_particles, rng, motion=cfg.motion, sensor=cfg.sensor)
        self.grid: Int8Grid = np.zeros((1, 1), dtype=np.int8)
        self.frame = GridFrame(1.0, 0.0, 0.0, 1, 1)
        self._costs = np.ones((1, 1))
        self.set_map(cells, meta)
        self.pose = Pose(*(float(v) for v in initial_pose))
        result = self.set_pose_estimate(initial_pose)
        if not result.accepted:
            raise ValueError(result.reason)
        self.state = SurveyorState.IDLE
        self.status = "idle"
        self.goal: tuple[float, float] | None = None
        self.poi: str | None = None
        self._follower: PathFollower | None = None
        self._odom_prev: PoseLike | None = None
        self._odom_at_update: PoseLike | None = None
        self._last_update_t = -math.inf
        self._teleop: tuple[float, float] | None = None
        self._teleop_t = -math.inf
        self._snapshot: tuple[str | None, float] | None = None
        self._events: list[str] = []
        self._need_replan = False
        self._replans = 0
        self._blocked_since: float | None = None
        self._backoff_until = -math.inf
        self._progress_t = 0.0
        self._progress_s = 0.0

    # --------------------------------------------------------------------------- inputs
    def set_map(self, cells: npt.ArrayLike, meta: dict[str, Any]) -> None:
        """A (new version of the) map: int8 cells ``[gy, gx]`` and its GridMeta fields."""
        grid = np.asarray(cells, dtype=np.int8)
        frame = GridFrame(
            float(meta["resolution"]),
            float(meta["origin_x"]),
            float(meta["origin_y"]),
            int(meta.get("width", grid.shape[1])),
            int(meta.get("height", grid.shape[0])),
        )
        if grid.shape != (frame.height, frame.width):
            raise ValueError(f"cells {grid.shape} do not match meta {frame.width}x{frame.height}")
        self.grid, self.frame = grid, frame
        self._costs = cost_map(grid, frame.resolution, self.config.planner)
        self.pf.set_field(
            LikelihoodField.from_occupancy(
                grid, frame.resolution, (frame.origin_x, frame.origin_y), OCCUPIED, 0.5
            )
        )
        self._need_replan = True

    def _pose_problem(self, x: float, y: float) -> str | None:
        if not self.frame.contains_point(x, y):
            return f"pose ({x:.2f}, {y:.2f}) is outside the map"
        gx, gy = self.frame.world_to_grid(x, y)
        if self.grid[gy, gx] >= OCCUPIED:
            return f"pose ({x:.2f}, {y:.2f}) is inside an obstacle"
        if self.grid[gy, gx] < 0:
            return f"pose ({x:.2f}, {y:.2f}) is in unexplored space"
        return None

    def set_pose_estimate(
        self, pose: PoseLike, sigma: tuple[float, float, float] | None = None
    ) -> CommandResult:
        """Operator 2's initial pose estimate: re-seeds the particle filter around it."""
        problem = self._pose_problem(float(pose[0]), float(pose[1]))
        if problem:
            return CommandResult(False, f"refused: {problem}")
        self.pf.seed(pose, sigma or self.config.init_sigma)
        self.pose = Pose(float(pose[0]), float(pose[1]), float(pose[2]))
        return CommandResult(True)

    def goto_poi(self, now: float, x: float, y: float, poi: str | None = None) -> CommandResult:
        """Plan to (x, y) and start driving; refused (nothing changes) when the goal is out of
        the map, in an obstacle or unreachable."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return CommandResult(False, "refused: goal is not a finite point")
        result = plan(self.grid, self.frame, (self.pose.x, self.pose.y), (x, y),
                      self.config.planner, costs=self._costs)  # fmt: skip
        if isinstance(result, NoPath):
            return CommandResult(False, f"refused: {result.reason.value}: {result.detail}")
        self.goal, self.poi = (float(x), float(y)), poi
        self._start_path(now, result.path)
        self._replans = 0
        self.state = SurveyorState.NAVIGATING
        self.status = f"navigating to {poi or 'goal'} ({x:.1f}, {y:.1f})"
        return CommandResult(True)

    def snapshot(self, now: float, poi: str | None = None) -> CommandResult:
        """Request a snapshot: the next tick emits a `SnapshotRequest`."""
        self._snapshot = (poi if poi is not None else self.poi, now)
        return CommandResult(True)

    def stop(self, now: float) -> CommandResult:
        """Stop and drop the goal."""
        self._follower, self.goal, self.poi = None, None, None
        self.state = SurveyorState.STOPPED
        self.status = "stopped by operator"
        return CommandResult(True)

    def teleop(self, now: float, v: float, w: float) -> CommandResult:
        """A velocity command; overrides the plan while commands keep coming (the plan
        resumes, replanned, after `teleop_timeout_s` without one)."""
        if not (math.isfinite(v) and math.isfinite(w)):
            return CommandResult(False, "refused: velocity is not finite")
        self._teleop, self._teleop_t = (float(v), float(w)), now
        return CommandResult(True)

    # ----------------------------------------------------------------------------- tick
    def tick(self, now: float, odom: PoseLike, scan: Scan) -> SurveyorOutput:
        self._events = []
        self._localise(now, odom, scan)
        v, w = self._decide(now, scan)
        snap = None
        if self._snapshot is not None:
            snap = SnapshotRequest(self.pose, self._snapshot[0], now)
            self._snapshot = None
        progress = self._follower.progress if self._follower is not None else (
            1.0 if self.state is SurveyorState.ARRIVED else 0.0
        )  # fmt: skip
        return SurveyorOutput(v, w, self.pose, self.state, self.status, progress, self.goal,
                              self.poi, snap, tuple(self._events))  # fmt: skip

    def _localise(self, now: float, odom: PoseLike, scan: Scan) -> None:
        cfg = self.config
        if self._odom_prev is None:
            self._odom_prev = tuple(odom)  # type: ignore[assignment]
            self._odom_at_update = None
        else:
            self.pf.predict(self._odom_prev, odom)
            self._odom_prev = tuple(odom)  # type: ignore[assignment]
        due = self._odom_at_update is None or _moved(self._odom_at_update, odom,
                                                     *cfg.update_min_move)  # fmt: skip
        if due or now - self._last_update_t > 1.0:
            self.pf.update(scan.ranges, scan.angles, scan.max_range)
            self._odom_at_update = tuple(odom)  # type: ignore[assignment]
            self._last_update_t = now
        self.pose = self.pf.estimate().pose

    def _start_path(self, now: float, path: tuple[tuple[float, float], ...]) -> None:
        self._follower = PathFollower(path, self.config.follower)
        self._progress_t, self._progress_s = now, 0.0
        self._need_replan = False

    def _replan(self, now: float, why: str) -> bool:
        assert self.goal is not None
        self._replans += 1
        result = plan(self.grid, self.frame, (self.pose.x, self.pose.y), self.goal,
                      self.config.planner, costs=self._costs)  # fmt: skip
        if isinstance(result, NoPath) or self._replans > self.config.max_replans:
            reason = result.reason.value if isinstance(result, NoPath) else "too many replans"
            self._fail(f"failed: {why}: {reason}")
            return False
        self._start_path(now, result.path)
        self._events.append(f"replanned: {why}")
        return True

    def _fail(self, why: str) -> None:
        self._follower = None
        self.state = SurveyorState.FAILED
        self.status = why
        self._events.append(why)

    def _decide(self, now: float, scan: Scan) -> tuple[float, float]:
        cfg = self.config
        if self._teleop is not None and now - self._teleop_t <= cfg.teleop_timeout_s:
            v, w = clamp_twist(*self._teleop, cfg.max_v, cfg.max_w)
            v, w, blocked = _safe_command(v, w, scan, cfg.robot_radius, cfg.stop_m, cfg.slow_m)
            self.state = SurveyorState.TELEOP
            self.status = "teleop: obstacle ahead, stopped" if blocked else "teleop"
            self._need_replan = True
            return v, w
        if self._teleop is not None:  # teleop timed out: resume the goal, if any
            self._teleop = None
            if self.goal is not None and self.state is SurveyorState.TELEOP:
                self.state = SurveyorState.NAVIGATING
            elif self.state is SurveyorState.TELEOP:
                self.state, self.status = SurveyorState.IDLE, "idle (teleop ended)"
        if self.state is not SurveyorState.NAVIGATING:
            return 0.0, 0.0
        if self._need_replan or self._follower is None:
            self._replans = max(0, self._replans - 1)  # a map change is not the robot's fault
            if not self._replan(now, "map changed"):
                return 0.0, 0.0
        assert self._follower is not None
        if now < self._backoff_until:
            v, w, rear_blocked = _safe_command(
                -cfg.backoff_speed, 0.0, scan, cfg.robot_radius, cfg.stop_m, cfg.slow_m
            )
            self.status = f"navigating to {self.poi or 'goal'}: backing off an obstacle"
            self._progress_t = now
            if not rear_blocked:
                return v, 0.0
            self._backoff_until = -math.inf
        if now - self._progress_t > cfg.stuck_s and not self._replan(now, "no progress"):
            return 0.0, 0.0
        cmd = self._follower.step(self.pose)
        if self._follower.s > self._progress_s + 0.05 or cmd.v == 0.0:
            self._progress_s = max(self._progress_s, self._follower.s)
            self._progress_t = now
        if cmd.arrived:
            self.state = SurveyorState.ARRIVED
            self.status = f"arrived at {self.poi or 'goal'}"
            self._events.append("arrived")
            self._follower = None
            if cfg.snapshot_on_arrival:
                self.snapshot(now, self.poi)
            return 0.0, 0.0
        v, w, blocked = _safe_command(cmd.v, cmd.w, scan, cfg.robot_radius, cfg.stop_m, cfg.slow_m)
        if blocked:
            if self._blocked_since is None:
                self._blocked_since = now
            if now - self._blocked_since >= cfg.blocked_replan_s:
                # Recovery: back off a little (if the rear is clear), then replan.
                self._blocked_since = None
                self._backoff_until = now + cfg.backoff_s
                self._replan(now, "blocked")
                return 0.0, 0.0
            # Something close ahead: turn on the spot towards the look-ahead point instead.
            alpha = math.atan2(cmd.target[1] - self.pose.y, cmd.target[0] - self.pose.x)
            alpha = (alpha - self.pose.theta + math.pi) % (2 * math.pi) - math.pi
            self.status = f"navigating to {self.poi or 'goal'}: obstacle ahead"
            return 0.0, max(-cfg.max_w, min(cfg.max_w, 2.0 * alpha))
        self._blocked_since = None
        self.status = f"navigating to {self.poi or 'goal'}: {100 * cmd.progress:.0f}%"
        return v, w


__all__ = [
    "CommandResult",
    "MapperAgent",
    "MapperConfig",
    "MapperMode",
    "MapperOutput",
    "SnapshotRequest",
    "SurveyorAgent",
    "SurveyorConfig",
    "SurveyorOutput",
    "SurveyorState",
]
