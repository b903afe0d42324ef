"""Tests of core.frontiers: frontier cells, reachability, the two-map rule, segmentation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from frontier_tree_explorer.core.errors import PlanningError
from frontier_tree_explorer.core.frontiers import (
    confirmed_frontiers,
    find_frontier_groups,
    frontier_cells,
    reachable_region,
    robot_component,
    segment_frontiers,
    segment_frontiers_with_stats,
    standing_place,
)
from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN, LocalGrid
from frontier_tree_explorer.core.planning import inflate_with_clearance

RES = 0.05


def grid_of(states: np.ndarray, resolution: float = RES) -> LocalGrid:
    """A LocalGrid whose states() are ``states``: log-odds +3 occupied, -3 free, 0 unknown."""
    lo = np.where(states == OCCUPIED, 3.0, np.where(states == FREE, -3.0, 0.0))
    grid = LocalGrid(lo.astype(np.float32), resolution, np.zeros(2))
    np.testing.assert_array_equal(grid.states(), states)
    return grid


def cells_set(cells: np.ndarray) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in cells}


# ----------------------------------------------------------------------------- frontier cells


def test_frontier_cells_hand_grid():
    s = np.full((10, 10), FREE, dtype=np.int8)
    s[:, 6:] = UNKNOWN  # unknown right part
    s[2:5, 5] = OCCUPIED  # a wall piece between free and unknown
    s[8, 3] = UNKNOWN  # an unknown hole inside free space
    got = frontier_cells(s, outside_unknown=False)
    expected = {(r, 5) for r in (0, 1, 5, 6, 7, 8, 9)}  # col 5 next to col 6, not behind the wall
    expected |= {(7, 3), (9, 3), (8, 2), (8, 4)}  # around the hole
    assert cells_set(np.argwhere(got)) == expected
    # A cell touching unknown only diagonally is no frontier: (7, 2) and the hole (8, 3); and
    # (3, 4) sees the unknown only through the wall piece.
    assert not got[7, 2] and not got[3, 4]
    # With the outside unknown, FREE border cells join.
    border = frontier_cells(s)
    extra = cells_set(np.argwhere(border & ~got))
    assert extra == {(0, c) for c in range(5)} | {(9, c) for c in range(5) if c != 3} | {
        (r, 0) for r in range(1, 9)
    }


def test_frontier_is_never_unknown_or_occupied_and_respects_reachable():
    s = np.full((10, 10), UNKNOWN, dtype=np.int8)
    s[3:7, 3:7] = FREE
    s[3, 3] = OCCUPIED
    got = frontier_cells(s)
    assert (s[got] == FREE).all()
    ring = {(3, c) for c in range(4, 7)} | {(6, c) for c in range(3, 7)}
    ring |= {(r, 3) for r in range(4, 7)} | {(r, 6) for r in range(3, 7)}
    assert cells_set(np.argwhere(got)) == ring
    reach = np.zeros_like(got)
    reach[:, :5] = True
    assert cells_set(np.argwhere(frontier_cells(s, reach))) == {c for c in ring if c[1] < 5}
    with pytest.raises(PlanningError):
        frontier_cells(s, np.ones((3, 3), dtype=bool))


def brute_force_frontiers(s: np.ndarray, outside_unknown: bool) -> np.ndarray:
    rows, cols = s.shape
    out = np.zeros(s.shape, dtype=bool)
    for r in range(rows):
        for c in range(cols):
            if s[r, c] != FREE:
                continue
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                rr, cc = r + dr, c + dc
                inside = 0 <= rr < rows and 0 <= cc < cols
                if (inside and s[rr, cc] == UNKNOWN) or (not inside and outside_unknown):
                    out[r, c] = True
    return out


@settings(max_examples=80, deadline=None)
@given(
    arrays(
        np.int8,
        st.tuples(st.integers(1, 12), st.integers(1, 12)),
        elements=st.sampled_from([UNKNOWN, FREE, OCCUPIED]),
    ),
    st.booleans(),
)
def test_frontiers_on_random_grids(s, outside_unknown):
    got = frontier_cells(s, outside_unknown=outside_unknown)
    for r, c in np.argwhere(got):
        assert s[r, c] == FREE
        nbrs = [(r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)]
        on_border = any(not (0 <= a < s.shape[0] and 0 <= b < s.shape[1]) for a, b in nbrs)
        assert any(
            0 <= a < s.shape[0] and 0 <= b < s.shape[1] and s[a, b] == UNKNOWN for a, b in nbrs
        ) or (outside_unknown and on_border)
    np.testing.assert_array_equal(got, brute_force_frontiers(s, outside_unknown))


# ----------------------------------------------------------------------------- two-map rule


def test_two_map_rule_drops_a_frontier_the_merged_map_knows():
    current = np.full((10, 10), UNKNOWN, dtype=np.int8)
    current[:, :5] = FREE  # the current local map sees the left half
    merged = current.copy()
    merged[:6, 5:] = FREE  # the parent's map knows the upper right part as free
    cur = frontier_cells(current, outside_unknown=False)
    mer = frontier_cells(merged, outside_unknown=False)
    got = confirmed_frontiers(cur, mer)
    # col 4 is a frontier on the current map; rows 0..5 are known free beyond it on the merged
    # map (not frontiers there), rows 6..9 stay frontiers on both.
    assert cells_set(np.argwhere(cur)) == {(r, 4) for r in range(10)}
    assert cells_set(np.argwhere(got)) == {(r, 4) for r in range(6, 10)}
    # the merged map's own new frontier (row 5, cols 5..9) is not on the current map: dropped
    assert not got[5, 5:].any() and mer[5, 5:].all()
    with pytest.raises(PlanningError):
        confirmed_frontiers(cur, mer[:5])


# ----------------------------------------------------------------------------- reachability


def two_rooms(gap_cols: slice) -> np.ndarray:
    """60 x 40 cells: the robot's room (rows 1..29), a wall at row 30 with a gap, a second room
    (rows 31..49) whose far side (rows 50..) is unknown."""
    s = np.full((60, 40), UNKNOWN, dtype=np.int8)
    s[0:50, :] = FREE
    s[0, :] = OCCUPIED
    s[:50, 0] = OCCUPIED
    s[:50, -1] = OCCUPIED
    s[30, :] = OCCUPIED
    s[30, gap_cols] = FREE
    return s


@pytest.mark.parametrize(('gap', 'reachable'), [(slice(18, 22), False), (slice(10, 30), True)])
def test_frontier_behind_a_narrow_gap_is_not_reachable(gap, reachable):
    s = two_rooms(gap)
    radius = 0.15  # 3 cells: a 4-cell (0.2 m) gap is narrower than the robot (0.3 m)
    traversable, _ = inflate_with_clearance(s, RES, radius)
    robot = (15, 20)
    reach = reachable_region(traversable, robot, radius / RES + 1.5)
    front = frontier_cells(s, reach)
    far = front[49, 5:35]  # the second room's far side, next to the unknown row 50
    assert far.all() == reachable and far.any() == reachable
    assert frontier_cells(s)[49, 5:35].all()  # they are frontiers, only unreachable
    comp = robot_component(traversable, robot)
    assert comp[40, 20] == reachable and comp[15, 20]


def test_reachable_region_snaps_the_robot_and_handles_no_component():
    mask = np.zeros((10, 10), dtype=bool)
    mask[5:, 5:] = True
    assert reachable_region(mask, (3, 3), 1.0, snap_radius_cells=3)[5, 5]
    assert reachable_region(mask, (3, 3), 1.0, snap_radius_cells=3)[4, 5]  # within 1 cell
    assert not reachable_region(mask, (3, 3), 1.0, snap_radius_cells=3)[3, 3]
    assert not reachable_region(mask, (0, 0), 1.0, snap_radius_cells=2).any()
    with pytest.raises(PlanningError):
        robot_component(mask, (10, 0))


# ----------------------------------------------------------------------------- segmentation


def room_with_doorways(doors: list[slice]) -> np.ndarray:
    """50 x 60 cells: a walled room (rows 1..39) whose north wall (row 40) has doorways; the
    doorway cells are FREE, beyond them (rows 41..) unknown."""
    s = np.full((50, 60), UNKNOWN, dtype=np.int8)
    s[:41, :] = FREE
    s[0, :] = OCCUPIED
    s[:41, 0] = OCCUPIED
    s[:41, -1] = OCCUPIED
    s[40, :] = OCCUPIED
    for d in doors:
        s[40, d] = FREE
    return s


def segment(s, robot_cell, radius=0.15, **kw):
    grid = grid_of(s)
    traversable, clearance = inflate_with_clearance(s, RES, radius)
    reach = reachable_region(traversable, robot_cell, radius / RES + 1.5)
    front = frontier_cells(s, reach)
    robot_xy = grid.cell_to_world([robot_cell])[0]
    groups, stats = segment_frontiers_with_stats(
        front, grid, robot_xy, traversable=traversable, clearance=clearance, **kw
    )
    return groups, stats, traversable, grid, front


def assert_representatives_ok(groups, traversable, robot_cell, standoff=0.5, margin=3):
    comp = robot_component(traversable, robot_cell)
    for g in groups:
        r, c = g.representative_cell
        assert traversable[r, c] and comp[r, c]
        # the representative point is the centre of its cell, near the group
        gap = np.min(np.linalg.norm(g.cells - g.representative_cell, axis=1)) * RES
        assert gap <= standoff + margin * RES + 1e-9


def test_two_doorways_give_two_groups():
    doors = [slice(10, 20), slice(40, 50)]
    robot = (20, 30)
    groups, stats, trav, grid, front = segment(room_with_doorways(doors), robot)
    assert len(groups) == 2 and stats.groups == 2 and stats.dropped_small == 0
    # ordered by bearing from -pi: the doorway at larger x (smaller bearing) first
    assert cells_set(groups[0].cells) == {(40, c) for c in range(40, 50)}
    assert cells_set(groups[1].cells) == {(40, c) for c in range(10, 20)}
    for g in groups:
        assert g.size == 10 and g.size_m == pytest.approx(10 * RES)
        assert g.centroid[1] == pytest.approx(40.5 * RES)
        first, last = g.bearing_range
        assert 0 < first < last < math.pi  # both doorways lie north of the robot
        assert np.linalg.norm(g.representative - g.middle) <= 0.5 + 3 * RES
        # the representative stands off toward the robot, inside the room
        assert g.representative_cell[0] < 40
    assert_representatives_ok(groups, trav, robot)


def test_one_wide_doorway_is_one_group():
    groups, _, trav, _, _ = segment(room_with_doorways([slice(10, 50)]), (20, 30))
    assert len(groups) == 1 and groups[0].size == 40
    assert_representatives_ok(groups, trav, (20, 30))


def test_small_group_is_dropped():
    doors = [slice(10, 20), slice(40, 45)]  # the second doorway has 5 cells
    groups, stats, _, _, _ = segment(room_with_doorways(doors), (20, 30), min_group_cells=8)
    assert len(groups) == 1 and stats.dropped_small == 1 and stats.groups_found == 2
    assert cells_set(groups[0].cells) == {(40, c) for c in range(10, 20)}
    groups, stats, _, _, _ = segment(room_with_doorways(doors), (20, 30), min_group_cells=5)
    assert len(groups) == 2 and stats.dropped_small == 0


def test_same_bearing_different_ranges_give_two_groups():
    # Free space with two unknown blocks, one behind the other as seen from the robot.
    s = np.full((50, 70), FREE, dtype=np.int8)
    s[0, :] = s[-1, :] = OCCUPIED
    s[:, 0] = s[:, -1] = OCCUPIED
    s[20:30, 20:25] = UNKNOWN  # near block, about 1 m away
    s[18:32, 45:50] = UNKNOWN  # far block, about 2 m away, same bearings
    robot = (25, 5)
    groups, stats, trav, grid, front = segment(s, robot, radius=0.1)
    assert stats.occupied_bins > 0
    assert len(groups) == 2
    near = {(r, c) for r, c in np.argwhere(front) if c < 35}
    far = {(r, c) for r, c in np.argwhere(front) if c >= 35}
    assert {frozenset(cells_set(g.cells)) for g in groups} == {frozenset(near), frozenset(far)}
    # the bearing ranges overlap: the polar histogram alone would make one group
    (a0, a1), (b0, b1) = (g.bearing_range for g in groups)
    assert max(a0, b0) < min(a1, b1)
    assert_representatives_ok(groups, trav, robot)


def test_frontier_across_plus_minus_pi_is_one_group():
    # The robot looks at a frontier to its west (-x): bearings on both sides of +-180 deg.
    s = np.full((41, 41), FREE, dtype=np.int8)
    s[:, :5] = UNKNOWN
    s[0, 5:] = s[-1, 5:] = OCCUPIED
    s[:, -1] = OCCUPIED
    robot = (20, 25)
    groups, _, trav, _, _ = segment(s, robot, radius=0.1)
    assert len(groups) == 1
    first, last = groups[0].bearing_range
    assert first > 0 > last  # wraps: from about +150 deg counterclockwise to about -150 deg
    assert first > math.radians(120) and last < math.radians(-120)
    assert_representatives_ok(groups, trav, robot)


def test_group_without_a_representative_is_dropped():
    s = room_with_doorways([slice(10, 20)])
    grid = grid_of(s)
    traversable, _ = inflate_with_clearance(s, RES, 0.15)
    component = np.zeros_like(traversable)
    component[5:8, 50:55] = True  # the robot's component is far from the doorway
    front = frontier_cells(s, outside_unknown=False)
    robot_xy = grid.cell_to_world([[6, 52]])[0]
    groups, stats = segment_frontiers_with_stats(
        front, grid, robot_xy, traversable=traversable, component=component
    )
    assert groups == [] and stats.dropped_no_representative == 1
    # with the real component the group has one
    assert len(segment_frontiers(front, grid, robot_xy, traversable=traversable)) == 1


def test_no_frontier_gives_no_group():
    s = np.full((10, 10), FREE, dtype=np.int8)
    grid = grid_of(s)
    groups, stats = segment_frontiers_with_stats(
        np.zeros((10, 10), dtype=bool), grid, [0.25, 0.25], traversable=s == FREE
    )
    assert groups == [] and stats.frontier_cells == 0
    with pytest.raises(PlanningError):
        segment_frontiers(np.zeros((3, 3), dtype=bool), grid, [0, 0], traversable=s == FREE)


def test_find_frontier_groups_applies_the_two_map_rule():
    s = room_with_doorways([slice(10, 20), slice(40, 50)])
    grid = grid_of(s)
    robot_xy = grid.cell_to_world([[20, 30]])[0]
    groups, stats = find_frontier_groups(grid, robot_xy, radius=0.15)
    assert len(groups) == 2
    merged = s.copy()
    merged[41:, 35:55] = FREE  # another map knows what lies behind the east doorway
    merged[41:, 34] = OCCUPIED
    merged[41:, 55] = OCCUPIED
    groups, stats = find_frontier_groups(grid, robot_xy, radius=0.15, merged_states=merged)
    assert len(groups) == 1
    assert cells_set(groups[0].cells) == {(40, c) for c in range(10, 20)}


def test_representative_is_not_picked_behind_a_thin_wall():
    # A shallow strip (rows 31..36) north of a 1-cell wall (row 30); the robot's room lies south
    # of the wall and reaches the strip through a doorway far east. The ideal standoff point of
    # the strip's frontier (row 36) lies south of the wall, traversable and in the component,
    # but the representative must stay on the frontier's side.
    s = np.full((50, 60), UNKNOWN, dtype=np.int8)
    s[:37, :] = FREE
    s[37:46, 42:59] = FREE
    s[0, :] = OCCUPIED
    s[:46, 0] = OCCUPIED
    s[:46, 59] = OCCUPIED
    s[30, :45] = OCCUPIED
    s[37:46, 41] = OCCUPIED
    robot = (15, 20)
    groups, _, trav, _, _ = segment(s, robot, radius=0.1)
    strip = [g for g in groups if (36, 20) in cells_set(g.cells)]
    assert len(strip) == 1
    r, c = strip[0].representative_cell
    assert 30 < r <= 36  # without the free-space link it would be south of the wall
    assert_representatives_ok(groups, trav, robot)


def test_frontier_all_around_the_robot_is_one_group():
    rr, cc = np.mgrid[0:41, 0:41]
    s = np.where(np.hypot(rr - 20, cc - 20) <= 15, FREE, UNKNOWN).astype(np.int8)
    groups, stats, trav, _, front = segment(s, (20, 20), radius=0.1)
    assert stats.occupied_bins == 72  # every 5 deg bin
    assert len(groups) == 1 and groups[0].size == int(front.sum())
    first, last = groups[0].bearing_range
    assert np.mod(last - first, 2 * math.pi) > math.radians(350)
    assert_representatives_ok(groups, trav, (20, 20))


def test_extent_counts_a_diagonal_frontier_by_its_length_not_its_cells() -> None:
    from frontier_tree_explorer.core.frontiers import extent_cells

    diagonal = np.column_stack([np.arange(12), np.arange(12)])  # 12 cells, 0.8 m at 0.05 m
    assert extent_cells(diagonal) == pytest.approx(11 * np.sqrt(2) + 1)
    assert extent_cells(diagonal) >= 16
    thick = np.array([[r, c] for r in range(2) for c in range(8)])  # 16 cells, 0.4 m long
    assert extent_cells(thick) < 9
    assert extent_cells(np.zeros((0, 2))) == 0.0


def test_standing_place_is_reached_through_the_door_not_through_the_wall() -> None:
    """A frontier in the room behind a thin wall gets a standing place by the door."""
    states = np.full((60, 60), FREE, dtype=np.int8)
    states[30, :] = OCCUPIED  # a thin wall; the room is above it
    states[30, 40:50] = FREE  # its door
    states[30, 20] = FREE  # a one-cell gap left by a grazing beam
    states[45:, :] = UNKNOWN  # the room's far part is unknown
    middle = np.array([44, 20])  # a frontier cell in the room, above the gap
    below = np.zeros_like(states, dtype=bool)
    below[:28, :] = True  # where the robot may stand: the hall below the wall
    place = standing_place(states, middle, [below], reach_cells=40)
    assert place is not None and place[0] < 30
    assert np.hypot(*(place - [28, 40])) < 4  # by the door's near post, not below the gap
    # preferences: a place in the room itself comes first when it is allowed
    inside = np.zeros_like(below)
    inside[35:40, 15:25] = True
    place = standing_place(states, middle, [inside, below], reach_cells=40)
    assert place is not None and 35 <= place[0] < 40
    assert standing_place(states, middle, [below], reach_cells=5) is None
