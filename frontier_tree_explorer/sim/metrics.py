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

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN, LocalGrid, beam_cells
from frontier_tree_explorer.sim.maps import GroundTruthMap, reachable_free

# mappable_free: sensor positions on a coarse lattice over the robot's region [m], then on a fine
# one within REFINE_DISTANCE of the cells the coarse pass did not see; beams per position
# (0.25 deg: 3.5 cm apart at 8 m, below the 5 cm cells of most maps)
COARSE_SPACING = 1.0
FINE_SPACING = 0.25
REFINE_DISTANCE = 2.0  # [m]
VIEWPOINT_BEAMS = 1440


def mappable_free(
    gt: GroundTruthMap, start_pose: ArrayLike, config: ExplorerConfig
) -> NDArray[np.bool_]:
    """Return the ``(rows, cols)`` free cells a robot starting at ``start_pose`` can map.

    These are the cells coverage is counted on: the free cells of the start's free component
    (``maps.reachable_free``) that a beam of the scanners' range reaches from somewhere the
    robot can stand (the start's component of cells with clearance > ``robot.radius``, sampled
    every ``COARSE_SPACING``, then every ``FINE_SPACING`` near the cells that missed). Free
    cells no beam can reach (a slit behind a thin wall, the inside of a cupboard seen only
    through a gap) are not counted: no explorer could map them.
    """
    start = np.asarray(start_pose, dtype=float).reshape(3)
    connected = reachable_free(gt, start[:2], config.robot.radius) & gt.free
    labels, _ = ndimage.label(gt.clearance() > config.robot.radius)
    r, c = gt.world_to_cell(start[None, :2])[0]
    region = np.argwhere(labels == labels[r, c])
    seen = np.zeros(gt.shape, dtype=bool)
    beams = beam_cells(gt.resolution, config.scan.max_range, VIEWPOINT_BEAMS)
    _look_from(gt, seen, _on_lattice(region, COARSE_SPACING, gt), beams)
    unseen = connected & ~seen
    if unseen.any():
        near = ndimage.distance_transform_edt(~unseen) * gt.resolution <= REFINE_DISTANCE
        fine = _on_lattice(region, FINE_SPACING, gt)
        _look_from(gt, seen, fine[near[fine[:, 0], fine[:, 1]]], beams)
    return connected & seen


def _on_lattice(cells: NDArray[np.int64], spacing: float, gt: GroundTruthMap) -> NDArray[np.int64]:
    """The ``(K, 2)`` cells of ``cells`` on a lattice of ``spacing`` [m]."""
    step = max(1, int(round(spacing / gt.resolution)))
    return cells[(cells[:, 0] % step == 0) & (cells[:, 1] % step == 0)]


def _look_from(
    gt: GroundTruthMap,
    seen: NDArray[np.bool_],
    viewpoints: NDArray[np.int64],
    beams: tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.bool_]],
) -> None:
    """Set in ``seen`` (rows, cols) every cell a 360 degree scan from ``viewpoints`` crosses.

    ``viewpoints`` (K, 2) are ``[row, col]`` cells, the scans taken at their centres, so every
    beam crosses the same cells relative to its viewpoint's (``beams``, from ``grid.beam_cells``):
    a beam marks its cells up to the first wall cell, or to the scanners' range. The cells
    that ray-casting each scan (``Simulator.cast_rays``) and inserting it
    (``LocalGrid.insert_scan``) mark, but the 1440 beams are traced once, not at each of the
    thousand viewpoints of a building (3.9 s of a hall run's scoring before).
    """
    beam_rows, beam_cols, in_range = beams
    rows, cols = gt.shape
    # the walls on a lattice with a border as wide as a beam is long (so that a beam's cells
    # are the viewpoint's flat index plus fixed offsets), followed by as many cells all wall,
    # where the offsets of a beam's cells past the range point
    pad = int(max(np.abs(beam_rows).max(), np.abs(beam_cols).max())) + 1
    wide = cols + 2 * pad
    walls = np.pad(gt.occupied, pad, constant_values=True).ravel()
    walls = np.concatenate([walls, np.ones(walls.size, dtype=bool)])
    offsets = np.where(in_range, beam_rows * wide + beam_cols, walls.size // 2)
    along = np.arange(offsets.shape[1])[None, :]
    marked = np.zeros(walls.size, dtype=bool)
    for r0, c0 in viewpoints:
        cells = offsets + ((r0 + pad) * wide + c0 + pad)
        first = np.argmax(walls[cells], axis=1)  # every beam ends past the range: on a wall
        marked[cells[along < first[:, None]]] = True
    inner = marked[: walls.size // 2].reshape(rows + 2 * pad, wide)
    seen |= inner[pad:pad + rows, pad:pad + cols]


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


def rigid_fit(
    source: ArrayLike, target: ArrayLike, *, trim: float = 3.0
) -> NDArray[np.float64]:
    """The rigid transform (3,) ``(x, y, theta)`` that best maps ``source`` (N, 2) onto
    ``target`` (N, 2) points [m]: least squares (Kabsch), then once more on the points whose
    residual is at most ``trim`` times the median, so that a few far-off nodes do not turn it.

    Written here: scipy's ``Rotation.align_vectors`` is for 3D rotations without translation.
    """
    src = np.asarray(source, dtype=float).reshape(-1, 2)
    dst = np.asarray(target, dtype=float).reshape(-1, 2)
    if len(src) < 2:
        return np.zeros(3)
    keep = np.ones(len(src), dtype=bool)
    for _ in range(2):
        a, b = src[keep], dst[keep]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        h = (a - ca).T @ (b - cb)  # cross-covariance (2, 2)
        theta = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
        c, s = np.cos(theta), np.sin(theta)
        rot = np.array([[c, -s], [s, c]])
        shift = cb - rot @ ca
        residual = np.hypot(*(src @ rot.T + shift - dst).T)
        keep = residual <= trim * max(float(np.median(residual)), 1e-9)
    return np.array([shift[0], shift[1], theta])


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
