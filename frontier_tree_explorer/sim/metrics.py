"""Ground-truth metrics of a finished exploration's map: coverage, free-space IoU, cell agreement.

The final map is a ``LocalGrid`` in its own (root node's) frame; ``map_pose_in_world`` (3,) places
that frame in the ground truth's world frame. Every ground-truth cell centre is transformed into
the final grid and takes the state of the grid cell it falls in (nearest-neighbour lookup;
``UNKNOWN`` off the grid). All metrics are computed on the ground truth's cells.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN, LocalGrid
from frontier_tree_explorer.sim.maps import GroundTruthMap


def states_on_ground_truth(
    final: LocalGrid,
    map_pose_in_world: ArrayLike,
    gt: GroundTruthMap,
    free_probability: float = 0.35,
    occupied_probability: float = 0.65,
) -> NDArray[np.int8]:
    """Return the final map's state (``UNKNOWN``/``FREE``/``OCCUPIED``) at each GT cell centre.

    Shape ``(rows, cols)`` of the ground truth.
    """
    px, py, pth = np.asarray(map_pose_in_world, dtype=float).reshape(3)
    rows, cols = gt.shape
    xs = gt.origin[0] + (np.arange(cols) + 0.5) * gt.resolution - px  # (cols,)
    ys = gt.origin[1] + (np.arange(rows) + 0.5) * gt.resolution - py  # (rows,)
    c, s = np.cos(pth), np.sin(pth)
    # world -> map frame: R(-theta) (p - t)
    mx = c * xs[None, :] + s * ys[:, None]
    my = -s * xs[None, :] + c * ys[:, None]
    col = np.floor((mx - final.origin[0]) / final.resolution).astype(np.int64)
    row = np.floor((my - final.origin[1]) / final.resolution).astype(np.int64)
    frows, fcols = final.shape
    inside = (row >= 0) & (row < frows) & (col >= 0) & (col < fcols)
    states = final.states(free_probability, occupied_probability)
    out = np.full((rows, cols), UNKNOWN, dtype=np.int8)
    out[inside] = states[row[inside], col[inside]]
    return out


def coverage(
    final: LocalGrid,
    map_pose_in_world: ArrayLike,
    gt: GroundTruthMap,
    reachable_mask: NDArray[np.bool_],
    free_probability: float = 0.35,
) -> float:
    """Return the share of the reachable free GT cells (``reachable_mask``) the final map frees."""
    mask = np.asarray(reachable_mask, dtype=bool) & gt.free
    total = int(mask.sum())
    if total == 0:
        return 0.0
    states = states_on_ground_truth(final, map_pose_in_world, gt, free_probability)
    return float(np.count_nonzero(states[mask] == FREE)) / total


def map_iou(
    final: LocalGrid,
    map_pose_in_world: ArrayLike,
    gt: GroundTruthMap,
    free_probability: float = 0.35,
) -> float:
    """Return the IoU of free space, final map vs ground truth, over the ground truth's extent."""
    pred = states_on_ground_truth(final, map_pose_in_world, gt, free_probability) == FREE
    union = int(np.count_nonzero(pred | gt.free))
    if union == 0:
        return 0.0
    return float(np.count_nonzero(pred & gt.free)) / union


def cell_agreement(
    final: LocalGrid,
    map_pose_in_world: ArrayLike,
    gt: GroundTruthMap,
    free_probability: float = 0.35,
    occupied_probability: float = 0.65,
    *,
    tolerance_cells: int = 0,
) -> float:
    """Return the share of the final map's known cells (on the GT's extent) that the GT confirms.

    A cell the final map calls free agrees if the GT is free there, one it calls occupied if the
    GT is a wall there (unknown GT cells count as walls); with ``tolerance_cells`` > 0 a GT cell of
    the same kind within that many cells (chessboard distance) suffices, which forgives a wall
    mapped a cell off. 0.0 when the final map knows no GT cell.
    """
    states = states_on_ground_truth(
        final, map_pose_in_world, gt, free_probability, occupied_probability
    )
    gt_free, gt_occ = gt.free, gt.occupied
    if tolerance_cells > 0:
        square = np.ones((2 * tolerance_cells + 1,) * 2, dtype=bool)
        gt_free = ndimage.binary_dilation(gt_free, structure=square)
        gt_occ = ndimage.binary_dilation(gt_occ, structure=square)
    known_free = states == FREE
    known_occ = states == OCCUPIED
    known = int(np.count_nonzero(known_free | known_occ))
    if known == 0:
        return 0.0
    agree = np.count_nonzero(known_free & gt_free) + np.count_nonzero(known_occ & gt_occ)
    return float(agree) / known


def ground_truth_grid(gt: GroundTruthMap, log_odds: float = 4.0) -> LocalGrid:
    """Return the ground truth as a ``LocalGrid`` in the world frame (free and walls saturated)."""
    grid = np.where(gt.free, -log_odds, log_odds).astype(np.float32)
    return LocalGrid(grid, float(gt.resolution), np.asarray(gt.origin[:2], dtype=float).copy())
