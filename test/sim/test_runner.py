"""The headless loop end to end on the small bundled room, and its path helpers."""

from __future__ import annotations

import numpy as np
import pytest

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.sim.maps import load_map, start_poses
from frontier_tree_explorer.sim.runner import (
    SUMMARY_KEYS,
    run_exploration,
    split_path,
)


def test_split_path() -> None:
    path = np.column_stack([np.arange(0.0, 5.01, 0.5), np.zeros(11)])
    piece, rest = split_path(path, 2.0)
    assert piece[-1] == pytest.approx([2.0, 0.0])
    assert rest[0] == pytest.approx([2.0, 0.0]) and rest[-1] == pytest.approx([5.0, 0.0])
    whole, none = split_path(path, 10.0)
    assert len(whole) == len(path) and len(none) == 0
    # a piece always moves on by at least one waypoint, even with a zero length
    piece, rest = split_path(path, 0.0)
    assert len(piece) == 2 and len(rest) == len(path) - 1


@pytest.mark.parametrize('strategy', ['bfs', 'dfs', 'nearest'])
def test_small_room_is_explored_with_noise(strategy: str) -> None:
    gt = load_map('small_room')
    config = ExplorerConfig().replace(explore__strategy=strategy)
    assert config.sim.odometry_noise
    result = run_exploration(gt, config, start_poses(gt, 10, config.robot.radius)[0])
    s = result.summary
    assert set(s) == set(SUMMARY_KEYS)
    assert s['completed']
    assert s['coverage'] >= 0.95
    assert s['false_loop_closings'] == 0
    if strategy == 'bfs':
        assert s['local_maps_final'] == 1
    assert s['travel_distance_cells'] == pytest.approx(s['travel_distance_m'] / 0.05)
    assert len(s['local_maps_per_step']) == s['decisions']
