"""The fake robot publishes both scans and odometry, and moves on cmd_vel (Twist or Stamped)."""

import math

import pytest
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan

from frontier_tree_explorer.core.errors import ConfigError, MapFileError
from frontier_tree_explorer.ros import conversions as cv
from frontier_tree_explorer.ros.fake_robot_node import FakeRobotNode

MAX_SPIN_S = 15.0  # generous bound on wall time to wait for messages (not a timing assertion)


def _spin_until(executor, done, max_s=MAX_SPIN_S):
    import time

    end = time.monotonic() + max_s
    while not done() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    return done()


class _Probe:
    def __init__(self, ctx, stamped):
        self.node = Node('probe', context=ctx)
        self.scans = {'scan_front': [], 'scan_rear': []}
        self.odom = []
        for topic in self.scans:
            self.node.create_subscription(
                LaserScan, topic, self.scans[topic].append, qos_profile_sensor_data
            )
        self.node.create_subscription(Odometry, 'odom', self.odom.append, 10)
        self.cmd = self.node.create_publisher(TwistStamped if stamped else Twist, 'cmd_vel', 10)
        self.stamped = stamped

    def drive(self, v, w):
        self.cmd.publish(cv.twist_message(v, w, stamped=self.stamped, stamp=0.0))


def _robot(ctx, **params):
    overrides = [Parameter('map', value='small_room'), Parameter('real_time_factor', value=4.0)]
    overrides += [Parameter(k.replace('__', '.'), value=v) for k, v in params.items()]
    return FakeRobotNode(context=ctx, parameter_overrides=overrides)


@pytest.mark.parametrize('stamped', [False, True])
def test_fake_robot_publishes_scans_and_odom_and_moves(ctx, stamped):
    robot = _robot(ctx, node__cmd_vel_type='twist_stamped' if stamped else 'twist',
                   publish_clock=True)
    probe = _Probe(ctx, stamped)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(robot)
    ex.add_node(probe.node)
    try:
        assert _spin_until(ex, lambda: all(len(s) >= 2 for s in probe.scans.values())
                           and len(probe.odom) >= 5)
        front = probe.scans['scan_front'][-1]
        assert front.header.frame_id == 'laser_front'
        assert probe.scans['scan_rear'][-1].header.frame_id == 'laser_rear'
        assert len(front.ranges) == robot.config.sim.scanner_beams
        assert front.angle_max - front.angle_min == pytest.approx(math.radians(240.0), rel=1e-6)
        t0, pose0 = cv.odometry_from_message(probe.odom[-1])
        assert pose0[:2] == pytest.approx([0.0, 0.0], abs=1e-6)  # odom starts at the origin

        def moved():
            probe.drive(0.3, 0.0)
            return cv.odometry_from_message(probe.odom[-1])[1][0] > 0.2

        assert _spin_until(ex, moved)
        t1, pose1 = cv.odometry_from_message(probe.odom[-1])
        assert t1 > t0  # stamped with simulated time (/clock published)
        assert abs(pose1[1]) < 0.1 and abs(pose1[2]) < 0.2  # straight ahead, small noise
    finally:
        ex.shutdown()
        probe.node.destroy_node()
        robot.destroy_node()


def test_fake_robot_stops_without_fresh_commands(ctx):
    robot = _robot(ctx)
    probe = _Probe(ctx, stamped=False)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(robot)
    ex.add_node(probe.node)
    try:
        assert _spin_until(ex, lambda: len(probe.odom) >= 2)

        def moving():
            probe.drive(0.3, 0.0)
            return robot.sim.velocity[0] > 0.1

        assert _spin_until(ex, moving)
        # no more commands: after CMD_TIMEOUT of simulated time the robot brakes to a stop
        assert _spin_until(ex, lambda: robot.sim.velocity == (0.0, 0.0))
    finally:
        ex.shutdown()
        probe.node.destroy_node()
        robot.destroy_node()


def test_fake_robot_refuses_bad_parameters(ctx):
    with pytest.raises(ConfigError, match='real_time_factor'):
        _robot(ctx, real_time_factor=-1.0)
    with pytest.raises(ConfigError, match='start_pose'):
        _robot(ctx, start_pose=[1.0, 2.0])
    with pytest.raises(ConfigError, match=r'sim\.scanner_beams'):
        _robot(ctx, sim__scanner_beams=1)
    with pytest.raises(MapFileError):
        FakeRobotNode(context=ctx, parameter_overrides=[Parameter('map', value='no_such_map')])
