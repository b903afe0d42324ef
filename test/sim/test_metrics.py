"""Tests of sim/metrics.py: coverage, free-space IoU and cell agreement against ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frontier_tree_explorer.core.geometry import transform_points
from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN, LocalGrid
from frontier_tree_explorer.sim.maps import IMAGE_FREE, IMAGE_OCCUPIED, from_image_state
from frontier_tree_explorer.sim.metrics import (
    cell_agreement,
    coverage,
    ground_truth_grid,
    map_iou,
    rigid_fit,
    states_on_ground_truth,
)

RES = 0.1


@pytest.fixture
def gt():
    """A 2 x 1.2 m room (20 x 12 free cells) inside a 0.1 m wall, origin at (1, -1)."""
    state = np.full((14, 22), IMAGE_OCCUPIED, dtype=np.int8)
    state[1:13, 1:21] = IMAGE_FREE
    return from_image_state(state, RES, (1.0, -1.0, 0.0))


def resample(gt, pose, shape=(40, 40), origin=(-2.0, -2.0)) -> LocalGrid:
    """Build a final map in a frame at ``pose`` (world) by sampling the GT at its cell centres."""
    grid = LocalGrid(np.zeros(shape, dtype=np.float32), RES, np.array(origin))
    rows, cols = np.indices(shape)
    centres = grid.cell_to_world(np.column_stack([rows.ravel(), cols.ravel()]))
    world = transform_points(pose, centres)
    cells = gt.world_to_cell(world)
    ok = gt.inside(cells)
    lo = np.zeros(len(world), dtype=np.float32)
    lo[ok] = np.where(gt.free[cells[ok, 0], cells[ok, 1]], -3.0, 3.0)
    grid.log_odds = lo.reshape(shape)
    return grid


def test_ground_truth_itself_scores_one(gt) -> None:
    final = ground_truth_grid(gt)
    mask = gt.free.copy()
    assert coverage(final, np.zeros(3), gt, mask) == 1.0
    assert map_iou(final, np.zeros(3), gt) == 1.0
    assert cell_agreement(final, np.zeros(3), gt) == 1.0


def test_empty_map_scores_zero(gt) -> None:
    final = LocalGrid.empty(5.0, RES)
    assert coverage(final, np.zeros(3), gt, gt.free) == 0.0
    assert map_iou(final, np.zeros(3), gt) == 0.0
    assert cell_agreement(final, np.zeros(3), gt) == 0.0


def test_half_known_map(gt) -> None:
    final = ground_truth_grid(gt)
    final.log_odds[:, 11:] = 0.0  # unknown from x = 2.1 m on: 10 of 20 free columns remain
    assert coverage(final, np.zeros(3), gt, gt.free) == pytest.approx(0.5)
    assert map_iou(final, np.zeros(3), gt) == pytest.approx(0.5)
    assert cell_agreement(final, np.zeros(3), gt) == 1.0
    # the reachable mask restricts the denominator: only the known half
    mask = np.zeros_like(gt.free)
    mask[1:13, 1:11] = True
    assert coverage(final, np.zeros(3), gt, mask) == 1.0


def test_wrong_cells_lower_agreement_and_iou(gt) -> None:
    final = ground_truth_grid(gt)
    final.log_odds[0, :] = -3.0  # the south wall (22 cells) mapped free
    final.log_odds[6, 5:9] = 3.0  # 4 free cells mapped occupied
    known = 14 * 22
    assert cell_agreement(final, np.zeros(3), gt) == pytest.approx((known - 26) / known)
    assert map_iou(final, np.zeros(3), gt) == pytest.approx((240 - 4) / (240 + 22))
    assert coverage(final, np.zeros(3), gt, gt.free) == pytest.approx(236 / 240)
    # a wall mapped one cell off agrees within a tolerance of one cell
    shifted = ground_truth_grid(gt)
    shifted.log_odds[1, 1:21] = 3.0
    assert cell_agreement(shifted, np.zeros(3), gt) < 1.0
    assert cell_agreement(shifted, np.zeros(3), gt, tolerance_cells=1) == 1.0


POSES = [[1.5, 0.2, math.pi / 2], [2.0, -0.5, -math.pi], [2.1, -0.3, 0.0]]


@pytest.mark.parametrize('pose', POSES)
def test_map_pose_in_world_is_honoured(gt, pose: list[float]) -> None:
    final = resample(gt, np.array(pose))
    assert coverage(final, pose, gt, gt.free) == pytest.approx(1.0)
    assert map_iou(final, pose, gt) == pytest.approx(1.0)
    assert cell_agreement(final, pose, gt) == pytest.approx(1.0)
    wrong = np.array(pose) + [0.5, 0.0, 0.0]
    assert map_iou(final, wrong, gt) < 0.8


def test_states_on_ground_truth_outside_is_unknown(gt) -> None:
    final = LocalGrid(np.full((2, 2), -3.0, dtype=np.float32), RES, np.array([1.0, -1.0]))
    final.log_odds[1, 1] = 3.0
    states = states_on_ground_truth(final, np.zeros(3), gt)
    assert states[0, 0] == FREE and states[1, 1] == OCCUPIED
    assert states[0, 2] == UNKNOWN and states[2, 0] == UNKNOWN
    assert np.count_nonzero(states != UNKNOWN) == 4


def test_mappable_free_leaves_out_a_slit_no_beam_reaches() -> None:
    """A slit behind a thin wall, joined to the room only diagonally, cannot be seen."""
    from frontier_tree_explorer.core.config import ExplorerConfig
    from frontier_tree_explorer.sim.maps import reachable_free
    from frontier_tree_explorer.sim.metrics import mappable_free

    state = np.full((34, 36), IMAGE_OCCUPIED, dtype=np.int8)
    state[1:31, 1:31] = IMAGE_FREE  # a 3 x 3 m room; column 31 and row 31 are its walls
    state[2:31, 32:34] = IMAGE_FREE  # the slit behind the room's 0.1 m wall
    state[31, 31] = IMAGE_FREE  # links corner cell (30, 30) to slit cell (30, 32) diagonally
    gt = from_image_state(state, RES)
    start = np.array([1.5, 1.5, 0.0])
    cfg = ExplorerConfig()
    connected = reachable_free(gt, start[:2], cfg.robot.radius) & gt.free
    mappable = mappable_free(gt, start, cfg)
    slit = np.zeros(gt.shape, dtype=bool)
    slit[2:31, 32:34] = True
    assert connected[slit].all()  # 8-connected through the corner: the old definition counted it
    assert not mappable[slit].any()
    room = np.zeros(gt.shape, dtype=bool)
    room[1:31, 1:31] = True
    assert mappable[room].all()  # every cell of the room is seen from somewhere


def test_mappable_cells_are_those_ray_cast_scans_cross() -> None:
    """``_look_from`` marks the cells that casting each beam and inserting the scan marks."""
    from frontier_tree_explorer.core.config import ExplorerConfig
    from frontier_tree_explorer.core.grid import beam_cells
    from frontier_tree_explorer.sim.metrics import VIEWPOINT_BEAMS, _look_from
    from frontier_tree_explorer.sim.world import Simulator

    state = np.full((60, 90), IMAGE_OCCUPIED, dtype=np.int8)
    state[1:59, 1:89] = IMAGE_FREE  # a 8.8 x 5.8 m room (0.1 m cells), larger than ...
    state[20:24, 30:33] = IMAGE_OCCUPIED  # ... a pillar's shadow and ...
    state[35, 50:80] = IMAGE_OCCUPIED  # ... a wall's, and a diagonal wall
    for k in range(12):
        state[5 + k, 60 + k] = IMAGE_OCCUPIED
    gt = from_image_state(state, RES)
    cfg = ExplorerConfig().replace(scan__max_range=4.0)  # some beams end in free space
    viewpoints = np.array([[10, 10], [30, 45], [50, 85], [40, 60]])
    fast = np.zeros(gt.shape, dtype=bool)
    beams = beam_cells(gt.resolution, cfg.scan.max_range, VIEWPOINT_BEAMS)
    _look_from(gt, fast, viewpoints, beams)
    sim = Simulator(gt, cfg, np.array([0.5, 0.5, 0.0]))
    seen = LocalGrid(np.zeros(gt.shape, dtype=np.float32), gt.resolution, np.zeros(2))
    angles = np.linspace(-np.pi, np.pi, VIEWPOINT_BEAMS, endpoint=False)
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for origin in gt.cell_to_world(viewpoints):
        ranges = sim.cast_rays(np.repeat(origin[None], len(angles), 0), angles, 4.0)
        hit = np.isfinite(ranges)
        ends = origin + np.where(hit, ranges, 4.0)[:, None] * directions
        seen.insert_scan(origin, ends[hit], ends[~hit], log_odds_free=-1.0,
                         log_odds_occupied=0.0, log_odds_min=-np.inf, log_odds_max=0.0)
    cast = seen.log_odds < 0
    assert cast.sum() > 1000 and not cast.all()
    np.testing.assert_array_equal(fast, cast)


def test_rigid_fit_finds_the_transform_and_ignores_a_far_point() -> None:
    rng = np.random.default_rng(0)
    source = rng.uniform(-5.0, 5.0, (20, 2))
    truth = np.array([1.0, -2.0, 0.3])
    target = transform_points(truth, source)
    np.testing.assert_allclose(rigid_fit(source, target), truth, atol=1e-9)
    target[0] += [3.0, 0.0]  # one node 3 m off
    np.testing.assert_allclose(rigid_fit(source, target), truth, atol=1e-9)
    np.testing.assert_array_equal(rigid_fit(source[:1], target[:1]), np.zeros(3))
