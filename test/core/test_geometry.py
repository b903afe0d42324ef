"""Tests of core.geometry: SE(2) compose / inverse / relative, Jacobians, angle wrapping."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frontier_tree_explorer.core.geometry import (
    as_pose,
    compose,
    compose_jacobians,
    compose_many,
    inverse,
    relative,
    relative_many,
    rotation_matrix,
    transform_points,
    wrap_angle,
)

coord = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-20.0, 20.0, allow_nan=False)
poses = st.tuples(coord, coord, angle).map(np.array)


def assert_pose_close(a, b, tol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(a[:2], b[:2], atol=tol)
    assert abs(wrap_angle(a[2] - b[2])) < tol


def test_wrap_angle_range_and_ends():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)  # -pi is not in (-pi, pi]
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(2 * math.pi + 0.25) == pytest.approx(0.25)
    assert wrap_angle(-0.25 - 4 * math.pi) == pytest.approx(-0.25)
    out = wrap_angle(np.array([-math.pi, 0.5, 7.0]))
    np.testing.assert_allclose(out, [math.pi, 0.5, 7.0 - 2 * math.pi])


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_angle_of_a_float_rounds_as_the_array_path(a):
    assert wrap_angle(a) == wrap_angle(np.array([a]))[0]
    assert isinstance(wrap_angle(np.float64(a)), float)


@given(angle)
def test_wrap_angle_property(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_compose_hand_computed():
    a = np.array([1.0, 2.0, math.pi / 2])
    b = np.array([1.0, 0.0, math.pi / 2])
    # b's x axis points along a's y axis: one metre "forward" in a is +y in the parent frame
    assert_pose_close(compose(a, b), [1.0, 3.0, math.pi])
    assert_pose_close(inverse(a), [-2.0, 1.0, -math.pi / 2])


@given(poses, poses)
def test_compose_inverse_identities(a, b):
    assert_pose_close(compose(a, inverse(a)), np.zeros(3), 1e-8)
    assert_pose_close(compose(inverse(a), a), np.zeros(3), 1e-8)
    assert_pose_close(relative(a, compose(a, b)), b, 1e-8)
    assert_pose_close(inverse(compose(a, b)), compose(inverse(b), inverse(a)), 1e-8)
    out = compose(a, b)
    assert -math.pi < out[2] <= math.pi


@given(poses, poses, poses)
def test_compose_associative(a, b, c):
    assert_pose_close(compose(compose(a, b), c), compose(a, compose(b, c)), 1e-7)
    assert_pose_close(compose_many([a, b, c]), compose(a, compose(b, c)), 1e-7)


def test_compose_many_empty_is_identity():
    np.testing.assert_array_equal(compose_many([]), np.zeros(3))


@given(poses, st.lists(st.tuples(coord, coord), min_size=1, max_size=5))
def test_transform_points_matches_compose(a, pts):
    pts = np.array(pts)
    out = transform_points(a, pts)
    for p, q in zip(pts, out, strict=True):
        np.testing.assert_allclose(compose(a, [p[0], p[1], 0.0])[:2], q, atol=1e-9)
    back = transform_points(inverse(a), out)
    np.testing.assert_allclose(back, pts, atol=1e-8)


def test_rotation_matrix_and_as_pose():
    np.testing.assert_allclose(rotation_matrix(math.pi / 2) @ [1.0, 0.0], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(as_pose([1, 2, 3 * math.pi]), [1.0, 2.0, math.pi])


@settings(max_examples=50)
@given(poses, poses)
def test_compose_jacobians_match_finite_differences(a, b):
    j_a, j_b = compose_jacobians(a, b)
    eps = 1e-6
    num_a = np.zeros((3, 3))
    num_b = np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        diff = compose(a + d, b) - compose(a - d, b)
        diff[2] = wrap_angle(diff[2])
        num_a[:, i] = diff / (2 * eps)
        diff = compose(a, b + d) - compose(a, b - d)
        diff[2] = wrap_angle(diff[2])
        num_b[:, i] = diff / (2 * eps)
    np.testing.assert_allclose(j_a, num_a, atol=1e-5)
    np.testing.assert_allclose(j_b, num_b, atol=1e-5)


def test_relative_many_is_relative_row_by_row() -> None:
    rng = np.random.default_rng(7)
    a = rng.uniform(-5, 5, (20, 3))
    b = rng.uniform(-5, 5, (20, 3))
    many = relative_many(a, b)
    for k in range(20):
        assert many[k] == pytest.approx(relative(a[k], b[k]), abs=1e-12)
