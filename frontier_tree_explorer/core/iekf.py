"""The loop constraint (eq. 4) and the iterated EKF update of a loop's actual edges (§3.2).

The state is the stack of the loop's actual edges in their STORED direction,
``x = [tr_1, ..., tr_n]`` of shape ``(3 n,)``, with the prior covariance
``P = blockdiag(P_1, ..., P_n)``. Edge ``k`` enters the loop as ``e_k = tr_k`` or, when it is
traversed against its stored direction, as ``e_k = (-) tr_k``. The constraint (eq. 4) is

    h(x) = e_1 (+) e_2 (+) ... (+) e_n (+) z = 0  (the identity pose),

where the loop runs from node ``i`` along the edges to node ``i'`` (so ``e_1 (+) ... (+) e_n`` is
the pose of ``i'`` in ``i``'s frame) and ``z`` is the loop-closing observation: the pose of ``i``
in ``i'``'s frame, from scan matching. Its covariance is ``R = 0`` (the paper sets it to the zero
matrix), so the update makes the constraint hold exactly. Iterated EKF in its Gauss-Newton form
(ref. 28, Bell & Cathey 1993)::

    H_i     = dh/dx at x_i
    K_i     = P H_i^T (H_i P H_i^T + R)^-1
    x_{i+1} = x_0 + K_i (0 - h(x_i) - H_i (x_0 - x_i))

With ``R = 0`` this converges to the minimiser of ``(x - x_0)^T P^-1 (x - x_0)`` subject to
``h(x) = 0``: the loop error is spread over the edges in proportion to their covariances, and an
edge whose covariance is zero does not move (its rows of ``K`` vanish). After the update every edge
of the loop gets the zero covariance (paper: "If the edge is updated once, its covariance becomes
the zero matrix and it acts on later loop-closing as a constraint").
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontier_tree_explorer.core.geometry import (
    as_pose,
    compose,
    compose_jacobians,
    inverse,
    wrap_angle,
)

_LOG = logging.getLogger(__name__)

# H P H^T with a condition number above this is treated as singular and pseudo-inverted.
_MAX_CONDITION = 1e12


@dataclasses.dataclass
class LoopCorrection:
    """The result of ``correct_loop``: the corrected edges in their stored direction."""

    transforms: list[NDArray[np.float64]]  # (3,) each
    covariances: list[NDArray[np.float64]]  # (3, 3) each; zero after an applied update
    residual_before: NDArray[np.float64]  # (3,) h(x_0), angle wrapped
    residual_after: NDArray[np.float64]  # (3,) h(x) after the update, angle wrapped
    iterations: int  # IEKF iterations run (0 when not applied)
    applied: bool = True  # False: all covariances zero (H P H^T = 0), edges returned unchanged


def inverse_jacobian(a: ArrayLike) -> NDArray[np.float64]:
    """Return the (3, 3) Jacobian of ``inverse(a)`` with respect to ``a``."""
    x, y, t = np.asarray(a, dtype=float)
    c, s = np.cos(t), np.sin(t)
    return np.array([[-c, -s, s * x - c * y], [s, -c, c * x + s * y], [0.0, 0.0, -1.0]])


def _oriented(transforms: NDArray[np.float64], reversed_flags: Sequence[bool]) -> list:
    """Return the edges as they enter the loop, ``e_k = tr_k`` or ``(-) tr_k``."""
    return [inverse(t) if r else t for t, r in zip(transforms, reversed_flags, strict=True)]


def loop_residual(
    transforms: Sequence[ArrayLike], reversed_flags: Sequence[bool], z: ArrayLike
) -> NDArray[np.float64]:
    """Return ``h(x) = e_1 (+) ... (+) e_n (+) z`` (eq. 4), shape (3,), angle wrapped."""
    x = np.array([as_pose(t) for t in transforms]).reshape(-1, 3)
    out = np.zeros(3)
    for e in _oriented(x, reversed_flags):
        out = compose(out, e)
    return compose(out, as_pose(z))  # eq. 4: h(tr) = tr_1 (+) ... (+) tr_n (+) z


def loop_jacobian(
    transforms: Sequence[ArrayLike], reversed_flags: Sequence[bool], z: ArrayLike
) -> NDArray[np.float64]:
    """Return ``dh/dx`` (3, 3 n) of eq. 4 with respect to the stored edges ``x``."""
    x = np.array([as_pose(t) for t in transforms]).reshape(-1, 3)
    es = _oriented(x, reversed_flags)
    n = len(es)
    # prefix[k] = e_1 (+) ... (+) e_k (prefix[0] = identity); suffix[k] = e_{k+1} (+) ... (+) z.
    prefix = [np.zeros(3)]
    for e in es:
        prefix.append(compose(prefix[-1], e))
    suffix = [as_pose(z)] * (n + 1)
    for k in range(n - 1, -1, -1):
        suffix[k] = compose(es[k], suffix[k + 1])
    H = np.zeros((3, 3 * n))
    for k in range(n):
        # h = prefix[k] (+) (e_k (+) suffix[k+1]): chain rule through both compositions.
        _, j_outer = compose_jacobians(prefix[k], suffix[k])
        j_e, _ = compose_jacobians(es[k], suffix[k + 1])
        j = j_outer @ j_e
        if reversed_flags[k]:
            j = j @ inverse_jacobian(x[k])
        H[:, 3 * k : 3 * k + 3] = j
    return H


def _wrap_state(x: NDArray[np.float64]) -> NDArray[np.float64]:
    out = x.copy()
    out[2::3] = wrap_angle(out[2::3])
    return out


def correct_loop(
    transforms: Sequence[ArrayLike],
    covariances: Sequence[ArrayLike],
    reversed_flags: Sequence[bool],
    z: ArrayLike,
    *,
    iterations: int = 10,
    tol: float = 1e-9,
) -> LoopCorrection:
    """Correct the actual edges of one loop so that the constraint of eq. 4 holds (IEKF, R = 0).

    ``transforms`` are the (3,) edges in their stored direction, ``covariances`` their (3, 3)
    covariances, ``reversed_flags[k]`` True where edge ``k`` is traversed against its stored
    direction, ``z`` (3,) the pose of the loop's first node in the frame of its last node.
    Iterates until the state step is below ``tol`` or ``iterations`` are spent.

    ``S = H P H^T`` is solved directly when well conditioned; when it is rank deficient (e.g.
    only some components of the edges are uncertain) the pseudo-inverse gives the least-squares
    correction in the directions that can move and the residual keeps the rest. When ``S`` is
    zero (every covariance zero) nothing can move: the edges are returned unchanged with
    ``applied=False`` and their covariances kept.
    """
    n = len(transforms)
    if not (len(covariances) == len(reversed_flags) == n) or n == 0:
        msg = (
            f'correct_loop needs as many covariances and flags as transforms (>= 1), got '
            f'{n}, {len(covariances)}, {len(reversed_flags)}'
        )
        raise ValueError(msg)
    flags = [bool(r) for r in reversed_flags]
    x0 = np.concatenate([as_pose(t) for t in transforms])
    covs = [np.asarray(c, dtype=float).reshape(3, 3) for c in covariances]
    P = np.zeros((3 * n, 3 * n))
    for k, c in enumerate(covs):
        P[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = c
    R = np.zeros((3, 3))  # the paper: the observation covariance is the zero matrix

    def h(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return loop_residual(x.reshape(n, 3), flags, z)

    residual_before = h(x0)
    H0 = loop_jacobian(x0.reshape(n, 3), flags, z)
    if not np.any(H0 @ P @ H0.T):
        _LOG.debug('correct_loop: every edge has zero covariance; loop left unchanged')
        return LoopCorrection(
            [x0[3 * k : 3 * k + 3].copy() for k in range(n)],
            [c.copy() for c in covs],
            residual_before,
            residual_before.copy(),
            0,
            applied=False,
        )

    x = x0.copy()
    done = 0
    for i in range(iterations):
        H = H0 if i == 0 else loop_jacobian(x.reshape(n, 3), flags, z)
        S = H @ P @ H.T + R
        # innovation 0 - h(x_i) - H_i (x_0 - x_i); angle components wrapped
        innovation = -h(x) - H @ _wrap_state(x0 - x)
        singular_values = np.linalg.svd(S, compute_uv=False)  # descending, >= 0
        if singular_values[-1] * _MAX_CONDITION > singular_values[0]:  # cond(S) < limit
            K = np.linalg.solve(S, H @ P).T  # = P H^T S^-1 (S and P symmetric)
        else:
            K = P @ H.T @ np.linalg.pinv(S, rcond=1.0 / _MAX_CONDITION, hermitian=True)
        x_next = _wrap_state(x0 + K @ innovation)
        step = float(np.linalg.norm(_wrap_state(x_next - x)))
        x = x_next
        done = i + 1
        if step < tol:
            break

    out = [x[3 * k : 3 * k + 3].copy() for k in range(n)]
    for k, c in enumerate(covs):
        if not np.any(c):  # zero covariance: fixed exactly, undo any rounding of the update
            out[k] = x0[3 * k : 3 * k + 3].copy()
    return LoopCorrection(
        out,
        [np.zeros((3, 3)) for _ in range(n)],
        residual_before,
        loop_residual(out, flags, z),
        done,
        applied=True,
    )
