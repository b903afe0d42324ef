"""The frontier tree as markers: node states, parent and sibling edges, target, JSON record."""

import json
import math

import numpy as np
import pytest
from visualization_msgs.msg import Marker

from frontier_tree_explorer.core.tree import FrontierTree
from frontier_tree_explorer.ros.markers import (
    PARENT_EDGE_COLOUR,
    SIBLING_EDGE_COLOUR,
    STATE_COLOURS,
    chained_positions,
    tree_marker_array,
    tree_record,
    tree_view,
)


def _tree():
    # root 0 with children 1 (1, 0) and 2 (0, 1); 3 is a child of 1 at (1, 0) in 1's frame,
    # 1 faces +90 deg so 3 lies at (1, 1) in the root frame
    t = FrontierTree()
    t.add_root()
    t.add_child(0, [1.0, 0.0, math.pi / 2], 1.0)
    t.add_child(0, [0.0, 1.0, 0.0], 1.0)
    t.add_child(1, [1.0, 0.0, 0.0], 1.0)
    t.add_predicted_edge(1, 2, 1.4, [1.0, 1.0, 0.0])
    t.mark_visited(0, np.zeros((0, 2)))
    t.mark_explored(2, 'known')
    t.mark_explored(3, 'unreachable')
    return t


def test_chained_positions_compose_parent_edges():
    pos = chained_positions(_tree())
    assert pos[3][:2] == pytest.approx([1.0, 1.0])
    assert pos[2][:2] == pytest.approx([0.0, 1.0])


def test_view_states_and_edges():
    view = tree_view(_tree())
    states = {n.node_id: n.state for n in view.nodes}
    assert states == {0: 'visited', 1: 'frontier', 2: 'known', 3: 'unreachable'}
    assert sorted(view.parent_edges) == [(0, 1), (0, 2), (1, 3)]
    assert view.sibling_edges == [(1, 2)]


def test_marker_array():
    arr = tree_marker_array(tree_view(_tree()), 'map', 1.0, target=3)
    assert arr.markers[0].action == Marker.DELETEALL
    by_ns = {}
    for m in arr.markers[1:]:
        by_ns.setdefault(m.ns, []).append(m)
    spheres = by_ns['nodes'][0]
    assert spheres.type == Marker.SPHERE_LIST and len(spheres.points) == 4
    colours = [(c.r, c.g, c.b, c.a) for c in spheres.colors]
    assert colours[3] == pytest.approx(STATE_COLOURS['unreachable'])
    parent = by_ns['parent_edges'][0]
    assert parent.type == Marker.LINE_LIST and len(parent.points) == 6
    assert (parent.color.r, parent.color.g) == pytest.approx(PARENT_EDGE_COLOUR[:2])
    sibling = by_ns['sibling_edges'][0]
    assert len(sibling.points) == 2
    assert (sibling.color.r, sibling.color.g) == pytest.approx(SIBLING_EDGE_COLOUR[:2])
    assert sorted(m.text for m in by_ns['ids']) == ['0', '1', '2', '3']
    target = by_ns['target'][0]
    assert (target.pose.position.x, target.pose.position.y) == pytest.approx((1.0, 1.0))
    assert all(m.header.frame_id == 'map' for m in arr.markers)


def test_tree_record_is_json():
    rec = json.loads(json.dumps(tree_record(_tree())))
    assert rec['root'] == 0
    assert [n['state'] for n in rec['nodes']] == ['visited', 'frontier', 'known', 'unreachable']
    assert rec['nodes'][3]['pose'][:2] == pytest.approx([1.0, 1.0])
    kinds = sorted((e['a'], e['b'], e['kind']) for e in rec['edges'])
    assert kinds == [(0, 1, 'predicted'), (0, 2, 'predicted'), (1, 2, 'predicted'),
                     (1, 3, 'predicted')]
