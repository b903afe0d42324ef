"""Decision benchmark (issue 3, item 7): the decision step against tree size; real-time factor.

    python bench/bench_decision.py [--sizes 50,100,200,1000] [--repeat 30] [--no-run]

1. **Decision step on synthetic trees.** Trees of N nodes are built the way the explorer grows
   them (every visited node gets 2 to 4 children about 2 m away in a fan; predicted edges
   parent-child and between siblings; actual edges along the visited parent-child links;
   visiting breadth first until N nodes exist, so about a third of the nodes are visited and
   the rest are frontier nodes). The robot stands at the last visited node. One decision is what
   the explorer does between registering an arrival and planning the path on the local maps:
   ``tree.travel_distances(current)`` (Dijkstra over the edges), the strategy
   (``select_bfs`` / ``select_dfs``) and ``tree.shortest_travel(current, target)`` for the
   route. The A* on the local maps along that route does not depend on the tree's size and is
   measured by the perception benchmark. Medians over ``--repeat`` calls [ms]; targets: growth
   no worse than linear in N, <= 50 ms at 100 nodes.
2. **The explorer's own decision times in a run.** ``Decision.decision_time_ms`` (the whole
   ``Explorer.step``: local map, frontiers, loop closing, update, target and path) of a headless
   BFS exploration of the hall map, median per bin of the number of nodes in the tree.
3. **Real-time factor** of that exploration: ``sim_time_s / wall_time_s`` [target >= 100].
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from frontier_tree_explorer.core.config import ExplorerConfig  # noqa: E402
from frontier_tree_explorer.core.strategies import select_bfs, select_dfs  # noqa: E402
from frontier_tree_explorer.core.tree import FrontierTree  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_perception import median_ms  # noqa: E402  (one timing helper for both benches)

SIZES = (50, 100, 200, 1000)
TARGET_MS_AT_100 = 50.0
TARGET_RTF = 100.0
NODE_BINS = (0, 25, 50, 100, 200, 400, 1000, 10**9)


def synthetic_tree(n_nodes: int, seed: int = 0) -> tuple[FrontierTree, list[int]]:
    """Return a tree of ``n_nodes`` nodes grown breadth first, and its visited nodes."""
    rng = np.random.default_rng(seed)
    tree = FrontierTree()
    root = tree.add_root()
    tree.mark_visited(root, None)
    queue = [root]
    visited = [root]
    cov = np.diag([1e-3, 1e-3, 1e-4])
    while len(tree.nodes) < n_nodes and queue:
        node = queue.pop(0)
        if node != root:
            parent = tree.nodes[node].parent
            tr = tree.predicted[(parent, node)].transform
            tree.add_actual_edge(parent, node, float(np.hypot(tr[0], tr[1])), tr, cov)
            tree.mark_visited(node, None)
            visited.append(node)
        kids: list[tuple[int, np.ndarray]] = []
        n_kids = int(rng.integers(2, 5))
        for j in range(n_kids):
            if len(tree.nodes) >= n_nodes:
                break
            angle = (j - (n_kids - 1) / 2) * 0.6 + rng.normal(0.0, 0.1)
            dist = 2.0 + rng.uniform(-0.5, 0.5)
            pose = np.array([dist * math.cos(angle), dist * math.sin(angle), angle])
            child = tree.add_child(node, pose, dist * 1.1, 1.0)
            kids.append((child, pose))
            queue.append(child)
        for i, (a, pa) in enumerate(kids[:-1]):  # sibling edges, as the explorer adds them
            for b, pb in kids[i + 1 :]:
                d = float(np.hypot(*(pb[:2] - pa[:2])))
                tree.add_predicted_edge(a, b, d * 1.2, [pb[0] - pa[0], pb[1] - pa[1], 0.0])
    return tree, visited


def decision(tree: FrontierTree, current: int, strategy: Callable[..., Any]) -> Any:
    """One tree-level decision: travel distances, the strategy's choice and its route."""
    distances = tree.travel_distances(current)
    choice = strategy(tree, current, distances)
    if choice is not None:
        tree.shortest_travel(current, choice.node)
    return choice


def tree_decisions(sizes: tuple[int, ...], repeat: int = 30) -> dict[str, dict[int, float]]:
    """Return ``{strategy: {n_nodes: median decision time [ms]}}`` on synthetic trees.

    The robot stands at each visited node in turn (call ``i`` at the ``i``-th, cycling), so the
    median mixes the strategies' cheap rules (a sibling left) and their full scans.
    """
    out: dict[str, dict[int, float]] = {'bfs': {}, 'dfs': {}}
    for n in sizes:
        tree, visited = synthetic_tree(n)
        order = np.random.default_rng(n).permutation(visited)
        for name, strategy in (('bfs', select_bfs), ('dfs', select_dfs)):
            out[name][n] = median_ms(_cycling(tree, order, strategy), max(repeat, len(order)))
    return out


def _cycling(
    tree: FrontierTree, order: np.ndarray, strategy: Callable[..., Any]
) -> Callable[[int], Any]:
    def call(i: int) -> Any:
        return decision(tree, int(order[i % len(order)]), strategy)

    return call


def growth_exponent(times: dict[int, float]) -> float:
    """Return the slope of log(time) against log(nodes) (1 = linear)."""
    n = np.array(sorted(times), dtype=float)
    t = np.array([times[int(k)] for k in n])
    if len(n) < 2 or np.any(t <= 0):
        return math.nan
    return float(np.polyfit(np.log(n), np.log(t), 1)[0])


def hall_run(map_name: str = 'hall', strategy: str = 'bfs', start_index: int = 0) -> dict:
    """Explore ``map_name`` headless; return the summary and per-step (nodes, decision ms)."""
    from frontier_tree_explorer.sim.maps import load_map, start_poses
    from frontier_tree_explorer.sim.runner import run_exploration

    config = ExplorerConfig().replace(explore__strategy=strategy)
    gt = load_map(map_name)
    start = start_poses(gt, 10, config.robot.radius)[start_index]
    steps: list[tuple[int, float]] = []
    seen = {'max_id': -1}

    def on_step(_step: int, dec: Any) -> None:
        ids = list(dec.new_nodes) + ([dec.current_node] if dec.current_node is not None else [])
        if ids:
            seen['max_id'] = max(seen['max_id'], *ids)
        steps.append((seen['max_id'] + 1, float(dec.decision_time_ms)))

    result = run_exploration(gt, config, start, on_step=on_step)
    return {'summary': result.summary, 'steps': steps, 'map': gt.name,
            'scoring_s': result.scoring_time_s}


def binned(steps: list[tuple[int, float]]) -> list[tuple[str, int, float]]:
    """Return ``(bin label, steps, median ms)`` of decision times by the tree's node count."""
    rows = []
    for lo, hi in zip(NODE_BINS[:-1], NODE_BINS[1:], strict=True):
        ms = [t for n, t in steps if lo < n <= hi]
        if ms:
            label = f'{lo + 1}-{hi}' if hi < 10**9 else f'> {lo}'
            rows.append((label, len(ms), statistics.median(ms)))
    return rows


def format_tree(times: dict[str, dict[int, float]]) -> list[str]:
    """Return the lines of the synthetic-tree table."""
    sizes = sorted(next(iter(times.values())))
    lines = ['decision step on synthetic trees (median ms): ' + ', '.join(
        f'{name} ' + ' / '.join(f'{n}: {t[n]:.2f}' for n in sizes) for name, t in times.items()
    )]
    for name, t in times.items():
        exp = growth_exponent(t)
        at100 = t.get(100)
        verdict = ''
        if at100 is not None:
            verdict = f'; at 100 nodes {at100:.2f} ms vs target {TARGET_MS_AT_100:.0f} ms ' + (
                'PASS' if at100 <= TARGET_MS_AT_100 else 'OVER'
            )
        sizes_t = sorted(t)
        if len(sizes_t) < 2:  # one size: no growth to measure
            lines.append(f'  {name}: one tree size, no growth exponent{verdict}')
            continue
        tail = growth_exponent({k: t[k] for k in sizes_t[-2:]})
        growth = 'PASS' if tail <= 1.15 else 'OVER'  # 15 % slack for timer noise
        lines.append(
            f'  {name}: growth exponent {exp:.2f} over all sizes, {tail:.2f} from '
            f'{sizes_t[-2]} to {sizes_t[-1]} nodes (1 = linear; {growth}){verdict}'
        )
    return lines


def format_run(run: dict) -> list[str]:
    """Return the lines of the exploration's figures."""
    s = run['summary']
    rtf = s['sim_time_s'] / s['wall_time_s'] if s['wall_time_s'] > 0 else math.inf
    total_ms = sum(t for _, t in run['steps'])
    lines = [
        f"headless {s['strategy']} exploration of {run['map']}: completed={s['completed']}, "
        f"{s['decisions']} decisions, {s['nodes']} nodes, coverage {s['coverage']:.3f}, "
        f"{s['false_loop_closings']} false loop closing(s)",
        f"  real-time factor {rtf:.1f} (sim {s['sim_time_s']:.0f} s / wall "
        f"{s['wall_time_s']:.1f} s) vs target >= {TARGET_RTF:.0f}: "
        + ('PASS' if rtf >= TARGET_RTF else 'OVER'),
        f"  without the scoring ({run['scoring_s']:.1f} s: mappable cells, coverage, IoU): "
        f"real-time factor {s['sim_time_s'] / max(s['wall_time_s'] - run['scoring_s'], 1e-9):.1f}",
        f"  Explorer.step: median {s['decision_time_ms_median']:.1f} ms, total "
        f"{total_ms / 1e3:.1f} s = {100 * total_ms / 1e3 / max(s['wall_time_s'], 1e-9):.0f} % "
        'of the wall time',
        '  Explorer.step median by tree size: ' + ', '.join(
            f'{label} nodes: {ms:.1f} ms ({k} steps)' for label, k, ms in binned(run['steps'])
        ),
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    """Print the decision-step figures and the real-time factor."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sizes', default=','.join(map(str, SIZES)))
    parser.add_argument('--repeat', type=int, default=30)
    parser.add_argument('--map', default='hall', help='map of the timed exploration (hall)')
    parser.add_argument('--no-run', action='store_true', help='skip the exploration')
    args = parser.parse_args(argv)
    sizes = tuple(int(v) for v in args.sizes.split(','))
    print('\n'.join(format_tree(tree_decisions(sizes, max(30, args.repeat)))))
    if not args.no_run:
        try:
            run = hall_run(args.map)
        except Exception as exc:  # the pipeline is still being integrated: report, go on
            print(f'headless exploration of {args.map} failed: {type(exc).__name__}: {exc}')
            return 1
        print('\n'.join(format_run(run)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
