"""Message conversions: duck-typed readers (rosbags-like objects) and ROS message writers."""

import math
from types import SimpleNamespace as Msg

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from frontier_tree_explorer.core.grid import LocalGrid
from frontier_tree_explorer.core.scan import ScanData
from frontier_tree_explorer.ros import conversions as cv


def _stamp(sec, nanosec):
    return Msg(sec=sec, nanosec=nanosec)


@given(st.floats(-math.pi + 1e-9, math.pi))
def test_yaw_quaternion_round_trip(yaw):
    x, y, z, w = cv.quaternion_from_yaw(yaw)
    assert x == 0.0 and y == 0.0
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0, rel_tol=1e-12)
    back = cv.yaw_from_quaternion(Msg(x=x, y=y, z=z, w=w))
    assert math.isclose(math.remainder(back - yaw, 2 * math.pi), 0.0, abs_tol=1e-9)


def test_odometry_reader_accepts_a_rosbags_like_object():
    # 90 degrees about z: (0, 0, sin 45, cos 45)
    q = Msg(x=0.0, y=0.0, z=math.sqrt(0.5), w=math.sqrt(0.5))
    msg = Msg(
        header=Msg(stamp=_stamp(12, 500_000_000), frame_id='odom'),
        pose=Msg(pose=Msg(position=Msg(x=1.5, y=-2.0, z=0.0), orientation=q)),
    )
    t, pose = cv.odometry_from_message(msg)
    assert t == pytest.approx(12.5)
    assert pose == pytest.approx([1.5, -2.0, math.pi / 2])


def test_scan_reader_accepts_a_rosbags_like_object():
    msg = Msg(
        header=Msg(stamp=_stamp(3, 250_000_000)),
        angle_min=-1.0, angle_max=1.0, angle_increment=1.0,
        range_min=0.1, range_max=5.0, ranges=np.array([1.0, 2.0, 3.0], dtype=np.float32),
    )
    scan = cv.scan_from_message(msg)
    assert scan.stamp == pytest.approx(3.25)
    assert scan.ranges.tolist() == [1.0, 2.0, 3.0]
    assert scan.angle_min == -1.0 and scan.angle_increment == 1.0


def test_twist_reader_reads_both_kinds():
    twist = Msg(linear=Msg(x=0.3, y=0.0, z=0.0), angular=Msg(x=0.0, y=0.0, z=-0.2))
    assert cv.twist_from_message(twist) == (0.3, -0.2)
    assert cv.twist_from_message(Msg(header=None, twist=twist)) == (0.3, -0.2)


def test_occupancy_values_hand_computed():
    # log-odds 0 -> unknown; ln(3) -> P = 0.75 -> 75; -ln(4) -> P = 0.2 -> 20; 4 -> 98
    lo = np.array([[0.0, math.log(3.0)], [-math.log(4.0), 4.0]], dtype=np.float32)
    grid = LocalGrid(lo, 0.1, np.array([0.0, 0.0]))
    assert cv.occupancy_values(grid).tolist() == [[-1, 75], [20, 98]]


def test_occupancy_values_fallback_without_grid_method():
    lo = np.array([[0.0, math.log(3.0)]], dtype=np.float32)
    plain = Msg(log_odds=lo, occupancy_probability=lambda: 1 / (1 + np.exp(-lo.astype(float))))
    assert cv.occupancy_values(plain).tolist() == [[-1, 75]]


def test_time_message_carries_nanoseconds():
    t = cv.time_message(5.999999999)
    assert (t.sec, t.nanosec) == (5, 999_999_999)
    t = cv.time_message(7.9999999999)  # rounds up to the next second
    assert (t.sec, t.nanosec) == (8, 0)


def test_occupancy_grid_message_layout_and_origin():
    lo = np.zeros((2, 3), dtype=np.float32)
    lo[0, 2] = 4.0  # row 0 (lowest y), col 2 (largest x): occupied
    lo[1, 0] = -4.0  # row 1, col 0: free
    grid = LocalGrid(lo, 0.5, np.array([-1.0, 2.0]))
    msg = cv.occupancy_grid_message(grid, 'map', 10.0)
    assert (msg.info.width, msg.info.height) == (3, 2)
    assert msg.info.resolution == pytest.approx(0.5)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (-1.0, 2.0)
    assert list(msg.data) == [-1, -1, 98, 2, -1, -1]
    assert msg.header.frame_id == 'map' and msg.header.stamp.sec == 10

    # the grid's frame placed at (1, 0, 90 deg) in the map frame: the corner rotates with it
    moved = cv.occupancy_grid_message(grid, 'map', 0.0, origin_pose=[1.0, 0.0, math.pi / 2])
    o = moved.info.origin
    assert (o.position.x, o.position.y) == pytest.approx((1.0 - 2.0, -1.0))
    assert cv.yaw_from_quaternion(o.orientation) == pytest.approx(math.pi / 2)


def test_path_message_headings_point_to_the_next_waypoint():
    msg = cv.path_message([[0, 0], [1, 0], [1, 1]], 'odom', 1.0, goal_heading=math.pi)
    yaws = [cv.yaw_from_quaternion(p.pose.orientation) for p in msg.poses]
    assert yaws == pytest.approx([0.0, math.pi / 2, math.pi])
    assert [p.pose.position.x for p in msg.poses] == [0.0, 1.0, 1.0]
    assert msg.header.frame_id == 'odom'
    assert cv.path_message(np.zeros((0, 2)), 'odom', 0.0).poses == []


def test_pose_stamped_message():
    msg = cv.pose_stamped_message([2.0, 3.0, -1.0], 'odom', 4.5)
    assert (msg.pose.position.x, msg.pose.position.y) == (2.0, 3.0)
    assert cv.yaw_from_quaternion(msg.pose.orientation) == pytest.approx(-1.0)
    assert msg.header.stamp.nanosec == 500_000_000


def test_twist_message_kinds():
    from geometry_msgs.msg import Twist, TwistStamped

    plain = cv.twist_message(0.2, 0.5, stamped=False)
    assert isinstance(plain, Twist) and plain.linear.x == 0.2 and plain.angular.z == 0.5
    stamped = cv.twist_message(0.2, 0.5, stamped=True, frame_id='base_link', stamp=3.0)
    assert isinstance(stamped, TwistStamped)
    assert stamped.header.frame_id == 'base_link' and stamped.twist.angular.z == 0.5
    assert cv.twist_from_message(stamped) == (0.2, 0.5)


def test_laser_scan_message_round_trip():
    scan = ScanData(-0.5, 0.25, 0.05, 8.0, np.array([1.0, math.inf, 2.5, 0.01, 3.0]), 9.75)
    msg = cv.laser_scan_message(scan, 'laser_front')
    assert msg.header.frame_id == 'laser_front'
    assert msg.angle_max == pytest.approx(0.5)
    back = cv.scan_from_message(msg)
    assert back.stamp == pytest.approx(9.75)
    assert back.ranges[1] == math.inf
    assert back.ranges == pytest.approx(scan.ranges)


def test_odometry_message_round_trip():
    msg = cv.odometry_message(
        [1.0, 2.0, 0.5], 0.3, -0.1, frame_id='odom', child_frame_id='base_link', stamp=2.0
    )
    t, pose = cv.odometry_from_message(msg)
    assert t == 2.0 and pose == pytest.approx([1.0, 2.0, 0.5])
    assert msg.child_frame_id == 'base_link'
    assert msg.twist.twist.linear.x == pytest.approx(0.3)
