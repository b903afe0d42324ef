"""Tests of core/pose_graph.py: pairwise match constraints and the least-squares refinement."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from test_scan_matching import raycast, room_segments

from frontier_tree_explorer.core import pose_graph, processes
from frontier_tree_explorer.core import scan_matching as sm
from frontier_tree_explorer.core.config import RefineConfig
from frontier_tree_explorer.core.geometry import compose, relative
from frontier_tree_explorer.core.pose_graph import (
    Constraint,
    MatchAhead,
    MatchMemory,
    MatchSettings,
    MatchWorkers,
    PairMatch,
    ScanSet,
    close_pairs,
    disagreements,
    edge_constraints,
    keyframe_pairs,
    match_constraints,
    optimize,
    residual_norms,
    solve,
)

TRUE_POSES = {  # in the L-shaped room of test_scan_matching
    0: np.array([1.5, 1.5, 0.0]),
    1: np.array([1.5, 4.0, 0.4]),
    2: np.array([4.5, 6.5, -0.3]),
    3: np.array([3.0, 6.5, 1.2]),
    4: np.array([8.0, 2.5, 0.3]),
    5: np.array([5.0, 3.0, 0.0]),
}


def _room():
    """test_scan_matching's L-shaped room with its two free-standing walls 0.1 m thick.

    A wall of no thickness shows its two faces at the same place; the refinement does not take
    one face for the other (``scan_matching.same_face``), so seen from both sides it would not
    count as shared structure, which a real wall is not either.
    """
    segs = [s for s in room_segments() if not (
        np.allclose(s, [3.5, 0, 3.5, 2.5]) or np.allclose(s, [8, 1.5, 9, 2.8]))]
    segs += [[3.45, 0, 3.45, 2.5], [3.45, 2.5, 3.55, 2.5], [3.55, 2.5, 3.55, 0]]
    across = np.array([1.3, -1.0]) / np.hypot(1.3, 1.0) * 0.05  # half the thickness
    a, b = np.array([8.0, 1.5]), np.array([9.0, 2.8])
    segs += [[*(a + across), *(b + across)], [*(b + across), *(b - across)],
             [*(b - across), *(a - across)], [*(a - across), *(a + across)]]
    return np.array(segs, dtype=float)


def _scan(segs, pose):
    with np.errstate(invalid='ignore'):  # beams that hit nothing: inf * cos = nan, dropped
        return raycast(segs, pose)


def _clouds(segs, poses):
    return {n: _scan(segs, p) for n, p in poses.items()}


def _in_root(poses):
    """The poses in node 0's frame (the explorer's root frame)."""
    return {n: relative(poses[0], p) for n, p in poses.items()}


# pairs up to 10 m: the default 6 m leaves node 4 to the keyframes, which this room has not;
# corrections up to 0.5 m: _perturbed moves a node by more than the explorer leaves
_WIDE = RefineConfig(max_pair_distance=10.0, max_correction_m=0.5)


def _perturbed(poses, rng, sigma_m=0.08, sigma_rad=0.02):
    out = {0: poses[0].copy()}
    for n, p in poses.items():
        if n:
            out[n] = compose(p, [*rng.normal(0, sigma_m, 2), rng.normal(0, sigma_rad)])
    return out


def _errors(poses, truth):
    return max(float(np.hypot(*(poses[n][:2] - truth[n][:2]))) for n in truth)


def test_refinement_recovers_perturbed_poses_in_a_room():
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    rng = np.random.default_rng(3)
    start = _perturbed(truth, rng)
    constraints = match_constraints(start, clouds, _WIDE)
    assert len(constraints) >= 8
    refined = optimize(start, constraints, fixed=0)
    matched = {c.i for c in constraints} | {c.j for c in constraints}
    # node 4, in the room's far arm, shares little with the others: matched on its consistency
    assert matched == set(TRUE_POSES)
    assert _errors(start, truth) > 0.2
    assert _errors(refined, truth) < 0.01
    np.testing.assert_allclose(refined[0], truth[0])


def _same_constraints(a, b):
    assert [(c.i, c.j) for c in a] == [(c.i, c.j) for c in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.z, y.z)
        np.testing.assert_array_equal(x.sqrt_information, y.sqrt_information)


def test_matching_in_other_processes_finds_the_same_constraints_in_every_round():
    truth = _in_root(TRUE_POSES)
    scans = ScanSet(_clouds(_room(), TRUE_POSES))
    start = _perturbed(truth, np.random.default_rng(3))
    here = match_constraints(start, scans, _WIDE)
    assert len(here) >= 8
    processes.start_process_server()  # as the explorer does: the processes fork from it
    with MatchWorkers(scans, MatchSettings(_WIDE), processes=2, min_pairs=1) as workers:
        _same_constraints(match_constraints(start, scans, _WIDE, workers=workers), here)
        assert workers.started  # matched in the processes, not here
        # a second round: the same processes, new guesses
        again = match_constraints(truth, scans, _WIDE, workers=workers)
        _same_constraints(again, match_constraints(truth, scans, _WIDE))


def test_a_match_memory_keeps_the_pairs_that_stayed_and_matches_the_moved_ones_again(
    monkeypatch,
):
    truth = _in_root(TRUE_POSES)
    scans = ScanSet(_clouds(_room(), TRUE_POSES))
    start = _perturbed(truth, np.random.default_rng(3))
    matched = []
    match_pair = pose_graph.match_pair

    def counting(scans, i, j, guess, settings):
        matched.append((i, j))
        return match_pair(scans, i, j, guess, settings)

    monkeypatch.setattr(pose_graph, 'match_pair', counting)
    memory = MatchMemory()
    first = match_constraints(start, scans, _WIDE, memory=memory)
    accepted = {(c.i, c.j): c for c in first}
    rejected = sorted(set(matched) - set(accepted))
    assert len(accepted) >= 8 and rejected
    # from the true poses every accepted pair lies where its match (mm off) put it: kept; the
    # rejected pairs' guesses moved by the perturbation (cm): matched again
    matched.clear()
    second = match_constraints(truth, scans, _WIDE, memory=memory)
    assert sorted(matched) == rejected
    for c in second:
        if (c.i, c.j) in accepted:
            np.testing.assert_array_equal(c.z, accepted[(c.i, c.j)].z)
    # node 5 moved 5 cm: its pairs, and only they, are matched again, as without a memory
    moved = {n: compose(p, [0.0, 0.05, 0.0]) if n == 5 else p for n, p in truth.items()}
    matched.clear()
    third = match_constraints(moved, scans, _WIDE, memory=memory)
    assert matched and all(5 in pair for pair in matched)
    assert sorted(matched) == sorted(
        (i, j) for i, j in close_pairs(moved, _WIDE.max_pair_distance) if 5 in (i, j))
    fresh = match_constraints(moved, scans, _WIDE)
    _same_constraints([c for c in third if 5 in (c.i, c.j)],
                      [c for c in fresh if 5 in (c.i, c.j)])


def test_pairs_matched_ahead_are_the_pairs_matched_here_and_are_not_matched_again(
    monkeypatch,
):
    """``MatchAhead`` matches each pair once, from its relative pose when submitted, in its
    own process; a refinement from the same poses matches none of them again and finds the
    same constraints; a pair whose pose moved since is matched again."""
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    start = _perturbed(truth, np.random.default_rng(3))
    pairs = close_pairs(start, _WIDE.max_pair_distance)
    processes.start_process_server()
    ahead = MatchAhead(MatchSettings(_WIDE))
    try:
        early = [(i, j) for i, j in pairs if i < 3 and j < 3]  # the first three nodes only
        assert ahead.submit(start, {n: clouds[n] for n in range(3)}, {}, early) == len(early)
        assert ahead.submit(start, clouds, {}, pairs) == len(pairs) - len(early)
        assert ahead.submit(start, clouds, {}, pairs) == 0  # each pair once
        memory = ahead.memory()
    finally:
        ahead.close()
    assert ahead.matched == len(pairs)
    matched = []
    match_pair = pose_graph.match_pair

    def counting(scans, i, j, guess, settings):
        matched.append((i, j))
        return match_pair(scans, i, j, guess, settings)

    monkeypatch.setattr(pose_graph, 'match_pair', counting)  # here, not in the process
    scans = ScanSet(clouds)
    found = match_constraints(start, scans, _WIDE, memory=memory)
    assert not matched
    here = match_constraints(start, scans, _WIDE)
    assert len(here) >= 8
    _same_constraints(found, here)
    # node 5 moved 5 cm since: its pairs, and only they, are matched again
    moved = {n: compose(p, [0.0, 0.05, 0.0]) if n == 5 else p for n, p in start.items()}
    matched.clear()
    match_constraints(moved, scans, _WIDE, memory=ahead.memory())
    assert sorted(matched) == sorted(pair for pair in pairs if 5 in pair)
    assert ahead.submit(start, clouds, {}, [(0, 1)]) == 0  # closed: nothing more


def test_a_match_made_ahead_holds_near_the_pose_it_was_matched_from_then_near_its_result():
    """Hand-built: a match made during the exploration from ``guess`` that ICP moved 2 cm."""
    guess = np.array([1.0, 0.0, 0.0])
    found = Constraint(0, 1, np.array([1.02, 0.0, 0.0]), np.eye(3))
    memory = MatchMemory({(0, 1): PairMatch(guess, found, ahead=True)})
    # a relative pose 1 mm from the guess it was matched from: ICP would find it again
    near_guess = [(0, 1, guess + [0.001, 0.0, 0.0])]
    assert memory.recall(near_guess)[0].constraint is found
    # once recalled it is a round's match: it holds near its result, no longer near its guess
    assert memory.recall(near_guess) == [None]
    assert memory.recall([(0, 1, found.z + [0.0, 0.001, 0.0])])[0].constraint is found
    # a match of the last round (not ahead) never held near its guess
    plain = MatchMemory({(0, 1): PairMatch(guess, found)})
    assert plain.recall(near_guess) == [None]


@pytest.fixture
def no_processes(monkeypatch):
    """No process pool starts (``OSError('no more processes')``)."""

    def refuse(*_args, **_kwargs):
        raise OSError('no more processes')

    monkeypatch.setattr(pose_graph.concurrent.futures, 'ProcessPoolExecutor', refuse)


@pytest.mark.usefixtures('no_processes')
def test_matching_ahead_that_cannot_start_leaves_every_pair_to_the_refinement(caplog):
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    ahead = MatchAhead(MatchSettings(_WIDE))
    with caplog.at_level(logging.WARNING):
        assert ahead.submit(truth, clouds, {}, close_pairs(truth, 10.0)) == 0
    assert 'no more processes' in caplog.text
    assert ahead.submit(truth, clouds, {}, close_pairs(truth, 10.0)) == 0  # not tried again
    scans = ScanSet(clouds)
    _same_constraints(match_constraints(truth, scans, _WIDE, memory=ahead.memory()),
                      match_constraints(truth, scans, _WIDE))


def test_a_match_ahead_process_that_dies_leaves_its_pairs_to_the_refinement(caplog):
    import os
    import signal

    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    pairs = close_pairs(truth, 10.0)
    ahead = MatchAhead(MatchSettings(_WIDE))
    try:
        assert ahead.submit(truth, clouds, {}, pairs[:1]) == 1
        ahead.memory()  # the first pair matched: the process runs
        for process in list(ahead._executor._processes.values()):
            os.kill(process.pid, signal.SIGKILL)
        with caplog.at_level(logging.WARNING):
            ahead.submit(truth, clouds, {}, pairs)  # handed over, or refused: the pool broke
            memory = ahead.memory()
    finally:
        ahead.close()
    assert 'matching ahead in another process failed' in caplog.text
    assert ahead.matched == 1
    assert ahead.submit(truth, clouds, {}, pairs) == 0  # not tried again
    scans = ScanSet(clouds)
    _same_constraints(match_constraints(truth, scans, _WIDE, memory=memory),
                      match_constraints(truth, scans, _WIDE))


def test_a_scan_added_to_a_scan_set_replaces_the_one_held_and_its_features():
    clouds = _clouds(_room(), TRUE_POSES)
    scans = ScanSet({0: clouds[0]})
    first = scans.features(0)
    scans.add({0: clouds[1], 1: clouds[1]}, {1: np.zeros((1, 2))})
    assert scans.features(0) is not first
    np.testing.assert_array_equal(scans.features(0).cloud, scans.features(1).cloud)
    assert set(scans.clouds) == {0, 1} and scans.free_endpoints[1].shape == (1, 2)


@pytest.mark.usefixtures('no_processes')
def test_matching_falls_back_to_this_process_when_the_processes_cannot_start(caplog):
    truth = _in_root(TRUE_POSES)
    scans = ScanSet(_clouds(_room(), TRUE_POSES))
    start = _perturbed(truth, np.random.default_rng(3))
    with caplog.at_level(logging.WARNING), MatchWorkers(
        scans, MatchSettings(_WIDE), processes=2, min_pairs=1
    ) as workers:
        found = match_constraints(start, scans, _WIDE, workers=workers)
    _same_constraints(found, match_constraints(start, scans, _WIDE))
    assert 'no more processes' in caplog.text


def test_a_process_server_that_cannot_start_is_logged_and_the_explorer_still_made(
    monkeypatch, caplog
):
    from frontier_tree_explorer.core.config import ExplorerConfig
    from frontier_tree_explorer.core.explorer import Explorer

    def no_server():
        raise OSError('no more processes')

    monkeypatch.setattr(processes.multiprocessing.forkserver, 'ensure_running', no_server)
    with caplog.at_level(logging.WARNING):
        Explorer(ExplorerConfig().replace(refine__workers=2))
    assert 'no more processes' in caplog.text


def test_a_small_job_is_matched_in_this_process():
    scans = ScanSet(_clouds(_room(), TRUE_POSES))
    workers = MatchWorkers(scans, MatchSettings(_WIDE), processes=2)  # min_pairs: 200
    assert workers.match([(0, 1, np.zeros(3))]) is None
    assert MatchWorkers(scans, MatchSettings(_WIDE), processes=1, min_pairs=1).match(
        [(0, 1, np.zeros(3))]) is None


def test_far_pairs_and_bad_matches_give_no_constraint():
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    near = match_constraints(truth, clouds, RefineConfig(max_pair_distance=2.6))
    pairs = {(c.i, c.j) for c in near}
    assert pairs == {(0, 1), (2, 3)}  # the only nodes closer than 2.6 m
    # a cloud from somewhere else entirely does not match its neighbour
    shifted = dict(clouds)
    shifted[1] = _scan(room_segments(), [8.5, 6.0, 0.0])[:, ::-1]
    assert {(c.i, c.j) for c in match_constraints(
        truth, shifted, RefineConfig(max_pair_distance=2.6)
    )} == {(2, 3)}


def test_a_matchs_heading_counts_less_where_the_surfaces_it_shares_lie_near_together():
    # two scans of the whole room: the shared walls span metres, the heading has its sigma
    truth = _in_root(TRUE_POSES)
    near = match_constraints(truth, _clouds(_room(), TRUE_POSES),
                             RefineConfig(max_pair_distance=2.6))
    assert [c.sqrt_information[2, 2] * pose_graph.MATCH_SIGMA_RAD for c in near] == [1.0, 1.0]
    # the L-shaped room's two ends (5 m scanner) share one corner's walls: the lever arm is
    # under LEVER_ARM_M and the heading's sigma grows by LEVER_ARM_M over it
    ends = {0: np.array([1.5, 1.0, 0.0]), 1: np.array([1.5, 6.5, -0.4])}
    with np.errstate(invalid='ignore'):
        clouds = {n: raycast(room_segments(), p, max_range=5.0) for n, p in ends.items()}
    start = _in_root(ends)
    start[1] = compose(start[1], [0.05, -0.04, 0.01])
    (match,) = match_constraints(start, clouds, RefineConfig())
    features = ScanSet(clouds).features(1)
    seen = sm.overlap(clouds[0], features.cloud, match.z, 0.1)
    arm = sm.lever_arm(features.cloud, mask=seen, normals=features.normals)
    assert 0.3 < arm < pose_graph.LEVER_ARM_M
    assert match.sqrt_information[2, 2] == pytest.approx(
        arm / (pose_graph.LEVER_ARM_M * pose_graph.MATCH_SIGMA_RAD), rel=0.05)


def test_a_match_of_scans_that_share_little_is_accepted_on_its_consistency():
    # two ends of the L-shaped room with a 5 m scanner: eq. 3's ratio is about 0.2
    truth = {0: np.array([1.5, 1.0, 0.0]), 1: np.array([1.5, 6.5, -0.4])}
    with np.errstate(invalid='ignore'):
        clouds = {n: raycast(room_segments(), p, max_range=5.0) for n, p in truth.items()}
    start = _in_root(truth)
    start[1] = compose(start[1], [0.05, -0.04, 0.01])
    accepted = match_constraints(start, clouds, RefineConfig())
    assert [(c.i, c.j) for c in accepted] == [(0, 1)]
    assert np.hypot(*(accepted[0].z[:2] - _in_root(truth)[1][:2])) < 0.15
    assert abs(accepted[0].z[2] - _in_root(truth)[1][2]) < 0.01
    strict = RefineConfig(min_consistent_points=10**6)  # eq. 3 alone rejects it
    assert match_constraints(start, clouds, strict) == []


def test_corridor_match_does_not_move_a_node_along_the_corridor():
    segs = np.array([[0, 0, 40, 0], [0, 2, 40, 2]], dtype=float)  # a corridor, ends out of range
    truth = {0: np.array([10.0, 1.0, 0.0]), 1: np.array([13.0, 1.0, 0.0])}
    clouds = _clouds(segs, truth)
    start = _in_root(truth)
    start[1] = start[1] + np.array([0.2, 0.05, 0.0])  # off along and across the corridor
    constraints = match_constraints(start, clouds, RefineConfig())
    assert len(constraints) == 1
    refined = optimize(start, constraints, fixed=0)
    assert abs(refined[1][1] - 0.0) < 0.01  # across: corrected
    assert abs(refined[1][0] - 3.2) < 0.05  # along: the scan does not pin it, it stays


def test_edges_hold_nodes_without_matches_and_untouched_nodes_stay():
    poses = {0: np.zeros(3), 1: np.array([1.0, 0.0, 0.0]), 2: np.array([5.0, 5.0, 1.0])}
    edges = edge_constraints({(0, 1): (np.array([1.1, 0.0, 0.0]), 1e-4 * np.eye(3))})
    refined = optimize(poses, edges, fixed=0)
    np.testing.assert_allclose(refined[1], [1.1, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(refined[2], poses[2])
    np.testing.assert_allclose(refined[0], np.zeros(3))


def test_an_edge_the_matches_pull_away_from_is_reported_and_one_they_keep_is_not():
    poses = {0: np.zeros(3), 1: np.array([1.0, 0.0, 0.0]), 2: np.array([2.0, 0.0, 0.0])}
    edges = edge_constraints({
        (0, 1): (np.array([1.0, 0.0, 0.0]), 1e-4 * np.eye(3)),
        (1, 2): (np.array([1.0, 0.0, 0.0]), 1e-4 * np.eye(3)),
    })
    # a match (1 mm) that holds node 2 half a metre further: node 1 goes halfway with it
    slid = Constraint(0, 2, np.array([2.5, 0.0, 0.0]), np.eye(3) / 0.001)
    refined = optimize(poses, [slid, *edges], fixed=0)
    found = disagreements(refined, edges)
    assert sorted((d.i, d.j) for d in found) == [(0, 1), (1, 2)]
    assert all(d.sigmas > 10.0 for d in found)
    assert found[0].sigmas >= found[1].sigmas
    np.testing.assert_allclose(sum(d.offset_m for d in found), 0.5, atol=0.02)
    assert all(d.offset_rad < 1e-6 for d in found)
    kept = Constraint(0, 2, np.array([2.0, 0.0, 0.0]), np.eye(3) / 0.001)
    assert disagreements(optimize(poses, [kept, *edges], fixed=0), edges) == []


def test_no_constraints_changes_nothing():
    poses = {0: np.zeros(3), 1: np.array([1.0, 2.0, 0.5])}
    assert all(np.array_equal(optimize(poses, [], 0)[n], poses[n]) for n in poses)
    c = Constraint(0, 1, np.zeros(3), np.eye(3))
    assert set(optimize(poses, [c], 0)) == {0, 1}


def test_solve_drops_a_wrong_match_that_the_robust_loss_still_follows():
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    start = _perturbed(truth, np.random.default_rng(3))
    matches = match_constraints(start, clouds, _WIDE)
    good = next(c for c in matches if (c.i, c.j) == (0, 1))
    turned = Constraint(0, 1, compose(good.z, [0.0, 0.0, 0.05]), good.sqrt_information)  # 3 deg
    with_wrong = [*matches, turned]
    edges = edge_constraints({})
    followed = optimize(start, with_wrong, fixed=0)
    solved, dropped = solve(start, with_wrong, edges, fixed=0)
    assert dropped >= 1
    assert residual_norms(solved, [turned])[0] > 5.0  # the wrong match is off the solution
    assert _errors(solved, truth) < 0.01
    assert _errors(followed, truth) > 2 * _errors(solved, truth)
    assert solve(start, matches, edges, fixed=0)[1] == 0  # nothing to drop: one solution


def test_solve_drops_a_wrong_match_the_first_solution_half_follows():
    # half a degree off, as two matches of room_with_corner start 1 were (the pairs 6 m apart,
    # sharing a tenth of their points): the first solution bends towards it until its residual
    # is under 5 standard deviations, and with it the map stays turned
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    start = _perturbed(truth, np.random.default_rng(3))
    matches = match_constraints(start, clouds, _WIDE)
    good = next(c for c in matches if (c.i, c.j) == (0, 1))
    turned = Constraint(0, 1, compose(good.z, [0.0, 0.0, np.radians(0.5)]), good.sqrt_information)
    with_wrong = [c for c in matches if c is not good] + [turned]
    edges = edge_constraints({})
    followed = optimize(start, with_wrong, fixed=0)
    assert 2.0 < residual_norms(followed, [turned])[0] < 5.0
    solved, dropped = solve(start, with_wrong, edges, fixed=0)
    assert dropped == 1
    assert _errors(solved, truth) < 0.5 * _errors(followed, truth)


def test_keyframe_pairs_take_the_nearest_nodes_and_keyframes_within_the_radius_once():
    nodes = {0: np.zeros(3), 1: np.array([4.0, 0.0, 0.0]), 2: np.array([30.0, 0.0, 0.0])}
    keyframes = {-1: np.array([1.0, 0.0, 0.0]), -2: np.array([1.8, 0.0, 0.0]),
                 -3: np.array([3.0, 0.0, 0.0])}
    linked = {(-2, -1), (-3, -2)}  # consecutive keyframes: odometry joins them already
    config = RefineConfig(keyframe_node_matches=1, keyframe_matches=1, keyframe_radius=6.0)
    pairs = keyframe_pairs(nodes, keyframes, linked, config)
    assert len(pairs) == len(set(pairs))
    # each keyframe's nearest node (node 2 is beyond the radius); -1 and -3 are each other's
    # nearest keyframe not linked to them, a pair taken once
    assert set(pairs) == {(-1, 0), (-2, 0), (-3, 1), (-3, -1)}
    assert keyframe_pairs(nodes, keyframes, linked, RefineConfig(keyframe_node_matches=0)) == []
    assert close_pairs(nodes, 5.0) == [(0, 1)]


def _hall_with_pillars():
    """A 14 x 4 m hall with four square pillars: a scan pins the position along it."""
    segs = [[0, 0, 14, 0], [14, 0, 14, 4], [14, 4, 0, 4], [0, 4, 0, 0]]
    for x, y in ((2.5, 1.0), (6.0, 3.0), (9.5, 1.0), (12.5, 3.0)):
        segs += [[x, y, x + 0.4, y], [x + 0.4, y, x + 0.4, y + 0.4],
                 [x + 0.4, y + 0.4, x, y + 0.4], [x, y + 0.4, x, y]]
    return np.array(segs, dtype=float)


ODOMETRY_COVARIANCE = np.diag([0.04**2, 0.04**2, 0.01**2])  # a 2 m hop of 2 % odometry


def test_loop_pairs_join_the_two_ends_of_a_loop_and_not_scans_already_near_in_the_graph():
    # a square loop walked from (0, 0) round to (0, 2), a scan every 2 m, each linked to the
    # next: the first and the last are 2 m apart and 30 m apart over the links
    corners = np.array([[0, 0], [8, 0], [8, 8], [0, 8], [0, 2]], dtype=float)
    legs = zip(corners[:-1], corners[1:], strict=True)
    walk = np.vstack([np.linspace(a, b, 5)[:-1] for a, b in legs] + [corners[-1:]])
    poses = {k: np.array([x, y, 0.0]) for k, (x, y) in enumerate(walk)}
    last = len(walk) - 1
    linked = [(k, k + 1) for k in range(last)]
    pairs = pose_graph.loop_pairs(poses, linked, 3.0)
    assert (0, last) in pairs
    assert (0, last - 1) not in pairs  # 4 m apart: beyond the distance asked for
    # every chosen pair is a loop apart: no two scans within a few links of each other
    assert all(b - a > 4 for a, b in pairs)
    # once matched, the ends are near over the pairs, and nothing more is chosen there
    assert (0, last) not in pose_graph.loop_pairs(poses, linked + [(0, last)], 3.0)
    # each scan takes at most its share, the nearest first
    assert max(sum(k in p for p in pose_graph.loop_pairs(poses, linked, 9.0, per_scan=1))
               for k in poses) == 1


def test_keyframes_between_far_nodes_correct_what_the_nodes_alone_cannot():
    segs = _hall_with_pillars()
    xs = [1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0]  # node 0, five keyframes, node 1
    ids = [0, -1, -2, -3, -4, -5, 1]
    truth_world = {n: np.array([x, 2.0, 0.0]) for n, x in zip(ids, xs, strict=True)}
    truth = _in_root(truth_world)
    clouds = _clouds(segs, truth_world)
    # odometry that drifts: 2 % long and turning 0.3 degree per hop
    links = {}
    for a, b in zip(ids[:-1], ids[1:], strict=True):
        z = relative(truth[a], truth[b])
        links[(a, b)] = (np.array([1.02 * z[0], z[1], z[2] + 0.005]), ODOMETRY_COVARIANCE)
    start = {0: np.zeros(3)}
    for a, b in zip(ids[:-1], ids[1:], strict=True):
        start[b] = compose(start[a], links[(a, b)][0])
    config = RefineConfig(keyframe_radius=8.0)
    nodes = {n: start[n] for n in (0, 1)}
    keyframes = {n: start[n] for n in ids[1:-1]}
    assert close_pairs(nodes, config.max_pair_distance) == []  # 12 m apart: not matched
    alone = solve(nodes, [], edge_constraints({(0, 1): (start[1], 6 * ODOMETRY_COVARIANCE)}), 0)[0]
    assert np.hypot(*(alone[1][:2] - truth[1][:2])) > 0.2
    linked = {(min(a, b), max(a, b)) for a, b in links}
    pairs = keyframe_pairs(nodes, keyframes, linked, config)
    matches = match_constraints(start, clouds, config, pairs=pairs)
    assert len(matches) >= 6
    refined, _ = solve(start, matches, edge_constraints(links), 0)
    assert _errors({1: refined[1]}, {1: truth[1]}) < 0.03
    assert abs(refined[1][2] - truth[1][2]) < 0.01


def test_matching_processes_do_not_run_an_unguarded_main_script_again(tmp_path) -> None:
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    script = tmp_path / 'explore.py'  # no ``if __name__ == '__main__'``: run again on import
    script.write_text(
        f'import sys\nsys.path.insert(0, {str(here)!r})\n'
        'print("top level ran", flush=True)\n'
        'import test_pose_graph as t\n'
        'from frontier_tree_explorer.core.pose_graph import (\n'
        '    MatchSettings, MatchWorkers, ScanSet, match_constraints)\n'
        'truth = t._in_root(t.TRUE_POSES)\n'
        'scans = ScanSet(t._clouds(t._room(), t.TRUE_POSES))\n'
        'with MatchWorkers(scans, MatchSettings(t._WIDE), processes=2, min_pairs=1) as w:\n'
        '    found = match_constraints(truth, scans, t._WIDE, workers=w)\n'
        '    print("matched in processes", w.started, len(found), flush=True)\n'
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.count('top level ran') == 1, out.stdout + out.stderr
    assert 'matched in processes True' in out.stdout
    assert 'failed' not in out.stderr


def _ahead_holding(clouds, poses, pairs):
    """A running ``MatchAhead`` that holds the scans of ``pairs`` (all matched once)."""
    processes.start_process_server()
    ahead = MatchAhead(MatchSettings(_WIDE))
    assert ahead.submit(poses, clouds, {}, pairs) == len(pairs)
    ahead.memory()
    return ahead


def test_pairs_shared_with_the_match_ahead_process_are_the_constraints_matched_here(
    monkeypatch,
):
    """``SharedMatching``: the process and this one share the pairs; the same constraints in
    the same order as one process, and this process matches only part of them."""
    monkeypatch.setattr(pose_graph, 'SHARE_PART', 2)
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    start = _perturbed(truth, np.random.default_rng(5))
    pairs = close_pairs(start, _WIDE.max_pair_distance)
    ahead = _ahead_holding(clouds, start, pairs)
    matched_here = []
    match_pair = pose_graph.match_pair

    def counting(scans, i, j, guess, settings):
        matched_here.append((i, j))
        return match_pair(scans, i, j, guess, settings)

    try:
        scans = ScanSet(clouds)
        shared = pose_graph.SharedMatching(ahead, scans, MatchSettings(_WIDE))
        monkeypatch.setattr(pose_graph, 'match_pair', counting)
        with shared:
            found = match_constraints(start, scans, _WIDE, pairs=pairs, workers=shared)
        assert ahead.running  # the explorer stops it, not the refinement
        monkeypatch.setattr(pose_graph, 'match_pair', match_pair)
        here = match_constraints(start, scans, _WIDE, pairs=pairs)
    finally:
        ahead.close()
    assert len(here) >= 8
    assert [(c.i, c.j) for c in found] == [(c.i, c.j) for c in here]
    _same_constraints(found, here)
    assert len(matched_here) < len(pairs)


def test_pairs_with_a_scan_the_match_ahead_process_lacks_are_matched_here(monkeypatch):
    monkeypatch.setattr(pose_graph, 'SHARE_PART', 1)
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    pairs = close_pairs(truth, 10.0)
    held = [(i, j) for i, j in pairs if 5 not in (i, j)]
    ahead = _ahead_holding({n: c for n, c in clouds.items() if n != 5}, truth, held)
    try:
        assert not ahead.holds(0, 5)
        scans = ScanSet(clouds)
        shared = pose_graph.SharedMatching(ahead, scans, MatchSettings(_WIDE))
        found = match_constraints(truth, scans, _WIDE, pairs=pairs, workers=shared)
    finally:
        ahead.close()
    here = match_constraints(truth, ScanSet(clouds), _WIDE, pairs=pairs)
    assert any(5 in (c.i, c.j) for c in here)
    _same_constraints(found, here)


def test_a_match_ahead_process_that_dies_while_sharing_leaves_its_parts_here(
    caplog, monkeypatch,
):
    import os
    import signal

    monkeypatch.setattr(pose_graph, 'SHARE_PART', 1)
    truth = _in_root(TRUE_POSES)
    clouds = _clouds(_room(), TRUE_POSES)
    pairs = close_pairs(truth, 10.0)
    ahead = _ahead_holding(clouds, truth, pairs)
    for process in list(ahead._executor._processes.values()):
        os.kill(process.pid, signal.SIGKILL)
    try:
        scans = ScanSet(clouds)
        shared = pose_graph.SharedMatching(ahead, scans, MatchSettings(_WIDE))
        with caplog.at_level(logging.WARNING):
            found = match_constraints(truth, scans, _WIDE, pairs=pairs, workers=shared)
    finally:
        ahead.close()
    assert 'matching ahead in another process failed' in caplog.text
    assert caplog.text.count('matching ahead in another process failed') == 1
    assert not ahead.running
    _same_constraints(found, match_constraints(truth, ScanSet(clouds), _WIDE, pairs=pairs))
