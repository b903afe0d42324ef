"""Run every benchmark and print its figures: ``python bench/run_all.py [--no-run]``.

1. ``bench_perception.py`` (issue 2, item 11): medians of the per-arrival perception steps
   beside their targets.
2. ``bench_decision.py`` (issue 3, item 7): the decision step at 50, 100, 200 and 1000 nodes
   of synthetic trees and, unless ``--no-run``, a headless BFS exploration of the hall map
   (its real-time factor and the explorer's step times; a few minutes on two cores).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))  # run from a source checkout

import bench_decision  # noqa: E402
import bench_perception  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Run both benchmarks; return non-zero when one of them failed to run."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=30, help='timed calls per figure (>= 30)')
    parser.add_argument('--no-run', action='store_true', help='skip the hall exploration')
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    codes = []
    print('== perception (bench/bench_perception.py)', flush=True)
    codes.append(bench_perception.main(['--repeat', str(args.repeat)]))
    print('\n== decision (bench/bench_decision.py)', flush=True)
    decision_args = ['--repeat', str(args.repeat)] + (['--no-run'] if args.no_run else [])
    codes.append(bench_decision.main(decision_args))
    print(f'\nall benchmarks: {time.perf_counter() - t0:.0f} s wall')
    return max(codes)


if __name__ == '__main__':
    sys.exit(main())
