"""A pure-pursuit path follower for a differential-drive robot (no ROS).

Used by the simulator (``sim.world.Simulator.follow_path``) and by the ROS explorer node. Given a
path of ``(K, 2)`` waypoints [m] and the robot's pose in the same frame, ``command`` returns
``(v [m/s], w [rad/s], done)``:

- the carrot (the point pure pursuit steers to) moves forward along the path only: while it is
  ``lookahead`` metres or more from the robot it stays; once the robot is nearer, it advances to
  the first later path point that is ``lookahead`` away (the last waypoint when none is). A
  monotone carrot cannot flicker between legs of a path that bends sharply or doubles back (an
  arc-length carrot or a nearest-point tracker does: both were tried), so the robot always
  reaches the end of any polyline; ``progress`` is the arc length of the path point nearest the
  robot, searched between the previous one and the carrot (never decreasing);
- heading error to the carrot above ``rotate_threshold``: rotate in place until it falls below
  ``rotate_exit`` (hysteresis), so a path that starts behind the robot is begun by turning;
- otherwise pure pursuit: curvature ``kappa = 2 sin(alpha) / L_d`` with ``w = v kappa``, the
  speed capped by ``max_angular_speed / |kappa|`` and slowed near the goal so that the robot can
  stop there within its deceleration;
- the default lookahead of 0.25 m keeps the corner cut of a 90 degree turn near 0.055 m (0.10 m
  at 0.35 m, 0.11 m at 0.5 m; measured at 0.4 m/s), inside the planner's inflation margin
  (``robot.inflation_margin`` 0.08 m);
- every command is ramped from the previous one within the acceleration limits;
- within ``goal_tolerance`` of the last waypoint, with the carrot there too, it brakes (ramped)
  and reports ``done`` once the command has reached zero inside the tolerance (a robot that
  brakes out of it turns back).

The inner loop uses ``math`` on floats, not numpy: the simulator calls it thousands of times per
path, where numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from frontier_tree_explorer.core.config import RobotConfig
from frontier_tree_explorer.core.errors import PlanningError

MIN_SPEED = 0.05  # the slowest forward speed commanded while tracking [m/s]
GOAL_SPEED_GAIN = 1.0  # near the goal v <= gain * distance [1/s]
ROTATE_GAIN = 2.0  # rotation in place: w = gain * heading error [1/s]


class PathFollower:
    """Pure pursuit with rotate-in-place, goal slow-down and acceleration ramps."""

    def __init__(
        self,
        robot: RobotConfig,
        goal_tolerance: float = 0.15,
        *,
        lookahead: float = 0.25,
        rotate_threshold: float = math.radians(45.0),
        rotate_exit: float = math.radians(15.0),
    ) -> None:
        if not goal_tolerance > 0:
            msg = f'goal_tolerance must be > 0 [m], got {goal_tolerance!r}'
            raise PlanningError(msg)
        if not lookahead > 0:
            msg = f'lookahead must be > 0 [m], got {lookahead!r}'
            raise PlanningError(msg)
        self.robot = robot
        self.goal_tolerance = float(goal_tolerance)
        self.lookahead = float(lookahead)
        self.rotate_threshold = float(rotate_threshold)
        self.rotate_exit = float(min(rotate_exit, rotate_threshold))
        self._xs: list[float] = []
        self._ys: list[float] = []
        self._cum: list[float] = [0.0]  # arc length at each waypoint [m]
        self._seg = 0  # index of the segment holding the carrot
        self._carrot_s = 0.0  # arc length of the carrot along the path [m]
        self._near_seg = 0  # index of the segment holding the nearest point
        self._v = 0.0  # last commanded linear speed [m/s]
        self._w = 0.0  # last commanded angular speed [rad/s]
        self._progress = 0.0  # arc length of the path point nearest the robot [m]
        self._rotating = False
        self._arrived = False
        self._done = True

    # ------------------------------------------------------------------------------------------
    def set_path(self, points: ArrayLike, *, keep_velocity: bool = True) -> None:
        """Follow ``(K, 2)`` waypoints [m] from the first; repeated points are dropped.

        ``keep_velocity`` ramps the first commands from the last ones (the robot may still move).
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if pts.shape[0] == 0:
            msg = 'path must hold at least one waypoint'
            raise PlanningError(msg)
        if not np.all(np.isfinite(pts)):
            msg = 'path waypoints must be finite'
            raise PlanningError(msg)
        keep = np.ones(pts.shape[0], dtype=bool)
        keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-9
        pts = pts[keep]
        self._xs = pts[:, 0].tolist()
        self._ys = pts[:, 1].tolist()
        seg = np.hypot(*np.diff(pts, axis=0).T) if pts.shape[0] > 1 else np.zeros(0)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)]).tolist()
        self._seg = self._near_seg = 0
        self._carrot_s = self._progress = 0.0
        self._rotating = False
        self._arrived = False
        self._done = False
        if not keep_velocity:
            self._v = self._w = 0.0

    @property
    def path_length(self) -> float:
        """Length of the current path [m]."""
        return self._cum[-1]

    @property
    def goal(self) -> tuple[float, float]:
        """The last waypoint [m]."""
        return self._xs[-1], self._ys[-1]

    @property
    def progress(self) -> float:
        """Arc length [m] of the path point nearest the robot (never decreases along one path).

        Searched between the previous one and the carrot, so it cannot run ahead of the carrot
        or jump to a later leg that passes nearby.
        """
        return self._progress

    @property
    def last_command(self) -> tuple[float, float]:
        """The last ``(v [m/s], w [rad/s])`` returned."""
        return self._v, self._w

    def set_last_command(self, v: float, w: float) -> None:
        """Ramp the next commands from ``(v [m/s], w [rad/s])``, e.g. the robot's actual motion."""
        self._v, self._w = float(v), float(w)

    def reset_velocity(self) -> None:
        """Forget the last command (after the robot was stopped externally, e.g. by a bump)."""
        self._v = self._w = 0.0

    # ------------------------------------------------------------------------------------------
    def command(self, pose: ArrayLike, dt: float) -> tuple[float, float, bool]:
        """Return ``(v [m/s], w [rad/s], done)`` for the robot at ``pose`` (3,), ``dt`` [s] on."""
        p = np.asarray(pose, dtype=float).reshape(3)
        return self.command_xyt(float(p[0]), float(p[1]), float(p[2]), float(dt))

    def command_xyt(
        self, x: float, y: float, theta: float, dt: float
    ) -> tuple[float, float, bool]:
        """Return ``command`` for a pose given as floats ``x [m], y [m], theta [rad]``."""
        if self._done or not self._xs:
            self._v = self._w = 0.0
            return 0.0, 0.0, True
        r = self.robot
        gx, gy = self._xs[-1], self._ys[-1]
        d_goal = math.hypot(gx - x, gy - y)
        tx, ty = self._advance_carrot(x, y)
        self._progress = self._nearest(x, y)
        # arrived: near the end with the carrot there too (a path passing near its own end
        # earlier does not count); braking out of the tolerance again resumes the approach
        self._arrived = d_goal < self.goal_tolerance and self._carrot_s >= self._cum[-1]
        if self._arrived:
            v, w = self._ramp(0.0, 0.0, dt)
            if v == 0.0 and w == 0.0:
                self._done = True
            return v, w, self._done
        dx, dy = tx - x, ty - y
        c, s = math.cos(theta), math.sin(theta)
        lx, ly = c * dx + s * dy, -s * dx + c * dy  # carrot in the robot frame
        alpha = math.atan2(ly, lx)
        if abs(alpha) > self.rotate_threshold:
            self._rotating = True
        elif abs(alpha) < self.rotate_exit:
            self._rotating = False
        if self._rotating:
            # rotate in place; slow enough to stop at zero heading error (w^2 <= 2 a |alpha|)
            w_des = min(
                r.max_angular_speed,
                ROTATE_GAIN * abs(alpha),
                math.sqrt(2.0 * r.max_angular_accel * abs(alpha)),
            )
            v, w = self._ramp(0.0, math.copysign(w_des, alpha), dt)
            return v, w, False
        ld = max(math.hypot(lx, ly), 1e-6)
        kappa = 2.0 * math.sin(alpha) / ld  # pure pursuit curvature [1/m]
        v_des = r.max_linear_speed
        if abs(kappa) > 1e-9:
            v_des = min(v_des, r.max_angular_speed / abs(kappa))
        # stop at the goal: v^2 <= 2 a (d - tol / 2) and v <= gain d
        remaining = max(math.hypot(lx, ly) + self._cum[-1] - self._carrot_s, d_goal)
        brake = math.sqrt(2.0 * r.max_linear_accel * max(remaining - 0.5 * self.goal_tolerance, 0))
        v_des = max(min(v_des, brake, GOAL_SPEED_GAIN * remaining), MIN_SPEED)
        v = _clamp(v_des, self._v - r.max_linear_accel * dt, self._v + r.max_linear_accel * dt)
        v, w = self._ramp(v, v * kappa, dt)
        return v, w, False

    # ------------------------------------------------------------------------------------------
    def _ramp(self, v_des: float, w_des: float, dt: float) -> tuple[float, float]:
        """Limit speeds and accelerations, remember and return the command."""
        r = self.robot
        v_des = _clamp(v_des, -r.max_linear_speed, r.max_linear_speed)
        w_des = _clamp(w_des, -r.max_angular_speed, r.max_angular_speed)
        dv, dw = r.max_linear_accel * dt, r.max_angular_accel * dt
        self._v = _clamp(v_des, self._v - dv, self._v + dv)
        self._w = _clamp(w_des, self._w - dw, self._w + dw)
        return self._v, self._w

    def _advance_carrot(self, x: float, y: float) -> tuple[float, float]:
        """Move the carrot forward if the robot at ``(x, y)`` is within the lookahead of it.

        The new carrot is the first path point after the old one at ``lookahead`` or more from
        the robot (found by intersecting each segment with the lookahead circle), or the last
        waypoint. Return the carrot [m]; its arc length is ``self._carrot_s``.
        """
        xs, ys, cum = self._xs, self._ys, self._cum
        n_seg = len(xs) - 1
        ll = self.lookahead * self.lookahead
        i, s = self._seg, self._carrot_s
        while i < n_seg:
            ax, ay = xs[i], ys[i]
            ex, ey = xs[i + 1] - ax, ys[i + 1] - ay
            length = cum[i + 1] - cum[i]
            u0 = min(1.0, max(0.0, (s - cum[i]) / length))
            fx, fy = ax + u0 * ex - x, ay + u0 * ey - y
            c = fx * fx + fy * fy - ll
            if c >= 0.0:  # (still) at least a lookahead away: the carrot
                self._seg, self._carrot_s = i, cum[i] + u0 * length
                return ax + u0 * ex, ay + u0 * ey
            # inside the circle: leave it where |f + t e|^2 = L^2, t >= 0 (the larger root)
            a = length * length
            b = 2.0 * (fx * ex + fy * ey)
            t = (-b + math.sqrt(max(b * b - 4.0 * a * c, 0.0))) / (2.0 * a)
            if u0 + t <= 1.0:
                u = u0 + t
                self._seg, self._carrot_s = i, cum[i] + u * length
                return ax + u * ex, ay + u * ey
            i += 1
            s = cum[i]
        self._seg, self._carrot_s = max(n_seg - 1, 0), cum[-1]
        return xs[-1], ys[-1]

    def _nearest(self, x: float, y: float) -> float:
        """Return the arc length [m] of the path point nearest ``(x, y)`` in [progress, carrot]."""
        xs, ys, cum = self._xs, self._ys, self._cum
        s_lo, s_hi = self._progress, max(self._carrot_s, self._progress)
        i = self._near_seg
        n_seg = len(xs) - 1
        best_d2, best_s, best_i = math.inf, s_lo, i
        while i < n_seg and cum[i] <= s_hi:
            length = cum[i + 1] - cum[i]
            u_lo = max(0.0, (s_lo - cum[i]) / length)
            u_hi = min(1.0, (s_hi - cum[i]) / length)
            if u_lo <= u_hi:
                ax, ay = xs[i], ys[i]
                ex, ey = xs[i + 1] - ax, ys[i + 1] - ay
                u = ((x - ax) * ex + (y - ay) * ey) / (length * length)
                u = u_lo if u < u_lo else u_hi if u > u_hi else u
                px, py = ax + u * ex - x, ay + u * ey - y
                d2 = px * px + py * py
                if d2 < best_d2:
                    best_d2, best_s, best_i = d2, cum[i] + u * length, i
            i += 1
        self._near_seg = best_i
        return best_s


def _clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value
