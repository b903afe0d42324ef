"""The headless loop: the ``Explorer`` facade driving the simulated P3-DX to completion.

At each arrival the runner takes both scans, merges them into one cloud, calls
``Explorer.step``, and drives the robot along the returned path (in the odometry frame, so the
odometry noise accumulates while the ground truth is kept apart). It then scores the run against
the ground truth: coverage, map IoU, node pose errors and false loop closings. The travel distance
is what the simulated robot really drove (its true path length, back-offs after bumps included),
also on moves it was blocked on part way, not the planned paths' lengths.

Two coverages: ``coverage`` scores the map the robot made (its nodes' and keyframes' scans at
their estimated poses); ``RunResult.true_pose_coverage`` scores the same scans drawn at their
true poses, what the exploration observed whatever the pose errors. At 0.05 m cells a wall
drawn one cell off loses its whole row of free cells from ``coverage``; the gap between the two
is map accuracy, not exploration.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import logging
import multiprocessing
import time
from collections.abc import Callable, Iterator

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontier_tree_explorer.core import processes
from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.explorer import Decision, Explorer, Observation
from frontier_tree_explorer.core.geometry import as_pose, compose, relative, wrap_angle
from frontier_tree_explorer.core.grid import FREE, LocalGrid
from frontier_tree_explorer.core.scan import PoseInterpolator, merge_scans
from frontier_tree_explorer.sim import metrics
from frontier_tree_explorer.sim.maps import GroundTruthMap
from frontier_tree_explorer.sim.world import Simulator

LOG = logging.getLogger(__name__)

# A loop closing whose observation is off the ground truth's relative pose by more than this is
# counted as false [m], [rad].
FALSE_LOOP_TRANSLATION = 0.3
FALSE_LOOP_ROTATION = np.deg2rad(5.0)
# Longest time the robot may take to follow one path before it counts as blocked [s].
MAX_LEG_TIME = 600.0

SUMMARY_KEYS = (
    'completed', 'strategy', 'travel_distance_cells', 'travel_distance_m', 'movements', 'nodes',
    'active_nodes', 'accidental_loop_closings', 'induced_loop_closings', 'false_loop_closings',
    'local_maps_final', 'local_maps_per_step', 'coverage', 'map_iou', 'node_pose_error_m_median',
    'unreachable_targets', 'decisions', 'decision_time_ms_median', 'sim_time_s', 'wall_time_s',
)


@dataclasses.dataclass
class RunResult:
    """A finished run: the summary (``SUMMARY_KEYS``) and what the pictures need."""

    summary: dict
    explorer: Explorer
    true_path: NDArray[np.float64]  # (K, 2) the robot's true positions in the world [m]
    coverage_curve: list[tuple[float, float]]  # (travel distance [m], coverage) per step
    start_pose: NDArray[np.float64]  # (3,) true start pose = the map frame in the world
    node_truth: dict[int, NDArray[np.float64]]  # visited node -> its true pose (3,) in the world
    scoring_time_s: float = 0.0  # of wall_time_s, spent scoring (mappable cells, coverage, IoU)
    # what ``true_pose_coverage`` needs: the ground truth, the run's configuration, the cells
    # coverage counts (``metrics.mappable_free``) and every node's and keyframe's true pose
    ground_truth: GroundTruthMap | None = None
    config: ExplorerConfig | None = None
    mappable: NDArray[np.bool_] | None = None
    scan_truth: dict[int, NDArray[np.float64]] = dataclasses.field(default_factory=dict)
    # the robot's position as the explorer estimated it after each step, against the truth [m]
    online_pose_errors: list[float] = dataclasses.field(default_factory=list)
    # the last decision's reason: 'complete', or why the run stopped ('stuck', 'max_steps')
    stop_reason: str = ''

    @functools.cached_property
    def true_pose_coverage(self) -> float:
        """Coverage of the nodes' and keyframes' scans drawn at their true poses (module
        docstring); NaN for the nearest-frontier baseline, which keeps no nodes.

        A diagnostic (about a second on the hall map), so computed when first asked for, not
        in ``wall_time_s``: the bench asks, ``frontier-tree-sim`` does not.
        """
        if self.ground_truth is None or self.config is None or self.mappable is None:
            return float('nan')
        return _true_pose_coverage(
            self.explorer, self.config, self.ground_truth, self.start_pose, self.mappable,
            self.scan_truth,
        )

    @functools.cached_property
    def fitted_coverage(self) -> float:
        """Coverage of the final map placed by the best rigid fit of its node positions onto
        their true ones (``metrics.rigid_fit``) instead of at the start pose; NaN for the
        nearest-frontier baseline.

        A diagnostic, like ``true_pose_coverage``: a map whose shape is right but which is
        turned by a tenth of a degree about the start, or moved 3 cm (the root's own pose
        against the rest is the graph's weakest link), loses whole rows of cells along the
        walls 30 m away from ``coverage``; here it does not. What ``coverage`` loses beyond
        this is the map's shape.
        """
        fit = self.node_fit
        if (self.ground_truth is None or self.config is None or self.mappable is None
                or fit is None):
            return float('nan')
        return _coverage(self.explorer, self.config, self.ground_truth,
                         compose(self.start_pose, fit), self.mappable)

    @functools.cached_property
    def node_fit(self) -> NDArray[np.float64] | None:
        """The best rigid fit (3,) of the visited nodes' estimated positions onto their true
        ones in the map frame (``metrics.rigid_fit``); None with fewer than two nodes (the
        nearest-frontier baseline keeps none)."""
        poses = self.explorer.node_poses()
        ids = [n for n in self.node_truth if n in poses]
        if len(ids) < 2:
            return None
        return metrics.rigid_fit(
            [poses[n][:2] for n in ids],
            [relative(self.start_pose, self.node_truth[n])[:2] for n in ids],
        )

    def missed_cells(self, *, at_true_poses: bool = False) -> NDArray[np.bool_]:
        """The ``(rows, cols)`` ground-truth cells ``coverage`` counts that the final map does
        not call free: those it misses (one minus their share of the counted cells is the
        coverage), or with ``at_true_poses`` those the same scans drawn at their true poses
        miss (``true_pose_coverage``; all False for the nearest-frontier baseline). Where a run
        loses its coverage: a room never entered shows in both, a wall drawn a cell off only in
        the first (``bench/missed_cells.py`` draws them).
        """
        if self.ground_truth is None or self.config is None or self.mappable is None:
            msg = "missed_cells needs the run's ground truth, configuration and mappable cells"
            raise ValueError(msg)
        gt, config = self.ground_truth, self.config
        counted = self.mappable & gt.free
        poses = None
        if at_true_poses:
            if config.explore.strategy == 'nearest' or not self.scan_truth:
                return np.zeros(gt.shape, dtype=bool)
            poses = _in_map_frame(self.start_pose, self.scan_truth)
        scored = _scored_map(self.explorer, gt, self.start_pose, poses)
        states = metrics.states_on_ground_truth(scored, np.zeros(3), gt,
                                                config.grid.free_probability)
        return counted & (states != FREE)


def observe(sim: Simulator, config: ExplorerConfig) -> Observation:
    """Take both scans at the robot's current pose and merge them into one 360 degree cloud."""
    odometry = PoseInterpolator([sim.time], [sim.odom_pose])
    front, rear = sim.scan('front'), sim.scan('rear')
    cloud = merge_scans(
        [front, rear], [config.scan.front_mount, config.scan.rear_mount], odometry, sim.time,
        max_range=config.scan.max_range,
    )
    return Observation(cloud.points, cloud.free_endpoints, sim.odom_pose.copy(), sim.time)


def run_exploration(
    gt: GroundTruthMap,
    config: ExplorerConfig,
    start_pose: ArrayLike,
    *,
    coverage_every: int = 0,
    on_step: Callable[[int, Decision], None] | None = None,
) -> RunResult:
    """Explore ``gt`` from ``start_pose`` (3,) [m, m, rad] and score the run.

    ``coverage_every`` > 0 records the coverage every that many steps (for coverage curves).
    """
    wall0 = time.perf_counter()
    start = as_pose(start_pose)
    sim = Simulator(gt, config, start)
    # the explorer's processes stop however the run ends (its end stops them, unless it raised)
    with Explorer(config) as explorer, _mappable_cells(gt, start, config) as mappable:
        result = _explore(sim, explorer, config, gt, start, mappable, coverage_every, on_step)
    result.summary['wall_time_s'] = time.perf_counter() - wall0
    return result


def _explore(
    sim: Simulator,
    explorer: Explorer,
    config: ExplorerConfig,
    gt: GroundTruthMap,
    start: NDArray[np.float64],
    mappable: Callable[[], NDArray[np.bool_]],
    coverage_every: int,
    on_step: Callable[[int, Decision], None] | None,
) -> RunResult:
    """``run_exploration``'s loop and scoring; ``mappable`` gives the cells coverage counts."""
    scoring = 0.0
    true_path = [sim.true_pose[:2].copy()]
    true_at_step: dict[int, NDArray[np.float64]] = {}
    node_truth: dict[int, NDArray[np.float64]] = {}
    keyframe_truth: dict[int, NDArray[np.float64]] = {}  # keyframe id -> its true pose (3,)
    decision_ms: list[float] = []
    online_errors: list[float] = []
    curve: list[tuple[float, float]] = []
    travel_m = 0.0
    movements = 0
    decision = None
    while True:
        obs = observe(sim, config)
        decision = explorer.step(obs)
        true_at_step[explorer.steps] = sim.true_pose.copy()
        online_errors.append(_online_pose_error(explorer, obs, start, sim.true_pose))
        current = explorer.current_node
        if current is not None and current not in node_truth:
            node_truth[current] = sim.true_pose.copy()
        decision_ms.append(decision.decision_time_ms)
        if coverage_every and explorer.steps % coverage_every == 0:
            scoring0 = time.perf_counter()
            curve.append((travel_m, _coverage(explorer, config, gt, start, mappable())))
            scoring += time.perf_counter() - scoring0
        if on_step is not None:
            on_step(explorer.steps, decision)
        if decision.complete or decision.target_node is None:
            break
        driven0 = sim.distance_travelled
        reached = _follow_with_tracking(
            sim, explorer, config, decision.path, true_path, keyframe_truth
        )
        travel_m += sim.distance_travelled - driven0  # driven, also when blocked part way
        movements += 1
        if not reached:
            explorer.report_unreachable()
    scoring0 = time.perf_counter()
    reachable = mappable()
    final_map = _scored_map(explorer, gt, start)
    final_coverage = _coverage_of(final_map, config, gt, reachable)
    if coverage_every:
        curve.append((travel_m, final_coverage))
    stats = explorer.stats()
    summary = {
        'completed': bool(decision.complete),
        'strategy': config.explore.strategy,
        'travel_distance_cells': travel_m / config.grid.resolution,
        'travel_distance_m': travel_m,
        'movements': movements,
        'nodes': int(stats['nodes']),
        'active_nodes': int(stats['active_nodes']),
        'accidental_loop_closings': int(stats['accidental_loop_closings']),
        'induced_loop_closings': int(stats['induced_loop_closings']),
        'false_loop_closings': _false_loop_closings(explorer, node_truth, true_at_step,
                                                    keyframe_truth),
        'local_maps_final': int(stats['local_maps']),
        'local_maps_per_step': list(explorer.local_maps_per_step),
        'coverage': final_coverage,
        'map_iou': float(
            metrics.map_iou(final_map, np.zeros(3), gt, config.grid.free_probability)
        ),
        'node_pose_error_m_median': _node_pose_error(explorer, node_truth, start),
        'unreachable_targets': int(stats['unreachable_targets']),
        'decisions': explorer.steps,
        'decision_time_ms_median': float(np.median(decision_ms)) if decision_ms else 0.0,
        'sim_time_s': float(sim.time),
    }
    scoring += time.perf_counter() - scoring0
    return RunResult(
        summary, explorer, np.array(true_path), curve, start, node_truth, scoring,
        ground_truth=gt, config=config, mappable=reachable,
        scan_truth=node_truth | keyframe_truth, online_pose_errors=online_errors,
        stop_reason=decision.reason,
    )


@contextlib.contextmanager
def _mappable_cells(
    gt: GroundTruthMap, start: NDArray[np.float64], config: ExplorerConfig
) -> Iterator[Callable[[], NDArray[np.bool_]]]:
    """Yield a function returning ``metrics.mappable_free(gt, start, config)``.

    Where the run may use more than one process (``refine.workers``, as the refinement's
    matching does), the cells are computed in another process while the robot explores: 1.2 s
    of the hall's scoring, which ran before the exploration on a core that then idled. Else,
    or when that process cannot start or dies, they are computed here when asked for. An
    error of the computation itself is raised as it would be here. The process is started by
    ``spawn``, not forked from the refinement's server (``processes.worker_context``): that
    server, started with the explorer a moment before, answers only once it has imported
    numpy, scipy and kiss-icp, and this process waited 0.5 s for it.
    """
    executor: concurrent.futures.ProcessPoolExecutor | None = None
    future: concurrent.futures.Future | None = None
    if processes.worker_count(config.refine.workers) > 1:
        try:
            executor = concurrent.futures.ProcessPoolExecutor(
                max_workers=1, mp_context=multiprocessing.get_context('spawn'),
                initializer=processes.leave_interrupts_to_parent,
            )
            with processes.main_script_hidden():  # the process starts here
                future = executor.submit(metrics.mappable_free, gt, start, config)
        except (OSError, RuntimeError) as exc:
            LOG.warning('scoring in another process did not start (%s); scoring here', exc)

    def cells() -> NDArray[np.bool_]:
        if future is not None:
            try:
                return future.result()
            except (OSError, concurrent.futures.process.BrokenProcessPool) as exc:
                LOG.warning('scoring in another process failed (%s); scoring here', exc)
        return metrics.mappable_free(gt, start, config)

    try:
        yield functools.cache(cells)
    finally:
        if executor is not None:
            executor.shutdown(cancel_futures=True)


def _follow_with_tracking(
    sim: Simulator,
    explorer: Explorer,
    config: ExplorerConfig,
    path: NDArray[np.float64],
    true_path: list[NDArray[np.float64]],
    keyframe_truth: dict[int, NDArray[np.float64]],
) -> bool:
    """Drive ``path`` (odometry frame) piece by piece, localizing between pieces.

    Each piece is ``refine.keyframe_spacing`` long; each localization keeps a keyframe.

    ``Explorer.track`` returns the whole plan re-expressed in the odometry frame; the robot goes
    on from the waypoint it has reached (``done`` counts them), so every piece moves it forward.
    The true pose of each keyframe ``track`` keeps goes into ``keyframe_truth``.
    """
    current = path
    done = 0
    while True:
        piece, rest = split_path(current[done:], config.refine.keyframe_spacing)
        follow = sim.follow_path(piece, max_time=MAX_LEG_TIME)
        true_path.append(sim.true_pose[:2].copy())
        if follow.blocked or not follow.reached:
            return False
        if len(rest) == 0:
            return True
        done += len(piece) - 1
        corrected = explorer.track(observe(sim, config))
        if explorer.keyframe_count and -explorer.keyframe_count not in keyframe_truth:
            keyframe_truth[-explorer.keyframe_count] = sim.true_pose.copy()
        if corrected is not None and len(corrected) == len(current):
            current = corrected


def split_path(
    path: NDArray[np.float64], length: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Split ``(K, 2)`` waypoints after ``length`` [m] of arc: ``(piece, rest)``.

    The piece ends at the first waypoint past ``length`` (and has at least two waypoints);
    ``rest`` starts there (empty when the piece is the whole path).
    """
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    k = max(int(np.searchsorted(arc, length)), 1)
    if k >= len(path) - 1:
        return path, path[:0]
    return path[: k + 1], path[k:]


def _scored_map(explorer: Explorer, gt: GroundTruthMap, start, poses=None) -> LocalGrid:
    """The explorer's map drawn on the ground truth's lattice (its frame placed at ``start``).

    ``poses`` (3,) in the root frame replace the nodes' estimates (``Explorer.render_map``).
    """
    return explorer.render_map(start, like=metrics.ground_truth_grid(gt), poses=poses)


def _coverage(explorer, config, gt, start, reachable, poses=None) -> float:
    return _coverage_of(_scored_map(explorer, gt, start, poses), config, gt, reachable)


def _coverage_of(scored: LocalGrid, config, gt, reachable) -> float:
    return float(metrics.coverage(scored, np.zeros(3), gt, reachable,
                                  config.grid.free_probability))


def _true_pose_coverage(explorer, config, gt, start, reachable, node_truth) -> float:
    """Coverage of the visited nodes' and keyframes' scans drawn at their true poses (NaN
    without nodes)."""
    if config.explore.strategy == 'nearest' or not node_truth:
        return float('nan')
    return _coverage(explorer, config, gt, start, reachable,
                     poses=_in_map_frame(start, node_truth))


def _in_map_frame(start, truth) -> dict[int, NDArray[np.float64]]:
    """World poses (3,) of nodes and keyframes in the map frame (placed at ``start`` (3,))."""
    return {n: relative(start, pose) for n, pose in truth.items()}


def _online_pose_error(
    explorer: Explorer, obs: Observation, start: NDArray[np.float64], truth: NDArray[np.float64]
) -> float:
    """How far [m] the robot's position as the explorer estimates it after a step (its map
    frame placed at ``start``) lies from ``truth``, the robot's true pose (3,).

    This is the estimate the explorer plans and localizes with while exploring, before the
    final refinement; ``node_pose_error_m_median`` scores the nodes after it.
    """
    in_map = relative(explorer.map_to_odom(), obs.odom_pose)
    return float(np.hypot(*(compose(start, in_map)[:2] - truth[:2])))


def _node_pose_error(explorer: Explorer, node_truth, start) -> float:
    """Median distance [m] between estimated and true node positions (map frame)."""
    poses = explorer.node_poses()
    errors = [
        float(np.hypot(*(poses[n][:2] - relative(start, truth)[:2])))
        for n, truth in node_truth.items() if n in poses
    ]
    return float(np.median(errors)) if errors else 0.0


def _false_loop_closings(explorer: Explorer, node_truth, true_at_step, keyframe_truth) -> int:
    """Count loop closings whose observation disagrees with the ground truth."""
    count = 0
    for closure in explorer.loop_closures:
        if closure.keyframe is not None:  # the keyframe's pose in node ``node``
            if closure.node not in node_truth or closure.keyframe not in keyframe_truth:
                continue
            truth = relative(node_truth[closure.node], keyframe_truth[closure.keyframe])
        elif closure.kind == 'final':  # two stored clouds: node ``current`` in node ``node``
            if closure.node not in node_truth or closure.current not in node_truth:
                continue
            truth = relative(node_truth[closure.node], node_truth[closure.current])
        elif closure.node not in node_truth or closure.step not in true_at_step:
            continue
        else:
            truth = relative(node_truth[closure.node], true_at_step[closure.step])
        err_t = float(np.hypot(*(closure.z[:2] - truth[:2])))
        err_r = abs(float(wrap_angle(closure.z[2] - truth[2])))
        if err_t > FALSE_LOOP_TRANSLATION or err_r > FALSE_LOOP_ROTATION:
            LOG.warning('false loop closing at node %d: off by %.2f m, %.1f deg',
                        closure.node, err_t, np.rad2deg(err_r))
            count += 1
    return count
