"""Tests of core.scan_matching: direction histogram, eqs. 1 to 3, match_scans."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from frontier_tree_explorer.core.errors import ScanMatchError
from frontier_tree_explorer.core.geometry import relative, transform_points, wrap_angle
from frontier_tree_explorer.core.scan_matching import (
    MAX_BHATTACHARYYA,
    RangeProfile,
    align_point_to_line,
    bhattacharyya_distance,
    consistency_counts,
    direction_histogram,
    facing,
    lever_arm,
    lever_arm_of,
    line_information,
    match_scans,
    matching_ratio,
    normal_information,
    overlap,
    refine_pose,
    search_histograms,
    similarity,
    surface_normals,
    tree_of,
    visible_to_both,
)

SHARED = Path(__file__).resolve().parents[2] / '..' / 'shared'
LASER = SHARED / 'data' / 'laser'


# ------------------------------------------------------------------------------------------
# A small ray-cast world: an L-shaped room with a pillar and two inner walls.


def room_segments() -> np.ndarray:
    poly = np.array([[0, 0], [10, 0], [10, 4], [6, 4], [6, 8], [0, 8]], dtype=float)
    segs = [np.r_[poly[i], poly[(i + 1) % len(poly)]] for i in range(len(poly))]
    segs += [[2, 5, 2.6, 5], [2.6, 5, 2.6, 5.6], [2.6, 5.6, 2, 5.6], [2, 5.6, 2, 5]]
    segs += [[3.5, 0, 3.5, 2.5], [8, 1.5, 9, 2.8]]
    return np.array(segs, dtype=float)


def far_room_segments() -> np.ndarray:
    """A different place: a long corridor with niches and a round-ish room."""
    segs = [[0, 0, 20, 0], [0, 2, 20, 2], [0, 0, 0, 2], [20, 0, 20, 2]]
    for x in (3.0, 7.5, 13.0):
        segs += [[x, 2, x, 3], [x, 3, x + 1.2, 3], [x + 1.2, 3, x + 1.2, 2]]
    ang = np.linspace(0, 2 * np.pi, 13)
    ring = np.c_[10 + 1.0 * np.cos(ang), -3 + 1.0 * np.sin(ang)]
    segs += [[*ring[i], *ring[i + 1]] for i in range(12)]
    return np.array(segs, dtype=float)


def raycast(segs, pose, beams=720, max_range=8.0, noise=0.0, rng=None) -> np.ndarray:
    """Return the (N, 2) points [m] of a 360 deg scan from ``pose`` in the sensor frame."""
    ang = np.linspace(-np.pi, np.pi, beams, endpoint=False)
    d = np.stack([np.cos(ang + pose[2]), np.sin(ang + pose[2])], axis=1)
    p1, e = segs[:, :2], segs[:, 2:] - segs[:, :2]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    w = p1[None] - np.asarray(pose[:2])
    with np.errstate(all='ignore'):
        r = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (r > 1e-6) & (u >= 0) & (u <= 1)
    r = np.where(ok, r, np.inf).min(axis=1)
    if noise:
        r = r + rng.normal(0.0, noise, r.shape)
    keep = r < max_range
    return np.stack([r[keep] * np.cos(ang[keep]), r[keep] * np.sin(ang[keep])], axis=1)


def rotate(points: np.ndarray, theta: float) -> np.ndarray:
    return transform_points([0.0, 0.0, theta], points)


# ------------------------------------------------------------------------------------------
# Direction histogram and eqs. 1 and 2


def test_histogram_of_a_square_hand_computed():
    # Points on the four sides of an axis-aligned square, 0.1 m apart: walls along x (0 deg)
    # and along y (90 deg); corner triples fall between. Mass sits in bins 0 and 90.
    side = np.arange(0.0, 2.0, 0.1)
    pts = np.vstack([
        np.c_[side - 1, np.full_like(side, -1)], np.c_[np.full_like(side, 1), side - 1],
        np.c_[1 - side, np.full_like(side, 1)], np.c_[np.full_like(side, -1), 1 - side],
    ])
    h = direction_histogram(pts, min_spacing=0.0)
    assert h.shape == (180,)
    assert h.sum() == pytest.approx(1.0)
    # 80 points: 76 triples on a side (0 or 90 deg), 4 corner triples on a diagonal.
    assert h[0] + h[179] + h[89] + h[90] == pytest.approx(76 / 80)
    assert h[44] + h[45] + h[134] + h[135] == pytest.approx(4 / 80)


def test_histogram_of_a_line_at_30_degrees():
    t = np.linspace(1.0, 3.0, 30)
    pts = np.c_[t * math.cos(math.radians(30.5)), t * math.sin(math.radians(30.5))]
    h = direction_histogram(pts, sort=False, min_spacing=0.0)
    # 28 interior triples all at 30.5 deg; the two wrap-around triples are skipped (gap).
    assert h[30] == pytest.approx(1.0)


def test_histogram_skips_gaps_and_empty_input():
    assert direction_histogram(np.zeros((0, 2))).sum() == 0.0
    far = np.array([[0.0, 1.0], [5.0, 1.0], [10.0, 1.0], [15.0, 1.0]])
    assert direction_histogram(far).sum() == 0.0  # every neighbour beyond max_gap


_CLOUD = raycast(room_segments(), [3.0, 2.0, 0.4])


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=-179, max_value=180))
def test_rotated_cloud_gives_shifted_histogram(deg):
    h = direction_histogram(_CLOUD, min_spacing=0.0)
    hr = direction_histogram(rotate(_CLOUD, math.radians(deg)), min_spacing=0.0)
    expected = np.roll(h, deg)
    # Up to the floating-point rounding of an angle sitting on a bin edge: at most two points.
    assert np.abs(hr - expected).sum() <= 4.0 / len(_CLOUD)
    _, shift, dist = similarity(hr, h)
    assert shift % 180 == deg % 180
    assert dist < 0.01


@settings(max_examples=15, deadline=None)
@given(st.integers(min_value=-179, max_value=180))
def test_thinned_histogram_still_recovers_rotation(deg):
    h = direction_histogram(_CLOUD)
    hr = direction_histogram(rotate(_CLOUD, math.radians(deg)))
    _, shift, dist = similarity(hr, h)
    assert min((shift - deg) % 180, (deg - shift) % 180) <= 1
    assert dist < 0.05


def test_bhattacharyya_hand_computed():
    h = np.zeros(180)
    h[[0, 1]] = 0.5
    assert bhattacharyya_distance(h, h) == pytest.approx(0.0, abs=1e-12)
    g = np.zeros(180)
    g[[1, 2]] = 0.5
    assert bhattacharyya_distance(h, g) == pytest.approx(-math.log(0.5))  # eq. 1
    disjoint = np.zeros(180)
    disjoint[100] = 1.0
    assert bhattacharyya_distance(h, disjoint) == MAX_BHATTACHARYYA
    assert math.isfinite(MAX_BHATTACHARYYA)


def test_similarity_hand_computed():
    h = np.zeros(180)
    h[[10, 11]] = 0.5
    g = np.zeros(180)
    g[[40, 41]] = 0.5  # h is g shifted by -30 = 150 deg
    sim, shift, dist = similarity(h, g)
    assert shift == 150
    assert dist == pytest.approx(0.0, abs=1e-9)
    assert sim == math.inf or sim > 1e6
    sim, shift, dist = similarity(h, np.roll(h, 0))
    assert shift == 180  # no shift is reported as 180 (dtheta = 1..180)
    other = np.zeros(180)
    other[[12, 13]] = [0.7, 0.3]  # best at shift -2: sqrt(0.35) + sqrt(0.15)
    sim, shift, dist = similarity(h, other)
    assert shift == 178
    assert dist == pytest.approx(-math.log(math.sqrt(0.35) + math.sqrt(0.15)))
    assert sim == pytest.approx(1.0 / dist)  # eq. 2


def test_search_histograms_matches_brute_force():
    rng = np.random.default_rng(3)
    stored = rng.random((25, 180)) ** 4
    stored /= stored.sum(axis=1, keepdims=True)
    h = np.roll(stored[7], 33)
    dist, shifts = search_histograms(h, stored)
    assert dist.shape == (25,) and shifts.shape == (25,)
    for m in range(25):
        brute = [bhattacharyya_distance(h, np.roll(stored[m], s)) for s in range(1, 181)]
        assert dist[m] == pytest.approx(min(brute), abs=1e-9)
        assert shifts[m] == 1 + int(np.argmin(brute))
    assert shifts[7] == 33 and dist[7] == pytest.approx(0.0, abs=1e-9)
    empty_d, empty_s = search_histograms(h, np.zeros((0, 180)))
    assert empty_d.shape == (0,) and empty_s.shape == (0,)


# ------------------------------------------------------------------------------------------
# Eq. 3


def test_matching_ratio_hand_computed():
    ref = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    cur = np.array([[0.05, 0.0], [1.0, 0.2], [2.0, 0.09], [10.0, 0.0], [11.0, 0.0]])
    # Two current points within 0.1 m; min(N_i, N_j) = 4.
    assert matching_ratio(ref, cur, 0.1) == pytest.approx(0.5)
    assert matching_ratio(ref, cur, 0.25) == pytest.approx(0.75)
    assert matching_ratio(ref, np.zeros((0, 2)), 0.1) == 0.0
    assert matching_ratio(ref[:1], cur[:3], 0.3) == 1.0  # clipped at 1


# ------------------------------------------------------------------------------------------
# match_scans


def _angle_error(a: float, b: float) -> float:
    return abs(float(wrap_angle(a - b)))


@settings(max_examples=12, deadline=None)
@given(
    st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-math.pi, math.pi),
    st.floats(-math.pi, math.pi), st.integers(0, 2**16),
)
def test_match_recovers_known_transform(dx, dy, heading0, heading1, seed):
    rng = np.random.default_rng(seed)
    segs = room_segments()
    # Both poses stay in the open part of the room (x in 3.7..6.3 m, right of the inner wall).
    p0 = np.array([5.0 + rng.uniform(-0.8, 0.8), 2.0 + rng.uniform(-1.0, 1.0), heading0])
    p1 = np.array([p0[0] + dx, p0[1] + dy, heading1])
    ref = raycast(segs, p0, noise=0.005, rng=rng)
    cur = raycast(segs, p1, noise=0.005, rng=rng)
    truth = relative(p0, p1)
    res = match_scans(ref, cur)
    assert np.hypot(*(res.transform[:2] - truth[:2])) < 0.02
    assert _angle_error(res.transform[2], truth[2]) < math.radians(0.5)
    # High ratio: as high as at the true transform (occlusions keep both below 1 up close).
    at_truth = matching_ratio(ref, transform_points(truth, cur), 0.1)
    assert res.matching_ratio > min(0.85, at_truth - 0.02)
    assert res.matching_ratio > 0.6
    assert res.candidates_tried >= 2


def test_match_with_initial_guess_and_without_search():
    rng = np.random.default_rng(5)
    segs = room_segments()
    p0, p1 = np.array([2.5, 1.5, 0.3]), np.array([2.9, 1.2, 2.0])
    ref = raycast(segs, p0, noise=0.005, rng=rng)
    cur = raycast(segs, p1, noise=0.005, rng=rng)
    truth = relative(p0, p1)
    guess = truth + np.array([0.2, -0.15, 0.1])
    res = match_scans(ref, cur, guess, translation_search=False)
    assert np.hypot(*(res.transform[:2] - truth[:2])) < 0.02
    assert _angle_error(res.transform[2], truth[2]) < math.radians(0.5)
    assert res.candidates_tried == 5  # the guess and 2 peaks x (theta, theta + pi)


def test_unrelated_places_give_low_ratio():
    rng = np.random.default_rng(11)
    ref = raycast(room_segments(), [3.0, 2.0, 0.0], noise=0.005, rng=rng)
    cur = raycast(far_room_segments(), [10.0, 1.0, 0.7], noise=0.005, rng=rng)
    res = match_scans(ref, cur)
    assert res.matching_ratio < 0.5
    same = match_scans(ref, raycast(room_segments(), [3.1, 2.1, 1.0], noise=0.005, rng=rng))
    assert same.matching_ratio > 0.9


def test_too_few_points_raise():
    pts = raycast(room_segments(), [3.0, 2.0, 0.0])
    with pytest.raises(ScanMatchError, match='at least 10'):
        match_scans(pts, pts[:9])
    with pytest.raises(ScanMatchError):
        match_scans(np.full((20, 2), np.nan), pts)


# ------------------------------------------------------------------------------------------
# Real logs (skipped when ../shared is absent)


@pytest.mark.parametrize(
    ('path', 'gap'),
    [('fr079/freiburg-079-corrected.log.gz', 5), ('aces/aces-corrected.log.gz', 1)],
)
def test_real_consecutive_pairs_agree_with_poses(path, gap):
    log_path = LASER / path
    if not log_path.exists():
        pytest.skip(f'{log_path} not available')
    from frontier_tree_explorer.tools.carmen import read_carmen

    lasers = read_carmen(log_path).lasers
    errs = []
    for i in np.linspace(0, len(lasers) - gap - 1, 25).astype(int):
        a, b = lasers[i], lasers[i + gap]
        truth = relative(a.laser_pose, b.laser_pose)
        # 40 m: below ACES's 50 m no-return value (FR079's 81.9 m is above its 80.99 m max).
        res = match_scans(a.points(40.0), b.points(40.0), truth)
        errs.append([np.hypot(*(res.transform[:2] - truth[:2])),
                     _angle_error(res.transform[2], truth[2])])
    errs = np.array(errs)
    assert np.median(errs[:, 0]) < 0.05
    assert np.median(errs[:, 1]) < math.radians(1.0)


# ------------------------------------------------------------------------------------------
# Localization helpers: ICP from a guess, and how well a scan pins each direction


def test_refine_pose_recovers_a_small_offset_from_the_guess():
    segs = room_segments()
    ref_pose = np.array([3.0, 3.0, 0.0])
    cur_pose = np.array([3.25, 2.85, 0.06])
    reference = raycast(segs, ref_pose)
    current = raycast(segs, cur_pose)
    truth = relative(ref_pose, cur_pose)
    result = refine_pose(reference, current, np.zeros(3))
    assert np.hypot(*(result.transform[:2] - truth[:2])) < 0.02
    assert abs(wrap_angle(result.transform[2] - truth[2])) < math.radians(0.5)
    assert result.matching_ratio > 0.9
    with pytest.raises(ScanMatchError):
        refine_pose(reference[:5], current, np.zeros(3))


def _pose_error(pose: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Translation [m] and heading [rad] errors of ``pose`` against ``truth``."""
    error = relative(truth, pose)
    return float(np.hypot(error[0], error[1])), abs(float(error[2]))


def test_point_to_line_finds_the_pose_point_to_point_ends_short_of():
    # two noisy scans of the room 2.3 m apart sample its walls at other places: point to point,
    # a point between two of the other scan's points pulls along the wall as well, and kiss-icp
    # stops once a step is below 1e-3 (a heading step of 0.06 degrees)
    segs = room_segments()
    ref_pose, cur_pose = np.array([3.0, 3.0, 0.0]), np.array([4.9, 1.7, 0.4])
    truth = relative(ref_pose, cur_pose)
    guess = truth + np.array([0.06, -0.04, 0.02])
    errors = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        reference = raycast(segs, ref_pose, beams=1364, noise=0.01, rng=rng)
        current = raycast(segs, cur_pose, beams=1364, noise=0.01, rng=rng)
        normals = (surface_normals(reference), surface_normals(current))
        point_to_point = refine_pose(reference, current, guess, voxel_pyramid=(0.25, 0.1))
        line = align_point_to_line(
            reference, normals[0], current, normals[1], point_to_point.transform, distance=0.1
        )
        errors.append(_pose_error(point_to_point.transform, truth) + _pose_error(line, truth))
        polished = refine_pose(reference, current, guess, voxel_pyramid=(0.25, 0.1),
                               point_to_line=True, normals=normals)
        assert np.allclose(polished.transform, line)
    p2p_m, p2p_rad, line_m, line_rad = np.mean(errors, axis=0)
    assert line_rad < 0.5 * p2p_rad and line_m < p2p_m
    assert np.max(errors, axis=0)[2] < 0.003 and np.max(errors, axis=0)[3] < math.radians(0.05)


def test_point_to_line_leaves_a_corridors_length_where_it_was():
    rng = np.random.default_rng(2)
    segs = np.array([[-9.0, 1.0, 9.0, 1.0], [-9.0, -1.0, 9.0, -1.0]])
    reference = raycast(segs, [0.0, 0.0, 0.0], beams=1364, noise=0.01, rng=rng)
    current = raycast(segs, [0.5, 0.1, 0.05], beams=1364, noise=0.01, rng=rng)
    start = np.array([0.8, 0.13, 0.06])  # 0.3 m too far along the corridor
    pose = align_point_to_line(
        reference, surface_normals(reference), current, surface_normals(current), start,
        distance=0.1,
    )
    assert abs(pose[0] - start[0]) < 0.02  # nothing pins the length: it stays
    assert abs(pose[1] - 0.1) < 0.005 and abs(pose[2] - 0.05) < math.radians(0.1)


def thin_wall_segments() -> np.ndarray:
    """A 10 x 6 m room split at x = 5 by a 0.2 m thick wall with a door at its top end."""
    segs = [[0, 0, 10, 0], [10, 0, 10, 6], [10, 6, 0, 6], [0, 6, 0, 0]]
    segs += [[4.9, 0, 4.9, 4], [4.9, 4, 5.1, 4], [5.1, 4, 5.1, 0]]
    return np.array(segs, dtype=float)


def test_facing_keeps_only_the_face_of_a_thin_wall_both_scanners_see():
    left, right = np.array([3.0, 2.0, 0.0]), np.array([7.0, 2.0, 0.0])
    a = raycast(thin_wall_segments(), left, beams=1440)
    keep = facing(a, relative(left, right)[:2])
    world = a + left[:2]
    near_face = (np.abs(world[:, 0] - 4.9) < 0.01) & (world[:, 1] > 0.3) & (world[:, 1] < 3.7)
    assert near_face.sum() > 50
    assert not keep[near_face].any()  # the right scanner sees the wall's other face
    outer = world[:, 1] < 0.01
    assert keep[outer].mean() > 0.95  # both see the floor-side wall from inside


def test_refine_pose_on_both_clouds_does_not_match_a_thin_wall_face_onto_the_other():
    rng = np.random.default_rng(3)
    left, right = np.array([3.0, 2.0, 0.0]), np.array([6.0, 4.8, 0.3])  # right: by the door
    a = raycast(thin_wall_segments(), left, beams=1440, noise=0.005, rng=rng)
    b = raycast(thin_wall_segments(), right, beams=1440, noise=0.005, rng=rng)
    truth = relative(left, right)
    result = refine_pose(a, b, truth + np.array([0.05, -0.05, 0.01]), both_clouds=True)
    assert np.hypot(*(result.transform[:2] - truth[:2])) < 0.02
    ref, cur = visible_to_both(a, b, truth)
    assert len(ref) < len(a) and len(cur) < len(b)


def test_overlap_marks_the_points_the_reference_also_has():
    xs = np.arange(0.0, 4.0, 0.05)
    wall = np.c_[xs, np.full_like(xs, 1.0)]
    seen = overlap(wall[: len(xs) // 2], wall, np.zeros(3), 0.1)
    assert seen[: len(xs) // 2].all() and not seen[len(xs) // 2 + 2:].any()


def test_normal_information_of_a_noisy_corridor_leaves_its_length_free():
    rng = np.random.default_rng(0)
    segs = np.array([[-8.0, 1.0, 8.0, 1.0], [-8.0, -1.0, 8.0, -1.0]])
    corridor = raycast(segs, [0.0, 0.0, 0.0], beams=1440, noise=0.01, rng=rng)
    vals = np.linalg.eigvalsh(normal_information(corridor))
    assert vals[0] < 0.03 * vals[1]


def test_normal_information_of_a_corridor_and_of_a_room():
    xs = np.arange(-6.0, 6.0, 0.05)
    corridor = np.vstack([np.c_[xs, np.full_like(xs, 1.0)], np.c_[xs, np.full_like(xs, -1.0)]])
    vals, vecs = np.linalg.eigh(normal_information(corridor))
    assert vals[0] < 1e-6 * vals[1]  # nothing pins the position along x
    assert abs(vecs[0, 0]) == pytest.approx(1.0, abs=1e-6)
    room_vals = np.linalg.eigvalsh(normal_information(raycast(room_segments(), [3.0, 3.0, 0.0])))
    assert room_vals[0] > 0.2 * room_vals[1]


def test_lever_arm_of_one_wall_is_its_spread_and_a_door_frame_turns_a_match_freely():
    xs = np.arange(-2.0, 2.0, 0.01)
    wall = np.c_[xs + 5.0, np.full_like(xs, 2.0)]  # 4 m of wall, 5 m off to the side
    # a heading error moves the wall's ends across it by +-2 m times the error: the spread of
    # its points along it (std of a uniform 4 m), wherever the centre of the turn
    assert lever_arm(wall) == pytest.approx(4.0 / np.sqrt(12.0), rel=0.02)
    room = raycast(room_segments(), [3.0, 3.0, 0.0])
    door = room[np.hypot(*(room - room[np.argmin(room[:, 0])]).T) < 0.4]  # 0.4 m of a corner
    assert lever_arm(room) > 2.0
    assert lever_arm(door) < 0.4
    assert lever_arm(room, mask=np.zeros(len(room), dtype=bool)) == 0.0


def test_line_information_holds_the_normal_information_and_the_lever_arm():
    room = raycast(room_segments(), [3.0, 3.0, 0.0])
    half = np.arange(len(room)) % 2 == 0
    info = line_information(room, mask=half)
    assert info.shape == (3, 3)
    np.testing.assert_allclose(info, info.T)
    np.testing.assert_allclose(info[:2, :2], normal_information(room, mask=half), atol=1e-12)
    assert lever_arm_of(info) == pytest.approx(lever_arm(room, mask=half))
    # about the origin, a pure turn moves each point by |p| along its wall's tangent: the
    # heading information is then the mean of (n . perp(p))^2, not 0
    assert info[2, 2] > 1.0
    assert not line_information(room, mask=np.zeros(len(room), dtype=bool)).any()


# ------------------------------------------------------------------------------------------
# Free-space consistency


def test_range_profile_keeps_the_nearest_point_and_free_endpoints_of_empty_bins():
    points = np.array([[2.0, 0.001], [3.0, 0.001], [0.0, 1.5]])
    ends = np.array([[0.0, -8.0], [4.0, 0.001]])  # no return straight back; ahead a point is
    profile = RangeProfile.of(points, ends)
    assert np.nanmin(profile.ranges) == pytest.approx(1.5)
    assert np.count_nonzero(np.isfinite(profile.ranges)) == 3
    assert sorted(np.round(profile.ranges[np.isfinite(profile.ranges)], 3)) == [1.5, 2.0, 8.0]


def test_consistency_counts_tell_walls_in_free_space_from_walls_the_scanner_could_not_see():
    segs = room_segments()
    a, b = np.array([1.5, 1.0, 0.0]), np.array([1.5, 6.5, -0.4])
    with np.errstate(invalid='ignore'):
        ca, cb = raycast(segs, a, max_range=5.0), raycast(segs, b, max_range=5.0)
    profile = RangeProfile.of(ca)
    truth = relative(a, b)
    matched, through = consistency_counts(ca, profile, cb, truth, distance=0.1)
    assert matched > 100 and through == 0  # what a could not see does not count against it
    assert matched < 0.3 * len(cb)  # ... though eq. 3 would call the scans unrelated
    for error in ([0.4, 0.0, 0.0], [0.0, 0.0, 0.1]):  # b's walls now stand in a's free space
        matched, through = consistency_counts(ca, profile, cb, truth + error, distance=0.1)
        assert through > matched


def test_counts_and_ratio_with_faces_do_not_match_a_thin_wall_face_to_the_other():
    # a 0.08 m wall: its two faces lie within the 0.1 m correspondence distance
    segs = np.array([[0, 0, 10, 0], [10, 0, 10, 6], [10, 6, 0, 6], [0, 6, 0, 0],
                     [4.96, 0, 4.96, 4], [4.96, 4, 5.04, 4], [5.04, 4, 5.04, 0]], dtype=float)
    left, right = np.array([3.0, 2.0, 0.0]), np.array([7.0, 2.0, 2.5])
    a, b = raycast(segs, left, beams=1440), raycast(segs, right, beams=1440)
    truth = relative(left, right)
    profile = RangeProfile.of(a)
    on_wall = np.abs(transform_points(right, b)[:, 0] - 5.04) < 0.01
    plain, _ = consistency_counts(a, profile, b, truth, distance=0.1)
    faces, _ = consistency_counts(a, profile, b, truth, distance=0.1,
                                  normals=(surface_normals(a), surface_normals(b)))
    assert on_wall.sum() > 100
    assert plain - faces == pytest.approx(on_wall.sum(), abs=10)  # the far face: no match now
    assert faces > 100  # the room's outer walls both scanners see still match
    fine = {'both_clouds': True, 'voxel_pyramid': (0.05,)}  # ICP stays within 2 cm of the truth
    plain_ratio = refine_pose(a, b, truth, **fine).matching_ratio
    face_ratio = refine_pose(a, b, truth, same_face_ratio=True, **fine).matching_ratio
    assert plain_ratio - face_ratio == pytest.approx(on_wall.sum() / min(len(a), len(b)), abs=0.02)


def test_normals_computed_once_give_the_same_faces_and_must_fit_the_cloud():
    cloud = raycast(room_segments(), np.array([2.0, 2.0, 0.3]))
    normals = surface_normals(cloud)
    viewpoint = np.array([3.0, 1.0])
    np.testing.assert_array_equal(
        facing(cloud, viewpoint, normals=normals), facing(cloud, viewpoint)
    )
    with pytest.raises(ValueError, match='normals given'):
        facing(cloud[:-1], viewpoint, normals=normals)


def test_a_reference_tree_built_once_gives_the_same_match_and_must_fit_the_cloud():
    left, right = np.array([2.0, 2.0, 0.3]), np.array([2.6, 2.3, 0.5])
    a, b = raycast(room_segments(), left), raycast(room_segments(), right)
    guess = relative(left, right) + np.array([0.05, -0.05, 0.01])
    tree = cKDTree(a)
    own = refine_pose(a, b, guess, both_clouds=True)
    shared = refine_pose(a, b, guess, both_clouds=True, reference_tree=tree)
    np.testing.assert_array_equal(shared.transform, own.transform)
    assert shared.matching_ratio == own.matching_ratio
    profile = RangeProfile.of(a)
    assert consistency_counts(a, profile, b, own.transform, distance=0.1, reference_tree=tree) \
        == consistency_counts(a, profile, b, own.transform, distance=0.1)
    np.testing.assert_array_equal(
        overlap(a, b, own.transform, 0.1, reference_tree=tree), overlap(a, b, own.transform, 0.1)
    )
    assert tree_of(a, tree) is tree
    with pytest.raises(ValueError, match='cKDTree of'):
        overlap(a[:-1], b, own.transform, 0.1, reference_tree=tree)


def test_surface_normals_are_memoized_on_the_points_values() -> None:
    """A cloud passed again (another array, the same values) gets the same, read-only normals."""
    rng = np.random.default_rng(5)
    xs = np.linspace(-2.0, 2.0, 200)
    cloud = np.column_stack([xs, 1.0 + rng.normal(0.0, 0.005, xs.size)])  # a wall ahead
    normals, defined = surface_normals(cloud)
    again = surface_normals(cloud.copy())
    assert again[0] is normals and again[1] is defined
    assert not normals.flags.writeable and not defined.flags.writeable
    assert defined.all() and np.all(normals[:, 1] < -0.9)  # pointing back to the scanner
    moved = surface_normals(cloud + [0.0, 0.5])  # other values: computed anew
    assert moved[0] is not normals
    np.testing.assert_allclose(moved[0], normals, atol=1e-9)
