"""The ``explorer`` node: the ``Explorer`` facade driving a P3-DX (or the fake robot) over ROS 2.

Inputs: ``scan_front`` and ``scan_rear`` (``sensor_msgs/LaserScan``, sensor-data QoS, remappable;
one of them may be absent) and ``odom`` (``nav_msgs/Odometry``).

Outputs:

- ``cmd_vel``: ``geometry_msgs/Twist`` or ``TwistStamped`` (``node.cmd_vel_type``);
- ``goal_pose`` (``geometry_msgs/PoseStamped``, odometry frame) for each target;
- ``planned_path`` (``nav_msgs/Path``, odometry frame);
- ``map`` (``nav_msgs/OccupancyGrid``, transient local): the merged map in the root node's
  frame ``node.frame_id``, after each step;
- ``frontier_tree`` (``visualization_msgs/MarkerArray``, ``node.frame_id``);
- ``exploration_status`` (``std_msgs/String``, transient local) holding JSON with the fields

  - ``state``: ``waiting`` (for sensors) | ``paused`` | ``arriving`` (stopping to observe) |
    ``moving`` | ``blocked`` (collision guard) | ``waiting_goal`` (``node.goals_only``) |
    ``complete`` | ``finished`` (stopped without completing, e.g. ``explore.max_steps``) |
    ``stuck`` (stopped: approach after approach blocked with the robot on one spot; the map is
    saved, and ``start`` resumes once the robot is freed) | ``error``;
  - ``complete`` (bool): exploration is complete (nothing left to visit);
  - ``nodes``, ``active_nodes`` (visited), ``unexplored_nodes``, ``accidental_loop_closings``,
    ``induced_loop_closings``, ``local_maps``, ``unreachable_targets``, ``steps``,
    ``keyframes`` (scans kept for the final map's refinement, ``refine.keyframe_spacing``);
  - ``target_node`` (int or null) and ``reason`` (the strategy's reason of the last decision);
  - ``coverage_estimate``: ``known_free_area_m2`` (area of the merged map's free cells [m^2]) and
    ``known_fraction`` (share of the cells of the merged map's bounding box that are known, free
    or occupied; the box grows with the map, so this is a rough progress figure, not coverage
    against a ground truth);
  - ``stamp`` (node clock [s]).

Services (``std_srvs/Trigger``): ``start``, ``stop`` (pause: the robot stops), ``save_map``
(``map.pgm`` + ``map.yaml`` (map_server), ``tree.json``, ``map.png`` and ``status.json`` into
``node.output_dir``).

At each arrival (the robot stopped at its goal, or at the start) the node merges the latest front
and rear scans into one 360 degree cloud (odometry history for the motion between them), calls
``Explorer.step`` and follows the returned path with ``core.follower.PathFollower`` at 20 Hz, or,
with ``node.goals_only``, publishes ``goal_pose`` and waits until odometry is within
``node.goal_tolerance`` of it. A collision guard stops the robot when the latest scans show a
point in its driving corridor (the path ahead) within ``node.collision_distance`` of its front;
after a few retries the robot observes from where it stands when it is near the goal, or reports
the target unreachable, and the explorer is asked again. A watchdog sends zero velocity when the
odometry or both scans are older than ``node.sensor_timeout``, when paused and on shutdown; one
silent scanner is tolerated with a warning. Stopped (SIGINT, SIGTERM) before the exploration
ended, the node saves the map so far as ``save_map`` does. All times are the node's clock
(``use_sim_time`` works).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.errors import ConfigError, FrontierTreeError, ScanError
from frontier_tree_explorer.core.explorer import Decision, Explorer, Observation
from frontier_tree_explorer.core.follower import PathFollower
from frontier_tree_explorer.core.geometry import inverse, transform_points
from frontier_tree_explorer.core.grid import FREE, LocalGrid
from frontier_tree_explorer.core.scan import (
    PoseInterpolator,
    ScanData,
    merge_scans,
    scan_to_points,
)
from frontier_tree_explorer.ros import conversions as cv
from frontier_tree_explorer.ros.lifecycle import spin_node
from frontier_tree_explorer.ros.markers import tree_marker_array, tree_record, tree_view
from frontier_tree_explorer.ros.params import add_validation_callback, declare_config

SECTIONS = (
    'robot', 'scan', 'grid', 'frontier', 'loop_closing', 'known', 'odometry_noise', 'explore',
    'node',
)
CONTROL_PERIOD = 0.05  # follower and watchdog rate 20 Hz [s]
SETTLE_TIME = 0.3  # at arrival: stopped this long, and scans newer than the stop [s]
STOPPED_SPEED = 0.02  # [m/s]; below this (and STOPPED_TURN_RATE) the robot counts as stopped
STOPPED_TURN_RATE = 0.05  # [rad/s]
BLOCKED_WAIT = 1.0  # the collision guard waits this long before trying again [s]
# the states in which the exploration has ended: the robot holds still; ``start`` is refused
# but for ``stuck``, which it resumes
ENDED_STATES = ('complete', 'finished', 'stuck', 'error')
MAX_BLOCKED_RETRIES = 3  # then the target is reported unreachable
STUCK_TIMEOUT = 20.0  # no 5 cm of progress along the path for this long: unreachable [s]
# a leg ended by the guard (or no progress) this close to the goal counts as an arrival: the
# robot observes the frontier from there, as the explorer's passive arrivals within 1 m [m]
NEAR_GOAL_ARRIVAL = 1.0
GOAL_TIMEOUT = 300.0  # goals_only: a goal not reached within this is unreachable [s]
ZERO_HOLD = 1.0  # zero velocity is repeated this long after a stop (then the node is quiet) [s]
GUARD_RADIUS_FACTOR = 0.75  # the guard's body disc: this times robot.radius (~P3-DX half width)
ODOM_HISTORY = 1000  # odometry poses kept for scan merging
TRAJECTORY_STEP = 0.1  # the travelled path is recorded every this many metres [m]
WARN_PERIOD = 5.0  # throttle of repeated warnings [s]

DRIVING = ('moving', 'blocked')
SCANNERS = ('front', 'rear')


def coverage_estimate(grid: LocalGrid | None, config: ExplorerConfig) -> dict[str, float]:
    """Return the known free area [m^2] and the known share of the merged map's bounding box."""
    if grid is None or grid.log_odds.size == 0:
        return {'known_free_area_m2': 0.0, 'known_fraction': 0.0}
    states = grid.states(config.grid.free_probability, config.grid.occupied_probability)
    known = grid.log_odds != 0.0
    free = (states == FREE) & known
    return {
        'known_free_area_m2': float(free.sum()) * grid.resolution**2,
        'known_fraction': float(known.sum()) / float(known.size),
    }


def _final_state(decision: Decision) -> str:
    """The status ``state`` of a decision that ends the exploration."""
    if decision.complete:
        return 'complete'
    return 'stuck' if decision.reason == 'stuck' else 'finished'


def obstacle_on_path(
    points: np.ndarray,
    pose: np.ndarray,
    path: np.ndarray,
    progress: float,
    length: float,
    half_width: float,
    spacing: float = 0.05,
) -> bool:
    """True if one of ``points`` (N, 2) lies in the driving corridor ahead [m].

    ``points`` are in the robot frame, the robot at ``pose`` (3,) in the path's (odometry)
    frame. The corridor's centre line runs from the robot's position to the path point at arc
    length ``progress`` and on along the ``(K, 2)`` path for ``length`` metres (no farther than
    its end), sampled every ``spacing`` metres; a point counts when it is ahead of the robot
    (x > 0 in the robot frame) and within ``half_width`` of the centre line. Walls the planner
    kept its inflation distance from never count; an unmapped obstacle on the path does.
    """
    ahead = points[points[:, 0] > 0.0]
    if ahead.shape[0] == 0:
        return False
    world = transform_points(pose, ahead)
    pts = np.asarray(path, dtype=float).reshape(-1, 2)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    s0 = min(max(progress, 0.0), cum[-1])
    s = np.append(np.arange(s0, min(s0 + length, cum[-1]), spacing), min(s0 + length, cum[-1]))
    line = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=1)
    gap = float(np.hypot(*(line[0] - pose[:2])))
    f = np.linspace(0.0, 1.0, max(int(gap / spacing) + 1, 2))[:, None]
    connector = pose[:2] + f * (line[0] - pose[:2])
    centre = np.concatenate([connector, line])
    near = world[np.hypot(*(world - pose[:2]).T) < length + gap + half_width]
    if near.shape[0] == 0:
        return False
    d = np.hypot(near[:, None, 0] - centre[None, :, 0], near[:, None, 1] - centre[None, :, 1])
    return bool(np.any(d < half_width))


class ExplorerNode(Node):
    """Exploration with a frontier tree on a differential-drive robot with two scanners."""

    def __init__(
        self, *, node_name: str = 'explorer', explorer_factory=Explorer, **kwargs
    ) -> None:
        """Create the node; ``kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides).

        ``explorer_factory(config)`` builds the explorer (tests may pass a stand-in). Raises
        ``ConfigError`` (after logging it) when a parameter is invalid.
        """
        super().__init__(node_name, **kwargs)
        try:
            self.config = declare_config(self, SECTIONS)
        except ConfigError:
            self.destroy_node()
            raise
        add_validation_callback(self, lambda: self.config, self._on_config_change)
        cfg = self.config
        self.explorer = explorer_factory(cfg)
        self.follower = PathFollower(cfg.robot, cfg.node.goal_tolerance)
        self.stamped = cfg.node.cmd_vel_type == 'twist_stamped'
        self.mounts = {'front': cfg.scan.front_mount, 'rear': cfg.scan.rear_mount}

        self.state = 'waiting'
        self.paused = not cfg.node.autostart
        self.decision: Decision | None = None
        self.last_grid: LocalGrid | None = None
        self.odom_frame = 'odom'
        self._odometry = PoseInterpolator(max_length=ODOM_HISTORY)
        self._pose: np.ndarray | None = None  # latest odometry pose (3,)
        self._odom_rx: float | None = None  # node-clock time of the last odometry [s]
        self._scans: dict[str, ScanData | None] = dict.fromkeys(SCANNERS)
        self._scan_rx: dict[str, float | None] = dict.fromkeys(SCANNERS)
        self._stop_since: float | None = None  # when the robot was commanded to stop [s]
        self._zero_until = -math.inf
        self._last_tick: float | None = None
        self._blocked_since = 0.0
        self._retries = 0
        self._best_progress = -math.inf
        self._progress_time = 0.0
        self._goal_sent_at = 0.0
        self._trajectory: list[np.ndarray] = []  # odometry-frame positions (2,)
        self._keyframe_from: np.ndarray | None = None  # odometry pose of the last kept scan
        self._path: np.ndarray | None = None  # (K, 2) the path being followed (odometry frame)
        self._saved_final = False

        self.create_subscription(
            LaserScan, 'scan_front', lambda m: self._on_scan('front', m), qos_profile_sensor_data
        )
        self.create_subscription(
            LaserScan, 'scan_rear', lambda m: self._on_scan('rear', m), qos_profile_sensor_data
        )
        self.create_subscription(Odometry, 'odom', self._on_odom, qos_profile_sensor_data)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.pub_cmd = self.create_publisher(
            TwistStamped if self.stamped else Twist, 'cmd_vel', 10
        )
        self.pub_goal = self.create_publisher(PoseStamped, 'goal_pose', 10)
        self.pub_map = self.create_publisher(OccupancyGrid, 'map', latched)
        self.pub_tree = self.create_publisher(MarkerArray, 'frontier_tree', latched)
        self.pub_path = self.create_publisher(PathMsg, 'planned_path', latched)
        self.pub_status = self.create_publisher(String, 'exploration_status', latched)
        self.create_service(Trigger, 'start', self._srv_start)
        self.create_service(Trigger, 'stop', self._srv_stop)
        self.create_service(Trigger, 'save_map', self._srv_save_map)
        self.create_timer(CONTROL_PERIOD, self._tick)
        self.create_timer(cfg.node.status_period, self._report)
        self.get_logger().info(
            f'explorer ready: strategy {cfg.explore.strategy}, cmd_vel as '
            f'{"TwistStamped" if self.stamped else "Twist"}, '
            f'{"goals only" if cfg.node.goals_only else "driving"}, '
            f'{"running" if not self.paused else "paused (call start)"}'
        )
        self.publish_status()

    # ------------------------------------------------------------------ time and parameters

    def now(self) -> float:
        """Return the node clock's time [s] (simulated time with ``use_sim_time``)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_config_change(self, new: ExplorerConfig) -> None:
        """Take runtime changes of the node's own settings (the explorer keeps its config)."""
        self.config = new
        self.follower.goal_tolerance = new.node.goal_tolerance
        self.follower.robot = new.robot

    # ------------------------------------------------------------------ inputs

    def _on_scan(self, which: str, msg: Any) -> None:
        try:
            scan = cv.scan_from_message(msg)
            scan.validate()
        except ScanError as exc:
            self.get_logger().warning(
                f'scan_{which} ignored: {exc}', throttle_duration_sec=WARN_PERIOD
            )
            return
        self._scans[which] = scan
        self._scan_rx[which] = self.now()

    def _on_odom(self, msg: Any) -> None:
        stamp, pose = cv.odometry_from_message(msg)
        if msg.header.frame_id:
            self.odom_frame = msg.header.frame_id
        n = len(self._odometry)
        if n and stamp < self._odometry.stamps[n - 1]:
            return  # out of order (or a clock jump back): keep the history increasing
        self._odometry.append(stamp, pose)
        self._pose = pose
        self._odom_rx = self.now()
        if not self._trajectory or np.hypot(*(pose[:2] - self._trajectory[-1])) > TRAJECTORY_STEP:
            self._trajectory.append(pose[:2].copy())

    def _fresh_scanners(self, now: float) -> list[str]:
        timeout = self.config.node.sensor_timeout
        return [
            k for k in SCANNERS
            if self._scan_rx[k] is not None and now - self._scan_rx[k] <= timeout
        ]

    def _odom_fresh(self, now: float) -> bool:
        return self._odom_rx is not None and now - self._odom_rx <= self.config.node.sensor_timeout

    # ------------------------------------------------------------------ commands

    def send_velocity(self, v: float, w: float) -> None:
        """Publish one velocity command [m/s], [rad/s] of the configured type."""
        self.pub_cmd.publish(cv.twist_message(
            v, w, stamped=self.stamped, frame_id='base_link', stamp=self.get_clock().now().to_msg()
        ))

    def stop_robot(self) -> None:
        """Command zero now and keep repeating it for ``ZERO_HOLD`` seconds."""
        now = self.now()
        if self._stop_since is None:
            self._stop_since = now
        self._zero_until = now + ZERO_HOLD
        self.follower.reset_velocity()
        self.send_velocity(0.0, 0.0)

    def _set_state(self, state: str) -> None:
        if state != self.state:
            self.get_logger().debug(f'state {self.state} -> {state}')
            self.state = state
            self.publish_status()

    # ------------------------------------------------------------------ the control loop

    def _tick(self) -> None:
        now = self.now()
        dt = CONTROL_PERIOD if self._last_tick is None else now - self._last_tick
        self._last_tick = now
        if dt <= 0.0:
            return  # the clock did not advance (simulated time paused)
        dt = min(dt, 4 * CONTROL_PERIOD)
        fresh = self._fresh_scanners(now)
        odom_ok = self._odom_fresh(now)
        if self.state in ENDED_STATES:
            self._hold_zero(now)
            return
        if self.paused:
            if self.state != 'paused':
                self._resume_state = self.state
                self.stop_robot()
                self._set_state('paused')
            self._hold_zero(now)
            return
        if not odom_ok or not fresh:
            if self.state != 'waiting':
                what = 'odometry' if not odom_ok else 'both scans'
                self.get_logger().warning(
                    f'{what} older than {self.config.node.sensor_timeout:g} s: stopping',
                    throttle_duration_sec=WARN_PERIOD,
                )
            self.stop_robot()  # the watchdog: zero on every tick while stale
            return
        if len(fresh) == 1:
            silent = 'rear' if fresh == ['front'] else 'front'
            self.get_logger().warning(
                f'scan_{silent} silent: going on with scan_{fresh[0]} only',
                throttle_duration_sec=WARN_PERIOD,
            )
        if self.state == 'waiting':
            self._set_state('arriving')
            self.stop_robot()
        if self.state == 'arriving':
            self._hold_zero(now)
            if self._arrived(now, fresh):
                self._decide(fresh)
        elif self.state == 'moving':
            self._drive(now, dt, fresh)
        elif self.state == 'blocked':
            self._hold_zero(now, always=True)
            if now - self._blocked_since >= BLOCKED_WAIT:
                self._stop_since = None
                self._set_state('moving')
        elif self.state == 'waiting_goal':
            self._wait_goal(now)

    def _hold_zero(self, now: float, always: bool = False) -> None:
        if always or now <= self._zero_until:
            self.send_velocity(0.0, 0.0)

    def _arrived(self, now: float, fresh: list[str]) -> bool:
        """True when the robot has been stopped a while and the scans are newer than the stop."""
        if self._stop_since is None:
            self.stop_robot()
            return False
        if now - self._stop_since < SETTLE_TIME or self._pose is None:
            return False
        n = len(self._odometry)
        if n >= 2:
            t1 = self._odometry.stamps[n - 1]
            a, b = self._odometry.at(t1 - SETTLE_TIME), self._odometry.at(t1)
            speed = np.hypot(*(b[:2] - a[:2])) / SETTLE_TIME
            turn = abs(math.remainder(b[2] - a[2], 2 * math.pi)) / SETTLE_TIME
            if speed > STOPPED_SPEED or turn > STOPPED_TURN_RATE:
                return False
        return all(self._scan_rx[k] >= self._stop_since + SETTLE_TIME for k in fresh)

    def observation(self, fresh: list[str]) -> Observation:
        """Merge the latest fresh scans into one cloud at the newest odometry."""
        n = len(self._odometry)
        ref = float(self._odometry.stamps[n - 1])
        scans = [self._scans[k] for k in fresh]
        mounts = [self.mounts[k] for k in fresh]
        merged = merge_scans(
            scans, mounts, self._odometry, ref, max_range=self.config.scan.max_range
        )
        return Observation(
            merged.points, merged.free_endpoints, self._odometry.at(ref), stamp=ref
        )

    def _decide(self, fresh: list[str]) -> None:
        try:
            obs = self.observation(fresh)
            decision = self.explorer.step(obs)
        except FrontierTreeError as exc:
            self.get_logger().error(f'exploration step failed: {exc}')
            self.stop_robot()
            self._set_state('error')
            return
        self.decision = decision
        self._keyframe_from = np.asarray(obs.odom_pose, dtype=float).copy()
        self._publish_results()
        stats = self.explorer.stats()
        self.get_logger().info(
            f'step {stats.get("steps", "?")}: target {decision.target_node} '
            f'({decision.reason}), path {decision.path_length_m:.2f} m, '
            f'{decision.decision_time_ms:.0f} ms'
        )
        if decision.complete or decision.target_node is None:
            self.stop_robot()
            self._set_state(_final_state(decision))
            if self.state == 'stuck':
                self.get_logger().error(
                    'the robot is stuck: approach after approach was blocked with it on one '
                    f'spot; {self._progress_text()}. Free it and call the start service to go on.'
                )
            else:
                self.get_logger().info(
                    f'exploration {"complete" if decision.complete else "stopped"}: '
                    f'{decision.reason}; {self._progress_text()}'
                )
            self._save_final()
            return
        path = np.asarray(decision.path, dtype=float).reshape(-1, 2)
        goal = decision.goal_pose if decision.goal_pose is not None else None
        if goal is None:
            last = path[-1] if path.shape[0] else self._pose[:2]
            goal = np.array([last[0], last[1], self._pose[2]])
        self.goal = np.asarray(goal, dtype=float)
        now = self.now()
        self.pub_goal.publish(cv.pose_stamped_message(self.goal, self.odom_frame, now))
        self.pub_path.publish(cv.path_message(path, self.odom_frame, now, float(self.goal[2])))
        self._retries = 0
        self._stop_since = None
        if self.config.node.goals_only or path.shape[0] == 0:
            self._goal_sent_at = now
            self._set_state('waiting_goal')
            return
        self.follower.set_path(path)
        self._path = path
        self._best_progress, self._progress_time = -math.inf, now
        self._set_state('moving')

    def _drive(self, now: float, dt: float, fresh: list[str]) -> None:
        v, w, done = self.follower.command(self._pose, dt)
        if done:
            self.stop_robot()
            self._set_state('arriving')
            return
        if v > 0.0 and self.obstacle_ahead(fresh):
            self._retries += 1
            self.stop_robot()
            if self._retries > MAX_BLOCKED_RETRIES:
                self._end_leg(f'blocked {self._retries - 1} times')
                return
            self.get_logger().info(
                f'obstacle within {self.config.node.collision_distance:g} m ahead: stop '
                f'(retry {self._retries}/{MAX_BLOCKED_RETRIES})'
            )
            self._blocked_since = now
            self._set_state('blocked')
            return
        if self.follower.progress > self._best_progress + 0.05:
            self._best_progress, self._progress_time = self.follower.progress, now
        elif now - self._progress_time > STUCK_TIMEOUT:
            self.stop_robot()
            self._end_leg(f'no progress for {STUCK_TIMEOUT:g} s')
            return
        self._stop_since = None
        self.send_velocity(v, w)
        self._keep_keyframe(fresh)

    def _keep_keyframe(self, fresh: list[str]) -> None:
        """Every ``refine.keyframe_spacing`` of driving, hand the explorer a scan for the final
        map."""
        if self._keyframe_from is None or self._pose is None:
            return
        if (np.hypot(*(self._pose[:2] - self._keyframe_from[:2]))
                < self.config.refine.keyframe_spacing):
            return
        self._keyframe_from = self._pose.copy()
        try:
            self.explorer.add_keyframe(self.observation(fresh))
        except FrontierTreeError as exc:
            self.get_logger().warning(f'scan not kept for the final map: {exc}',
                                      throttle_duration_sec=WARN_PERIOD)

    def _end_leg(self, why: str) -> None:
        """Give up following the path: an arrival if near the goal, else the target failed.

        Within ``NEAR_GOAL_ARRIVAL`` of the goal the robot observes from where it stands (the
        explorer registers the node at the robot's actual pose, as after a normal arrival);
        farther away the target is reported unreachable first. Either way the explorer is asked
        again at the next arrival.
        """
        target = self.decision.target_node if self.decision is not None else None
        gap = float(np.hypot(*(self._pose[:2] - self.goal[:2])))
        if gap <= NEAR_GOAL_ARRIVAL:
            self.get_logger().info(
                f'target {target} {why}, {gap:.2f} m short of it: observing from here'
            )
        else:
            self.get_logger().warning(
                f'target {target} {why}, {gap:.2f} m from it: reported unreachable'
            )
            self.explorer.report_unreachable()
        self._set_state('arriving')

    def obstacle_ahead(self, fresh: list[str]) -> bool:
        """True if a point of the latest scans lies in the corridor of the path ahead.

        See ``obstacle_on_path``: the corridor follows the path from the robot to
        ``robot.radius + node.collision_distance`` ahead of its centre (its front plus the
        collision distance), ``GUARD_RADIUS_FACTOR * robot.radius`` wide on either side.
        """
        pts = []
        for k in fresh:
            try:
                hits = scan_to_points(self._scans[k], max_range=self.config.scan.max_range).points
            except ScanError:
                continue
            pts.append(transform_points(self.mounts[k], hits))
        if not pts or self._path is None:
            return False
        r = self.config.robot.radius
        half = GUARD_RADIUS_FACTOR * r
        # the centre line stops short by the half width: the corridor's far end is then
        # robot.radius + node.collision_distance ahead of the robot's centre
        length = max(r + self.config.node.collision_distance - half, 0.0)
        return obstacle_on_path(
            np.concatenate(pts), self._pose, self._path, self.follower.progress, length, half
        )

    def _wait_goal(self, now: float) -> None:
        if np.hypot(*(self._pose[:2] - self.goal[:2])) <= self.config.node.goal_tolerance:
            self._set_state('arriving')
            self.stop_robot()
        elif now - self._goal_sent_at > GOAL_TIMEOUT:
            self.get_logger().warning(
                f'goal not reached within {GOAL_TIMEOUT:g} s: reported unreachable'
            )
            self.explorer.report_unreachable()
            self._set_state('arriving')

    # ------------------------------------------------------------------ outputs

    def _publish_results(self) -> None:
        try:
            self.last_grid = self.explorer.global_map()
        except (FrontierTreeError, ValueError) as exc:
            self.get_logger().warning(f'no merged map yet: {exc}')
            self.last_grid = None
        now = self.now()
        frame = self.config.node.frame_id
        if self.last_grid is not None:
            self.pub_map.publish(cv.occupancy_grid_message(self.last_grid, frame, now))
        target = None if self.decision is None else self.decision.target_node
        view = tree_view(self.explorer.tree, self.explorer.node_poses())
        self.pub_tree.publish(tree_marker_array(view, frame, now, target))
        self.publish_status()

    def status(self) -> dict[str, Any]:
        """Return the ``exploration_status`` fields (see the module docstring)."""
        stats = dict(self.explorer.stats())
        d = self.decision
        out: dict[str, Any] = {
            'state': self.state,
            'complete': self.state == 'complete',
            'nodes': int(stats.get('nodes', 0)),
            'active_nodes': int(stats.get('active_nodes', 0)),
            'unexplored_nodes': int(stats.get('unexplored_nodes', 0)),
            'accidental_loop_closings': int(stats.get('accidental_loop_closings', 0)),
            'induced_loop_closings': int(stats.get('induced_loop_closings', 0)),
            'local_maps': int(stats.get('local_maps', 0)),
            'unreachable_targets': int(stats.get('unreachable_targets', 0)),
            'steps': int(stats.get('steps', 0)),
            'keyframes': int(stats.get('keyframes', 0)),
            'target_node': None if d is None else d.target_node,
            'reason': None if d is None else d.reason,
            'coverage_estimate': coverage_estimate(self.last_grid, self.config),
            'stamp': self.now(),
        }
        return out

    def publish_status(self) -> None:
        """Publish ``exploration_status`` (latched JSON)."""
        self.pub_status.publish(String(data=json.dumps(self.status())))

    def _progress_text(self) -> str:
        s = self.status()
        c = s['coverage_estimate']
        return (
            f'state {s["state"]}, nodes {s["nodes"]} ({s["active_nodes"]} visited), '
            f'loop closings {s["accidental_loop_closings"]} accidental / '
            f'{s["induced_loop_closings"]} induced, local maps {s["local_maps"]}, '
            f'known free {c["known_free_area_m2"]:.1f} m^2 '
            f'({100 * c["known_fraction"]:.0f}% of the map box known)'
        )

    def _report(self) -> None:
        self.get_logger().info(self._progress_text())
        self.publish_status()

    def trajectory_in_map(self) -> np.ndarray:
        """Return the travelled ``(K, 2)`` path in the map frame [m] (by ``map_to_odom``)."""
        if not self._trajectory:
            return np.zeros((0, 2))
        odom_in_map = inverse(self.explorer.map_to_odom())
        return transform_points(odom_in_map, np.array(self._trajectory))

    def save_outputs(self, out_dir: str | Path | None = None) -> Path:
        """Write map.pgm/map.yaml, tree.json, map.png and status.json; return the folder."""
        out = Path(out_dir or self.config.node.output_dir).expanduser().resolve()
        out.mkdir(parents=True, exist_ok=True)
        self.explorer.finish_map()
        grid = self.explorer.global_map()
        # the file says free / occupied where the explorer itself does (its thresholds)
        grid.save_map_server(
            out / 'map',
            free_thresh=self.config.grid.free_probability,
            occupied_thresh=self.config.grid.occupied_probability,
        )
        poses = self.explorer.node_poses()
        record = tree_record(self.explorer.tree, poses)
        record['map_to_odom'] = [float(v) for v in self.explorer.map_to_odom()]
        (out / 'tree.json').write_text(json.dumps(record, indent=1))
        (out / 'status.json').write_text(json.dumps(self.status(), indent=1))
        from frontier_tree_explorer.tools.plots import render_run

        render_run(
            out / 'map.png', grid, self.explorer.tree, poses, self.trajectory_in_map(),
            title=f'frontier tree exploration ({self.config.explore.strategy})',
        )
        return out

    def _save_final(self) -> None:
        if self._saved_final:
            return
        self._saved_final = True
        try:
            out = self.save_outputs()
            self.get_logger().info(f'map, tree and picture saved to {out}')
        except (OSError, FrontierTreeError, ValueError) as exc:
            self.get_logger().error(f'saving the map failed: {exc}')

    # ------------------------------------------------------------------ services

    def _srv_start(self, request, response):
        if self.state == 'stuck':
            # someone freed the robot: observe from where it stands and go on with the same tree
            self.paused = False
            self._saved_final = False
            self._stop_since = None
            self._set_state('arriving')
            self.get_logger().info('resuming after stuck: observing from where the robot stands')
            response.success = True
            response.message = 'resuming: observing from where the robot stands'
            return response
        if self.state in ENDED_STATES:
            response.success = False
            response.message = f'exploration is {self.state}'
            return response
        self.paused = False
        if self.state == 'paused':
            resume = getattr(self, '_resume_state', 'waiting')
            self._stop_since = None
            self._set_state('arriving' if resume in ('arriving', 'waiting') else resume)
        response.success = True
        response.message = f'running ({self.state})'
        return response

    def _srv_stop(self, request, response):
        self.paused = True
        if self.state not in (*ENDED_STATES, 'paused'):
            self._resume_state = self.state
            self.stop_robot()
            self._set_state('paused')
        response.success = True
        response.message = 'paused: the robot is stopped'
        return response

    def _srv_save_map(self, request, response):
        try:
            out = self.save_outputs()
        except (OSError, FrontierTreeError, ValueError) as exc:
            response.success = False
            response.message = f'save_map failed: {exc}'
            return response
        response.success = True
        response.message = str(out)
        return response

    def shutdown_stop(self) -> None:
        """On shutdown (SIGINT, SIGTERM), while the context is still valid: send zero velocity,
        then save the map so far (``save_on_exit``) and stop the explorer's processes."""
        if self.context.ok():
            self.send_velocity(0.0, 0.0)
        self.save_on_exit()
        self.explorer.close()

    def save_on_exit(self) -> None:
        """Save the outputs of an exploration that has begun but not ended into
        ``node.output_dir``, as ``save_map`` does (``status.json`` then says it is not
        complete): stopping the node mid-run keeps the map it made. A second interrupt while
        it saves (the refinement of a large map takes seconds) skips the save, logged."""
        if self._saved_final or not self.explorer.stats().get('steps', 0):
            return
        self.get_logger().info(
            f'stopped in state {self.state!r} before the exploration ended: saving the map so '
            'far (interrupt again to skip)'
        )
        try:
            self._save_final()
        except KeyboardInterrupt:
            self.get_logger().warning('interrupted again: the map so far was not saved')


def main(args=None) -> int:
    """Run the explorer node until interrupted; exit code 2 when a parameter is refused."""
    return spin_node(
        ExplorerNode, refused=(ConfigError,), on_stop=ExplorerNode.shutdown_stop, args=args
    )


if __name__ == '__main__':
    raise SystemExit(main())
