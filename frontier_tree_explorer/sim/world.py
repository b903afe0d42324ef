"""The 2D simulated world: P3-DX kinematics, two ray-cast scanners, noisy odometry.

``Simulator(gt, config, start_pose)`` holds the robot's true pose on a ``GroundTruthMap`` and its
odometry pose, which starts at ``[0, 0, 0]`` as a real driver's ``odom`` frame does (the odometry
frame's pose in the world is therefore ``start_pose``, exactly, at time 0).

- ``step(v, w)`` advances one ``config.sim.dt``: speed and acceleration limits of
  ``config.robot``, exact unicycle arcs, collision of the robot disc with the walls' cells (the
  distance to the nearest wall cell's square, found through the ground truth's distance
  transform; a move into collision is not taken and zeroes the velocity).
- Odometry integrates the executed motion with zero-mean noise whose variance grows linearly
  with the distance travelled and the angle turned (``config.odometry_noise``):
  ``var(translation) = k_t^2 d``, ``var(heading) = k_rm^2 d + k_rr^2 |dtheta|`` per step.
- ``scan('front' | 'rear')`` ray-casts the scanner at its true mount pose: all beams at once,
  sphere tracing on the distance transform (each beam jumps by its clearance, which can never
  cross a wall) and, near walls, exact cell-by-cell (DDA) steps, so a hit is found at the wall
  cell's boundary. Readings beyond the maximum range are ``+inf``. Both scans of 682 beams take
  about 2 to 3 ms (5 ms at most) on the bundled and benchmark maps.
- ``follow_path(path_odom)`` drives along a path given in the odometry frame with
  ``core.follower.PathFollower``, fed by the noisy odometry as a real robot is.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.errors import ConfigError, PlanningError
from frontier_tree_explorer.core.follower import PathFollower
from frontier_tree_explorer.core.geometry import as_pose, compose
from frontier_tree_explorer.core.scan import ScanData
from frontier_tree_explorer.sim.maps import GroundTruthMap

SCANNER_RANGE_MIN = 0.02  # [m] (Hokuyo URG-04LX)
NOISE_BUFFER = 4096  # standard normals drawn at a time for the odometry


class FollowResult(NamedTuple):
    """The outcome of ``Simulator.follow_path``."""

    reached: bool  # stopped within the goal tolerance of the path's end (in odometry)
    blocked: bool  # gave up: repeated collisions, no progress, or out of time
    collided: bool  # at least one collision happened
    distance_m: float  # true distance driven [m]
    time_s: float  # simulated time taken [s]
    collisions: int = 0  # number of collisions


class Simulator:
    """A differential-drive robot with two 2D scanners on a ground-truth map."""

    def __init__(
        self,
        gt: GroundTruthMap,
        config: ExplorerConfig,
        start_pose: ArrayLike,
        *,
        seed: int | None = None,
    ) -> None:
        self.gt = gt
        self.config = config
        self.seed = config.sim.seed if seed is None else int(seed)
        self.start_pose = as_pose(start_pose)  # pose of the odometry frame in the world
        self._clear = gt.clearance()
        self._clear_flat = self._clear.ravel()
        self._occ_flat = gt.occupied.ravel()
        self._res = float(gt.resolution)
        self._ox0, self._oy0 = float(gt.origin[0]), float(gt.origin[1])
        self._rows, self._cols = gt.shape
        self._radius = float(config.robot.radius)
        # nearer to a wall than this [m], a wall distance is measured to the walls' squares
        self._near_wall = self._radius + 2.0 * self._res
        self._nearest_wall = _nearest_wall_cells(gt.occupied)
        self._rng_odom = np.random.default_rng([self.seed, 1])
        self._rng_scan = np.random.default_rng([self.seed, 2])
        self._noise = np.zeros(0)
        self._noise_i = 0
        x, y, th = (float(v) for v in self.start_pose)
        self._check_fits(x, y, th, 'start pose')
        self._x, self._y, self._th = x, y, th
        self._odx, self._ody, self._odth = 0.0, 0.0, 0.0
        self._v, self._w = 0.0, 0.0
        self.time = 0.0  # simulated time [s]
        self.distance_travelled = 0.0  # true path length [m]
        self.collisions = 0  # collisions so far
        self._beams = self._beam_angles()

    # ------------------------------------------------------------------------------------------
    # state

    @property
    def true_pose(self) -> NDArray[np.float64]:
        """The robot's true pose in the world ``(3,)`` [m, m, rad]."""
        return np.array([self._x, self._y, self._th])

    def place(self, pose: ArrayLike) -> None:
        """Put the robot at ``pose`` (3,) in the world [m, m, rad] at once, to take scans there.

        Odometry, time and the distance travelled stay as they were: a calibration that samples
        scans at many poses of one map (``bench/calibrate_histogram_gate.py``) reuses one
        simulator instead of building the map's clearance and wall tables for each pose.
        ``PlanningError`` if the robot does not fit there.
        """
        x, y, th = (float(v) for v in as_pose(pose))
        self._check_fits(x, y, th, 'pose')
        self._x, self._y, self._th = x, y, th

    def _check_fits(self, x: float, y: float, th: float, what: str) -> None:
        """``PlanningError`` naming ``what`` unless the robot's body fits at ``(x, y)`` [m]."""
        if self._wall_distance(x, y) < self._radius:
            msg = f'{what} {[x, y, th]} is in collision on map {self.gt.name!r}'
            raise PlanningError(msg)

    @property
    def odom_pose(self) -> NDArray[np.float64]:
        """The robot's pose in the odometry frame ``(3,)`` (noisy if ``sim.odometry_noise``)."""
        return np.array([self._odx, self._ody, self._odth])

    @property
    def velocity(self) -> tuple[float, float]:
        """The executed ``(v [m/s], w [rad/s])`` of the last step."""
        return self._v, self._w

    def odom_to_world(self, odom_pose: ArrayLike) -> NDArray[np.float64]:
        """Express an odometry-frame pose in the world as if odometry had no error."""
        return compose(self.start_pose, odom_pose)

    def _wall_distance(self, x: float, y: float) -> float:
        """Distance [m] from ``(x, y)`` to the nearest wall cell's square (0 inside a wall).

        Near walls (``_near_wall``) it is the distance to the squares of the wall cells nearest
        to the 3 x 3 cells around ``(x, y)`` (``_nearest_wall_cells``): a function of the point,
        not of its cell. The cell's own distance transform value, less half a cell, was up to
        3.5 cm off, and a step from one cell into the next could seem to approach a wall while
        moving away from it: on nav2_depot a robot 2.5 cm from touching was refused every move
        out of a narrow gap and gave up 30 targets from there. Further away the cell's value,
        less half a cell, is close enough (no collision is decided there).
        """
        res, cols = self._res, self._cols
        c = math.floor((x - self._ox0) / res)
        r = math.floor((y - self._oy0) / res)
        if r < 0 or c < 0 or r >= self._rows or c >= cols:
            return -1.0
        approx = float(self._clear_flat[r * cols + c]) - 0.5 * res
        if approx > self._near_wall or self._nearest_wall is None:
            return approx
        wall_rows, wall_cols = self._nearest_wall
        best = math.inf
        for rr in range(max(r - 1, 0), min(r + 2, self._rows)):
            for cc in range(max(c - 1, 0), min(c + 2, cols)):
                k = rr * cols + cc
                x0 = self._ox0 + int(wall_cols[k]) * res
                y0 = self._oy0 + int(wall_rows[k]) * res
                dx = max(x0 - x, x - (x0 + res), 0.0)
                dy = max(y0 - y, y - (y0 + res), 0.0)
                best = min(best, math.hypot(dx, dy))
        return best

    def _normal(self) -> float:
        if self._noise_i >= self._noise.size:
            self._noise = self._rng_odom.standard_normal(NOISE_BUFFER)
            self._noise_i = 0
        value = float(self._noise[self._noise_i])
        self._noise_i += 1
        return value

    # ------------------------------------------------------------------------------------------
    # motion

    def step(self, v_cmd: float, w_cmd: float) -> bool:
        """Advance one ``sim.dt`` under the command ``(v [m/s], w [rad/s])``; True if collided."""
        rc = self.config.robot
        dt = self.config.sim.dt
        v_cmd = min(max(float(v_cmd), -rc.max_linear_speed), rc.max_linear_speed)
        w_cmd = min(max(float(w_cmd), -rc.max_angular_speed), rc.max_angular_speed)
        dv, dw = rc.max_linear_accel * dt, rc.max_angular_accel * dt
        v = min(max(v_cmd, self._v - dv), self._v + dv)
        w = min(max(w_cmd, self._w - dw), self._w + dw)
        self.time += dt
        # exact unicycle arc in the robot frame
        dth = w * dt
        if abs(dth) < 1e-9:
            lx, ly = v * dt, 0.0
        else:
            radius = v / w
            lx, ly = radius * math.sin(dth), radius * (1.0 - math.cos(dth))
        x, y, th = self._x, self._y, self._th
        c, s = math.cos(th), math.sin(th)
        nx, ny = x + c * lx - s * ly, y + s * lx + c * ly
        dist = math.hypot(lx, ly)
        if dist > 0.0 and self._collides(x, y, nx, ny, dist):
            self._v = self._w = 0.0
            self.collisions += 1
            return True
        self._x, self._y = nx, ny
        self._th = _wrap(th + dth)
        self._v, self._w = v, w
        self.distance_travelled += dist
        self._integrate_odometry(lx, ly, dth, dist)
        return False

    def _collides(self, x: float, y: float, nx: float, ny: float, dist: float) -> bool:
        """Whether the disc moving on the chord from ``(x, y)`` to ``(nx, ny)`` hits a wall."""
        radius = self._radius
        now = self._wall_distance(x, y)
        n_sub = max(1, math.ceil(dist / (0.5 * self._res)))
        for k in range(1, n_sub + 1):
            f = k / n_sub
            d = self._wall_distance(x + f * (nx - x), y + f * (ny - y))
            # a robot already touching a wall may still move away from it
            if d < radius and d < now:
                return True
        return False

    def _integrate_odometry(self, lx: float, ly: float, dth: float, dist: float) -> None:
        """Add the executed increment ``(lx, ly, dth)`` (robot frame), with noise, to odometry."""
        if self.config.sim.odometry_noise:
            nz = self.config.odometry_noise
            if dist > 0.0:
                n_t = nz.translation_per_m * math.sqrt(dist) * self._normal()
                scale = (dist + n_t) / dist
                lx, ly = lx * scale, ly * scale
            var_r = nz.rotation_per_m**2 * dist + nz.rotation_per_rad**2 * abs(dth)
            if var_r > 0.0:
                dth += math.sqrt(var_r) * self._normal()
        c, s = math.cos(self._odth), math.sin(self._odth)
        self._odx += c * lx - s * ly
        self._ody += s * lx + c * ly
        self._odth = _wrap(self._odth + dth)

    def follow_path(
        self,
        path_odom: ArrayLike,
        *,
        max_time: float | None = None,
        goal_tolerance: float | None = None,
        progress_timeout: float = 10.0,
        max_collisions: int = 3,
    ) -> FollowResult:
        """Drive along ``(K, 2)`` waypoints [m] in the odometry frame; stop at the end.

        ``goal_tolerance`` defaults to ``config.node.goal_tolerance`` (0.15 m). After a collision
        the robot backs off briefly and tries again; it gives up (``blocked``) after more than
        ``max_collisions``, after ``progress_timeout`` [s] without 5 cm of progress along the
        path, or after ``max_time`` [s] (default: three times the path at full speed plus 30 s).
        """
        tol = self.config.node.goal_tolerance if goal_tolerance is None else goal_tolerance
        follower = PathFollower(self.config.robot, tol)
        follower.set_path(path_odom)
        follower.set_last_command(self._v, self._w)  # ramp from the robot's actual motion
        if max_time is None:
            max_time = 3.0 * follower.path_length / self.config.robot.max_linear_speed + 30.0
        dt = self.config.sim.dt
        t0, d0, c0 = self.time, self.distance_travelled, self.collisions
        best, best_time = -math.inf, self.time
        reached = blocked = False
        while True:
            v, w, done = follower.command_xyt(self._odx, self._ody, self._odth, dt)
            if done:
                reached = True
                break
            if self.time - t0 > max_time:
                blocked = True
                break
            if self.step(v, w):
                if self.collisions - c0 > max_collisions:
                    blocked = True
                    break
                self._back_off()
                follower.reset_velocity()
                best_time = self.time  # give the retry its full timeout
                continue
            if follower.progress > best + 0.05:
                best, best_time = follower.progress, self.time
            elif self.time - best_time > progress_timeout:
                blocked = True
                break
        self._stop()
        return FollowResult(
            reached=reached,
            blocked=blocked,
            collided=self.collisions > c0,
            distance_m=self.distance_travelled - d0,
            time_s=self.time - t0,
            collisions=self.collisions - c0,
        )

    def _back_off(self, speed: float = 0.1, duration: float = 0.6) -> None:
        """Reverse slowly for ``duration`` [s] after a bump (stop early on a second bump)."""
        dt = self.config.sim.dt
        for _ in range(max(1, round(duration / dt))):
            if self.step(-speed, 0.0):
                break
        self._stop()

    def _stop(self, max_steps: int = 200) -> None:
        """Command zero until the robot stands still (decelerating within the limits)."""
        for _ in range(max_steps):
            if self._v == 0.0 and self._w == 0.0:
                return
            self.step(0.0, 0.0)

    # ------------------------------------------------------------------------------------------
    # scanners

    def _beam_angles(self) -> tuple[float, float]:
        """Return ``(angle_min, angle_increment)`` [rad] of each scanner."""
        sim = self.config.sim
        fov = math.radians(sim.scanner_fov_deg)
        if sim.scanner_fov_deg >= 360.0:
            inc = fov / sim.scanner_beams  # a full circle: do not repeat the first beam
            return -math.pi, inc
        return -0.5 * fov, fov / (sim.scanner_beams - 1)

    def mount(self, which: str) -> NDArray[np.float64]:
        """Return the mount pose ``(3,)`` of the ``'front'`` or ``'rear'`` scanner on the robot."""
        if which == 'front':
            return np.asarray(self.config.scan.front_mount, dtype=float)
        if which == 'rear':
            return np.asarray(self.config.scan.rear_mount, dtype=float)
        msg = f"scanner must be 'front' or 'rear', got {which!r}"
        raise ConfigError(msg)

    def scan(self, which: str = 'front') -> ScanData:
        """Return a scan of the ``'front'`` or ``'rear'`` scanner at the true pose, now."""
        return self.scans((which,))[0]

    def scans(self, which: tuple[str, ...] = ('front', 'rear')) -> list[ScanData]:
        """Return scans of several scanners at once (one vectorised ray cast for all beams)."""
        sim = self.config.sim
        angle_min, inc = self._beams
        n = sim.scanner_beams
        local = angle_min + inc * np.arange(n)
        origins, dirs = [], []
        for name in which:
            sensor = compose(self.true_pose, self.mount(name))
            origins.append(np.broadcast_to(sensor[:2], (n, 2)))
            dirs.append(sensor[2] + local)
        ranges = self.cast_rays(
            np.concatenate(origins), np.concatenate(dirs), sim.scanner_max_range
        )
        if sim.range_noise_std > 0.0:
            finite = np.isfinite(ranges) & (ranges > 0.0)
            noisy = ranges[finite] + self._rng_scan.normal(0.0, sim.range_noise_std, finite.sum())
            ranges[finite] = np.clip(noisy, SCANNER_RANGE_MIN, sim.scanner_max_range)
        return [
            ScanData(
                angle_min=angle_min,
                angle_increment=inc,
                range_min=SCANNER_RANGE_MIN,
                range_max=sim.scanner_max_range,
                ranges=ranges[i * n : (i + 1) * n].copy(),
                stamp=self.time,
            )
            for i in range(len(which))
        ]

    def cast_rays(
        self, origins: ArrayLike, angles: ArrayLike, max_range: float
    ) -> NDArray[np.float64]:
        """Return the ``(B,)`` distances [m] from ``(B, 2)`` origins along ``(B,)`` world angles.

        The distance is to the boundary of the first wall cell the ray enters; ``+inf`` beyond
        ``max_range``; 0 for a ray that starts inside a wall.

        All beams advance together. Each step is the larger of (a) the clearance at the current
        cell minus ``sqrt(2) resolution`` (the distance transform is between cell centres, so
        this much can be jumped without touching any wall cell: sphere tracing) and (b) the
        distance to the current cell's exit (a DDA step into the next cell the ray crosses).
        (b) visits every cell near walls, so a ray cannot slip through a one-cell diagonal wall
        (fixed sub-cell steps did, 2% of rays), and a hit is found exactly at a cell boundary.
        """
        o = np.asarray(origins, dtype=float).reshape(-1, 2)
        ang = np.asarray(angles, dtype=float).reshape(-1)
        res = self._res
        safe = math.sqrt(2.0) * res
        eps = 1e-6 * res  # pushes a DDA step over the boundary into the next cell
        limit = max_range + res
        out = np.full(ang.size, np.inf)
        idx = np.arange(ang.size)
        # positions in cell units relative to the grid's corner
        gx = (o[:, 0] - self._ox0) / res
        gy = (o[:, 1] - self._oy0) / res
        dx, dy = np.cos(ang), np.sin(ang)
        sx, sy = dx / res, dy / res  # [cells] per metre along the ray
        with np.errstate(divide='ignore'):
            inv_x = np.where(dx != 0.0, res / np.abs(dx), np.inf)  # [m] per cell along x
            inv_y = np.where(dy != 0.0, res / np.abs(dy), np.inf)
        pos_x, pos_y = dx > 0.0, dy > 0.0
        t = np.zeros(ang.size)
        cols, rows = self._cols, self._rows
        for _ in range(100000):
            if idx.size == 0:
                break
            fx = gx + t * sx
            fy = gy + t * sy
            cx = np.floor(fx)
            cy = np.floor(fy)
            # np.minimum(np.maximum()) is np.clip without its Python-level overhead, which on
            # a scan's ~1400 beams costs more than the clipping itself
            row = np.minimum(np.maximum(cy, 0.0), rows - 1).astype(np.int64)
            flat = row * cols + np.minimum(np.maximum(cx, 0.0), cols - 1).astype(np.int64)
            hit = self._occ_flat[flat]
            stop = hit | (t > limit)
            if stop.any():
                out[idx[hit]] = t[hit]
                keep = ~stop
                idx, gx, gy, sx, sy = idx[keep], gx[keep], gy[keep], sx[keep], sy[keep]
                inv_x, inv_y, pos_x, pos_y = inv_x[keep], inv_y[keep], pos_x[keep], pos_y[keep]
                t, fx, fy = t[keep], fx[keep], fy[keep]
                cx, cy, flat = cx[keep], cy[keep], flat[keep]
            # distance [m] to the cell's exit along x and along y (inf for an axis-parallel ray)
            with np.errstate(invalid='ignore'):
                ex = np.where(pos_x, cx + 1.0 - fx, fx - cx) * inv_x
                ey = np.where(pos_y, cy + 1.0 - fy, fy - cy) * inv_y
                dda = np.fmin(ex, ey)  # fmin: a nan (0 * inf) on one axis yields the other
            t = t + np.maximum(self._clear_flat[flat] - safe, dda + eps)
        out[out > max_range] = np.inf
        return out


def _nearest_wall_cells(occupied: NDArray[np.bool_]) -> tuple[NDArray[np.intp], ...] | None:
    """The ``[row, col]`` of the wall cell nearest each cell, as two flat arrays (scipy's
    feature transform), or None on a map without walls."""
    if not occupied.any():
        return None
    _, indices = ndimage.distance_transform_edt(~occupied, return_indices=True)
    return indices[0].ravel(), indices[1].ravel()


def _wrap(angle: float) -> float:
    """Wrap a float angle [rad] to ``(-pi, pi]``."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi) if abs(angle) > math.pi else angle
