"""``frontier-tree-bench``: starts x strategies on one map, in parallel, as the paper's Table 2.

    frontier-tree-bench --map hall --starts 0-9 --strategies bfs,dfs,nearest --jobs 2

Each (start, strategy) pair is one headless exploration (``sim.runner.run_exploration``) in its
own process (``--jobs``). A run that raises is recorded as failed, with its error, and the
bench goes on. Prints the table (the paper's Table 2 rows: travel distance [cells] and [m],
movements, nodes, active nodes, accidental loop closings; plus induced and false loop closings,
coverage, the coverage at the true poses, ``local_maps_final``, completed and wall time) per start
and strategy and their means, and the BFS vs DFS comparison (mean travel ratio, starts where BFS
travels less). The coverage at the true poses (``coverage_true_poses``, a key the summaries in
``results.json`` have beyond ``summary.json``'s) scores the same scans drawn at the nodes' true
poses (``RunResult.true_pose_coverage``): what the exploration saw, apart from pose errors; the
fitted coverage (``coverage_fitted``) scores the final map placed by the best rigid fit of its
nodes onto their true positions (``RunResult.fitted_coverage``): its shape, apart from a small
turn or shift of the whole map about the start; ``edge_residual_max_sigmas`` is the largest
whitened residual of an odometry edge in the refined map (``Explorer.largest_edge_residual``),
large where the map and the odometry disagree (a diagnostic: it does not tell a wrong map,
docs/RESULTS.md, fifteenth session); ``online_pose_error_m_median`` and ``_max`` are how far the
robot's position as the explorer estimated it after each step (what it plans and localizes
with, before the final refinement) lay from the truth (``RunResult.online_pose_errors``);
``stop_reason`` is the last decision's reason (``complete``, or ``stuck``, ``max_steps``). Writes
``OUT/table.md``, ``OUT/results.json`` (every summary, its coverage curve, or its error) and
``OUT/coverage_vs_distance.png`` (coverage against distance travelled: the mean over the starts
of each strategy, each run's curve held at its last value once it has stopped). Exit code 0;
1 when a run failed (the others are still reported); 2 on bad input. The progress bar is tqdm's
when tqdm is installed, else a counter on stderr.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import logging
import math
import multiprocessing
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from frontier_tree_explorer.core import processes
from frontier_tree_explorer.core.config import STRATEGIES, ExplorerConfig
from frontier_tree_explorer.tools.interrupts import (
    EXIT_TERMINATED,
    Terminated,
    raise_on_sigterm,
    stop_on_sigterm,
    stop_report,
)
from frontier_tree_explorer.tools.sim_cli import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    EXIT_RUN_FAILED,
    CliError,
    add_common_arguments,
    check_start,
    configure_logging,
    load_config,
    load_ground_truth,
    start_pose_list,
    summary_dict,
    to_json,
)

PROG = 'frontier-tree-bench'
CURVE_SAMPLES = 200  # points of each strategy's mean coverage curve

# (summary key, column title, format) of the table, in the paper's Table 2 order first
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ('travel_distance_cells', 'travel [cells]', '{:.0f}'),
    ('travel_distance_m', 'travel [m]', '{:.1f}'),
    ('movements', 'movements', '{:.1f}'),
    ('nodes', 'nodes', '{:.1f}'),
    ('active_nodes', 'active nodes', '{:.1f}'),
    ('accidental_loop_closings', 'accidental LC', '{:.1f}'),
    ('induced_loop_closings', 'induced LC', '{:.1f}'),
    ('false_loop_closings', 'false LC', '{:.1f}'),
    ('coverage', 'coverage', '{:.3f}'),
    ('coverage_true_poses', 'coverage at true poses', '{:.3f}'),
    ('coverage_fitted', 'coverage, map fitted', '{:.3f}'),
    ('edge_residual_max_sigmas', 'largest edge residual [sigma]', '{:.1f}'),
    ('online_pose_error_m_median', 'robot error online, median [m]', '{:.2f}'),
    ('online_pose_error_m_max', 'robot error online, largest [m]', '{:.2f}'),
    ('local_maps_final', 'local maps', '{:.1f}'),
    ('completed', 'completed', '{}'),
    ('wall_time_s', 'wall [s]', '{:.1f}'),
)

LOG = logging.getLogger(__name__)


@dataclasses.dataclass
class Job:
    """One exploration of the bench: the ``start_index``-th start pose with ``strategy``."""

    start_index: int
    start_pose: list[float]
    strategy: str
    config: ExplorerConfig
    coverage_every: int


@dataclasses.dataclass
class Outcome:
    """A finished job: its summary and coverage curve, or the error it raised."""

    start_index: int
    start_pose: list[float]
    strategy: str
    ok: bool
    summary: dict[str, Any] | None = None
    coverage_curve: list[list[float]] = dataclasses.field(default_factory=list)
    error: str = ''
    traceback: str = ''
    wall_time_s: float = 0.0


# ----------------------------------------------------------------------------------------------
# running


def run_job(gt: Any, job: Job) -> Outcome:
    """Run one exploration; any exception is caught and returned as a failed ``Outcome``."""
    t0 = time.perf_counter()
    base = {'start_index': job.start_index, 'start_pose': job.start_pose, 'strategy': job.strategy}
    try:
        from frontier_tree_explorer.sim.runner import run_exploration

        result = run_exploration(
            gt, job.config, np.asarray(job.start_pose), coverage_every=job.coverage_every
        )
        summary = summary_dict(result.summary) | {
            'coverage_true_poses': float(result.true_pose_coverage),
            'coverage_fitted': float(result.fitted_coverage),
            'edge_residual_max_sigmas': float(result.explorer.largest_edge_residual),
            'online_pose_error_m_median': float(np.median(result.online_pose_errors)),
            'online_pose_error_m_max': float(np.max(result.online_pose_errors)),
            'stop_reason': result.stop_reason,
        }
        curve = [[float(d), float(c)] for d, c in result.coverage_curve]
    except Exception as exc:  # recorded as a failed run; the bench goes on
        return Outcome(
            **base, ok=False, error=f'{type(exc).__name__}: {exc}',
            traceback=traceback.format_exc(), wall_time_s=time.perf_counter() - t0,
        )
    return Outcome(
        **base, ok=True, summary=summary, coverage_curve=curve,
        wall_time_s=time.perf_counter() - t0,
    )


_WORKER_MAP: Any = None


def _init_worker(gt: Any, log_level: int) -> None:
    global _WORKER_MAP
    _WORKER_MAP = gt
    # the bench stops its workers with SIGTERM (``_stop_workers``), which ends a run as Ctrl-C
    # does; Ctrl-C itself, which the terminal sends to them too, would interrupt them twice
    processes.leave_interrupts_to_parent()
    raise_on_sigterm()
    logging.basicConfig(level=log_level, format='%(levelname)s %(name)s: %(message)s', force=True)


def _run_in_worker(job: Job) -> Outcome:
    try:
        return run_job(_WORKER_MAP, job)
    except Terminated:
        # the run's processes were stopped on the way out; a worker that raised would go on:
        # the pool sends the exception back and hands the worker the next queued run
        os._exit(EXIT_TERMINATED)


def _stop_workers(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Stop an interrupted bench's workers now: drop the runs not begun, and SIGTERM the
    workers, whose runs then end as on Ctrl-C (their processes stopped). Left alone, a SIGTERM
    to the bench would leave them running, and the pool's exit would wait for their runs."""
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in multiprocessing.active_children():  # the bench starts no other processes
        worker.terminate()


class _Progress:
    """A progress bar on stderr: tqdm when it is installed, else a plain counter."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.done, self.enabled = total, 0, enabled
        self._bar = None
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=total, desc=PROG, unit='run', file=sys.stderr)

    def update(self, outcome: Outcome) -> None:
        self.done += 1
        tag = f'{outcome.strategy} start {outcome.start_index}'
        status = 'ok' if outcome.ok else 'FAILED'
        if self._bar is not None:
            self._bar.set_postfix_str(f'{tag} {status}')
            self._bar.update(1)
        elif self.enabled:
            print(f'[{self.done}/{self.total}] {tag}: {status}', file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def run_jobs(
    gt: Any,
    jobs: Sequence[Job],
    n_workers: int,
    *,
    progress: bool = True,
    log_level: int = logging.WARNING,
    on_done: Callable[[Outcome], None] | None = None,
) -> list[Outcome]:
    """Run ``jobs`` on ``n_workers`` processes (in this process when 1); keep the jobs' order."""
    bar = _Progress(len(jobs), progress)
    results: dict[int, Outcome] = {}

    def done(i: int, outcome: Outcome) -> None:
        results[i] = outcome
        bar.update(outcome)
        if on_done is not None:
            on_done(outcome)

    try:
        if n_workers <= 1 or len(jobs) <= 1:
            for i, job in enumerate(jobs):
                done(i, run_job(gt, job))
        else:
            # spawn: fresh interpreters, no state forked from a parent that may hold threads
            context = multiprocessing.get_context('spawn')
            with concurrent.futures.ProcessPoolExecutor(
                max_workers=n_workers, mp_context=context,
                initializer=_init_worker, initargs=(gt, log_level),
            ) as pool:
                futures = {pool.submit(_run_in_worker, job): i for i, job in enumerate(jobs)}
                try:
                    for future in concurrent.futures.as_completed(futures):
                        i = futures[future]
                        try:
                            outcome = future.result()
                        except Exception as exc:  # the worker died (e.g. killed, out of memory)
                            job = jobs[i]
                            outcome = Outcome(
                                job.start_index, job.start_pose, job.strategy, ok=False,
                                error=f'worker failed: {type(exc).__name__}: {exc}',
                            )
                        done(i, outcome)
                except (KeyboardInterrupt, Terminated):
                    _stop_workers(pool)
                    raise
    finally:
        bar.close()
    return [results[i] for i in sorted(results)]


# ----------------------------------------------------------------------------------------------
# tables and curves


def parse_starts(text: str) -> list[int]:
    """Parse ``'0-9'``, ``'0,3,5'`` or ``'0-2,7'`` into sorted unique start indices."""
    out: set[int] = set()
    for part in text.replace(' ', '').split(','):
        if not part:
            continue
        try:
            if '-' in part[1:]:
                cut = part.index('-', 1)
                lo, hi = int(part[:cut]), int(part[cut + 1 :])
                if hi < lo:
                    raise ValueError
                out.update(range(lo, hi + 1))
            else:
                out.add(int(part))
        except ValueError:
            msg = f'--starts: cannot read {part!r} (use a list or range such as 0-9 or 0,2,5)'
            raise CliError(msg) from None
    if not out:
        msg = '--starts: no start index given'
        raise CliError(msg)
    if min(out) < 0:
        msg = f'--starts: start indices must be >= 0, got {min(out)}'
        raise CliError(msg)
    return sorted(out)


def parse_strategies(text: str) -> list[str]:
    """Parse ``'bfs,dfs,nearest'`` into a list of known strategies (order kept, no repeats)."""
    names: list[str] = []
    for name in (s.strip().lower() for s in text.split(',')):
        if not name:
            continue
        if name not in STRATEGIES:
            msg = f'--strategies: unknown strategy {name!r} (one of {", ".join(STRATEGIES)})'
            raise CliError(msg)
        if name not in names:
            names.append(name)
    if not names:
        msg = '--strategies: no strategy given'
        raise CliError(msg)
    return names


def _value(summary: dict[str, Any], key: str) -> float:
    value = summary.get(key)
    if isinstance(value, bool):
        return float(value)
    return float(value) if isinstance(value, int | float) else math.nan


def strategy_means(outcomes: Iterable[Outcome], strategy: str) -> dict[str, Any]:
    """Return the mean of each table column over the strategy's successful runs, and counts."""
    runs = [o for o in outcomes if o.strategy == strategy]
    good = [o.summary for o in runs if o.ok and o.summary is not None]
    means: dict[str, Any] = {'runs': len(runs), 'failed': len(runs) - len(good)}
    for key, _, _ in COLUMNS:
        values = [_value(s, key) for s in good]
        means[key] = float(np.mean(values)) if values else math.nan
    means['completed_count'] = sum(bool(s['completed']) for s in good)
    return means


def compare(outcomes: Sequence[Outcome], a: str, b: str) -> dict[str, Any] | None:
    """Return ``a`` vs ``b`` on travel distance over the starts where both ran, or None."""
    travel: dict[str, dict[int, float]] = {a: {}, b: {}}
    for o in outcomes:
        if o.strategy in travel and o.ok and o.summary is not None:
            travel[o.strategy][o.start_index] = float(o.summary['travel_distance_m'])
    common = sorted(set(travel[a]) & set(travel[b]))
    if not common:
        return None
    ta = np.array([travel[a][s] for s in common])
    tb = np.array([travel[b][s] for s in common])
    return {
        'a': a,
        'b': b,
        'starts': common,
        'mean_travel_m': [float(ta.mean()), float(tb.mean())],
        'mean_travel_ratio': float(ta.mean() / tb.mean()) if tb.mean() > 0 else math.nan,
        'starts_a_shorter': int(np.sum(ta < tb)),
    }


def comparison_line(cmp: dict[str, Any]) -> str:
    """Return one line: mean travel ratio and the count of starts where ``a`` travels less."""
    a, b = cmp['a'].upper(), cmp['b'].upper()
    ma, mb = cmp['mean_travel_m']
    return (
        f'{a} vs {b}: mean travel {ma:.1f} m vs {mb:.1f} m, ratio {a}/{b} = '
        f"{cmp['mean_travel_ratio']:.3f}; {a} < {b} on {cmp['starts_a_shorter']} of "
        f"{len(cmp['starts'])} starts"
    )


def _run_cell(summary: dict[str, Any], key: str, fmt: str) -> str:
    """One run's table cell; an incomplete run's says why it stopped (``stop_reason``)."""
    cell = _cell(key, fmt, summary.get(key, math.nan))
    reason = summary.get('stop_reason')
    if key == 'completed' and not summary['completed'] and reason:
        cell += f' ({reason})'
    return cell


def _cell(key: str, fmt: str, value: Any) -> str:
    if key == 'completed':
        return 'yes' if value else 'no'
    if isinstance(value, float) and not math.isfinite(value):
        return '-'
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)  # a single run's count; means are floats
    return fmt.format(value)


def markdown_table(outcomes: Sequence[Outcome], strategies: Sequence[str]) -> str:
    """Return the per-run table (with each strategy's mean row) and the means as Table 2."""
    head = ['start', 'strategy'] + [title for _, title, _ in COLUMNS]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for strategy in strategies:
        for o in (o for o in outcomes if o.strategy == strategy):
            row = [str(o.start_index), strategy]
            if o.ok and o.summary is not None:
                # a summary from before a column existed shows '-' there
                row += [_run_cell(o.summary, k, fmt) for k, _, fmt in COLUMNS]
            else:
                row += [f'FAILED: {o.error}'.replace('|', '/')[:120]] + [''] * (len(COLUMNS) - 1)
            lines.append('| ' + ' | '.join(row) + ' |')
        m = strategy_means(outcomes, strategy)
        row = ['**mean**', f'**{strategy}**']
        for key, _, fmt in COLUMNS:
            if key == 'completed':
                row.append(f"{m['completed_count']}/{m['runs']}")
            else:
                row.append(_cell(key, fmt, m[key]))
        lines.append('| ' + ' | '.join(row) + ' |')
    # the paper's Table 2 layout: one row per measure, one column per strategy (means)
    means = {s: strategy_means(outcomes, s) for s in strategies}
    lines += ['', '| mean over starts | ' + ' | '.join(strategies) + ' |',
              '|---|' + '---|' * len(strategies)]
    for key, title, fmt in COLUMNS:
        if key == 'completed':
            cells = [f"{means[s]['completed_count']}/{means[s]['runs']}" for s in strategies]
        else:
            cells = [_cell(key, fmt, means[s][key]) for s in strategies]
        lines.append(f'| {title} | ' + ' | '.join(cells) + ' |')
    failed = sum(means[s]['failed'] for s in strategies)
    if failed:
        lines.append(f'\n{failed} run(s) failed; means are over the successful runs.')
    return '\n'.join(lines) + '\n'


def mean_curve(
    curves: Sequence[Sequence[Sequence[float]]], samples: int = CURVE_SAMPLES
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(distance [m], mean coverage)`` of step curves ``[[d, c], ...]`` on one grid.

    Each curve holds its value between records and its last value after it ends (the run has
    stopped); before its first record it counts as 0 coverage.
    """
    usable = [np.asarray(c, dtype=float).reshape(-1, 2) for c in curves if len(c)]
    if not usable:
        return np.zeros(0), np.zeros(0)
    end = max(float(c[:, 0].max()) for c in usable)
    grid = np.linspace(0.0, end, samples) if end > 0 else np.zeros(1)
    values = []
    for c in usable:
        order = np.argsort(c[:, 0], kind='stable')
        d, cov = c[order, 0], c[order, 1]
        idx = np.searchsorted(d, grid, side='right') - 1
        values.append(np.where(idx >= 0, cov[np.clip(idx, 0, None)], 0.0))
    return grid, np.mean(values, axis=0)


def coverage_curves(
    outcomes: Sequence[Outcome], strategies: Sequence[str]
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Return each strategy's mean coverage curve (label with the number of runs averaged)."""
    out = {}
    for strategy in strategies:
        curves = [o.coverage_curve for o in outcomes if o.strategy == strategy and o.ok]
        d, c = mean_curve(curves)
        if d.size:
            out[f'{strategy} (mean of {len([x for x in curves if x])})'] = (d, c)
    return out


# ----------------------------------------------------------------------------------------------
# the command


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``frontier-tree-bench``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Explore a map from several starts with several strategies (Table 2).',
    )
    add_common_arguments(parser, 'out/bench')
    parser.add_argument(
        '--starts', default='0-9', help='start indices: a list or range, e.g. 0-9 or 0,3,5 (0-9)'
    )
    parser.add_argument(
        '--strategies', default='bfs,dfs,nearest',
        help='comma-separated strategies (bfs,dfs,nearest)',
    )
    parser.add_argument(
        '--jobs', type=int, default=os.cpu_count() or 1,
        help=f'parallel processes (default: the CPU count, {os.cpu_count()})',
    )
    parser.add_argument(
        '--coverage-every', type=int, default=1, metavar='N',
        help='record the coverage every N decision steps for the curves (1; 0: no curves)',
    )
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    return parser


def _fail(message: str) -> None:
    print(f'{PROG}: error: {" ".join(str(message).split())}', file=sys.stderr)


def _prepare(args: argparse.Namespace) -> tuple[Any, list[Job], list[str]]:
    if args.jobs < 1:
        msg = f'--jobs must be >= 1, got {args.jobs}'
        raise CliError(msg)
    if args.coverage_every < 0:
        msg = f'--coverage-every must be >= 0, got {args.coverage_every}'
        raise CliError(msg)
    starts = parse_starts(args.starts)
    strategies = parse_strategies(args.strategies)
    gt = load_ground_truth(args.map)
    base = load_config(args.params, None, args.seed)
    poses = start_pose_list(gt, base)
    if max(starts) >= len(poses):
        msg = (
            f'--starts: index {max(starts)} is out of range: map {gt.name!r} has '
            f'{len(poses)} start poses (0-{len(poses) - 1})'
        )
        raise CliError(msg)
    jobs = []
    for k in starts:
        check_start(gt, base, poses[k])
        for strategy in strategies:
            config = load_config(args.params, strategy, args.seed)
            if args.jobs > 1 and config.refine.workers == 0:
                # the bench runs --jobs explorations at a time already: one process each
                config = config.replace(refine__workers=1)
            pose = [float(v) for v in poses[k]]
            jobs.append(Job(k, pose, strategy, config, args.coverage_every))
    return gt, jobs, strategies


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``frontier-tree-bench`` with ``argv`` (``sys.argv[1:]`` if None); return exit code."""
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level, args.quiet)
    try:
        gt, jobs, strategies = _prepare(args)
    except CliError as exc:
        _fail(str(exc))
        return EXIT_BAD_INPUT
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _fail(f'cannot create the output directory {out_dir}: {exc}')
        return EXIT_BAD_INPUT
    workers = min(args.jobs, len(jobs))
    if not args.quiet:
        print(
            f'{PROG}: map {gt.name}, {len(jobs)} runs ({len(jobs) // len(strategies)} starts x '
            f'{len(strategies)} strategies) on {workers} process(es)', file=sys.stderr,
        )
    t0 = time.perf_counter()
    with stop_on_sigterm():
        try:
            outcomes = run_jobs(
                gt, jobs, workers, progress=not (args.quiet or args.no_progress),
                log_level=logging.getLogger().level,
            )
        except (KeyboardInterrupt, Terminated) as exc:
            word, code = stop_report(exc)
            _fail(word)
            return code
    wall = time.perf_counter() - t0
    table = markdown_table(outcomes, strategies)
    comparisons = [
        c for c in (compare(outcomes, 'bfs', 'dfs'), compare(outcomes, 'bfs', 'nearest'))
        if c is not None
    ]
    lines = [comparison_line(c) for c in comparisons]
    header = (
        f'# frontier-tree-bench: {gt.name}\n\n'
        f'starts {args.starts}, strategies {",".join(strategies)}, seed '
        f'{jobs[0].config.sim.seed}, params {args.params or "defaults"}; '
        f'{len(outcomes)} runs in {wall:.1f} s wall on {workers} process(es)\n\n'
    )
    report = header + table + ('\n' + '\n'.join(lines) + '\n' if lines else '')
    results = {
        'map': gt.name,
        'params': args.params,
        'seed': jobs[0].config.sim.seed,
        'strategies': strategies,
        'starts': sorted({j.start_index for j in jobs}),
        'wall_time_s': wall,
        'runs': [dataclasses.asdict(o) for o in outcomes],
        'means': {s: strategy_means(outcomes, s) for s in strategies},
        'comparisons': comparisons,
    }
    try:
        (out_dir / 'table.md').write_text(report)
        (out_dir / 'results.json').write_text(to_json(results) + '\n')
        from frontier_tree_explorer.tools.plots import render_coverage_curves

        render_coverage_curves(
            out_dir / 'coverage_vs_distance.png', coverage_curves(outcomes, strategies),
            title=f'{gt.name}: coverage against distance travelled',
        )
    except Exception as exc:  # writing or drawing failed: say so, keep what was printed
        _fail(f'cannot write the results to {out_dir}: {type(exc).__name__}: {exc}')
        print(report)
        return EXIT_RUN_FAILED
    if not args.quiet:
        print(report, end='')
        print(f'-> {out_dir}/table.md, results.json, coverage_vs_distance.png')
    failed = [o for o in outcomes if not o.ok]
    for o in failed:
        _fail(f'run {o.strategy} start {o.start_index} failed: {o.error}')
    return EXIT_RUN_FAILED if failed else EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
