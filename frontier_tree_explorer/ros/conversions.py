"""Messages to core types and back; the readers are duck-typed and need no ROS install.

Readers (``scan_from_message``, ``odometry_from_message``, ``stamp_seconds``,
``yaw_from_quaternion``) accept rclpy messages and the dataclasses ``rosbags`` deserialises alike,
since their field names match; the bag replay uses them without ROS. Writers
(``occupancy_grid_message``, ``path_message``, ``pose_stamped_message``, ``twist_message``, ...)
import the ROS message packages only when called.
"""

from __future__ import annotations

import array
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontier_tree_explorer.core.grid import LocalGrid
from frontier_tree_explorer.core.scan import ScanData

UNKNOWN_LOG_ODDS = 1e-3  # |log-odds| below this is "never observed" in an OccupancyGrid


# ---------------------------------------------------------------- readers (no ROS import)


def stamp_seconds(stamp: Any) -> float:
    """Return a ``builtin_interfaces/Time`` (``sec``, ``nanosec``) as seconds [s]."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def yaw_from_quaternion(q: Any) -> float:
    """Return the yaw [rad] of a quaternion with fields ``x, y, z, w`` (rotation about z)."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Return ``(x, y, z, w)`` of the rotation by ``yaw`` [rad] about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def scan_from_message(msg: Any) -> ScanData:
    """Return the ``ScanData`` of a ``sensor_msgs/LaserScan`` (stamp from its header)."""
    return ScanData.from_message(msg)


def pose_from_message(pose: Any) -> NDArray[np.float64]:
    """Return ``[x, y, yaw]`` of a ``geometry_msgs/Pose`` [m, m, rad]."""
    p = pose.position
    return np.array([float(p.x), float(p.y), yaw_from_quaternion(pose.orientation)])


def odometry_from_message(msg: Any) -> tuple[float, NDArray[np.float64]]:
    """Return ``(stamp [s], pose (3,))`` of a ``nav_msgs/Odometry`` (pose in its header frame)."""
    return stamp_seconds(msg.header.stamp), pose_from_message(msg.pose.pose)


def twist_from_message(msg: Any) -> tuple[float, float]:
    """Return ``(v [m/s], w [rad/s])`` of a ``Twist`` or a ``TwistStamped``."""
    twist = msg.twist if hasattr(msg, 'twist') else msg
    return float(twist.linear.x), float(twist.angular.z)


def occupancy_values(grid: LocalGrid) -> NDArray[np.int8]:
    """Return ``(rows, cols)`` OccupancyGrid values: -1 unknown, else ``round(100 P(O))``.

    Uses ``LocalGrid.to_occupancy_values`` when the grid provides it (the one definition),
    otherwise the rule above with ``|log_odds| < UNKNOWN_LOG_ODDS`` as unknown.
    """
    to_values = getattr(grid, 'to_occupancy_values', None)
    if callable(to_values):
        return np.asarray(to_values(), dtype=np.int8)
    p = grid.occupancy_probability()
    out = np.rint(100.0 * p).astype(np.int8)
    out[np.abs(grid.log_odds) < UNKNOWN_LOG_ODDS] = -1
    return out


# ---------------------------------------------------------------- writers (ROS messages)


def time_message(seconds: float) -> Any:
    """Return a ``builtin_interfaces/Time`` for ``seconds`` [s]."""
    from builtin_interfaces.msg import Time

    sec = math.floor(seconds)
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=int(sec), nanosec=nanosec)


def header(frame_id: str, stamp: Any) -> Any:
    """Return a ``std_msgs/Header``; ``stamp`` is seconds or a ``Time`` message."""
    from std_msgs.msg import Header

    if isinstance(stamp, int | float):
        stamp = time_message(float(stamp))
    return Header(frame_id=frame_id, stamp=stamp)


def pose_message(pose: ArrayLike) -> Any:
    """Return a ``geometry_msgs/Pose`` of ``[x, y, theta]`` [m, m, rad]."""
    from geometry_msgs.msg import Pose

    x, y, theta = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
    out = Pose()
    out.position.x, out.position.y = x, y
    q = quaternion_from_yaw(theta)
    out.orientation.x, out.orientation.y, out.orientation.z, out.orientation.w = q
    return out


def pose_stamped_message(pose: ArrayLike, frame_id: str, stamp: Any) -> Any:
    """Return a ``geometry_msgs/PoseStamped`` of ``[x, y, theta]`` in ``frame_id``."""
    from geometry_msgs.msg import PoseStamped

    return PoseStamped(header=header(frame_id, stamp), pose=pose_message(pose))


def path_message(
    points: ArrayLike, frame_id: str, stamp: Any, goal_heading: float | None = None
) -> Any:
    """Return a ``nav_msgs/Path`` through ``(K, 2)`` points [m], each heading to the next."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path

    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    hdr = header(frame_id, stamp)
    msg = Path(header=hdr)
    if pts.shape[0] == 0:
        return msg
    d = np.diff(pts, axis=0)
    headings = np.arctan2(d[:, 1], d[:, 0]) if d.size else np.zeros(0)
    last = goal_heading if goal_heading is not None else (headings[-1] if headings.size else 0.0)
    headings = np.append(headings, last)
    msg.poses = [
        PoseStamped(header=hdr, pose=pose_message([p[0], p[1], h]))
        for p, h in zip(pts, headings, strict=True)
    ]
    return msg


def occupancy_grid_message(
    grid: LocalGrid, frame_id: str, stamp: Any, origin_pose: ArrayLike | None = None
) -> Any:
    """Return a ``nav_msgs/OccupancyGrid`` of ``grid`` (row-major, row 0 at the lowest y).

    The grid's cell ``[0, 0]`` corner ``grid.origin`` becomes ``info.origin`` (rotated and moved by
    ``origin_pose`` (3,) when the grid's frame is not ``frame_id`` itself).
    """
    from nav_msgs.msg import OccupancyGrid

    values = occupancy_values(grid)
    rows, cols = values.shape
    msg = OccupancyGrid(header=header(frame_id, stamp))
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = float(grid.resolution)
    msg.info.width, msg.info.height = int(cols), int(rows)
    ox, oy = float(grid.origin[0]), float(grid.origin[1])
    if origin_pose is None:
        corner = np.array([ox, oy, 0.0])
    else:
        a = np.asarray(origin_pose, dtype=float).reshape(3)
        c, s = math.cos(a[2]), math.sin(a[2])
        corner = np.array([a[0] + c * ox - s * oy, a[1] + s * ox + c * oy, a[2]])
    msg.info.origin = pose_message(corner)
    msg.data = array.array('b', np.ascontiguousarray(values, dtype=np.int8).tobytes())
    return msg


def twist_message(v: float, w: float, *, stamped: bool, frame_id: str = '', stamp: Any = 0.0):
    """Return a ``Twist`` (``stamped=False``) or ``TwistStamped`` of ``v`` [m/s], ``w`` [rad/s]."""
    from geometry_msgs.msg import Twist, TwistStamped

    twist = Twist()
    twist.linear.x = float(v)
    twist.angular.z = float(w)
    if not stamped:
        return twist
    return TwistStamped(header=header(frame_id, stamp), twist=twist)


def odometry_message(
    pose: ArrayLike,
    v: float,
    w: float,
    *,
    frame_id: str,
    child_frame_id: str,
    stamp: Any,
) -> Any:
    """Return a ``nav_msgs/Odometry`` at ``pose`` (3,) with body velocities ``v``, ``w``."""
    from nav_msgs.msg import Odometry

    msg = Odometry(header=header(frame_id, stamp), child_frame_id=child_frame_id)
    msg.pose.pose = pose_message(pose)
    msg.twist.twist.linear.x = float(v)
    msg.twist.twist.angular.z = float(w)
    return msg


def laser_scan_message(scan: ScanData, frame_id: str, *, range_max: float | None = None) -> Any:
    """Return a ``sensor_msgs/LaserScan`` of ``scan`` (its stamp in the header)."""
    from sensor_msgs.msg import LaserScan

    ranges = np.asarray(scan.ranges, dtype=np.float32)
    n = ranges.size
    msg = LaserScan(header=header(frame_id, float(scan.stamp)))
    msg.angle_min = float(scan.angle_min)
    msg.angle_increment = float(scan.angle_increment)
    msg.angle_max = float(scan.angle_min + (n - 1) * scan.angle_increment)
    msg.range_min = float(scan.range_min)
    msg.range_max = float(scan.range_max if range_max is None else range_max)
    msg.ranges = array.array('f', ranges.tobytes())
    return msg
