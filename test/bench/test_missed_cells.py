"""bench/missed_cells.py: one run's missed cells drawn, the coverage and the rigid fit printed."""

from __future__ import annotations

import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / 'bench'
sys.path.insert(0, str(BENCH))

import missed_cells  # noqa: E402


def test_a_run_on_the_small_room_is_drawn_and_scored(tmp_path: Path, capsys) -> None:
    out = tmp_path / 'missed.png'
    assert missed_cells.main(['--map', 'small_room', '--start-index', '3', '--out', str(out)]) == 0
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    line = capsys.readouterr().out
    assert line.startswith('small_room bfs start 3: coverage 0.99')
    assert 'at the true poses' in line and 'map fitted' in line and 'rigid fit' in line
