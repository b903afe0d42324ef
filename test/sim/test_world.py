"""Tests of sim/world.py: ray casting, kinematics and limits, collisions, odometry, following."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.errors import ConfigError, PlanningError
from frontier_tree_explorer.core.geometry import compose
from frontier_tree_explorer.sim.maps import IMAGE_FREE, IMAGE_OCCUPIED, from_image_state
from frontier_tree_explorer.sim.world import Simulator

RES = 0.05


def room(width: float, height: float, wall: float = 0.2):
    """A room whose inside is ``[-w/2, w/2] x [-h/2, h/2]`` [m] exactly, walls ``wall`` thick."""
    n_w, n_h, n_t = round(width / RES), round(height / RES), round(wall / RES)
    state = np.full((n_h + 2 * n_t, n_w + 2 * n_t), IMAGE_OCCUPIED, dtype=np.int8)
    state[n_t : n_t + n_h, n_t : n_t + n_w] = IMAGE_FREE
    return from_image_state(state, RES, (-width / 2 - wall, -height / 2 - wall, 0.0))


def config(**flat: object) -> ExplorerConfig:
    base = {'sim.range_noise_std': 0.0, 'sim.odometry_noise': False}
    base.update(flat)
    return ExplorerConfig().replace(**base)


def expected_box_ranges(sensor: np.ndarray, angles: np.ndarray, half_w: float, half_h: float):
    """Distances from ``sensor`` (x, y) along world ``angles`` to the inside of a box."""
    dx, dy = np.cos(angles), np.sin(angles)
    with np.errstate(divide='ignore'):
        tx = np.where(dx > 0, (half_w - sensor[0]) / dx, (-half_w - sensor[0]) / dx)
        ty = np.where(dy > 0, (half_h - sensor[1]) / dy, (-half_h - sensor[1]) / dy)
    tx[np.abs(dx) < 1e-12] = np.inf
    ty[np.abs(dy) < 1e-12] = np.inf
    return np.minimum(tx, ty)


def test_centre_of_square_room_front_and_rear() -> None:
    gt = room(4.0, 4.0)
    sim = Simulator(gt, config(**{'sim.scanner_beams': 681}), [0.0, 0.0, 0.0])
    front, rear = sim.scan('front'), sim.scan('rear')
    assert len(front.ranges) == 681
    assert front.angle_min == pytest.approx(-math.radians(120.0))
    assert front.angle_increment == pytest.approx(math.radians(240.0) / 680)
    mid = 340  # beam at 0 rad
    assert front.angles()[mid] == pytest.approx(0.0, abs=1e-12)
    assert front.ranges[mid] == pytest.approx(2.0 - 0.13, abs=2e-3)
    assert rear.ranges[mid] == pytest.approx(2.0 - 0.13, abs=2e-3)
    assert front.stamp == sim.time == 0.0
    assert front.range_max == 8.0


@pytest.mark.parametrize('pose', [[0.0, 0.0, 0.0], [0.7, -0.4, 0.5], [-1.0, 1.2, -2.8]])
def test_every_beam_matches_the_box_geometry(pose: list[float]) -> None:
    gt = room(4.0, 3.0)
    cfg = config()
    sim = Simulator(gt, cfg, pose)
    for name, mount in (('front', cfg.scan.front_mount), ('rear', cfg.scan.rear_mount)):
        scan = sim.scan(name)
        sensor = compose(pose, mount)
        expected = expected_box_ranges(sensor, sensor[2] + scan.angles(), 2.0, 1.5)
        np.testing.assert_allclose(scan.ranges, expected, atol=2e-3)


def test_beyond_max_range_is_inf_and_noise_is_seeded() -> None:
    gt = room(20.0, 3.0)
    sim = Simulator(gt, config(), [-9.0, 0.0, 0.0])
    scan = sim.scan('front')
    mid = np.argmin(np.abs(scan.angles()))
    assert math.isinf(scan.ranges[mid])  # the far wall is 18.9 m away
    assert np.all(np.isfinite(scan.ranges) | (scan.ranges == np.inf))
    rear = sim.scan('rear')
    assert rear.ranges[np.argmin(np.abs(rear.angles()))] == pytest.approx(1.0 - 0.13, abs=2e-3)
    noisy = config(**{'sim.range_noise_std': 0.01})
    a = Simulator(room(4.0, 4.0), noisy, [0.0, 0.0, 0.0], seed=3).scan('front')
    b = Simulator(room(4.0, 4.0), noisy, [0.0, 0.0, 0.0], seed=3).scan('front')
    clean = Simulator(room(4.0, 4.0), config(), [0.0, 0.0, 0.0]).scan('front')
    np.testing.assert_array_equal(a.ranges, b.ranges)
    err = a.ranges - clean.ranges
    assert abs(err.mean()) < 0.002
    assert 0.008 < err.std() < 0.012


def test_rays_do_not_slip_through_a_one_cell_diagonal_wall() -> None:
    n = 120
    state = np.full((n, n), IMAGE_FREE, dtype=np.int8)
    state[np.arange(n), np.arange(n)] = IMAGE_OCCUPIED  # 8-connected diagonal, one cell thick
    gt = from_image_state(state, RES)
    sim = Simulator(gt, config(), [4.0, 1.0, 0.0])
    rng = np.random.default_rng(1)
    for _ in range(20):
        ox = rng.uniform(1.0, 5.0)
        origin = np.array([ox, rng.uniform(0.2, ox - 0.2)])  # below the diagonal (y < x)
        ang = rng.uniform(0.0, 2.0 * np.pi, 1000)
        r = sim.cast_rays(np.tile(origin, (1000, 1)), ang, 20.0)
        assert np.all(np.isfinite(r))
        ends = origin + np.column_stack([np.cos(ang), np.sin(ang)]) * r[:, None]
        assert np.all(ends[:, 1] <= ends[:, 0] + RES * 1.01)


def test_bad_scanner_name() -> None:
    sim = Simulator(room(4.0, 4.0), config(), [0.0, 0.0, 0.0])
    with pytest.raises(ConfigError):
        sim.scan('left')


def test_start_in_collision_raises() -> None:
    with pytest.raises(PlanningError):
        Simulator(room(4.0, 4.0), config(), [1.9, 0.0, 0.0])


def test_collision_stops_robot_at_wall() -> None:
    sim = Simulator(room(4.0, 4.0), config(), [0.0, 0.0, 0.0])
    hits = [sim.step(0.4, 0.0) for _ in range(400)]
    assert any(hits)
    x = sim.true_pose[0]
    assert 2.0 - 0.27 - 0.06 <= x <= 2.0 - 0.27 + 0.03
    assert sim.velocity == (0.0, 0.0)
    assert sim.collisions > 0
    # backing away is allowed
    assert not sim.step(-0.1, 0.0)
    assert sim.true_pose[0] < x


def room_with_pillar():
    """A 4 m x 4 m room with a one-cell pillar at x in [0.5, 0.55], y in [0.5, 0.55]."""
    gt = room(4.0, 4.0)
    occupied = gt.occupied.copy()
    r, c = gt.world_to_cell(np.array([[0.52, 0.52]]))[0]
    occupied[r, c] = True
    return from_image_state(
        np.where(occupied, IMAGE_OCCUPIED, IMAGE_FREE).astype(np.int8), RES, (-2.2, -2.2, 0.0)
    )


def distance_to_wall_squares(gt, x: float, y: float) -> float:
    """Brute force: the distance from (x, y) to the nearest occupied cell's square."""
    rows, cols = np.nonzero(gt.occupied)
    x0, y0 = gt.origin[0] + cols * RES, gt.origin[1] + rows * RES
    dx = np.maximum.reduce([x0 - x, x - (x0 + RES), np.zeros_like(x0)])
    dy = np.maximum.reduce([y0 - y, y - (y0 + RES), np.zeros_like(y0)])
    return float(np.min(np.hypot(dx, dy)))


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.05, 1.1), st.floats(-0.05, 1.1))
def test_wall_distance_near_walls_is_the_distance_to_the_wall_squares(x, y) -> None:
    gt = room_with_pillar()
    sim = Simulator(gt, config(), [-1.0, -1.0, 0.0])
    exact = distance_to_wall_squares(gt, x, y)
    if exact < sim._radius + RES:  # where collisions are decided
        assert sim._wall_distance(x, y) == pytest.approx(exact, abs=1e-9)


def test_a_move_clear_of_the_walls_is_not_refused() -> None:
    # 0.278 m from the pillar, driving off at an angle that keeps it clear (0.286 m after 3 cm):
    # by the cells' own distance values, less half a cell, the third centimetre entered a cell
    # that looked 0.27 m or nearer and the move was refused
    gt = room_with_pillar()
    start = [0.7168, 0.772, 2.27]
    assert distance_to_wall_squares(gt, *start[:2]) == pytest.approx(0.2777, abs=1e-4)
    sim = Simulator(gt, config(), start)
    hits = [sim.step(0.2, 0.0) for _ in range(20)]
    assert not any(hits)
    assert distance_to_wall_squares(gt, *sim.true_pose[:2]) > 0.28


def test_speed_and_acceleration_limits() -> None:
    cfg = config()
    r, dt = cfg.robot, cfg.sim.dt
    gt = room(30.0, 30.0)
    sim = Simulator(gt, cfg, [0.0, 0.0, 0.0])
    sim.step(10.0, -10.0)
    assert sim.velocity == pytest.approx((r.max_linear_accel * dt, -r.max_angular_accel * dt))
    rng = np.random.default_rng(0)
    last = sim.velocity
    for _ in range(300):
        sim.step(*rng.uniform(-3.0, 3.0, 2))
        v, w = sim.velocity
        assert abs(v) <= r.max_linear_speed + 1e-12
        assert abs(w) <= r.max_angular_speed + 1e-12
        assert abs(v - last[0]) <= r.max_linear_accel * dt + 1e-12
        assert abs(w - last[1]) <= r.max_angular_accel * dt + 1e-12
        last = (v, w)
    for _ in range(100):
        sim.step(1.0, 2.0)
    assert sim.velocity == pytest.approx((r.max_linear_speed, r.max_angular_speed))
    assert sim.time == pytest.approx(401 * dt)


def test_unicycle_arc_is_exact() -> None:
    sim = Simulator(room(10.0, 10.0), config(), [0.0, -2.0, 0.0])
    for _ in range(200):
        sim.step(0.3, 0.3)
    # after the ramp the robot runs on a circle of radius v / w = 1 m; sample one full turn
    pts = []
    for _ in range(round(2 * math.pi / (0.3 * 0.05))):
        sim.step(0.3, 0.3)
        pts.append(sim.true_pose[:2])
    pts = np.array(pts)
    centre = pts.mean(axis=0)
    d = np.hypot(*(pts - centre).T)
    assert d.std() < 1e-3  # all on one circle
    assert d.mean() == pytest.approx(1.0, abs=2e-3)


def drive(sim: Simulator, seq: list[tuple[float, float, int]]) -> None:
    for v, w, n in seq:
        for _ in range(n):
            sim.step(v, w)


MOTION = [(0.4, 0.0, 200), (0.2, 0.8, 80), (0.4, -0.3, 150), (0.0, 1.0, 60), (0.3, 0.0, 100)]


def test_odometry_equals_truth_without_noise() -> None:
    start = np.array([-8.0, -5.0, 0.3])
    sim = Simulator(room(24.0, 24.0), config(), start)
    np.testing.assert_array_equal(sim.odom_pose, [0.0, 0.0, 0.0])
    drive(sim, MOTION)
    assert sim.distance_travelled > 8.0
    np.testing.assert_allclose(compose(start, sim.odom_pose), sim.true_pose, atol=1e-9)
    np.testing.assert_allclose(sim.odom_to_world(sim.odom_pose), sim.true_pose, atol=1e-9)


def test_odometry_drifts_with_noise_deterministically() -> None:
    start = np.array([-8.0, -5.0, 0.3])
    cfg = config(**{'sim.odometry_noise': True})
    runs = []
    for seed in (5, 5, 6):
        sim = Simulator(room(24.0, 24.0), cfg, start, seed=seed)
        drive(sim, MOTION)
        runs.append((sim.true_pose, compose(start, sim.odom_pose)))
    (t5, o5), (t5b, o5b), (t6, o6) = runs
    np.testing.assert_array_equal(t5, t5b)  # the truth does not depend on the noise
    np.testing.assert_array_equal(t5, t6)
    np.testing.assert_array_equal(o5, o5b)  # same seed, same odometry
    assert np.hypot(*(o5 - t5)[:2]) > 1e-3  # drift
    assert np.hypot(*(o5 - o6)[:2]) > 1e-4  # another seed, another drift


def test_translation_variance_grows_with_distance() -> None:
    cfg = config(
        **{
            'sim.odometry_noise': True,
            'odometry_noise.rotation_per_m': 0.0,
            'odometry_noise.rotation_per_rad': 0.0,
        }
    )
    errors = {2.0: [], 8.0: []}
    for seed in range(40):
        sim = Simulator(room(30.0, 4.0), cfg, [-12.0, 0.0, 0.0], seed=seed)
        for dist in (2.0, 8.0):
            while sim.distance_travelled < dist:
                sim.step(0.4, 0.0)
            errors[dist].append(sim.odom_pose[0] - sim.distance_travelled)
    std2, std8 = np.std(errors[2.0]), np.std(errors[8.0])
    k = cfg.odometry_noise.translation_per_m
    assert 0.7 * k * math.sqrt(2.0) < std2 < 1.3 * k * math.sqrt(2.0)
    assert 0.7 * k * math.sqrt(8.0) < std8 < 1.3 * k * math.sqrt(8.0)


def test_follow_l_path_reaches_the_end() -> None:
    sim = Simulator(room(20.0, 20.0), config(), [0.0, 0.0, 0.0])
    path = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 4.0]])
    result = sim.follow_path(path)
    assert result.reached and not result.blocked and not result.collided
    assert np.hypot(*(sim.true_pose[:2] - [5.0, 4.0])) < 0.15
    assert 8.5 < result.distance_m < 9.2
    assert result.time_s > 9.0 / 0.4
    assert sim.velocity == (0.0, 0.0)


def test_follow_with_noise_ends_at_the_goal_in_odometry_only() -> None:
    cfg = config(**{'sim.odometry_noise': True, 'odometry_noise.translation_per_m': 0.05})
    sim = Simulator(room(30.0, 30.0), cfg, [0.0, 0.0, 0.0], seed=1)
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    result = sim.follow_path(path)
    assert result.reached
    assert np.hypot(*(sim.odom_pose[:2] - [10.0, 10.0])) < 0.15
    assert np.hypot(*(sim.true_pose[:2] - sim.odom_pose[:2])) > 0.02


def test_follow_into_a_wall_is_blocked() -> None:
    sim = Simulator(room(4.0, 4.0), config(), [0.0, 0.0, 0.0])
    result = sim.follow_path(np.array([[0.0, 0.0], [3.5, 0.0]]))
    assert result.blocked and result.collided and not result.reached
    assert result.collisions == 4  # max_collisions = 3 retries, then blocked
    assert sim.true_pose[0] < 2.0 - 0.2


@settings(max_examples=15, deadline=None)
@given(
    st.floats(-1.5, 1.5),
    st.floats(-1.5, 1.5),
    st.floats(-math.pi, math.pi),
    st.floats(-1.5, 1.5),
    st.floats(-1.5, 1.5),
)
def test_follow_random_goal_in_a_room(x: float, y: float, th: float, gx: float, gy: float) -> None:
    sim = Simulator(room(4.0, 4.0), config(), [x, y, th])
    goal = np.array([gx - x, gy - y])
    c, s = math.cos(th), math.sin(th)
    goal_odom = np.array([c * goal[0] + s * goal[1], -s * goal[0] + c * goal[1]])
    result = sim.follow_path(np.array([[0.0, 0.0], goal_odom]))
    assert result.reached and not result.collided
    assert np.hypot(sim.true_pose[0] - gx, sim.true_pose[1] - gy) < 0.15


def test_place_moves_the_scans_and_not_the_odometry() -> None:
    gt = room(4.0, 4.0)
    sim = Simulator(gt, config(), [0.0, 0.0, 0.0])
    sim.place([1.0, 0.5, math.pi / 2])
    assert np.array_equal(sim.true_pose, [1.0, 0.5, math.pi / 2])
    assert np.array_equal(sim.odom_pose, np.zeros(3))
    assert sim.time == 0.0
    # the front scanner now looks along +y: 1.5 m to the wall, less its mount offset
    assert sim.scan('front').ranges[len(sim.scan('front').ranges) // 2] == pytest.approx(
        1.5 - 0.13, abs=2e-3)
    with pytest.raises(PlanningError, match='in collision'):
        sim.place([1.95, 0.0, 0.0])
    assert np.array_equal(sim.true_pose, [1.0, 0.5, math.pi / 2])
