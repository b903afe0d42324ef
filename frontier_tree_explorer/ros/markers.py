"""The frontier tree as a ``visualization_msgs/MarkerArray`` for RViz.

Nodes are spheres coloured by state with their id as text above them; parent-child edges are a
red ``LINE_LIST``, sibling edges a green one; the current target is a larger ring-like sphere.
``tree_view(tree)`` reads the core ``FrontierTree`` into plain ``TreeView`` records so the
drawing itself (``tree_marker_array``) does not depend on the tree's internals.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontier_tree_explorer.core.errors import TreeError
from frontier_tree_explorer.core.geometry import compose
from frontier_tree_explorer.ros.conversions import header

# state name -> RGBA
STATE_COLOURS: dict[str, tuple[float, float, float, float]] = {
    'visited': (0.1, 0.4, 1.0, 1.0),  # active: the robot has been there (a local map)
    'frontier': (1.0, 0.85, 0.0, 1.0),  # unvisited frontier node
    'known': (0.6, 0.6, 0.6, 1.0),  # explored-known (eq. 5) or a revisit of a visited place
    'unreachable': (0.0, 0.0, 0.0, 1.0),
}
PARENT_EDGE_COLOUR = (1.0, 0.0, 0.0, 1.0)
SIBLING_EDGE_COLOUR = (0.0, 0.8, 0.0, 1.0)
TARGET_COLOUR = (1.0, 0.0, 1.0, 0.5)
NODE_DIAMETER = 0.25  # [m]
TARGET_DIAMETER = 0.5  # [m]
TEXT_HEIGHT = 0.2  # [m]
EDGE_WIDTH = 0.03  # [m]


@dataclasses.dataclass
class NodeView:
    """One tree node to draw: id, position in the map frame [m] and state name."""

    node_id: int
    x: float
    y: float
    state: str  # a key of STATE_COLOURS


@dataclasses.dataclass
class TreeView:
    """Nodes, parent-child edges and sibling edges (pairs of node ids) of the tree."""

    nodes: list[NodeView]
    parent_edges: list[tuple[int, int]]
    sibling_edges: list[tuple[int, int]]


def node_state(node: Any) -> str:
    """Return the STATE_COLOURS key of a ``core.tree.Node``."""
    reason = getattr(node, 'explored_reason', '')
    if reason == 'unreachable':
        return 'unreachable'
    if getattr(node, 'visited', False) or reason == 'visited':
        return 'visited'
    if reason in ('known', 'revisit'):
        return 'known'
    return 'frontier'


def chained_positions(tree: Any) -> dict[int, NDArray[np.float64]]:
    """Return each node's pose (3,) in the root frame by composing parent-to-child edges."""
    if tree.root is None:
        return {}
    poses = {tree.root: np.zeros(3)}
    queue = collections.deque([tree.root])
    while queue:
        u = queue.popleft()
        for c in tree.nodes[u].children:
            if c in poses:
                continue
            try:
                poses[c] = compose(poses[u], tree.edge_transform(u, c))
            except TreeError:
                continue
            queue.append(c)
    return poses


def tree_view(tree: Any, positions: Mapping[int, ArrayLike] | None = None) -> TreeView:
    """Read a ``core.tree.FrontierTree`` into a TreeView.

    ``positions`` (node id -> pose or (2,) point in the map frame) defaults to the poses chained
    along the parent-to-child edges from the root. Parent edges are the tree's parent links;
    sibling edges are the other stored edges (predicted or actual) between nodes with the same
    parent.
    """
    where = chained_positions(tree) if positions is None else positions
    nodes: list[NodeView] = []
    parent_edges: list[tuple[int, int]] = []
    for nid, node in tree.nodes.items():
        if nid not in where:
            continue
        p = np.asarray(where[nid], dtype=float).reshape(-1)
        nodes.append(NodeView(int(nid), float(p[0]), float(p[1]), node_state(node)))
        if node.parent is not None:
            parent_edges.append((int(node.parent), int(nid)))
    sibling_edges: list[tuple[int, int]] = []
    seen: set[tuple[int, int]] = set()
    for a, b in list(tree.predicted) + list(tree.actual):
        key = (min(a, b), max(a, b))
        pa, pb = tree.nodes[a].parent, tree.nodes[b].parent
        if key in seen or pa is None or pa != pb:
            continue
        seen.add(key)
        sibling_edges.append(key)
    return TreeView(nodes, parent_edges, sibling_edges)


def _colour(rgba: tuple[float, float, float, float]) -> Any:
    from std_msgs.msg import ColorRGBA

    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _point(x: float, y: float, z: float = 0.0) -> Any:
    from geometry_msgs.msg import Point

    return Point(x=float(x), y=float(y), z=float(z))


def tree_marker_array(
    view: TreeView, frame_id: str, stamp: Any, target: int | None = None
) -> Any:
    """Return the MarkerArray of ``view`` in ``frame_id`` (a DELETEALL first, then the tree)."""
    from visualization_msgs.msg import Marker, MarkerArray

    hdr = header(frame_id, stamp)
    out = MarkerArray()
    out.markers.append(Marker(header=hdr, action=Marker.DELETEALL))
    where = {n.node_id: n for n in view.nodes}

    spheres = Marker(header=hdr, ns='nodes', id=0, type=Marker.SPHERE_LIST, action=Marker.ADD)
    spheres.pose.orientation.w = 1.0
    spheres.scale.x = spheres.scale.y = spheres.scale.z = NODE_DIAMETER
    for n in view.nodes:
        spheres.points.append(_point(n.x, n.y))
        spheres.colors.append(_colour(STATE_COLOURS.get(n.state, STATE_COLOURS['frontier'])))
    out.markers.append(spheres)

    for kind, edges, rgba in (
        ('parent_edges', view.parent_edges, PARENT_EDGE_COLOUR),
        ('sibling_edges', view.sibling_edges, SIBLING_EDGE_COLOUR),
    ):
        lines = Marker(header=hdr, ns=kind, id=0, type=Marker.LINE_LIST, action=Marker.ADD)
        lines.pose.orientation.w = 1.0
        lines.scale.x = EDGE_WIDTH
        lines.color = _colour(rgba)
        for a, b in edges:
            if a in where and b in where:
                lines.points.append(_point(where[a].x, where[a].y))
                lines.points.append(_point(where[b].x, where[b].y))
        out.markers.append(lines)

    for n in view.nodes:
        text = Marker(header=hdr, ns='ids', id=n.node_id, type=Marker.TEXT_VIEW_FACING)
        text.action = Marker.ADD
        text.pose.position = _point(n.x, n.y, 0.3)
        text.pose.orientation.w = 1.0
        text.scale.z = TEXT_HEIGHT
        text.color = _colour((1.0, 1.0, 1.0, 1.0))
        text.text = str(n.node_id)
        out.markers.append(text)

    if target is not None and target in where:
        t = where[target]
        mark = Marker(header=hdr, ns='target', id=0, type=Marker.SPHERE, action=Marker.ADD)
        mark.pose.position = _point(t.x, t.y)
        mark.pose.orientation.w = 1.0
        mark.scale.x = mark.scale.y = mark.scale.z = TARGET_DIAMETER
        mark.color = _colour(TARGET_COLOUR)
        out.markers.append(mark)
    return out


def tree_record(tree: Any, positions: Mapping[int, ArrayLike] | None = None) -> dict[str, Any]:
    """Return the tree as JSON-ready data: nodes (state, parent, children, map, pose) and edges.

    ``positions`` (node id -> pose (3,) in the map frame) defaults to ``chained_positions``.
    """
    where = chained_positions(tree) if positions is None else positions
    nodes = []
    for nid, node in sorted(tree.nodes.items()):
        pose = where.get(nid)
        nodes.append({
            'id': int(nid),
            'parent': None if node.parent is None else int(node.parent),
            'children': [int(c) for c in node.children],
            'map_id': None if node.map_id is None else int(node.map_id),
            'state': node_state(node),
            'visited': bool(node.visited),
            'explored': bool(node.explored),
            'explored_reason': node.explored_reason,
            'pose': None if pose is None else [float(v) for v in np.asarray(pose).reshape(-1)],
        })

    def edges(db: Mapping[tuple[int, int], Any], kind: str) -> list[dict[str, Any]]:
        return [
            {
                'a': int(a), 'b': int(b), 'kind': kind, 'distance_m': float(e.distance_m),
                'transform': [float(v) for v in e.transform],
            }
            for (a, b), e in db.items()
        ]

    return {
        'root': tree.root,
        'nodes': nodes,
        'edges': edges(tree.predicted, 'predicted') + edges(tree.actual, 'actual'),
        'maps': {int(m): [int(n) for n in lm.node_ids] for m, lm in tree.maps.items()},
    }
