"""The frontier tree database (Table 1): node, local map and edge DBs, and the queries on them.

- Node DB: id, map id, parent id, explored flag, the point cloud ``P_id`` taken at the first visit,
  the child ids.
- Map DB: id, the grid ``G_id``, the ids of the nodes sharing it and each node's pose on it.
- Edge DB: predicted edges ``Edge-`` (distance [m], transform ``(x, y, theta)`` of ``b`` in
  ``a``'s frame), made when a child is detected (parent to child and between siblings, §3.1);
  actual edges ``Edge+`` (distance, transform, ``(3, 3)`` covariance ``P``) from the travelled path
  (§3.1, §3.2).

Node ids are consecutive ints from 0 (the root); map ids are consecutive ints from 0 and never
reused (a merge retires its inputs). Edges are stored under the key ``(a, b)`` they were added
with; the queries treat them as undirected (the transform is inverted when a route runs ``b`` to
``a``).
Grids are opaque here: stored, never inspected.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_array
from scipy.sparse.csgraph import dijkstra

from frontier_tree_explorer.core.errors import TreeError
from frontier_tree_explorer.core.geometry import as_pose, inverse

EXPLORED_REASONS = ('visited', 'known', 'little_to_see', 'unreachable', 'revisit')

EdgeKey = tuple[int, int]


@dataclasses.dataclass
class Node:
    """One frontier node (Table 1, node DB)."""

    id: int
    parent: int | None
    children: list[int]
    map_id: int | None  # the local map the node lies on; None until it has one
    visited: bool = False
    explored: bool = False  # visited, or known (eq. 5), or unreachable, or a revisit
    explored_reason: str = ''  # '' | 'visited' | 'known' | 'unreachable' | 'revisit'
    cloud: NDArray[np.float64] | None = None  # (N, 2) P_id at the first visit, node frame [m]
    frontier_size_m: float = 0.0  # size of the frontier group the node represents [m]
    induced_attempts: int = 0  # induced loop closings tried at this node (see select_bfs)


@dataclasses.dataclass
class LocalMap:
    """One local map (Table 1, map DB): a grid shared by ``node_ids`` at ``poses`` on it."""

    id: int
    grid: Any  # core.grid.LocalGrid, opaque here
    node_ids: list[int]
    poses: dict[int, NDArray[np.float64]]  # (3,) pose of each node on this map's grid


@dataclasses.dataclass
class PredictedEdge:
    """``Edge-(a, b)``: A* distance [m] and the predicted pose (3,) of ``b`` in ``a``'s frame."""

    a: int
    b: int
    distance_m: float
    transform: NDArray[np.float64]


@dataclasses.dataclass
class ActualEdge:
    """``Edge+(a, b)``: travelled distance [m], pose (3,) of ``b`` in ``a``, covariance (3, 3)."""

    a: int
    b: int
    distance_m: float
    transform: NDArray[np.float64]
    covariance: NDArray[np.float64]


class FrontierTree:
    """The frontier tree database of Table 1 with the graph queries the strategies need."""

    def __init__(self) -> None:
        """Create an empty tree (no root yet)."""
        self.nodes: dict[int, Node] = {}
        self.maps: dict[int, LocalMap] = {}
        self.predicted: dict[EdgeKey, PredictedEdge] = {}
        self.actual: dict[EdgeKey, ActualEdge] = {}
        self.root: int | None = None
        self._next_map_id = 0

    # ------------------------------------------------------------------ checks

    def node(self, node: int) -> Node:
        """Return the node ``node``; raise ``TreeError`` naming it if it does not exist."""
        try:
            return self.nodes[node]
        except KeyError:
            msg = f'no node {node} in the frontier tree'
            raise TreeError(msg) from None

    def local_map(self, map_id: int) -> LocalMap:
        """Return the map ``map_id``; raise ``TreeError`` naming it if it does not exist."""
        try:
            return self.maps[map_id]
        except KeyError:
            msg = f'no local map {map_id} in the frontier tree'
            raise TreeError(msg) from None

    def _check_edge(self, a: int, b: int, distance_m: float) -> None:
        self.node(a)
        self.node(b)
        if a == b:
            msg = f'an edge needs two different nodes, got ({a}, {b})'
            raise TreeError(msg)
        if not np.isfinite(distance_m) or distance_m < 0.0:
            msg = f'edge ({a}, {b}) distance must be finite and >= 0 [m], got {distance_m}'
            raise TreeError(msg)

    # ------------------------------------------------------------------ building

    def add_root(self) -> int:
        """Register the root node (id 0) and return its id."""
        if self.root is not None:
            msg = f'the frontier tree already has a root ({self.root})'
            raise TreeError(msg)
        self.nodes[0] = Node(id=0, parent=None, children=[], map_id=None)
        self.root = 0
        return 0

    def add_child(
        self,
        parent: int,
        pose_in_parent: ArrayLike,
        distance_m: float,
        frontier_size_m: float = 0.0,
    ) -> int:
        """Register a child of ``parent`` and its ``Edge-(parent, child)``; return the child id.

        ``pose_in_parent`` is the child's predicted pose (3,) in the parent's frame and
        ``distance_m`` the A* distance to it on the parent's local grid [m].
        """
        self.node(parent)
        if not np.isfinite(distance_m) or distance_m < 0.0:
            msg = f'child of {parent}: distance must be finite and >= 0 [m], got {distance_m}'
            raise TreeError(msg)
        child = len(self.nodes)
        self.nodes[child] = Node(
            id=child,
            parent=parent,
            children=[],
            map_id=None,
            frontier_size_m=float(frontier_size_m),
        )
        self.nodes[parent].children.append(child)
        self.predicted[(parent, child)] = PredictedEdge(
            parent, child, float(distance_m), as_pose(pose_in_parent)
        )
        return child

    def add_predicted_edge(
        self, a: int, b: int, distance_m: float, transform: ArrayLike
    ) -> PredictedEdge:
        """Store ``Edge-(a, b)`` (e.g. between siblings), replacing an ``(a, b)`` or ``(b, a)``."""
        self._check_edge(a, b, distance_m)
        self.predicted.pop((b, a), None)
        edge = PredictedEdge(a, b, float(distance_m), as_pose(transform))
        self.predicted[(a, b)] = edge
        return edge

    def add_actual_edge(
        self,
        a: int,
        b: int,
        distance_m: float,
        transform: ArrayLike,
        covariance: ArrayLike,
    ) -> ActualEdge:
        """Store ``Edge+(a, b)`` with its (3, 3) covariance, replacing ``(a, b)`` or ``(b, a)``."""
        self._check_edge(a, b, distance_m)
        cov = np.asarray(covariance, dtype=float)
        if cov.shape != (3, 3):
            msg = f'edge ({a}, {b}) covariance must have shape (3, 3), got {cov.shape}'
            raise TreeError(msg)
        self.actual.pop((b, a), None)
        edge = ActualEdge(a, b, float(distance_m), as_pose(transform), cov.copy())
        self.actual[(a, b)] = edge
        return edge

    def _assign(self, map_id: int, node_poses: Mapping[int, ArrayLike]) -> None:
        """Put the nodes of ``node_poses`` on map ``map_id``, taking them off their old maps."""
        new = self.maps[map_id]
        for nid, pose in node_poses.items():
            node = self.nodes[nid]
            old = node.map_id
            if old is not None and old != map_id and old in self.maps:
                old_map = self.maps[old]
                if nid in old_map.node_ids:
                    old_map.node_ids.remove(nid)
                old_map.poses.pop(nid, None)
                if not old_map.node_ids:
                    del self.maps[old]
            node.map_id = map_id
            if nid not in new.node_ids:
                new.node_ids.append(nid)
            new.poses[nid] = as_pose(pose)

    def add_map(self, grid: Any, node_poses: Mapping[int, ArrayLike]) -> int:
        """Store a local map holding the nodes of ``node_poses`` at those poses; return its id.

        A node already on another map moves to the new one; a map left without nodes is dropped.
        """
        for nid in node_poses:
            self.node(nid)
        map_id = self._next_map_id
        self._next_map_id += 1
        self.maps[map_id] = LocalMap(map_id, grid, [], {})
        self._assign(map_id, node_poses)
        return map_id

    def map_of(self, node: int) -> LocalMap:
        """Return the local map the node lies on; ``TreeError`` if it has none."""
        n = self.node(node)
        if n.map_id is None:
            msg = f'node {node} has no local map yet'
            raise TreeError(msg)
        return self.local_map(n.map_id)

    def merge_maps(
        self, map_ids: Iterable[int], grid: Any, node_poses: Mapping[int, ArrayLike]
    ) -> int:
        """Replace the maps ``map_ids`` with one map ``grid``; return the new map's id.

        ``node_poses`` must hold the pose on ``grid`` of every node of the merged maps (it may hold
        more nodes, which move onto the new map too).
        """
        ids = list(dict.fromkeys(map_ids))
        for mid in ids:
            self.local_map(mid)
        for nid in node_poses:
            self.node(nid)
        missing = sorted(
            nid for mid in ids for nid in self.maps[mid].node_ids if nid not in node_poses
        )
        if missing:
            msg = f'merge of maps {ids}: no pose on the merged grid for nodes {missing}'
            raise TreeError(msg)
        for mid in ids:
            for nid in self.maps[mid].node_ids:
                self.nodes[nid].map_id = None
            del self.maps[mid]
        return self.add_map(grid, node_poses)

    def mark_visited(self, node: int, cloud: ArrayLike | None) -> None:
        """Mark the node visited (so explored); keep ``cloud`` (N, 2) [m] if it has none yet."""
        n = self.node(node)
        n.visited = True
        n.explored = True
        n.explored_reason = 'visited'
        if n.cloud is None and cloud is not None:
            n.cloud = np.asarray(cloud, dtype=float).reshape(-1, 2).copy()

    def mark_explored(self, node: int, reason: str) -> None:
        """Mark the node explored for ``reason`` (one of ``EXPLORED_REASONS``)."""
        n = self.node(node)
        if reason not in EXPLORED_REASONS:
            msg = f'explored reason must be one of {EXPLORED_REASONS}, got {reason!r}'
            raise TreeError(msg)
        n.explored = True
        n.explored_reason = reason
        if reason == 'visited':
            n.visited = True

    def reopen(self, node: int) -> None:
        """Make a node marked explored as ``unreachable`` a target again (``TreeError`` else)."""
        n = self.node(node)
        if n.explored_reason != 'unreachable':
            msg = f'only a node marked unreachable is reopened: {node} is {n.explored_reason!r}'
            raise TreeError(msg)
        n.explored = False
        n.explored_reason = ''

    def mark_induced_attempt(self, node: int) -> None:
        """Count an induced loop closing tried at ``node`` (matched or not; see select_bfs)."""
        self.node(node).induced_attempts += 1

    # ------------------------------------------------------------------ tree queries

    def parent(self, node: int) -> int | None:
        """Return the parent id (None at the root)."""
        return self.node(node).parent

    def children(self, node: int) -> list[int]:
        """Return the child ids in registration order."""
        return list(self.node(node).children)

    def siblings(self, node: int) -> list[int]:
        """Return the other children of the node's parent (none at the root)."""
        p = self.node(node).parent
        if p is None:
            return []
        return [c for c in self.nodes[p].children if c != node]

    def unvisited_siblings(self, node: int) -> list[int]:
        """Return the siblings that are not explored."""
        return [s for s in self.siblings(node) if not self.nodes[s].explored]

    def unexplored_nodes(self) -> list[int]:
        """Return the ids of all nodes not explored, ascending."""
        return [nid for nid, n in self.nodes.items() if not n.explored]

    def ancestors(self, node: int) -> list[int]:
        """Return the parent, grandparent, ... up to the root (empty at the root)."""
        out = []
        p = self.node(node).parent
        while p is not None:
            out.append(p)
            p = self.nodes[p].parent
        return out

    def subtree(self, node: int) -> list[int]:
        """Return the node and all its descendants (breadth first)."""
        self.node(node)
        out = []
        queue = collections.deque([node])
        while queue:
            nid = queue.popleft()
            out.append(nid)
            queue.extend(self.nodes[nid].children)
        return out

    def depth(self, node: int) -> int:
        """Return the number of parent hops to the root (root = 0)."""
        return len(self.ancestors(node))

    def loop_closed(self, node: int) -> bool:
        """Return whether the loop at ``node`` is closed (§4: it and its children share one map).

        True when (a) every VISITED child lies on the node's own map (and the node has one), and
        (b) the node has at least one visited child, or no child left unexplored. So a node whose
        children are all explored without a visit (known, unreachable) is closed vacuously, a node
        with an unexplored child and no visited child is open, and unvisited children do not keep
        a loop open once a visited child shares the map.
        """
        n = self.node(node)
        visited = [c for c in n.children if self.nodes[c].visited]
        if visited and (
            n.map_id is None or any(self.nodes[c].map_id != n.map_id for c in visited)
        ):
            return False
        return bool(visited) or all(self.nodes[c].explored for c in n.children)

    # ------------------------------------------------------------------ edge queries

    def edge(self, a: int, b: int) -> PredictedEdge | ActualEdge | None:
        """Return the direct edge ``a``-``b`` (actual preferred, either direction) or None."""
        self.node(a)
        self.node(b)
        for db in (self.actual, self.predicted):
            e = db.get((a, b)) or db.get((b, a))
            if e is not None:
                return e
        return None

    def edge_distance(self, a: int, b: int) -> float | None:
        """Return the distance [m] of the direct edge ``a``-``b`` (actual preferred) or None."""
        e = self.edge(a, b)
        return None if e is None else e.distance_m

    def edge_transform(self, a: int, b: int) -> NDArray[np.float64]:
        """Return the pose (3,) of ``b`` in ``a``'s frame by the direct edge (actual preferred)."""
        e = self.edge(a, b)
        if e is None:
            msg = f'no edge between nodes {a} and {b}'
            raise TreeError(msg)
        return e.transform.copy() if (e.a, e.b) == (a, b) else inverse(e.transform)

    def _graph(self) -> csr_array:
        """Return the symmetric (N, N) edge-distance matrix [m] (explicit zeros are edges)."""
        weights: dict[EdgeKey, float] = {}
        for db in (self.predicted, self.actual):  # actual written last: preferred
            for (a, b), e in db.items():
                key = (min(a, b), max(a, b))
                weights[key] = e.distance_m
        n = len(self.nodes)
        if not weights:
            return csr_array((n, n))
        ab = np.array(list(weights.keys()), dtype=np.int64)
        w = np.array(list(weights.values()), dtype=float)
        rows = np.concatenate([ab[:, 0], ab[:, 1]])
        cols = np.concatenate([ab[:, 1], ab[:, 0]])
        return csr_array((np.concatenate([w, w]), (rows, cols)), shape=(n, n))

    def shortest_travel(self, a: int, b: int) -> tuple[float, list[int]]:
        """Return the shortest distance [m] and node route a..b over all edges; ``(inf, [])``.

        Dijkstra (scipy.sparse.csgraph) over predicted and actual edges, undirected, weighted by
        ``distance_m`` (the actual distance where both kinds join the same pair).
        """
        self.node(a)
        self.node(b)
        if a == b:
            return 0.0, [a]
        dist, pred = dijkstra(self._graph(), directed=False, indices=a, return_predecessors=True)
        if not np.isfinite(dist[b]):
            return float('inf'), []
        route = [b]
        while route[-1] != a:
            route.append(int(pred[route[-1]]))
        return float(dist[b]), route[::-1]

    def travel_distances(self, a: int) -> dict[int, float]:
        """Return the shortest travel distance [m] from ``a`` to every node (inf if cut off)."""
        self.node(a)
        dist = dijkstra(self._graph(), directed=False, indices=a)
        return {nid: float(dist[nid]) for nid in self.nodes}

    def edge_route_transforms(self, route: list[int]) -> list[NDArray[np.float64]]:
        """Return, per hop ``(u, v)`` of ``route``, the pose (3,) of ``v`` in ``u``'s frame.

        The actual edge is preferred over the predicted one; an edge stored as ``(v, u)`` is
        inverted. ``TreeError`` if a hop has no edge.
        """
        return [self.edge_transform(u, v) for u, v in zip(route[:-1], route[1:], strict=True)]

    def actual_path(self, a: int, b: int) -> list[tuple[EdgeKey, bool]]:
        """Return the actual edges from ``a`` to ``b``: ``(stored key, traversed reversed)`` each.

        Breadth-first search over ACTUAL edges only (fewest hops; ties by ascending node id). The
        empty list when ``a == b`` or when no chain of actual edges joins them.
        """
        self.node(a)
        self.node(b)
        if a == b:
            return []
        adjacency: dict[int, list[tuple[int, EdgeKey, bool]]] = collections.defaultdict(list)
        for key in self.actual:
            u, v = key
            adjacency[u].append((v, key, False))
            adjacency[v].append((u, key, True))
        back: dict[int, tuple[int, EdgeKey, bool]] = {}
        queue = collections.deque([a])
        seen = {a}
        while queue:
            u = queue.popleft()
            if u == b:
                break
            for v, key, rev in sorted(adjacency[u]):
                if v not in seen:
                    seen.add(v)
                    back[v] = (u, key, rev)
                    queue.append(v)
        if b not in back:
            return []
        path = []
        v = b
        while v != a:
            u, key, rev = back[v]
            path.append((key, rev))
            v = u
        return path[::-1]

    def stats(self) -> dict[str, int]:
        """Return counts: nodes, active (visited) nodes, explored, unexplored, maps, edges."""
        visited = sum(n.visited for n in self.nodes.values())
        explored = sum(n.explored for n in self.nodes.values())
        return {
            'nodes': len(self.nodes),
            'active_nodes': visited,
            'explored': explored,
            'unexplored': len(self.nodes) - explored,
            'local_maps': len(self.maps),
            'predicted_edges': len(self.predicted),
            'actual_edges': len(self.actual),
        }
