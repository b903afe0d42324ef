"""``frontier-tree-demo``: the fake robot and the explorer as two processes over DDS, to the end.

Starts ``fake_robot`` and ``explorer`` as separate processes (``python -m`` of their modules)
on a private ``ROS_DOMAIN_ID`` with discovery limited to this machine, both on the fake robot's
``/clock`` (``use_sim_time``) at a real-time factor, the robot at the corner of the start
pose's ground-truth cell (``on_lattice``); waits until ``exploration_status`` says
complete; calls ``save_map``; scores the saved map against the ground truth (coverage of the
mappable free space, ``sim.metrics.coverage``, read at the ground truth's cell centres);
writes ``OUT/summary.json`` next to the map
(``map.pgm``/``map.yaml``), ``tree.json``, ``map.png`` and both nodes' logs; prints one line;
and stops both processes. Exits 0 when exploration completed and the map was saved, 1 on a
timeout or any failure; then the explorer, stopped before the end, saves the map so far, and
that map is scored and written as well.

    frontier-tree-demo [--map small_room] [--out out/demo] [--timeout 300]
                       [--real-time-factor 3] [--start-index 0] [--params FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from frontier_tree_explorer.tools.interrupts import Terminated, stop_on_sigterm, stop_report

PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding frontier_tree_explorer/
DEFAULT_MAP = 'small_room'  # completes in about a minute of simulated time
DEFAULT_RTF = 3.0
DEFAULT_TIMEOUT = 300.0  # wall [s]
STOP_GRACE = 10.0  # wait this long for a process to end on SIGINT, then SIGTERM, then kill [s]
DISCOVERY_WAIT = 60.0  # wall time allowed for the first status / the services [s]


def _private_domain() -> int:
    """Return a ROS_DOMAIN_ID of our own (120..219), away from the node tests' 1..100."""
    return 120 + os.getpid() % 100


def _node_command(module: str, params: dict[str, Any], params_file: str | None) -> list[str]:
    cmd = [sys.executable, '-m', module, '--ros-args']
    if params_file:
        cmd += ['--params-file', params_file]
    for name, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        if isinstance(value, list | tuple):
            text = '[' + ', '.join(repr(float(v)) for v in value) + ']'
        cmd += ['-p', f'{name}:={text}']
    return cmd


def _stop(proc: subprocess.Popen | None) -> int | None:
    """Stop one process we started: SIGINT, then SIGTERM, then SIGKILL; return its exit code."""
    if proc is None:
        return None
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        try:
            proc.wait(timeout=STOP_GRACE)
        except subprocess.TimeoutExpired:
            continue
    return proc.poll()


def saved_map_grid(yaml_path: Path):
    """Read a saved map_server map back as a LocalGrid (free -4, occupied +4, unknown 0)."""
    from frontier_tree_explorer.core.grid import LocalGrid
    from frontier_tree_explorer.sim.maps import IMAGE_FREE, IMAGE_OCCUPIED, load_map

    saved = load_map(yaml_path)
    log_odds = np.zeros(saved.shape, dtype=np.float32)
    log_odds[saved.image_state == IMAGE_FREE] = -4.0
    log_odds[saved.image_state == IMAGE_OCCUPIED] = 4.0
    return LocalGrid(log_odds, saved.resolution, np.asarray(saved.origin[:2], dtype=float))


def on_lattice(gt, pose) -> np.ndarray:
    """Return ``pose`` (3,) [m, m, rad] moved to the lower-left corner of its ground-truth cell.

    The explorer saves its map on a lattice of its start frame (cells at whole multiples of the
    resolution from the start), and the score reads it at the ground truth's cell centres. From
    a cell centre (where ``start_poses`` puts the robot) those centres fall on the saved map's
    cell boundaries, and the walls, drawn half a cell off the truth's, lose their wall-side
    rows: small_room start 0, the same scans, 0.999 on the truth's lattice and 0.969 on the
    start's (docs/RESULTS.md, sixteenth session). From the corner the two lattices are one, as
    they are for the headless simulator's score, which draws the map on the truth's lattice.
    The corner is half a cell's diagonal from the centre, well inside the start's clearance
    margin; ``pose`` with a heading other than 0 turns the lattice anyway and is only moved.
    """
    pose = np.asarray(pose, dtype=float).reshape(3).copy()
    pose[:2] = gt.cell_to_world(gt.world_to_cell(pose[:2]))[0] - 0.5 * gt.resolution
    return pose


def score(out: Path, map_name: str, start_pose: np.ndarray, radius: float) -> dict[str, float]:
    """Return the coverage of the saved map against the ground truth (and its IoU)."""
    from frontier_tree_explorer.core.config import ExplorerConfig
    from frontier_tree_explorer.sim import metrics
    from frontier_tree_explorer.sim.maps import load_map

    gt = load_map(map_name)
    grid = saved_map_grid(out / 'map.yaml')
    config = ExplorerConfig().replace(robot__radius=radius)
    reachable = metrics.mappable_free(gt, start_pose, config)
    return {
        'coverage': float(metrics.coverage(grid, start_pose, gt, reachable)),
        'map_iou': float(metrics.map_iou(grid, start_pose, gt)),
    }


class _Watcher:
    """A small rclpy client in this process: the status topic and the save_map service."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Node('frontier_tree_demo', context=self.ctx)
        self.status: dict[str, Any] | None = None
        qos = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.node.create_subscription(String, 'exploration_status', self._on_status, qos)
        self.save = self.node.create_client(Trigger, 'save_map')
        self.trigger = Trigger
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def _on_status(self, msg) -> None:
        try:
            self.status = json.loads(msg.data)
        except json.JSONDecodeError:
            pass

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.1, max(end - time.monotonic(), 0.0)))

    def call_save_map(self, timeout: float) -> tuple[bool, str]:
        if not self.save.wait_for_service(timeout_sec=timeout):
            return False, 'save_map service not available'
        future = self.save.call_async(self.trigger.Request())
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.1)
        if not future.done():
            return False, 'save_map timed out'
        res = future.result()
        return bool(res.success), str(res.message)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo; return the exit code."""
    from frontier_tree_explorer.core.config import ExplorerConfig
    from frontier_tree_explorer.core.errors import FrontierTreeError
    from frontier_tree_explorer.sim.maps import load_map, start_poses

    out = Path(args.out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    for stale in ('map.yaml', 'map.pgm', 'tree.json', 'map.png', 'summary.json', 'status.json'):
        (out / stale).unlink(missing_ok=True)
    config = ExplorerConfig.from_yaml(args.params, 'explorer') if args.params else ExplorerConfig()
    gt = load_map(args.map)
    start = start_poses(gt, k=args.start_index + 1, robot_radius=config.robot.radius)
    start_pose = on_lattice(gt, start[args.start_index])
    domain = args.domain_id if args.domain_id is not None else _private_domain()
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = os.pathsep.join(
        [str(PACKAGE_ROOT)] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else [])
    )
    env['PYTHONUNBUFFERED'] = '1'
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # for the watcher in here
    robot_cmd = _node_command('frontier_tree_explorer.ros.fake_robot_node', {
        'map': args.map,
        'start_pose': list(start_pose),
        'real_time_factor': float(args.real_time_factor),
        'publish_clock': True,
    }, args.params)
    explorer_cmd = _node_command('frontier_tree_explorer.ros.explorer_node', {
        'use_sim_time': True,
        'node.output_dir': str(out),
    }, args.params)
    summary: dict[str, Any] = {
        'map': args.map, 'start_pose': start_pose.tolist(), 'domain_id': domain,
        'real_time_factor': float(args.real_time_factor), 'complete': False,
        'map_saved': False, 'failure': None,
    }
    wall0 = time.monotonic()
    robot = explorer = None
    watcher = None
    code = 1
    logs = [open(out / 'fake_robot.log', 'w'), open(out / 'explorer.log', 'w')]  # noqa: SIM115
    try:
        robot = subprocess.Popen(robot_cmd, env=env, stdout=logs[0], stderr=subprocess.STDOUT)
        explorer = subprocess.Popen(
            explorer_cmd, env=env, stdout=logs[1], stderr=subprocess.STDOUT
        )
        watcher = _Watcher(domain)
        # the node's states in which the exploration has ended (imported while the nodes start)
        from frontier_tree_explorer.ros.explorer_node import ENDED_STATES

        deadline = wall0 + args.timeout
        while time.monotonic() < deadline:
            watcher.spin(0.5)
            state = (watcher.status or {}).get('state')
            if state == 'complete':
                break
            if state in ENDED_STATES:  # ended, but not complete
                summary['failure'] = f'explorer stopped in state {state!r}'
                break
            for name, proc in (('fake_robot', robot), ('explorer', explorer)):
                if proc.poll() is not None:
                    summary['failure'] = f'{name} exited with code {proc.returncode}'
            if summary['failure']:
                break
        else:
            summary['failure'] = f'timeout after {args.timeout:g} s (state {state!r})'
        status = watcher.status or {}
        summary['complete'] = status.get('state') == 'complete'
        summary['status'] = status
        if summary['complete']:
            ok, message = watcher.call_save_map(DISCOVERY_WAIT)
            if not (ok and (out / 'map.yaml').exists()):
                summary['failure'] = f'save_map failed: {message}'
    finally:
        if watcher is not None:
            watcher.close()
        # stopped before the end (a timeout, a failure), the explorer saves the map so far
        summary['explorer_exit_code'] = _stop(explorer)
        summary['fake_robot_exit_code'] = _stop(robot)
        for f in logs:
            f.close()
        summary['map_saved'] = (out / 'map.yaml').exists()
        if summary['map_saved']:
            try:
                summary.update(score(out, args.map, start_pose, config.robot.radius))
            except (FrontierTreeError, OSError, ValueError) as exc:
                summary['failure'] = f'scoring the saved map failed: {exc}'
        code = 0 if summary['complete'] and summary['map_saved'] and not summary['failure'] else 1
        summary['wall_time_s'] = time.monotonic() - wall0
        summary['outputs'] = sorted(p.name for p in out.iterdir())
        (out / 'summary.json').write_text(json.dumps(summary, indent=1))
    status = summary.get('status', {})
    line = (
        f'{args.map}: {"complete" if summary["complete"] else "NOT complete"} in '
        f'{summary["wall_time_s"]:.0f} s wall ({status.get("stamp", 0.0):.0f} s simulated), '
        f'coverage {summary.get("coverage", float("nan")):.3f}, nodes {status.get("nodes", 0)}, '
        f'loop closings {status.get("accidental_loop_closings", 0)} accidental / '
        f'{status.get("induced_loop_closings", 0)} induced, local maps '
        f'{status.get("local_maps", 0)} -> {out}'
    )
    if summary['failure']:
        line += f' [{summary["failure"]}]'
    print(line)
    return code


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(
        prog='frontier-tree-demo',
        description='Explore a bundled map with the fake robot and the explorer over DDS.',
    )
    p.add_argument('--map', default=DEFAULT_MAP,
                   help=f'bundled map name or map_server YAML (default {DEFAULT_MAP})')
    p.add_argument('--out', default='out/demo', help='output folder (default out/demo)')
    p.add_argument('--timeout', type=float, default=DEFAULT_TIMEOUT,
                   help=f'wall-clock limit [s] (default {DEFAULT_TIMEOUT:g})')
    p.add_argument('--real-time-factor', type=float, default=DEFAULT_RTF,
                   help=f'simulated seconds per wall second (default {DEFAULT_RTF:g})')
    p.add_argument('--start-index', type=int, default=0,
                   help='index into the map start poses (default 0)')
    p.add_argument('--params', default=None,
                   help='a ROS parameter file for both nodes (e.g. config/sim.yaml)')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID to use (default: a private one from the process id)')
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``frontier-tree-demo``."""
    args = build_parser().parse_args(argv)
    if args.real_time_factor <= 0 or args.timeout <= 0 or args.start_index < 0:
        print('frontier-tree-demo: --real-time-factor and --timeout must be > 0, '
              '--start-index >= 0', file=sys.stderr)
        return 2
    with stop_on_sigterm():  # SIGTERM too stops the nodes it started
        try:
            return run_demo(args)
        except (KeyboardInterrupt, Terminated) as exc:
            word, code = stop_report(exc)
            print(f'frontier-tree-demo: {word}', file=sys.stderr)
            return code


if __name__ == '__main__':
    raise SystemExit(main())
