"""``frontier-tree-replay BAG --out DIR``: a recorded run through the explorer, passively.

The robot's recorded path is taken as given (passive mode): odometry goes into a
``PoseInterpolator``; each scan (or each front scan with the rear scan nearest in time, within
``--pair-window``) becomes one frame, merged into a robot-frame cloud by ``merge_scans`` at the
front scan's stamp. A node is registered (``Explorer.step(Observation(..., passive=True))``) at
the first frame, when the robot has moved ``--node-spacing`` from every visited node, and when it
comes within ``--arrival-radius`` of a predicted frontier node; the explorer matches the arrival
to its nodes, closes loops and merges maps as it would on the robot, and says which target it
would have chosen.

Written to ``DIR``: ``map.pgm`` + ``map.yaml`` (map_server, the merged map in the root node's
frame), ``tree.json`` (nodes with parent, children, visited/explored and pose; predicted and
actual edges), ``trajectory.tum`` (one line per frame: ``t x y z qx qy qz qw``, the pose
corrected by the explorer's ``map_to_odom`` at that time, in the map frame), ``decisions.jsonl``
(one JSON object per step), ``summary.json`` and ``run.png`` (the map with the tree and path).
A bad bag, missing topics or bad parameters exit with status 1 and a message.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.errors import BagError, FrontierTreeError, ScanError
from frontier_tree_explorer.core.explorer import Decision, Explorer, Observation
from frontier_tree_explorer.core.geometry import compose, inverse
from frontier_tree_explorer.core.scan import PoseInterpolator, ScanData, merge_scans
from frontier_tree_explorer.tools import bags
from frontier_tree_explorer.tools.interrupts import Terminated, stop_on_sigterm, stop_report

DEFAULT_NODE_SPACING = 2.0  # [m]
DEFAULT_ARRIVAL_RADIUS = 0.5  # [m]
DEFAULT_PAIR_WINDOW = 0.1  # [s]
PREFERRED_SCAN_TOPICS = (('/scan_front', '/scan_rear'), ('scan_front', 'scan_rear'))


# --------------------------------------------------------------------------- frames


class FrameAssembler:
    """Pairs scans of one or two topics into frames, once odometry covers their stamps.

    ``add_scan`` / ``add_odom`` feed messages in log order; ``ready()`` yields the frames
    (lists of ``ScanData``, the primary topic's scan first) whose partner is decided and whose
    stamps the odometry has passed; ``flush()`` yields the rest at the end of the bag.
    """

    def __init__(self, topics: Sequence[str], pair_window: float) -> None:
        """Frames keyed on ``topics[0]``; a ``topics[1]`` scan within ``pair_window`` [s] joins."""
        self.topics = list(topics)
        self.pair_window = float(pair_window)
        self.odometry = PoseInterpolator()
        self._primary: collections.deque[ScanData] = collections.deque()
        self._secondary: collections.deque[ScanData] = collections.deque()
        self.unpaired = 0  # primary scans that found no partner
        self.dropped_odometry = 0  # odometry messages older than the newest (out of order)

    def add_odom(self, t: float, pose: NDArray[np.float64]) -> None:
        """Add an odometry pose at ``t`` [s] (older than the newest: dropped and counted)."""
        if len(self.odometry) and t < self.odometry.stamps[-1]:
            self.dropped_odometry += 1
            return
        self.odometry.append(t, pose)

    def add_scan(self, topic: str, scan: ScanData) -> None:
        """Add a scan of ``topic``."""
        if topic == self.topics[0]:
            self._primary.append(scan)
        else:
            self._secondary.append(scan)

    def _odom_covers(self, t: float) -> bool:
        return len(self.odometry) > 0 and self.odometry.stamps[-1] >= t

    def _partner(self, scan: ScanData, final: bool) -> tuple[bool, ScanData | None]:
        """Return (decided, partner) for a primary ``scan``."""
        window = self.pair_window
        while self._secondary and self._secondary[0].stamp < scan.stamp - window:
            self._secondary.popleft()
        newest = self._secondary[-1].stamp if self._secondary else -math.inf
        if not final and newest < scan.stamp + window and newest <= scan.stamp:
            return False, None  # a closer partner may still come
        best = None
        for s in self._secondary:
            if abs(s.stamp - scan.stamp) <= window and (
                best is None or abs(s.stamp - scan.stamp) < abs(best.stamp - scan.stamp)
            ):
                best = s
        return True, best

    def _frames(self, final: bool) -> Iterator[list[ScanData]]:
        while self._primary:
            scan = self._primary[0]
            if len(self.topics) == 1:
                partner, decided = None, True
            else:
                decided, partner = self._partner(scan, final)
            if not decided:
                return
            frame = [scan] if partner is None else [scan, partner]
            if not final and not self._odom_covers(max(s.stamp for s in frame)):
                return
            self._primary.popleft()
            if len(self.topics) > 1 and partner is None:
                self.unpaired += 1
            yield frame

    def ready(self) -> Iterator[list[ScanData]]:
        """Yield the frames that can be built now."""
        yield from self._frames(final=False)

    def flush(self) -> Iterator[list[ScanData]]:
        """Yield every remaining frame (end of the bag)."""
        yield from self._frames(final=True)


# --------------------------------------------------------------------------- outputs


def _quaternion(theta: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta)


def tum_line(t: float, pose: NDArray[np.float64]) -> str:
    """Return one TUM trajectory line ``t x y z qx qy qz qw`` for a ``(3,)`` pose."""
    qx, qy, qz, qw = _quaternion(float(pose[2]))
    return f'{t:.9f} {pose[0]:.6f} {pose[1]:.6f} 0.0 {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}\n'


def _floats(a: Any) -> Any:
    return None if a is None else np.asarray(a, dtype=float).round(9).tolist()


def decision_record(step: int, stamp: float, decision: Decision) -> dict[str, Any]:
    """Return the JSON-ready record of one decision step."""
    lc = decision.loop_closure
    return {
        'step': step,
        'stamp': stamp,
        'current_node': decision.current_node,
        'target_node': decision.target_node,
        'reason': decision.reason,
        'complete': bool(decision.complete),
        'new_nodes': [int(n) for n in decision.new_nodes],
        'path_length_m': float(decision.path_length_m),
        'goal_pose_odom': _floats(decision.goal_pose),
        'loop_closure': None
        if lc is None
        else {
            'kind': lc.kind,
            'node': int(lc.node),
            'current': int(lc.current),
            'matching_ratio': float(lc.matching_ratio),
            'z': _floats(lc.z),
        },
        'decision_time_ms': float(decision.decision_time_ms),
    }


def tree_record(explorer: Explorer) -> dict[str, Any]:
    """Return the frontier tree as JSON-ready data (poses in the root node's frame)."""
    tree = explorer.tree
    poses = explorer.node_poses()
    nodes = []
    for nid, node in sorted(tree.nodes.items()):
        nodes.append(
            {
                'id': int(nid),
                'parent': node.parent,
                'children': [int(c) for c in node.children],
                'map_id': node.map_id,
                'visited': bool(node.visited),
                'explored': bool(node.explored),
                'explored_reason': node.explored_reason,
                'pose': _floats(poses.get(nid)),
            }
        )
    predicted = [
        {
            'a': int(a),
            'b': int(b),
            'distance_m': float(e.distance_m),
            'transform': _floats(e.transform),
        }
        for (a, b), e in sorted(tree.predicted.items())
    ]
    actual = [
        {
            'a': int(a),
            'b': int(b),
            'distance_m': float(e.distance_m),
            'transform': _floats(e.transform),
            'covariance': _floats(e.covariance),
        }
        for (a, b), e in sorted(tree.actual.items())
    ]
    return {
        'root': tree.root,
        'frame': 'root node (map)',
        'nodes': nodes,
        'edges': {'predicted': predicted, 'actual': actual},
    }


# --------------------------------------------------------------------------- progress


class _Progress:
    """A tqdm bar when tqdm is installed, else a stderr line at most once a second."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total = max(total, 1)
        self.count = 0
        self.enabled = enabled
        self._bar: Any = None
        self._last = 0.0
        self.postfix = ''
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=total, unit='msg', file=sys.stderr, dynamic_ncols=True)

    def update(self, n: int = 1, postfix: str = '') -> None:
        self.count += n
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n)
            if postfix and postfix != self.postfix:
                self._bar.set_postfix_str(postfix, refresh=False)
            self.postfix = postfix
            return
        now = time.monotonic()
        if now - self._last >= 1.0 or self.count >= self.total:
            self._last = now
            pct = 100.0 * self.count / self.total
            sys.stderr.write(f'\rreplay: {self.count}/{self.total} ({pct:5.1f}%) {postfix}')
            sys.stderr.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self.enabled:
            sys.stderr.write('\n')


# --------------------------------------------------------------------------- replay


def choose_topics(
    bag: bags.BagReader, scan_topics: Sequence[str] | None, odom_topic: str | None
) -> tuple[list[str], str]:
    """Return the scan topics and the odometry topic to use (given, or found in the bag)."""
    scans = bag.topics_of_type(bags.SCAN_TYPE)
    if scan_topics:
        if len(scan_topics) > 2:
            msg = f'--scan-topics takes one or two topics, got {len(scan_topics)}'
            raise BagError(msg)
        chosen = list(scan_topics)
    else:
        chosen = []
        for pair in PREFERRED_SCAN_TOPICS:
            if all(t in scans for t in pair):
                chosen = list(pair)
                break
        if not chosen:
            if len(scans) == 1:
                chosen = scans
            elif not scans:
                msg = f'bag {bag.path} has no sensor_msgs/LaserScan topic (has {bag.topics})'
                raise BagError(msg)
            else:
                msg = (
                    f'bag {bag.path} has several LaserScan topics {scans}: pick with --scan-topics'
                )
                raise BagError(msg)
    if odom_topic is None:
        odoms = bag.topics_of_type(bags.ODOM_TYPE)
        if '/odom' in odoms:
            odom_topic = '/odom'
        elif len(odoms) == 1:
            odom_topic = odoms[0]
        elif not odoms:
            msg = f'bag {bag.path} has no nav_msgs/Odometry topic (has {bag.topics})'
            raise BagError(msg)
        else:
            msg = f'bag {bag.path} has several Odometry topics {odoms}: pick with --odom-topic'
            raise BagError(msg)
    bag.require({**dict.fromkeys(chosen, bags.SCAN_TYPE), odom_topic: bags.ODOM_TYPE})
    return chosen, odom_topic


def replay(
    bag_path: str | Path,
    out_dir: str | Path,
    *,
    config: ExplorerConfig | None = None,
    scan_topics: Sequence[str] | None = None,
    odom_topic: str | None = None,
    mounts: Sequence[Sequence[float]] | None = None,
    rate: float | None = None,
    node_spacing: float = DEFAULT_NODE_SPACING,
    arrival_radius: float = DEFAULT_ARRIVAL_RADIUS,
    pair_window: float = DEFAULT_PAIR_WINDOW,
    progress: bool = False,
    plot: bool = True,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, Any]:
    """Replay the bag at ``bag_path`` into ``out_dir``; return the summary (also written).

    ``mounts`` are the scanners' ``[x, y, theta]`` on the robot, one per scan topic (default:
    ``scan.front_mount`` and ``scan.rear_mount`` of ``config``). ``rate`` plays at that multiple
    of the bag's time (None: as fast as possible). Raises ``BagError`` on a bad bag or topics.
    """
    cfg = config or ExplorerConfig()
    if node_spacing <= 0.0 or arrival_radius < 0.0 or pair_window < 0.0:
        msg = (
            f'need node_spacing > 0, arrival_radius >= 0, pair_window >= 0 [m, m, s], got '
            f'{node_spacing}, {arrival_radius}, {pair_window}'
        )
        raise BagError(msg)
    if rate is not None and not rate > 0.0:
        msg = f'--rate must be > 0, got {rate}'
        raise BagError(msg)
    out = Path(out_dir)
    t_wall0 = time.perf_counter()
    with bags.BagReader(bag_path) as bag:
        topics, odom_topic = choose_topics(bag, scan_topics, odom_topic)
        if mounts is None:
            mounts = [cfg.scan.front_mount, cfg.scan.rear_mount][: len(topics)]
        if len(mounts) != len(topics):
            msg = f'{len(topics)} scan topic(s) {topics} but {len(mounts)} mount(s) given'
            raise BagError(msg)
        mount_arr = [np.asarray(m, dtype=float).reshape(3) for m in mounts]
        total = bag.message_count([*topics, odom_topic])
        if bag.message_count(topics) == 0:
            msg = f'bag {bag.path} has no message on {", ".join(topics)}'
            raise BagError(msg)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f'cannot create output directory {out}: {exc}'
            raise BagError(msg) from exc
        explorer = Explorer(cfg)
        with explorer:  # its processes stop however the replay ends
            frames = FrameAssembler(topics, pair_window)
            counters = collections.Counter()
            bar = _Progress(total, progress)
            play0: tuple[float, float] | None = None  # (bag time, wall time) at the start
            with (
                (out / 'trajectory.tum').open('w') as traj,
                (out / 'decisions.jsonl').open('w') as dec,
            ):
                state = _ReplayState(
                    explorer, mount_arr, cfg, node_spacing, arrival_radius, traj, dec
                )
                try:
                    for item in bag.messages([*topics, odom_topic]):
                        if rate is not None:
                            t_bag = 1e-9 * item.log_time_ns
                            if play0 is None:
                                play0 = (t_bag, time.monotonic())
                            wait = (t_bag - play0[0]) / rate - (time.monotonic() - play0[1])
                            if wait > 0.0:
                                sleep(wait)
                        if item.topic == odom_topic:
                            t = bags.stamp_seconds(item.msg) or 1e-9 * item.log_time_ns
                            frames.add_odom(t, bags.odometry_pose(item.msg))
                            counters['odometry'] += 1
                        else:
                            stamp = bags.stamp_seconds(item.msg) or 1e-9 * item.log_time_ns
                            frames.add_scan(item.topic, ScanData.from_message(item.msg, stamp))
                            counters['scans'] += 1
                        for frame in frames.ready():
                            state.frame(frame, frames.odometry)
                        bar.update(1, f'nodes {len(explorer.tree.nodes)} steps {state.steps}')
                    for frame in frames.flush():
                        state.frame(frame, frames.odometry)
                finally:
                    bar.close()
            if state.steps == 0:
                msg = (
                    f'bag {bag_path}: no frame could be used (no odometry on {odom_topic}, or no '
                    f'valid reading in any scan): {state.skipped} frames skipped'
                )
                raise BagError(msg)
            explorer.finish_map()
    grid = explorer.global_map()
    grid.save_map_server(out / 'map')
    (out / 'tree.json').write_text(json.dumps(tree_record(explorer), indent=1) + '\n')
    if plot:
        from frontier_tree_explorer.tools.plots import render_run

        path = np.array(state.path_xy) if state.path_xy else None
        render_run(
            out / 'run.png',
            grid,
            explorer.tree,
            explorer.node_poses(),
            path,
            title=f'replay of {Path(bag_path).name}',
        )
    stats = explorer.stats()
    summary = {
        'bag': str(bag_path),
        'scan_topics': topics,
        'odom_topic': odom_topic,
        'mounts': [m.tolist() for m in mount_arr],
        'scans': counters['scans'],
        'odometry_messages': counters['odometry'],
        'frames': state.frames,
        'frames_skipped': state.skipped,
        'unpaired_scans': frames.unpaired,
        'out_of_order_odometry': frames.dropped_odometry,
        'steps': state.steps,
        'keyframes': int(stats.get('keyframes', 0)),
        'nodes': int(stats.get('nodes', len(explorer.tree.nodes))),
        'active_nodes': int(stats.get('active_nodes', 0)),
        'accidental_loop_closings': int(stats.get('accidental_loop_closings', 0)),
        'induced_loop_closings': int(stats.get('induced_loop_closings', 0)),
        'local_maps': int(stats.get('local_maps', 0)),
        'trajectory_length_m': state.distance,
        'bag_duration_s': state.duration,
        'node_spacing_m': node_spacing,
        'arrival_radius_m': arrival_radius,
        'map_size_m': [grid.shape[1] * grid.resolution, grid.shape[0] * grid.resolution],
        'wall_time_s': time.perf_counter() - t_wall0,
    }
    (out / 'summary.json').write_text(json.dumps(summary, indent=1) + '\n')
    return summary


class _ReplayState:
    """The per-frame loop: decide whether to step, step, write the trajectory and decisions."""

    def __init__(
        self,
        explorer: Explorer,
        mounts: list[NDArray[np.float64]],
        cfg: ExplorerConfig,
        node_spacing: float,
        arrival_radius: float,
        traj: TextIO,
        dec: TextIO,
    ) -> None:
        self.explorer = explorer
        self.mounts = mounts
        self.cfg = cfg
        self.node_spacing = node_spacing
        self.arrival_radius = arrival_radius
        self.traj = traj
        self.dec = dec
        self.steps = 0
        self.frames = 0
        self.skipped = 0
        self.distance = 0.0
        self.duration = 0.0
        self.path_xy: list[NDArray[np.float64]] = []
        self._t0: float | None = None
        self._last_odom: NDArray[np.float64] | None = None
        self._last_step_odom: NDArray[np.float64] | None = None
        self._keyframe_odom: NDArray[np.float64] | None = None  # of the last step or keyframe

    def corrected(self, odom_pose: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the robot pose in the map (root node) frame: ``(-)map_to_odom (+) odom``."""
        return compose(inverse(self.explorer.map_to_odom()), odom_pose)

    def _wants_step(self, pose: NDArray[np.float64], odom: NDArray[np.float64]) -> bool:
        if self.steps == 0:
            return True
        tree = self.explorer.tree
        poses = self.explorer.node_poses()
        visited = np.array([poses[n][:2] for n in poses if tree.nodes[n].visited])
        if visited.size and np.min(np.hypot(*(visited - pose[:2]).T)) >= self.node_spacing:
            return True
        # reaching a frontier node counts once the robot has left the last step's place (else a
        # step that matched another node would leave the frontier node in reach, step after step)
        assert self._last_step_odom is not None
        if np.hypot(*(odom[:2] - self._last_step_odom[:2])) <= self.arrival_radius:
            return False
        frontier = np.array(
            [
                p[:2]
                for n, p in poses.items()
                if not (tree.nodes[n].visited or tree.nodes[n].explored)
            ]
        )
        return bool(
            frontier.size and np.min(np.hypot(*(frontier - pose[:2]).T)) <= self.arrival_radius
        )

    def frame(self, scans: list[ScanData], odometry: PoseInterpolator) -> None:
        """Handle one frame: maybe a decision step, then one trajectory line."""
        t = scans[0].stamp
        if not len(odometry):
            self.skipped += 1
            return
        odom = odometry.at(t)
        self.frames += 1
        if self._t0 is None:
            self._t0 = t
        self.duration = t - self._t0
        if self._last_odom is not None:
            self.distance += float(np.hypot(*(odom[:2] - self._last_odom[:2])))
        self._last_odom = odom
        if self._wants_step(self.corrected(odom), odom):
            self._step(scans, odometry, t, odom)
        elif self._wants_keyframe(odom):
            self._keyframe(scans, odometry, t, odom)
        pose = self.corrected(odom)
        self.path_xy.append(pose[:2])
        self.traj.write(tum_line(t, pose))

    def _wants_keyframe(self, odom: NDArray[np.float64]) -> bool:
        """Whether the robot drove ``refine.keyframe_spacing`` since the last step or keyframe."""
        return self._keyframe_odom is not None and bool(
            np.hypot(*(odom[:2] - self._keyframe_odom[:2])) >= self.cfg.refine.keyframe_spacing
        )

    def _observation(
        self, scans: list[ScanData], odometry: PoseInterpolator, t: float,
        odom: NDArray[np.float64],
    ) -> Observation | None:
        """The frame's scans merged into one cloud at the robot (None, counted, if unusable)."""
        mounts = self.mounts[: len(scans)] if len(scans) == len(self.mounts) else self.mounts[:1]
        try:
            cloud = merge_scans(scans, mounts, odometry, t, max_range=self.cfg.scan.max_range)
        except ScanError:
            self.skipped += 1
            return None
        if cloud.points.shape[0] < 3:
            self.skipped += 1
            return None
        return Observation(
            cloud=cloud.points, free_endpoints=cloud.free_endpoints, odom_pose=odom, stamp=t,
            passive=True,
        )

    def _keyframe(
        self, scans: list[ScanData], odometry: PoseInterpolator, t: float,
        odom: NDArray[np.float64],
    ) -> None:
        """Hand the explorer the frame's scan for the final map (``Explorer.add_keyframe``)."""
        obs = self._observation(scans, odometry, t, odom)
        if obs is None:
            return
        self.explorer.add_keyframe(obs)
        self._keyframe_odom = odom

    def _step(
        self,
        scans: list[ScanData],
        odometry: PoseInterpolator,
        t: float,
        odom: NDArray[np.float64],
    ) -> None:
        obs = self._observation(scans, odometry, t, odom)
        if obs is None:
            return
        decision = self.explorer.step(obs)
        self.steps += 1
        self._last_step_odom = odom
        self._keyframe_odom = odom
        self.dec.write(json.dumps(decision_record(self.steps, t, decision)) + '\n')


# --------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(
        prog='frontier-tree-replay',
        description='Replay a bag (rosbag2 mcap/sqlite3 or ROS 1) through the explorer in '
        'passive mapping mode and write the map, tree, trajectory, decisions and summary.',
    )
    p.add_argument('bag', type=Path, help='rosbag2 directory, .mcap/.db3 file, or ROS 1 .bag')
    p.add_argument('--out', type=Path, required=True, help='output directory')
    p.add_argument('--params', type=Path, default=None, help='ROS parameter YAML (core schema)')
    p.add_argument(
        '--scan-topics',
        nargs='+',
        default=None,
        metavar='TOPIC',
        help='one or two LaserScan topics, front first (default: /scan_front /scan_rear, or '
        'the only LaserScan topic)',
    )
    p.add_argument('--odom-topic', default=None, help='Odometry topic (default: /odom)')
    p.add_argument(
        '--mount',
        nargs=3,
        type=float,
        action='append',
        default=None,
        metavar=('X', 'Y', 'THETA'),
        help='scanner pose on the robot [m, m, rad], once per scan topic '
        '(default: scan.front_mount, scan.rear_mount)',
    )
    p.add_argument('--rate', type=float, default=None, help='play at R x bag time (default: max)')
    p.add_argument(
        '--node-spacing',
        type=float,
        default=DEFAULT_NODE_SPACING,
        help='register a node when this far from every visited node [m] (default 2.0)',
    )
    p.add_argument(
        '--arrival-radius',
        type=float,
        default=DEFAULT_ARRIVAL_RADIUS,
        help='a frontier node this near counts as reached [m] (default 0.5)',
    )
    p.add_argument(
        '--pair-window',
        type=float,
        default=DEFAULT_PAIR_WINDOW,
        help='a second-topic scan this near in time joins the frame [s] (default 0.1)',
    )
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--no-plot', action='store_true', help='do not write run.png')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the replay; return the exit status (0 ok, 1 bad bag, topics or parameters)."""
    args = build_parser().parse_args(argv)
    with stop_on_sigterm():
        try:
            cfg = ExplorerConfig.from_yaml(args.params) if args.params else ExplorerConfig()
            summary = replay(
                args.bag,
                args.out,
                config=cfg,
                scan_topics=args.scan_topics,
                odom_topic=args.odom_topic,
                mounts=args.mount,
                rate=args.rate,
                node_spacing=args.node_spacing,
                arrival_radius=args.arrival_radius,
                pair_window=args.pair_window,
                progress=not args.no_progress,
                plot=not args.no_plot,
            )
        except FrontierTreeError as exc:
            print(f'frontier-tree-replay: error: {exc}', file=sys.stderr)
            return 1
        except (KeyboardInterrupt, Terminated) as exc:
            word, code = stop_report(exc)
            print(f'frontier-tree-replay: {word}', file=sys.stderr)
            return code
    print(
        f'replayed {summary["scans"]} scans, {summary["steps"]} steps: {summary["nodes"]} nodes '
        f'({summary["active_nodes"]} visited), {summary["accidental_loop_closings"]} accidental '
        f'+ {summary["induced_loop_closings"]} induced loop closings, '
        f'{summary["local_maps"]} local map(s), {summary["wall_time_s"]:.1f} s -> {args.out}'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
