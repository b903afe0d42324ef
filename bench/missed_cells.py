"""Where a run loses its coverage: the cells the final map misses, drawn on the ground truth.

Run: ``.venv/bin/python bench/missed_cells.py --map MAP --start-index K [--strategy S]
[--seed N] [--params FILE] --out PICTURE.png``.

One headless exploration, as ``frontier-tree-sim`` runs it, then a picture of the ground truth:
the cells ``coverage`` counts in light grey, in red those the final map does not call free, in
blue those it misses even with every scan drawn at its true pose (``RunResult.missed_cells``),
with the true path and the visited nodes' ids. A room never entered is blue (exploration); a
wall-side row of red along the walls of one part of the map is a pose error there (map
accuracy: compare the printed ``coverage, map fitted``). Printed: the coverages and the best
rigid fit of the nodes onto their true positions (``RunResult.node_fit``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a source checkout

from frontier_tree_explorer.core.config import ExplorerConfig  # noqa: E402
from frontier_tree_explorer.sim.maps import load_map  # noqa: E402
from frontier_tree_explorer.sim.runner import RunResult, run_exploration  # noqa: E402
from frontier_tree_explorer.tools.sim_cli import resolve_start  # noqa: E402

COUNTED = (0.85, 0.85, 0.85)  # light grey: counted cells the map has free
MISSED = (0.9, 0.0, 0.0)  # red: missed by the final map
MISSED_AT_TRUTH = (0.0, 0.2, 0.9)  # blue: missed at the true poses too


def picture(
    result: RunResult, missed: np.ndarray, at_truth: np.ndarray, out: Path
) -> None:
    """Draw ``result``'s ``missed`` cells and those missed ``at_truth`` (``RunResult.
    missed_cells``) on its ground truth into ``out`` (PNG)."""
    gt = result.ground_truth
    rgb = np.ones((*gt.shape, 3))
    rgb[gt.occupied] = 0.0
    rgb[result.mappable & gt.free] = COUNTED
    rgb[missed] = MISSED
    rgb[at_truth] = MISSED_AT_TRUTH
    rows, cols = gt.shape
    x0, y0 = float(gt.origin[0]), float(gt.origin[1])
    extent = (x0, x0 + cols * gt.resolution, y0, y0 + rows * gt.resolution)
    fig, ax = plt.subplots(figsize=(10, 10 * rows / max(cols, 1) + 0.5))
    ax.imshow(rgb, origin='lower', extent=extent, interpolation='nearest')
    path = np.asarray(result.true_path)
    if len(path):
        ax.plot(path[:, 0], path[:, 1], color='green', linewidth=0.4)
    for node, pose in result.node_truth.items():
        ax.text(pose[0], pose[1], str(node), fontsize=5, color='darkgreen')
    ax.set_title(f"coverage {result.summary['coverage']:.4f}: red missed by the map, "
                 'blue missed at the true poses too', fontsize=9)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    fig.savefig(out, dpi=120, bbox_inches='tight')
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--map', required=True, help='MAP.yaml or a bundled map name')
    parser.add_argument('--start-index', type=int, default=0, help='one of the 10 starts (0-9)')
    parser.add_argument('--strategy', default='bfs', choices=('bfs', 'dfs', 'nearest'))
    parser.add_argument('--seed', type=int, default=None, help='simulator seed')
    parser.add_argument('--params', type=Path, help="the node's YAML parameters")
    parser.add_argument('--out', type=Path, required=True, help='the picture (PNG)')
    args = parser.parse_args(argv)
    config = ExplorerConfig.from_yaml(args.params) if args.params else ExplorerConfig()
    config = config.replace(explore__strategy=args.strategy)
    if args.seed is not None:
        config = config.replace(sim__seed=args.seed)
    gt = load_map(args.map)
    result = run_exploration(gt, config, resolve_start(gt, config, None, args.start_index))
    missed = result.missed_cells()
    at_truth = result.missed_cells(at_true_poses=True)
    picture(result, missed, at_truth, args.out)
    counted = int(np.count_nonzero(result.mappable & gt.free))
    line = (f"{gt.name} {args.strategy} start {args.start_index}: coverage "
            f"{result.summary['coverage']:.4f} ({np.count_nonzero(missed)} of {counted} cells "
            f'missed; at the true poses {np.count_nonzero(at_truth)})')
    fit = result.node_fit
    if fit is not None:
        line += (f', map fitted {result.fitted_coverage:.4f} (rigid fit {np.hypot(*fit[:2]):.3f}'
                 f' m, {np.degrees(fit[2]):.3f} deg)')
    print(f'{line} -> {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
