"""Tests of core.planning: inflation, A*, distance fields, path lengths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from frontier_tree_explorer.core.errors import PlanningError
from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN
from frontier_tree_explorer.core.planning import (
    GridGraph,
    astar,
    clearance_cost,
    clearance_map,
    cut_off,
    distance_field,
    inflate,
    inflate_with_clearance,
    known_window,
    path_length_m,
    plan_masks,
    snap_to_traversable,
)

SQRT2 = math.sqrt(2.0)


def assert_valid_path(traversable: np.ndarray, result) -> None:
    """Every step is an 8-move between traversable cells, no corner cut, lengths add up."""
    cells = result.cells
    assert traversable[cells[:, 0], cells[:, 1]].all()
    steps = np.diff(cells, axis=0)
    assert np.all(np.abs(steps).max(axis=1) == 1)
    total = 0.0
    for (r, c), (dr, dc) in zip(cells[:-1], steps, strict=True):
        if dr and dc:
            assert traversable[r + dr, c] and traversable[r, c + dc], 'corner cut'
            total += SQRT2
        else:
            total += 1.0
    assert result.length_cells == pytest.approx(total)


# ----------------------------------------------------------------------------- inflation


def test_inflate_single_obstacle_matches_hand_distance():
    states = np.full((10, 10), FREE, dtype=np.int8)
    states[5, 5] = OCCUPIED
    traversable, clearance = inflate_with_clearance(states, 0.1, 0.15)
    # Hand values: centre-to-centre distances to (5, 5) times 0.1 m.
    assert clearance[5, 5] == 0.0
    assert clearance[5, 6] == pytest.approx(0.1)
    assert clearance[6, 6] == pytest.approx(0.1 * SQRT2)
    assert clearance[5, 8] == pytest.approx(0.3)
    assert clearance[9, 9] == pytest.approx(0.1 * math.hypot(4, 4))
    assert clearance[1, 2] == pytest.approx(0.5)  # (4, 3): 3-4-5
    rr, cc = np.mgrid[0:10, 0:10]
    expected = np.hypot(rr - 5, cc - 5) * 0.1 > 0.15
    np.testing.assert_array_equal(traversable, expected)
    # The 3 x 3 block around the obstacle is blocked, (5, 7) at 0.2 m is free.
    assert not traversable[4:7, 4:7].any()
    assert traversable[5, 7] and traversable[3, 5]


def test_inflate_is_strict_and_unknown_is_not_traversable():
    states = np.full((6, 6), FREE, dtype=np.int8)
    states[0, 0] = OCCUPIED
    states[5, 5] = UNKNOWN
    trav = inflate(states, 0.1, 0.2)
    assert not trav[0, 2]  # exactly 0.2 m: not > radius
    assert trav[0, 3]
    assert not trav[5, 5]  # unknown is never traversable


def test_inflate_unknown_as_obstacle():
    states = np.full((7, 7), FREE, dtype=np.int8)
    states[3, 0] = UNKNOWN
    assert inflate(states, 0.1, 0.15)[3, 1]
    trav = inflate(states, 0.1, 0.15, unknown_is_obstacle=True)
    assert not trav[3, 1]
    # the outside of the grid repels too: border cells are 1 cell from the outside
    assert not trav[0, 3]
    assert trav[3, 3]


def test_clearance_without_obstacles_is_infinite():
    states = np.full((4, 5), FREE, dtype=np.int8)
    assert np.isinf(clearance_map(states, 0.05)).all()
    assert inflate(states, 0.05, 0.3).all()


def test_inflate_rejects_bad_input():
    with pytest.raises(PlanningError):
        inflate(np.zeros(5, dtype=np.int8), 0.05, 0.3)
    with pytest.raises(PlanningError):
        inflate(np.zeros((5, 5), dtype=np.int8), 0.0, 0.3)


# ----------------------------------------------------------------------------- A*


def test_straight_corridor_length_is_exact():
    mask = np.zeros((3, 12), dtype=bool)
    mask[1, :] = True
    r = astar(mask, (1, 0), (1, 11), resolution=0.05)
    assert r.found and not r.snapped
    assert r.length_cells == 11.0
    assert r.length_m == pytest.approx(0.55)
    np.testing.assert_array_equal(r.cells, np.stack([np.ones(12), np.arange(12)], axis=1))
    assert_valid_path(mask, r)


def test_diagonal_is_sqrt2_per_step():
    mask = np.ones((10, 10), dtype=bool)
    r = astar(mask, (0, 0), (9, 9), resolution=0.1)
    assert r.found
    assert len(r.cells) == 10
    assert r.length_cells == pytest.approx(9 * SQRT2)
    assert r.length_m == pytest.approx(0.9 * SQRT2)
    np.testing.assert_array_equal(r.cells[:, 0], r.cells[:, 1])
    # mixed: octile distance 6 straight + 3 diagonal
    r = astar(mask, (0, 0), (3, 9), resolution=0.1)
    assert r.length_cells == pytest.approx(6 + 3 * SQRT2)
    assert_valid_path(mask, r)


def test_no_corner_cutting():
    mask = np.ones((2, 2), dtype=bool)
    mask[0, 1] = False
    r = astar(mask, (0, 0), (1, 1), resolution=1.0, snap_radius_cells=0)
    assert r.found
    assert r.length_cells == 2.0  # via (1, 0), not the sqrt 2 diagonal
    np.testing.assert_array_equal(r.cells, [[0, 0], [1, 0], [1, 1]])
    mask[1, 0] = False  # the cells touch only at a corner: no path
    r = astar(mask, (0, 0), (1, 1), resolution=1.0, snap_radius_cells=0)
    assert not r.found


def test_blocked_gives_not_found_without_exception():
    mask = np.ones((10, 10), dtype=bool)
    mask[:, 5] = False
    for budget in (0, 3000, None):
        r = astar(mask, (2, 1), (7, 8), resolution=0.05, max_expansions=budget)
        assert not r.found
        assert r.cells.shape == (0, 2)
        assert math.isinf(r.length_cells) and math.isinf(r.length_m)


def test_snapping_when_start_is_inside_inflation():
    states = np.full((20, 20), FREE, dtype=np.int8)
    states[10, :8] = OCCUPIED
    trav = inflate(states, 0.05, 0.12)  # blocks rows 8..12 next to the wall
    start = (11, 3)  # 1 cell from the wall: inside the inflation
    assert not trav[start]
    r = astar(trav, start, (18, 18), resolution=0.05)
    assert r.found and r.snapped and r.start_snapped and not r.goal_snapped
    assert trav[tuple(r.start)]
    assert tuple(r.start) == (13, 3)  # nearest traversable cell
    np.testing.assert_array_equal(r.cells[0], r.start)
    assert_valid_path(trav, r)
    # the goal snaps the same way
    r = astar(trav, (18, 18), (9, 2), resolution=0.05)
    assert r.found and r.goal_snapped and tuple(r.goal) == (7, 2)
    # beyond the snap radius: not found, no exception
    r = astar(trav, start, (18, 18), resolution=0.05, snap_radius_cells=1)
    assert not r.found and math.isinf(r.length_m)


def test_start_equals_goal():
    mask = np.ones((4, 4), dtype=bool)
    r = astar(mask, (2, 2), (2, 2), resolution=0.05)
    assert r.found and r.length_cells == 0.0 and r.cells.shape == (1, 2)


def test_outside_grid_raises():
    mask = np.ones((5, 5), dtype=bool)
    with pytest.raises(PlanningError):
        astar(mask, (-1, 0), (2, 2), resolution=0.05)
    with pytest.raises(PlanningError):
        astar(mask, (0, 0), (2, 5), resolution=0.05)
    with pytest.raises(PlanningError):
        distance_field(mask, (5, 0))
    with pytest.raises(PlanningError):
        snap_to_traversable(mask, (0, 9))


def test_dijkstra_fallback_matches_astar_around_a_wall():
    mask = np.ones((40, 40), dtype=bool)
    mask[5:35, 20] = False
    a = astar(mask, (20, 2), (20, 38), resolution=0.05, max_expansions=10**6)
    d = astar(mask, (20, 2), (20, 38), resolution=0.05, max_expansions=10)
    assert a.method == 'astar' and d.method == 'dijkstra'
    assert a.length_cells == pytest.approx(d.length_cells)
    assert_valid_path(mask, d)
    # Hand value: around the nearer wall end (row 35): (20, 2) -> (35, 19) is 15 diagonal + 2
    # straight steps, (35, 19) -> (35, 21) 2 straight (the diagonals there would cut the wall's
    # corner), then 15 diagonal + 2 straight back up to (20, 38).
    assert a.length_cells == pytest.approx(30 * SQRT2 + 6)


@settings(max_examples=60, deadline=None)
@given(arrays(bool, (9, 11), elements=st.booleans()), st.data())
def test_astar_equals_dijkstra_on_random_grids(mask, data):
    free = np.argwhere(mask)
    if len(free) < 2:
        return
    i = data.draw(st.integers(0, len(free) - 1))
    j = data.draw(st.integers(0, len(free) - 1))
    s, g = tuple(free[i]), tuple(free[j])
    a = astar(mask, s, g, resolution=0.1, max_expansions=10**6)
    d = astar(mask, s, g, resolution=0.1, max_expansions=0)
    field = distance_field(mask, s)
    assert a.found == d.found == bool(np.isfinite(field[g]))
    if a.found:
        assert a.length_cells == pytest.approx(d.length_cells)
        assert a.length_cells == pytest.approx(field[g])
        assert_valid_path(mask, a)
        assert_valid_path(mask, d)
        np.testing.assert_array_equal(a.cells[[0, -1]], [s, g])


# ----------------------------------------------------------------------------- distance fields


def test_distance_field_hand_values():
    mask = np.ones((5, 5), dtype=bool)
    mask[2, 2] = False
    d = distance_field(mask, (0, 0))
    assert d[0, 0] == 0.0
    assert d[0, 4] == pytest.approx(4.0)
    assert d[1, 1] == pytest.approx(SQRT2)
    # (2, 2) blocked forbids every diagonal that would pass its corners, e.g. (1, 2)-(2, 3):
    # (0, 0)-(1, 1)-(1, 2)-(1, 3)-(2, 3) is sqrt 2 + 3.
    assert d[2, 3] == pytest.approx(3 + SQRT2)
    # (0, 0)-(1, 1)-(2, 1)-(3, 1)-(4, 2)-(4, 3)-(4, 4): 2 diagonals + 4 straight steps.
    assert d[4, 4] == pytest.approx(4 + 2 * SQRT2)
    assert np.isinf(d[2, 2])


def test_distance_field_unreachable_and_snap():
    mask = np.ones((6, 6), dtype=bool)
    mask[:, 3] = False
    d = distance_field(mask, (0, 3))  # snapped to (0, 2) (first of the two nearest)
    assert d[0, 2] == 0.0 and np.isinf(d[:, 4:]).all()
    assert np.isinf(distance_field(mask, (0, 3), snap_radius_cells=0)).all()


def test_grid_graph_fields_snap_each_start_and_match_distance_field():
    mask = np.ones((6, 6), dtype=bool)
    mask[:, 3] = False
    mask[5, 0] = False
    graph = GridGraph(mask)
    starts = [(0, 0), (0, 3), (5, 0), (4, 5)]
    fields = graph.fields(starts, snap_radius_cells=1)
    assert fields.shape == (4, 6, 6)
    for start, field in zip(starts, fields, strict=True):
        np.testing.assert_array_equal(field, distance_field(mask, start, snap_radius_cells=1))
    assert fields[1, 0, 2] == 0.0  # (0, 3) is a wall cell: snapped to (0, 2)
    assert fields[2, 4, 0] == 0.0  # (5, 0) snapped to (4, 0)
    assert np.isinf(fields[3, :, :3]).all()  # the wall column cuts (4, 5) off the left half
    assert np.isinf(graph.fields([(0, 3)], snap_radius_cells=0)).all()


def test_grid_graph_many_sources():
    mask = np.ones((4, 7), dtype=bool)
    graph = GridGraph(mask)
    d = graph.distances([[0, 0], [3, 6]])
    assert d.shape == (2, 4, 7)
    assert d[0, 3, 6] == pytest.approx(3 + 3 * SQRT2)
    assert d[1, 0, 0] == pytest.approx(3 + 3 * SQRT2)
    assert d[1, 3, 6] == 0.0
    r = astar(mask, (0, 0), (3, 6), resolution=1.0, max_expansions=0, graph=graph)
    assert r.method == 'dijkstra' and r.length_cells == pytest.approx(3 + 3 * SQRT2)


def test_path_length_m():
    assert path_length_m([[0, 0], [3, 4], [3, 5]]) == pytest.approx(6.0)
    assert path_length_m(np.zeros((0, 2))) == 0.0
    assert path_length_m([[1.0, 2.0]]) == 0.0


def test_snap_radius_is_euclidean():
    mask = np.zeros((7, 7), dtype=bool)
    mask[5, 5] = True
    assert snap_to_traversable(mask, (3, 3), 3) == (5, 5)  # 2.83 cells away
    assert snap_to_traversable(mask, (3, 3), 2.5) is None  # inside the square, not the disc
    assert snap_to_traversable(mask, (5, 5), 0) == (5, 5)


def test_clearance_cost_keeps_the_path_off_a_wall():
    # A 3 m x 1 m corridor (0.05 m cells) with a wall along its lower side: the shortest path
    # between two cells near the wall hugs it, the costed path moves to the middle.
    from frontier_tree_explorer.core.planning import clearance_cost

    states = np.zeros((20, 60), dtype=np.int8)
    states[0, :] = 1
    traversable, clearance = inflate_with_clearance(states, 0.05, 0.2)
    start, goal = (5, 2), (5, 57)
    plain = astar(traversable, start, goal, resolution=0.05)
    cost = clearance_cost(clearance, 0.2, 0.6)
    costed = astar(traversable, start, goal, resolution=0.05, cell_cost=cost)
    assert plain.found and costed.found
    assert plain.cells[:, 0].max() == 5
    assert costed.cells[:, 0].max() >= 11
    # lengths stay geometric: the costed path is longer, but not by the cost factor
    assert plain.length_cells < costed.length_cells < 1.5 * plain.length_cells
    assert cost.min() == 1.0 and cost.max() == 5.0


def test_escape_point_leads_away_from_the_wall_the_robot_touches() -> None:
    from frontier_tree_explorer.core.planning import escape_point

    xs = np.arange(-3.0, 3.0, 0.02)
    wall = np.column_stack([xs, np.full_like(xs, 0.28)])  # touching: radius 0.27
    point = escape_point(wall, 0.3, 0.4)
    assert point is not None
    assert point[1] < -0.35 and abs(point[0]) < 0.15  # straight back from the wall
    corner = np.vstack([wall, np.column_stack([np.full_like(xs, 0.28), xs])])
    point = escape_point(corner, 0.3, 0.4)
    assert point is not None and point[0] < -0.2 and point[1] < -0.2  # out of the corner
    boxed = np.vstack([corner, -corner])  # walls 0.28 m away on every side: no way out
    assert escape_point(boxed, 0.3, 0.4) is None
    assert escape_point(np.zeros((0, 2)), 0.3) is None


def test_plan_masks_on_the_known_window_equal_the_whole_grid() -> None:
    """The distance transforms on the known cells' bounding box give the whole grid's result."""
    rng = np.random.default_rng(3)
    states = np.full((80, 90), UNKNOWN, dtype=np.int8)
    inner = np.full((40, 50), FREE, dtype=np.int8)
    inner[rng.random((40, 50)) < 0.01] = OCCUPIED  # scattered obstacles
    inner[rng.random((40, 50)) < 0.01] = UNKNOWN
    inner[:, 30] = OCCUPIED  # a wall with a door
    inner[15:25, 30] = FREE
    states[20:60, 25:75] = inner
    res, radius, body_radius, comfort = 0.05, 0.2, 0.15, 0.4
    masks = plan_masks(states, res, radius, body_radius, comfort)
    traversable, clearance = inflate_with_clearance(states, res, radius)
    body = traversable | ((states == FREE) & (clearance > body_radius))
    cost = clearance_cost(
        clearance_map(states, res, unknown_is_obstacle=True), radius, comfort
    )
    assert traversable.any() and not traversable.all()
    np.testing.assert_array_equal(masks.traversable, traversable)
    np.testing.assert_array_equal(masks.body, body)
    np.testing.assert_allclose(masks.cost, cost)
    assert known_window(np.full((5, 5), UNKNOWN)) == (slice(0, 0), slice(0, 0))


def test_a_cell_is_cut_off_when_its_traversable_cells_end_within_the_radius():
    mask = np.zeros((20, 20), dtype=bool)
    mask[:, 12:] = True  # the open part of a room
    mask[10, 5] = True  # a robot pressed against a wall: its own cell and one more
    mask[10, 6] = True
    assert cut_off(mask, (10, 5), 4.0)
    assert cut_off(mask, (3, 3), 4.0)  # not traversable at all
    assert not cut_off(mask, (10, 14), 4.0)  # in the room
    mask[10, 7:12] = True  # a way out of the pocket, leaving the radius
    assert not cut_off(mask, (10, 5), 4.0)
    # a pocket that ends just inside the radius, at the grid's edge
    edge = np.zeros((5, 5), dtype=bool)
    edge[0, 0:3] = True
    assert cut_off(edge, (0, 0), 3.0)
    assert not cut_off(edge, (0, 0), 1.5)


def _whole_grid_clearance(states: np.ndarray, res: float, unknown_is_obstacle: bool) -> np.ndarray:
    """The clearance [m] from one distance transform over the whole (padded) grid."""
    obstacle = states == OCCUPIED
    if unknown_is_obstacle:
        obstacle = np.pad(obstacle | (states == UNKNOWN), 1, constant_values=True)
        return (ndimage.distance_transform_edt(~obstacle) * res)[1:-1, 1:-1]
    if not obstacle.any():
        return np.full(states.shape, np.inf)
    return ndimage.distance_transform_edt(~obstacle) * res


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.int8, st.tuples(st.integers(1, 24), st.integers(1, 24)),
           elements=st.sampled_from([FREE, OCCUPIED, UNKNOWN])),
    st.integers(0, 8), st.integers(0, 8),
)
def test_inflation_on_the_known_window_equals_the_whole_grid(states, top, left) -> None:
    """``inflate`` and the clearance to unknown cells, computed on the known cells' bounding
    box, are exactly those of one distance transform over the whole grid."""
    states = states.copy()
    states[:top] = UNKNOWN  # unknown margins, as around a local map's known part
    states[:, :left] = UNKNOWN
    res, radius = 0.05, 0.12
    for unknown_is_obstacle in (False, True):
        clearance = _whole_grid_clearance(states, res, unknown_is_obstacle)
        np.testing.assert_array_equal(
            inflate(states, res, radius, unknown_is_obstacle=unknown_is_obstacle),
            (states == FREE) & (clearance > radius),
        )
    np.testing.assert_array_equal(
        clearance_map(states, res, unknown_is_obstacle=True),
        _whole_grid_clearance(states, res, True),
    )
