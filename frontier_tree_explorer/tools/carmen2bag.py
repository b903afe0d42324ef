"""``frontier-tree-carmen2bag LOG OUT``: a CARMEN log to a rosbag2 (mcap) for replaying.

Topics written (ROS 2 Jazzy types, stamps = the log's timestamps):

- ``/scan`` (``sensor_msgs/LaserScan``, frame ``laser``) from ``FLASER`` / ``ROBOTLASER1`` lines,
  and ``/scan_rear`` (frame ``laser_rear``) from ``RLASER`` lines when the log has them; a reading
  at or above the laser's maximum range ("no return") is written as ``+inf`` (REP 117);
- ``/odom`` (``nav_msgs/Odometry``, ``odom`` -> ``base_link``): by default the robot pose logged
  on each laser line (``--odom-source laser``, one per scan, at the scan's time), or the ``ODOM``
  lines (``--odom-source odom``; lines with a zero or backwards timestamp are dropped);
- ``/reference_pose`` (``geometry_msgs/PoseStamped``, frame ``map``): the laser pose of each scan,
  for logs whose laser poses are corrected (a ``*corrected*`` file name, or ``--reference``).

The laser's mounting pose on the robot (the median of ``laser_pose`` relative to ``odom_pose``) is
printed, for ``frontier-tree-replay --mount``. A malformed log exits with status 1 and a message
that names the line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from frontier_tree_explorer.core.errors import BagError
from frontier_tree_explorer.core.geometry import relative, wrap_angle
from frontier_tree_explorer.tools import bags
from frontier_tree_explorer.tools.carmen import LaserRecord, read_carmen

SCAN_TOPIC = '/scan'
REAR_SCAN_TOPIC = '/scan_rear'
ODOM_TOPIC = '/odom'
REFERENCE_TOPIC = '/reference_pose'
DEFAULT_RANGE_MIN = 0.02  # [m] readings at or below this are not points


def _mount(records: Sequence[LaserRecord]) -> list[float]:
    """Return the median laser pose on the robot ``[x, y, theta]`` over ``records``."""
    rel = np.array([relative(r.odom_pose, r.laser_pose) for r in records])
    theta = math.atan2(float(np.median(np.sin(rel[:, 2]))), float(np.median(np.cos(rel[:, 2]))))
    return [float(np.median(rel[:, 0])), float(np.median(rel[:, 1])), float(wrap_angle(theta))]


def _scan_msg(rec: LaserRecord, frame_id: str, range_min: float) -> Any:
    r = np.asarray(rec.ranges, dtype=float)
    r = np.where(np.isfinite(r) & (r >= rec.max_range), np.inf, r)
    return bags.laser_scan(
        bags.seconds_to_ns(rec.timestamp),
        frame_id,
        angle_min=rec.angle_min,
        angle_increment=rec.angle_increment,
        ranges=r,
        range_min=range_min,
        range_max=rec.max_range,
    )


def convert(
    log_path: str | Path,
    out: str | Path,
    *,
    max_scans: int | None = None,
    every: int = 1,
    odom_source: str = 'laser',
    reference: bool | None = None,
    range_min: float = DEFAULT_RANGE_MIN,
) -> dict[str, Any]:
    """Convert the CARMEN log at ``log_path`` to the rosbag2 directory ``out``; return a summary.

    ``every`` keeps every k-th laser line, ``max_scans`` stops after that many kept scans (front
    and rear counted together). ``reference`` None means: on when the file name says corrected.
    Raises ``BagError`` on a malformed log, a log without laser lines, or an existing ``out``.
    """
    if every < 1:
        msg = f'--every must be >= 1, got {every}'
        raise BagError(msg)
    if max_scans is not None and max_scans < 1:
        msg = f'--max-scans must be >= 1, got {max_scans}'
        raise BagError(msg)
    if odom_source not in ('laser', 'odom'):
        msg = f"--odom-source must be 'laser' or 'odom', got {odom_source!r}"
        raise BagError(msg)
    log_path = Path(log_path)
    log = read_carmen(log_path)
    lasers = log.lasers[::every]
    if max_scans is not None:
        lasers = lasers[:max_scans]
    if not lasers:
        msg = f'{log_path}: no FLASER, RLASER or ROBOTLASER1 line to convert'
        raise BagError(msg)
    if reference is None:
        reference = 'corrected' in log_path.name.lower()
    t_first, t_last = lasers[0].timestamp, lasers[-1].timestamp
    if odom_source == 'odom':
        odom = [o for o in log.odometry if o.timestamp > 0.0]
        kept = []
        for o in odom:  # keep a strictly increasing sequence
            if not kept or o.timestamp > kept[-1].timestamp:
                kept.append(o)
        odom = [o for o in kept if t_first - 1.0 <= o.timestamp <= t_last + 1.0]
        if not odom:
            msg = f'{log_path}: --odom-source odom, but no usable ODOM line near the scans'
            raise BagError(msg)
    rear = [r for r in lasers if r.kind == 'RLASER']
    front = [r for r in lasers if r.kind != 'RLASER']
    topics = {ODOM_TOPIC: bags.ODOM_TYPE}
    if front:
        topics[SCAN_TOPIC] = bags.SCAN_TYPE
    if rear:
        topics[REAR_SCAN_TOPIC] = bags.SCAN_TYPE
    if reference:
        topics[REFERENCE_TOPIC] = bags.POSE_STAMPED_TYPE
    # messages in time order: (stamp [ns], order, topic, msg)
    items: list[tuple[int, int, str, Any]] = []
    odom_stamps: set[int] = set()
    for rec in lasers:
        t = bags.seconds_to_ns(rec.timestamp)
        rear_line = rec.kind == 'RLASER'
        topic, frame = (REAR_SCAN_TOPIC, 'laser_rear') if rear_line else (SCAN_TOPIC, 'laser')
        if odom_source == 'laser' and t not in odom_stamps:
            odom_stamps.add(t)
            items.append((t, 0, ODOM_TOPIC, bags.odometry(t, rec.odom_pose)))
        items.append((t, 1, topic, _scan_msg(rec, frame, range_min)))
        if reference and not rear_line:
            items.append((t, 2, REFERENCE_TOPIC, bags.pose_stamped(t, rec.laser_pose, 'map')))
    if odom_source == 'odom':
        for o in odom:
            t = bags.seconds_to_ns(o.timestamp)
            items.append((t, 0, ODOM_TOPIC, bags.odometry(t, o.pose, linear=o.tv, angular=o.rv)))
    items.sort(key=lambda it: (it[0], it[1]))
    with bags.BagWriter(out, topics) as writer:
        for t, _, topic, msg in items:
            writer.write(topic, t, msg)
        counts = dict(writer.counts)
    summary: dict[str, Any] = {
        'log': str(log_path),
        'bag': str(out),
        'messages': counts,
        'duration_s': t_last - t_first,
        'beams': int(len(lasers[0].ranges)),
        'max_range_m': float(lasers[0].max_range),
        'odom_source': odom_source,
        'reference_pose': bool(reference),
    }
    if front:
        summary['front_mount'] = _mount(front)
    if rear:
        summary['rear_mount'] = _mount(rear)
    return summary


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(
        prog='frontier-tree-carmen2bag',
        description='Convert a CARMEN log (FLASER, RLASER, ROBOTLASER1, ODOM) to rosbag2 mcap.',
    )
    p.add_argument('log', type=Path, help='CARMEN log (.log, .clf, optionally gzipped)')
    p.add_argument('out', type=Path, help='output rosbag2 directory (must not exist)')
    p.add_argument('--max-scans', type=int, default=None, help='stop after N scans')
    p.add_argument('--every', type=int, default=1, help='keep every K-th laser line')
    p.add_argument(
        '--odom-source',
        choices=('laser', 'odom'),
        default='laser',
        help="odometry from the laser lines' robot pose (default) or from the ODOM lines",
    )
    ref = p.add_mutually_exclusive_group()
    ref.add_argument(
        '--reference',
        dest='reference',
        action='store_true',
        default=None,
        help='write /reference_pose from the laser poses (default: when the name says corrected)',
    )
    ref.add_argument('--no-reference', dest='reference', action='store_false')
    p.add_argument('--range-min', type=float, default=DEFAULT_RANGE_MIN, help='[m]')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the converter; return the exit status (0 ok, 1 bad input)."""
    args = build_parser().parse_args(argv)
    try:
        summary = convert(
            args.log,
            args.out,
            max_scans=args.max_scans,
            every=args.every,
            odom_source=args.odom_source,
            reference=args.reference,
            range_min=args.range_min,
        )
    except BagError as exc:
        print(f'frontier-tree-carmen2bag: error: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(summary))
    if 'front_mount' in summary:
        x, y, th = summary['front_mount']
        print(
            f'replay with: frontier-tree-replay {args.out} --scan-topics {SCAN_TOPIC} '
            f'--odom-topic {ODOM_TOPIC} --mount {x:.3f} {y:.3f} {th:.4f}',
            file=sys.stderr,
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
