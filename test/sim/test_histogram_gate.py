"""The direction histogram's candidate gate (eqs. 1, 2) on a cluttered hall: a revisit passes.

The paper's 0.12 rejected every revisit on nav2/depot (a hall of pillars and shelves: 0 of 150
sampled revisits within 1.5 m, and no accidental loop closing in 711 nodes of one DFS run);
the default is calibrated on the benchmark set (docs/RESULTS.md, twenty-seventh session).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_world import RES, room

from frontier_tree_explorer.core import scan_matching as sm
from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.sim.maps import IMAGE_OCCUPIED, from_image_state
from frontier_tree_explorer.sim.runner import observe
from frontier_tree_explorer.sim.world import Simulator

PAPER_THRESHOLD = 0.12


def pillar_hall(width: float = 20.0, height: float = 12.0, pillar: float = 0.3,
                spacing: float = 1.5, wall: float = 0.2):
    """test_world's ``room`` ``width`` x ``height`` [m] centred on the origin, with square
    pillars of side ``pillar`` [m] every ``spacing`` [m] (their lower left corners at
    ``-width / 2 + k spacing``, ``-height / 2 + k spacing``)."""
    hall = room(width, height, wall)
    state = hall.image_state.copy()
    n_t, side, step = round(wall / RES), round(pillar / RES), round(spacing / RES)
    rows, cols = state.shape
    for row in range(n_t + step, rows - n_t - side, step):
        for col in range(n_t + step, cols - n_t - side, step):
            state[row : row + side, col : col + side] = IMAGE_OCCUPIED
    return from_image_state(state, RES, hall.origin)


def histogram_at(gt, config: ExplorerConfig, pose: tuple[float, float, float]) -> np.ndarray:
    """The direction histogram of both scanners' merged cloud at ``pose`` [m, m, rad]."""
    return sm.direction_histogram(observe(Simulator(gt, config, pose), config).cloud)


@pytest.mark.parametrize(('first', 'second'), [
    ((1.4, 0.9, 0.0), (1.4, -0.1, 1.5)),
    ((2.9, 0.9, 0.3), (2.1, 0.9, -2.0)),
    ((-0.1, -0.6, 0.0), (0.6, -0.45, 2.5)),
])
def test_a_revisit_among_pillars_is_a_candidate_the_papers_threshold_rejects(first, second):
    config = ExplorerConfig()
    gt = pillar_hall()
    distances, _shifts = sm.search_histograms(
        histogram_at(gt, config, first), histogram_at(gt, config, second)[None, :]
    )
    assert PAPER_THRESHOLD < distances[0] < config.loop_closing.max_bhattacharyya
