"""Tests of ``frontier-tree-bench``: parsing, the tables and curves, a small bench, failed runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frontier_tree_explorer.sim import runner
from frontier_tree_explorer.tools import bench_cli
from frontier_tree_explorer.tools.bench_cli import Outcome
from frontier_tree_explorer.tools.sim_cli import CliError

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


@pytest.mark.parametrize(
    ('text', 'expected'),
    [
        ('0-9', list(range(10))),
        ('0,3,5', [0, 3, 5]),
        ('0-2,7', [0, 1, 2, 7]),
        ('4', [4]),
        (' 5, 1,1 ', [1, 5]),
    ],
)
def test_parse_starts(text: str, expected: list[int]) -> None:
    assert bench_cli.parse_starts(text) == expected


@pytest.mark.parametrize('text', ['3-1', 'a', '1-x', '', '-1', '0--2'])
def test_parse_starts_rejects(text: str) -> None:
    with pytest.raises(CliError, match='--starts'):
        bench_cli.parse_starts(text)


def test_parse_strategies() -> None:
    assert bench_cli.parse_strategies('bfs,DFS, nearest,bfs') == ['bfs', 'dfs', 'nearest']
    with pytest.raises(CliError, match='astar'):
        bench_cli.parse_strategies('bfs,astar')
    with pytest.raises(CliError):
        bench_cli.parse_strategies(',')


def test_mean_curve_holds_each_curve_between_and_after_its_records() -> None:
    a = [[0.0, 0.5], [2.0, 1.0]]
    b = [[0.0, 0.2], [1.0, 0.4]]  # ends at 1 m: held at 0.4 afterwards
    d, c = bench_cli.mean_curve([a, b], samples=5)
    np.testing.assert_allclose(d, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(c, [0.35, 0.35, 0.45, 0.45, 0.7])
    d, c = bench_cli.mean_curve([[[1.0, 0.6]]], samples=3)  # nothing before the first record
    np.testing.assert_allclose(c, [0.0, 0.0, 0.6])
    assert bench_cli.mean_curve([])[0].size == 0


def _summary(strategy: str, travel_m: float, **extra) -> dict:
    s = {k: 0 for k in runner.SUMMARY_KEYS}
    s.update(strategy=strategy, travel_distance_m=travel_m, travel_distance_cells=travel_m / 0.05,
             completed=True, coverage=0.99, local_maps_per_step=[1])
    s.update(extra)
    return s


def _outcome(start: int, strategy: str, travel_m: float | None) -> Outcome:
    if travel_m is None:
        return Outcome(start, [0.0, 0.0, 0.0], strategy, ok=False, error='ValueError: boom')
    summary = _summary(strategy, travel_m)
    return Outcome(start, [0.0, 0.0, 0.0], strategy, ok=True, summary=summary,
                   coverage_curve=[[0.0, 0.5], [travel_m, 0.99]])


def test_compare_counts_starts_where_bfs_travels_less() -> None:
    outcomes = [
        _outcome(0, 'bfs', 10.0), _outcome(0, 'dfs', 20.0),
        _outcome(1, 'bfs', 30.0), _outcome(1, 'dfs', 20.0),
        _outcome(2, 'bfs', 5.0), _outcome(2, 'dfs', None),  # failed: start 2 not compared
        _outcome(3, 'bfs', 1.0),  # no DFS run
    ]
    cmp = bench_cli.compare(outcomes, 'bfs', 'dfs')
    assert cmp['starts'] == [0, 1]
    assert cmp['mean_travel_m'] == [20.0, 20.0]
    assert cmp['mean_travel_ratio'] == pytest.approx(1.0)
    assert cmp['starts_a_shorter'] == 1
    line = bench_cli.comparison_line(cmp)
    assert 'BFS/DFS = 1.000' in line and '1 of 2 starts' in line
    assert bench_cli.compare(outcomes, 'bfs', 'nearest') is None


def test_table_has_means_over_successful_runs_and_marks_failures() -> None:
    outcomes = [_outcome(0, 'bfs', 10.0), _outcome(1, 'bfs', 30.0), _outcome(0, 'dfs', None)]
    means = bench_cli.strategy_means(outcomes, 'bfs')
    assert means['travel_distance_m'] == 20.0
    assert means['travel_distance_cells'] == pytest.approx(400.0)
    assert (means['runs'], means['failed'], means['completed_count']) == (2, 0, 2)
    assert bench_cli.strategy_means(outcomes, 'dfs')['failed'] == 1
    table = bench_cli.markdown_table(outcomes, ['bfs', 'dfs'])
    assert 'FAILED: ValueError: boom' in table
    assert '| **mean** | **bfs** | 400 | 20.0 |' in table
    assert '| travel [m] | 20.0 | - |' in table  # the Table 2 layout: dfs has no good run
    assert '1 run(s) failed' in table


def test_small_bench_writes_table_results_and_curves(tmp_path: Path, capsys) -> None:
    code = bench_cli.main([
        '--map', 'small_room', '--starts', '0-1', '--strategies', 'bfs,dfs', '--jobs', '1',
        '--out', str(tmp_path), '--no-progress',
    ])
    out = capsys.readouterr().out
    assert code == 0
    results = json.loads((tmp_path / 'results.json').read_text())
    runs = results['runs']
    assert [(r['start_index'], r['strategy']) for r in runs] == [
        (0, 'bfs'), (0, 'dfs'), (1, 'bfs'), (1, 'dfs')
    ]
    for run in runs:
        assert run['ok'], run['error']
        # summary.json's keys, the coverage of the scans at the true node poses and fitted,
        # the refined map's largest edge residual, and the robot's error while exploring
        assert list(run['summary']) == [
            *runner.SUMMARY_KEYS, 'coverage_true_poses', 'coverage_fitted',
            'edge_residual_max_sigmas', 'online_pose_error_m_median', 'online_pose_error_m_max',
            'stop_reason']
        assert run['summary']['stop_reason'] == 'complete'
        median, largest = (run['summary'][f'online_pose_error_m_{k}'] for k in ('median', 'max'))
        assert 0.0 < median <= largest < 0.3  # a small room: a few centimetres
        assert run['summary']['coverage_true_poses'] >= 0.99
        assert run['summary']['coverage_fitted'] >= 0.99
        # a good map of a small room: the refinement keeps every edge (DISAGREEMENT_SIGMAS)
        assert 0.0 < run['summary']['edge_residual_max_sigmas'] < 10.0
        assert run['summary']['strategy'] == run['strategy']
        assert len(run['coverage_curve']) >= 2  # coverage_every=1: one point per step at least
    assert set(results['means']) == {'bfs', 'dfs'}
    table = (tmp_path / 'table.md').read_text()
    assert table.count('| **mean** |') == 2
    assert '| coverage at true poses |' in table
    assert '| coverage, map fitted |' in table
    assert '| largest edge residual [sigma] |' in table
    assert '| robot error online, median [m] |' in table
    assert 'BFS vs DFS' in table and 'BFS vs DFS' in out
    assert (tmp_path / 'coverage_vs_distance.png').read_bytes()[:8] == PNG_MAGIC


def test_a_failing_run_is_recorded_and_the_bench_goes_on(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    real = runner.run_exploration

    def sometimes_broken(gt, config, start_pose, **kwargs):
        if config.explore.strategy == 'dfs':
            msg = 'no path to node 3'
            raise RuntimeError(msg)
        return real(gt, config, start_pose, **kwargs)

    monkeypatch.setattr(runner, 'run_exploration', sometimes_broken)
    code = bench_cli.main([
        '--map', 'small_room', '--starts', '0', '--strategies', 'dfs,bfs', '--jobs', '1',
        '--out', str(tmp_path), '--quiet',
    ])
    err = capsys.readouterr().err
    assert code == 1
    assert 'run dfs start 0 failed: RuntimeError: no path to node 3' in err
    runs = json.loads((tmp_path / 'results.json').read_text())['runs']
    by_strategy = {r['strategy']: r for r in runs}
    assert not by_strategy['dfs']['ok'] and 'no path to node 3' in by_strategy['dfs']['error']
    assert by_strategy['bfs']['ok']
    assert 'FAILED: RuntimeError' in (tmp_path / 'table.md').read_text()


@pytest.mark.parametrize(
    ('argv', 'needle'),
    [
        (['--map', 'no_such_map'], 'bundled'),
        (['--map', 'small_room', '--starts', '0-12'], 'out of range'),
        (['--map', 'small_room', '--strategies', 'bfs,astar'], 'astar'),
        (['--map', 'small_room', '--jobs', '0'], '--jobs'),
    ],
)
def test_bad_input_exits_2(tmp_path: Path, capsys, argv: list[str], needle: str) -> None:
    code = bench_cli.main([*argv, '--out', str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err and 'Traceback' not in err
    assert not (tmp_path / 'results.json').exists()


@pytest.mark.slow
def test_parallel_processes_give_the_same_runs(tmp_path: Path, capsys) -> None:
    argv = ['--map', 'small_room', '--starts', '0', '--strategies', 'bfs,nearest', '--no-progress']
    assert bench_cli.main([*argv, '--jobs', '2', '--out', str(tmp_path / 'p')]) == 0
    assert bench_cli.main([*argv, '--jobs', '1', '--out', str(tmp_path / 's')]) == 0
    capsys.readouterr()
    par = json.loads((tmp_path / 'p' / 'results.json').read_text())['runs']
    seq = json.loads((tmp_path / 's' / 'results.json').read_text())['runs']
    for a, b in zip(par, seq, strict=True):
        assert a['strategy'] == b['strategy']
        for key in ('travel_distance_m', 'nodes', 'coverage'):  # deterministic for a seed
            assert a['summary'][key] == pytest.approx(b['summary'][key])


def test_table_says_why_an_incomplete_run_stopped() -> None:
    stuck = _outcome(1, 'bfs', 3.0)
    stuck.summary.update(completed=False, stop_reason='stuck')
    outcomes = [_outcome(0, 'bfs', 10.0), stuck]
    table = bench_cli.markdown_table(outcomes, ['bfs'])
    assert '| no (stuck) |' in table
    assert '| yes |' in table  # a complete run says only that
    assert bench_cli.strategy_means(outcomes, 'bfs')['completed_count'] == 1
