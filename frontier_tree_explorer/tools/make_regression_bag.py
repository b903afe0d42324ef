"""Record the small regression bag by driving the in-process simulator with the explorer.

This stands in for recording the ``fake_robot`` node with ``frontier-tree-record``: the same
simulator (``sim/world.py``) is driven in-process by the ``Explorer`` (as the headless runner
does: both scans at each arrival, a decision step, the path followed with noisy odometry), and
every simulator step is recorded as the fake robot would publish it:

- ``/scan_front``, ``/scan_rear`` (``sensor_msgs/LaserScan``, frames ``laser_front`` /
  ``laser_rear``) at ``--scan-rate`` each (default 5 Hz, half the fake robot's 10 Hz, to keep the
  bag under 5 MB); the rear scanner fires one simulator step after the front one, as two
  unsynchronised scanners do;
- ``/odom`` (``nav_msgs/Odometry``, the simulator's noisy odometry), ``/ground_truth``
  (``nav_msgs/Odometry`` in the frame ``map`` = the world) and ``/cmd_vel``
  (``geometry_msgs/Twist``, the last command) at ``--odom-rate`` (default 10 Hz).

Regenerate ``bags/small_room`` (see ``bags/README.md``)::

    .venv/bin/python -m frontier_tree_explorer.tools.make_regression_bag --out bags/small_room
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.errors import FrontierTreeError
from frontier_tree_explorer.core.explorer import Explorer
from frontier_tree_explorer.sim.maps import load_map, start_poses
from frontier_tree_explorer.sim.runner import MAX_LEG_TIME, observe
from frontier_tree_explorer.sim.world import Simulator
from frontier_tree_explorer.tools import bags

TOPICS = {
    '/scan_front': bags.SCAN_TYPE,
    '/scan_rear': bags.SCAN_TYPE,
    '/odom': bags.ODOM_TYPE,
    '/ground_truth': bags.ODOM_TYPE,
    '/cmd_vel': bags.TWIST_TYPE,
}
DEFAULT_START_TIME = 1_700_000_000.0  # [s] stamps start here, as on a robot's clock


class _Recorder:
    """Writes the simulator's state after every step (the fake robot's publications)."""

    def __init__(
        self, writer: bags.BagWriter, sim: Simulator, scan_rate: float, odom_rate: float, t0: float
    ) -> None:
        self.writer = writer
        self.sim = sim
        self.t0 = t0
        self.period = 1.0 / scan_rate
        self.odom_period = 1.0 / odom_rate
        self.next_front = 0.0
        self.next_rear = sim.config.sim.dt  # one simulator step after the front scanner
        self.next_odom = 0.0
        self.eps = 1e-6

    def _scan(self, which: str, topic: str, frame: str, t_ns: int) -> None:
        scan = self.sim.scan(which)
        msg = bags.laser_scan(
            t_ns,
            frame,
            angle_min=scan.angle_min,
            angle_increment=scan.angle_increment,
            ranges=scan.ranges,
            range_min=scan.range_min,
            range_max=scan.range_max,
            scan_time=self.period,
        )
        self.writer.write(topic, t_ns, msg)

    def record(self, v_cmd: float, w_cmd: float) -> None:
        """Record the state at the simulator's current time (after a step with this command)."""
        sim = self.sim
        t_ns = bags.seconds_to_ns(self.t0 + sim.time)
        v, w = sim.velocity
        if sim.time + self.eps >= self.next_odom:
            self.next_odom += self.odom_period
            self.writer.write('/cmd_vel', t_ns, bags.twist(v_cmd, w_cmd))
            odom = bags.odometry(t_ns, sim.odom_pose, linear=v, angular=w)
            self.writer.write('/odom', t_ns, odom)
            truth = bags.odometry(t_ns, sim.true_pose, frame_id='map', linear=v, angular=w)
            self.writer.write('/ground_truth', t_ns, truth)
        if sim.time + self.eps >= self.next_front:
            self._scan('front', '/scan_front', 'laser_front', t_ns)
            self.next_front += self.period
        if sim.time + self.eps >= self.next_rear:
            self._scan('rear', '/scan_rear', 'laser_rear', t_ns)
            self.next_rear += self.period


def make_bag(
    out: str | Path,
    *,
    map_name: str = 'small_room',
    start_index: int = 0,
    seed: int = 0,
    scan_rate: float = 5.0,
    odom_rate: float = 10.0,
    config: ExplorerConfig | None = None,
    start_time: float = DEFAULT_START_TIME,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Explore ``map_name`` from its ``start_index``-th start pose, recording to ``out``."""
    cfg = (config or ExplorerConfig()).replace(sim__seed=seed)
    gt = load_map(map_name)
    start = start_poses(gt, robot_radius=cfg.robot.radius)[start_index]
    out = Path(out)
    if overwrite and out.exists():
        shutil.rmtree(out)
    sim = Simulator(gt, cfg, start)
    explorer = Explorer(cfg)
    steps = movements = 0
    decision = None
    with bags.BagWriter(out, TOPICS) as writer:
        recorder = _Recorder(writer, sim, scan_rate, odom_rate, start_time)
        plain_step = sim.step

        def recorded_step(v: float, w: float) -> bool:
            collided = plain_step(v, w)
            recorder.record(v, w)
            return collided

        sim.step = recorded_step  # type: ignore[method-assign]
        recorder.record(0.0, 0.0)  # the state at t = 0
        while True:
            decision = explorer.step(observe(sim, cfg))
            steps += 1
            if decision.complete or decision.target_node is None:
                break
            follow = sim.follow_path(decision.path, max_time=MAX_LEG_TIME)
            movements += 1
            if follow.blocked or not follow.reached:
                explorer.report_unreachable()
        for _ in range(round(1.0 / cfg.sim.dt)):  # one more second standing still
            sim.step(0.0, 0.0)
        counts = dict(writer.counts)
    size = sum(p.stat().st_size for p in out.iterdir())
    stats = explorer.stats()
    return {
        'bag': str(out),
        'map': map_name,
        'start_pose': [round(float(v), 6) for v in start],
        'seed': seed,
        'completed': bool(decision is not None and decision.complete),
        'steps': steps,
        'movements': movements,
        'nodes': int(stats['nodes']),
        'sim_time_s': round(float(sim.time), 3),
        'distance_m': round(float(sim.distance_travelled), 3),
        'messages': counts,
        'size_bytes': size,
        'size_mb': round(size / 1e6, 3),
        'scan_rate_hz': scan_rate,
        'odom_rate_hz': odom_rate,
        'noise': bool(cfg.sim.odometry_noise),
        'note': 'recorded from sim/world.py in-process, not over DDS from the fake_robot node',
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Write the bag and print its summary as JSON; return the exit status."""
    p = argparse.ArgumentParser(prog='make_regression_bag', description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, default=Path('bags/small_room'))
    p.add_argument('--map', default='small_room', help='bundled map name or map YAML')
    p.add_argument('--start-index', type=int, default=0)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--scan-rate', type=float, default=5.0, help='[Hz] per scanner')
    p.add_argument('--odom-rate', type=float, default=10.0, help='[Hz] odom, truth, cmd_vel')
    p.add_argument('--params', type=Path, default=None)
    p.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    args = p.parse_args(argv)
    for name, rate in (('--scan-rate', args.scan_rate), ('--odom-rate', args.odom_rate)):
        if not (math.isfinite(rate) and rate > 0.0):
            print(f'make_regression_bag: error: {name} must be > 0, got {rate}', file=sys.stderr)
            return 1
    try:
        cfg = ExplorerConfig.from_yaml(args.params) if args.params else ExplorerConfig()
        summary = make_bag(
            args.out,
            map_name=args.map,
            start_index=args.start_index,
            seed=args.seed,
            scan_rate=args.scan_rate,
            odom_rate=args.odom_rate,
            config=cfg,
            overwrite=args.overwrite,
        )
    except FrontierTreeError as exc:
        print(f'make_regression_bag: error: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
