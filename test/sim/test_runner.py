"""The headless loop end to end on the small bundled room, and its path helpers."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.explorer import Observation
from frontier_tree_explorer.core.geometry import compose, relative
from frontier_tree_explorer.sim import runner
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
    if strategy == 'nearest':
        assert np.isnan(result.true_pose_coverage)  # it keeps no nodes to place
        assert np.isnan(result.fitted_coverage)
    else:
        # the same scans at the true node poses: the room was seen whole
        assert result.true_pose_coverage >= 0.99
        assert result.fitted_coverage >= 0.99
    assert s['travel_distance_cells'] == pytest.approx(s['travel_distance_m'] / 0.05)
    assert len(s['local_maps_per_step']) == s['decisions']
    # the robot's estimate while exploring: at the start exact, then within a few centimetres
    # (the nearest-frontier baseline keeps odometry's estimate, and its drift)
    assert len(result.online_pose_errors) == s['decisions']
    assert result.online_pose_errors[0] == pytest.approx(0.0, abs=1e-9)
    assert max(result.online_pose_errors) < (0.5 if strategy == 'nearest' else 0.15)


def test_the_online_pose_error_places_the_estimate_by_the_start_pose() -> None:
    """The map frame lies in the odometry frame at (1, 0, 90 deg), so odometry (1, 2, 90 deg)
    is (2, 0, 0) on the map; the map frame is the true start (10, 5, 0): (12, 5) in the world."""

    class Estimate:
        def map_to_odom(self) -> np.ndarray:
            return np.array([1.0, 0.0, np.pi / 2])

    obs = Observation(np.zeros((0, 2)), np.zeros((0, 2)), np.array([1.0, 2.0, np.pi / 2]))
    start = np.array([10.0, 5.0, 0.0])
    error = runner._online_pose_error(Estimate(), obs, start, np.array([12.0, 5.3, 0.0]))
    assert error == pytest.approx(0.3)


@pytest.mark.parametrize('from_last_sibling', [True, False])
def test_bfs_closes_the_parents_loop_from_the_last_sibling(from_last_sibling: bool) -> None:
    """Start 7 of the small room: the root has two children; BFS visits both.

    With ``explore.induce_from_last_sibling`` the root's loop is closed on arrival at the second
    child, by matching there, and the robot does not drive back; without it the robot returns
    to the root for the induced loop closing (§4).
    """
    gt = load_map('small_room')
    config = ExplorerConfig().replace(explore__induce_from_last_sibling=from_last_sibling)
    reasons: list[str] = []
    result = run_exploration(
        gt, config, start_poses(gt, 10, config.robot.radius)[7],
        on_step=lambda _i, d: reasons.append(d.reason),
    )
    assert result.summary['completed'] and result.summary['local_maps_final'] == 1
    induced = [c for c in result.explorer.loop_closures if c.kind == 'induced']
    assert len(induced) == 1 and induced[0].node == 0
    assert result.summary['false_loop_closings'] == 0
    if from_last_sibling:
        assert 'induced_loop' not in reasons
        sibling = induced[0].current  # the robot stood at the sibling when it matched
        offset = relative(result.node_truth[0], result.node_truth[sibling])
        assert np.hypot(*(induced[0].z[:2] - offset[:2])) < 0.1
    else:
        assert reasons.count('induced_loop') == 1



@pytest.mark.parametrize('start_index', [0, 6])
def test_bfs_can_close_a_parents_loop_from_a_keyframe_near_it(start_index: int) -> None:
    """Office, BFS with ``explore.induce_from_keyframes``: where the last sibling's own match
    fails, a keyframe taken near the parent between its children closes the loop
    (``Explorer._induce_from_keyframe``), its match agreeing with the truth; never the root's
    loop, to which the robot drives back (start 6 closed it from a keyframe before)."""
    gt = load_map('office')
    config = ExplorerConfig().replace(explore__induce_from_keyframes=True)
    result = run_exploration(gt, config, start_poses(gt, 10, config.robot.radius)[start_index])
    assert result.summary['completed'] and result.summary['false_loop_closings'] == 0
    from_keyframes = [c for c in result.explorer.loop_closures if c.keyframe is not None]
    assert from_keyframes
    for closure in from_keyframes:
        assert closure.kind == 'induced'
        assert closure.node != result.explorer.tree.root
        truth = relative(result.node_truth[closure.node], result.scan_truth[closure.keyframe])
        assert np.hypot(*(closure.z[:2] - truth[:2])) < 0.05
        assert np.hypot(*truth[:2]) < 3.5  # taken near the parent


SHARED_MAPS = Path(__file__).resolve().parents[2] / '..' / 'shared' / 'data' / 'maps'


def _summary_on_shared_map(rel: str, start_index: int, strategy: str = 'dfs') -> dict:
    """The summary of a run from start ``start_index`` on a shared map (skip when absent)."""
    path = SHARED_MAPS / rel
    if not path.exists():
        pytest.skip(f'shared map {rel} not available')
    gt = load_map(path)
    config = ExplorerConfig().replace(explore__strategy=strategy)
    start = start_poses(gt, 10, config.robot.radius)[start_index]
    return run_exploration(gt, config, start, coverage_every=0).summary


def test_a_bump_that_hems_in_the_way_out_does_not_end_the_exploration() -> None:
    """explore_bench/room start 9, DFS: after the second bump the backing-out point lay among
    the bumped points, and every target in turn was marked unreachable (coverage 0.26)."""
    summary = _summary_on_shared_map('explore_bench/room.yaml', 9)
    assert summary['completed']
    assert summary['coverage'] > 0.9
    assert summary['unreachable_targets'] <= 3


def test_targets_without_a_path_one_after_another_make_the_robot_forget_its_bumps() -> None:
    """lab_a start 6, DFS: a robot hemmed in by the points it bumped into marked 68 targets
    unreachable one after another and stopped at coverage 0.72."""
    summary = _summary_on_shared_map('ipa_room_segmentation/lab_a_scan.yaml', 6)
    assert summary['completed']
    assert summary['coverage'] > 0.9
    assert summary['unreachable_targets'] <= 10


def test_the_refinement_closes_a_loop_whose_two_ends_no_pair_joined() -> None:
    """explore_bench/loop start 9, BFS: the robot reached the west corridor's last node from
    the south, 6.1 m from the node that saw it first, farther than the node pairs reach; the
    loop stayed open in the refinement and the corridor's halves were drawn 6 cm apart across
    it (coverage 0.981). ``pose_graph.loop_pairs`` matches them."""
    summary = _summary_on_shared_map('explore_bench/loop.yaml', 9, 'bfs')
    assert summary['completed']
    assert summary['coverage'] > 0.99


def test_a_robot_pressed_against_a_wall_plans_its_way_off_it() -> None:
    """explore_bench/corner start 2, DFS: blocked against a wall that a pose error drew a few
    centimetres into the robot, it stood on a free cell cut off from every traversable one,
    and 25 targets in turn were marked unreachable (coverage 0.977)."""
    summary = _summary_on_shared_map('explore_bench/corner.yaml', 2)
    assert summary['completed']
    assert summary['coverage'] > 0.99
    assert summary['unreachable_targets'] <= 3


def test_a_robot_blocked_off_its_node_map_plans_from_the_map_it_stands_on() -> None:
    """Hall start 9, DFS, seed 1: blocked 22 m along a 26 m path, the robot stood outside its
    current node's map; every leg started off the grid, and 12 targets in turn were marked
    unreachable (coverage 0.90, two rooms unexplored)."""
    gt = load_map('hall')
    config = ExplorerConfig().replace(explore__strategy='dfs', sim__seed=1)
    start = start_poses(gt, 10, config.robot.radius)[9]
    summary = run_exploration(gt, config, start, coverage_every=0).summary
    assert summary['completed']
    assert summary['coverage'] > 0.95
    assert summary['unreachable_targets'] <= 2


def test_the_mappable_cells_computed_in_another_process_are_the_ones_computed_here(
    monkeypatch, caplog
) -> None:
    """``run_exploration`` scores on ``metrics.mappable_free``; with ``refine.workers`` > 1 it
    is computed in another process while the robot explores, else (or when that process cannot
    start) here."""
    import concurrent.futures
    import logging

    from frontier_tree_explorer.sim import metrics, runner

    gt = load_map('small_room')
    config = ExplorerConfig().replace(refine__workers=2)
    start = start_poses(gt, 10, config.robot.radius)[0]
    here = metrics.mappable_free(gt, start, config)
    with runner._mappable_cells(gt, start, config) as cells:
        np.testing.assert_array_equal(cells(), here)
    calls = []
    monkeypatch.setattr(
        metrics, 'mappable_free', lambda *args: calls.append(args) or here.copy()
    )
    with runner._mappable_cells(gt, start, config.replace(refine__workers=1)) as cells:
        assert not calls  # asked for only when needed
        np.testing.assert_array_equal(cells(), here)
        cells()
    assert len(calls) == 1  # once, here

    def no_processes(*_args, **_kwargs):
        raise OSError('no more processes')

    monkeypatch.setattr(concurrent.futures, 'ProcessPoolExecutor', no_processes)
    with caplog.at_level(logging.WARNING), runner._mappable_cells(gt, start, config) as cells:
        np.testing.assert_array_equal(cells(), here)
    assert 'no more processes' in caplog.text and len(calls) == 2


def test_the_pairs_matched_while_exploring_leave_the_final_map_as_matched_at_the_end() -> None:
    """``refine.match_ahead``: the refinement's pairs are matched while the robot explores, in
    a process of their own, and the refinement matches only the pairs that moved since; the
    nodes end where matching every pair at the end puts them (within a millimetre), the
    exploration itself untouched, and the process stops with the exploration."""
    gt = load_map('small_room')
    config = ExplorerConfig().replace(refine__workers=2)
    start = start_poses(gt, 10, config.robot.radius)[0]
    ahead = run_exploration(gt, config, start, coverage_every=0)
    at_end = run_exploration(
        gt, config.replace(refine__match_ahead=False), start, coverage_every=0
    )
    assert ahead.summary['completed'] and at_end.summary['completed']
    assert ahead.summary['travel_distance_m'] == at_end.summary['travel_distance_m']
    matcher = ahead.explorer._ahead
    assert matcher is not None and matcher.matched > 0 and matcher._executor is None
    assert at_end.explorer._ahead is None
    poses, reference = ahead.explorer.node_poses(), at_end.explorer.node_poses()
    assert poses.keys() == reference.keys()
    for n, pose in poses.items():
        np.testing.assert_allclose(pose, reference[n], atol=1e-3)


def test_the_fitted_coverage_scores_the_maps_shape_not_where_its_frame_was_put() -> None:
    """A map placed 7 cm and 0.6 degree off its start loses cells along every wall; fitted onto
    the truth by its nodes it scores as the map placed right does."""
    gt = load_map('small_room')
    config = ExplorerConfig().replace(refine__workers=1)
    start = start_poses(gt, 10, config.robot.radius)[3]
    result = run_exploration(gt, config, start)
    moved = dataclasses.replace(result, start_pose=compose(start, [0.07, -0.05, 0.01]))
    off = runner._coverage(result.explorer, config, gt, moved.start_pose, result.mappable)
    assert off < result.summary['coverage'] - 0.02
    assert moved.fitted_coverage == pytest.approx(result.fitted_coverage, abs=0.002)
    assert result.fitted_coverage >= result.summary['coverage'] - 0.002


def test_the_missed_cells_are_what_the_coverage_does_not_count() -> None:
    gt = load_map('small_room')
    config = ExplorerConfig().replace(refine__workers=1)
    result = run_exploration(gt, config, start_poses(gt, 10, config.robot.radius)[3])
    counted = np.count_nonzero(result.mappable & gt.free)
    missed = result.missed_cells()
    at_truth = result.missed_cells(at_true_poses=True)
    assert missed.shape == at_truth.shape == gt.shape
    assert not (missed & ~(result.mappable & gt.free)).any()
    assert 1 - missed.sum() / counted == pytest.approx(result.summary['coverage'])
    assert 1 - at_truth.sum() / counted == pytest.approx(result.true_pose_coverage)
    # the same map placed 7 cm and 0.6 degree off: a row along the walls is missed too
    moved = dataclasses.replace(result, start_pose=compose(result.start_pose, [0.07, -0.05, 0.01]))
    assert moved.missed_cells().sum() > missed.sum() + 0.02 * counted
    assert np.array_equal(moved.missed_cells(at_true_poses=True), at_truth)


@pytest.mark.parametrize('strategy', ['bfs', 'nearest'])
def test_a_robot_that_cannot_move_stops_as_stuck(strategy: str, monkeypatch) -> None:
    """Every move refused (wheels that do not turn): the run stops 'stuck', not 'complete'.

    Before ``Explorer``'s motion watch the explorer gave up each target in turn (2 / 3) and
    called the run complete at coverage 0.84 / 0.86.
    """
    from frontier_tree_explorer.core.explorer import STUCK_BLOCKS
    from frontier_tree_explorer.sim import world

    monkeypatch.setattr(world.Simulator, '_collides', lambda self, *args: True)
    gt = load_map('small_room')
    config = ExplorerConfig().replace(explore__strategy=strategy)
    result = run_exploration(gt, config, start_poses(gt, 10, config.robot.radius)[0])
    s = result.summary
    assert result.stop_reason == 'stuck'
    assert not s['completed']
    assert s['decisions'] == STUCK_BLOCKS + 1 and s['travel_distance_m'] == 0.0
    assert s['unreachable_targets'] == 0  # the targets given up from that spot are open again
    assert set(s) == set(SUMMARY_KEYS)
