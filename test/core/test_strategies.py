"""Tests of the target strategies: modified BFS (§4), DFS (ref. 16), nearest frontier."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frontier_tree_explorer.core.errors import ConfigError
from frontier_tree_explorer.core.geometry import relative
from frontier_tree_explorer.core.strategies import (
    FrontierGroup,
    TargetChoice,
    frontier_goal,
    get_strategy,
    select_bfs,
    select_dfs,
    select_nearest_frontier,
)
from frontier_tree_explorer.core.tree import FrontierTree

COV = np.eye(3) * 0.01

# A world of places (x, y) [m]: the root R, three children, two grandchildren each. A place's
# children are registered only when the robot first visits it, as the explorer does.
WORLD = {
    'R': (0.0, 0.0),
    'A': (-3.0, 3.0),
    'B': (0.0, 3.0),
    'C': (3.5, 3.0),
    'A1': (-4.0, 6.0),
    'A2': (-2.5, 6.0),
    'B1': (-0.8, 6.0),
    'B2': (1.0, 6.0),
    'C1': (2.5, 6.2),
    'C2': (4.5, 6.0),
}
CHILDREN = {'R': ['A', 'B', 'C'], 'A': ['A1', 'A2'], 'B': ['B1', 'B2'], 'C': ['C1', 'C2']}


class Walk:
    """Drive a strategy over a world: register children on first visits, merge maps on loops."""

    def __init__(self, world, children, *, merge_on_induced=True):
        self.world = {k: np.array([x, y, 0.0]) for k, (x, y) in world.items()}
        self.children = children
        self.merge_on_induced = merge_on_induced
        self.tree = FrontierTree()
        self.label = {}
        root = self.tree.add_root()
        self.label[root] = next(iter(world))
        self.arrive_new(root, None)

    def pose(self, node):
        return self.world[self.label[node]]

    def arrive_new(self, node, previous):
        t = self.tree
        t.mark_visited(node, np.zeros((1, 2)))
        t.add_map(self.label[node], {node: [0.0, 0.0, 0.0]})
        if previous is not None:
            dist, _ = t.shortest_travel(previous, node)
            t.add_actual_edge(
                previous, node, dist, relative(self.pose(previous), self.pose(node)), COV
            )
        new = []
        for name in self.children.get(self.label[node], []):
            rel = relative(self.pose(node), self.world[name])
            child = t.add_child(node, rel, float(np.hypot(*rel[:2])), frontier_size_m=1.0)
            self.label[child] = name
            new.append(child)
        for i, a in enumerate(new):  # sibling edges (§3.1)
            for b in new[i + 1 :]:
                rel = relative(self.pose(a), self.pose(b))
                t.add_predicted_edge(a, b, float(np.hypot(*rel[:2])), rel)

    def arrive_induced(self, parent):
        t = self.tree
        t.mark_induced_attempt(parent)
        if not self.merge_on_induced:
            return
        members = [parent] + [c for c in t.children(parent) if t.nodes[c].visited]
        map_ids = {t.nodes[m].map_id for m in members}
        poses = {n: self.pose(n) for mid in map_ids for n in t.maps[mid].node_ids}
        t.merge_maps(map_ids, 'merged', poses)

    def run(self, strategy, max_steps=100):
        current = 0
        steps = []
        for _ in range(max_steps):
            choice = strategy(self.tree, current, self.tree.travel_distances(current))
            if choice is None:
                return steps
            steps.append((self.label[choice.node], choice.reason, choice.revisit))
            if choice.revisit:
                self.arrive_induced(choice.node)
            else:
                self.arrive_new(choice.node, current)
            current = choice.node
        msg = 'the walk did not finish'
        raise AssertionError(msg)


def test_bfs_walks_siblings_then_returns_to_the_parent_then_goes_breadth_first() -> None:
    walk = Walk(WORLD, CHILDREN)
    steps = walk.run(select_bfs)
    # Hand computed from WORLD (travel distances over parent-child and sibling edges):
    # at R the nearest child is B (3.0); at B the nearest sibling is A (3.0 < 3.5); then C;
    # R's loop is open -> back to R; depth 2 from R: B1 6.10 < B2 6.16 < A2 7.28 ...; B1 -> B2;
    # B's loop open -> B; from B: A2 6.04 < A1 6.16 < C2 6.66 < C1 6.85; A2 -> A1; back to A;
    # from A: C2 9.66 < C1 9.85; C2 -> C1; back to C; nothing left.
    assert steps == [
        ('B', 'child', False),
        ('A', 'sibling', False),
        ('C', 'sibling', False),
        ('R', 'induced_loop', True),
        ('B1', 'bfs_depth', False),
        ('B2', 'sibling', False),
        ('B', 'induced_loop', True),
        ('A2', 'bfs_depth', False),
        ('A1', 'sibling', False),
        ('A', 'induced_loop', True),
        ('C2', 'bfs_depth', False),
        ('C1', 'sibling', False),
        ('C', 'induced_loop', True),
    ]
    t = walk.tree
    assert t.unexplored_nodes() == []
    assert len(t.maps) == 1  # Fig. 9(d): all nodes share one map at the end
    assert all(t.loop_closed(n) for n in t.nodes)
    assert t.stats()['active_nodes'] == len(WORLD)


DEEP_NEAR = {'R': (0.0, 0.0), 'A': (3.0, 0.0), 'B': (0.0, 3.5), 'A1': (6.0, 0.0),
             'A11': (8.0, 0.0), 'B1': (0.0, 9.0)}
DEEP_NEAR_CHILDREN = {'R': ['A', 'B'], 'A': ['A1'], 'B': ['B1'], 'A1': ['A11']}


@pytest.mark.parametrize(('fallback', 'after_a'), [
    ('depth', ('B1', 'bfs_depth', False)),  # the shallowest node, 10.1 m away
    ('nearest', ('A11', 'nearest_node', False)),  # the nearest node, 5 m away, one level deeper
])
def test_bfs_rule_3_shallowest_or_nearest(fallback: str, after_a: tuple) -> None:
    walk = Walk(DEEP_NEAR, DEEP_NEAR_CHILDREN)
    steps = walk.run(lambda *a: select_bfs(*a, fallback=fallback))
    # R -> A (3.0 < 3.5) -> sibling B -> back to R (loop open) -> A1 (6.0 < 9.0 over the edges)
    # -> back to A (A's loop open); then rule 3 decides between B1 (depth 2) and A11 (depth 3)
    first = [s[0] for s in steps[:5]]
    assert first == ['A', 'B', 'R', 'A1', 'A']
    assert steps[5] == after_a
    assert walk.tree.unexplored_nodes() == []


def test_dfs_walks_each_branch_to_its_end_first() -> None:
    walk = Walk(WORLD, CHILDREN)
    steps = walk.run(select_dfs)
    # at R: B nearest; at B: B1 (3.10) before B2 (3.16); B1 is a leaf: back to B's other child
    # over the sibling edge; B's branch done: A (6.16) before C (6.66); and so on.
    assert steps == [
        ('B', 'child', False),
        ('B1', 'child', False),
        ('B2', 'backtrack', False),
        ('A', 'backtrack', False),
        ('A2', 'child', False),
        ('A1', 'backtrack', False),
        ('C', 'backtrack', False),
        ('C2', 'child', False),
        ('C1', 'backtrack', False),
    ]
    assert walk.tree.unexplored_nodes() == []
    assert len(walk.tree.maps) == len(WORLD)  # DFS induces no loop closing here


def test_bfs_does_not_shuttle_back_to_a_parent_whose_loop_failed() -> None:
    # every induced match fails: the maps are never merged, the attempts are recorded
    walk = Walk(WORLD, CHILDREN, merge_on_induced=False)
    steps = walk.run(select_bfs)
    induced = [name for name, reason, _ in steps if reason == 'induced_loop']
    assert induced == ['R', 'B', 'A', 'C']  # each parent once, R not again from B, A, C
    assert walk.tree.unexplored_nodes() == []
    with_retry = Walk(WORLD, CHILDREN, merge_on_induced=False)
    steps = with_retry.run(lambda t, c, d: select_bfs(t, c, d, max_induced_attempts=2))
    induced = [name for name, reason, _ in steps if reason == 'induced_loop']
    assert induced.count('R') == 2  # a second try allowed, then no more


def test_bfs_at_the_root_and_on_completion() -> None:
    t = FrontierTree()
    t.add_root()
    t.mark_visited(0, None)
    t.add_map('g', {0: [0, 0, 0]})
    assert select_bfs(t, 0, t.travel_distances(0)) is None  # nothing registered: complete
    t.add_child(0, [2, 0, 0], 2.0)
    t.add_child(0, [0, 1, 0], 1.0)
    assert select_bfs(t, 0, t.travel_distances(0)) == TargetChoice(2, 'child', False)
    # a candidate missing from the distances counts as infinitely far
    assert select_bfs(t, 0, {1: 2.0}) == TargetChoice(1, 'child', False)
    assert select_dfs(t, 0, {1: 2.0}) == TargetChoice(1, 'child', False)


def test_bfs_skips_known_and_unreachable_siblings() -> None:
    t = FrontierTree()
    t.add_root()
    for x in (1.0, 2.0, 3.0):
        t.add_child(0, [x, 0, 0], x)
    t.mark_visited(0, None)
    t.add_map('g0', {0: [0, 0, 0]})
    t.mark_visited(3, None)
    t.add_map('g3', {3: [0, 0, 0]})
    t.mark_explored(1, 'known')
    d = t.travel_distances(3)
    assert select_bfs(t, 3, d) == TargetChoice(2, 'sibling', False)
    t.mark_explored(2, 'unreachable')
    assert select_bfs(t, 3, d) == TargetChoice(0, 'induced_loop', True)
    t.merge_maps([0, 1], 'g03', {0: [0, 0, 0], 3: [3, 0, 0]})
    assert select_bfs(t, 3, d) is None


def test_bfs_prefers_a_far_sibling_to_near_children() -> None:
    # R -> P, Q; P -> P1, P2; P1 -> P1a. At P the far sibling Q (11 m) comes before P's own
    # children (1.4 m); then R's loop; then depth 2 (P1, P2), P's loop, depth 3, P1's loop.
    world = {
        'R': (0.0, 0.0),
        'P': (2.0, 0.0),
        'Q': (-9.0, 0.0),
        'P1': (3.0, 1.0),
        'P2': (3.0, -1.0),
        'P1a': (3.5, 2.0),
    }
    children = {'R': ['P', 'Q'], 'P': ['P1', 'P2'], 'P1': ['P1a']}
    steps = Walk(world, children).run(select_bfs)
    assert [s[0] for s in steps] == ['P', 'Q', 'R', 'P1', 'P2', 'P', 'P1a', 'P1']
    assert [s[1] for s in steps[:3]] == ['child', 'sibling', 'induced_loop']
    assert steps[-1] == ('P1', 'induced_loop', True)


def test_dfs_backtracks_to_the_closest_ancestor_with_work_left() -> None:
    world = {
        'R': (0.0, 0.0),
        'P': (2.0, 0.0),
        'Q': (-1.0, 0.0),
        'P1': (4.0, 0.0),
        'P1a': (6.0, 0.0),
        'P2': (2.0, 5.0),
    }
    children = {'R': ['P', 'Q'], 'P': ['P1', 'P2'], 'P1': ['P1a']}
    steps = Walk(world, children).run(select_dfs)
    assert [s[0] for s in steps] == ['Q', 'P', 'P1', 'P1a', 'P2']
    assert [s[1] for s in steps] == ['child', 'backtrack', 'child', 'child', 'backtrack']
    # Q at 2.5 m: P first; at the leaf P1a, Q is 8.5 m away and P2 9 m, but P's branch is
    # finished first
    steps = Walk({**world, 'Q': (-2.5, 0.0)}, children).run(select_dfs)
    assert [s[0] for s in steps] == ['P', 'P1', 'P1a', 'P2', 'Q']
    assert [s[1] for s in steps] == ['child', 'child', 'child', 'backtrack', 'backtrack']


@st.composite
def random_worlds(draw):
    """A random tree of places: each place has 0 to 3 children, at most 14 places."""
    world = {'n0': (0.0, 0.0)}
    children: dict[str, list[str]] = {}
    frontier = ['n0']
    while frontier and len(world) < 14:
        name = frontier.pop(0)
        x, y = world[name]
        for _ in range(draw(st.integers(0, 3))):
            if len(world) >= 14:
                break
            child = f'n{len(world)}'
            dx = draw(st.floats(-4.0, 4.0))
            dy = draw(st.floats(0.5, 4.0))
            world[child] = (x + dx, y + dy)
            children.setdefault(name, []).append(child)
            frontier.append(child)
    return world, children


def depth_of(name, children):
    parent = {c: p for p, cs in children.items() for c in cs}
    d = 0
    while name in parent:
        name = parent[name]
        d += 1
    return d


@settings(max_examples=40, deadline=None)
@given(random_worlds())
def test_bfs_visits_every_place_once_in_breadth_order(args) -> None:
    world, children = args
    walk = Walk(world, children)
    steps = walk.run(select_bfs, max_steps=200)
    firsts = [name for name, _, revisit in steps if not revisit]
    assert sorted(firsts) == sorted(set(world) - {'n0'})
    assert len(firsts) == len(set(firsts))
    depths = [depth_of(n, children) for n in firsts]
    assert depths == sorted(depths)
    assert len(walk.tree.maps) == 1
    # never an immediate ping-pong: no two consecutive returns to the same node
    revisits = [name for name, _, revisit in steps if revisit]
    assert len(revisits) == len(set(revisits))


@settings(max_examples=40, deadline=None)
@given(random_worlds())
def test_dfs_visits_in_a_depth_first_order(args) -> None:
    world, children = args
    walk = Walk(world, children)
    steps = walk.run(select_dfs, max_steps=200)
    assert all(not revisit for _, _, revisit in steps)
    order = ['n0'] + [name for name, _, _ in steps]
    assert sorted(order) == sorted(world)
    parent = {c: p for p, cs in children.items() for c in cs}
    # depth first: every new place hangs off the path from the root to the previous place
    for prev, nxt in zip(order[:-1], order[1:], strict=True):
        path = [prev]
        while path[-1] in parent:
            path.append(parent[path[-1]])
        assert parent[nxt] in path


def test_get_strategy() -> None:
    assert get_strategy('bfs') is select_bfs
    assert get_strategy('dfs') is select_dfs
    with pytest.raises(ConfigError, match='select_nearest_frontier'):
        get_strategy('nearest')
    with pytest.raises(ConfigError, match="explore.strategy.*'astar'"):
        get_strategy('astar')


@dataclasses.dataclass
class Group:
    cells_xy: np.ndarray
    size_m: float


def line(x0, y0, x1, y1, n=5) -> np.ndarray:
    return np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], axis=1)


def test_nearest_frontier_cost_order() -> None:
    groups = [
        Group(line(5.0, 0.0, 5.0, 1.0), 1.0),  # d 5: cost 15 - 1 = 14
        Group(line(2.0, 0.0, 2.0, 1.0), 1.0),  # d 2: cost 6 - 1 = 5
        Group(line(3.0, -2.0, 3.0, 2.0), 4.0),  # d 3: cost 9 - 4 = 5 (tie: lower index wins)
        Group(line(1.0, 0.0, 1.0, 0.5), 0.5),  # d 1 but smaller than 0.75 m: dropped
    ]
    assert isinstance(groups[0], FrontierGroup)
    assert select_nearest_frontier(groups, [0.0, 0.0]) == 1
    # gain weighs more: the big frontier wins
    assert select_nearest_frontier(groups, [0.0, 0.0], gain_scale=2.0) == 2
    # the minimum size can be lowered to keep the tiny one
    assert select_nearest_frontier(groups, [0.0, 0.0], min_frontier_size=0.25) == 3
    # the distance is to the closest cell, not the centroid: from (3, 2) group 2 is 0 m away
    assert select_nearest_frontier(groups, [3.0, 2.0]) == 2
    # potential 0: size alone
    assert select_nearest_frontier(groups, [0.0, 0.0], potential_scale=0.0) == 2


def test_nearest_frontier_blacklist_tuples_and_none() -> None:
    groups = [(line(2.0, 0.0, 2.0, 1.0), 1.0), (line(5.0, 0.0, 5.0, 1.0), 1.0)]
    np.testing.assert_allclose(frontier_goal(groups[0]), [2.0, 0.5])
    assert select_nearest_frontier(groups, [0.0, 0.0]) == 0
    assert select_nearest_frontier(groups, [0.0, 0.0], blacklist=[[2.1, 0.7]]) == 1
    assert select_nearest_frontier(groups, [0.0, 0.0], blacklist=[[2.0, 0.9]]) == 0  # 0.4 m off
    assert select_nearest_frontier(groups, [0.0, 0.0], blacklist=[[2.0, 0.5], [5.2, 0.5]]) is None
    assert select_nearest_frontier([], [0.0, 0.0]) is None
    assert select_nearest_frontier([(np.zeros((0, 2)), 3.0)], [0.0, 0.0]) is None
    assert math.isfinite(select_nearest_frontier(groups, [0.0, 0.0]))
