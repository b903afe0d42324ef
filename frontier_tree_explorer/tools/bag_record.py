"""``frontier-tree-record --out DIR``: record the scans, odometry and commands to a rosbag2 (mcap).

An rclpy node that subscribes to the scan topics (sensor-data QoS), the odometry and the velocity
commands, and writes each message's CDR bytes (as received with ``raw=True``, or serialised with
``rclpy.serialization.serialize_message``) into an mcap bag through ``rosbags``, with the message
definitions of the ROS 2 Jazzy type store. The log time of each message is the node's clock when it
arrives (``use_sim_time`` follows ``/clock``). Recording stops cleanly, and the bag is finished, on
Ctrl-C, on SIGTERM, and after ``--duration`` seconds. ROS arguments (remappings,
``--ros-args -p use_sim_time:=true``) pass through to rclpy.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from frontier_tree_explorer.core.errors import BagError
from frontier_tree_explorer.tools import bags

DEFAULT_SCAN_TOPICS = ('scan_front', 'scan_rear')


def _message_class(msgtype: str) -> Any:
    """Return the rclpy message class of ``'pkg/msg/Name'`` (``BagError`` if unknown)."""
    import importlib

    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        msg = f"message type must look like 'pkg/msg/Name', got {msgtype!r}"
        raise BagError(msg)
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError) as exc:
        msg = f'unknown message type {msgtype!r}: {exc}'
        raise BagError(msg) from exc


class Recorder:
    """An rclpy node writing the subscribed topics to an open ``bags.BagWriter``."""

    def __init__(
        self,
        context: Any,
        out: Path,
        topics: dict[str, str],
        *,
        node_name: str = 'frontier_tree_recorder',
        scan_topics: Sequence[str] = (),
    ) -> None:
        """Subscribe to ``topics`` ``{name: 'pkg/msg/Type'}``; scan topics get sensor-data QoS."""
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, qos_profile_sensor_data

        self.node = Node(node_name, context=context)
        resolved = {self.node.resolve_topic_name(t): m for t, m in topics.items()}
        classes = [_message_class(m) for m in resolved.values()]  # fail before creating the bag
        self.writer = bags.BagWriter(out, resolved).open()
        self.counts: dict[str, int] = dict.fromkeys(resolved, 0)
        scans = {self.node.resolve_topic_name(t) for t in scan_topics}
        self._subs = []
        for topic, name, cls in zip(resolved, topics, classes, strict=True):
            qos = qos_profile_sensor_data if topic in scans else QoSProfile(depth=50)
            self._subs.append(
                self.node.create_subscription(
                    cls,
                    name,
                    self._callback(topic),
                    qos,
                    raw=True,
                )
            )

    def _callback(self, topic: str) -> Any:
        from rclpy.serialization import serialize_message

        def write(msg: Any) -> None:
            data = (
                msg if isinstance(msg, bytes | bytearray | memoryview) else serialize_message(msg)
            )
            self.writer.write_raw(topic, self.node.get_clock().now().nanoseconds, data)
            self.counts[topic] += 1

        return write

    def close(self) -> None:
        """Finish the bag and destroy the node."""
        try:
            self.writer.close()
        finally:
            self.node.destroy_node()


def record(
    out: Path,
    topics: dict[str, str],
    *,
    scan_topics: Sequence[str] = (),
    duration: float | None = None,
    ros_args: Sequence[str] | None = None,
    context: Any = None,
    should_stop: Any = None,
) -> dict[str, int]:
    """Record until Ctrl-C, SIGTERM, ``duration`` [s] or ``should_stop()``; return the counts."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    own_context = context is None
    if own_context:
        context = rclpy.Context()
        rclpy.init(args=list(ros_args or []), context=context)
    stop = {'flag': False}

    def on_term(signum: int, frame: Any) -> None:
        stop['flag'] = True

    previous = None
    if own_context:
        previous = signal.signal(signal.SIGTERM, on_term)
    recorder = None
    try:
        recorder = Recorder(context, out, topics, scan_topics=scan_topics)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder.node)
        t_end = None if duration is None else time.monotonic() + duration
        try:
            while not stop['flag'] and context.ok():
                if t_end is not None and time.monotonic() >= t_end:
                    break
                if should_stop is not None and should_stop():
                    break
                executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            executor.shutdown(timeout_sec=0.5)
        return dict(recorder.counts)
    finally:
        if recorder is not None:
            recorder.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if own_context:
            rclpy.try_shutdown(context=context)


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser (unknown arguments go to rclpy)."""
    p = argparse.ArgumentParser(
        prog='frontier-tree-record',
        description='Record scans, odometry and velocity commands to a rosbag2 (mcap).',
    )
    p.add_argument('--out', type=Path, required=True, help='output bag directory (must not exist)')
    p.add_argument(
        '--scan-topics',
        nargs='+',
        default=list(DEFAULT_SCAN_TOPICS),
        metavar='TOPIC',
        help='LaserScan topics (default: scan_front scan_rear)',
    )
    p.add_argument('--odom-topic', default='odom')
    p.add_argument('--cmd-vel-topic', default='cmd_vel', help="'' to not record commands")
    p.add_argument('--cmd-vel-type', choices=('twist', 'twist_stamped'), default='twist')
    p.add_argument(
        '--extra',
        nargs=2,
        action='append',
        default=[],
        metavar=('TOPIC', 'TYPE'),
        help='another topic to record, e.g. --extra ground_truth nav_msgs/msg/Odometry',
    )
    p.add_argument('--duration', type=float, default=None, help='stop after this many seconds')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Record; return the exit status (0 ok, 1 bad arguments or bag)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if '--ros-args' in argv:
        k = argv.index('--ros-args')
        argv, ros_args = argv[:k], argv[k:]
    args = build_parser().parse_args(argv)
    if args.duration is not None and not args.duration > 0.0:
        print(
            f'frontier-tree-record: error: --duration must be > 0, got {args.duration}',
            file=sys.stderr,
        )
        return 1
    topics = dict.fromkeys(args.scan_topics, bags.SCAN_TYPE)
    topics[args.odom_topic] = bags.ODOM_TYPE
    if args.cmd_vel_topic:
        cmd_type = bags.TWIST_TYPE if args.cmd_vel_type == 'twist' else bags.TWIST_STAMPED_TYPE
        topics[args.cmd_vel_topic] = cmd_type
    for topic, msgtype in args.extra:
        topics[topic] = msgtype
    try:
        counts = record(
            args.out,
            topics,
            scan_topics=args.scan_topics,
            duration=args.duration,
            ros_args=['frontier-tree-record', *ros_args],
        )
    except (BagError, ValueError, ModuleNotFoundError, AttributeError) as exc:
        print(f'frontier-tree-record: error: {exc}', file=sys.stderr)
        return 1
    total = sum(counts.values())
    text = ', '.join(f'{t}: {n}' for t, n in counts.items())
    print(f'recorded {total} messages to {args.out} ({text})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
