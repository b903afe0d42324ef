"""Tests of core/follower.py on an ideal unicycle (no map, no noise)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frontier_tree_explorer.core.config import RobotConfig
from frontier_tree_explorer.core.errors import PlanningError
from frontier_tree_explorer.core.follower import PathFollower

DT = 0.05


def run(
    follower: PathFollower, pose: list[float], steps: int = 4000
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Integrate the commands on a unicycle; return poses (N+1, 3), commands (N, 2), done."""
    x, y, th = pose
    poses, cmds = [(x, y, th)], []
    done = False
    for _ in range(steps):
        v, w, done = follower.command(np.array([x, y, th]), DT)
        if done:
            break
        cmds.append((v, w))
        if abs(w) < 1e-12:
            x, y = x + v * DT * math.cos(th), y + v * DT * math.sin(th)
        else:
            x += v / w * (math.sin(th + w * DT) - math.sin(th))
            y -= v / w * (math.cos(th + w * DT) - math.cos(th))
        th = math.atan2(math.sin(th + w * DT), math.cos(th + w * DT))
        poses.append((x, y, th))
    return np.array(poses), np.array(cmds).reshape(-1, 2), done


def distance_to_polyline(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    best = np.full(len(points), np.inf)
    for a, b in zip(path[:-1], path[1:], strict=True):
        e = b - a
        u = np.clip((points - a) @ e / (e @ e), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(a + u[:, None] * e - points).T))
    return best


def test_reaches_end_of_l_path_and_tracks_it() -> None:
    robot = RobotConfig()
    f = PathFollower(robot, 0.15)
    path = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    f.set_path(path)
    assert f.path_length == pytest.approx(7.0)
    poses, cmds, done = run(f, [0.0, 0.0, 0.0])
    assert done
    assert np.hypot(*(poses[-1, :2] - [4.0, 3.0])) < 0.15
    assert distance_to_polyline(poses[:, :2], path).max() < 0.07  # corner cut
    assert cmds[:, 0].max() == pytest.approx(robot.max_linear_speed)
    # ramped to a stop: the last commands are slow
    assert np.all(np.abs(cmds[-3:, 0]) < 0.1)
    # done stays done
    assert f.command(poses[-1], DT) == (0.0, 0.0, True)


def test_rotates_in_place_when_path_starts_behind() -> None:
    f = PathFollower(RobotConfig(), 0.15)
    f.set_path(np.array([[0.0, 0.0], [-3.0, 0.0], [-3.0, 2.0]]))
    poses, cmds, done = run(f, [0.0, 0.0, 0.0])
    assert done
    # only rotation is commanded until the heading is within 45 deg of the path (-x)
    first_forward = int(np.flatnonzero(cmds[:, 0] > 0)[0])
    assert first_forward > 10
    assert np.all(cmds[:first_forward, 0] == 0.0)
    assert np.all(np.abs(cmds[:first_forward, 1]) > 0.0)
    np.testing.assert_allclose(poses[first_forward, :2], [0.0, 0.0], atol=1e-12)
    assert abs(poses[first_forward, 2]) > math.radians(180.0 - 45.0)
    assert np.hypot(*(poses[-1, :2] - [-3.0, 2.0])) < 0.15


def test_respects_speed_and_acceleration_limits() -> None:
    robot = RobotConfig(max_linear_speed=0.5, max_angular_speed=0.8)
    f = PathFollower(robot, 0.15)
    f.set_path(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.5, -1.0]]))
    _, cmds, done = run(f, [0.0, 0.0, math.pi / 2])
    assert done
    assert np.all(np.abs(cmds[:, 0]) <= robot.max_linear_speed + 1e-12)
    assert np.all(np.abs(cmds[:, 1]) <= robot.max_angular_speed + 1e-12)
    full = np.vstack([[0.0, 0.0], cmds, [0.0, 0.0]])  # from rest, back to rest
    steps = np.abs(np.diff(full, axis=0))
    assert np.all(steps[:, 0] <= robot.max_linear_accel * DT + 1e-12)
    assert np.all(steps[:, 1] <= robot.max_angular_accel * DT + 1e-12)


def test_progress_is_the_nearest_path_point() -> None:
    f = PathFollower(RobotConfig(), 0.15)
    f.set_path(np.array([[0.0, 0.0], [6.0, 0.0]]))
    x = 0.0
    for _ in range(200):
        v, _, _ = f.command(np.array([x, 0.05, 0.0]), DT)
        assert f.progress == pytest.approx(x, abs=1e-9)
        x += v * DT
    assert x > 3.0


def test_goal_at_the_robot_is_done_at_once() -> None:
    f = PathFollower(RobotConfig(), 0.15)
    f.set_path(np.array([[0.1, 0.0]]))
    assert f.command(np.zeros(3), DT) == (0.0, 0.0, True)


def test_bad_paths_and_parameters() -> None:
    f = PathFollower(RobotConfig())
    with pytest.raises(PlanningError):
        f.set_path(np.zeros((0, 2)))
    with pytest.raises(PlanningError):
        f.set_path(np.array([[0.0, np.nan]]))
    with pytest.raises(PlanningError):
        PathFollower(RobotConfig(), 0.0)
    # no path yet: nothing to do
    assert PathFollower(RobotConfig()).command(np.zeros(3), DT) == (0.0, 0.0, True)


def test_u_turn_path_is_not_short_cut() -> None:
    # the return leg passes 0.6 m from the outbound leg: the robot must still drive out to x = 3
    f = PathFollower(RobotConfig(), 0.15)
    path = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.6], [0.0, 0.6]])
    f.set_path(path)
    x, y, th = 0.0, 0.0, 0.0
    progress, xs = [], []
    for _ in range(3000):
        v, w, done = f.command(np.array([x, y, th]), DT)
        if done:
            break
        x, y, th = x + v * DT * math.cos(th), y + v * DT * math.sin(th), th + w * DT
        progress.append(f.progress)
        xs.append(x)
    assert done
    assert np.all(np.diff(progress) >= 0.0)
    assert max(xs) > 2.85
    assert np.hypot(x, y - 0.6) < 0.15


def test_hairpin_and_zigzag_paths_end() -> None:
    # paths that double back or zig-zag inside the lookahead circle (found by hypothesis)
    for pts, heading in (
        ([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0], [1.0, 0.0]], 0.0),
        ([[0.0, 0.0], [-0.5, 0.0], [0.0, 0.0], [0.0, 1.0]], 2.5),
        ([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]], 0.0),
        ([[0.0, 0.0], [0.0, 0.4375], [0.25, 0.0], [-1.0, 0.0]], 0.0),
    ):
        f = PathFollower(RobotConfig(), 0.15)
        f.set_path(np.array(pts))
        poses, _, done = run(f, [0.0, 0.0, heading])
        assert done, pts
        assert np.hypot(*(poses[-1, :2] - pts[-1])) < 0.2


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=6),
    st.floats(-math.pi, math.pi),
)
def test_reaches_any_polyline_end(points: list[tuple[float, float]], heading: float) -> None:
    path = np.vstack([[0.0, 0.0], np.array(points)])
    f = PathFollower(RobotConfig(), 0.15)
    f.set_path(path)
    poses, _, done = run(f, [0.0, 0.0, heading], steps=6000)
    assert done
    assert np.hypot(*(poses[-1, :2] - path[-1])) < 0.15 + 0.05
