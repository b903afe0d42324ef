"""Tests of ``frontier-tree-sim``: the outputs of a small run, exit code 2 on each bad input."""

from __future__ import annotations

import json
import math
import types
from pathlib import Path

import numpy as np
import pytest

from frontier_tree_explorer.core.tree import FrontierTree
from frontier_tree_explorer.sim import runner
from frontier_tree_explorer.sim.maps import load_map
from frontier_tree_explorer.tools import plots, sim_cli

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert 'Traceback' not in err
    assert lines[0].startswith('frontier-tree-sim: error: ')
    return lines[0]


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    code = sim_cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope='module')
def small_room():
    return load_map('small_room')


def test_small_room_run_writes_summary_and_png(tmp_path: Path, capsys) -> None:
    code, out, err = _run(['--map', 'small_room', '--out', str(tmp_path)], capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert list(summary) == list(runner.SUMMARY_KEYS)  # exactly the keys, in order
    assert summary['strategy'] == 'bfs'
    assert math.isclose(summary['travel_distance_cells'], summary['travel_distance_m'] / 0.05)
    assert 0.0 <= summary['coverage'] <= 1.0
    assert summary['decisions'] >= 1
    png = (tmp_path / 'run.png').read_bytes()
    assert png[:8] == PNG_MAGIC
    lines = out.strip().splitlines()
    assert len(lines) == 1 and 'small_room' in lines[0] and 'bfs' in lines[0]


def test_params_file_is_read(tmp_path: Path, capsys) -> None:
    params = tmp_path / 'params.yaml'
    params.write_text(
        'explorer:\n  ros__parameters:\n    explore.strategy: dfs\n    sim.seed: 4\n'
    )
    out_dir = tmp_path / 'out'
    code, out, err = _run(
        ['--map', 'small_room', '--start-index', '1', '--params', str(params),
         '--out', str(out_dir), '--quiet'],
        capsys,
    )
    assert code == 0, err
    assert out == ''  # --quiet
    assert json.loads((out_dir / 'summary.json').read_text())['strategy'] == 'dfs'


def test_command_line_overrides_the_params_file(tmp_path: Path) -> None:
    params = tmp_path / 'params.yaml'
    params.write_text('explore.strategy: dfs\nsim.seed: 4\ngrid.resolution: 0.1\n')
    config = sim_cli.load_config(str(params), 'nearest', 9)
    assert config.explore.strategy == 'nearest'
    assert config.sim.seed == 9
    assert config.grid.resolution == 0.1
    assert sim_cli.load_config(str(params)).explore.strategy == 'dfs'


@pytest.mark.parametrize(
    ('map_arg', 'needle'),
    [
        ('/nonexistent/dir/map.yaml', 'cannot read'),
        ('no_such_bundled_map', 'bundled'),
    ],
)
def test_bad_map_exits_2(tmp_path: Path, capsys, map_arg: str, needle: str) -> None:
    code, _, err = _run(['--map', map_arg, '--out', str(tmp_path)], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert needle in line and map_arg in line
    assert not (tmp_path / 'summary.json').exists()


def test_malformed_map_yaml_exits_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('image: bad.pgm\nresolution: 0.05\n')  # no origin
    code, _, err = _run(['--map', str(bad), '--out', str(tmp_path / 'o')], capsys)
    assert code == 2
    assert 'origin' in _one_error_line(err)


def test_truncated_map_image_exits_2(tmp_path: Path, capsys) -> None:
    (tmp_path / 'm.pgm').write_bytes(b'P5\n10 10\n255\n' + bytes(20))
    yml = tmp_path / 'm.yaml'
    yml.write_text('image: m.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n')
    code, _, err = _run(['--map', str(yml), '--out', str(tmp_path / 'o')], capsys)
    assert code == 2
    assert 'truncated' in _one_error_line(err)


def test_start_inside_a_wall_exits_2(small_room, tmp_path: Path, capsys) -> None:
    # the first occupied cell of the middle row (the outer wall)
    row = small_room.shape[0] // 2
    col = int(np.flatnonzero(small_room.occupied[row])[0])
    x, y = small_room.cell_to_world([[row, col]])[0]
    code, _, err = _run(
        ['--map', 'small_room', '--start', str(x), str(y), '0', '--out', str(tmp_path)], capsys
    )
    assert code == 2
    assert 'obstacle' in _one_error_line(err)


def test_start_too_close_to_a_wall_exits_2(small_room, tmp_path: Path, capsys) -> None:
    # a free cell whose centre is closer to a wall than the robot's radius
    clearance = small_room.clearance()
    near = np.argwhere(small_room.free & (clearance > 0.1) & (clearance < 0.2))
    x, y = small_room.cell_to_world(near[:1])[0]
    code, _, err = _run(
        ['--map', 'small_room', '--start', str(x), str(y), '0', '--out', str(tmp_path)], capsys
    )
    assert code == 2
    assert 'does not fit' in _one_error_line(err)


def test_start_off_the_map_exits_2(tmp_path: Path, capsys) -> None:
    code, _, err = _run(
        ['--map', 'small_room', '--start', '100', '0', '0', '--out', str(tmp_path)], capsys
    )
    assert code == 2
    assert 'off map' in _one_error_line(err)


def test_start_index_out_of_range_exits_2(tmp_path: Path, capsys) -> None:
    code, _, err = _run(
        ['--map', 'small_room', '--start-index', '10', '--out', str(tmp_path)], capsys
    )
    assert code == 2
    assert 'out of range' in _one_error_line(err)


@pytest.mark.parametrize(
    ('content', 'needle'),
    [
        ('explorer:\n  ros__parameters:\n    grid.resolution: -0.05\n', 'grid.resolution'),
        ('explorer:\n  ros__parameters:\n    grid.resolutoin: 0.05\n', 'grid.resolutoin'),
        ('explorer:\n  ros__parameters:\n    explore.strategy: astar\n', 'explore.strategy'),
        ('[1, 2\n', 'cannot read parameter file'),
        (None, 'cannot read parameter file'),  # the file does not exist
    ],
)
def test_bad_params_exit_2(tmp_path: Path, capsys, content: str | None, needle: str) -> None:
    params = tmp_path / 'params.yaml'
    if content is not None:
        params.write_text(content)
    code, _, err = _run(
        ['--map', 'small_room', '--params', str(params), '--out', str(tmp_path / 'o')], capsys
    )
    assert code == 2
    line = _one_error_line(err)
    assert needle in line and str(params) in line


def test_bad_arguments_exit_2(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        sim_cli.main(['--map', 'small_room', '--strategy', 'astar'])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        sim_cli.main(['--start', '0', '0', '0', '--start-index', '1'])
    assert exc.value.code == 2
    capsys.readouterr()


def test_failure_inside_the_run_exits_1_without_traceback(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    def broken(*args, **kwargs):
        msg = 'frontier segmentation exploded'
        raise RuntimeError(msg)

    monkeypatch.setattr(runner, 'run_exploration', broken)
    code, _, err = _run(['--map', 'small_room', '--out', str(tmp_path)], capsys)
    assert code == 1
    line = _one_error_line(err)
    assert 'RuntimeError' in line and 'exploded' in line


def _fake_result(start_pose, true_path, tree, node_poses):
    explorer = types.SimpleNamespace(
        tree=tree, node_poses=lambda: node_poses, global_map=lambda: 'the global map'
    )
    return types.SimpleNamespace(
        explorer=explorer, true_path=np.asarray(true_path, dtype=float),
        start_pose=np.asarray(start_pose, dtype=float),
    )


def test_true_path_is_drawn_in_the_map_frame(tmp_path: Path, monkeypatch) -> None:
    drawn = {}

    def fake_render(out_png, grid, tree, node_poses, path_xy, title=''):
        drawn.update(grid=grid, tree=tree, path=np.asarray(path_xy), title=title)
        return Path(out_png)

    monkeypatch.setattr(plots, 'render_run', fake_render)
    tree = FrontierTree()
    tree.add_root()
    # map frame = true start pose (2, 1, 90 deg): world (2, 1) -> (0, 0), world (2, 2) -> (1, 0),
    # world (1, 1) -> (0, 1)
    path = [[2, 1], [2, 2], [1, 1]]
    result = _fake_result([2.0, 1.0, math.pi / 2], path, tree, {0: np.zeros(3)})
    sim_cli.render_result(tmp_path / 'run.png', result, 'title')
    np.testing.assert_allclose(drawn['path'], [[0, 0], [1, 0], [0, 1]], atol=1e-12)
    assert drawn['grid'] == 'the global map' and drawn['tree'] is tree


def test_nearest_frontier_goals_are_drawn_as_nodes(tmp_path: Path, monkeypatch) -> None:
    drawn = {}

    def fake_render(out_png, grid, tree, node_poses, path_xy, title=''):
        drawn.update(tree=tree)
        return Path(out_png)

    monkeypatch.setattr(plots, 'render_run', fake_render)
    goals = {0: np.array([1.0, 0.0, 0.0]), 1: np.array([2.0, 1.0, 0.0])}
    sim_cli.render_result(
        tmp_path / 'run.png', _fake_result(np.zeros(3), [[0, 0]], FrontierTree(), goals), ''
    )
    assert sorted(drawn['tree'].nodes) == [0, 1]
    assert all(n.parent is None and n.visited for n in drawn['tree'].nodes.values())


def test_summary_dict_keeps_exactly_the_keys() -> None:
    full = {k: np.float64(1.5) for k in runner.SUMMARY_KEYS} | {'extra': 1}
    out = sim_cli.summary_dict(full)
    assert list(out) == list(runner.SUMMARY_KEYS)
    assert all(type(v) is float for v in out.values())  # numpy scalars made JSON-ready
    with pytest.raises(KeyError, match='coverage'):
        sim_cli.summary_dict({k: 0 for k in runner.SUMMARY_KEYS if k != 'coverage'})


def test_a_run_that_ends_unexplored_exits_3_with_its_outputs(tmp_path: Path, capsys) -> None:
    params = tmp_path / 'params.yaml'
    params.write_text('explorer:\n  ros__parameters:\n    explore.max_steps: 1\n')
    out_dir = tmp_path / 'out'
    code, out, err = _run(
        ['--map', 'small_room', '--params', str(params), '--out', str(out_dir)], capsys
    )
    assert code == sim_cli.EXIT_INCOMPLETE == 3, err
    assert not json.loads((out_dir / 'summary.json').read_text())['completed']
    assert (out_dir / 'run.png').is_file()
    assert ' INCOMPLETE (max_steps): ' in out


def test_summary_line_says_why_an_incomplete_run_stopped() -> None:
    summary = {k: 0 for k in runner.SUMMARY_KEYS} | {'strategy': 'bfs', 'completed': False}
    assert ' INCOMPLETE (stuck): ' in sim_cli.summary_line(summary, 'room', 'stuck')
    done = sim_cli.summary_line(summary | {'completed': True}, 'room', 'complete')
    assert ' completed: travel' in done
