"""Tests of tools.carmen: CARMEN and Mines .dat readers on hand-written and real logs."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from frontier_tree_explorer.core.errors import BagError
from frontier_tree_explorer.tools.carmen import parse_carmen, read_carmen, read_mines_dat

SHARED = Path(__file__).resolve().parents[2] / '..' / 'shared'
LASER = SHARED / 'data' / 'laser'

SMALL_LOG = """\
# message formats defined: PARAM SYNC ODOM FLASER
PARAM robot_front_laser_max 7.5 10.0 host 10.0
ODOM 1.0 2.0 0.5 0.3 0.1 0.0 11.0 host 11.0
FLASER 3 1.0 2.0 7.5 1.1 2.1 0.6 1.0 2.0 0.5 12.0 host 12.0
NEFF 30.5
ROBOTLASER1 0 -1.5708 3.14159 1.5708 4.0 0.01 0 3 1.0 1.5 4.0 0 \
5.0 6.0 0.1 5.1 6.1 0.2 0 0 0 0 0 13.0 host 13.0

ODOM 1.5 2.0 0.5 0.3 0.1 0.0 14.0 host 14.0
"""


def test_parse_hand_written_log():
    log = parse_carmen(SMALL_LOG.splitlines())
    assert len(log.lasers) == 2
    assert len(log.odometry) == 2
    assert log.params == {'robot_front_laser_max': '7.5'}
    assert log.skipped == {'NEFF': 1}
    f = log.lasers[0]
    assert f.kind == 'FLASER' and f.line == 4 and f.timestamp == 12.0
    np.testing.assert_allclose(f.ranges, [1.0, 2.0, 7.5])
    np.testing.assert_allclose(f.laser_pose, [1.1, 2.1, 0.6])
    np.testing.assert_allclose(f.odom_pose, [1.0, 2.0, 0.5])
    assert f.max_range == 7.5  # from the PARAM line
    assert f.angle_min == pytest.approx(-math.pi / 2)
    assert f.angle_increment == pytest.approx(math.pi / 2)  # 3 beams over 180 deg
    pts = f.points()  # the 7.5 m reading is "no return"
    np.testing.assert_allclose(pts, [[0.0, -1.0], [2.0, 0.0]], atol=1e-12)
    r = log.lasers[1]
    assert r.kind == 'ROBOTLASER1' and r.line == 6 and r.timestamp == 13.0
    assert r.max_range == 4.0
    np.testing.assert_allclose(r.laser_pose, [5.0, 6.0, 0.1])
    np.testing.assert_allclose(r.odom_pose, [5.1, 6.1, 0.2])
    np.testing.assert_allclose(r.points(), [[0.0, -1.0], [1.5, 0.0]], atol=1e-4)
    o = log.odometry[1]
    assert o.line == 8 and o.timestamp == 14.0 and o.tv == 0.3 and o.rv == 0.1
    np.testing.assert_allclose(o.pose, [1.5, 2.0, 0.5])


@pytest.mark.parametrize(
    ('bad', 'what'),
    [
        ('FLASER 3 1.0 2.0\n', 'truncated'),
        ('FLASER 3 1.0 x 3.0 0 0 0 0 0 0 1.0 h 1.0\n', 'not numeric'),
        ('ODOM 1 2\n', 'truncated'),
        ('FLASER -2 0 0 0 0 0 0 1 h 1\n', 'not a count'),
        ('ROBOTLASER1 0 0 3.1 0.01 4 0.01 0 2 1 1 5 1\n', 'truncated'),
    ],
)
def test_malformed_line_names_the_line(bad, what):
    lines = SMALL_LOG.splitlines(keepends=True)
    text = ''.join(lines[:3]) + bad + ''.join(lines[3:])
    with pytest.raises(BagError, match=rf'mylog:4: malformed \w+ line: .*{what}'):
        parse_carmen(text.splitlines(), source='mylog')


def test_read_plain_and_gzip_files(tmp_path):
    plain = tmp_path / 'a.log'
    plain.write_text(SMALL_LOG)
    packed = tmp_path / 'a.log.gz'
    with gzip.open(packed, 'wt') as f:
        f.write(SMALL_LOG)
    for path in (plain, packed):
        log = read_carmen(path)
        assert len(log.lasers) == 2 and len(log.odometry) == 2
    with pytest.raises(BagError, match='cannot read'):
        read_carmen(tmp_path / 'missing.log')


def test_mines_dat_hand_written(tmp_path):
    ranges = ' '.join(['1000'] * 10 + ['0'] * 5)
    head = ' '.join(['0'] * 20)
    path = tmp_path / 'x.dat'
    # two scans; the second after both wheels turned 2000 ticks (180 deg = pi rad)
    path.write_text(f'1000000 0 0 0 {head} {ranges} 0\n2000000 0 2000 2000 {head} {ranges} 0\n')
    recs = read_mines_dat(path)
    assert len(recs) == 2
    assert recs[0].timestamp == 1.0 and recs[1].timestamp == 2.0
    assert len(recs[0].ranges) == 15
    assert len(recs[0].points()) == 10  # zeros are no detection
    # BreezySLAM's step: r (dl + dr) = 0.077 * 2 pi, straight ahead
    np.testing.assert_allclose(recs[1].odom_pose, [0.077 * 2 * math.pi, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(recs[1].laser_pose[0], 0.077 * 2 * math.pi + 0.145)
    bad = tmp_path / 'bad.dat'
    bad.write_text(f'1000000 0 0 0 {head} {ranges} 0\n1 2 3\n')
    with pytest.raises(BagError, match='bad.dat:2'):
        read_mines_dat(bad)


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f'{path} not available')
    return path


def test_real_fr079():
    log = read_carmen(_need(LASER / 'fr079' / 'freiburg-079-corrected.log.gz'))
    assert len(log.lasers) == 4791
    assert len(log.odometry) == 9725
    assert log.skipped == {'NEFF': 4791}
    assert len(log.params) == 187
    first = log.lasers[0]
    assert len(first.ranges) == 360
    assert first.angle_increment == pytest.approx(math.pi / 360)
    assert first.max_range == pytest.approx(80.99)
    assert log.lasers[-1].timestamp - first.timestamp == pytest.approx(1061.27, abs=0.1)
    assert all(r.kind == 'FLASER' for r in log.lasers[::100])
    np.testing.assert_allclose(first.laser_pose, first.odom_pose)


def test_real_aces():
    log = read_carmen(_need(LASER / 'aces' / 'aces-corrected.log.gz'))
    assert len(log.lasers) == 440
    assert len(log.odometry) == 7814
    first = log.lasers[0]
    assert len(first.ranges) == 180
    assert first.angle_increment == pytest.approx(math.pi / 180)
    assert log.lasers[-1].timestamp - first.timestamp == pytest.approx(1318.06, abs=0.1)
    assert 50 < len(first.points(max_range=8.0)) <= 180


def test_real_mines_exp1():
    recs = read_mines_dat(_need(LASER / 'paris-mines-breezyslam' / 'exp1.dat'))
    assert len(recs) == 756
    assert all(len(r.ranges) == 682 for r in recs[::50])
    assert recs[-1].timestamp - recs[0].timestamp == pytest.approx(74.62, abs=0.01)
    assert recs[0].angle_increment == pytest.approx(math.radians(240) / 681)
