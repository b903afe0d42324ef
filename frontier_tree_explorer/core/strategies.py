"""Next-target selection: modified BFS (§4, Fig. 5), DFS baseline (ref. 16), nearest frontier.

**BFS, our reading of §4 and Fig. 5** (its pseudo-code is not in the text; DESIGN.md §2.9).
At the current node, in this order:

1. ``'sibling'``: an unexplored sibling of the current node, the nearest by travel distance (the
   sibling edges let the robot go there without passing the parent). The paper: "unvisited
   sibling nodes take higher priority over child nodes".
2. ``'induced_loop'``: else, when the loop at the parent is not closed
   (``not tree.loop_closed(parent)``: the parent and its visited children do not share one map),
   go back to the parent (``revisit=True``), "to close the loop consisting of the current node,
   sibling nodes, and parent node". The caller merges the maps after the induced loop closing, so
   the parent's loop is then closed and the rule does not fire again. Should the match fail (maps
   not merged), the caller records the attempt with ``tree.mark_induced_attempt(parent)``; the
   rule skips a parent with ``max_induced_attempts`` attempts, so a failed match cannot make the
   robot shuttle back to the same parent from every child (ping-pong).
3. ``'bfs_depth'``: else the unexplored node closest to the root in tree depth, the nearest by
   travel distance among the nodes of that depth (ties by ascending id). The current node's own
   children are chosen here only when they are the shallowest unexplored nodes: breadth first, a
   child (depth d + 1) never comes before a sibling or cousin (depth d), which is the paper's
   "siblings before children" order carried through the whole tree.
   With ``fallback='nearest'`` (``explore.bfs_fallback``, the default configuration) rule 3 is
   instead ``'nearest_node'``: the unexplored node nearest by travel distance, whatever its
   depth. The paper's §4 says the tree "is useful for finding the frontier node nearest to the
   current node"; DESIGN.md §2.9 reads rule 3 as the shallowest node. On the hall map (10 starts,
   default noise, ``frontier.min_group_cells`` 30) the nearest reading travelled 834 m against
   985 m for the shallowest, with coverage 0.971 against 0.963 and one local map at the end on
   every start (closing note of issue 3); the shallowest node is often on the far side of the
   building.
4. ``None``: no unexplored node left; exploration is complete.

At the root (no parent, no siblings) rules 1 and 2 do not apply; its children are the shallowest
unexplored nodes, so rule 3 picks the nearest of them; it is reported as ``'child'`` there.

**DFS** (ref. 16, the authors' earlier method): the nearest unexplored child of the current node
(``'child'``); else backtrack (``'backtrack'``): the nearest unexplored node in the subtree of the
closest ancestor (the current node first, then its parent, ...) that still holds one. While the
robot explores depth first that is the nearest unexplored child of the closest ancestor that has
one; the subtree form also covers trees the robot left half explored (a jump by an accidental
loop closing).

``distances`` are travel distances [m] from the current node (``tree.travel_distances(current)``
or A* lengths); a candidate missing from it counts as infinitely far. Ties go to the lower id.

**Nearest frontier** (explore_lite, m-explore-ros2 ``frontier_search.cpp``; DESIGN.md §3) works on
frontier groups of one global grid, not on the tree: see ``select_nearest_frontier``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontier_tree_explorer.core.errors import ConfigError
from frontier_tree_explorer.core.tree import FrontierTree

REASONS = ('sibling', 'induced_loop', 'bfs_depth', 'nearest_node', 'child', 'backtrack')


@dataclasses.dataclass(frozen=True)
class TargetChoice:
    """The next target node, why it was chosen, and whether it is a revisit (induced loop)."""

    node: int
    reason: str  # 'sibling' | 'induced_loop' | 'bfs_depth' | 'child' | 'backtrack'
    revisit: bool = False


Strategy = Callable[[FrontierTree, int, Mapping[int, float]], TargetChoice | None]


def _nearest(candidates: Iterable[int], distances: Mapping[int, float]) -> int | None:
    """Return the candidate with the smallest distance (missing = inf; ties: lowest id)."""
    best = None
    best_key = (math.inf, math.inf)
    for c in candidates:
        key = (distances.get(c, math.inf), c)
        if best is None or key < best_key:
            best, best_key = c, key
    return best


def select_bfs(
    tree: FrontierTree,
    current: int,
    distances: Mapping[int, float],
    *,
    max_induced_attempts: int = 1,
    fallback: str = 'depth',
) -> TargetChoice | None:
    """Return the next target by the modified BFS of §4 (module docstring), or None if complete."""
    parent = tree.node(current).parent
    # 1. an unexplored sibling, the nearest
    sibling = _nearest(tree.unvisited_siblings(current), distances)
    if sibling is not None:
        return TargetChoice(sibling, 'sibling', revisit=False)
    # 2. the loop at the parent is open: go back to it (induced loop closing)
    if (
        parent is not None
        and parent != current
        and not tree.loop_closed(parent)
        and tree.nodes[parent].induced_attempts < max_induced_attempts
    ):
        return TargetChoice(parent, 'induced_loop', revisit=True)
    # 3. the unexplored node shallowest in the tree, the nearest among that depth
    unexplored = [u for u in tree.unexplored_nodes() if u != current]
    if not unexplored:
        return None  # 4. complete
    if fallback == 'nearest':
        target = _nearest(unexplored, distances)
        if target is None:
            return None
        return TargetChoice(target, 'nearest_node', revisit=False)
    depths = {u: tree.depth(u) for u in unexplored}
    shallowest = min(depths.values())
    target = _nearest([u for u in unexplored if depths[u] == shallowest], distances)
    if target is None:  # unreachable: the candidate list is not empty
        return None
    reason = 'child' if parent is None and tree.nodes[target].parent == current else 'bfs_depth'
    return TargetChoice(target, reason, revisit=False)


def select_dfs(
    tree: FrontierTree, current: int, distances: Mapping[int, float]
) -> TargetChoice | None:
    """Return the next target by DFS (ref. 16; module docstring), or None if complete."""
    child = _nearest((c for c in tree.children(current) if not tree.nodes[c].explored), distances)
    if child is not None:
        return TargetChoice(child, 'child', revisit=False)
    for ancestor in [current, *tree.ancestors(current)]:
        pending = [
            u for u in tree.subtree(ancestor) if u != current and not tree.nodes[u].explored
        ]
        target = _nearest(pending, distances)
        if target is not None:
            return TargetChoice(target, 'backtrack', revisit=False)
    return None


_STRATEGIES: dict[str, Strategy] = {'bfs': select_bfs, 'dfs': select_dfs}


def get_strategy(name: str) -> Strategy:
    """Return the tree strategy ``'bfs'`` or ``'dfs'`` (``explore.strategy``) as a callable."""
    try:
        return _STRATEGIES[name]
    except KeyError:
        hint = (
            '; nearest works on a global grid: use select_nearest_frontier'
            if name == 'nearest'
            else ''
        )
        msg = f'explore.strategy: no tree strategy {name!r} (one of {sorted(_STRATEGIES)}){hint}'
        raise ConfigError(msg) from None


@runtime_checkable
class FrontierGroup(Protocol):
    """What ``select_nearest_frontier`` needs of a frontier: its cells and its size."""

    @property
    def cells_xy(self) -> NDArray[np.float64]:
        """The (K, 2) centres [m] of the frontier's cells in the grid's frame."""
        ...

    @property
    def size_m(self) -> float:
        """The frontier's size [m] (explore_lite: number of cells x resolution)."""
        ...


def frontier_goal(group: FrontierGroup | tuple[ArrayLike, float]) -> NDArray[np.float64]:
    """Return the goal (2,) [m] explore_lite sends for a frontier: the centroid of its cells."""
    cells, _ = _cells_and_size(group)
    return cells.mean(axis=0)


def _cells_and_size(
    group: FrontierGroup | tuple[ArrayLike, float],
) -> tuple[NDArray[np.float64], float]:
    if isinstance(group, tuple):
        cells, size = group
    else:
        cells, size = group.cells_xy, group.size_m
    return np.asarray(cells, dtype=float).reshape(-1, 2), float(size)


def select_nearest_frontier(
    groups: Sequence[FrontierGroup | tuple[ArrayLike, float]],
    robot_xy: ArrayLike,
    *,
    potential_scale: float = 3.0,
    gain_scale: float = 1.0,
    min_frontier_size: float = 0.75,
    blacklist: Iterable[ArrayLike] = (),
    blacklist_radius: float = 0.3,
) -> int | None:
    """Return the index of the cheapest frontier by the explore_lite rule, or None if none is left.

    ``groups`` are frontiers with ``cells_xy`` (K, 2) [m] and ``size_m`` [m] (or
    ``(cells_xy, size_m)`` tuples). Cost = ``potential_scale`` x the straight-line distance [m]
    from ``robot_xy`` (2,) to the frontier's closest cell - ``gain_scale`` x ``size_m``.
    Frontiers smaller than ``min_frontier_size`` [m] and frontiers whose goal (the centroid,
    ``frontier_goal``) lies within ``blacklist_radius`` [m] of a blacklisted point are skipped.
    Ties go to the lower index.

    explore_lite itself multiplies its already metric distance by the resolution once more in
    ``frontierCost`` and tests the blacklist with a 5-cell box; we use metres throughout
    (DESIGN.md §3) and a Euclidean radius.
    """
    robot = np.asarray(robot_xy, dtype=float).reshape(2)
    banned = np.asarray(list(blacklist), dtype=float).reshape(-1, 2)
    best, best_cost = None, math.inf
    for i, group in enumerate(groups):
        cells, size = _cells_and_size(group)
        if cells.shape[0] == 0 or size < min_frontier_size:
            continue
        goal = cells.mean(axis=0)
        if banned.shape[0] and np.min(np.hypot(*(banned - goal).T)) <= blacklist_radius:
            continue
        distance = float(np.min(np.hypot(*(cells - robot).T)))
        cost = potential_scale * distance - gain_scale * size
        if cost < best_cost:
            best, best_cost = i, cost
    return best
