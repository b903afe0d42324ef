"""The odometry noise model: covariance of an actual edge (``Edge+``) from the travelled path."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontier_tree_explorer.core.config import OdometryNoiseConfig
from frontier_tree_explorer.core.geometry import rotation_matrix


def edge_covariance(
    transform: ArrayLike, distance_m: float, turned_rad: float, noise: OdometryNoiseConfig
) -> NDArray[np.float64]:
    """Return the ``(3, 3)`` covariance of an odometry edge ``transform`` (x, y, theta).

    Variances grow linearly with the distance travelled ``distance_m`` [m] and the angle turned
    ``turned_rad`` [rad], as in the simulator: along-track ``(translation_per_m^2) d``, heading
    ``(rotation_per_m^2) d + (rotation_per_rad^2) |turned|``; a heading error integrated along a
    straight drive of length ``d`` adds ``d^2 var_theta / 3`` across track, correlated with
    heading by
    ``d var_theta / 2``. Expressed in the start node's frame (rotated to the travel direction).
    """
    t = np.asarray(transform, dtype=float)
    d = max(float(distance_m), float(np.hypot(t[0], t[1])))
    var_along = noise.translation_per_m**2 * d
    var_theta = noise.rotation_per_m**2 * d + noise.rotation_per_rad**2 * abs(float(turned_rad))
    var_across = var_along + d * d * var_theta / 3.0
    local = np.array(
        [
            [var_along, 0.0, 0.0],
            [0.0, var_across, d * var_theta / 2.0],
            [0.0, d * var_theta / 2.0, var_theta],
        ]
    )
    heading = float(np.arctan2(t[1], t[0])) if d > 1e-9 else 0.0
    rot = np.eye(3)
    rot[:2, :2] = rotation_matrix(heading)
    return rot @ local @ rot.T + 1e-12 * np.eye(3)
