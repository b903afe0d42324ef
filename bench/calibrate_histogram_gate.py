"""Calibrate the loop-closing candidate gate (eqs. 1, 2): the histogram distance of revisits.

Run: ``.venv/bin/python bench/calibrate_histogram_gate.py [--maps A,B] [--pairs 150]``.

For each map (default: the benchmark set of ``../shared/data/maps/BENCHMARK.md`` and the
bundled maps; the bundled maps only without it) the simulator's two scanners are merged into one
cloud at random free poses (clearance > 0.5 m), as on arrival at a node. A revisit is a second
pose 0.2-1.5 m from the first with any heading; an unrelated place is one more than 6 m away.
Printed per map: eq. 2's best distance ``min over shifts of D_B`` for revisits (10th, 50th and
90th percentiles) and the share of revisits and of unrelated places below each threshold. The
gate only picks the candidates ICP and the matching ratio (eq. 3) then test
(``loop_closing.max_candidates`` of them within ``loop_closing.max_candidate_distance``,
lowest histogram distance first), so it should pass nearly every revisit; what it lets through
from unrelated places costs ICP time, not false loops.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a source checkout

from bench_set import BUNDLED, benchmark_set  # noqa: E402

from frontier_tree_explorer.core import scan_matching as sm  # noqa: E402
from frontier_tree_explorer.core.config import ExplorerConfig  # noqa: E402
from frontier_tree_explorer.sim.maps import load_map  # noqa: E402
from frontier_tree_explorer.sim.runner import observe  # noqa: E402
from frontier_tree_explorer.sim.world import Simulator  # noqa: E402

THRESHOLDS = (0.12, 0.2, 0.25, 0.3)
CLEARANCE = 0.5  # poses at least this far from walls [m]
REVISIT_DISTANCE = (0.2, 1.5)  # a revisit's second pose this far from the first [m]
UNRELATED_DISTANCE = 6.0  # an unrelated place at least this far [m]


def _distance(h1: np.ndarray, h2: np.ndarray) -> float:
    """Eq. 2's best Bhattacharyya distance (eq. 1) over the heading shifts."""
    return float(sm.search_histograms(h1, h2[None, :])[0][0])


def sample_map(map_arg: str, pairs: int, rng: np.random.Generator) -> tuple[list, list]:
    """``(revisit distances, unrelated distances)`` of ``pairs`` random first poses on a map."""
    gt = load_map(map_arg)
    config = ExplorerConfig()
    clear = gt.clearance()
    free = np.argwhere(clear > CLEARANCE)
    sim = Simulator(gt, config, (*gt.cell_to_world(free[0])[0], 0.0))

    def histogram(xy: np.ndarray, heading: float) -> np.ndarray:
        sim.place((float(xy[0]), float(xy[1]), heading))
        return sm.direction_histogram(observe(sim, config).cloud)

    def random_place() -> np.ndarray:
        return gt.cell_to_world(free[rng.integers(len(free))])[0]

    revisits, unrelated = [], []
    for _ in range(pairs):
        here = random_place()
        first = histogram(here, rng.uniform(-np.pi, np.pi))
        for _try in range(20):
            step, angle = rng.uniform(*REVISIT_DISTANCE), rng.uniform(-np.pi, np.pi)
            there = here + step * np.array([np.cos(angle), np.sin(angle)])
            cell = gt.world_to_cell(there)
            if gt.inside(cell)[0] and clear[cell[0, 0], cell[0, 1]] > CLEARANCE:
                revisits.append(_distance(first, histogram(there, rng.uniform(-np.pi, np.pi))))
                break
        far = random_place()
        if np.hypot(*(far - here)) > UNRELATED_DISTANCE:
            unrelated.append(_distance(first, histogram(far, rng.uniform(-np.pi, np.pi))))
    return revisits, unrelated


def _shares(values: list[float]) -> str:
    if not values:
        return ' '.join('  - ' for _ in THRESHOLDS)
    arr = np.asarray(values)
    return ' '.join(f'{np.mean(arr < t):.2f}' for t in THRESHOLDS)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--maps', help='comma-separated maps (default: benchmark set + bundled)')
    parser.add_argument('--pairs', type=int, default=150, help='first poses per map (150)')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    maps = args.maps.split(',') if args.maps else benchmark_set() + list(BUNDLED)
    rng = np.random.default_rng(args.seed)
    default = ExplorerConfig().loop_closing.max_bhattacharyya
    heads = ' '.join(f'<{t:<4}' for t in THRESHOLDS)
    print(f'default gate {default}; shares below each threshold')
    print(f'{"map":24s} {"revisit D p10/p50/p90":22s} | revisits {heads} | unrelated {heads}')
    for map_arg in maps:
        revisits, unrelated = sample_map(map_arg, args.pairs, rng)
        p10, p50, p90 = np.percentile(revisits, [10, 50, 90])
        name = Path(map_arg).stem if map_arg.endswith('.yaml') else map_arg
        if name in ('map', 'depot'):
            name = Path(map_arg).parent.name + '/' + name
        print(f'{name:24s} {p10:.3f} / {p50:.3f} / {p90:.3f}    | revisits {_shares(revisits)} '
              f'| unrelated {_shares(unrelated)}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
