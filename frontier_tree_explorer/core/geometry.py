"""SE(2) geometry: poses ``[x [m], y [m], theta [rad]]`` as arrays of shape ``(3,)``.

``compose`` is the paper's oplus (eq. 4): ``compose(a, b)`` is the pose ``b`` (given in
frame ``a``) expressed in the frame ``a`` is given in. Returned angles lie in ``(-pi, pi]``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Pose = NDArray[np.float64]


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles [rad] to ``(-pi, pi]`` (element-wise for arrays).

    A single float takes Python's float modulo, which rounds as ``np.mod`` does (the explorer
    and the simulator wrap one angle at a time, tens of thousands of times a run).
    """
    if isinstance(angle, float | int):
        return math.pi - ((math.pi - float(angle)) % (2.0 * math.pi))
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def as_pose(pose: ArrayLike) -> Pose:
    """Return ``pose`` as a float array of shape ``(3,)`` with its angle wrapped."""
    p = np.asarray(pose, dtype=float).reshape(3)
    return np.array([p[0], p[1], wrap_angle(p[2])])


def compose(a: ArrayLike, b: ArrayLike) -> Pose:
    """Return ``a (+) b``: pose ``b``, given in frame ``a``, expressed in ``a``'s parent frame."""
    ax, ay, at = np.asarray(a, dtype=float).tolist()
    bx, by, bt = np.asarray(b, dtype=float).tolist()
    c, s = math.cos(at), math.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(at + bt)])


def inverse(a: ArrayLike) -> Pose:
    """Return ``(-) a``, so that ``compose(a, inverse(a))`` is the identity."""
    x, y, t = np.asarray(a, dtype=float).tolist()
    c, s = math.cos(t), math.sin(t)
    return np.array([-c * x - s * y, s * x - c * y, wrap_angle(-t)])


def relative(a: ArrayLike, b: ArrayLike) -> Pose:
    """Return the pose of ``b`` in the frame of ``a`` (both given in one common frame)."""
    return compose(inverse(a), b)


def relative_many(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``relative`` row by row: the pose of each ``b[k]`` in the frame of ``a[k]``, both (K, 3)."""
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    b = np.asarray(b, dtype=float).reshape(-1, 3)
    d = b[:, :2] - a[:, :2]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.column_stack([
        c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], wrap_angle(b[:, 2] - a[:, 2])
    ])


def compose_jacobians(
    a: ArrayLike, b: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return ``(J_a, J_b)``, the ``(3, 3)`` Jacobians of ``compose(a, b)`` w.r.t. ``a``, ``b``."""
    at = float(np.asarray(a, dtype=float)[2])
    bx, by, _ = np.asarray(b, dtype=float)
    c, s = np.cos(at), np.sin(at)
    j_a = np.array([[1.0, 0.0, -s * bx - c * by], [0.0, 1.0, c * bx - s * by], [0.0, 0.0, 1.0]])
    j_b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return j_a, j_b


def compose_many(poses: list[ArrayLike] | NDArray[np.float64]) -> Pose:
    """Return ``p_1 (+) p_2 (+) ... (+) p_n`` (the identity for an empty sequence)."""
    out = np.zeros(3)
    for p in poses:
        out = compose(out, p)
    return out


def rotation_matrix(theta: float) -> NDArray[np.float64]:
    """Return the ``(2, 2)`` rotation matrix of angle ``theta`` [rad]."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def transform_points(pose: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Map ``(N, 2)`` points [m] given in frame ``pose`` into the frame ``pose`` is given in."""
    p = np.asarray(pose, dtype=float)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return pts @ rotation_matrix(p[2]).T + p[:2]
