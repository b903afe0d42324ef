"""A loop-closing match counts only the pairs on wall faces turned the same way (eq. 3).

On the hall, DFS start 6 (max_bhattacharyya 0.3) stood outside a room at node 26 and inside it
at node 43, 3.9 m apart: the only wall both scans held was the room's wall, its outer face in
one and its inner face in the other. ICP slid one face onto the other (0.21 m off), the inner
face's dense near points filled eq. 3's count (0.98 over the smaller cloud), the loop closed
0.24 m wrong and the robot, lost by 1.5-2 m, ended stuck at coverage 0.75.
"""

from __future__ import annotations

import numpy as np
import pytest

from frontier_tree_explorer.core import scan_matching as sm
from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.explorer import Explorer
from frontier_tree_explorer.core.geometry import relative
from frontier_tree_explorer.sim.maps import load_map
from frontier_tree_explorer.sim.runner import observe
from frontier_tree_explorer.sim.world import Simulator

OUTSIDE = (-9.281257, -7.336444, -1.066307)  # the true poses [m, m, rad] of the two nodes
INSIDE = (-5.524868, -8.413026, 0.847538)


@pytest.fixture(scope='module')
def hall():
    return load_map('hall')


def cloud_at(gt, pose) -> np.ndarray:
    """Both scanners' merged cloud (N, 2) [m] at ``pose``, as on arrival at a node."""
    config = ExplorerConfig()
    return observe(Simulator(gt, config, np.asarray(pose, dtype=float)), config).cloud


def test_two_faces_of_one_wall_are_no_loop_closing(hall):
    threshold = ExplorerConfig().loop_closing.min_matching_ratio
    outside, inside = cloud_at(hall, OUTSIDE), cloud_at(hall, INSIDE)
    truth = relative(np.asarray(OUTSIDE), np.asarray(INSIDE))
    plain = sm.match_scans(outside, inside, truth, both_clouds=True)
    assert plain.matching_ratio > threshold  # the failure: accepted...
    assert np.hypot(*(plain.transform[:2] - truth[:2])) > 0.15  # ...with one face on the other
    faces = sm.match_scans(outside, inside, truth, both_clouds=True, same_face_ratio=True)
    assert faces.matching_ratio < threshold


def test_a_revisit_on_one_side_of_the_wall_keeps_its_ratio(hall):
    threshold = ExplorerConfig().loop_closing.min_matching_ratio
    second = np.asarray(OUTSIDE) + np.array([-0.5, 0.0, 2.0])
    truth = relative(np.asarray(OUTSIDE), second)
    first, again = cloud_at(hall, OUTSIDE), cloud_at(hall, second)
    plain = sm.match_scans(first, again, truth, both_clouds=True)
    faces = sm.match_scans(first, again, truth, both_clouds=True, same_face_ratio=True)
    assert faces.matching_ratio > threshold
    assert faces.matching_ratio == pytest.approx(plain.matching_ratio, abs=0.02)
    assert np.hypot(*(faces.transform[:2] - truth[:2])) < 0.05


def test_the_explorer_rejects_the_two_faces_and_accepts_the_revisit(hall):
    config = ExplorerConfig().replace(**{'refine.enabled': False})
    outside, inside = np.asarray(OUTSIDE), np.asarray(INSIDE)
    second = outside + np.array([-0.5, 0.0, 2.0])
    first = cloud_at(hall, outside)
    with Explorer(config) as explorer:  # the loop-closing match of a node's stored cloud
        faces = explorer._match_points(first, cloud_at(hall, inside), relative(outside, inside))
        revisit = explorer._match_points(first, cloud_at(hall, second), relative(outside, second))
    assert faces is None
    assert revisit is not None
    assert np.hypot(*(revisit.transform[:2] - relative(outside, second)[:2])) < 0.05
