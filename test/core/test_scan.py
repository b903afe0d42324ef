"""Tests of core.scan: LaserScan fields to points, pose interpolation, motion-compensated merge."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from frontier_tree_explorer.core.errors import ScanError
from frontier_tree_explorer.core.geometry import compose, wrap_angle
from frontier_tree_explorer.core.scan import (
    PoseInterpolator,
    ScanData,
    ScanPoints,
    merge_scans,
    scan_to_points,
)


def four_beams(ranges, **kw):
    """Beams at 0, 90, 180, 270 degrees."""
    args = dict(
        angle_min=0.0, angle_increment=math.pi / 2, range_min=0.1, range_max=5.0,
        ranges=np.asarray(ranges, dtype=float),
    )
    args.update(kw)
    return ScanData(**args)


# ----------------------------------------------------------------------------- scan_to_points


def test_points_hand_computed():
    sp = scan_to_points(four_beams([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(sp.points, [[1, 0], [0, 2], [-3, 0], [0, -4]], atol=1e-12)
    assert sp.free_endpoints.shape == (0, 2)


def test_invalid_readings_dropped_and_out_of_range_become_free_endpoints():
    sp = scan_to_points(four_beams([np.nan, -np.inf, 0.05, 2.0]))
    np.testing.assert_allclose(sp.points, [[0.0, -2.0]], atol=1e-12)
    assert sp.free_endpoints.shape == (0, 2)
    sp = scan_to_points(four_beams([np.inf, 7.0, 1.0, 5.0]))
    # +inf and 7 > range_max: free endpoints at range_max along their beams; 5 == range_max: hit
    np.testing.assert_allclose(sp.free_endpoints, [[5.0, 0.0], [0.0, 5.0]], atol=1e-12)
    np.testing.assert_allclose(sp.points, [[-1.0, 0.0], [0.0, -5.0]], atol=1e-12)


def test_max_range_caps_points_and_free_endpoints():
    sp = scan_to_points(four_beams([np.inf, 4.0, 1.0, 2.5]), max_range=3.0)
    np.testing.assert_allclose(sp.points, [[-1.0, 0.0], [0.0, -2.5]], atol=1e-12)
    # beyond max_range is not a point; the beam is free up to max_range
    np.testing.assert_allclose(sp.free_endpoints, [[3.0, 0.0], [0.0, 3.0]], atol=1e-12)
    sp = scan_to_points(four_beams([np.inf, 1.0, 1.0, 1.0]), max_range=9.0)
    np.testing.assert_allclose(sp.free_endpoints, [[5.0, 0.0]], atol=1e-12)  # min(9, range_max)


@pytest.mark.parametrize(
    ('kw', 'match'),
    [
        (dict(angle_increment=0.0), 'angle_increment'),
        (dict(angle_increment=-0.1), 'angle_increment'),
        (dict(angle_increment=float('nan')), 'angle_increment'),
        (dict(angle_increment=float('inf')), 'angle_increment'),
        (dict(angle_min=float('nan')), 'angle_min'),
        (dict(angle_min=float('-inf')), 'angle_min'),
        (dict(range_min=5.0, range_max=5.0), 'range_min'),
        (dict(range_min=6.0, range_max=5.0), 'range_min'),
        (dict(range_min=0.1, range_max=float('nan')), 'range_min'),
        (dict(range_min=0.1, range_max=float('inf')), 'finite'),
        (dict(range_min=float('-inf')), 'finite'),
        (dict(ranges=np.array([])), 'no ranges'),
        (dict(ranges=np.array([np.nan, -np.inf, 0.01, np.nan])), 'no valid reading'),
    ],
)
def test_scan_errors(kw, match):
    scan = four_beams(kw.pop('ranges', [1.0, 1.0, 1.0, 1.0]), **kw)
    with pytest.raises(ScanError, match=match):
        scan_to_points(scan)


def test_scan_error_is_value_error_with_message():
    with pytest.raises(ValueError, match='> 0'):
        scan_to_points(four_beams([1, 1, 1, 1]), max_range=0.0)


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=40))
def test_points_property(ranges):
    scan = ScanData(-1.0, 0.05, 0.2, 4.0, np.array(ranges))
    try:
        sp = scan_to_points(scan)
    except ScanError:
        r = np.array(ranges)
        assert not np.any((r >= 0.2) & (r <= 4.0)) and not np.any(r > 4.0)
        return
    d = np.hypot(*sp.points.T)
    assert np.all((d >= 0.2 - 1e-9) & (d <= 4.0 + 1e-9))
    np.testing.assert_allclose(np.hypot(*sp.free_endpoints.T), 4.0)
    r = np.array(ranges)
    with np.errstate(invalid='ignore'):
        assert sp.points.shape[0] == int(np.sum((r >= 0.2) & (r <= 4.0)))
        assert sp.free_endpoints.shape[0] == int(np.sum(r > 4.0))


def test_from_message_duck_typed():
    msg = SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=12, nanosec=500_000_000)),
        angle_min=-0.5, angle_max=0.5, angle_increment=0.5, time_increment=0.0, scan_time=0.1,
        range_min=0.1, range_max=10.0, ranges=[1.0, 2.0, 3.0], intensities=[],
    )
    scan = ScanData.from_message(msg)
    assert scan.stamp == pytest.approx(12.5)
    np.testing.assert_array_equal(scan.ranges, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(scan.angles(), [-0.5, 0.0, 0.5])
    assert ScanData.from_message(msg, stamp=3.0).stamp == 3.0
    with pytest.raises(ScanError):
        ScanData.from_message(SimpleNamespace(angle_min=0.0), stamp=0.0)
    with pytest.raises(ScanError, match='header'):
        ScanData.from_message(SimpleNamespace(angle_min=0.0))


# ----------------------------------------------------------------------------- PoseInterpolator


def test_interpolator_linear_and_clamped():
    odo = PoseInterpolator([0.0, 1.0, 3.0], [[0, 0, 0], [1, 2, 0.5], [3, 2, 0.5]])
    np.testing.assert_allclose(odo.at(0.5), [0.5, 1.0, 0.25])
    np.testing.assert_allclose(odo.at(2.0), [2.0, 2.0, 0.5])
    np.testing.assert_allclose(odo.at(-5.0), [0, 0, 0])
    np.testing.assert_allclose(odo.at(9.0), [3, 2, 0.5])
    np.testing.assert_allclose(odo.at(1.0), [1, 2, 0.5])


def test_interpolator_angle_shortest_way():
    a, b = math.radians(170), math.radians(-170)
    odo = PoseInterpolator([0.0, 1.0], [[0, 0, a], [0, 0, b]])
    assert abs(wrap_angle(odo.at(0.5)[2] - math.pi)) < 1e-12
    assert abs(wrap_angle(odo.at(0.25)[2] - math.radians(175))) < 1e-12


def test_interpolator_errors_and_append():
    with pytest.raises(ScanError, match='no poses'):
        PoseInterpolator().at(0.0)
    with pytest.raises(ScanError, match='increasing'):
        PoseInterpolator([0.0, 0.0], [[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ScanError, match='increasing'):
        PoseInterpolator([1.0, 0.0], [[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ScanError, match='one pose per stamp'):
        PoseInterpolator([0.0, 1.0], [[0, 0, 0]])
    odo = PoseInterpolator()
    for i in range(40):  # grows past the initial capacity
        odo.append(float(i), [float(i), 0.0, 0.0])
    assert len(odo) == 40
    np.testing.assert_allclose(odo.at(20.5), [20.5, 0.0, 0.0])
    odo.append(39.0, [100.0, 0.0, 0.0])  # same stamp replaces
    np.testing.assert_allclose(odo.at(39.0), [100.0, 0.0, 0.0])
    with pytest.raises(ScanError, match='older'):
        odo.append(10.0, [0, 0, 0])
    short = PoseInterpolator(max_length=3)
    for i in range(10):
        short.append(float(i), [float(i), 0.0, 0.0])
    assert len(short) <= 3
    np.testing.assert_allclose(short.stamps, [7.0, 8.0, 9.0])
    np.testing.assert_allclose(short.at(8.5), [8.5, 0, 0])


# ----------------------------------------------------------------------------- merge_scans


def wall_scan(robot_x, stamp, wall_x=5.0):
    """A forward scanner at the robot's centre seeing a wall x = wall_x (odometry frame)."""
    angles = np.radians(np.arange(-30.0, 30.5, 1.0))
    ranges = (wall_x - robot_x) / np.cos(angles)
    return ScanData(float(angles[0]), math.radians(1.0), 0.05, 20.0, ranges, stamp)


def test_merge_removes_motion_smear():
    # 1 m/s along +x, scans 0.1 s apart; the robot frame at t = 0.1 s sees the wall at x = 4.9
    odo = PoseInterpolator([0.0, 1.0], [[0, 0, 0], [1.0, 0, 0]])
    scans = [wall_scan(0.0, 0.0), wall_scan(0.1, 0.1)]
    mounts = [np.zeros(3), np.zeros(3)]
    merged = merge_scans(scans, mounts, odo, reference_stamp=0.1)
    np.testing.assert_allclose(merged.points[:, 0], 4.9, atol=1e-9)  # one coincident wall
    still = PoseInterpolator([0.0], [[0, 0, 0]])  # naive: no motion compensation
    naive = merge_scans(scans, mounts, still, reference_stamp=0.1)
    xs = naive.points[:, 0]
    assert xs.max() - xs.min() == pytest.approx(0.1, abs=1e-9)  # smeared by 0.1 m


def test_merge_applies_mounts_and_rotation():
    # robot turning in place; a rear scanner (mount at -0.2 m, facing back) sees one point
    odo = PoseInterpolator([0.0, 1.0], [[1.0, 2.0, 0.0], [1.0, 2.0, math.pi / 2]])
    rear = ScanData(0.0, 0.1, 0.05, 10.0, np.array([1.0]), stamp=0.5)
    front = ScanData(0.0, 0.1, 0.05, 10.0, np.array([np.inf, 2.0]), stamp=1.0)
    mounts = [np.array([-0.2, 0.0, math.pi]), np.array([0.3, 0.0, 0.0])]
    merged = merge_scans([rear, front], mounts, odo, reference_stamp=1.0)
    # rear point in the robot frame at t=0.5: (-1.2, 0); robot at t=0.5 has theta = pi/4
    pose_half = np.array([1.0, 2.0, math.pi / 4])
    world = compose(pose_half, [-1.2, 0.0, 0.0])
    ref = np.array([1.0, 2.0, math.pi / 2])
    expected_rear = np.array([
        math.cos(-ref[2]) * (world[0] - ref[0]) - math.sin(-ref[2]) * (world[1] - ref[1]),
        math.sin(-ref[2]) * (world[0] - ref[0]) + math.cos(-ref[2]) * (world[1] - ref[1]),
    ])
    expected_front = np.array([0.3 + 2.0 * math.cos(0.1), 2.0 * math.sin(0.1)])
    np.testing.assert_allclose(merged.points, [expected_rear, expected_front], atol=1e-9)
    np.testing.assert_allclose(merged.free_endpoints, [[10.3, 0.0]], atol=1e-9)


def test_merge_uses_the_valid_scan_and_raises_only_if_none():
    odo = PoseInterpolator([0.0], [[0, 0, 0]])
    good = four_beams([1.0, 1.0, 1.0, 1.0])
    bad = four_beams([np.nan] * 4)
    merged = merge_scans([bad, good], [np.zeros(3), np.zeros(3)], odo, 0.0)
    assert isinstance(merged, ScanPoints) and merged.points.shape == (4, 2)
    with pytest.raises(ScanError, match='no scan'):
        merge_scans([bad, bad], [np.zeros(3), np.zeros(3)], odo, 0.0)
    with pytest.raises(ScanError, match='mount'):
        merge_scans([good], [np.zeros(3), np.zeros(3)], odo, 0.0)
    with pytest.raises(ScanError, match='angle_increment'):
        merge_scans([four_beams([1] * 4, angle_increment=0.0), good], [np.zeros(3)] * 2, odo, 0)
