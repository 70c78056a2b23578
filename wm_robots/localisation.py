"""Monte Carlo localisation: owns the particle filter (`ParticleFilter`) that tracks a robot's
pose in an occupancy grid: the odometry motion model (Thrun, Burgard and Fox, "Probabilistic
Robotics", sample_motion_model_odometry, driving backwards handled), the likelihood-field scan
model (`LikelihoodField`: distance to the nearest occupied cell, Gaussian hit plus a random
floor, max-range readings ignored), low-variance resampling when the effective sample size
falls, and the estimate (`Estimate`: weighted mean, circular mean heading, covariance, spread).

Pure numpy; every random draw comes from the `numpy.random.Generator` given to the filter.
Grids follow the grid service conventions: ``[gy, gx]``, origin = outer corner of cell (0, 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from wm_robots.kinematics import Pose, wrap_angle, wrap_angles

FloatArray = npt.NDArray[np.float64]
BoolGrid = npt.NDArray[np.bool_]


# ------------------------------------------------------------------------- likelihood field
def distance_field(occupied: BoolGrid, max_cells: int) -> npt.NDArray[np.float32]:
    """Euclidean distance, in cells, from every cell to the nearest True cell of `occupied`,
    exact up to `max_cells` and capped there. Separable: exact row distances by running
    max/min, then a windowed minimum over rows (2*max_cells+1 vectorised passes)."""
    occ = np.asarray(occupied, dtype=bool)
    rows, cols = occ.shape
    cap = float(max_cells)
    big = cols + max_cells + 1
    idx = np.arange(cols)[None, :]
    left = np.maximum.accumulate(np.where(occ, idx, -big), axis=1)
    right = np.minimum.accumulate(np.where(occ, idx, 2 * big)[:, ::-1], axis=1)[:, ::-1]
    g = np.minimum(np.minimum(idx - left, right - idx), max_cells + 1).astype(np.float32)
    g2 = g * g
    best = g2.copy()
    for dy in range(1, max_cells + 1):
        if dy >= rows:
            break
        shifted = g2[dy:] + np.float32(dy * dy)
        np.minimum(best[:-dy], shifted, out=best[:-dy])  # rows below: look up
        shifted = g2[:-dy] + np.float32(dy * dy)
        np.minimum(best[dy:], shifted, out=best[dy:])  # rows above: look down
    return np.minimum(np.sqrt(best), np.float32(cap))


class LikelihoodField:
    """Distances (m) to the nearest occupied cell of a grid, capped at `max_dist`; points
    outside the grid are `max_dist` away."""

    def __init__(
        self,
        occupied: BoolGrid,
        resolution: float,
        origin: tuple[float, float] = (0.0, 0.0),
        max_dist: float = 0.5,
    ) -> None:
        if not (resolution > 0 and max_dist > 0):
            raise ValueError(f"need resolution > 0 and max_dist > 0, got {resolution}, {max_dist}")
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.max_dist = float(max_dist)
        self.occupied = np.asarray(occupied, dtype=bool)
        cells = max(1, math.ceil(max_dist / resolution))
        dist = distance_field(self.occupied, cells) * np.float32(resolution)
        self.dist = np.minimum(dist, np.float32(max_dist))
        self._flat = self.dist.ravel()

    @classmethod
    def from_occupancy(
        cls,
        cells: npt.ArrayLike,
        resolution: float,
        origin: tuple[float, float] = (0.0, 0.0),
        threshold: int = 65,
        max_dist: float = 0.5,
    ) -> LikelihoodField:
        """From grid-service cells (int8, -1 unknown, 0..100): occupied where >= `threshold`."""
        return cls(np.asarray(cells) >= threshold, resolution, origin, max_dist)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.dist.shape[0]), int(self.dist.shape[1]))

    def distances(self, xs: npt.ArrayLike, ys: npt.ArrayLike) -> FloatArray:
        """Distance from each world point to the nearest occupied cell (capped), bilinearly
        interpolated between cell centres (cells outside the grid count as `max_dist`)."""
        x = np.asarray(xs, dtype=np.float64)
        y = np.asarray(ys, dtype=np.float64)
        rows, cols = self.dist.shape
        fx = (x - self.origin[0]) / self.resolution - 0.5
        fy = (y - self.origin[1]) / self.resolution - 0.5
        x0, y0 = np.floor(fx), np.floor(fy)
        tx, ty = fx - x0, fy - y0
        gx0, gy0 = x0.astype(np.int64), y0.astype(np.int64)
        total = np.zeros(x.shape)
        for dx, dy, weight in (
            (0, 0, (1 - tx) * (1 - ty)),
            (1, 0, tx * (1 - ty)),
            (0, 1, (1 - tx) * ty),
            (1, 1, tx * ty),
        ):
            gx, gy = gx0 + dx, gy0 + dy
            inside = (gx >= 0) & (gx < cols) & (gy >= 0) & (gy < rows)
            value = np.where(inside, self._flat[np.where(inside, gy * cols + gx, 0)], self.max_dist)
            total += weight * value
        return total


# ------------------------------------------------------------------------------- models
@dataclass(frozen=True)
class MotionNoise:
    """Odometry motion model noise (standard deviations, proportional to the motion):
    rotations get ``rot_rot*|rot| + rot_trans*|trans|``, the translation
    ``trans_trans*|trans| + trans_rot*(|rot1| + |rot2|)``; plus small floors per update."""

    rot_rot: float = 0.1
    rot_trans: float = 0.05
    trans_trans: float = 0.1
    trans_rot: float = 0.02
    floor_xy: float = 0.002
    floor_theta: float = 0.002


@dataclass(frozen=True)
class SensorModel:
    """Likelihood-field scan model: per beam endpoint at distance d from the nearest obstacle,
    ``p = z_hit * exp(-d^2 / (2 sigma^2)) + z_rand``; the scan's log-likelihood is the sum over
    at most `max_beams` evenly chosen hit beams, times `exponent` (< 1 tempers
    overconfidence from correlated beams)."""

    sigma: float = 0.1
    z_hit: float = 0.9
    z_rand: float = 0.05
    max_beams: int = 30
    exponent: float = 1.0

    def __post_init__(self) -> None:
        if not (self.sigma > 0 and self.z_hit > 0 and self.z_rand > 0 and self.max_beams >= 1):
            raise ValueError("SensorModel needs sigma, z_hit, z_rand > 0 and max_beams >= 1")


@dataclass(frozen=True)
class Estimate:
    """The filter's belief: weighted mean pose (circular mean heading), covariance (3x3, heading
    deviations wrapped), `spread_xy` (RMS distance of particles to the mean, m), `spread_theta`
    (circular standard deviation, rad) and the effective sample size `n_eff`."""

    x: float
    y: float
    theta: float
    cov: FloatArray
    spread_xy: float
    spread_theta: float
    n_eff: float

    @property
    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.theta)

    def is_confident(self, max_xy: float = 0.15, max_theta: float = 0.1) -> bool:
        """Whether the belief is tight enough to act on."""
        return self.spread_xy <= max_xy and self.spread_theta <= max_theta


# ------------------------------------------------------------------------------- filter
class ParticleFilter:
    """Particles (N, 3) [x, y, theta] with normalised weights (N,)."""

    def __init__(
        self,
        n_particles: int,
        rng: np.random.Generator,
        field: LikelihoodField | None = None,
        motion: MotionNoise | None = None,
        sensor: SensorModel | None = None,
        resample_ratio: float = 0.5,
        roughen: tuple[float, float] = (0.01, 0.005),
    ) -> None:
        if n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {n_particles}")
        self.rng = rng
        self.field = field
        self.motion = motion or MotionNoise()
        self.sensor = sensor or SensorModel()
        self.resample_ratio = resample_ratio
        self.roughen = roughen
        self.particles = np.zeros((n_particles, 3))
        self.weights = np.full(n_particles, 1.0 / n_particles)

    @property
    def n(self) -> int:
        return int(self.particles.shape[0])

    @property
    def n_eff(self) -> float:
        """Effective sample size, 1/sum(w^2)."""
        return float(1.0 / np.sum(self.weights * self.weights))

    def set_field(self, field: LikelihoodField) -> None:
        """Use a new map (e.g. the map being built, or a newer received one)."""
        self.field = field

    def seed(self, pose: tuple[float, float, float], cov: npt.ArrayLike) -> None:
        """Draw particles from N(pose, cov); `cov` is 3x3, or 3 standard deviations."""
        c = np.asarray(cov, dtype=np.float64)
        if c.shape == (3,):
            c = np.diag(c * c)
        if c.shape != (3, 3):
            raise ValueError(f"cov must be 3x3 or 3 standard deviations, got shape {c.shape}")
        self.particles = self.rng.multivariate_normal(np.asarray(pose, dtype=float), c, self.n)
        self.particles[:, 2] = wrap_angles(self.particles[:, 2])
        self.weights = np.full(self.n, 1.0 / self.n)

    def seed_uniform(self, free_xy: npt.ArrayLike) -> None:
        """Global localisation: particles at random among candidate points (M, 2), random
        heading."""
        pts = np.asarray(free_xy, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            raise ValueError("seed_uniform needs at least one candidate point")
        pick = self.rng.integers(0, len(pts), self.n)
        self.particles = np.column_stack([pts[pick], self.rng.uniform(-math.pi, math.pi, self.n)])
        self.weights = np.full(self.n, 1.0 / self.n)

    def predict(
        self, odom_prev: tuple[float, float, float], odom_now: tuple[float, float, float]
    ) -> None:
        """Move every particle by the odometry motion from `odom_prev` to `odom_now` (both in
        the odometry frame), with noise from the motion model."""
        dx, dy = odom_now[0] - odom_prev[0], odom_now[1] - odom_prev[1]
        trans = math.hypot(dx, dy)
        rot1 = 0.0 if trans < 1e-6 else wrap_angle(math.atan2(dy, dx) - odom_prev[2])
        if abs(rot1) > 0.5 * math.pi:  # driving backwards
            rot1 = wrap_angle(rot1 - math.pi)
            trans = -trans
        rot2 = wrap_angle(odom_now[2] - odom_prev[2] - rot1)
        m = self.motion
        s_rot1 = m.rot_rot * abs(rot1) + m.rot_trans * abs(trans)
        s_trans = m.trans_trans * abs(trans) + m.trans_rot * (abs(rot1) + abs(rot2))
        s_rot2 = m.rot_rot * abs(rot2) + m.rot_trans * abs(trans)
        noise = self.rng.normal(0.0, 1.0, (self.n, 6))
        r1 = rot1 + s_rot1 * noise[:, 0]
        tr = trans + s_trans * noise[:, 1]
        r2 = rot2 + s_rot2 * noise[:, 2]
        p = self.particles
        heading = p[:, 2] + r1
        p[:, 0] += tr * np.cos(heading) + m.floor_xy * noise[:, 3]
        p[:, 1] += tr * np.sin(heading) + m.floor_xy * noise[:, 4]
        p[:, 2] = wrap_angles(heading + r2 + m.floor_theta * noise[:, 5])

    def log_likelihood(
        self, ranges: npt.ArrayLike, angles: npt.ArrayLike, max_range: float
    ) -> FloatArray:
        """Scan log-likelihood of every particle (N,) under the sensor model (beam `angles`
        relative to the heading)."""
        if self.field is None:
            raise ValueError("the particle filter has no map (set_field) to weigh scans against")
        r = np.asarray(ranges, dtype=np.float64).ravel()
        a = np.asarray(angles, dtype=np.float64).ravel()
        idx = np.flatnonzero(np.isfinite(r) & (r < max_range) & (r > 0))
        if len(idx) == 0:
            return np.zeros(self.n)
        if len(idx) > self.sensor.max_beams:
            idx = idx[np.linspace(0, len(idx) - 1, self.sensor.max_beams).round().astype(int)]
        r, a = r[idx], a[idx]
        p = self.particles
        th = p[:, 2:3] + a[None, :]
        ex = p[:, 0:1] + r[None, :] * np.cos(th)
        ey = p[:, 1:2] + r[None, :] * np.sin(th)
        d = self.field.distances(ex, ey)
        s = self.sensor
        prob = s.z_hit * np.exp(-0.5 * (d / s.sigma) ** 2) + s.z_rand
        return s.exponent * np.log(prob).sum(axis=1)

    def update(self, ranges: npt.ArrayLike, angles: npt.ArrayLike, max_range: float) -> bool:
        """Weigh the particles by a scan; resample (low variance) when the effective sample
        size drops below `resample_ratio * n`. Returns whether it resampled."""
        logw = np.log(np.maximum(self.weights, 1e-300)) + self.log_likelihood(
            ranges, angles, max_range
        )
        logw -= logw.max()
        w = np.exp(logw)
        self.weights = w / w.sum()
        if self.n_eff < self.resample_ratio * self.n:
            self.resample()
            return True
        return False

    def resample(self) -> None:
        """Low-variance (systematic) resampling: one random offset, N evenly spaced pointers."""
        n = self.n
        positions = (self.rng.uniform(0.0, 1.0 / n) + np.arange(n) / n).clip(max=1.0 - 1e-12)
        cumulative = np.cumsum(self.weights)
        cumulative[-1] = 1.0
        picks = np.searchsorted(cumulative, positions, side="right")
        self.particles = self.particles[picks].copy()
        self.weights = np.full(n, 1.0 / n)
        sxy, sth = self.roughen
        if sxy > 0 or sth > 0:
            jitter = self.rng.normal(0.0, 1.0, (n, 3)) * np.array([sxy, sxy, sth])
            self.particles += jitter
            self.particles[:, 2] = wrap_angles(self.particles[:, 2])

    def estimate(self) -> Estimate:
        """Weighted mean pose, circular mean heading, covariance and spread."""
        w, p = self.weights, self.particles
        x, y = float(w @ p[:, 0]), float(w @ p[:, 1])
        c, s = float(w @ np.cos(p[:, 2])), float(w @ np.sin(p[:, 2]))
        theta = wrap_angle(math.atan2(s, c))
        resultant = min(1.0, math.hypot(c, s))
        spread_theta = math.sqrt(-2.0 * math.log(resultant)) if resultant > 1e-12 else math.pi
        dev = np.column_stack([p[:, 0] - x, p[:, 1] - y, wrap_angles(p[:, 2] - theta)])
        cov = (dev * w[:, None]).T @ dev
        return Estimate(
            x=x,
            y=y,
            theta=theta,
            cov=cov,
            spread_xy=math.sqrt(max(0.0, float(cov[0, 0] + cov[1, 1]))),
            spread_theta=spread_theta,
            n_eff=self.n_eff,
        )
