"""Tests of the rosbags helpers: write small bags in tmp_path, read them back, refuse damage."""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin, Writer

from frontier_tree_explorer.core.errors import BagError
from frontier_tree_explorer.core.scan import ScanData
from frontier_tree_explorer.tools import bags

N = 20  # messages per topic in the fixture bag


def _scan(i: int) -> object:
    return bags.laser_scan(
        i * 100_000_000,
        'laser',
        angle_min=-1.0,
        angle_increment=0.01,
        ranges=np.full(201, 1.0 + 0.1 * i),
        range_min=0.1,
        range_max=8.0,
    )


def _odom(i: int) -> object:
    return bags.odometry(i * 100_000_000 + 50_000_000, [0.1 * i, -0.05 * i, 0.2 * i])


def _write_mcap(path: Path) -> Path:
    with bags.BagWriter(path, {'/scan': bags.SCAN_TYPE, '/odom': bags.ODOM_TYPE}) as w:
        for i in range(N):
            w.write('/scan', i * 100_000_000, _scan(i))
            w.write('/odom', i * 100_000_000 + 50_000_000, _odom(i))
    return path


@pytest.fixture
def mcap_bag(tmp_path: Path) -> Path:
    return _write_mcap(tmp_path / 'bag')


def test_mcap_round_trip_in_time_order(mcap_bag: Path) -> None:
    assert any(p.suffix == '.mcap' for p in mcap_bag.iterdir())
    with bags.BagReader(mcap_bag) as bag:
        assert bag.topics == {'/scan': bags.SCAN_TYPE, '/odom': bags.ODOM_TYPE}
        assert bag.topics_of_type(bags.SCAN_TYPE) == ['/scan']
        assert bag.message_count(['/scan']) == N
        msgs = list(bag.messages(['/scan', '/odom']))
    assert len(msgs) == 2 * N
    times = [m.log_time_ns for m in msgs]
    assert times == sorted(times)
    # alternating scan, odom as written
    assert [m.topic for m in msgs[:4]] == ['/scan', '/odom', '/scan', '/odom']
    scan = ScanData.from_message(msgs[6].msg)  # scan i = 3
    assert scan.stamp == pytest.approx(0.3)
    assert scan.ranges.size == 201
    assert scan.ranges[0] == pytest.approx(1.3, abs=1e-6)
    pose = bags.odometry_pose(msgs[7].msg)  # odom i = 3
    assert pose == pytest.approx([0.3, -0.15, 0.6])
    assert bags.stamp_seconds(msgs[7].msg) == pytest.approx(0.35)


def test_read_one_topic_only(mcap_bag: Path) -> None:
    msgs = list(bags.read_messages(mcap_bag, ['/odom']))
    assert len(msgs) == N
    assert {m.msgtype for m in msgs} == {bags.ODOM_TYPE}


def test_bare_mcap_file_reads(mcap_bag: Path) -> None:
    (mcap_file,) = mcap_bag.glob('*.mcap')
    assert len(list(bags.read_messages(mcap_file, ['/scan']))) == N


def test_a_rosbag2_directory_named_like_a_ros1_bag_reads(tmp_path: Path) -> None:
    bag = _write_mcap(tmp_path / 'recording.bag')
    assert not bags.is_ros1_bag(bag)
    reader = bags.BagReader(bag)
    with reader:
        assert len(list(reader.messages(['/scan']))) == N
    assert reader._alias is None  # the link it was read through is gone


def test_sqlite3_bag_reads(tmp_path: Path) -> None:
    store = bags.jazzy_typestore()
    path = tmp_path / 'sq'
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection('/odom', bags.ODOM_TYPE, typestore=store)
        for i in range(5):
            w.write(conn, i, store.serialize_cdr(_odom(i), bags.ODOM_TYPE))
    msgs = list(bags.read_messages(path, ['/odom']))
    assert [bags.odometry_pose(m.msg)[0] for m in msgs] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])


def test_ros1_bag_reads(tmp_path: Path) -> None:
    store = bags.noetic_typestore()
    t = store.types
    path = tmp_path / 'old.bag'
    with Ros1Writer(path) as w:
        conn = w.add_connection('/base_scan', bags.SCAN_TYPE, typestore=store)
        for i in range(3):
            msg = t[bags.SCAN_TYPE](
                header=t['std_msgs/msg/Header'](
                    seq=i,
                    stamp=t['builtin_interfaces/msg/Time'](sec=10 + i, nanosec=500),
                    frame_id='laser',
                ),
                angle_min=-math.pi / 2,
                angle_max=math.pi / 2,
                angle_increment=math.pi / 180,
                time_increment=0.0,
                scan_time=0.0,
                range_min=0.0,
                range_max=80.0,
                ranges=np.full(181, 2.0, dtype=np.float32),
                intensities=np.zeros(0, dtype=np.float32),
            )
            w.write(conn, (10 + i) * 1_000_000_000, store.serialize_ros1(msg, bags.SCAN_TYPE))
    with bags.BagReader(path) as bag:
        assert bag.topics == {'/base_scan': bags.SCAN_TYPE}
        msgs = list(bag.messages(['/base_scan']))
    scans = [ScanData.from_message(m.msg) for m in msgs]
    assert [s.stamp for s in scans] == pytest.approx([10.0000005, 11.0000005, 12.0000005])
    assert scans[0].angle_min == pytest.approx(-math.pi / 2)


def test_missing_topic_names_what_the_bag_has(mcap_bag: Path) -> None:
    with bags.BagReader(mcap_bag) as bag, pytest.raises(BagError, match='/scan_front') as info:
        list(bag.messages(['/scan_front', '/odom']))
    assert '/scan (sensor_msgs/msg/LaserScan)' in str(info.value)


def test_wrong_type_is_refused(mcap_bag: Path) -> None:
    with bags.BagReader(mcap_bag) as bag, pytest.raises(BagError, match='wrong message type'):
        bag.require({'/odom': bags.SCAN_TYPE})


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(BagError, match='does not exist'):
        bags.BagReader(tmp_path / 'nothing').open()


def test_directory_without_metadata(tmp_path: Path) -> None:
    with pytest.raises(BagError, match='cannot open'):
        bags.BagReader(tmp_path).open()


def test_random_bytes_mcap(tmp_path: Path) -> None:
    path = tmp_path / 'junk.mcap'
    path.write_bytes(os.urandom(4096))
    with pytest.raises(BagError, match='cannot open'):
        bags.BagReader(path).open()


def test_random_bytes_ros1(tmp_path: Path) -> None:
    path = tmp_path / 'junk.bag'
    path.write_bytes(os.urandom(4096))
    with pytest.raises(BagError):
        list(bags.read_messages(path, ['/scan']))


@pytest.mark.parametrize('keep', [0.1, 0.5, 0.99])
def test_truncated_mcap(mcap_bag: Path, tmp_path: Path, keep: float) -> None:
    (mcap_file,) = mcap_bag.glob('*.mcap')
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: int(keep * len(data))])
    with pytest.raises(BagError, match='corrupt|truncated|cannot open'):
        list(bags.read_messages(mcap_bag, ['/scan', '/odom']))


@settings(max_examples=15, deadline=None)
@given(offset=st.floats(0.05, 0.9), seed=st.integers(0, 2**32 - 1))
def test_damaged_chunk_never_passes_silently(
    tmp_path_factory: pytest.TempPathFactory, offset: float, seed: int
) -> None:
    # random bytes over part of the file: either an error, or every message read intact
    src = _write_mcap(tmp_path_factory.mktemp('src') / 'bag')
    dst = tmp_path_factory.mktemp('dst') / 'bag'
    shutil.copytree(src, dst)
    (mcap_file,) = dst.glob('*.mcap')
    data = bytearray(mcap_file.read_bytes())
    start = int(offset * len(data))
    data[start : start + 256] = np.random.default_rng(seed).bytes(256)
    mcap_file.write_bytes(bytes(data))
    try:
        msgs = list(bags.read_messages(dst, ['/scan', '/odom']))
    except BagError:
        return
    assert len(msgs) == 2 * N


def test_writer_refuses_existing_path(mcap_bag: Path) -> None:
    with pytest.raises(BagError, match='exists'):
        bags.BagWriter(mcap_bag, {'/odom': bags.ODOM_TYPE}).open()


def test_writer_refuses_unknown_topic_and_type(tmp_path: Path) -> None:
    with pytest.raises(BagError, match='unknown message type'):
        bags.BagWriter(tmp_path / 'a', {'/x': 'no_msgs/msg/Nothing'}).open()
    with bags.BagWriter(tmp_path / 'b', {'/odom': bags.ODOM_TYPE}) as w:
        with pytest.raises(BagError, match='no topic'):
            w.write('/scan', 0, _scan(0))
        w.write('/odom', 0, _odom(0))
        assert w.counts == {'/odom': 1}


def test_write_raw_cdr_bytes(tmp_path: Path) -> None:
    store = bags.jazzy_typestore()
    raw = store.serialize_cdr(bags.twist(0.3, -0.2), bags.TWIST_TYPE)
    with bags.BagWriter(tmp_path / 'c', {'/cmd_vel': bags.TWIST_TYPE}) as w:
        w.write_raw('/cmd_vel', 7, raw)
    (msg,) = list(bags.read_messages(tmp_path / 'c', ['/cmd_vel']))
    assert msg.log_time_ns == 7
    assert (msg.msg.linear.x, msg.msg.angular.z) == pytest.approx((0.3, -0.2))


@given(theta=st.floats(-math.pi + 1e-6, math.pi))
def test_odometry_yaw_round_trip(theta: float) -> None:
    msg = bags.odometry(0, [1.0, 2.0, theta])
    assert bags.odometry_pose(msg)[2] == pytest.approx(theta, abs=1e-9)


def test_message_builders() -> None:
    scan = bags.laser_scan(
        1_500_000_000,
        'laser_front',
        angle_min=-2.0,
        angle_increment=0.5,
        ranges=[1, 2, 3, 4, 5, 6, 7, 8, 9],
        range_min=0.02,
        range_max=5.6,
        scan_time=0.1,
    )
    assert scan.angle_max == pytest.approx(2.0)
    assert scan.time_increment == pytest.approx(0.1 / 9)
    assert (scan.header.stamp.sec, scan.header.stamp.nanosec) == (1, 500_000_000)
    ts = bags.twist_stamped(3, 0.5, 0.1, 'base_link')
    assert ts.twist.linear.x == 0.5
    ps = bags.pose_stamped(0, [1.0, 2.0, math.pi / 2])
    assert ps.pose.orientation.z == pytest.approx(math.sqrt(0.5))
    assert bags.ns_to_time(-1) == (-1, 999_999_999)
    assert bags.seconds_to_ns(1.25) == 1_250_000_000


def test_recorder_node_writes_what_it_hears(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # headless: a private Context on a domain of our own, loopback discovery only
    monkeypatch.setenv('ROS_DOMAIN_ID', str(101 + os.getpid() % 100))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rclpy = pytest.importorskip('rclpy')
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings('ignore', message=r"module 'sre_", category=DeprecationWarning)
        import rosidl_generator_py  # noqa: F401
        import rosidl_generator_py.generate_py_impl  # noqa: F401
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan

    from frontier_tree_explorer.tools.bag_record import Recorder

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        topics = {'scan_front': bags.SCAN_TYPE, 'odom': bags.ODOM_TYPE}
        rec = Recorder(context, tmp_path / 'rec', topics, scan_topics=['scan_front'])
        talker = rclpy.create_node('talker', context=context)
        scan_pub = talker.create_publisher(LaserScan, 'scan_front', qos_profile_sensor_data)
        odom_pub = talker.create_publisher(Odometry, 'odom', 50)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(rec.node)
        ex.add_node(talker)
        sent = 0
        for _ in range(400):  # at most ~20 s; ends as soon as 5 of each have arrived
            if min(rec.counts.values()) >= 5:
                break
            scan = LaserScan()
            scan.header.frame_id = 'laser_front'
            scan.header.stamp.sec = 100 + sent
            scan.angle_min, scan.angle_increment, scan.range_max = -1.0, 0.5, 8.0
            scan.ranges = [1.0, 2.0, 3.0, 4.0, 5.0]
            odom = Odometry()
            odom.pose.pose.position.x = float(sent)
            odom.pose.pose.orientation.w = 1.0
            scan_pub.publish(scan)
            odom_pub.publish(odom)
            sent += 1
            ex.spin_once(timeout_sec=0.05)
        ex.shutdown(timeout_sec=0.5)
        talker.destroy_node()
        rec.close()
    finally:
        rclpy.try_shutdown(context=context)
    assert min(rec.counts.values()) >= 5
    with bags.BagReader(tmp_path / 'rec') as bag:
        assert bag.topics == {'/scan_front': bags.SCAN_TYPE, '/odom': bags.ODOM_TYPE}
        msgs = list(bag.messages(['/scan_front', '/odom']))
    scans = [m.msg for m in msgs if m.topic == '/scan_front']
    assert len(scans) == rec.counts['/scan_front']
    assert list(scans[0].ranges) == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert scans[0].header.frame_id == 'laser_front'
    xs = [bags.odometry_pose(m.msg)[0] for m in msgs if m.topic == '/odom']
    assert xs == sorted(xs) and xs[-1] >= 4.0
