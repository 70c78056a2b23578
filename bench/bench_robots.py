"""Benchmark of the simulated robots, agents and simulator in one process (no network, faster
than real time): the mapper explores the shipped building, then the surveyor receives the
mapper's final map and drives to random reachable points of interest.

Prints progress lines, then as its last line one JSON object: `map_iou` (mean of the IoU of the
occupied cells and the IoU of the free cells of the mapper's map against the ground truth
rasterized on the map's own origin and shape, over the explored area, i.e. the map's known
cells), `map_iou_occupied`, `map_iou_free`, `explored_fraction` (known free cells of the map
over the ground-truth free cells inside the building bounds), `map_wall_coverage` (share of the
obstacle cells next to known-free floor that the map has occupied; not part of `map_iou`),
`pose_rmse_m` (both robots, position error of the estimate against truth at every tick),
`nav_success_rate`, `nav_trials`, `cpu_fraction_mapper` and `cpu_fraction_surveyor` (process
CPU time of the agent's ticks per simulated second at its real-time tick rate: a share of one
core).

    python bench/bench_robots.py --quick
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wm_robots.agent import (
    MapperAgent,
    MapperMode,
    SurveyorAgent,
    SurveyorState,
)
from wm_robots.planner import NoPath, plan
from wm_robots.sim import RobotSim
from wm_robots.world import World, load_world, spawn_pose


@dataclass
class Run:
    sq_err: list[float] = field(default_factory=list)
    cpu_s: float = 0.0
    sim_s: float = 0.0


def run_mapper(world: World, seconds: float, seed: int) -> tuple[MapperAgent, Run]:
    rng = np.random.default_rng(seed)
    start = spawn_pose(world, "mapper")
    sim = RobotSim(world, start, np.random.default_rng(rng.integers(1 << 32)))
    agent = MapperAgent(start, np.random.default_rng(rng.integers(1 << 32)),
                        mode=MapperMode.EXPLORE)  # fmt: skip
    dt = agent.config.dt
    run = Run()
    ticks = round(seconds / dt)
    for k in range(ticks):
        now = k * dt
        scan = sim.scan()
        t0 = time.process_time()
        out = agent.tick(now, sim.odometry, scan)
        run.cpu_s += time.process_time() - t0
        run.sim_s += dt
        truth = sim.pose
        run.sq_err.append((out.pose.x - truth.x) ** 2 + (out.pose.y - truth.y) ** 2)
        sim.step(out.v, out.w, dt)
        if out.exploration_done:
            break
    print(f"mapper: {run.sim_s:.0f} s simulated, status {agent.status!r}, "
          f"collisions {sim.collisions}", file=sys.stderr)  # fmt: skip
    return agent, run


def map_metrics(agent: MapperAgent, world: World) -> dict[str, float]:
    m = agent.map
    truth = world.rasterize(m.resolution, m.origin, (m.height, m.width))
    known = m.known
    occ = m.occupied_mask(0.65)
    free = known & ~occ
    t_occ, t_free = truth & known, ~truth & known

    def iou(a: np.ndarray, b: np.ndarray) -> float:
        union = np.count_nonzero(a | b)
        return float(np.count_nonzero(a & b)) / union if union else 1.0

    i_occ, i_free = iou(occ, t_occ), iou(free, t_free)
    # Ground-truth free floor inside the building (cells whose centre is free for a point).
    xs = m.origin_x + (np.arange(m.width) + 0.5) * m.resolution
    ys = m.origin_y + (np.arange(m.height) + 0.5) * m.resolution
    xmin, ymin, xmax, ymax = world.bounds
    inside = ((xs[None, :] > xmin) & (xs[None, :] < xmax)
              & (ys[:, None] > ymin) & (ys[:, None] < ymax))  # fmt: skip
    floor = inside & ~truth
    explored = float(np.count_nonzero(free & floor)) / max(1, np.count_nonzero(floor))
    # Completeness of the walls (not part of map_iou): obstacle cells facing a floor cell the map
    # knows is free (a 4-neighbour), and the share of them the map has occupied; a map that left
    # wall cells unknown to keep them out of the IoU would score low here.
    seen_floor = free & ~truth
    faces = np.zeros_like(truth)
    faces[1:, :] |= seen_floor[:-1, :]
    faces[:-1, :] |= seen_floor[1:, :]
    faces[:, 1:] |= seen_floor[:, :-1]
    faces[:, :-1] |= seen_floor[:, 1:]
    faces &= truth
    coverage = float(np.count_nonzero(faces & occ)) / max(1, np.count_nonzero(faces))
    return {
        "map_iou": round(0.5 * (i_occ + i_free), 4),
        "map_iou_occupied": round(i_occ, 4),
        "map_iou_free": round(i_free, 4),
        "explored_fraction": round(explored, 4),
        "map_wall_coverage": round(coverage, 4),
    }


def run_surveyor(
    world: World, agent_map: MapperAgent, n_trials: int, seed: int
) -> tuple[Run, int, int, int]:
    rng = np.random.default_rng(seed)
    grid, meta = agent_map.map.to_occupancy(), agent_map.map.meta()
    start = spawn_pose(world, "surveyor")
    sim = RobotSim(world, start, np.random.default_rng(rng.integers(1 << 32)))
    agent = SurveyorAgent(grid, meta, start, np.random.default_rng(rng.integers(1 << 32)))
    dt = agent.config.dt
    run = Run()
    successes = trials = snapshots = 0
    now = 0.0
    attempts = 0
    while trials < n_trials and attempts < 50 * n_trials:
        attempts += 1
        # A random POI: free in the truth with clearance, known free in the map, reachable.
        x = float(rng.uniform(world.bounds[0], world.bounds[2]))
        y = float(rng.uniform(world.bounds[1], world.bounds[3]))
        if not world.is_free(x, y, 0.4) or math.dist((x, y), sim.pose[:2]) < 2.0:
            continue
        gx, gy = agent.frame.world_to_grid(x, y)
        if not agent.frame.contains(gx, gy) or not 0 <= grid[gy, gx] < 25:
            continue
        pre = plan(grid, agent.frame, (agent.pose.x, agent.pose.y), (x, y), agent.config.planner)
        if isinstance(pre, NoPath):
            continue
        result = agent.goto_poi(now, x, y, poi=f"poi-{trials}")
        if not result.accepted:
            continue
        trials += 1
        budget = now + 30.0 + 3.0 * pre.length / agent.config.follower.max_speed
        while now < budget:
            scan = sim.scan()
            t0 = time.process_time()
            out = agent.tick(now, sim.odometry, scan)
            run.cpu_s += time.process_time() - t0
            run.sim_s += dt
            truth = sim.pose
            run.sq_err.append((out.pose.x - truth.x) ** 2 + (out.pose.y - truth.y) ** 2)
            if out.snapshot is not None:
                view = sim.snapshot()
                snapshots += 1 if view.image.size[0] > 0 else 0
            sim.step(out.v, out.w, dt)
            now += dt
            if out.state in (SurveyorState.ARRIVED, SurveyorState.FAILED):
                break
        ok = agent.state is SurveyorState.ARRIVED and math.dist(sim.pose[:2], (x, y)) <= 0.3
        successes += ok
        err = math.dist(sim.pose[:2], (x, y))
        print(f"surveyor trial {trials}: goal ({x:.1f}, {y:.1f}) {agent.state.value} "
              f"true error {err:.2f} m, {agent.status!r}", file=sys.stderr)  # fmt: skip
        if agent.state is not SurveyorState.ARRIVED:
            agent.stop(now)
    return run, successes, trials, snapshots


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short run (under a minute)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--explore-s", type=float, default=None)
    ap.add_argument("--trials", type=int, default=None)
    args = ap.parse_args(argv)
    explore_s = args.explore_s or (300.0 if args.quick else 900.0)
    trials = args.trials or (10 if args.quick else 20)
    world = load_world()
    wall0 = time.perf_counter()
    mapper, mrun = run_mapper(world, explore_s, args.seed)
    metrics = map_metrics(mapper, world)
    print(f"map: {metrics}", file=sys.stderr)
    srun, ok, n, snaps = run_surveyor(world, mapper, trials, args.seed + 1)
    sq = mrun.sq_err + srun.sq_err
    result: dict[str, Any] = {
        **metrics,
        "pose_rmse_m": round(math.sqrt(float(np.mean(sq))), 4),
        "pose_rmse_mapper_m": round(math.sqrt(float(np.mean(mrun.sq_err))), 4),
        "pose_rmse_surveyor_m": round(math.sqrt(float(np.mean(srun.sq_err or [0.0]))), 4),
        "nav_success_rate": round(ok / n, 4) if n else 0.0,
        "nav_trials": n,
        "snapshots": snaps,
        "cpu_fraction_mapper": round(mrun.cpu_s / max(mrun.sim_s, 1e-9), 4),
        "cpu_fraction_surveyor": round(srun.cpu_s / max(srun.sim_s, 1e-9), 4),
        "simulated_s": round(mrun.sim_s + srun.sim_s, 1),
        "wall_s": round(time.perf_counter() - wall0, 1),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
