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
from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN, LocalGrid
from frontier_tree_explorer.sim.maps import GroundTruthMap, reachable_free
from frontier_tree_explorer.sim.world import Simulator

# mappable_free: sensor positions on a coarse lattice over the robot's region [m], then on a fine
# one within REFINE_DISTANCE of the cells the coarse pass did not see; beams per position
# (0.25 deg: 3.5 cm apart at 8 m, below the 5 cm cells of most maps)
COARSE_SPACING = 1.0
FINE_SPACING = 0.25
REFINE_DISTANCE = 2.0  # [m]
VIEWPOINT_BEAMS = 1440
VIEWPOINTS_PER_CAST = 64  # positions ray-cast together (one vectorised cast_rays call)


def mappable_free(
    gt: GroundTruthMap, start_pose: ArrayLike, config: ExplorerConfig
) -> NDArray[np.bool_]:
    """Return the ``(rows, cols)`` free cells a robot starting at ``start_pose`` can map.

    These are the cells coverage is counted on: the free cells of the start's free component
    (``maps.reachable_free``) that a beam of the scanners' range reaches from somewhere the
    robot can stand (the start's component of cells with clearance > ``robot.radius``, sampled
    every ``VIEWPOINT_SPACING``). Free cells no beam can reach (a slit behind a thin wall, the
    inside of a cupboard seen only through a gap) are not counted: no explorer could map them.
    """
    start = np.asarray(start_pose, dtype=float).reshape(3)
    connected = reachable_free(gt, start[:2], config.robot.radius) & gt.free
    labels, _ = ndimage.label(gt.clearance() > config.robot.radius)
    r, c = gt.world_to_cell(start[None, :2])[0]
    region = np.argwhere(labels == labels[r, c])
    sim = Simulator(gt, config, start)
    seen = LocalGrid(np.zeros(gt.shape, dtype=np.float32), gt.resolution,
                     np.asarray(gt.origin[:2], dtype=float).copy())
    _look_from(sim, seen, gt.cell_to_world(_on_lattice(region, COARSE_SPACING, gt)), config)
    unseen = connected & (seen.log_odds >= 0)
    if unseen.any():
        near = ndimage.distance_transform_edt(~unseen) * gt.resolution <= REFINE_DISTANCE
        fine = _on_lattice(region, FINE_SPACING, gt)
        _look_from(sim, seen, gt.cell_to_world(fine[near[fine[:, 0], fine[:, 1]]]), config)
    return connected & (seen.log_odds < 0)


def _on_lattice(cells: NDArray[np.int64], spacing: float, gt: GroundTruthMap) -> NDArray[np.int64]:
    """The ``(K, 2)`` cells of ``cells`` on a lattice of ``spacing`` [m]."""
    step = max(1, int(round(spacing / gt.resolution)))
    return cells[(cells[:, 0] % step == 0) & (cells[:, 1] % step == 0)]


def _look_from(
    sim: Simulator, seen: LocalGrid, viewpoints: NDArray[np.float64], config: ExplorerConfig
) -> None:
    """Mark in ``seen`` (log-odds < 0) every cell a 360 degree scan from ``viewpoints`` crosses."""
    angles = np.linspace(-np.pi, np.pi, VIEWPOINT_BEAMS, endpoint=False)
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    max_range = config.scan.max_range
    for i in range(0, len(viewpoints), VIEWPOINTS_PER_CAST):
        batch = viewpoints[i:i + VIEWPOINTS_PER_CAST]
        ranges = sim.cast_rays(
            np.repeat(batch, VIEWPOINT_BEAMS, axis=0), np.tile(angles, len(batch)), max_range
        ).reshape(len(batch), VIEWPOINT_BEAMS)
        for origin, beam in zip(batch, ranges, strict=True):
            hit = np.isfinite(beam)
            ends = origin + np.where(hit, beam, max_range)[:, None] * directions
            # only the free marks count: a cell any beam passes through is seen
            seen.insert_scan(origin, ends[hit], ends[~hit], log_odds_free=-1.0,
                             log_odds_occupied=0.0, log_odds_min=-np.inf, log_odds_max=0.0)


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
