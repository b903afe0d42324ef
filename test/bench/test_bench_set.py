"""bench/bench_set.py: the benchmark set read from BENCHMARK.md, and the targets summed up."""

from __future__ import annotations

import json
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / 'bench'
sys.path.insert(0, str(BENCH))

import bench_set  # noqa: E402


def test_benchmark_set_reads_the_first_table_only(tmp_path: Path) -> None:
    (tmp_path / 'BENCHMARK.md').write_text(
        '# Maps\n\n## Benchmark set (x)\n\n| map | size |\n|---|---|\n| a/room | 25 m |\n'
        '| b/house | 19 m |\n\n## Scale set\n\n| map | size |\n|---|---|\n| c/big | 1 km |\n'
    )
    assert bench_set.benchmark_set(tmp_path) == [
        str(tmp_path / 'a/room.yaml'), str(tmp_path / 'b/house.yaml')
    ]
    assert bench_set.benchmark_set(tmp_path / 'absent') == []


def _run(
    strategy: str, coverage: float, maps: int = 1, completed: bool = True,
    true_poses: float | None = None, fitted: float | None = None,
) -> dict:
    summary = {'completed': completed, 'coverage': coverage, 'local_maps_final': maps,
               'travel_distance_m': 100.0}
    if true_poses is not None:
        summary['coverage_true_poses'] = true_poses
    if fitted is not None:
        summary['coverage_fitted'] = fitted
    return {'strategy': strategy, 'ok': True, 'summary': summary}


def test_summarize_checks_every_target(tmp_path: Path) -> None:
    (tmp_path / 'good').mkdir()
    (tmp_path / 'good' / 'results.json').write_text(json.dumps({
        'strategies': ['bfs', 'dfs'],
        'runs': [_run('bfs', 0.995), _run('bfs', 0.991), _run('dfs', 0.992, maps=3)],
    }))
    table, ok = bench_set.summarize(tmp_path, ['good'])
    assert ok  # DFS may end with several maps; BFS may not
    # results without the coverage at the true poses or fitted show '-' for it
    assert '| good | bfs | 2/2 | 0.993 / 0.991 | 2/2 | - | - | 2/2 | 100 |' in table
    (tmp_path / 'low').mkdir()
    (tmp_path / 'low' / 'results.json').write_text(json.dumps({
        'strategies': ['bfs'],
        'runs': [_run('bfs', 0.98, true_poses=0.999, fitted=0.995),
                 _run('bfs', 0.995, maps=2, true_poses=0.98, fitted=0.98)],
    }))
    assert '| low | bfs | 2/2 | 0.988 / 0.980 | 1/2 | 1/2 | 1/2 | 1/2 | 100 |' in (
        bench_set.summarize(tmp_path, ['low'])[0])
    assert not bench_set.summarize(tmp_path, ['low'])[1]
    assert not bench_set.summarize(tmp_path, ['missing'])[1]  # a map not run is not a pass


def test_without_the_benchmark_set_it_says_it_sums_up_the_bundled_maps_only(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.setattr(bench_set, 'MAPS_DIR', tmp_path / 'absent')
    for name in bench_set.BUNDLED:
        (tmp_path / name).mkdir()
        (tmp_path / name / 'results.json').write_text(json.dumps({
            'strategies': ['bfs'], 'runs': [_run('bfs', 0.995)],
        }))
    assert bench_set.main(['--summary-only', '--out', str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert 'no benchmark set' in err
    assert 'targets on the bundled maps only' in out


def test_a_stopped_map_stops_the_set(tmp_path: Path, monkeypatch, capsys) -> None:
    # SIGTERM or Ctrl-C stops the map's bench (exit 143 / 130); the set used to go on to the next
    calls = []

    def stopped_bench(argv: list[str]) -> int:
        calls.append(argv[argv.index('--map') + 1])
        return 143

    monkeypatch.setattr(bench_set.bench_cli, 'main', stopped_bench)
    assert bench_set.main(['--maps', 'hall,office', '--out', str(tmp_path)]) == 143
    assert calls == ['hall']
    assert 'stopped at hall' in capsys.readouterr().err


def test_a_parameters_file_reaches_every_maps_bench(tmp_path: Path, monkeypatch) -> None:
    calls = []

    def bench(argv: list[str]) -> int:
        calls.append(argv)
        return 0

    monkeypatch.setattr(bench_set.bench_cli, 'main', bench)
    params = tmp_path / 'params.yaml'
    bench_set.main(['--maps', 'hall,office', '--params', str(params), '--out', str(tmp_path)])
    assert [c[c.index('--params') + 1] for c in calls] == [str(params)] * 2
    calls.clear()
    bench_set.main(['--maps', 'hall', '--rerun', '--out', str(tmp_path)])
    assert '--params' not in calls[0]  # the defaults, as before
