"""Tests of frontier-tree-replay: frame pairing, corrected poses, every output, refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.errors import BagError
from frontier_tree_explorer.core.geometry import relative
from frontier_tree_explorer.core.scan import ScanData
from frontier_tree_explorer.tools import bag_replay, bags, carmen2bag

REPO = Path(__file__).resolve().parents[2]
BUNDLED_BAG = REPO / 'bags' / 'small_room'
SHARED = Path(__file__).resolve().parents[2] / '..' / 'shared'
FR079 = SHARED / 'data' / 'laser' / 'fr079' / 'freiburg-079-corrected.log.gz'
OUTPUTS = ('map.pgm', 'map.yaml', 'tree.json', 'trajectory.tum', 'decisions.jsonl', 'summary.json')


def _scan(t: float) -> ScanData:
    return ScanData(-1.0, 0.1, 0.05, 8.0, np.full(21, 2.0), stamp=t)


# --------------------------------------------------------------------------- frames


def test_frames_pair_the_nearest_rear_scan_and_wait_for_odometry() -> None:
    fa = bag_replay.FrameAssembler(['/f', '/r'], pair_window=0.1)
    fa.add_odom(0.0, np.zeros(3))
    fa.add_scan('/f', _scan(1.00))
    fa.add_scan('/r', _scan(0.96))
    assert list(fa.ready()) == []  # a closer rear scan may still come
    fa.add_scan('/r', _scan(1.02))
    assert list(fa.ready()) == []  # partner decided, but odometry has not reached 1.02 s
    fa.add_odom(1.05, np.zeros(3))
    (frame,) = list(fa.ready())
    assert [s.stamp for s in frame] == [1.00, 1.02]
    fa.add_scan('/f', _scan(1.50))  # no rear scan within 0.1 s of it
    fa.add_scan('/r', _scan(1.70))
    fa.add_odom(2.0, np.zeros(3))
    (frame,) = list(fa.ready())
    assert [s.stamp for s in frame] == [1.50]
    assert fa.unpaired == 1
    fa.add_scan('/f', _scan(1.72))
    assert list(fa.ready()) == []  # the newest rear scan is older: a closer one may come
    (frame,) = list(fa.flush())
    assert [s.stamp for s in frame] == [1.72, 1.70]


def test_single_topic_frames_and_out_of_order_odometry() -> None:
    fa = bag_replay.FrameAssembler(['/scan'], pair_window=0.1)
    fa.add_odom(1.0, np.zeros(3))
    fa.add_odom(0.5, np.ones(3))  # older: dropped
    assert fa.dropped_odometry == 1
    fa.add_scan('/scan', _scan(0.9))
    fa.add_scan('/scan', _scan(1.1))
    assert [[s.stamp for s in f] for f in fa.ready()] == [[0.9]]
    assert [[s.stamp for s in f] for f in fa.flush()] == [[1.1]]


def test_corrected_pose_is_inverse_map_to_odom_then_odom() -> None:
    class StubExplorer:
        def map_to_odom(self) -> np.ndarray:
            return np.array([1.0, 0.0, math.pi / 2])

    state = bag_replay._ReplayState(StubExplorer(), [], None, 2.0, 0.5, None, None)  # type: ignore[arg-type]
    # the map origin sits at (1, 0) in odom, turned 90 deg; the robot at (1, 1) facing +y in odom
    # is 1 m along the map's x axis, facing the map's x axis
    assert state.corrected(np.array([1.0, 1.0, math.pi / 2])) == pytest.approx([1.0, 0.0, 0.0])


def test_tum_line() -> None:
    fields = bag_replay.tum_line(12.5, np.array([1.0, -2.0, math.pi / 2])).split()
    assert len(fields) == 8
    values = [float(v) for v in fields]
    assert values[:4] == pytest.approx([12.5, 1.0, -2.0, 0.0])
    assert values[4:] == pytest.approx([0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])


# --------------------------------------------------------------------------- the bundled bag


@pytest.fixture(scope='module')
def bundled_replay(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    if not BUNDLED_BAG.exists():
        pytest.skip('bags/small_room not generated')
    out = tmp_path_factory.mktemp('replay')
    code = bag_replay.main([str(BUNDLED_BAG), '--out', str(out), '--no-progress'])
    return out, code


def test_replay_of_bundled_bag_writes_every_output(bundled_replay: tuple[Path, int]) -> None:
    out, code = bundled_replay
    assert code == 0
    for name in (*OUTPUTS, 'run.png'):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['scan_topics'] == ['/scan_front', '/scan_rear']
    assert summary['odom_topic'] == '/odom'
    with bags.BagReader(BUNDLED_BAG) as bag:
        n_front = bag.message_count(['/scan_front'])
        n_rear = bag.message_count(['/scan_rear'])
    assert summary['scans'] == n_front + n_rear and summary['frames'] == n_front
    assert summary['unpaired_scans'] == 0  # the rear scanner fires 0.05 s after the front one
    assert summary['steps'] >= 2
    assert summary['nodes'] >= summary['active_nodes'] == summary['steps']
    for key in ('accidental_loop_closings', 'induced_loop_closings', 'local_maps', 'wall_time_s'):
        assert key in summary
    decisions = [json.loads(line) for line in (out / 'decisions.jsonl').read_text().splitlines()]
    assert len(decisions) == summary['steps']
    assert [d['step'] for d in decisions] == list(range(1, summary['steps'] + 1))
    tree = json.loads((out / 'tree.json').read_text())
    assert len(tree['nodes']) == summary['nodes']
    assert tree['root'] == 0
    by_id = {n['id']: n for n in tree['nodes']}
    for n in tree['nodes']:
        for c in n['children']:
            assert by_id[c]['parent'] == n['id']
    assert sum(n['visited'] for n in tree['nodes']) == summary['active_nodes']
    assert tree['nodes'][0]['pose'] == pytest.approx([0.0, 0.0, 0.0])
    meta = (out / 'map.yaml').read_text()
    assert 'image: map.pgm' in meta and 'resolution: 0.05' in meta
    assert (out / 'map.pgm').read_bytes()[:2] == b'P5'


def test_replay_trajectory_follows_the_ground_truth(bundled_replay: tuple[Path, int]) -> None:
    out, _ = bundled_replay
    traj = np.loadtxt(out / 'trajectory.tum')
    summary = json.loads((out / 'summary.json').read_text())
    assert traj.shape == (summary['frames'], 8)
    assert np.all(np.diff(traj[:, 0]) > 0)
    assert np.allclose(np.hypot(traj[:, 6], traj[:, 7]), 1.0)
    truth = {
        m.log_time_ns: bags.odometry_pose(m.msg)
        for m in bags.read_messages(BUNDLED_BAG, ['/ground_truth'])
    }
    odom = {
        m.log_time_ns: bags.odometry_pose(m.msg)
        for m in bags.read_messages(BUNDLED_BAG, ['/odom'])
    }
    start = truth[min(truth)]  # the map frame is the robot's pose at the first step
    errors, odom_errors = [], []
    for row in traj:
        key = bags.seconds_to_ns(row[0])
        if key not in truth or key not in odom:
            continue
        expected = relative(start, truth[key])
        errors.append(np.hypot(row[1] - expected[0], row[2] - expected[1]))
        odom_errors.append(np.hypot(*(odom[key][:2] - expected[:2])))
    assert len(errors) > 0.9 * summary['frames']  # /ground_truth comes at every scan's stamp
    errors, odom_errors = np.array(errors), np.array(odom_errors)
    assert errors[0] < 0.01  # the map frame starts at the robot's first pose
    # the explorer's corrections never make the path worse than the raw odometry's drift
    assert np.median(errors) <= np.median(odom_errors) + 0.05
    assert np.max(errors) <= np.max(odom_errors) + 0.2


def test_two_scan_topics_by_name_and_one_by_flag(tmp_path: Path) -> None:
    out = tmp_path / 'front_only'
    summary = bag_replay.replay(
        BUNDLED_BAG if BUNDLED_BAG.exists() else pytest.skip('no bundled bag'),
        out,
        scan_topics=['/scan_front'],
        plot=False,
    )
    with bags.BagReader(BUNDLED_BAG) as bag:
        n_front = bag.message_count(['/scan_front'])
    assert summary['scan_topics'] == ['/scan_front'] and summary['frames'] == n_front
    assert summary['mounts'] == [[0.13, 0.0, 0.0]]
    assert not (out / 'run.png').exists()


def test_rate_sleeps_instead_of_running_flat_out(tmp_path: Path) -> None:
    path = tmp_path / 'bag'
    _line_bag(path, n=12)
    sleeps: list[float] = []
    bag_replay.replay(path, tmp_path / 'o', rate=1000.0, sleep=sleeps.append, plot=False)
    # 12 scans over 1.1 s of bag time at 1000x: every wait is at most one 0.1 s gap / 1000
    assert all(0.0 < s <= 0.1 / 1000 + 1e-9 for s in sleeps)


# ---------------------------------------------------------------- synthetic and bad bags


def _line_bag(path: Path, n: int = 40, topics: tuple[str, ...] = ('/scan',)) -> Path:
    """A robot driving along +x at 0.5 m per scan in a 6 m wide corridor (walls at y = +-3)."""
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    with np.errstate(divide='ignore'):
        ranges = np.abs(3.0 / np.sin(angles))
    ranges = np.where(ranges > 7.5, np.inf, ranges)
    spec = dict.fromkeys(topics, bags.SCAN_TYPE) | {'/odom': bags.ODOM_TYPE}
    with bags.BagWriter(path, spec) as w:
        for i in range(n):
            t = 10_000_000_000 + i * 100_000_000
            w.write('/odom', t, bags.odometry(t, [0.5 * i, 0.0, 0.0]))
            for topic in topics:
                w.write(
                    topic,
                    t,
                    bags.laser_scan(
                        t,
                        'laser',
                        angle_min=-math.pi,
                        angle_increment=2 * math.pi / 360,
                        ranges=ranges,
                        range_min=0.05,
                        range_max=8.0,
                    ),
                )
    return path


def test_node_spacing_sets_the_registrations(tmp_path: Path) -> None:
    path = _line_bag(tmp_path / 'bag', n=24)  # 11.5 m straight
    mount = [[0.0, 0.0, 0.0]]
    s2 = bag_replay.replay(path, tmp_path / 'a', mounts=mount, node_spacing=2.0, plot=False)
    s5 = bag_replay.replay(path, tmp_path / 'b', mounts=mount, node_spacing=5.0, plot=False)
    assert s2['trajectory_length_m'] == pytest.approx(11.5)
    # a straight drive: a node at the start and then every spacing, where odometry says (the
    # corridor pins y, not x: localization must leave x alone); reaching one of the frontier
    # nodes on the way registers a node there too
    for out, spacing, steps in (('a', 2.0, s2['steps']), ('b', 5.0, s5['steps'])):
        assert int(11.5 // spacing) + 1 <= steps <= int(11.5 // spacing) + 2
        tree = json.loads((tmp_path / out / 'tree.json').read_text())
        visited = np.array([n['pose'] for n in tree['nodes'] if n['visited']])
        xs = np.sort(visited[:, 0])
        assert xs[0] == pytest.approx(0.0, abs=0.1)
        assert np.all(np.diff(xs) <= spacing + 0.5 + 1e-6)  # scans come every 0.5 m
        assert xs[-1] >= 11.5 - spacing - 0.5
        assert visited[:, 1:] == pytest.approx(np.zeros((len(visited), 2)), abs=0.05)


def test_corrupt_bag_exits_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / 'junk.mcap'
    path.write_bytes(b'\x89MCAP0\r\n' + bytes(range(256)) * 8)
    assert bag_replay.main([str(path), '--out', str(tmp_path / 'o'), '--no-progress']) == 1
    assert 'error' in capsys.readouterr().err


def test_truncated_bag_exits_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _line_bag(tmp_path / 'bag', n=40)
    (mcap,) = path.glob('*.mcap')
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    assert bag_replay.main([str(path), '--out', str(tmp_path / 'o'), '--no-progress']) == 1
    err = capsys.readouterr().err
    assert 'error' in err and str(path) in err


def test_missing_topics_exit_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _line_bag(tmp_path / 'bag', n=3)
    out = str(tmp_path / 'o')
    assert bag_replay.main([str(path), '--out', out, '--scan-topics', '/scan_front']) == 1
    assert '/scan_front' in capsys.readouterr().err
    assert bag_replay.main([str(path), '--out', out, '--odom-topic', '/wheel_odom']) == 1
    assert '/wheel_odom' in capsys.readouterr().err
    assert bag_replay.main([str(path), '--out', out, '--scan-topics', 'a', 'b', 'c']) == 1


def test_ambiguous_scan_topics_are_refused(tmp_path: Path) -> None:
    path = _line_bag(tmp_path / 'bag', n=3, topics=('/laser_a', '/laser_b'))
    with pytest.raises(BagError, match='--scan-topics'):
        bag_replay.replay(path, tmp_path / 'o', plot=False)


def test_bad_parameters_exit_non_zero(tmp_path: Path) -> None:
    path = _line_bag(tmp_path / 'bag', n=3)
    params = tmp_path / 'p.yaml'
    params.write_text('/**:\n  ros__parameters:\n    grid.resolution: -1.0\n')
    assert bag_replay.main([str(path), '--out', str(tmp_path / 'o'), '--params', str(params)]) == 1
    assert bag_replay.main([str(path), '--out', str(tmp_path / 'o'), '--node-spacing', '0']) == 1


# --------------------------------------------------------------------------- a real log


def test_replay_of_converted_fr079(tmp_path: Path) -> None:
    if not FR079.is_file():
        pytest.skip('../shared/data/laser/fr079 not available')
    bag = tmp_path / 'fr079'
    carmen2bag.convert(FR079, bag, max_scans=250, every=2)
    out = tmp_path / 'out'
    code = bag_replay.main(
        [str(bag), '--out', str(out), '--mount', '0', '0', '0', '--no-progress', '--no-plot']
    )
    assert code == 0
    for name in OUTPUTS:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['scans'] == 250 and summary['steps'] >= 5
    # the corrected log's reference poses: the replayed trajectory stays near them
    traj = np.loadtxt(out / 'trajectory.tum')
    ref = {m.log_time_ns: bags.odometry_pose(m.msg) for m in bags.read_messages(bag, ['/odom'])}
    start = ref[min(ref)]
    err = [
        np.hypot(*(row[1:3] - relative(start, ref[bags.seconds_to_ns(row[0])])[:2]))
        for row in traj
        if bags.seconds_to_ns(row[0]) in ref
    ]
    assert len(err) == 250 and np.median(err) < 0.5


def test_replay_keeps_a_scan_for_the_final_map_every_keyframe_spacing(tmp_path: Path) -> None:
    path = _line_bag(tmp_path / 'bag', n=24)  # 11.5 m straight, a scan every 0.5 m
    mount = [[0.0, 0.0, 0.0]]
    kept = bag_replay.replay(path, tmp_path / 'a', mounts=mount, node_spacing=5.0, plot=False)
    spaced = ExplorerConfig().replace(refine__keyframe_spacing=100.0)
    none = bag_replay.replay(path, tmp_path / 'b', mounts=mount, node_spacing=5.0, plot=False,
                             config=spaced)
    assert none['keyframes'] == 0 and none['steps'] == kept['steps']
    # between steps (every 5 m or at a frontier node on the way) one every 2 m of driving
    assert 1 <= kept['keyframes'] <= int(11.5 // 2.0)
