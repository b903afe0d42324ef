"""``frontier-tree-sim``: one headless exploration of a map, scored against its ground truth.

    frontier-tree-sim --map hall --start-index 3 --strategy bfs --seed 1 --out out/sim

Writes ``OUT/summary.json`` (exactly ``sim.runner.SUMMARY_KEYS``) and ``OUT/run.png`` (the merged
map with the frontier tree and the travelled path, as the paper's Fig. 6(b)) and prints a
one-line summary. Bad input (a map file that cannot be read, a start pose off the map or inside
an obstacle, a bad parameter file) exits with code 2 and a one-line message on stderr; a run that
fails inside the exploration exits with code 1 (the traceback only at ``--log-level DEBUG``); a
run that ends without exploring the map (the robot stuck, or ``explore.max_steps`` reached)
writes its outputs, says ``INCOMPLETE (why)`` and exits with code 3, so that a script can tell.

The helpers here (``load_config``, ``resolve_start``, ``summary_dict``, ``summary_line``) are
shared with ``frontier-tree-bench``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from frontier_tree_explorer.core.config import STRATEGIES, ExplorerConfig
from frontier_tree_explorer.core.errors import ConfigError, MapFileError
from frontier_tree_explorer.core.geometry import inverse, transform_points
from frontier_tree_explorer.tools.interrupts import Terminated, stop_on_sigterm, stop_report

PROG = 'frontier-tree-sim'
N_START_POSES = 10  # --start-index picks one of this many spread start poses per map
EXIT_OK = 0
EXIT_RUN_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3  # the run ended unexplored (stuck, explore.max_steps); its outputs written
LOG_LEVELS = ('DEBUG', 'INFO', 'WARNING', 'ERROR')

LOG = logging.getLogger(__name__)


class CliError(Exception):
    """Bad command-line input: the message is printed as one line, the exit code is 2."""


# ----------------------------------------------------------------------------------------------
# inputs shared with frontier-tree-bench


def load_ground_truth(map_arg: str) -> Any:
    """Load a map_server YAML path or a bundled map's name; ``CliError`` with the reason."""
    from frontier_tree_explorer.sim.maps import load_map

    try:
        return load_map(map_arg)
    except MapFileError as exc:
        raise CliError(str(exc)) from exc


def load_config(
    params: str | None = None, strategy: str | None = None, seed: int | None = None
) -> ExplorerConfig:
    """Return the configuration of ``params`` (defaults if None) with the CLI's overrides."""
    try:
        config = ExplorerConfig() if params is None else ExplorerConfig.from_yaml(params)
        overrides: dict[str, Any] = {}
        if strategy is not None:
            overrides['explore.strategy'] = strategy
        if seed is not None:
            overrides['sim.seed'] = int(seed)
        return config.replace(**overrides) if overrides else config
    except ConfigError as exc:
        where = f'parameter file {params}: ' if params and str(params) not in str(exc) else ''
        raise CliError(f'{where}{exc}') from exc


def start_pose_list(gt: Any, config: ExplorerConfig) -> np.ndarray:
    """Return the ``(k, 3)`` deterministic spread start poses of ``gt`` (k <= 10)."""
    from frontier_tree_explorer.sim.maps import start_poses

    try:
        return start_poses(gt, N_START_POSES, config.robot.radius)
    except MapFileError as exc:
        raise CliError(str(exc)) from exc


def check_start(gt: Any, config: ExplorerConfig, pose: np.ndarray) -> None:
    """Raise ``CliError`` when the robot cannot stand at ``pose`` (off the map or in a wall)."""
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        msg = f'start pose must be three finite numbers X Y THETA, got {pose.tolist()}'
        raise CliError(msg)
    cell = gt.world_to_cell(pose[None, :2])
    name = getattr(gt, 'name', '') or 'the map'
    if not gt.inside(cell)[0]:
        width, height = gt.size_m
        ox, oy = float(gt.origin[0]), float(gt.origin[1])
        msg = (
            f'start ({pose[0]:.3f}, {pose[1]:.3f}) is off map {name!r}, which spans '
            f'x {ox:.2f}..{ox + width:.2f} m, y {oy:.2f}..{oy + height:.2f} m'
        )
        raise CliError(msg)
    r, c = (int(v) for v in cell[0])
    # same test as the simulator: distance to the wall's face (cell centre distance - half a cell)
    clearance = float(gt.clearance()[r, c]) - 0.5 * gt.resolution
    radius = config.robot.radius
    if gt.occupied[r, c] or clearance <= radius:
        where = 'inside an obstacle' if gt.occupied[r, c] else f'{clearance:.2f} m from a wall'
        msg = (
            f'start ({pose[0]:.3f}, {pose[1]:.3f}) on map {name!r} is {where}; the robot '
            f'(radius {radius} m) does not fit there'
        )
        raise CliError(msg)


def resolve_start(
    gt: Any,
    config: ExplorerConfig,
    start: Sequence[float] | None = None,
    index: int | None = None,
) -> np.ndarray:
    """Return the start pose ``(3,)`` [m, m, rad]: ``start``, else the ``index``-th spread one."""
    if start is not None:
        pose = np.asarray(start, dtype=float).reshape(-1)
        if pose.size != 3:
            msg = f'--start needs X Y THETA, got {pose.size} numbers'
            raise CliError(msg)
        pose = pose.copy()
        if np.isfinite(pose[2]):
            pose[2] = math.remainder(pose[2], 2.0 * math.pi)
    else:
        poses = start_pose_list(gt, config)
        k = 0 if index is None else int(index)
        if not 0 <= k < len(poses):
            msg = (
                f'--start-index {k} is out of range: map {gt.name!r} has {len(poses)} '
                f'start poses (0-{len(poses) - 1})'
            )
            raise CliError(msg)
        pose = poses[k].copy()
    check_start(gt, config, pose)
    return pose


# ----------------------------------------------------------------------------------------------
# outputs shared with frontier-tree-bench


def _plain(value: Any) -> Any:
    """Return ``value`` with numpy scalars and arrays turned into JSON types."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def to_json(value: Any) -> str:
    """Serialise ``value`` (numpy types allowed; non-finite floats become null) as JSON."""
    return json.dumps(_plain(value), indent=2, allow_nan=False)


def summary_dict(summary: dict[str, Any]) -> dict[str, Any]:
    """Return ``summary`` restricted to and ordered as ``SUMMARY_KEYS`` (KeyError if one lacks)."""
    from frontier_tree_explorer.sim.runner import SUMMARY_KEYS

    missing = [k for k in SUMMARY_KEYS if k not in summary]
    if missing:
        msg = f'the run summary lacks keys {missing}'
        raise KeyError(msg)
    extra = sorted(set(summary) - set(SUMMARY_KEYS))
    if extra:
        LOG.debug('summary keys not written: %s', extra)
    return {k: _plain(summary[k]) for k in SUMMARY_KEYS}


def summary_line(summary: dict[str, Any], label: str = '', stop_reason: str = '') -> str:
    """Return the one-line human summary of a run (``stop_reason`` shown when incomplete)."""
    s = summary
    state = 'completed' if s['completed'] else 'INCOMPLETE'
    if not s['completed'] and stop_reason:
        state += f' ({stop_reason})'
    head = f'{label}: ' if label else ''
    return (
        f"{head}{s['strategy']} {state}: travel {s['travel_distance_m']:.1f} m "
        f"({s['travel_distance_cells']:.0f} cells), {s['movements']} movements, "
        f"{s['nodes']} nodes ({s['active_nodes']} active), loop closings "
        f"{s['accidental_loop_closings']} accidental / {s['induced_loop_closings']} induced / "
        f"{s['false_loop_closings']} false, {s['local_maps_final']} local map(s), "
        f"coverage {s['coverage']:.3f}, IoU {s['map_iou']:.3f}, "
        f"sim {s['sim_time_s']:.0f} s in {s['wall_time_s']:.1f} s wall"
    )


class _GoalNode:
    """A nearest-frontier goal drawn as a node (no parent, visited)."""

    parent = None
    visited = True

    def __init__(self) -> None:
        self.children: list[int] = []


class _GoalTree:
    """The goals of the nearest-frontier baseline in the shape ``render_run`` reads."""

    root = None

    def __init__(self, ids: Sequence[int]) -> None:
        self.nodes = {int(i): _GoalNode() for i in ids}


def render_result(out_png: Path, result: Any, title: str) -> Path:
    """Draw a ``RunResult`` to ``out_png``: the final map, the tree, the true path (map frame)."""
    from frontier_tree_explorer.tools.plots import render_run

    explorer = result.explorer
    node_poses = explorer.node_poses()
    tree = explorer.tree
    if not tree.nodes and node_poses:  # nearest frontier: no tree, draw its goals
        tree = _GoalTree(list(node_poses))
    # the global map is in the map frame (the true start pose); the true path in the world
    path_map = transform_points(inverse(result.start_pose), np.asarray(result.true_path))
    return render_run(out_png, explorer.global_map(), tree, node_poses, path_map, title)


def write_outputs(out_dir: Path, result: Any, title: str) -> dict[str, Any]:
    """Write ``summary.json`` and ``run.png`` of a ``RunResult`` to ``out_dir``; return summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summary_dict(result.summary)
    (out_dir / 'summary.json').write_text(to_json(summary) + '\n')
    render_result(out_dir / 'run.png', result, title)
    return summary


# ----------------------------------------------------------------------------------------------
# the command


def configure_logging(level: str, quiet: bool) -> None:
    """Set the root log level (``--quiet`` keeps errors only) with a one-line format."""
    logging.basicConfig(
        level=logging.ERROR if quiet else getattr(logging, level),
        format='%(levelname)s %(name)s: %(message)s',
        force=True,
    )


def add_common_arguments(parser: argparse.ArgumentParser, out_default: str) -> None:
    """Add ``--map``, ``--params``, ``--seed``, ``--out``, ``--quiet``, ``--log-level``."""
    parser.add_argument(
        '--map', default='hall',
        help='map_server YAML file or a bundled map: hall, office, small_room (default hall)',
    )
    parser.add_argument(
        '--params', metavar='FILE',
        help='ROS parameter YAML (the file the explorer node reads); defaults when absent',
    )
    parser.add_argument('--seed', type=int, help='simulator seed (sim.seed; overrides --params)')
    parser.add_argument('--out', default=out_default, help=f'output directory ({out_default})')
    parser.add_argument('--quiet', action='store_true', help='print errors only')
    parser.add_argument(
        '--log-level', default='WARNING', type=str.upper, choices=LOG_LEVELS,
        help='log level of the exploration (WARNING)',
    )


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``frontier-tree-sim``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Explore a map in the headless simulator and score the run.',
        epilog=f'Exit codes: {EXIT_OK} explored, {EXIT_INCOMPLETE} ended without exploring the '
        f'map (stuck, or explore.max_steps; the outputs are written), {EXIT_RUN_FAILED} the '
        f'exploration failed, {EXIT_BAD_INPUT} bad input (map, start, parameters).',
    )
    add_common_arguments(parser, 'out/sim')
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        '--start', nargs=3, type=float, metavar=('X', 'Y', 'THETA'),
        help='start pose in the map [m, m, rad]',
    )
    where.add_argument(
        '--start-index', type=int, metavar='K',
        help=f'the K-th of {N_START_POSES} spread start poses of the map (default 0)',
    )
    parser.add_argument(
        '--strategy', choices=STRATEGIES, help='target selection (overrides --params)'
    )
    return parser


def _fail(message: str) -> None:
    print(f'{PROG}: error: {" ".join(str(message).split())}', file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``frontier-tree-sim`` with ``argv`` (``sys.argv[1:]`` if None); return the exit code."""
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level, args.quiet)
    try:
        gt = load_ground_truth(args.map)
        config = load_config(args.params, args.strategy, args.seed)
        start = resolve_start(gt, config, args.start, args.start_index)
    except CliError as exc:
        _fail(str(exc))
        return EXIT_BAD_INPUT
    label = f'{gt.name} start ({start[0]:.2f}, {start[1]:.2f}, {start[2]:.2f})'
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _fail(f'cannot create the output directory {out_dir}: {exc}')
        return EXIT_BAD_INPUT
    with stop_on_sigterm():
        try:
            from frontier_tree_explorer.sim.runner import run_exploration

            result = run_exploration(gt, config, start)
            summary = write_outputs(out_dir, result, f'{gt.name}: {config.explore.strategy}')
        except (KeyboardInterrupt, Terminated) as exc:
            word, code = stop_report(exc)
            _fail(word)
            return code
        except Exception as exc:  # the run failed inside the exploration: report, no traceback
            if LOG.isEnabledFor(logging.DEBUG):
                traceback.print_exc()
            _fail(f'the exploration failed: {type(exc).__name__}: {exc}')
            return EXIT_RUN_FAILED
    if not args.quiet:
        print(f'{summary_line(summary, label, result.stop_reason)} -> {out_dir}')
    return EXIT_OK if summary['completed'] else EXIT_INCOMPLETE


if __name__ == '__main__':
    sys.exit(main())
