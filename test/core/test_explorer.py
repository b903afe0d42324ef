"""The Explorer facade on hand-built scans, and its localization safeguards."""

from __future__ import annotations

import numpy as np
import pytest

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.explorer import (
    LOCALIZED_MATCHES,
    Explorer,
    Observation,
    _cell_on,
    constrained_correction,
    render_scans,
)
from frontier_tree_explorer.core.geometry import inverse, transform_points
from frontier_tree_explorer.core.grid import LocalGrid, visible_unknown


def _room_cloud(width: float = 6.0, height: float = 4.0, step: float = 0.02) -> np.ndarray:
    """Points on the walls of a closed ``width x height`` room centred on the robot [m]."""
    xs = np.arange(-width / 2, width / 2, step)
    ys = np.arange(-height / 2, height / 2, step)
    return np.vstack([
        np.column_stack([xs, np.full_like(xs, -height / 2)]),
        np.column_stack([xs, np.full_like(xs, height / 2)]),
        np.column_stack([np.full_like(ys, -width / 2), ys]),
        np.column_stack([np.full_like(ys, width / 2), ys]),
    ])


def _open_room() -> tuple[np.ndarray, np.ndarray]:
    """The room without its east wall, and the free beam ends (8 m) out through that side."""
    cloud = _room_cloud()
    angles = np.linspace(-0.5, 0.5, 60)
    return cloud[cloud[:, 0] <= 2.9], 8.0 * np.column_stack([np.cos(angles), np.sin(angles)])


def test_a_closed_room_seen_whole_is_complete_at_once() -> None:
    explorer = Explorer(ExplorerConfig())
    decision = explorer.step(Observation(_room_cloud(), np.zeros((0, 2)), np.zeros(3)))
    assert decision.complete
    assert explorer.stats()['nodes'] == 1
    assert explorer.stats()['local_maps'] == 1


def test_an_open_side_gives_a_child_and_a_path_to_it() -> None:
    room, free_ends = _open_room()  # the east side open: free beams out to 8 m
    explorer = Explorer(ExplorerConfig())
    decision = explorer.step(Observation(room, free_ends, np.zeros(3)))
    assert not decision.complete
    target = decision.target_node
    assert target is not None and explorer.tree.nodes[target].parent == 0
    goal = decision.goal_pose
    assert goal is not None and goal[0] > 2.5  # toward the open side
    assert np.hypot(*decision.path[0]) < 0.1  # the path starts at the robot
    assert np.hypot(*(decision.path[-1] - goal[:2])) < 0.1


def test_path_is_in_the_odometry_frame() -> None:
    room, free_ends = _open_room()  # the east side open: free beams out to 8 m
    odom = np.array([10.0, -5.0, np.pi / 2])
    explorer = Explorer(ExplorerConfig())
    decision = explorer.step(Observation(room, free_ends, odom))
    # the open side is the robot's +x, i.e. odometry +y
    assert decision.path[0] == pytest.approx(odom[:2], abs=0.1)
    assert decision.goal_pose[1] > odom[1] + 2.5


def test_corridor_correction_keeps_the_position_along_the_corridor() -> None:
    xs = np.arange(-7.0, 7.0, 0.05)
    corridor = np.vstack([np.column_stack([xs, np.full_like(xs, 1.5)]),
                          np.column_stack([xs, np.full_like(xs, -1.5)])])
    est = np.array([2.0, 0.1, 0.0])
    matched = np.array([1.6, 0.0, 0.02])  # slid 0.4 m along, 0.1 m across
    out, pinned = constrained_correction(
        est, matched, corridor, transform_points(matched, corridor), 0.1
    )
    assert pinned == 1
    assert out[0] == pytest.approx(2.0, abs=1e-6)  # along: kept from the estimate
    assert out[1] == pytest.approx(0.0, abs=1e-6)  # across: corrected
    assert out[2] == pytest.approx(0.02)
    # in a room both directions are pinned: the match is taken whole
    room = _room_cloud()
    reference = transform_points(matched, room)
    taken, pinned = constrained_correction(est, matched, room, reference, 0.1)
    assert pinned == 2
    assert taken == pytest.approx(matched, abs=1e-6)


def test_corridor_correction_ignores_an_end_wall_only_the_new_scan_sees() -> None:
    xs = np.arange(-7.0, 7.0, 0.05)
    sides = np.vstack([np.column_stack([xs, np.full_like(xs, 1.5)]),
                       np.column_stack([xs, np.full_like(xs, -1.5)])])
    ys = np.arange(-1.5, 1.5, 0.02)
    end_wall = np.column_stack([np.full_like(ys, 7.0), ys])
    scan = np.vstack([sides, end_wall])  # the robot sees the corridor's end ...
    est = np.array([2.0, 0.1, 0.0])
    matched = np.array([1.6, 0.0, 0.0])
    reference = transform_points(matched, sides)  # ... the map only the corridor
    out, _ = constrained_correction(est, matched, scan, reference, 0.1)
    assert out[0] == pytest.approx(2.0, abs=1e-3)  # the wall's two end points are shared
    assert out[1] == pytest.approx(0.0, abs=1e-3)
    # once the map holds the end wall too, it pins the position along the corridor
    seen, pinned = constrained_correction(est, matched, scan, transform_points(matched, scan), 0.1)
    assert pinned == 2
    assert seen == pytest.approx(matched, abs=1e-6)


def test_report_unreachable_marks_the_target() -> None:
    room, free_ends = _open_room()  # the east side open: free beams out to 8 m
    explorer = Explorer(ExplorerConfig())
    obs = Observation(room, free_ends, np.zeros(3))
    decision = explorer.step(obs)
    target = decision.target_node
    # the first block is retried (from where the robot stands), the second marks the node
    explorer.report_unreachable()
    assert not explorer.tree.nodes[target].explored
    again = explorer.step(obs)
    assert again.target_node == target
    explorer.report_unreachable()
    node = explorer.tree.nodes[target]
    assert node.explored and node.explored_reason == 'unreachable'
    assert explorer.stats()['unreachable_targets'] == 1


def test_connected_groups_splits_a_mask_into_8_connected_groups() -> None:
    from frontier_tree_explorer.core.explorer import connected_groups

    mask = np.zeros((6, 6), dtype=bool)
    mask[0, 0:3] = True
    mask[4, 4] = mask[5, 5] = True  # diagonal neighbours: one group
    mask[5, 0] = True
    groups = sorted(connected_groups(mask), key=len)
    assert [len(g) for g in groups] == [1, 2, 3]
    assert sorted(map(tuple, groups[1].tolist())) == [(4, 4), (5, 5)]
    assert connected_groups(np.zeros((3, 3), dtype=bool)) == []


def test_after_a_bump_at_a_wall_the_path_first_backs_out_of_it() -> None:
    """Blocked with the north wall 0.3 m away: the next path starts by moving away from it."""
    room, free_ends = _open_room()  # the east side open: free beams out to 8 m
    explorer = Explorer(ExplorerConfig())
    first = explorer.step(Observation(room, free_ends, np.zeros(3)))
    explorer.report_unreachable()
    # the robot is now 1.7 m further north (odometry says so), 0.3 m from the north wall
    shifted = room - np.array([0.0, 1.7])
    again = explorer.step(Observation(shifted, free_ends - np.array([0.0, 1.7]),
                                      np.array([0.0, 1.7, 0.0])))
    assert again.target_node == first.target_node
    step = again.path[1] - again.path[0]
    assert np.hypot(*again.path[0] - np.array([0.0, 1.7])) < 0.1
    assert step[1] < -0.3  # straight away from the wall first (ESCAPE_LENGTH 0.4 m)


def test_render_map_draws_on_a_given_lattice_and_refines_when_complete() -> None:
    from frontier_tree_explorer.core.grid import FREE, OCCUPIED

    explorer = Explorer(ExplorerConfig())
    decision = explorer.step(Observation(_room_cloud(), np.zeros((0, 2)), np.zeros(3)))
    assert decision.complete
    assert explorer._refined is not None  # finish_map ran on completion
    like = LocalGrid(np.zeros((50, 70), dtype=np.float32), 0.1, np.array([-3.5, -2.5]))
    grid = explorer.render_map(np.zeros(3), like=like)
    assert grid.shape == like.shape and grid.resolution == 0.1
    states = grid.states(0.42, 0.65)
    assert states[25, 35] == FREE  # the room's centre
    assert (states[4, 5:65] == OCCUPIED).mean() > 0.9  # the south wall (y = -2 m) in row 4
    moved = explorer.render_map(np.array([0.5, 0.0, 0.0]), like=like)
    assert moved.states(0.42, 0.65)[25, 40] == FREE


def test_after_a_bump_the_next_path_keeps_off_what_the_robot_hit() -> None:
    """A pillar the node's map lacks stops the robot: the new path goes round it."""
    room, free_ends = _open_room()  # the east side open: free beams out to 8 m
    explorer = Explorer(ExplorerConfig())
    first = explorer.step(Observation(room, free_ends, np.zeros(3)))
    assert np.hypot(*(first.path - np.array([0.45, 0.0])).T).min() < 0.1  # where the pillar is
    explorer.report_unreachable()
    ys = np.linspace(-0.1, 0.1, 11)
    pillar = np.column_stack([np.full_like(ys, 0.33), ys])  # its west face, 0.33 m ahead
    again = explorer.step(Observation(np.vstack([room, pillar]), free_ends,
                                      np.zeros(3)))
    assert again.target_node == first.target_node
    gap = np.hypot(*(again.path[:, None, :] - pillar[None, :, :]).transpose(2, 0, 1)).min()
    assert gap > ExplorerConfig().robot.radius - 0.05


def test_join_maps_leaves_one_map_and_records_the_match() -> None:
    """Two visited nodes on their own maps are joined on completion, matched by their clouds."""
    # (without the closing from the last sibling, which would join them on arrival, nor the
    # merge of an only child's map, which would join them at the next decision)
    explorer = Explorer(ExplorerConfig().replace(
        explore__induce_from_last_sibling=False, explore__merge_only_child=False
    ))
    room, free_ends = _open_room()  # the east side open: free beams out to 8 m
    first = explorer.step(Observation(room, free_ends, np.zeros(3)))
    goal = first.goal_pose
    # arrive at the child (odometry exact): the same room seen from there
    seen = transform_points(np.array([-goal[0], -goal[1], 0.0]), room)
    explorer.step(Observation(
        transform_points([0.0, 0.0, -goal[2]], seen), free_ends, np.array(goal)
    ))
    assert len(explorer.tree.maps) == 2
    explorer._join_maps()
    assert len(explorer.tree.maps) == 1
    final = [c for c in explorer.loop_closures if c.kind == 'final']
    assert final and np.hypot(*(final[0].z[:2] - goal[:2])) < 0.05


def _arrive_at_only_child(merge_only_child: bool) -> tuple[Explorer, object]:
    """BFS: the root's one child visited (the same room seen from there, odometry exact)."""
    explorer = Explorer(ExplorerConfig().replace(
        explore__induce_from_last_sibling=False, explore__merge_only_child=merge_only_child
    ))
    room, free_ends = _open_room()  # the east side open: free beams out to 8 m
    goal = explorer.step(Observation(room, free_ends, np.zeros(3))).goal_pose
    assert explorer.tree.children(0) == [1]
    seen = transform_points([0.0, 0.0, -goal[2]],
                            transform_points(np.array([-goal[0], -goal[1], 0.0]), room))
    return explorer, explorer.step(Observation(seen, free_ends, np.array(goal)))


def test_bfs_drives_back_from_an_only_child_as_the_paper_does_when_asked() -> None:
    explorer, decision = _arrive_at_only_child(merge_only_child=False)
    assert decision.reason == 'induced_loop' and decision.target_node == 0
    assert len(explorer.tree.maps) == 2


def test_bfs_merges_an_only_childs_map_without_the_return() -> None:
    explorer, decision = _arrive_at_only_child(merge_only_child=True)
    assert decision.reason != 'induced_loop' and decision.target_node != 0
    assert len(explorer.tree.maps) == 1
    assert explorer.tree.loop_closed(0)
    assert explorer.tree.nodes[0].induced_attempts == 1
    assert not explorer.loop_closures  # a merge, not a loop closing


def test_tracking_scans_are_kept_as_keyframes_linked_by_odometry() -> None:
    room, free_ends = _open_room()
    explorer = Explorer(ExplorerConfig())
    decision = explorer.step(Observation(room, free_ends, np.zeros(3)))
    target = decision.target_node
    moved = np.array([0.5, 0.0, 0.0])  # odometry while following the path
    explorer.track(Observation(transform_points([-0.5, 0.0, 0.0], room), free_ends, moved))
    assert len(explorer._keyframes) == 1
    keyframe = explorer._keyframes[0]
    assert keyframe.node == 0
    assert keyframe.in_node == pytest.approx(moved, abs=0.05)  # tracked on the root's map
    a, b, z = explorer._odometry_links[0]
    assert (a, b) == (0, -1) and z == pytest.approx(moved)
    # the first visit of the target continues the chain from the keyframe
    arrival = decision.goal_pose
    explorer.step(Observation(room, free_ends, arrival))
    a, b, z = explorer._odometry_links[-1]
    assert (a, b) == (-1, target)
    assert z == pytest.approx([arrival[0] - 0.5, arrival[1], arrival[2]], abs=1e-9)

    off = Explorer(ExplorerConfig().replace(refine__keyframe_node_matches=0))
    off.step(Observation(room, free_ends, np.zeros(3)))
    off.track(Observation(room, free_ends, moved))
    assert off._keyframes == [] and off._odometry_links == []


def _tracked(explorer: Explorer, scan: np.ndarray, free_ends: np.ndarray) -> np.ndarray:
    """Track one scan at the odometry pose of the root; the pose its keyframe was placed at."""
    explorer.track(Observation(scan, free_ends, np.zeros(3)))
    return explorer._keyframes[-1].in_node


def test_a_correction_beyond_the_tracking_gate_needs_the_next_scan_to_confirm_it() -> None:
    room, free_ends = _open_room()
    # odometry still at the root, the robot 0.7 m north: beyond the 0.5 m tracking gate
    shifted = transform_points(inverse([0.0, 0.7, 0.0]), room)
    elsewhere = transform_points(inverse([0.4, 0.55, 0.0]), room)  # 0.4 m from the first

    def localized_on_the_root_map() -> tuple[Explorer, np.ndarray]:
        explorer = Explorer(ExplorerConfig())
        explorer.step(Observation(room, free_ends, np.zeros(3)))
        for _ in range(LOCALIZED_MATCHES):
            pose = _tracked(explorer, room, free_ends)
            assert pose == pytest.approx(np.zeros(3), abs=0.03)
        return explorer, pose

    explorer, pose = localized_on_the_root_map()
    assert _tracked(explorer, shifted, free_ends) == pytest.approx(pose)
    assert _tracked(explorer, shifted, free_ends) == pytest.approx([0.0, 0.7, 0.0], abs=0.03)

    # two scans that ask for different large corrections confirm neither
    explorer, pose = localized_on_the_root_map()
    assert _tracked(explorer, shifted, free_ends) == pytest.approx(pose)
    assert _tracked(explorer, elsewhere, free_ends) == pytest.approx(pose)

    # nor on a map the robot has localized on fewer times in a row: drift for a loop closing
    explorer = Explorer(ExplorerConfig())
    explorer.step(Observation(room, free_ends, np.zeros(3)))
    for _ in range(LOCALIZED_MATCHES - 1):
        pose = _tracked(explorer, room, free_ends)
    assert _tracked(explorer, shifted, free_ends) == pytest.approx(pose)
    assert _tracked(explorer, shifted, free_ends) == pytest.approx(pose)


def test_a_keyframe_that_no_match_places_is_left_out_of_the_final_map() -> None:
    room, free_ends = _open_room()
    explorer = Explorer(ExplorerConfig())
    explorer.step(Observation(room, free_ends, np.zeros(3)))
    for x in (0.5, 1.0):  # the second is matched with the node (the first is linked to it)
        seen_from = np.array([x, 0.0, 0.0])
        explorer.add_keyframe(Observation(transform_points(inverse(seen_from), room), free_ends,
                                          seen_from))
    # odometry says 0.5 m further on, but the robot had turned by 0.6 rad: no match within
    # refine.max_correction_rad of that estimate
    taken = np.array([1.5, 0.0, 0.6])
    explorer.add_keyframe(
        Observation(transform_points(inverse(taken), room), free_ends, np.array([1.5, 0.0, 0.0]))
    )
    explorer.finish_map()
    assert explorer.keyframe_count == 3
    assert -2 in explorer._refined_keyframes and -3 not in explorer._refined_keyframes
    drawn = explorer.render_map().states()
    placed = {0: np.zeros(3)} | explorer._refined_keyframes
    assert np.array_equal(drawn, explorer.render_map(poses=placed).states())
    wrong_too = placed | {-3: np.array([1.5, 0.0, 0.0])}
    assert not np.array_equal(drawn, explorer.render_map(poses=wrong_too).states())


def test_each_refinement_round_matches_and_solves_from_the_last_rounds_poses(monkeypatch) -> None:
    from frontier_tree_explorer.core import pose_graph

    room, free_ends = _open_room()
    calls, solved, starts = [], [], []
    match, solve = pose_graph.match_constraints, pose_graph.solve

    def recording_match(poses, *args, **kwargs):
        calls.append({n: np.array(p) for n, p in poses.items()})
        return match(poses, *args, **kwargs)

    def recording_solve(poses, *args, **kwargs):
        starts.append({n: np.array(p) for n, p in poses.items()})
        out = solve(poses, *args, **kwargs)
        solved.append(out[0])
        return out

    monkeypatch.setattr(pose_graph, 'match_constraints', recording_match)
    monkeypatch.setattr(pose_graph, 'solve', recording_solve)
    for rounds in (1, 3):
        calls.clear()
        solved.clear()
        starts.clear()
        explorer = Explorer(ExplorerConfig().replace(refine__rounds=rounds))
        explorer.step(Observation(room, free_ends, np.zeros(3)))
        for x in (0.5, 1.0, 1.5):  # odometry 2 cm short of where each scan was taken
            explorer.add_keyframe(Observation(
                transform_points([-x - 0.02, 0.0, 0.0], room), free_ends, np.array([x, 0, 0])))
        explorer.finish_map()
        assert len(calls) == len(solved) == rounds
        for before, after in zip(solved, calls[1:], strict=False):
            assert all(np.array_equal(before[n], after[n]) for n in after)
        for before, after in zip(solved, starts[1:], strict=False):
            assert all(np.array_equal(before[n], after[n]) for n in after)
    assert calls[1][-3][0] == pytest.approx(1.52, abs=0.01)  # the first round found the 2 cm


def test_add_keyframe_places_the_scan_at_the_odometry_estimate() -> None:
    room, free_ends = _open_room()
    explorer = Explorer(ExplorerConfig())
    explorer.add_keyframe(Observation(room, free_ends, np.zeros(3)))  # before any step: ignored
    assert explorer.keyframe_count == 0
    explorer.step(Observation(room, free_ends, np.array([1.0, 1.0, 0.5])))
    explorer.add_keyframe(Observation(room, free_ends, np.array([1.0, 3.0, 0.5])))
    assert explorer.keyframe_count == 1
    # 2 m along odometry +y, which is the root's frame turned by -0.5 rad
    expected = [2.0 * np.sin(0.5), 2.0 * np.cos(0.5), 0.0]
    assert explorer._keyframes[0].in_node == pytest.approx(expected)
    assert explorer._odometry_links[0][:2] == (0, -1)


def test_the_final_map_does_not_depend_on_the_scans_order() -> None:
    """Ten scans see a cell free, one (a metre off) puts a wall in it: the free passes win.

    Clamped after each scan, the ten free passes stopped at ``grid.log_odds_min`` (-4) and the
    late scan's hits made the cell occupied; summed, it stays free whatever the order.
    """
    config = ExplorerConfig()
    wall_x = 3.0
    ys = np.linspace(-0.5, 0.5, 41)
    far_wall = np.column_stack([np.full_like(ys, wall_x), ys])  # seen from (0, 0)
    near_wall = np.column_stack([np.full_like(ys, wall_x - 1.0), ys])  # the stray scan
    poses = [np.zeros(3)] * 10 + [np.zeros(3)]
    clouds = [far_wall] * 10 + [near_wall]
    ends = [None] * 11
    first = render_scans(poses, clouds, ends, config)
    last = render_scans(poses[::-1], clouds[::-1], ends, config)
    np.testing.assert_array_equal(first.log_odds, last.log_odds)
    cell = first.world_to_cell(np.array([[wall_x - 1.0 + 0.02, 0.0]]))[0]
    assert first.log_odds[cell[0], cell[1]] < 0  # 10 x -0.4 + 0.85: free
    assert first.log_odds.min() >= config.grid.log_odds_min


def test_a_target_with_less_to_see_than_min_view_gain_is_not_visited() -> None:
    room, free_ends = _open_room()  # the east side open: about 30 m^2 unknown in sight
    visits = Explorer(ExplorerConfig().replace(known__min_view_gain=1.0))
    decision = visits.step(Observation(room, free_ends, np.zeros(3)))
    assert decision.target_node is not None
    assert not visits._little_to_see(decision.target_node)
    skips = Explorer(ExplorerConfig().replace(known__min_view_gain=1000.0))
    decision = skips.step(Observation(room, free_ends, np.zeros(3)))
    assert decision.complete and decision.target_node is None
    reasons = {n.explored_reason for n in skips.tree.nodes.values() if n.parent is not None}
    assert reasons == {'little_to_see'}
    always = Explorer(ExplorerConfig().replace(known__min_view_gain=0.0))  # 0: every target
    assert always.step(Observation(room, free_ends, np.zeros(3))).target_node is not None


def test_the_view_gain_is_counted_on_the_map_of_everything_seen(monkeypatch) -> None:
    """The unknown a target could see is read off the global map (every node's scans), not off
    the local maps, which do not know what other nodes saw until a loop closing merges them."""
    room, free_ends = _open_room()  # the east side open: about 30 m^2 unknown in sight
    explorer = Explorer(ExplorerConfig().replace(known__min_view_gain=1.0))
    target = explorer.step(Observation(room, free_ends, np.zeros(3))).target_node
    assert target is not None and not explorer._little_to_see(target)
    # the same target where the whole building around it has been seen free (from elsewhere)
    seen = LocalGrid.empty(20.0, explorer.config.grid.resolution)
    seen.log_odds[:] = explorer.config.grid.log_odds_min
    monkeypatch.setattr(explorer, 'global_map', lambda: seen)
    assert explorer._little_to_see(target)
    # while its local map alone still shows the open side unknown
    mid = explorer.tree.nodes[0].map_id
    grid = explorer.tree.maps[mid].grid
    cell = _cell_on(grid, explorer._map_in_root(mid), explorer._poses()[target][:2])
    unknown = visible_unknown(explorer._map_states(mid), cell, explorer._view_beams(grid))
    assert unknown * grid.resolution**2 > 10.0


@pytest.mark.parametrize('map_distances', [True, False])
def test_targets_are_ranked_by_the_distance_on_the_robots_map(map_distances: bool) -> None:
    """With ``explore.map_distances`` a node's travel distance is the robot's way on its map,
    not the length the tree's edges give (made 100 m here)."""
    room, free_ends = _open_room()  # the east side open: a child about 3 m east
    explorer = Explorer(ExplorerConfig().replace(explore__map_distances=map_distances))
    decision = explorer.step(Observation(room, free_ends, np.zeros(3)))
    child = decision.target_node
    assert child is not None
    straight = float(np.hypot(*explorer.node_poses()[child][:2]))
    explorer.tree.predicted[(0, child)].distance_m = 100.0
    distances = explorer._travel_distances(explorer._distance_field(None))
    if map_distances:
        assert straight <= distances[child] < straight + 1.0
    else:
        assert distances[child] == pytest.approx(100.0)


def _room_with_three_openings() -> Observation:
    """The room open to the east, west and north (2 m gaps), with free beams out through each."""
    cloud = _room_cloud()
    shut = ~((np.abs(cloud[:, 0]) > 2.9) & (np.abs(cloud[:, 1]) < 1.0))
    shut &= ~((cloud[:, 1] > 1.9) & (np.abs(cloud[:, 0]) < 1.0))
    angles = np.concatenate([base + np.linspace(-0.4, 0.4, 40) for base in (0, np.pi / 2, np.pi)])
    ends = 8.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    return Observation(cloud[shut], ends, np.zeros(3))


@pytest.mark.parametrize('strategy', ['bfs', 'dfs', 'nearest'])
def test_approaches_blocked_on_one_spot_stop_the_run_as_stuck(strategy: str) -> None:
    """Every approach blocked where it began: 'stuck', not targets given up and 'complete'."""
    from frontier_tree_explorer.core.explorer import STUCK_BLOCKS

    explorer = Explorer(ExplorerConfig().replace(explore__strategy=strategy))
    obs = _room_with_three_openings()
    decisions = [explorer.step(obs)]
    while decisions[-1].target_node is not None and len(decisions) <= STUCK_BLOCKS:
        explorer.report_unreachable()
        decisions.append(explorer.step(obs))
    assert [d.target_node is None for d in decisions] == [False] * STUCK_BLOCKS + [True]
    last = decisions[-1]
    assert last.reason == 'stuck' and not last.complete and not explorer.complete
    assert last.path.shape == (0, 2)
    # the targets given up on those approaches were not unreachable: they are targets again
    assert explorer.stats()['unreachable_targets'] == 0
    # freed, the robot observes again: the exploration goes on with the same tree
    resumed = explorer.step(obs)
    assert resumed.target_node is not None and not resumed.complete
    if strategy != 'nearest':
        assert resumed.target_node in [d.target_node for d in decisions[:-1]]
        assert not explorer.tree.nodes[resumed.target_node].explored


def test_a_robot_that_moves_between_blocked_approaches_is_not_stuck() -> None:
    from frontier_tree_explorer.core.explorer import STUCK_BLOCKS, STUCK_RADIUS, _MotionWatch

    watch = _MotionWatch()
    assert not watch.update(np.zeros(3), blocked=False)
    # blocked again and again, each time a little farther on than STUCK_RADIUS: progress
    for k in range(1, 3 * STUCK_BLOCKS):
        assert not watch.update(np.array([1.5 * STUCK_RADIUS * k, 0.0, 0.0]), blocked=True)
    # blocked on one spot (turning does not count as moving): stuck at the STUCK_BLOCKS-th
    spot = np.array([5.0, 0.0, 0.0])
    assert not watch.update(spot, blocked=True)  # it got here: the run of blocks starts here
    flags = [watch.update(spot + [0.5 * STUCK_RADIUS, 0.0, k], blocked=True)
             for k in range(STUCK_BLOCKS)]
    assert flags == [False] * (STUCK_BLOCKS - 1) + [True]
    # an approach that was not blocked starts the count again
    assert not watch.update(spot, blocked=False)
    assert not watch.update(spot, blocked=True)


def test_targets_given_up_from_a_hemmed_in_spot_are_tried_once_more(monkeypatch) -> None:
    """No path to three targets in a row from one spot: tried again when nothing else is left."""
    from frontier_tree_explorer.core.explorer import STUCK_FAILURES

    cloud = _room_cloud()
    shut = ~((np.abs(cloud[:, 0]) > 2.9) & (np.abs(cloud[:, 1]) < 1.0))
    shut &= ~((np.abs(cloud[:, 1]) > 1.9) & (np.abs(cloud[:, 0]) < 1.0))
    bases = (0.0, np.pi / 2, np.pi, -np.pi / 2)
    angles = np.concatenate([base + np.linspace(-0.4, 0.4, 40) for base in bases])
    obs = Observation(cloud[shut], 8.0 * np.column_stack([np.cos(angles), np.sin(angles)]),
                      np.zeros(3))  # open on all four sides
    explorer = Explorer(ExplorerConfig())
    plan_to = explorer._plan_to
    hemmed_in: list[int] = []

    def no_path_to_the_first(target, escape=None):
        if target in hemmed_in or len(hemmed_in) < STUCK_FAILURES:
            hemmed_in.append(target)
            return None
        return plan_to(target, escape)

    monkeypatch.setattr(explorer, '_plan_to', no_path_to_the_first)
    first = explorer.step(obs)
    assert len(set(hemmed_in)) == STUCK_FAILURES and first.target_node not in hemmed_in
    assert explorer.stats()['unreachable_targets'] == STUCK_FAILURES
    monkeypatch.setattr(explorer, '_plan_to', plan_to)
    # the last target blocked on approach, twice: given up, nothing else is left
    explorer.report_unreachable()
    assert explorer.step(obs).target_node == first.target_node
    explorer.report_unreachable()
    retry = explorer.step(obs)
    assert retry.target_node in hemmed_in and not retry.complete
    assert explorer.stats()['unreachable_targets'] == 1
