"""Tests of the frontier tree database (Table 1) and its queries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frontier_tree_explorer.core.errors import FrontierTreeError, TreeError
from frontier_tree_explorer.core.geometry import compose_many, inverse, relative
from frontier_tree_explorer.core.tree import FrontierTree

COV = np.eye(3) * 0.01


def small_tree() -> FrontierTree:
    """Root 0 with children 1, 2, 3; node 1 with children 4, 5 (poses along +x, +y)."""
    t = FrontierTree()
    t.add_root()
    t.add_child(0, [3.0, 0.0, 0.0], 3.0)  # 1
    t.add_child(0, [0.0, 4.0, 0.0], 4.0)  # 2
    t.add_child(0, [-5.0, 0.0, 0.0], 5.0)  # 3
    t.add_child(1, [1.0, 1.0, 0.0], 1.5)  # 4
    t.add_child(1, [1.0, -1.0, 0.0], 1.5)  # 5
    return t


def test_ids_are_consecutive_and_child_edges_are_predicted() -> None:
    t = small_tree()
    assert list(t.nodes) == [0, 1, 2, 3, 4, 5]
    assert t.root == 0
    assert t.children(0) == [1, 2, 3]
    assert t.children(1) == [4, 5]
    assert t.nodes[4].parent == 1
    edge = t.predicted[(1, 4)]
    assert (edge.a, edge.b, edge.distance_m) == (1, 4, 1.5)
    np.testing.assert_allclose(edge.transform, [1.0, 1.0, 0.0])
    assert not t.actual
    assert t.nodes[4].map_id is None and not t.nodes[4].explored


def test_siblings_depth_ancestors_subtree() -> None:
    t = small_tree()
    assert t.siblings(0) == []
    assert t.siblings(2) == [1, 3]
    assert t.siblings(4) == [5]
    assert [t.depth(n) for n in range(6)] == [0, 1, 1, 1, 2, 2]
    assert t.ancestors(5) == [1, 0]
    assert t.subtree(1) == [1, 4, 5]
    assert t.subtree(0) == [0, 1, 2, 3, 4, 5]


def test_unvisited_siblings_and_unexplored_nodes() -> None:
    t = small_tree()
    t.mark_visited(0, None)
    t.mark_visited(1, None)
    t.mark_explored(3, 'known')
    assert t.unvisited_siblings(1) == [2]
    assert t.unvisited_siblings(2) == []  # 1 visited, 3 known: both explored
    assert t.unexplored_nodes() == [2, 4, 5]
    assert t.nodes[3].explored and not t.nodes[3].visited
    assert t.nodes[3].explored_reason == 'known'


def test_mark_visited_keeps_the_first_cloud() -> None:
    t = small_tree()
    first = np.array([[1.0, 2.0], [3.0, 4.0]])
    t.mark_visited(1, first)
    t.mark_visited(1, np.zeros((5, 2)))
    np.testing.assert_array_equal(t.nodes[1].cloud, first)
    assert t.nodes[1].visited and t.nodes[1].explored_reason == 'visited'


def test_mark_explored_rejects_unknown_reason_and_visited_reason_sets_visited() -> None:
    t = small_tree()
    with pytest.raises(TreeError, match='explored reason'):
        t.mark_explored(2, 'bored')
    t.mark_explored(2, 'visited')
    assert t.nodes[2].visited
    t.mark_explored(4, 'unreachable')
    assert t.nodes[4].explored and not t.nodes[4].visited


def test_reopen_makes_an_unreachable_node_a_target_again_and_only_that() -> None:
    t = small_tree()
    t.mark_explored(4, 'unreachable')
    t.reopen(4)
    assert not t.nodes[4].explored and t.nodes[4].explored_reason == ''
    assert 4 in t.unexplored_nodes()
    t.mark_explored(5, 'known')
    with pytest.raises(TreeError, match='only a node marked unreachable'):
        t.reopen(5)
    with pytest.raises(TreeError, match='only a node marked unreachable'):
        t.reopen(2)  # not explored at all


@pytest.mark.parametrize(
    'call',
    [
        lambda t: t.node(99),
        lambda t: t.children(99),
        lambda t: t.siblings(99),
        lambda t: t.depth(99),
        lambda t: t.add_child(99, [0, 0, 0], 1.0),
        lambda t: t.add_predicted_edge(1, 99, 1.0, [0, 0, 0]),
        lambda t: t.add_actual_edge(99, 1, 1.0, [0, 0, 0], COV),
        lambda t: t.edge_distance(0, 99),
        lambda t: t.shortest_travel(99, 0),
        lambda t: t.travel_distances(99),
        lambda t: t.mark_visited(99, None),
        lambda t: t.mark_explored(99, 'known'),
        lambda t: t.loop_closed(99),
        lambda t: t.actual_path(0, 99),
        lambda t: t.add_map('grid', {99: [0, 0, 0]}),
        lambda t: t.local_map(7),
        lambda t: t.merge_maps([7], 'grid', {}),
    ],
)
def test_missing_ids_raise_tree_error_naming_them(call) -> None:
    t = small_tree()
    with pytest.raises(TreeError, match=r'\b(99|7)\b') as info:
        call(t)
    assert isinstance(info.value, FrontierTreeError)
    assert isinstance(info.value, KeyError)


def test_other_tree_errors() -> None:
    t = small_tree()
    with pytest.raises(TreeError, match='already has a root'):
        t.add_root()
    with pytest.raises(TreeError, match='no local map'):
        t.map_of(2)
    with pytest.raises(TreeError, match='two different nodes'):
        t.add_predicted_edge(1, 1, 0.0, [0, 0, 0])
    with pytest.raises(TreeError, match='distance'):
        t.add_predicted_edge(1, 2, -1.0, [0, 0, 0])
    with pytest.raises(TreeError, match='distance'):
        t.add_child(0, [0, 0, 0], math.nan)
    with pytest.raises(TreeError, match=r'\(3, 3\)'):
        t.add_actual_edge(0, 1, 3.0, [3, 0, 0], np.eye(2))
    with pytest.raises(TreeError, match='no edge between nodes 4 and 2'):
        t.edge_route_transforms([4, 2])


def test_add_edges_replace_either_direction_and_actual_is_preferred() -> None:
    t = small_tree()
    assert t.edge_distance(1, 0) == 3.0  # predicted (0, 1), asked the other way
    t.add_actual_edge(1, 0, 3.4, [-3.2, 0.1, 0.0], COV)
    assert t.edge_distance(0, 1) == 3.4  # actual preferred
    assert (0, 1) in t.predicted  # the predicted edge stays
    t.add_actual_edge(0, 1, 3.1, [3.1, 0.0, 0.0], 2 * COV)
    assert list(t.actual) == [(0, 1)]  # (1, 0) replaced
    assert t.actual[(0, 1)].distance_m == 3.1
    t.add_predicted_edge(4, 5, 2.0, [0.0, -2.0, 0.0])
    t.add_predicted_edge(5, 4, 2.5, [0.0, 2.5, 0.0])
    assert (4, 5) not in t.predicted and t.predicted[(5, 4)].distance_m == 2.5
    assert t.edge_distance(4, 2) is None


def test_shortest_travel_takes_the_sibling_edge_over_the_parent() -> None:
    t = small_tree()
    # without a sibling edge, 1 -> 2 goes through the root: 3 + 4
    assert t.shortest_travel(1, 2) == (7.0, [1, 0, 2])
    t.add_predicted_edge(1, 2, 5.0, relative([3.0, 0.0, 0.0], [0.0, 4.0, 0.0]))
    assert t.shortest_travel(1, 2) == (5.0, [1, 2])
    assert t.shortest_travel(2, 1) == (5.0, [2, 1])
    # 4 -> 2: 1.5 up to node 1, then the sibling edge
    dist, route = t.shortest_travel(4, 2)
    assert dist == pytest.approx(6.5) and route == [4, 1, 2]
    assert t.shortest_travel(3, 3) == (0.0, [3])


def test_travel_distances_and_disconnected_nodes() -> None:
    t = small_tree()
    d = t.travel_distances(4)
    assert d == pytest.approx({0: 4.5, 1: 1.5, 2: 8.5, 3: 9.5, 4: 0.0, 5: 3.0})
    del t.predicted[(0, 3)]  # cut node 3 off (no API does this; the query must cope)
    assert t.shortest_travel(0, 3) == (math.inf, [])
    assert t.travel_distances(0)[3] == math.inf


def test_zero_length_edges_are_edges() -> None:
    t = small_tree()
    t.add_actual_edge(4, 5, 0.0, [0.0, 0.0, 0.0], COV)
    assert t.shortest_travel(4, 5) == (0.0, [4, 5])


def test_edge_route_transforms_invert_reversed_hops() -> None:
    world = {0: [0.0, 0.0, 0.3], 1: [2.0, 1.0, 1.2], 2: [-1.0, 3.0, -2.0]}
    t = FrontierTree()
    t.add_root()
    t.add_child(0, relative(world[0], world[1]), 2.2)
    t.add_child(0, relative(world[0], world[2]), 3.2)
    t.add_predicted_edge(2, 1, 3.6, relative(world[2], world[1]))
    for route in ([1, 0, 2], [2, 1, 0], [1, 2], [0, 1, 2, 0]):
        hops = t.edge_route_transforms(route)
        assert len(hops) == len(route) - 1
        np.testing.assert_allclose(
            compose_many(hops), relative(world[route[0]], world[route[-1]]), atol=1e-12
        )
    # the actual edge wins over the predicted one on the same hop
    t.add_actual_edge(1, 0, 2.3, [9.0, 9.0, 0.0], COV)
    np.testing.assert_allclose(t.edge_route_transforms([0, 1])[0], inverse([9.0, 9.0, 0.0]))
    assert t.edge_route_transforms([0]) == []


def test_actual_path_uses_actual_edges_only_with_directions() -> None:
    t = small_tree()
    assert t.actual_path(0, 4) == []  # predicted edges only so far
    t.add_actual_edge(0, 1, 3.0, [3, 0, 0], COV)
    t.add_actual_edge(4, 1, 1.5, [-1, -1, 0], COV)
    t.add_actual_edge(4, 5, 2.0, [0, -2, 0], COV)
    assert t.actual_path(0, 5) == [((0, 1), False), ((4, 1), True), ((4, 5), False)]
    assert t.actual_path(5, 0) == [((4, 5), True), ((4, 1), False), ((0, 1), True)]
    assert t.actual_path(3, 0) == []
    assert t.actual_path(2, 2) == []
    # BFS: the fewest hops, even if a longer chain exists
    t.add_actual_edge(0, 5, 9.0, [4, -1, 0], COV)
    assert t.actual_path(0, 5) == [((0, 5), False)]


def test_maps_add_merge_and_move_nodes() -> None:
    t = small_tree()
    m0 = t.add_map('g0', {0: [0, 0, 0]})
    m1 = t.add_map('g1', {1: [0, 0, 0]})
    m2 = t.add_map('g2', {2: [0, 0, 0]})
    assert (m0, m1, m2) == (0, 1, 2)
    assert t.map_of(1).grid == 'g1' and t.nodes[1].map_id == 1
    with pytest.raises(TreeError, match=r'nodes \[1\]'):
        t.merge_maps([m0, m1], 'g01', {0: [0, 0, 0]})
    assert set(t.maps) == {0, 1, 2}  # a failed merge changes nothing
    m3 = t.merge_maps([m0, m1], 'g01', {0: [0, 0, 0], 1: [3, 0, 0], 4: [4, 1, 0]})
    assert m3 == 3 and set(t.maps) == {2, 3}
    merged = t.map_of(0)
    assert merged is t.map_of(1) is t.map_of(4)
    assert merged.grid == 'g01' and sorted(merged.node_ids) == [0, 1, 4]
    np.testing.assert_allclose(merged.poses[1], [3, 0, 0])
    # add_map moves a node off its old map; an emptied map is dropped
    m4 = t.add_map('g2b', {2: [0, 0, 0.5]})
    assert m4 == 4 and 2 not in t.maps and t.nodes[2].map_id == 4
    t.add_map('g1b', {1: [0, 0, 0]})
    assert sorted(t.maps[3].node_ids) == [0, 4] and 1 not in t.maps[3].poses
    assert t.stats()['local_maps'] == 3


def test_loop_closed_semantics() -> None:
    t = small_tree()
    # node 1 visited on its own map, children 4 and 5 unexplored: no visited child -> open
    t.mark_visited(1, None)
    t.add_map('g1', {1: [0, 0, 0]})
    assert not t.loop_closed(1)
    # child 4 visited on its own map: open
    t.mark_visited(4, None)
    t.add_map('g4', {4: [0, 0, 0]})
    assert not t.loop_closed(1)
    # 1 and 4 share a map: closed, even though 5 is still unexplored
    t.merge_maps([t.nodes[1].map_id, t.nodes[4].map_id], 'g14', {1: [0, 0, 0], 4: [1, 1, 0]})
    assert t.loop_closed(1)
    # 5 visited on its own map: open again until merged
    t.mark_visited(5, None)
    t.add_map('g5', {5: [0, 0, 0]})
    assert not t.loop_closed(1)
    t.merge_maps(
        [t.nodes[1].map_id, t.nodes[5].map_id], 'g145', {1: [0, 0, 0], 4: [1, 1, 0], 5: [1, -1, 0]}
    )
    assert t.loop_closed(1)
    # leaves: no children -> closed vacuously
    assert t.loop_closed(4) and t.loop_closed(2)
    # children all explored without a visit (known / unreachable): closed vacuously
    t.mark_visited(0, None)
    t.add_map('g0', {0: [0, 0, 0]})
    assert not t.loop_closed(0)  # 1 visited, on another map
    t.add_map('all', {0: [0, 0, 0], 1: [3, 0, 0], 4: [4, 1, 0], 5: [4, -1, 0]})
    assert t.loop_closed(0)  # 2, 3 unexplored, but the visited child 1 shares the map
    u = FrontierTree()
    u.add_root()
    u.add_child(0, [1, 0, 0], 1.0)
    u.add_child(0, [-1, 0, 0], 1.0)
    u.mark_visited(0, None)
    u.add_map('g', {0: [0, 0, 0]})
    assert not u.loop_closed(0)
    u.mark_explored(1, 'known')
    assert not u.loop_closed(0)
    u.mark_explored(2, 'unreachable')
    assert u.loop_closed(0)


def test_stats_counts() -> None:
    t = small_tree()
    t.mark_visited(0, None)
    t.mark_visited(1, None)
    t.mark_explored(3, 'known')
    t.add_map('g', {0: [0, 0, 0], 1: [3, 0, 0]})
    t.add_actual_edge(0, 1, 3.0, [3, 0, 0], COV)
    assert t.stats() == {
        'nodes': 6,
        'active_nodes': 2,
        'explored': 3,
        'unexplored': 3,
        'local_maps': 1,
        'predicted_edges': 5,
        'actual_edges': 1,
    }
