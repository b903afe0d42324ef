"""Tests of the loop constraint (eq. 4) and the IEKF edge update (§3.2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from frontier_tree_explorer.core.geometry import (
    compose,
    compose_many,
    inverse,
    relative,
    wrap_angle,
)
from frontier_tree_explorer.core.iekf import (
    correct_loop,
    inverse_jacobian,
    loop_jacobian,
    loop_residual,
)

# A square loop: node i at the origin, around a 2 m square, back to i' near i.
SQUARE = [
    np.array([0.0, 0.0, 0.0]),
    np.array([2.0, 0.0, np.pi / 2]),
    np.array([2.0, 2.0, np.pi]),
    np.array([0.0, 2.0, -np.pi / 2]),
    np.array([0.3, 0.1, 0.2]),  # i', the revisit of i
]
TRUE_EDGES = [relative(SQUARE[k], SQUARE[k + 1]) for k in range(4)]
Z_TRUE = relative(SQUARE[4], SQUARE[0])  # pose of i in the frame of i'
NOISE = [
    np.array([0.08, -0.05, 0.03]),
    np.array([-0.04, 0.06, -0.02]),
    np.array([0.05, 0.02, 0.04]),
    np.array([-0.03, -0.07, 0.01]),
]
NOISY = [t + d for t, d in zip(TRUE_EDGES, NOISE, strict=True)]
FORWARD = [False] * 4
COV = np.diag([0.01, 0.01, 0.003])


def pose_diff(a, b) -> np.ndarray:
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[2] = wrap_angle(d[2])
    return d


def numeric_jacobian(transforms, flags, z, eps=1e-6) -> np.ndarray:
    x = np.concatenate(transforms)
    out = np.zeros((3, x.size))
    for k in range(x.size):
        step = np.zeros(x.size)
        step[k] = eps
        plus = loop_residual((x + step).reshape(-1, 3), flags, z)
        minus = loop_residual((x - step).reshape(-1, 3), flags, z)
        out[:, k] = pose_diff(plus, minus) / (2 * eps)
    return out


def brute_force(transforms, covariances, flags, z) -> list[np.ndarray]:
    """Minimise sum_k d_k^T P_k^-1 d_k subject to h(x) = 0 with SLSQP (P_k full rank)."""
    x0 = np.concatenate(transforms)
    info = [np.linalg.inv(c) for c in covariances]
    n = len(transforms)

    def cost(x):
        d = [pose_diff(x[3 * k : 3 * k + 3], x0[3 * k : 3 * k + 3]) for k in range(n)]
        return sum(dk @ ik @ dk for dk, ik in zip(d, info, strict=True))

    def constraint(x):
        return loop_residual(x.reshape(n, 3), flags, z)

    res = minimize(
        cost,
        x0,
        method='SLSQP',
        constraints=[{'type': 'eq', 'fun': constraint}],
        options={'ftol': 1e-14, 'maxiter': 500},
    )
    assert res.success, res.message
    return [res.x[3 * k : 3 * k + 3] for k in range(n)]


def test_truth_satisfies_the_constraint() -> None:
    np.testing.assert_allclose(loop_residual(TRUE_EDGES, FORWARD, Z_TRUE), 0.0, atol=1e-12)
    assert np.linalg.norm(loop_residual(NOISY, FORWARD, Z_TRUE)) > 0.05


def test_inverse_jacobian_matches_finite_differences() -> None:
    a = np.array([0.7, -1.3, 2.1])
    eps = 1e-6
    num = np.zeros((3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        num[:, k] = pose_diff(inverse(a + d), inverse(a - d)) / (2 * eps)
    np.testing.assert_allclose(inverse_jacobian(a), num, atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(
    poses=st.lists(
        st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-np.pi + 0.01, np.pi - 0.01)),
        min_size=1,
        max_size=5,
    ),
    flags=st.lists(st.booleans(), min_size=5, max_size=5),
    z=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
)
def test_loop_jacobian_matches_finite_differences(poses, flags, z) -> None:
    transforms = [np.array(p) for p in poses]
    f = flags[: len(transforms)]
    np.testing.assert_allclose(
        loop_jacobian(transforms, f, z), numeric_jacobian(transforms, f, z), atol=1e-6
    )


def test_square_loop_error_is_removed() -> None:
    out = correct_loop(NOISY, [COV] * 4, FORWARD, Z_TRUE)
    assert out.applied
    assert 1 <= out.iterations <= 10
    np.testing.assert_allclose(out.residual_before, loop_residual(NOISY, FORWARD, Z_TRUE))
    assert np.linalg.norm(out.residual_after) < 1e-9
    assert np.linalg.norm(loop_residual(out.transforms, FORWARD, Z_TRUE)) < 1e-9
    for c in out.covariances:  # updated once: zero covariance
        np.testing.assert_array_equal(c, np.zeros((3, 3)))
    # the corrected edges are closer to the truth than the noisy ones (in total)
    before = sum(np.linalg.norm(pose_diff(n, t)) for n, t in zip(NOISY, TRUE_EDGES, strict=True))
    after = sum(
        np.linalg.norm(pose_diff(c, t)) for c, t in zip(out.transforms, TRUE_EDGES, strict=True)
    )
    assert after < before


def test_matches_brute_force_weighted_least_squares() -> None:
    covs = [COV, 4 * COV, np.diag([0.02, 0.005, 0.001]), 0.5 * COV]
    flags = [False, True, False, True]
    stored = [inverse(t) if r else t for t, r in zip(NOISY, flags, strict=True)]
    out = correct_loop(stored, covs, flags, Z_TRUE)
    expected = brute_force(stored, covs, flags, Z_TRUE)
    for got, want in zip(out.transforms, expected, strict=True):
        np.testing.assert_allclose(pose_diff(got, want), 0.0, atol=1e-6)


def test_zero_covariance_edge_does_not_move() -> None:
    covs = [COV, np.zeros((3, 3)), COV, COV]
    out = correct_loop(NOISY, covs, FORWARD, Z_TRUE)
    assert np.linalg.norm(out.residual_after) < 1e-9
    np.testing.assert_array_equal(out.transforms[1], NOISY[1])
    for k in (0, 2, 3):
        assert np.linalg.norm(pose_diff(out.transforms[k], NOISY[k])) > 1e-3


def test_edge_with_ten_times_the_covariance_takes_most_of_the_correction() -> None:
    covs = [COV, COV, 10 * COV, COV]
    out = correct_loop(NOISY, covs, FORWARD, Z_TRUE)
    moves = [np.linalg.norm(pose_diff(c, n)) for c, n in zip(out.transforms, NOISY, strict=True)]
    assert moves[2] > 0.5 * sum(moves)
    assert all(moves[2] > 3 * moves[k] for k in (0, 1, 3))


def test_single_free_edge_takes_the_unique_solution_reversed_or_not() -> None:
    zero = np.zeros((3, 3))
    for free in range(4):
        for flags in ([False] * 4, [True, False, True, False], [True] * 4):
            stored = [inverse(t) if r else t for t, r in zip(NOISY, flags, strict=True)]
            covs = [COV if k == free else zero for k in range(4)]
            out = correct_loop(stored, covs, flags, Z_TRUE)
            # e_free = (e_1 (+) ... e_{free-1})^-1 (+) (e_{free+1} (+) ... (+) z)^-1
            es = list(NOISY)
            before = compose_many(es[:free])
            after = compose(compose_many(es[free + 1 :]), Z_TRUE)
            e_free = compose(inverse(before), inverse(after))
            want = inverse(e_free) if flags[free] else e_free
            np.testing.assert_allclose(pose_diff(out.transforms[free], want), 0.0, atol=1e-9)
            for k in range(4):  # returned in the stored direction; fixed edges unchanged
                if k != free:
                    np.testing.assert_array_equal(out.transforms[k], stored[k])


def test_all_zero_covariances_leave_the_loop_unchanged() -> None:
    covs = [np.zeros((3, 3))] * 4
    out = correct_loop(NOISY, covs, FORWARD, Z_TRUE)
    assert not out.applied and out.iterations == 0
    for got, want in zip(out.transforms, NOISY, strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(out.residual_after, out.residual_before)


def test_rank_deficient_covariance_fixes_what_it_can() -> None:
    # only the translations are uncertain: the heading error of the loop cannot be removed
    covs = [np.diag([0.01, 0.01, 0.0])] * 4
    out = correct_loop(NOISY, covs, FORWARD, Z_TRUE)
    assert out.applied
    np.testing.assert_allclose(out.residual_after[:2], 0.0, atol=1e-9)
    assert out.residual_after[2] == pytest.approx(out.residual_before[2], abs=1e-12)
    for got, want in zip(out.transforms, NOISY, strict=True):
        assert got[2] == pytest.approx(want[2], abs=1e-12)


def test_angles_are_wrapped_across_pi() -> None:
    # a loop whose headings sit at +-pi: noise pushes them across the cut
    poses = [
        np.array([0.0, 0.0, np.pi - 0.01]),
        np.array([-2.0, 0.0, -np.pi + 0.02]),
        np.array([-2.0, -2.0, np.pi - 0.03]),
    ]
    true = [relative(poses[0], poses[1]), relative(poses[1], poses[2])]
    z = relative(poses[2], poses[0])
    noisy = [true[0] + [0.05, 0.0, 0.04], true[1] + [0.0, -0.05, -0.04]]
    out = correct_loop(noisy, [COV, COV], [False, False], z)
    assert np.linalg.norm(out.residual_after) < 1e-9
    for t in out.transforms:
        assert -np.pi < t[2] <= np.pi


def test_mismatched_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match='as many'):
        correct_loop(NOISY, [COV] * 3, FORWARD, Z_TRUE)
    with pytest.raises(ValueError, match='as many'):
        correct_loop([], [], [], Z_TRUE)


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(2, 6),
    seed=st.integers(0, 2**32 - 1),
)
def test_random_loops_are_closed(n, seed) -> None:
    rng = np.random.default_rng(seed)
    poses = [np.array([0.0, 0.0, 0.0])]
    for _ in range(n):
        poses.append(compose(poses[-1], [rng.uniform(0.5, 3.0), rng.uniform(-1, 1), rng.normal()]))
    true = [relative(poses[k], poses[k + 1]) for k in range(n)]
    z = relative(poses[-1], poses[0])
    flags = list(rng.random(n) < 0.5)
    noisy = [t + rng.normal(scale=[0.05, 0.05, 0.02]) for t in true]
    stored = [inverse(t) if r else t for t, r in zip(noisy, flags, strict=True)]
    covs = []
    for _ in range(n):
        a = rng.normal(size=(3, 3)) * 0.1
        covs.append(a @ a.T + np.eye(3) * 1e-3)
    out = correct_loop(stored, covs, flags, z)
    assert out.applied
    assert np.linalg.norm(out.residual_after) < 1e-8
