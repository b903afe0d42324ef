"""The ``fake_robot`` node: the 2D simulator (``sim.world.Simulator``) behind P3-DX topics.

Subscribes ``cmd_vel`` (``geometry_msgs/Twist`` or ``TwistStamped`` by ``node.cmd_vel_type``);
publishes ``scan_front`` / ``scan_rear`` (``sensor_msgs/LaserScan``, frames ``laser_front`` /
``laser_rear``, at ``sim.scan_rate``, sensor-data QoS), ``odom`` (``nav_msgs/Odometry`` with the
simulator's odometry noise, 50 Hz, frame ``odom``) and ``ground_truth`` (``nav_msgs/Odometry``,
the true pose in the map's ``world`` frame).

Parameters: the core schema's ``robot.*``, ``scan.*`` (mounting poses), ``sim.*`` (scanners,
noise, ``sim.seed``), ``odometry_noise.*`` and ``node.cmd_vel_type``; and its own ``map`` (a
map_server YAML path or a bundled name: ``hall``, ``office``, ``small_room``), ``start_pose``
``[x, y, theta]`` in the map (empty: ``start_index``-th of ``sim.maps.start_poses``),
``real_time_factor`` (simulated seconds per wall second) and ``publish_clock`` (publish
``/clock`` and stamp everything with simulated time, so nodes run with ``use_sim_time`` at any
real-time factor; without it stamps are the wall clock).

The simulator is stepped on a wall timer: each tick advances it by whole ``sim.dt`` steps until
simulated time catches up with ``real_time_factor`` x wall time. A ``cmd_vel`` older than 0.5 s
of simulated time stops the robot.
"""

from __future__ import annotations

import math
import time

import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

from frontier_tree_explorer.core.errors import ConfigError, FrontierTreeError
from frontier_tree_explorer.ros import conversions as cv
from frontier_tree_explorer.ros.lifecycle import spin_node
from frontier_tree_explorer.ros.params import declare_config
from frontier_tree_explorer.sim.maps import load_map, start_poses
from frontier_tree_explorer.sim.world import Simulator

CMD_TIMEOUT = 0.5  # a command older than this (simulated time) stops the robot [s]
ODOM_RATE = 50.0  # [Hz] of simulated time
TICK_PERIOD = 0.02  # wall period of the stepping timer [s]
MAX_STEPS_PER_TICK = 50  # catch-up limit per tick (the simulator falls behind rather than stall)
SECTIONS = ('robot', 'scan', 'sim', 'odometry_noise')


class FakeRobotNode(Node):
    """The simulated P3-DX with two scanners, stepped at a real-time factor."""

    def __init__(self, *, node_name: str = 'fake_robot', **kwargs) -> None:
        """Create the node; ``kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides)."""
        super().__init__(node_name, **kwargs)
        try:
            self.config = declare_config(self, SECTIONS, extra_names=('node.cmd_vel_type',))
        except ConfigError:  # logged by declare_config
            self.destroy_node()
            raise
        try:
            self._declare_own()
        except FrontierTreeError as exc:
            self.get_logger().error(f'refusing to start: {exc}')
            self.destroy_node()
            raise
        self.stamped = self.config.node.cmd_vel_type == 'twist_stamped'
        self._cmd = (0.0, 0.0)
        self._cmd_time = -math.inf  # simulated time of the last command [s]
        self._next_scan = 0.0
        self._next_odom = 0.0
        self._wall0 = time.monotonic()
        self._sim0 = self.sim.time
        self.collisions = 0

        cmd_type = TwistStamped if self.stamped else Twist
        self.create_subscription(cmd_type, 'cmd_vel', self._on_cmd_vel, 10)
        self.pub_front = self.create_publisher(LaserScan, 'scan_front', qos_profile_sensor_data)
        self.pub_rear = self.create_publisher(LaserScan, 'scan_rear', qos_profile_sensor_data)
        self.pub_odom = self.create_publisher(Odometry, 'odom', 10)
        self.pub_truth = self.create_publisher(Odometry, 'ground_truth', 10)
        self.pub_clock = (
            self.create_publisher(Clock, '/clock', QoSProfile(depth=10))
            if self.publish_clock else None
        )
        # a wall timer: this node is the clock, it never follows /clock itself
        self._wall_clock = rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME)
        self.create_timer(TICK_PERIOD, self._tick, clock=self._wall_clock)
        self._publish_sensors(force=True)
        self.get_logger().info(
            f'fake robot on map {self.gt.name!r} at {[round(v, 3) for v in self.start_pose]}, '
            f'real-time factor {self.real_time_factor:g}, '
            f'/clock {"on" if self.publish_clock else "off"}, '
            f'cmd_vel as {"TwistStamped" if self.stamped else "Twist"}'
        )

    # ------------------------------------------------------------------ parameters

    def _declare_own(self) -> None:
        p = self.declare_parameter('map', 'small_room').value
        # a typed parameter without a default: unset means "use start_index"
        start = self.declare_parameter('start_pose', Parameter.Type.DOUBLE_ARRAY).value
        index = self.declare_parameter('start_index', 0).value
        self.real_time_factor = float(self.declare_parameter('real_time_factor', 1.0).value)
        self.publish_clock = bool(self.declare_parameter('publish_clock', False).value)
        self.odom_frame = str(self.declare_parameter('odom_frame', 'odom').value)
        self.base_frame = str(self.declare_parameter('base_frame', 'base_link').value)
        if not (math.isfinite(self.real_time_factor) and self.real_time_factor > 0):
            msg = f"parameter 'real_time_factor' = {self.real_time_factor!r} must be > 0"
            raise ConfigError(msg)
        self.gt = load_map(p)
        start = list(start or [])
        if start:
            if len(start) != 3:
                msg = f"parameter 'start_pose' = {start!r} must be [x m, y m, theta rad] or []"
                raise ConfigError(msg)
            self.start_pose = [float(v) for v in start]
        else:
            radius = self.config.robot.radius
            poses = start_poses(self.gt, k=max(int(index) + 1, 1), robot_radius=radius)
            if not 0 <= int(index) < poses.shape[0]:
                msg = f"parameter 'start_index' = {index!r} must be in [0, {poses.shape[0] - 1}]"
                raise ConfigError(msg)
            self.start_pose = [float(v) for v in poses[int(index)]]
        self.sim = Simulator(self.gt, self.config, self.start_pose, seed=self.config.sim.seed)

    # ------------------------------------------------------------------ callbacks

    def _on_cmd_vel(self, msg) -> None:
        self._cmd = cv.twist_from_message(msg)
        self._cmd_time = self.sim.time

    def _stamp(self):
        """Return the header stamp: simulated time with /clock, else the wall clock."""
        if self.publish_clock:
            return cv.time_message(self.sim.time)
        return self.get_clock().now().to_msg()

    def _tick(self) -> None:
        target = self._sim0 + self.real_time_factor * (time.monotonic() - self._wall0)
        dt = self.config.sim.dt
        steps = 0
        while self.sim.time + 0.5 * dt <= target and steps < MAX_STEPS_PER_TICK:
            v, w = self._cmd
            if self.sim.time - self._cmd_time > CMD_TIMEOUT:
                v = w = 0.0
            if self.sim.step(v, w):
                self.collisions += 1
                self.get_logger().warning(
                    f'collision ({self.collisions} so far)', throttle_duration_sec=2.0
                )
            steps += 1
            self._publish_sensors()
        if steps == MAX_STEPS_PER_TICK:  # cannot keep up: drop the backlog, do not spiral
            self._wall0 = time.monotonic()
            self._sim0 = self.sim.time

    def _publish_sensors(self, force: bool = False) -> None:
        t = self.sim.time
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=cv.time_message(t)))
        eps = 1e-9
        if force or t + eps >= self._next_odom:
            self._next_odom = t + 1.0 / ODOM_RATE
            stamp = self._stamp()
            v, w = self.sim.velocity
            self.pub_odom.publish(cv.odometry_message(
                self.sim.odom_pose, v, w,
                frame_id=self.odom_frame, child_frame_id=self.base_frame, stamp=stamp,
            ))
            self.pub_truth.publish(cv.odometry_message(
                self.sim.true_pose, v, w,
                frame_id='world', child_frame_id=self.base_frame, stamp=stamp,
            ))
        if force or t + eps >= self._next_scan:
            self._next_scan = t + 1.0 / self.config.sim.scan_rate
            stamp = self._stamp()
            front, rear = self.sim.scans(('front', 'rear'))
            for pub, scan, frame in (
                (self.pub_front, front, 'laser_front'), (self.pub_rear, rear, 'laser_rear')
            ):
                msg = cv.laser_scan_message(scan, frame)
                msg.header.stamp = stamp
                pub.publish(msg)


def main(args=None) -> int:
    """Run the fake robot until interrupted (SIGINT or SIGTERM); 2 on a refused parameter."""
    return spin_node(FakeRobotNode, refused=(ConfigError, FrontierTreeError), args=args)


if __name__ == '__main__':
    raise SystemExit(main())
