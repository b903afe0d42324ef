"""``frontier-tree-demo``'s start pose and score (the DDS run itself: test/end_to_end)."""

import numpy as np
import pytest

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.sim.maps import load_map, start_poses
from frontier_tree_explorer.sim.runner import run_exploration
from frontier_tree_explorer.tools import demo


def test_the_start_moves_to_the_corner_of_its_cell_and_keeps_its_heading():
    gt = load_map('small_room')
    centre = np.array([gt.origin[0] + 64.5 * gt.resolution, gt.origin[1] + 10.5 * gt.resolution,
                       0.3])
    corner = demo.on_lattice(gt, centre)
    assert np.allclose(centre[:2] - corner[:2], gt.resolution / 2)
    assert corner[2] == 0.3
    assert np.array_equal(gt.world_to_cell(corner[:2]), gt.world_to_cell(centre[:2]))


def _saved_and_headless(gt, start, config, out):
    """Explore from ``start``; score the map as the explorer node saves it, and as the
    simulator scores it (drawn on the truth's lattice)."""
    run = run_exploration(gt, config, start)
    out.mkdir()
    run.explorer.global_map().save_map_server(
        out / 'map', free_thresh=config.grid.free_probability,
        occupied_thresh=config.grid.occupied_probability,
    )
    saved = demo.score(out, 'small_room', start, config.robot.radius)['coverage']
    return saved, run.summary['coverage']


@pytest.mark.slow
def test_a_map_saved_from_the_corner_scores_as_the_simulator_scores_it(tmp_path):
    gt = load_map('small_room')
    config = ExplorerConfig().replace(refine__workers=1)
    centre = start_poses(gt, k=1, robot_radius=config.robot.radius)[0]
    saved, headless = _saved_and_headless(gt, demo.on_lattice(gt, centre), config,
                                          tmp_path / 'corner')
    assert headless > 0.99
    assert saved == pytest.approx(headless, abs=2e-3)
    # from the cell's centre the saved map's cells straddle the truth's, and it scores lower
    saved, headless = _saved_and_headless(gt, centre, config, tmp_path / 'centre')
    assert saved < headless - 0.01
