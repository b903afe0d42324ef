"""Tests of frontier-tree-carmen2bag on a handwritten log and on the real FR079 and ACES logs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from frontier_tree_explorer.core.errors import BagError
from frontier_tree_explorer.core.scan import ScanData, scan_to_points
from frontier_tree_explorer.tools import bags, carmen2bag

SHARED = Path(__file__).resolve().parents[2] / '..' / 'shared'
LASER = SHARED / 'data' / 'laser'
REAL_LOGS = {
    'fr079': LASER / 'fr079' / 'freiburg-079-corrected.log.gz',
    'aces': LASER / 'aces' / 'aces-corrected.log.gz',
}

# 180 beams of 1 deg from -90 deg; the robot drives +x; the laser sits 0.1 m ahead of it
_R = ' '.join(['2.0'] * 90 + ['81.9'] + ['3.0'] * 89)
HANDWRITTEN = f"""# a tiny CARMEN log
PARAM robot_front_laser_max 80.0
ODOM 0.0 0.0 0.0 0.0 0.0 0.0 1.0 host 1.0
FLASER 180 {_R} 0.1 0.0 0.0 0.0 0.0 0.0 1.0 host 1.0
ODOM 0.5 0.0 0.0 0.5 0.0 0.0 2.0 host 2.0
FLASER 180 {_R} 0.6 0.0 0.0 0.5 0.0 0.0 2.0 host 2.0
NEFF 10
ODOM 1.0 0.0 0.1 0.5 0.1 0.0 3.0 host 3.0
FLASER 180 {_R} 1.1 0.0 0.1 1.0 0.0 0.1 3.0 host 3.0
"""


@pytest.fixture
def small_log(tmp_path: Path) -> Path:
    path = tmp_path / 'small.log'
    path.write_text(HANDWRITTEN)
    return path


def test_handwritten_log(small_log: Path, tmp_path: Path) -> None:
    out = tmp_path / 'bag'
    summary = carmen2bag.convert(small_log, out)
    assert summary['messages'] == {'/odom': 3, '/scan': 3}  # not 'corrected': no reference
    assert summary['front_mount'] == pytest.approx([0.1, 0.0, 0.0])
    with bags.BagReader(out) as bag:
        assert bag.topics == {'/odom': bags.ODOM_TYPE, '/scan': bags.SCAN_TYPE}
        msgs = list(bag.messages(['/scan', '/odom']))
    assert [m.topic for m in msgs] == ['/odom', '/scan'] * 3  # odometry first at equal stamps
    scans = [m.msg for m in msgs if m.topic == '/scan']
    odoms = [bags.odometry_pose(m.msg) for m in msgs if m.topic == '/odom']
    assert odoms[2] == pytest.approx([1.0, 0.0, 0.1])
    s = scans[0]
    assert s.header.frame_id == 'laser'
    assert bags.stamp_seconds(s) == pytest.approx(1.0)
    assert s.angle_min == pytest.approx(-math.pi / 2)
    assert s.angle_increment == pytest.approx(math.pi / 180)
    assert s.range_max == pytest.approx(80.0)
    assert np.isinf(s.ranges[90]) and s.ranges[0] == pytest.approx(2.0)  # 81.9 m: no return
    pts = scan_to_points(ScanData.from_message(s))
    assert pts.points.shape == (179, 2) and pts.free_endpoints.shape == (1, 2)
    assert pts.points[0] == pytest.approx([0.0, -2.0], abs=1e-6)  # first beam to the right


def test_reference_and_odom_lines(small_log: Path, tmp_path: Path) -> None:
    out = tmp_path / 'bag'
    summary = carmen2bag.convert(small_log, out, reference=True, odom_source='odom')
    assert summary['messages'] == {'/odom': 3, '/scan': 3, '/reference_pose': 3}
    poses = list(bags.read_messages(out, ['/reference_pose']))
    last = poses[-1].msg.pose
    assert (last.position.x, last.position.y) == pytest.approx((1.1, 0.0))
    assert poses[-1].msg.header.frame_id == 'map'
    odom = list(bags.read_messages(out, ['/odom']))
    assert odom[1].msg.twist.twist.linear.x == pytest.approx(0.5)


def test_max_scans_and_every(small_log: Path, tmp_path: Path) -> None:
    s = carmen2bag.convert(small_log, tmp_path / 'a', max_scans=2)
    assert s['messages']['/scan'] == 2
    s = carmen2bag.convert(small_log, tmp_path / 'b', every=2)
    assert s['messages']['/scan'] == 2  # lines 1 and 3
    stamps = [bags.stamp_seconds(m.msg) for m in bags.read_messages(tmp_path / 'b', ['/scan'])]
    assert stamps == pytest.approx([1.0, 3.0])


def test_rear_laser_goes_to_its_own_topic(tmp_path: Path) -> None:
    path = tmp_path / 'rear.log'
    path.write_text(HANDWRITTEN + f'RLASER 180 {_R} 1.0 0.0 3.2 1.0 0.0 0.1 3.05 host 3.05\n')
    summary = carmen2bag.convert(path, tmp_path / 'bag')
    assert summary['messages']['/scan_rear'] == 1
    assert summary['rear_mount'][2] == pytest.approx(3.1)
    (msg,) = list(bags.read_messages(tmp_path / 'bag', ['/scan_rear']))
    assert msg.msg.header.frame_id == 'laser_rear'


@pytest.mark.parametrize(
    ('text', 'line'),
    [
        ('ODOM 0 0 0 0 0 0 1.0 h 1.0\nFLASER 180 1.0 2.0\n', 2),
        ('PARAM a b\n\nODOM 0 0 zero 0 0 0 1.0 h 1.0\n', 3),
        (f'FLASER 180 {_R} 0 0 0 0 0 0 1.0 h 1.0\nFLASER abc\n', 2),
    ],
)
def test_malformed_log_names_the_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, line: int
) -> None:
    path = tmp_path / 'bad.log'
    path.write_text(text)
    assert carmen2bag.main([str(path), str(tmp_path / 'bag')]) == 1
    err = capsys.readouterr().err
    assert f'bad.log:{line}:' in err
    assert not (tmp_path / 'bag').exists()


def test_log_without_laser_lines(tmp_path: Path) -> None:
    path = tmp_path / 'odom_only.log'
    path.write_text('ODOM 0 0 0 0 0 0 1.0 h 1.0\n')
    with pytest.raises(BagError, match='no FLASER'):
        carmen2bag.convert(path, tmp_path / 'bag')


def test_existing_output_and_bad_options(small_log: Path, tmp_path: Path) -> None:
    (tmp_path / 'bag').mkdir()
    assert carmen2bag.main([str(small_log), str(tmp_path / 'bag')]) == 1
    assert carmen2bag.main([str(small_log), str(tmp_path / 'x'), '--every', '0']) == 1
    assert carmen2bag.main([str(small_log), str(tmp_path / 'y'), '--max-scans', '0']) == 1
    assert carmen2bag.main([str(tmp_path / 'missing.log'), str(tmp_path / 'z')]) == 1


@pytest.mark.parametrize('name', sorted(REAL_LOGS))
def test_real_logs(name: str, tmp_path: Path) -> None:
    log = REAL_LOGS[name]
    if not log.is_file():
        pytest.skip(f'{log} not available')
    out = tmp_path / name
    assert carmen2bag.main([str(log), str(out), '--max-scans', '120', '--every', '3']) == 0
    with bags.BagReader(out) as bag:
        assert bag.topics == {
            '/odom': bags.ODOM_TYPE,
            '/scan': bags.SCAN_TYPE,
            '/reference_pose': bags.POSE_STAMPED_TYPE,  # the logs' corrected laser poses
        }
        assert bag.message_count(['/scan']) == 120
        scans = [ScanData.from_message(m.msg) for m in bag.messages(['/scan'])]
        odom = [bags.odometry_pose(m.msg) for m in bag.messages(['/odom'])]
    beams = {'fr079': 360, 'aces': 180}[name]
    assert {s.ranges.size for s in scans} == {beams}
    stamps = np.array([s.stamp for s in scans])
    assert np.all(np.diff(stamps) > 0)
    hits = [scan_to_points(s).points.shape[0] for s in scans]
    assert min(hits) > 0.5 * beams  # indoor logs: most beams return
    path = np.array(odom)
    assert np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)) > 5.0  # the robot drove
