"""Ground-truth simulator of one robot: owns the robot's true pose and the only access to the
`World` a robot has. It steps the true pose with the differential-drive kinematics from the
commanded (v, w) (collisions prevented: the robot stops at contact, turning on the spot stays
allowed when it is free), integrates noisy odometry from the motion actually made, simulates
lidar scans from the true pose and renders camera snapshots from it.

Agents (`wm_robots.agent`) never see this object: the runner or the bench passes them the
odometry pose, the scan and, on request, the rendered snapshot. Every random draw comes from the
`numpy.random.Generator` given to the simulator. Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wm_robots.camera import CameraConfig, CameraObject, CameraView, render_view
from wm_robots.kinematics import OdometryNoise, Pose, odometry_step, step
from wm_robots.lidar import LidarSpec, Scan, simulate_scan
from wm_robots.world import World

_BISECT = 6  # halvings of a blocked step when looking for the contact point

DEFAULT_LIDAR = LidarSpec()
DEFAULT_ODOMETRY_NOISE = OdometryNoise()
DEFAULT_CAMERA = CameraConfig()


@dataclass(frozen=True, slots=True)
class SimConfig:
    """The simulated robot: body `radius` (m, for collisions), speed limits, sensors."""

    radius: float = 0.18
    max_v: float = 0.6
    max_w: float = 2.0
    lidar: LidarSpec = DEFAULT_LIDAR
    odometry_noise: OdometryNoise = DEFAULT_ODOMETRY_NOISE
    camera: CameraConfig = DEFAULT_CAMERA


@dataclass(frozen=True, slots=True)
class SimStep:
    """What one `RobotSim.step` did: the realised speeds and whether the robot hit something
    (the commanded motion was cut short at contact)."""

    v: float
    w: float
    collided: bool


class RobotSim:
    """One robot in a world: true pose, odometry pose, sensors."""

    def __init__(
        self,
        world: World,
        pose: tuple[float, float, float],
        rng: np.random.Generator,
        config: SimConfig | None = None,
    ) -> None:
        self.world = world
        self.config = config or SimConfig()
        self.rng = rng
        self._pose = Pose(float(pose[0]), float(pose[1]), float(pose[2]))
        if not world.is_free(self._pose.x, self._pose.y, self.config.radius):
            raise ValueError(f"start pose {tuple(pose)} collides with the world")
        self._odom = Pose(*self._pose)  # odometry frame starts at the true pose
        self.collisions = 0
        self._objects = [CameraObject.from_any(o) for o in world.objects]

    @property
    def pose(self) -> Pose:
        """The true pose (ground truth: for the bench and tests, never for an agent)."""
        return self._pose

    @property
    def odometry(self) -> Pose:
        """The odometry pose (drifts from the true one)."""
        return self._odom

    def _free(self, p: Pose) -> bool:
        return self.world.is_free(p.x, p.y, self.config.radius)

    def step(self, v: float, w: float, dt: float) -> SimStep:
        """Drive at (v, w), clamped to the limits, for `dt` s. A motion that would collide is
        cut at the last free fraction found by bisection (stop at contact)."""
        cfg = self.config
        v = 0.0 if not math.isfinite(v) else max(-cfg.max_v, min(cfg.max_v, v))
        w = 0.0 if not math.isfinite(w) else max(-cfg.max_w, min(cfg.max_w, w))
        target = step(self._pose, v, w, dt)
        collided = False
        if not self._free(target):
            collided = True
            lo, hi = 0.0, 1.0
            for _ in range(_BISECT):
                mid = 0.5 * (lo + hi)
                if self._free(step(self._pose, v, w, dt * mid)):
                    lo = mid
                else:
                    hi = mid
            v, w = v * lo, w * lo
            target = step(self._pose, v, w, dt)
            if not self._free(target):  # numerical corner: do not move at all
                v, w, target = 0.0, 0.0, self._pose
            self.collisions += 1
        self._pose = target
        self._odom = odometry_step(self._odom, v, w, dt, self.rng, cfg.odometry_noise)
        return SimStep(v, w, collided)

    def scan(self) -> Scan:
        """A lidar sweep from the true pose (range noise from the simulator's rng)."""
        return simulate_scan(self.world, self._pose, self.config.lidar, self.rng)

    def snapshot(self) -> CameraView:
        """The camera image from the true pose (walls, box edges and objects in view)."""
        return render_view(self._pose, self.world.segments, self._objects, self.config.camera)

    def set_pose(self, pose: tuple[float, float, float]) -> None:
        """Teleport (tests, bench): odometry keeps its frame and simply continues."""
        p = Pose(float(pose[0]), float(pose[1]), float(pose[2]))
        if not self._free(p):
            raise ValueError(f"pose {tuple(pose)} collides with the world")
        self._pose = p


__all__ = ["RobotSim", "SimConfig", "SimStep"]
