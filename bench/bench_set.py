"""Run ``frontier-tree-bench`` on every map of the benchmark set and sum up issue 3's targets.

    python bench/bench_set.py [--starts 0-9] [--strategies bfs,dfs] [--jobs 2] [--out DIR]
                              [--params FILE]

The maps are the benchmark set of ``../shared/data/maps/BENCHMARK.md`` (its table's first
column) and the bundled maps (``hall``, ``office``, ``small_room``); ``--maps`` picks others.
Each map's runs land in ``OUT/<map>/`` (``table.md``, ``results.json``, the coverage curves), as
``frontier-tree-bench`` writes them; a map whose ``results.json`` is already there is not run
again (``--rerun`` runs it anyway), so an interrupted run resumes. At the end (or with
``--summary-only``) it prints, per map and strategy: runs completed, coverage mean and lowest,
runs at coverage >= 0.99 (and at the true poses, the exploration apart from pose errors; and
with the map placed by its best rigid fit onto the truth, its shape apart from a small turn or
shift about the start), runs ending with one local map, and the mean travel. The targets
(every run completed with coverage >= 0.99, BFS with one local map) are checked, not assumed.
Several hours on two cores for all maps from 10 starts; the figures are medians or counts.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a source checkout

from frontier_tree_explorer.tools import bench_cli  # noqa: E402
from frontier_tree_explorer.tools.interrupts import EXIT_INTERRUPTED, EXIT_TERMINATED  # noqa: E402

MAPS_DIR = HERE.parent.parent / 'shared' / 'data' / 'maps'
BUNDLED = ('hall', 'office', 'small_room')
COVERAGE_TARGET = 0.99


def benchmark_set(maps_dir: Path = MAPS_DIR) -> list[str]:
    """The map YAML paths of BENCHMARK.md's benchmark set (empty when it is absent)."""
    index = maps_dir / 'BENCHMARK.md'
    if not index.is_file():
        return []
    text = index.read_text()
    section = text.split('## Benchmark set', 1)[-1].split('\n## ', 1)[0]
    names = re.findall(r'^\| ([\w./-]+) \|', section, flags=re.MULTILINE)
    return [str(maps_dir / f'{n}.yaml') for n in names if n != 'map']


def _label(map_arg: str) -> str:
    path = Path(map_arg)
    return map_arg if path.suffix != '.yaml' else f'{path.parent.name}_{path.stem}'


def _count_at_target(values: list, runs: int) -> str:
    """``'k/runs'`` of the ``values`` at the coverage target; '-' when a run has none (results
    written before the key existed)."""
    if not values or not all(isinstance(v, float) for v in values):
        return '-'
    return f'{sum(1 for v in values if v >= COVERAGE_TARGET)}/{runs}'


def summarize(out_dir: Path, labels: list[str]) -> tuple[str, bool]:
    """The summary table over ``out_dir/<label>/results.json``, and whether all targets hold."""
    rows = [
        '| map | strategy | completed | coverage mean / lowest | >= 0.99 | >= 0.99 at true poses '
        '| >= 0.99 map fitted | one map | travel [m] |',
        '|---|---|---|---|---|---|---|---|---|',
    ]
    ok = True
    for label in labels:
        path = out_dir / label / 'results.json'
        if not path.is_file():
            rows.append(f'| {label} | - | not run | | | | | | |')
            ok = False
            continue
        results = json.loads(path.read_text())
        for strategy in results['strategies']:
            runs = [r for r in results['runs'] if r['strategy'] == strategy]
            good = [r['summary'] for r in runs if r['ok'] and r['summary'] is not None]
            done = sum(1 for s in good if s['completed'])
            cov = [float(s['coverage']) for s in good]
            at_target = sum(1 for c in cov if c >= COVERAGE_TARGET)
            # results written before the key existed have none: '-'
            at_true = _count_at_target([s.get('coverage_true_poses') for s in good], len(runs))
            at_fitted = _count_at_target([s.get('coverage_fitted') for s in good], len(runs))
            one_map = sum(1 for s in good if s['local_maps_final'] == 1)
            travel = sum(float(s['travel_distance_m']) for s in good) / max(len(good), 1)
            low = min(cov) if cov else float('nan')
            mean = sum(cov) / len(cov) if cov else float('nan')
            rows.append(
                f'| {label} | {strategy} | {done}/{len(runs)} | {mean:.3f} / {low:.3f} | '
                f'{at_target}/{len(runs)} | {at_true} | {at_fitted} | {one_map}/{len(runs)} | '
                f'{travel:.0f} |'
            )
            ok &= done == len(runs) and at_target == len(runs)
            if strategy == 'bfs':
                ok &= one_map == len(runs)
    return '\n'.join(rows), ok


def main(argv: list[str] | None = None) -> int:
    """Run the maps not yet run, print the summary; 0 when every target holds."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--maps', help='comma-separated maps (default: benchmark set + bundled)')
    parser.add_argument('--starts', default='0-9', help='start indices (0-9)')
    parser.add_argument('--strategies', default='bfs,dfs', help='strategies (bfs,dfs)')
    parser.add_argument('--jobs', type=int, default=2, help='parallel processes (2)')
    parser.add_argument('--out', type=Path, default=Path('out/bench_set'), help='output directory')
    parser.add_argument('--params', type=Path,
                        help="parameters for every run (the node's YAML, as frontier-tree-bench)")
    parser.add_argument('--rerun', action='store_true', help='run maps that have results too')
    parser.add_argument('--summary-only', action='store_true', help='run nothing, sum up')
    args = parser.parse_args(argv)
    if args.maps:
        maps, scope = args.maps.split(','), 'the maps given'
    else:
        found = benchmark_set(MAPS_DIR)
        scope = 'benchmark set and bundled maps' if found else 'bundled maps only'
        if not found:  # a clone without ../shared: say so, not "met" for three maps
            print(f'bench_set: no benchmark set at {MAPS_DIR / "BENCHMARK.md"}: running the '
                  'bundled maps only', file=sys.stderr)
        maps = [*found, *BUNDLED]
    labels = [_label(m) for m in maps]
    t0 = time.perf_counter()
    for map_arg, label in zip(maps, labels, strict=True):
        done = (args.out / label / 'results.json').is_file()
        if args.summary_only or (done and not args.rerun):
            continue
        print(f'== {label}', flush=True)
        code = bench_cli.main([
            '--map', map_arg, '--starts', args.starts, '--strategies', args.strategies,
            '--jobs', str(args.jobs), '--coverage-every', '0', '--no-progress',
            '--out', str(args.out / label),
            *(['--params', str(args.params)] if args.params else []),
        ])
        if code in (EXIT_INTERRUPTED, EXIT_TERMINATED):  # stopped by Ctrl-C or SIGTERM: all of it
            print(f'bench_set: stopped at {label}; the maps before it keep their results '
                  '(run again to resume)', file=sys.stderr)
            return code
    table, ok = summarize(args.out, labels)
    print(table)
    print(f'targets on the {scope} (completed, coverage >= {COVERAGE_TARGET}, BFS one map): '
          f'{"met" if ok else "NOT met"}; {time.perf_counter() - t0:.0f} s wall')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
