"""The ``Explorer`` facade: one decision step per arrival at a node (Fig. 2).

``Explorer.step(observation)`` is what the headless simulator, the ROS node and the bag replay all
call. At each arrival it (1) registers the visit: the actual edge ``Edge+`` from the node the robot
left, the local grid and the point cloud of a new node; (2) finds frontiers on the local map that
are frontiers on the map merged with the parent's and previous node's maps too (Fig. 1), groups
them with the polar histogram and adds one child node per group, with ``Edge-`` to the parent and
between siblings; (3) detects loop closing (accidental: histogram search + ICP over all stored
clouds; induced: on a planned return to the parent, ICP against the parent's cloud), corrects the
actual edges around the loop with the IEKF (eq. 4) and merges the loop nodes' local maps; (4)
marks children that now lie in known space as explored (eq. 5); (5) chooses the next target with
the configured strategy (BFS, DFS, or the nearest-frontier baseline) and plans a path to it over
the local maps along the tree's edges.

A caller that could not drive to a target says so with ``report_unreachable``; a target blocked
twice is given up. When the approaches keep being blocked with the robot on one spot
(``STUCK_BLOCKS``), the explorer stops with the reason ``stuck`` and ``complete`` false rather
than give up every target in turn and call that complete; the next ``step`` (the robot freed)
goes on with the same tree.

Frames: every visited node has its own frame, the robot's pose when it first arrived there. The
explorer keeps the robot's pose in the current node's frame (``robot_in_node``), moved by the
odometry between steps. Poses of nodes in the root's frame are composed from the actual edges
(preferring corrected, low-covariance ones). Paths handed out are in the odometry frame of the
observation, so a follower can track them with odometry alone.
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import logging
import math
import time
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from frontier_tree_explorer.core import frontiers as fr
from frontier_tree_explorer.core import planning, pose_graph, processes
from frontier_tree_explorer.core import scan_matching as sm
from frontier_tree_explorer.core.config import ExplorerConfig
from frontier_tree_explorer.core.errors import ScanMatchError
from frontier_tree_explorer.core.geometry import (
    as_pose,
    compose,
    inverse,
    relative,
    transform_points,
    wrap_angle,
)
from frontier_tree_explorer.core.grid import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    LocalGrid,
    beam_cells,
    free_side,
    merge_grids,
    visible_unknown,
)
from frontier_tree_explorer.core.iekf import correct_loop
from frontier_tree_explorer.core.odometry import edge_covariance
from frontier_tree_explorer.core.strategies import (
    TargetChoice,
    get_strategy,
    select_bfs,
    select_nearest_frontier,
)
from frontier_tree_explorer.core.tree import FrontierTree

LOG = logging.getLogger(__name__)

# A new frontier group whose representative lies this close to a node that is still unexplored
# is the same frontier seen again: it is not registered twice [m].
DUPLICATE_NODE_DISTANCE = 1.0
# A* first searches a window around start and goal of this margin; the whole grid only if that
# fails (paths between nearby nodes rarely leave such a window) [m].
PLAN_WINDOW_MARGIN = 3.0
# Replay: the robot counts as arrived at a stored node within this distance of it [m].
PASSIVE_ARRIVAL_DISTANCE = 1.0
# Paths keep this much more clearance than the inflation where there is room (clearance_cost) [m].
PATH_COMFORT_CLEARANCE = 0.25
# Around the robot, a path may use every cell where the robot's body fits (relax_around) [m].
START_RELAX = 0.6
# Before declaring completion the explorer looks for frontiers left on the merged maps at most
# this many times (final_sweep): the tree alone can lose one to a drifted or unreachable node.
MAX_FINAL_SWEEPS = 5
# A target the robot was blocked on is tried again this many times (from the relocalized pose)
# before it is marked unreachable: a bump is more often drift than a wall in the way.
BLOCKED_RETRIES = 1
# After a bump next to an obstacle the robot first backs out this far [m], keeping this much
# more than its radius from every scan point (planning.escape_point) [m].
ESCAPE_LENGTH = 0.4
ESCAPE_MARGIN = 0.03
# After a bump, the scan points within this much more than the robot's radius become obstacles
# for planning (``_remember_bump``) [m]: the wall it hit, where the robot believes it is.
BUMP_REACH = 0.25
# The final sweep gives a frontier left on the merged maps a node only where the robot can stand
# this near it through free space (``frontiers.standing_place``) [m].
SWEEP_REACH = 1.5
# This many targets in a row without a path in one decision means the robot's own spot is
# hemmed in, not that the targets are unreachable (``_decide``).
STUCK_FAILURES = 3
# The robot is stuck when this many approaches in a row were blocked with the robot never more
# than STUCK_RADIUS [m] from where the first of them began (``_MotionWatch``): it cannot move,
# and giving up every target in turn would end in a "complete" that is not one (nav2_depot
# start 6 before the simulator's collision fix: 30 targets given up from one spot, coverage 0.77).
STUCK_BLOCKS = 3
STUCK_RADIUS = 0.1
# Localization accepts a correction beyond ``loop_closing.max_tracking_*`` (up to the loop
# closing's tolerances) only when its match explains ``min_matching_ratio`` of the scan and the
# localization right before it asked for the same correction, within these [m] and [rad]
# (``_track_on_map``): parts of one merged map can lie farther apart than drift.
CONFIRM_TRANSLATION = 0.15
CONFIRM_ROTATION = 0.05
# ... and only on a map the robot has localized on this many times in a row, each match within
# the tracking gate and pinning both directions: then it is the map's parts lying apart, not
# drift that a loop closing should correct.
LOCALIZED_MATCHES = 3
# Localization needs at least this share of the scan's points on cells the map knows.
MIN_KNOWN_SHARE = 0.3
# A direction whose normal information is below this share of the largest is not pinned down
# by the scan (a corridor's length): localization leaves the position along it alone.
DEGENERATE_RATIO = 0.1
# Beams of the scan whose unknown cells a target could still see (``_little_to_see``): 0.5
# degree, 7 cm apart at 8 m
VIEW_BEAMS = 720
# BFS closes a parent's loop from a keyframe of its children taken this near the parent [m]
# (``Explorer._induce_from_keyframe``), trying this many, nearest first
INDUCE_KEYFRAME_RADIUS = 3.0
INDUCE_KEYFRAME_TRIES = 3


@dataclasses.dataclass
class Observation:
    """What the robot senses on arrival: one 360 degree cloud and the odometry pose."""

    cloud: NDArray[np.float64]  # (N, 2) points in the robot frame [m]
    free_endpoints: NDArray[np.float64]  # (M, 2) max-range beam ends in the robot frame [m]
    odom_pose: NDArray[np.float64]  # (3,) robot pose in the odometry frame
    stamp: float = 0.0  # [s]
    passive: bool = False  # replay: the robot did not follow the explorer's decisions


@dataclasses.dataclass
class LoopClosure:
    """One accepted loop closing: the revisited ``node`` and the observation ``z``."""

    kind: str  # 'accidental' | 'induced' | 'final' (``_join_maps``)
    node: int  # the revisited node i
    current: int  # the node the robot had just reached (i'), or came from (induced); final: j
    z: NDArray[np.float64]  # (3,) robot pose (final: node j) in node i's frame, scan matching
    matching_ratio: float
    step: int
    residual_before: NDArray[np.float64]  # (3,) h(tr) of eq. 4 before the IEKF update
    # induced from this keyframe (``_induce_from_keyframe``); ``z`` is then the keyframe's pose
    keyframe: int | None = None


@dataclasses.dataclass
class Decision:
    """The explorer's answer to one step."""

    complete: bool
    target_node: int | None
    reason: str  # the strategy's reason, 'complete', 'max_steps', 'stuck', ...
    path: NDArray[np.float64]  # (K, 2) waypoints in the odometry frame [m]
    goal_pose: NDArray[np.float64] | None  # (3,) target pose in the odometry frame
    path_length_m: float  # A* length of the planned path [m]
    current_node: int | None
    new_nodes: list[int]
    loop_closure: LoopClosure | None
    decision_time_ms: float


@dataclasses.dataclass
class _MotionWatch:
    """Counts the blocked approaches in a row that left the robot where the first one began."""

    blocks: int = 0
    anchor: NDArray[np.float64] | None = None  # (2,) odometry position where they began [m]
    # the targets given up after these approaches (node ids, or the nearest-frontier goals)
    given_up: list[int | NDArray[np.float64]] = dataclasses.field(default_factory=list)

    def update(self, odom_pose: NDArray[np.float64], blocked: bool) -> bool:
        """Register an arrival after an approach (``blocked``: it was); True when stuck."""
        here = np.asarray(odom_pose, dtype=float)[:2].copy()
        moved = self.anchor is None or math.dist(here, self.anchor) > STUCK_RADIUS
        if not blocked or moved:
            self.blocks, self.anchor = 0, here
            self.given_up = []
        else:
            self.blocks += 1
        return self.blocks >= STUCK_BLOCKS


@dataclasses.dataclass
class _Keyframe:
    """A scan taken while tracking between nodes, kept for the final refinement."""

    node: int  # the current node when it was taken
    in_node: NDArray[np.float64]  # (3,) the robot's pose in that node's frame (tracked)
    cloud: NDArray[np.float64]  # (N, 2) points in the robot frame [m]
    free_endpoints: NDArray[np.float64]  # (M, 2) max-range beam ends in the robot frame [m]


@dataclasses.dataclass(frozen=True)
class _RefinementGraph:
    """What the refinement matches and solves (``Explorer._refinement_graph``)."""

    nodes: dict[int, NDArray[np.float64]]  # visited nodes' poses (3,) in the root frame
    keyframes: dict[int, NDArray[np.float64]]  # keyframes' (ids -(k + 1)) poses (3,)
    clouds: dict[int, NDArray[np.float64]]  # (N, 2) of each node and keyframe, its frame [m]
    free_ends: dict[int, NDArray[np.float64] | None]  # (M, 2) max-range beam ends
    links: list[tuple[int, int, NDArray[np.float64]]]  # odometry links (a, b, b in a)
    pairs: list[tuple[int, int]]  # the pairs to match, (lower id, higher id)


@dataclasses.dataclass
class PinnedMatch(sm.MatchResult):
    """A match as the explorer accepts it (``Explorer._match_points``): ``transform`` is ICP's
    correction kept to the directions the match pins down (``constrained_correction``)."""

    raw_transform: NDArray[np.float64] = dataclasses.field(  # (3,) ICP's own answer
        default_factory=lambda: np.zeros(3))
    pinned_directions: int = 2  # how many translation directions the match pins (0-2)


@dataclasses.dataclass
class _Plan:
    points: NDArray[np.float64]  # (K, 2) in the current node's frame [m]
    length_m: float


class Explorer:
    """Local map-based exploration with a frontier tree (Ryu & Chung 2015)."""

    def __init__(self, config: ExplorerConfig | None = None) -> None:
        """Create an explorer with ``config`` (the defaults when None)."""
        self.config = config or ExplorerConfig()
        self.tree = FrontierTree()
        self.loop_closures: list[LoopClosure] = []
        self.induced_failures = 0
        self.unreachable_targets = 0
        # after the final refinement: the largest whitened residual of an actual edge or
        # odometry link [standard deviations]
        self.largest_edge_residual = 0.0
        self.local_maps_per_step: list[int] = []
        self.steps = 0
        self.complete = False
        self._grids: dict[int, LocalGrid] = {}
        self._histograms: dict[int, NDArray[np.float64]] = {}
        self._current: int | None = None
        self._robot_in_node = np.zeros(3)
        self._odom_at_step: NDArray[np.float64] | None = None
        self._target: TargetChoice | None = None
        self._planned_length = 0.0
        self._plan_points: NDArray[np.float64] | None = None  # (K, 2), current node frame
        self._blocked = False
        self._blocked_attempts: dict[int, int] = {}
        self._motion = _MotionWatch()
        self._last_blocked = False  # report_unreachable since the last step (every strategy)
        # scan points next to the robot when it bumped: (node, (K, 2) points in its frame)
        self._bumps: list[tuple[int, NDArray[np.float64]]] = []
        self._sweeps = 0
        # targets given up without a path in a decision where STUCK_FAILURES or more had none
        # (the robot's spot, not the targets), tried once more when nothing else is left; and
        # those tried again already (``_decide``)
        self._retry_later: list[int] = []
        self._retried: set[int] = set()
        self._pose_cache: dict[int, NDArray[np.float64]] | None = None
        self._traversable_cache: dict[int, tuple[NDArray, NDArray, NDArray]] = {}
        self._occupied_cache: dict[int, NDArray[np.float64]] = {}
        self._states_cache: dict[int, NDArray[np.int8]] = {}
        self._beams_cache: tuple[tuple[float, float], tuple] | None = None
        # the frontier cell (2,) each child stands for, in its parent's frame [m]: eq. 5 is
        # evaluated there, since the node itself stands off inside free space
        self._frontier_points: dict[int, NDArray[np.float64]] = {}
        # each visited node's max-range beam ends (M, 2) in its frame [m] (None: not used)
        self._free_ends: dict[int, NDArray[np.float64] | None] = {}
        self._global_cache: tuple[tuple[int, int, int, bool, int], LocalGrid] | None = None
        # visited nodes' poses (3,) in the root frame after the final refinement (pose_graph)
        self._refined: dict[int, NDArray[np.float64]] | None = None
        self._refined_keyframes: dict[int, NDArray[np.float64]] | None = None  # and keyframes'
        # each actual edge (transform, covariance) as made on arrival, before any IEKF update
        self._arrival_edges: dict[tuple[int, int], tuple[NDArray, NDArray]] = {}
        # the refinement's keyframes (``track``), keyframe k has the pose-graph id -(k + 1);
        # odometry links (a, b, pose of b in a) between consecutive keyframes and first visits,
        # and the last of them with its odometry pose
        self._keyframes: list[_Keyframe] = []
        self._odometry_links: list[tuple[int, int, NDArray[np.float64]]] = []
        self._chain_tail: tuple[int, NDArray[np.float64]] | None = None
        # the root-frame correction (3,) the last localization found beyond the tracking gate,
        # for the next one to confirm; the map the last accepted ones were on, and how many in a
        # row (``_track_on_map``)
        self._pending_correction: NDArray[np.float64] | None = None
        self._localized_on: tuple[int | None, int] = (None, 0)
        strategy = self.config.explore.strategy
        self._strategy = None if strategy == 'nearest' else get_strategy(strategy)
        if strategy == 'bfs':
            self._strategy = functools.partial(
                select_bfs, fallback=self.config.explore.bfs_fallback
            )
        self._nearest = _NearestFrontier(self.config) if self._strategy is None else None
        refine = self.config.refine
        parallel = processes.worker_count(refine.workers) > 1
        self._ahead: pose_graph.MatchAhead | None = None
        if self._nearest is None and refine.enabled and parallel:
            # the final map's matching processes then start at once (``MatchWorkers``)
            processes.start_process_server()
            if refine.match_ahead:
                self._ahead = pose_graph.MatchAhead(pose_graph.MatchSettings(
                    refine, self.config.loop_closing.correspondence_distance))

    # ------------------------------------------------------------------ public API

    def step(self, obs: Observation) -> Decision:
        """Register the arrival described by ``obs`` and return the next target and path."""
        t0 = time.perf_counter()
        self.steps += 1
        self._refined = None  # refined for a map drawn before this step: stale now
        self._refined_keyframes = None
        if self.steps > self.config.explore.max_steps:
            LOG.warning('stopping: %d decision steps reached', self.config.explore.max_steps)
            if self._nearest is None:
                self._refine()
                self.close()
            return self._finish('max_steps', t0, complete=False, obs=obs)
        blocked, self._last_blocked = self._last_blocked, False
        if self._motion.update(obs.odom_pose, blocked):
            LOG.error('stopping: the robot is stuck (%d approaches in a row blocked within '
                      '%.2f m of one spot)', self._motion.blocks, STUCK_RADIUS)
            self._reopen_given_up()
            self.finish_map()  # the map drawn now is refined; its processes stay for a resume
            return self._finish('stuck', t0, complete=False, obs=obs)
        if self._nearest is not None:
            decision = self._nearest.step(obs, t0)
            self.local_maps_per_step.append(1)
            self.complete = decision.complete
            return decision
        closure, new_nodes = self._register_arrival(obs)
        self._odom_at_step = np.asarray(obs.odom_pose, dtype=float).copy()
        escape = None
        if self._blocked:
            escape = self._escape(obs)
            self._remember_bump(obs)
        self._blocked = False
        self.local_maps_per_step.append(len(self.tree.maps))
        self._match_ahead()
        return self._decide(obs, t0, closure, new_nodes, escape)

    def track(self, obs: Observation) -> NDArray[np.float64] | None:
        """Localize the moving robot on the nearest visited node; return the corrected path.

        Call it every metre or two while following a path: the cloud is matched against the
        stored cloud of the visited node nearest to the odometry estimate, and an accepted match
        replaces that estimate. The returned ``(K, 2)`` path is the plan re-expressed in the
        odometry frame (None when nothing was corrected). Odometry drift over a long path would
        otherwise put the robot into door frames the map shows correctly.
        """
        if self._nearest is not None or self._current is None or self._odom_at_step is None:
            return None
        cloud = np.asarray(obs.cloud, dtype=float).reshape(-1, 2)
        est = self._odometry_estimate(obs)
        corrected = self._localize(cloud, est)
        self._add_keyframe(obs, cloud, corrected)
        if corrected is est or self._plan_points is None:
            return None
        self._robot_in_node = corrected
        self._odom_at_step = np.asarray(obs.odom_pose, dtype=float).copy()
        odom_from_node = compose(obs.odom_pose, inverse(corrected))
        return transform_points(odom_from_node, self._plan_points)

    def _odometry_estimate(self, obs: Observation) -> NDArray[np.float64]:
        """The robot's pose (3,) in the current node's frame: odometry since the last step."""
        assert self._odom_at_step is not None
        return compose(self._robot_in_node, relative(self._odom_at_step, obs.odom_pose))

    def add_keyframe(self, obs: Observation) -> None:
        """Keep a scan taken on the way between nodes for the final refinement (``_refine``).

        For a caller that drives without ``track`` (the ROS node): the scan is placed at the
        odometry estimate since the last step, no localization; ``track`` keeps its own scans.
        """
        if self._nearest is not None or self._current is None or self._odom_at_step is None:
            return
        cloud = np.asarray(obs.cloud, dtype=float).reshape(-1, 2)
        est = self._odometry_estimate(obs)
        self._add_keyframe(obs, cloud, est)

    def _add_keyframe(
        self, obs: Observation, cloud: NDArray[np.float64], in_node: NDArray[np.float64]
    ) -> None:
        """Keep a tracking scan for the refinement (``refine.keyframe_node_matches`` > 0).

        It is linked to the previous keyframe or first-visited node by odometry: between nodes
        5-10 m apart the scans taken on the way share far more with each node, and with the
        scans of other passes, than the two nodes share with each other (``_refine``).
        """
        refine = self.config.refine
        if not refine.enabled or refine.keyframe_node_matches == 0 or self._current is None:
            return
        kid = -(len(self._keyframes) + 1)
        ends = np.asarray(obs.free_endpoints, dtype=float).reshape(-1, 2)
        self._keyframes.append(_Keyframe(self._current, np.asarray(in_node, dtype=float).copy(),
                                         cloud.copy(), ends.copy()))
        odom = np.asarray(obs.odom_pose, dtype=float)
        if self._chain_tail is None:
            self._odometry_links.append((self._current, kid, self._keyframes[-1].in_node))
        else:
            tail, tail_odom = self._chain_tail
            self._odometry_links.append((tail, kid, relative(tail_odom, odom)))
        self._chain_tail = (kid, odom.copy())

    def _link_first_visit(self, node: int, odom_pose: NDArray[np.float64]) -> None:
        """A first visit continues the keyframes' odometry chain (``_add_keyframe``)."""
        odom = np.asarray(odom_pose, dtype=float)
        if self._chain_tail is not None and self._chain_tail[0] < 0:
            tail, tail_odom = self._chain_tail
            self._odometry_links.append((tail, node, relative(tail_odom, odom)))
        self._chain_tail = (node, odom.copy())

    def report_unreachable(self) -> None:
        """Tell the explorer the robot could not reach the last target (blocked on approach)."""
        self._last_blocked = True
        if self._nearest is not None:
            goal = self._nearest.report_unreachable()
            if goal is not None:
                self._motion.given_up.append(goal)
            self.unreachable_targets = self._nearest.unreachable
            return
        if self._target is not None:
            target = self._target.node
            self._blocked_attempts[target] = self._blocked_attempts.get(target, 0) + 1
            if self._target.revisit:
                self.tree.mark_induced_attempt(target)
            elif self._blocked_attempts[target] > BLOCKED_RETRIES:
                self.tree.mark_explored(target, 'unreachable')
                self.unreachable_targets += 1
                self._motion.given_up.append(target)
                LOG.info('node %d marked unreachable (blocked on approach)', target)
        self._blocked = True

    def _reopen_given_up(self) -> None:
        """The targets given up on a stuck robot's approaches were not unreachable: reopen them."""
        for item in self._motion.given_up:
            if self._nearest is not None:
                self._nearest.forgive(item)
                self.unreachable_targets = self._nearest.unreachable
            elif self.tree.nodes[item].explored_reason == 'unreachable':  # not known since
                self.tree.reopen(item)
                self._blocked_attempts.pop(item, None)
                self.unreachable_targets -= 1
        if self._motion.given_up:
            LOG.info('%d target(s) given up on the approaches from that spot are open again',
                     len(self._motion.given_up))
        self._motion.given_up = []

    def node_poses(self) -> dict[int, NDArray[np.float64]]:
        """Return the estimated pose (3,) of every node in the root node's frame."""
        if self._nearest is not None:
            return self._nearest.goal_poses()
        return self._final_poses()

    def global_map(self) -> LocalGrid:
        """Return the map of everything seen, in the root node's frame (cropped to known cells).

        Rendered again from every visited node's cloud at the node's pose from the (IEKF-
        corrected) actual edges, one grid in the root frame: the paper's map after its edges were
        corrected, without the half-cell jitter that resampling local maps into one frame adds
        at every wall; after the final refinement (``finish_map``) at the refined poses, with the
        keyframes' clouds (``track``) too. Cached until the next step.
        """
        if self._nearest is not None:
            return self._nearest.grid
        key = (self.steps, len(self.loop_closures), len(self._free_ends), self._refined is None,
               len(self._keyframes))
        if self._global_cache is None or self._global_cache[0] != key:
            self._global_cache = (key, self.render_map().crop_to_known())
        return self._global_cache[1]

    def render_map(
        self,
        root_pose: ArrayLike | None = None,
        like: LocalGrid | None = None,
        poses: Mapping[int, NDArray[np.float64]] | None = None,
    ) -> LocalGrid:
        """Ray-cast every visited node's and keyframe's cloud into one grid at corrected poses.

        ``root_pose`` (3,) places the root node's frame in the output frame (identity when
        None); ``like`` gives the output lattice (its resolution, origin and shape), else the
        grid spans every node's sensor range at ``grid.resolution``. Drawing on a given lattice
        (a ground truth's, for scoring) avoids resampling a map from one lattice to another,
        which moves walls by up to half a cell. ``poses`` (3,) in the root frame replace the
        estimates (the simulator's true poses: the map the same scans make without pose
        errors); then only the nodes and keyframes (id -(k + 1) for the k-th, ``keyframe_count``)
        in it are drawn. Without ``poses`` the keyframes are drawn once refined: during the
        exploration the map (and the final sweep's frontiers, ``_final_sweep``) is the nodes'.
        The nearest-frontier baseline keeps no nodes and ignores them.
        """
        if self._nearest is not None:
            return self._nearest.render_map(root_pose, like)
        place = np.zeros(3) if root_pose is None else as_pose(root_pose)
        if poses is None:
            poses = self._final_poses() | (self._refined_keyframes or {})
        visited = [n for n in sorted(self._free_ends) if n in poses]
        keyframes = [k for k in range(-1, -len(self._keyframes) - 1, -1) if k in poses]
        return render_scans(
            [compose(place, poses[n]) for n in visited + keyframes],
            [self.tree.nodes[n].cloud for n in visited]
            + [self._keyframes[-k - 1].cloud for k in keyframes],
            [self._free_ends[n] for n in visited]
            + [self._keyframes[-k - 1].free_endpoints for k in keyframes],
            self.config, like,
        )

    @property
    def keyframe_count(self) -> int:
        """How many keyframes (``track``'s scans) the refinement and the map hold."""
        return len(self._keyframes)

    def _keyframe_estimates(self) -> dict[int, NDArray[np.float64]]:
        """Root-frame keyframe poses on their nodes' (IEKF-corrected) poses."""
        poses = self._poses()
        return {-(k + 1): compose(poses[kf.node], kf.in_node)
                for k, kf in enumerate(self._keyframes) if kf.node in poses}

    def _final_poses(self) -> dict[int, NDArray[np.float64]]:
        """Root-frame poses, the refined ones (``_refine``) in place once exploration ended."""
        poses = dict(self._poses())
        if self._refined is not None:
            poses.update(self._refined)
        return poses

    def finish_map(self) -> None:
        """Refine the node poses for the map drawn next (``pose_graph``; ``refine.enabled``).

        Called by the explorer itself when exploration is complete; call it at the end of a
        replay or before saving a map mid-run. The next ``step`` drops the refinement again.
        """
        if self._nearest is None:
            self._refine()

    def _refine(self) -> None:
        """Pose-graph refinement of the visited nodes for the final map (``pose_graph``).

        The graph holds the visited nodes and the keyframes (``_add_keyframe``): every two nodes
        closer than ``refine.max_pair_distance`` are matched, and each keyframe with its nearest
        nodes and keyframes (``pose_graph.keyframe_pairs``); the tree's actual edges as made on
        arrival and the keyframes' odometry links join them. On the hall (start 3) the nodes
        alone left the final map 9 cm (median) off the truth, the matches between nodes 8-10 m
        apart holding whole wings in place; with keyframes, 4 cm. ``refine.rounds`` times: the
        pairs matched again from the last round's poses, and the graph solved again from them:
        solved from the IEKF's poses instead, lab_a start 8 (IEKF nodes up to 1.3 m off, the
        first round's 1 cm) fell into a wrong minimum in the second round (0.5 m off).
        """
        cfg = self.config
        if not cfg.refine.enabled or self.tree.root is None:
            return
        graph = self._refinement_graph(loops=True)
        nodes, keyframes = graph.nodes, graph.keyframes
        everything = nodes | keyframes
        edges = {
            (a, b): e for (a, b), e in self._arrival_edges.items() if a in nodes and b in nodes
        }
        odometry = {
            (a, b): (z, edge_covariance(z, float(np.hypot(z[0], z[1])), abs(float(z[2])),
                                        cfg.odometry_noise))
            for a, b, z in graph.links
        }
        tree_edges = pose_graph.edge_constraints(edges | odometry)
        scans = pose_graph.ScanSet(graph.clouds, graph.free_ends)
        settings = pose_graph.MatchSettings(cfg.refine, cfg.loop_closing.correspondence_distance)
        count = processes.worker_count(cfg.refine.workers)
        # the pairs matched while exploring (``_match_ahead``): the first round matches the
        # ones that moved since
        memory = pose_graph.MatchMemory() if self._ahead is None else self._ahead.memory()
        refined = everything
        # the match-ahead process holds every scan's features: it and this process match the
        # pairs instead of new processes (``pose_graph.SharedMatching``)
        workers = (
            pose_graph.SharedMatching(self._ahead, scans, settings)
            if self._ahead is not None and self._ahead.running
            else pose_graph.MatchWorkers(scans, settings, count)
        )
        with workers:
            for _ in range(cfg.refine.rounds):
                # each round's ICP starts from the last round's poses: from the IEKF's, ICP
                # stopped a degree short on pairs 1-2 degrees off (hall start 0, nodes 0-4);
                # the pairs the last solve left where their match put them keep it
                matches = pose_graph.match_constraints(
                    refined, scans, cfg.refine,
                    correspondence_distance=settings.correspondence_distance,
                    pairs=graph.pairs, workers=workers, memory=memory,
                )
                refined, dropped = pose_graph.solve(
                    refined, matches, tree_edges, self.tree.root
                )
        self._refined = {n: refined[n] for n in nodes}
        self._check_edges(refined, tree_edges)
        # a keyframe no match placed is drawn nowhere: odometry alone (the ROS node keeps them
        # untracked) could put its walls into the map a metre off
        matched = {n for c in matches for n in (c.i, c.j)}
        self._refined_keyframes = {k: refined[k] for k in keyframes if k in matched}
        LOG.info('final map refined over %d matches (%d dropped as outliers) of %d nodes and %d '
                 'keyframes (%d of them matched), %d edges and %d odometry links', len(matches),
                 dropped, len(nodes), len(keyframes), len(self._refined_keyframes), len(edges),
                 len(odometry))

    def _check_edges(
        self, refined: Mapping[int, NDArray[np.float64]],
        edges: list[pose_graph.Constraint],
    ) -> None:
        """Log the edges the refined map does not keep (``pose_graph.disagreements``).

        Not a warning: it does not tell a wrong map. On 80 runs of four maps (docs/RESULTS.md,
        fifteenth session) the largest edge residual passed 10 standard deviations on 5, one
        of them a wrong map (ipa_room_segmentation/lab_a DFS start 2, three matches slid 0.6 m
        along a corridor); the other four maps were right (coverage 0.988 to 0.998) and an
        arrival edge was off (lab_d DFS 0: 1.1 m), while 17 of the 18 maps with a wrong shape
        (fitted coverage below 0.99) stayed below 10: median 5.5, against 4.7 on the others.
        """
        norms = pose_graph.residual_norms(refined, edges)
        self.largest_edge_residual = float(norms.max()) if len(norms) else 0.0
        disagreeing = pose_graph.disagreements(refined, edges, norms=norms)
        if not disagreeing:
            return
        worst = disagreeing[0]
        LOG.info(
            'the final map and odometry disagree on %d edges, the most on %d -> %d: %.0f '
            'standard deviations (%.2f m, %.1f degrees)', len(disagreeing), worst.i, worst.j,
            worst.sigmas, worst.offset_m, math.degrees(worst.offset_rad),
        )

    def _refinement_graph(self, *, loops: bool = False) -> _RefinementGraph:
        """The refinement's scans, poses and pairs as the nodes and keyframes stand now.

        With ``loops`` the pairs include ``pose_graph.loop_pairs``: scans within the scanners'
        range that the other pairs and the odometry join only the long way round. On
        explore_bench/loop BFS start 9 the robot reached the last node of the west corridor
        from the south, 6.1 m from the node that saw it first: no pair joined them, the loop
        stayed open in the refinement and the corridor's two halves 6 cm apart across it
        (coverage 0.981; with the pair 0.993). Only for the final refinement: on the hall's 333
        scans finding them takes 20-40 ms, too much for every step's pairs matched ahead, and
        it found one pair there.
        """
        poses = self._poses()
        clouds: dict[int, NDArray[np.float64]] = {
            n: node.cloud for n, node in self.tree.nodes.items()
            if node.visited and node.cloud is not None and n in poses
        }
        nodes = {n: poses[n] for n in clouds}
        keyframes = self._keyframe_estimates()
        free_ends = dict(self._free_ends)
        for kid in keyframes:
            clouds[kid] = self._keyframes[-kid - 1].cloud
            free_ends[kid] = self._keyframes[-kid - 1].free_endpoints
        links = [(a, b, z) for a, b, z in self._odometry_links
                 if (a in nodes or a in keyframes) and (b in nodes or b in keyframes)]
        linked = {(min(a, b), max(a, b)) for a, b, _ in links}
        pairs = pose_graph.close_pairs(nodes, self.config.refine.max_pair_distance)
        pairs += pose_graph.keyframe_pairs(nodes, keyframes, linked, self.config.refine)
        if loops:
            joined = pairs + list(linked) + list(self._arrival_edges)
            pairs += pose_graph.loop_pairs(nodes | keyframes, joined, self.config.scan.max_range)
        return _RefinementGraph(nodes, keyframes, clouds, free_ends, links, pairs)

    def _match_ahead(self) -> None:
        """Hand the refinement's new pairs to the process that matches them while exploring.

        Every step, from the poses after the arrival's loop closing (``pose_graph.MatchAhead``);
        the final refinement then matches only the pairs that moved since. On the hall the
        refinement's first round took 3 of its 4.2 s, with the robot stopped.
        """
        if self._ahead is None or self.tree.root is None:
            return
        graph = self._refinement_graph()
        self._ahead.submit(graph.nodes | graph.keyframes, graph.clouds, graph.free_ends,
                           graph.pairs)

    def close(self) -> None:
        """Stop the processes the explorer started (``refine.match_ahead``); safe to repeat.

        The exploration's end stops them itself; call this when a run is given up before.
        """
        if self._ahead is not None:
            self._ahead.close()

    def __enter__(self) -> Explorer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Leaving a ``with`` block, by its end, an error or an interrupt: ``close``."""
        self.close()

    def map_to_odom(self) -> NDArray[np.float64]:
        """Return the pose (3,) of the root (map) frame in the odometry frame."""
        if self._nearest is not None or self._odom_at_step is None or self._current is None:
            return np.zeros(3)
        odom_from_node = compose(self._odom_at_step, inverse(self._robot_in_node))
        return compose(odom_from_node, inverse(self._poses()[self._current]))

    def stats(self) -> dict[str, float | int | bool]:
        """Return counters for status messages and summaries."""
        if self._nearest is not None:
            return self._nearest.stats() | {'complete': self.complete, 'steps': self.steps}
        tree_stats = self.tree.stats()
        return {
            'nodes': len(self.tree.nodes),
            'active_nodes': sum(1 for n in self.tree.nodes.values() if n.visited),
            'unexplored_nodes': len(self.tree.unexplored_nodes()),
            'accidental_loop_closings': self._count_closures('accidental'),
            'induced_loop_closings': self._count_closures('induced'),
            'induced_failures': self.induced_failures,
            'local_maps': tree_stats.get('local_maps', len(self.tree.maps)),
            'unreachable_targets': self.unreachable_targets,
            'keyframes': self.keyframe_count,
            'steps': self.steps,
            'complete': self.complete,
        }

    @property
    def current_node(self) -> int | None:
        """The node the robot is at (its frame is the one paths are planned in)."""
        return self._current

    # ------------------------------------------------------------------ arrival

    def _register_arrival(self, obs: Observation) -> tuple[LoopClosure | None, list[int]]:
        cloud = np.asarray(obs.cloud, dtype=float).reshape(-1, 2)
        if self._current is None:
            root = self.tree.add_root()
            self._visit_new(root, obs, cloud)
            self._link_first_visit(root, obs.odom_pose)
            return None, self._register_frontiers(root, None)
        est = self._odometry_estimate(obs)
        target = self._target
        if obs.passive:
            target = self._passive_target(est)
        if target is None or self._blocked:
            self._robot_in_node = est
            self._relocalize(cloud)
            return None, []
        if target.revisit:
            return self._arrive_revisit(target.node, cloud, est), []
        return self._arrive_new(target.node, obs, cloud, est)

    def _passive_target(self, est: NDArray[np.float64]) -> TargetChoice | None:
        """Replay: the node the robot has reached, or a new child of the current node here."""
        poses = self._poses()
        here = compose(poses[self._current], est)
        best, best_d = None, PASSIVE_ARRIVAL_DISTANCE
        for nid, pose in poses.items():
            d = float(np.hypot(*(pose[:2] - here[:2])))
            if d < best_d and nid != self._current:
                best, best_d = nid, d
        if best is not None:
            return TargetChoice(node=best, reason='passive', revisit=self.tree.nodes[best].visited)
        child = self.tree.add_child(self._current, est, float(np.hypot(est[0], est[1])))
        self._pose_cache = None
        return TargetChoice(node=child, reason='passive', revisit=False)

    def _relocalize(self, cloud: NDArray[np.float64]) -> None:
        """After a blocked move: correct the robot's pose by matching (see ``_localize``).

        Odometry drift is what makes a robot bump into a door frame on a long path; planning again
        from the drifted estimate would bump again.
        """
        self._robot_in_node = self._localize(cloud, self._robot_in_node, wide=True)

    def _localize(
        self, cloud: NDArray[np.float64], est: NDArray[np.float64], *, wide: bool = False
    ) -> NDArray[np.float64]:
        """Match ``cloud`` against the local map the robot is on; the corrected ``est``.

        ``est`` and the result are robot poses in the current node's frame (``est`` itself when
        no match is accepted). The map is that of the visited node nearest to the estimate (on
        a long path it is no longer the current node's), the reference its occupied cells
        within sensor range, which after merges holds the walls seen from many nodes: more to
        match than one node's cloud. No edge is updated: this is localization, not a loop
        closing. ``wide`` (after a bump, when the estimate is in doubt): the search of a loop
        closing (``match_scans``) within its tolerances, and its matching ratio.
        """
        node = self._current
        poses = self._poses()
        here_root = compose(poses[node], est)
        anchor = self._nearest_visited(here_root[:2])
        guess = relative(poses[anchor], here_root)  # the robot in the anchor node's frame
        if wide:
            self._pending_correction = None
            result = self._match_on_map(anchor, cloud, guess, tracking=False)
            self._localized_on = (None, 0)
        else:
            result = self._track_on_map(anchor, cloud, guess)
        if result is None:
            return est
        return compose(relative(poses[node], poses[anchor]), result.transform)

    def _track_on_map(
        self, anchor: int, cloud: NDArray[np.float64], guess: NDArray[np.float64]
    ) -> PinnedMatch | None:
        """Localization's match on ``anchor``'s map (``_match_on_map``, tracking).

        Within ``max_tracking_*`` of ``guess`` a match is accepted as it is. A larger one, up to
        the loop closing's tolerances and on a ratio of at least ``min_matching_ratio``, only on
        a map the last LOCALIZED_MATCHES accepted matches were on, each pinning both directions,
        and when the localization right before it found the same correction (root frame, within
        CONFIRM_*). One merged map's parts can lie farther apart than odometry drifts between
        two scans: on the hall (DFS start 2) map 97, merged from loops corrected one by one,
        held the rooms around node 160 0.8 m off the corridor at node 197, 5 m away; the robot
        localized on it near 197, every match near 160 then asked for 0.6-0.85 m, each was
        rejected, the robot bumped and gave up 13 targets (coverage 0.964). On a map the robot
        has just come to, a large correction is drift for a loop closing to spread over the
        loop: taken here, the whole loop's error would go into one edge (explore_bench
        loop_with_corridor DFS start 2: 0.63 m onto the root's map as the robot came round,
        coverage 0.990 -> 0.984; loop DFS start 2 after one match on the new map that was
        0.69 m off along a corridor, 0.985 -> 0.978).
        """
        lc = self.config.loop_closing
        wide = (lc.max_translation_correction, lc.max_rotation_correction)
        result = self._match_on_map(anchor, cloud, guess, tracking=True, tolerances=wide)
        pending, self._pending_correction = self._pending_correction, None
        if result is None:
            return None
        map_id = self.tree.nodes[anchor].map_id
        # the gate on ICP's own answer, as for every match: one far off along a corridor is
        # more likely a look-alike than drift, even where only its pinned part would be kept
        if self._within_tracking(guess, result.raw_transform):
            if result.pinned_directions == 2:  # along a corridor it does not tell where it is
                last, count = self._localized_on
                self._localized_on = (map_id, count + 1 if last == map_id else 1)
            return result
        localized = (self._localized_on[0] == map_id
                     and self._localized_on[1] >= LOCALIZED_MATCHES)
        if result.matching_ratio < lc.min_matching_ratio or not localized:
            off = relative(guess, result.raw_transform)
            LOG.info('match rejected: %.2f m, %.2f rad from the estimate',
                     np.hypot(off[0], off[1]), off[2])
            return None
        anchor_pose = self._poses()[anchor]
        correction = compose(compose(anchor_pose, result.transform),
                             inverse(compose(anchor_pose, guess)))
        agrees = pending is not None and (
            np.hypot(*(correction[:2] - pending[:2])) < CONFIRM_TRANSLATION
            and abs(wrap_angle(correction[2] - pending[2])) < CONFIRM_ROTATION
        )
        if agrees:
            LOG.info('localized %.2f m, %.2f rad off the estimate (confirmed by the scan before)',
                     np.hypot(*correction[:2]), correction[2])
            return result
        LOG.info('localization %.2f m, %.2f rad off the estimate: for the next scan to confirm',
                 np.hypot(*correction[:2]), correction[2])
        self._pending_correction = correction
        return None

    def _match_on_map(
        self,
        anchor: int,
        cloud: NDArray[np.float64],
        guess: NDArray[np.float64],
        *,
        tracking: bool,
        tolerances: tuple[float, float] | None = None,
    ) -> PinnedMatch | None:
        """Match ``cloud`` against the walls of ``anchor``'s local map near ``guess``.

        ``guess`` and the result's transform are robot poses in ``anchor``'s frame. The reference
        is the map's occupied cells within sensor range whose free side faces the robot, and the
        ratio the share of the scan's points on known cells that the map explains
        (``_explained``). None when too few walls are in range or no match is accepted.
        """
        rec = self.tree.map_of(anchor)
        anchor_on_map = rec.poses[anchor]
        points, sides = self._occupied_points(rec.id)
        here = compose(anchor_on_map, guess)
        near = np.hypot(*(points - here[:2]).T) < self.config.scan.max_range + 1.0
        # Only the wall faces seen from the robot's side: a thin wall's far face (seen from the
        # other room) would otherwise pull the scan a wall's thickness off.
        facing = near & (np.einsum('ni,ni->n', sides, here[:2] - points) >= 0.0)
        if np.count_nonzero(facing) >= 10:
            near = facing
        if np.count_nonzero(near) < 10:
            return None
        reference = transform_points(inverse(anchor_on_map), points[near])
        known = (rec.grid, self._map_states(rec.id) != UNKNOWN, inverse(anchor_on_map))
        result = self._match_points(reference, cloud, guess, tracking=tracking, known=known,
                                    tolerances=tolerances)
        if result is not None:
            LOG.debug('matched on map %d at node %d (ratio %.2f)', rec.id, anchor,
                      result.matching_ratio)
        return result

    def _nearest_visited(self, xy: NDArray[np.float64]) -> int:
        """The visited node nearest to the root-frame point ``xy`` (2,)."""
        poses = self._poses()
        visited = [n for n, rec in self.tree.nodes.items() if rec.visited and n in poses]
        return min(visited, key=lambda n: float(np.hypot(*(poses[n][:2] - xy))))

    def _explained(
        self,
        transform: NDArray[np.float64],
        reference_tree: cKDTree,
        cloud: NDArray[np.float64],
        known: tuple[LocalGrid, NDArray[np.bool_], NDArray[np.float64]],
    ) -> float:
        """Share of the scan's points on known map cells that lie on a map point (0 if few).

        ``reference_tree`` is the cKDTree of the map's points.

        A scan taken on the edge of the map sees much that the map has not: counting those points
        (as eq. 3 would) rejects good matches exactly where drift is largest.
        """
        grid, known_mask, grid_pose = known
        moved = transform_points(transform, cloud)
        cells = grid.world_to_cell(transform_points(inverse(grid_pose), moved))
        inside = grid.inside(cells)
        on_known = np.zeros(len(moved), dtype=bool)
        on_known[inside] = known_mask[cells[inside, 0], cells[inside, 1]]
        if on_known.sum() < MIN_KNOWN_SHARE * len(moved):
            return 0.0
        dist, _ = reference_tree.query(
            moved[on_known], distance_upper_bound=self.config.loop_closing.correspondence_distance
        )
        return float(np.mean(np.isfinite(dist)))

    def _map_states(self, map_id: int) -> NDArray[np.int8]:
        """The ``(rows, cols)`` cell states of a map (``LocalGrid.states``; cached)."""
        if map_id not in self._states_cache:
            cfg = self.config.grid
            self._states_cache[map_id] = self.tree.maps[map_id].grid.states(
                cfg.free_probability, cfg.occupied_probability
            )
        return self._states_cache[map_id]

    def _occupied_points(self, map_id: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """A map's occupied cells: centres ``(K, 2)`` in its frame [m], free sides ``(K, 2)``.

        The free side (``grid.free_side``) is the direction the wall was seen from (0 when
        seen from both sides); cached per map.
        """
        if map_id not in self._occupied_cache:
            grid = self.tree.maps[map_id].grid
            states = self._map_states(map_id)
            cells = np.argwhere(states == OCCUPIED)
            self._occupied_cache[map_id] = (grid.cell_to_world(cells), free_side(states, cells))
        return self._occupied_cache[map_id]

    def _visit_new(self, node: int, obs: Observation, cloud: NDArray[np.float64]) -> None:
        cfg = self.config
        free_ends = obs.free_endpoints if cfg.scan.clear_out_of_range else None
        grid = LocalGrid.from_scan(
            cloud, free_ends, cfg.grid, half_size=cfg.scan.max_range + cfg.grid.margin
        )
        self._grids[node] = grid
        self._free_ends[node] = None if free_ends is None else np.asarray(free_ends, dtype=float)
        self.tree.mark_visited(node, cloud)
        self.tree.add_map(grid, {node: np.zeros(3)})
        if len(cloud) >= 3:
            self._histograms[node] = sm.direction_histogram(cloud)
        self._current = node
        self._robot_in_node = np.zeros(3)
        self._pose_cache = None

    def _arrive_new(
        self, node: int, obs: Observation, cloud: NDArray[np.float64], est: NDArray[np.float64]
    ) -> tuple[LoopClosure | None, list[int]]:
        """First visit of ``node``: Edge+, local map, frontier children, accidental loops."""
        prev = self._current
        est = self._localize(cloud, est)
        distance = max(self._planned_length, float(np.hypot(est[0], est[1])))
        cov = edge_covariance(est, distance, abs(float(est[2])), self.config.odometry_noise)
        self.tree.add_actual_edge(prev, node, distance, est, cov)
        self._arrival_edges[(prev, node)] = (est.copy(), cov.copy())
        self._visit_new(node, obs, cloud)
        self._link_first_visit(node, obs.odom_pose)
        parent = self.tree.nodes[node].parent
        if parent is not None:
            # a child visited off its parent's map opens the parent's loop again: BFS may go
            # back to close it once more (select_bfs allows one induced attempt per opening)
            self.tree.nodes[parent].induced_attempts = 0
        new_nodes = self._register_frontiers(node, prev)
        closure = self._detect_accidental(node, prev)
        if closure is not None:
            loop = self._close_loop(closure.node, node, closure.z, extra=None)
            closure.residual_before = loop
            self.loop_closures.append(closure)
        induced = self._induce_from_last_sibling(node)
        return closure or induced, new_nodes

    def _induce_from_last_sibling(self, node: int) -> LoopClosure | None:
        """BFS: close the parent's loop from its last sibling, without going back (if it can).

        BFS would next return to the parent to match its cloud (induced loop closing, §4). The
        robot just drove from the parent's other children, so odometry knows where it is in the
        parent's frame: the node's cloud matched to the parent's cloud with localization's
        tolerances, the ratio counted on the cells the parent's own grid knows (``_explained``:
        from 5-8 m away most of the scan is what the parent never saw), is the same loop
        observation, and the return trip is saved when it is accepted. Beyond the paper
        (``explore.induce_from_last_sibling``); the return still happens when it is not.
        """
        explore = self.config.explore
        if explore.strategy != 'bfs' or not explore.induce_from_last_sibling:
            return None
        parent = self.tree.nodes[node].parent
        if parent is None or self.tree.loop_closed(parent) or self.tree.unvisited_siblings(node):
            return None
        poses = self._poses()
        guess = relative(poses[parent], poses[node])  # the robot (at node) in the parent's frame
        grid = self._grids[parent]
        cfg = self.config.grid
        known = (grid, grid.states(cfg.free_probability, cfg.occupied_probability) != UNKNOWN,
                 np.zeros(3))
        result = self._match_points(
            self.tree.nodes[parent].cloud, self.tree.nodes[node].cloud, guess,
            tracking=True, known=known, faces=True,
        )
        if result is None:
            return self._induce_from_keyframe(parent, node, known)
        residual = self._close_loop(parent, node, result.transform, extra=None)
        closure = LoopClosure(
            'induced', parent, node, result.transform, result.matching_ratio, self.steps, residual
        )
        self.loop_closures.append(closure)
        LOG.info('induced loop closing at node %d from its child %d', parent, node)
        return closure

    def _induce_from_keyframe(
        self, parent: int, node: int,
        known: tuple[LocalGrid, NDArray[np.bool_], NDArray[np.float64]],
    ) -> LoopClosure | None:
        """BFS: close the parent's loop from a scan taken near the parent between its children
        (``explore.induce_from_keyframes``, off by default; after ``_induce_from_last_sibling``).

        Between siblings the robot often passes close by the parent; a keyframe (``track``)
        taken within ``INDUCE_KEYFRAME_RADIUS`` of it sees what the parent saw, as the return
        would. The keyframes of the parent's visited children (not the parent's own: taken on
        the first way out, they close no loop) are matched to the parent's cloud as the node's
        was, nearest first. An accepted match closes the loop from the parent over the edges to
        the keyframe's node and the tracked way on to the keyframe (eq. 4, that way's odometry
        covariance as a return's ``extra``). The node itself then joins the parent's map only
        once localized on it (``_join_localized``): merged on its arrival edge instead, off by
        0.27 m where the keyframe had matched to 4 mm (office start 0), its walls narrowed a
        door and two hall runs gave up a room (docs/RESULTS.md, eighteenth session). Never at
        the root: the return to it leaves scans near the map's anchor, which the final
        refinement places the map by; closed from keyframes, lab_a starts 0, 4 and 8 had their
        whole maps placed off (0.989, 0.9886, 0.9885; with the return 0.9917, 0.9944, 0.9964).
        """
        if not self.config.explore.induce_from_keyframes or parent == self.tree.root:
            return None
        poses = self._poses()
        children = {c for c in self.tree.children(parent) if self.tree.nodes[c].visited}
        near = []
        for kid, pose in self._keyframe_estimates().items():
            k = -kid - 1
            if self._keyframes[k].node in children:
                d = float(np.hypot(*(pose[:2] - poses[parent][:2])))
                if d <= INDUCE_KEYFRAME_RADIUS:
                    near.append((d, k, pose))
        for _, k, pose in sorted(near, key=lambda item: item[:2])[:INDUCE_KEYFRAME_TRIES]:
            kf = self._keyframes[k]
            result = self._match_points(
                self.tree.nodes[parent].cloud, kf.cloud, relative(poses[parent], pose),
                tracking=True, known=known, faces=True,
            )
            if result is None:
                continue
            way = kf.in_node
            cov = edge_covariance(way, float(np.hypot(way[0], way[1])), abs(float(way[2])),
                                  self.config.odometry_noise)
            residual = self._close_loop(parent, kf.node, result.transform, extra=(way, cov))
            self._join_localized(parent, node)
            closure = LoopClosure('induced', parent, node, result.transform,
                                  result.matching_ratio, self.steps, residual, keyframe=-(k + 1))
            self.loop_closures.append(closure)
            LOG.info('induced loop closing at node %d from a keyframe of its child %d', parent,
                     kf.node)
            return closure
        return None

    def _join_localized(self, parent: int, node: int) -> None:
        """Merge ``node``'s map onto ``parent``'s once ``node`` is localized there.

        The node's cloud matched on the parent's (corrected, merged) map from the edges' pose
        (``_match_on_map``, tracking tolerances); an accepted match replaces the node's arrival
        edge. Else its map stays apart, the parent's loop open, and BFS drives back to close it.
        """
        poses = self._poses()
        guess = relative(poses[parent], poses[node])
        located = self._match_on_map(parent, self.tree.nodes[node].cloud, guess, tracking=True)
        arrivals = [key for key in self.tree.actual if key[1] == node]
        if located is None or len(arrivals) != 1:
            LOG.info('node %d not localized on the map of %d: the return closes its loop', node,
                     parent)
            return
        edge = self.tree.actual[arrivals[0]]
        edge.transform = relative(poses[arrivals[0][0]],
                                  compose(poses[parent], located.transform))
        self._pose_cache = None
        self._merge_nodes(self._loop_nodes(parent, node))

    def _arrive_revisit(
        self, node: int, cloud: NDArray[np.float64], est: NDArray[np.float64]
    ) -> LoopClosure | None:
        """Planned return to ``node`` (induced loop closing, §3.2): match its cloud directly."""
        prev = self._current
        poses = self._poses()
        guess = compose(relative(poses[node], poses[prev]), est)  # robot in node's frame
        self.tree.mark_induced_attempt(node)
        distance = max(self._planned_length, float(np.hypot(est[0], est[1])))
        travel_cov = edge_covariance(est, distance, abs(float(est[2])), self.config.odometry_noise)
        result = self._match(node, cloud, guess)
        closure = None
        if result is not None and prev != node:
            residual = self._close_loop(node, prev, result.transform, extra=(est, travel_cov))
            closure = LoopClosure(
                'induced', node, prev, result.transform, result.matching_ratio, self.steps,
                residual,
            )
            self.loop_closures.append(closure)
            self._robot_in_node = result.transform
        else:
            if result is None:
                self.induced_failures += 1
                LOG.info('induced loop closing at node %d not confirmed by ICP', node)
            self._robot_in_node = guess
            if prev != node:
                self._merge_nodes(self._loop_nodes(node, prev))
        self._current = node
        return closure

    # ------------------------------------------------------------------ frontiers (§3.1)

    def _register_frontiers(self, node: int, prev: int | None) -> list[int]:
        """Add one child per confirmed frontier group seen from ``node``; return their ids."""
        cfg = self.config
        grid = self._grids[node]
        merged = self._merged_with_neighbours(node, prev)
        states = grid.states(cfg.grid.free_probability, cfg.grid.occupied_probability)
        merged_states = merged.states(cfg.grid.free_probability, cfg.grid.occupied_probability)
        radius = cfg.robot.radius + cfg.robot.inflation_margin
        traversable = planning.inflate(merged_states, grid.resolution, radius)
        robot_cell = grid.world_to_cell(np.zeros((1, 2)))[0]
        reach_cells = int(math.ceil(radius / grid.resolution)) + 1
        reachable = fr.reachable_region(traversable, robot_cell, reach_cells)
        confirmed = fr.confirmed_frontiers(
            fr.frontier_cells(states, reachable), fr.frontier_cells(merged_states, reachable)
        )
        # Representatives keep the robot's clearance from unknown cells too: unknown next to a
        # frontier is as likely a wall as free space, and a node in it cannot be reached.
        strict, strict_clearance = planning.inflate_with_clearance(
            merged_states, grid.resolution, radius, unknown_is_obstacle=True
        )
        groups = fr.segment_frontiers(
            confirmed, grid, np.zeros(2),
            bin_width_deg=cfg.frontier.bin_width_deg,
            min_group_cells=cfg.frontier.min_group_cells,
            standoff=cfg.frontier.standoff,
            traversable=strict, clearance=strict_clearance, states=merged_states,
        )
        self._mark_known_in(merged, self._poses()[node])
        if not groups:
            return []
        graph = planning.GridGraph(traversable)  # the robot's and the children's fields
        field = graph.fields([robot_cell])[0]
        existing = self._unexplored_positions_in(node)
        children: list[tuple[int, NDArray[np.int64]]] = []
        for group in groups:
            rep = np.asarray(group.representative, dtype=float)
            cell = grid.world_to_cell(rep[None, :])[0]
            d_cells = field[cell[0], cell[1]] if grid.inside(cell[None, :])[0] else np.inf
            if not np.isfinite(d_cells):
                continue
            if existing.size and np.min(np.hypot(*(existing - rep).T)) < DUPLICATE_NODE_DISTANCE:
                continue
            pose = np.array([rep[0], rep[1], math.atan2(rep[1], rep[0])])
            child = self.tree.add_child(
                node, pose, float(d_cells) * grid.resolution, float(group.size_m)
            )
            children.append((child, cell))
            self._frontier_points[child] = np.asarray(group.middle, dtype=float)
            existing = np.vstack([existing.reshape(-1, 2), rep[None, :]])
        self._add_sibling_edges(node, children, graph, grid.resolution)
        self._pose_cache = None
        return [c for c, _ in children]

    def _add_sibling_edges(
        self,
        node: int,
        children: list[tuple[int, NDArray[np.int64]]],
        graph: planning.GridGraph,
        resolution: float,
    ) -> None:
        """Store ``Edge-`` between every pair of new siblings (A* distance on the local grid).

        ``graph`` is the local grid's traversable cells; one Dijkstra run gives every child's
        distance field.
        """
        if len(children) < 2:
            return
        fields = graph.fields([cell for _, cell in children[:-1]])
        for i, ((a, _), field) in enumerate(zip(children[:-1], fields, strict=True)):
            pose_a = self.tree.predicted[(node, a)].transform
            for b, cell_b in children[i + 1:]:
                d = field[cell_b[0], cell_b[1]]
                if np.isfinite(d):
                    pose_b = self.tree.predicted[(node, b)].transform
                    self.tree.add_predicted_edge(
                        a, b, float(d) * resolution, relative(pose_a, pose_b)
                    )

    def _merged_with_neighbours(self, node: int, prev: int | None) -> LocalGrid:
        """The node's grid merged with the maps of its parent and the previous node (Fig. 1)."""
        grid = self._grids[node]
        parent = self.tree.nodes[node].parent
        poses = self._poses()
        own_map = self.tree.nodes[node].map_id
        map_ids = []
        for other in (parent, prev):
            if other is not None and self.tree.nodes[other].visited:
                mid = self.tree.nodes[other].map_id
                if mid is not None and mid != own_map and mid not in map_ids:
                    map_ids.append(mid)
        log_odds = grid.log_odds.astype(np.float64).copy()
        for mid in map_ids:
            rec = self.tree.maps[mid]
            map_in_node = relative(poses[node], self._map_in_root(mid))
            log_odds += rec.grid.transformed(map_in_node, like=grid).log_odds
        np.clip(log_odds, self.config.grid.log_odds_min, self.config.grid.log_odds_max, log_odds)
        return LocalGrid(log_odds.astype(np.float32), grid.resolution, grid.origin.copy())

    def _unexplored_positions_in(self, node: int) -> NDArray[np.float64]:
        """Return the (K, 2) positions of unexplored nodes in ``node``'s frame [m]."""
        poses = self._poses()
        ids = self.tree.unexplored_nodes()
        if not ids:
            return np.zeros((0, 2))
        pts = np.array([poses[n][:2] for n in ids])
        return transform_points(inverse(poses[node]), pts)

    # ------------------------------------------------------------------ known children (eq. 5)

    def _frontier_point(self, node: int) -> NDArray[np.float64]:
        """The root-frame position (2,) of the frontier a node stands for (its own if none)."""
        poses = self._poses()
        parent = self.tree.nodes[node].parent
        if node in self._frontier_points and parent is not None and parent in poses:
            return transform_points(poses[parent], self._frontier_points[node])[0]
        return poses[node][:2]

    def _is_known(
        self, node: int, grid: LocalGrid, grid_in_root: NDArray[np.float64],
        states: NDArray[np.int8],
    ) -> bool:
        """Eq. 5: the node's frontier cell is free on ``grid`` and the window's entropy is low."""
        cell = _cell_on(grid, grid_in_root, self._frontier_point(node))
        if cell is None or states[cell[0], cell[1]] != FREE:
            return False
        h = grid.window_entropy(cell, self.config.known.entropy_window)  # eq. 5
        return h < self.config.known.entropy_limit

    def _mark_known_in(self, grid: LocalGrid, grid_in_root: NDArray[np.float64]) -> None:
        """Mark the unexplored nodes that ``grid`` (its frame given) shows known (eq. 5)."""
        cfg = self.config
        states = grid.states(cfg.grid.free_probability, cfg.grid.occupied_probability)
        for nid in self.tree.unexplored_nodes():
            if self._is_known(nid, grid, grid_in_root, states):
                self.tree.mark_explored(nid, 'known')

    def _known_on_any_map(self, node: int) -> bool:
        """Eq. 5 on every local map: a target another map already shows known is not visited."""
        for mid, rec in self.tree.maps.items():
            if self._is_known(node, rec.grid, self._map_in_root(mid), self._map_states(mid)):
                return True
        return False

    def _little_to_see(self, node: int) -> bool:
        """Whether a scan from ``node`` could see less unknown area than ``known.min_view_gain``
        on the map of everything seen (``global_map``; ``grid.visible_unknown``; beyond the
        paper).

        Eq. 5 looks at a small window around the node's frontier; a node whose frontier is a
        few unknown cells in a corner, behind a pillar or along a wall passes it and is visited
        for nothing. On the hall (start 1, BFS) 32 of 77 moves, 218 of 566 m, added less than
        0.1 % to the coverage; the twelve targets among them under 1.25 m^2 of visible unknown
        area added nothing, and no target that added coverage had less than 2.7 m^2. The view is
        counted on the global map, not on each local map: an area seen half from one node and
        half from another, on maps not yet merged, is unknown on both local maps (at 1 m^2 the
        hall's BFS drove 464 m instead of 487 m; docs/RESULTS.md, twenty-fourth session). Off
        by default (0; docs/RESULTS.md, twelfth and twenty-fourth sessions).
        """
        limit = self.config.known.min_view_gain
        if limit <= 0:
            return False
        grid = self.global_map()  # in the root frame
        cell = _cell_on(grid, np.zeros(3), self._poses()[node][:2])
        if cell is None:
            return False
        cfg = self.config.grid
        states = grid.states(cfg.free_probability, cfg.occupied_probability)
        area = visible_unknown(states, cell, self._view_beams(grid)) * grid.resolution**2
        if area < limit:
            LOG.debug('node %d: %.2f m^2 left to see, not visited', node, area)
            return True
        return False

    def _view_beams(
        self, grid: LocalGrid
    ) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.bool_]]:
        """The cells of a 360 degree scan's beams on ``grid``'s lattice (``grid.beam_cells``)."""
        key = (grid.resolution, self.config.scan.max_range)
        if self._beams_cache is None or self._beams_cache[0] != key:
            self._beams_cache = (key, beam_cells(key[0], key[1], VIEW_BEAMS))
        return self._beams_cache[1]

    # ------------------------------------------------------------------ loop closing (§3.2)

    def _match(
        self, node: int, cloud: NDArray[np.float64], guess: NDArray[np.float64]
    ) -> PinnedMatch | None:
        """Loop-closing match of ``cloud`` against ``node``'s stored cloud (see _match_points)."""
        reference = self.tree.nodes[node].cloud
        if reference is None:
            return None
        return self._match_points(reference, cloud, guess)

    def _match_points(
        self,
        reference: NDArray[np.float64],
        cloud: NDArray[np.float64],
        guess: NDArray[np.float64],
        *,
        tracking: bool = False,
        known: tuple[LocalGrid, NDArray[np.bool_], NDArray[np.float64]] | None = None,
        faces: bool | None = None,
        tolerances: tuple[float, float] | None = None,
    ) -> PinnedMatch | None:
        """ICP of ``cloud`` against ``reference`` from ``guess``; the result if accepted.

        With ``known = (grid, known_mask, grid_pose)`` (a map, which cells it knows, and its pose
        in the reference frame) the ratio is the share of the scan's points the map explains
        among those that land on known cells (``_explained``), not eq. 3. Without it the
        reference is a node's cloud, and ICP uses only the wall faces both scans face
        (``scan_matching.visible_to_both``), and the ratio only the pairs on faces turned the
        same way (``same_face_ratio``): not one face of a thin wall onto the other.

        Loop closing accepts a matching ratio above ``min_matching_ratio`` within
        ``max_translation_correction`` / ``max_rotation_correction`` of ``guess``; localization
        (``tracking``) accepts a lower ratio, ``min_tracking_ratio``, but only close to ``guess``,
        which odometry over a few metres keeps within ``max_tracking_*``. The result carries the
        ratio it was accepted on. ``faces`` sets whether ICP keeps only the faces both scans see
        (default: when the reference is a node's cloud, ``known is None``); ``tolerances``
        ([m], [rad]) replaces the translation and rotation limits.
        """
        lc = self.config.loop_closing
        if tracking:
            min_ratio = lc.min_tracking_ratio
            max_t, max_r = lc.max_tracking_translation, lc.max_tracking_rotation
        else:
            min_ratio = lc.min_matching_ratio
            max_t, max_r = lc.max_translation_correction, lc.max_rotation_correction
        if tolerances is not None:
            max_t, max_r = tolerances
        reference = sm.finite_points(reference)
        tree = cKDTree(reference)  # one tree for ICP, the ratio and the pinned directions
        both_clouds = known is None if faces is None else faces
        try:
            if tracking:
                result = sm.refine_pose(
                    reference, cloud, guess, correspondence_distance=lc.correspondence_distance,
                    voxel_pyramid=lc.voxel_pyramid, both_clouds=both_clouds, reference_tree=tree,
                )
            else:
                result = sm.match_scans(
                    reference, cloud, guess, correspondence_distance=lc.correspondence_distance,
                    voxel_pyramid=lc.voxel_pyramid, both_clouds=both_clouds,
                    same_face_ratio=both_clouds,
                )
        except ScanMatchError as exc:
            LOG.info('scan matching failed: %s', exc)
            return None
        ratio = result.matching_ratio if known is None else self._explained(
            result.transform, tree, cloud, known
        )
        if ratio < min_ratio:
            return None
        # A match far from the odometry estimate is more likely a look-alike place (or the
        # direction histogram's 180 degree ambiguity) than drift: reject it.
        off = relative(guess, result.transform)
        if np.hypot(off[0], off[1]) > max_t or abs(off[2]) > max_r:
            LOG.info('match rejected: %.2f m, %.2f rad from the estimate',
                     np.hypot(off[0], off[1]), off[2])
            return None
        pinned, directions = constrained_correction(
            guess, np.asarray(result.transform, dtype=float), cloud, reference,
            lc.correspondence_distance, reference_tree=tree,
        )
        fields = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
        return PinnedMatch(**(fields | {'transform': pinned, 'matching_ratio': ratio}),
                           raw_transform=result.transform, pinned_directions=directions)

    def _detect_accidental(self, node: int, prev: int | None) -> LoopClosure | None:
        """Accidental loop closing: histogram candidates (eqs. 1, 2), ICP and ratio (eq. 3)."""
        lc = self.config.loop_closing
        if node not in self._histograms:
            return None
        poses = self._poses()
        ids = [
            n for n in self._histograms
            if n not in (node, prev) and np.hypot(*(poses[n][:2] - poses[node][:2]))
            < lc.max_candidate_distance
        ]
        if not ids:
            return None
        stored = np.stack([self._histograms[n] for n in ids])
        distances, _shifts = sm.search_histograms(self._histograms[node], stored)
        order = [i for i in np.argsort(distances) if distances[i] < lc.max_bhattacharyya]
        best = None
        cloud = self.tree.nodes[node].cloud
        prev_map = None if prev is None else self.tree.nodes[prev].map_id
        for i in order[: lc.max_candidates]:
            cand = ids[i]
            guess = relative(poses[cand], poses[node])
            result = self._match(cand, cloud, guess)
            if result is None:
                continue
            if self.tree.nodes[cand].map_id == prev_map and not self._within_tracking(
                guess, result.transform
            ):
                # The robot localized on this very map on arrival: a large correction against
                # one of its nodes is a look-alike place (a row of equal rooms), not drift.
                LOG.info('loop closing with node %d rejected: far off the map it shares', cand)
                continue
            if best is None or result.matching_ratio > best[1].matching_ratio:
                best = (cand, result)
        if best is None:
            return None
        cand, result = best
        return LoopClosure(
            'accidental', cand, node, result.transform, result.matching_ratio, self.steps,
            np.zeros(3),
        )

    def _within_tracking(self, guess: NDArray[np.float64], pose: NDArray[np.float64]) -> bool:
        """Whether ``pose`` lies within the localization tolerances of ``guess``."""
        lc = self.config.loop_closing
        off = relative(guess, pose)
        return bool(np.hypot(off[0], off[1]) <= lc.max_tracking_translation
                    and abs(off[2]) <= lc.max_tracking_rotation)

    def _loop_nodes(self, start: int, end: int) -> list[int]:
        path = self.tree.actual_path(start, end)
        nodes = [start]
        for (a, b), _rev in path:
            nodes.extend([a, b])
        return list(dict.fromkeys(nodes + [end]))

    def _join_maps(self) -> None:
        """On completion, join the local maps still apart (DESIGN.md §2.10: one map at the end).

        The modified BFS closes the loop at every parent it returns to, but the branch that ends
        the exploration, or a loop closed to a node of another map, can leave maps apart. For
        each, the nearest two visited nodes across it and the root's map are matched as in a
        loop closing (stored clouds, from their relative pose): an accepted match updates the
        edges (eq. 4) and merges; otherwise the maps are merged on the current poses, as after
        an unconfirmed induced loop closing.
        """
        while len(self.tree.maps) > 1:
            count = len(self.tree.maps)
            poses = self._poses()
            base = self.tree.map_of(self.tree.root).id
            visited = [n for n, rec in self.tree.nodes.items() if rec.visited and n in poses]
            inside = [n for n in visited if self.tree.nodes[n].map_id == base]
            outside = [n for n in visited if self.tree.nodes[n].map_id != base]
            if not inside or not outside:
                return
            dist, idx = cKDTree([poses[n][:2] for n in inside]).query(
                [poses[n][:2] for n in outside]
            )
            k = int(np.argmin(dist))
            a, b = inside[int(idx[k])], outside[k]
            cloud = self.tree.nodes[b].cloud
            result = None if cloud is None else self._match(a, cloud, relative(poses[a], poses[b]))
            if result is not None:
                residual = self._close_loop(a, b, result.transform, extra=None)
                self.loop_closures.append(LoopClosure(
                    'final', a, b, result.transform, result.matching_ratio, self.steps, residual
                ))
            else:
                self._merge_nodes([a, b])
            LOG.info('joined map of node %d to the root map at node %d (%s)', b, a,
                     'matched' if result is not None else 'on the current poses')
            if len(self.tree.maps) >= count:
                return

    def _close_loop(
        self,
        anchor: int,
        end: int,
        z: NDArray[np.float64],
        extra: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    ) -> NDArray[np.float64]:
        """IEKF update of the actual edges from ``anchor`` to ``end`` (eq. 4), then merge maps.

        ``z`` is the matched pose of the robot in ``anchor``'s frame; the robot is at ``end``, or,
        with ``extra = (travel, covariance)``, that far from ``end``. Returns ``h`` before update.
        """
        path = self.tree.actual_path(anchor, end)
        keys = [k for k, _ in path]
        transforms = [self.tree.actual[k].transform for k in keys]
        covs = [self.tree.actual[k].covariance for k in keys]
        flags = [rev for _, rev in path]
        if extra is not None:
            transforms.append(extra[0])
            covs.append(extra[1])
            flags.append(False)
        if not transforms:
            return np.zeros(3)
        # eq. 4: tr_(i,s) (+) ... (+) tr_(k,i') (+) z_(i,i') = 0 with z_(i,i') = pose of i in i'
        correction = correct_loop(transforms, covs, flags, inverse(z))
        for k, tr, cov in zip(keys, correction.transforms, correction.covariances, strict=False):
            edge = self.tree.actual[k]
            edge.transform = np.asarray(tr, dtype=float)
            edge.covariance = np.asarray(cov, dtype=float)
        self._pose_cache = None
        self._merge_nodes(self._loop_nodes(anchor, end))
        return np.asarray(correction.residual_before, dtype=float)

    # ------------------------------------------------------------------ map merging

    def _merge_nodes(self, nodes: list[int]) -> None:
        """Merge the local maps of ``nodes`` (and of every node sharing them) into one map.

        Each map's grid is placed by its pose from the (corrected) edges and the grids are
        merged (``merge_grids``): a merge costs as many grid transforms as maps, not nodes.
        Nodes keep their poses on their old map, carried onto the new one; the IEKF corrects
        the edges, and a map's inside is not redrawn after it was merged.
        """
        map_ids = list(dict.fromkeys(
            self.tree.nodes[n].map_id for n in nodes if self.tree.nodes[n].map_id is not None
        ))
        if len(map_ids) < 2:
            return
        base_in_root = self._map_in_root(map_ids[0])
        grids, grid_poses, on_map = [], [], {}
        for mid in map_ids:
            rec = self.tree.maps[mid]
            rec_in_base = relative(base_in_root, self._map_in_root(mid))
            grids.append(rec.grid)
            grid_poses.append(rec_in_base)
            for n in rec.node_ids:
                on_map[n] = compose(rec_in_base, rec.poses[n])
        grid = merge_grids(
            grids, grid_poses,
            log_odds_min=self.config.grid.log_odds_min,
            log_odds_max=self.config.grid.log_odds_max,
        )
        for mid in map_ids:
            self._traversable_cache.pop(mid, None)
            self._occupied_cache.pop(mid, None)
            self._states_cache.pop(mid, None)
        new_id = self.tree.merge_maps(map_ids, grid, on_map)
        self._mark_known_in(grid, base_in_root)
        LOG.debug('merged maps %s into map %d (%d nodes)', map_ids, new_id, len(on_map))

    def _map_in_root(self, map_id: int) -> NDArray[np.float64]:
        """The pose of a map's frame in the root frame: the mean over its nodes' estimates."""
        rec = self.tree.maps[map_id]
        poses = self._poses()
        implied = np.array([compose(poses[n], inverse(rec.poses[n])) for n in rec.node_ids])
        heading = math.atan2(np.sin(implied[:, 2]).mean(), np.cos(implied[:, 2]).mean())
        return np.array([implied[:, 0].mean(), implied[:, 1].mean(), heading])

    # ------------------------------------------------------------------ poses

    def _poses(self) -> dict[int, NDArray[np.float64]]:
        """Root-frame poses: visited nodes over actual edges, others from their parent's Edge-."""
        if self._pose_cache is not None:
            return self._pose_cache
        tree = self.tree
        poses: dict[int, NDArray[np.float64]] = {}
        if tree.root is None:
            return poses
        adjacency: dict[int, list[tuple[int, float, NDArray[np.float64]]]] = {}
        for (a, b), edge in tree.actual.items():
            weight = float(np.trace(edge.covariance)) + 1e-6 * edge.distance_m
            adjacency.setdefault(a, []).append((b, weight, edge.transform))
            adjacency.setdefault(b, []).append((a, weight, inverse(edge.transform)))
        # Dijkstra by summed covariance: the best-corrected chain of edges wins.
        best = {tree.root: 0.0}
        poses[tree.root] = np.zeros(3)
        heap = [(0.0, tree.root)]
        while heap:
            cost, n = heapq.heappop(heap)
            if cost > best.get(n, math.inf):
                continue
            for m, w, tr in adjacency.get(n, []):
                if cost + w < best.get(m, math.inf):
                    best[m] = cost + w
                    poses[m] = compose(poses[n], tr)
                    heapq.heappush(heap, (cost + w, m))
        for nid in sorted(tree.nodes):
            if nid not in poses:
                parent = tree.nodes[nid].parent
                if parent is not None and parent in poses and (parent, nid) in tree.predicted:
                    poses[nid] = compose(poses[parent], tree.predicted[(parent, nid)].transform)
        self._pose_cache = poses
        return poses

    # ------------------------------------------------------------------ decision (§4)

    def _escape(self, obs: Observation) -> NDArray[np.float64] | None:
        """After a bump: where (2,) in the current node's frame to back out to first, or None.

        Only when the scan shows the robot inside its inflation margin of an obstacle; the
        point comes from the scan (``planning.escape_point``), since the pose estimate that
        led into the wall is what is in doubt.
        """
        rc = self.config.robot
        cloud = np.asarray(obs.cloud, dtype=float).reshape(-1, 2)
        if not len(cloud) or np.min(np.hypot(*cloud.T)) >= rc.radius + rc.inflation_margin:
            return None
        point = planning.escape_point(cloud, rc.radius + ESCAPE_MARGIN, ESCAPE_LENGTH)
        if point is None:
            return None
        LOG.info('blocked next to an obstacle: backing out %.2f m first', ESCAPE_LENGTH)
        return transform_points(self._robot_in_node, point)[0]

    def _remember_bump(self, obs: Observation) -> None:
        """Keep the scan points next to a robot that bumped as planning obstacles.

        The local maps can miss the wall the robot hit (seen only at a grazing angle from the
        node) or draw it where a pose error put it; a path planned on them again leads into
        it. The points are kept in the current node's frame, so they move with its pose.
        """
        cloud = np.asarray(obs.cloud, dtype=float).reshape(-1, 2)
        close = cloud[np.hypot(*cloud.T) < self.config.robot.radius + BUMP_REACH]
        if len(close):
            self._bumps.append((self._current, transform_points(self._robot_in_node, close)))

    def _bump_cells(self, grid: LocalGrid, map_in_root: NDArray[np.float64]) -> NDArray[np.int64]:
        """The ``(K, 2)`` cells of ``grid`` that remembered bumps block (robot's radius round)."""
        poses = self._poses()
        kept = [transform_points(poses[n], p) for n, p in self._bumps if n in poses]
        if not kept:
            return np.zeros((0, 2), dtype=np.int64)
        pts = np.vstack(kept)
        cells = grid.world_to_cell(transform_points(inverse(map_in_root), pts))
        k = int(self.config.robot.radius / grid.resolution)
        dr, dc = np.mgrid[-k:k + 1, -k:k + 1]
        disc = np.column_stack([dr.ravel(), dc.ravel()])[(dr**2 + dc**2).ravel() < k * k]
        blocked = (cells[:, None, :] + disc[None, :, :]).reshape(-1, 2)
        return blocked[grid.inside(blocked)]

    def _decide(
        self, obs: Observation, t0: float, closure: LoopClosure | None, new_nodes: list[int],
        escape: NDArray[np.float64] | None = None,
    ) -> Decision:
        failures = 0  # targets without a path in this decision
        no_path: list[int] = []  # the targets given up for it
        field = None
        while True:
            if field is None or field[0] != self.tree.nodes[self._current].map_id:
                field = self._distance_field(escape)  # again after a merge in this loop
            distances = self._travel_distances(field)
            choice = self._strategy(self.tree, self._current, distances)
            if choice is not None and choice.revisit and self._only_child_returns(choice.node):
                self._merge_only_child(choice.node)
                continue
            if choice is not None and not choice.revisit and self._known_on_any_map(choice.node):
                self.tree.mark_explored(choice.node, 'known')
                continue
            if choice is not None and not choice.revisit and self._little_to_see(choice.node):
                self.tree.mark_explored(choice.node, 'little_to_see')
                continue
            if choice is None and self._retry_later:
                self._retry_given_up()
                continue
            if choice is None and self._sweeps < MAX_FINAL_SWEEPS:
                self._sweeps += 1
                swept = self._final_sweep()
                new_nodes = new_nodes + swept
                if swept:
                    continue
                self._sweeps = MAX_FINAL_SWEEPS
            if choice is None:
                self.complete = True
                self._target = None
                self._join_maps()
                self._refine()
                self.close()
                return self._finish('complete', t0, complete=True, obs=obs,
                                    closure=closure, new_nodes=new_nodes)
            plan = self._plan_to(choice.node, escape)
            if plan is None and escape is not None:
                # The way out of a bump can end hemmed in by the points just bumped into
                # (``_remember_bump``): that is no reason to give up on every target in turn,
                # which ended DFS on explore_bench/room start 9 at coverage 0.26. Plan from
                # where the robot stands, and back out no more.
                LOG.info('no path from the backing-out point: planning from the robot')
                escape = None
                plan = self._plan_to(choice.node)
            if plan is not None:
                break
            failures += 1
            if failures == STUCK_FAILURES and self._bumps:
                # Targets one after another without a path: the robot's own spot is hemmed in,
                # most likely by the points it bumped into (which a pose error may have put
                # across its way out). Forget them and try this target again, rather than
                # mark every target unreachable (lab_a start 6, DFS: 68 targets, coverage 0.72).
                LOG.warning('%d targets in a row without a path: forgetting %d bumps',
                            failures, len(self._bumps))
                self._bumps = []
                continue
            if choice.revisit:
                # The parent cannot be reached: close its loop on the odometry estimate.
                self.tree.mark_induced_attempt(choice.node)
                self.induced_failures += 1
                self._merge_nodes(self._loop_nodes(choice.node, self._current))
            else:
                self.tree.mark_explored(choice.node, 'unreachable')
                self.unreachable_targets += 1
                no_path.append(choice.node)
        if failures >= STUCK_FAILURES:
            self._retry_later += [n for n in no_path if n not in self._retried]
        self._target = choice
        self._planned_length = plan.length_m
        self._plan_points = plan.points
        odom_from_node = compose(obs.odom_pose, inverse(self._robot_in_node))
        goal_in_node = relative(self._poses()[self._current], self._poses()[choice.node])
        goal_in_node[2] = _end_heading(plan.points)
        return Decision(
            complete=False,
            target_node=choice.node,
            reason=choice.reason,
            path=transform_points(odom_from_node, plan.points),
            goal_pose=compose(odom_from_node, goal_in_node),
            path_length_m=plan.length_m,
            current_node=self._current,
            new_nodes=new_nodes,
            loop_closure=closure,
            decision_time_ms=1e3 * (time.perf_counter() - t0),
        )

    def _retry_given_up(self) -> None:
        """Open the targets given up from a hemmed-in spot again, once (``_retry_later``).

        A robot whose estimate lies where its map has no way out (pressed against a wall, or
        relocalized onto another map 0.5-0.8 m from its own) finds no path to one target after
        another, and each is marked unreachable: room_with_corner BFS start 7 gave up five
        children of one node that way, with a room behind them (coverage 0.984).
        """
        for node in self._retry_later:
            if self.tree.nodes[node].explored_reason == 'unreachable':  # not known since
                self.tree.reopen(node)
                self.unreachable_targets -= 1
        LOG.info('%d target(s) given up from a hemmed-in spot are tried once more',
                 len(self._retry_later))
        self._retried.update(self._retry_later)
        self._retry_later = []

    def _distance_field(
        self, escape: NDArray[np.float64] | None
    ) -> tuple[int, NDArray[np.float64]] | None:
        """The robot's geodesic distances [cells] on its current node's map: ``(map id, field)``
        (``explore.map_distances``; None when off or the robot is off the map's grid).

        From where the next path starts (``escape``'s end after a bump), over the cells a path
        may use (``_traversable_from``), so that it ranks targets as the paths will drive.
        """
        if not self.config.explore.map_distances:
            return None
        map_id = self.tree.nodes[self._current].map_id
        if map_id is None:
            return None
        poses = self._poses()
        here = compose(poses[self._current], self._robot_in_node)[:2]
        if escape is not None:
            here = transform_points(poses[self._current], escape)[0]
        map_in_root = self._map_in_root(map_id)
        cell = _cell_on(self.tree.maps[map_id].grid, map_in_root, here)
        if cell is None:
            return None
        graph = planning.GridGraph(self._traversable_from(map_id, cell, map_in_root))
        return map_id, graph.distances([cell])[0]

    def _travel_distances(
        self, field: tuple[int, NDArray[np.float64]] | None
    ) -> dict[int, float]:
        """Travel distance [m] from the robot to every node, for the strategies' "nearest".

        The tree's (``tree.travel_distances``: along its edges from the current node), replaced
        for the unexplored nodes the current map's distance field (``_distance_field``) reaches.
        The edges go node to node: on hall start 8 (BFS) the target nearest along them was not
        the nearest on the map in 20 of 33 choices, one 7.4 m away along the edges while another
        was 1.8 m away on the map (docs/RESULTS.md, eighteenth session).
        """
        distances = self.tree.travel_distances(self._current)
        if field is None:
            return distances
        map_id, cells = field
        grid = self.tree.maps[map_id].grid
        map_in_root = self._map_in_root(map_id)
        poses = self._poses()
        for nid in self.tree.unexplored_nodes():
            cell = _cell_on(grid, map_in_root, poses[nid][:2]) if nid in poses else None
            if cell is not None and np.isfinite(cells[cell[0], cell[1]]):
                distances[nid] = float(cells[cell[0], cell[1]]) * grid.resolution
        return distances

    def _only_child_returns(self, parent: int) -> bool:
        """Whether BFS's return to ``parent`` would close no loop: the robot is at its only visited
        child (``explore.merge_only_child``).

        The paper's return closes "the loop consisting of the current node, sibling nodes, and
        parent node"; with one child there are no siblings, only the edge out and the same edge
        back, and the arrival at the child was already localized on the parent's map
        (``_localize``). On hall starts 1, 7 and 8 these returns were 1-4 a run, 8-26 m (docs/
        RESULTS.md, eighteenth session).
        """
        if not self.config.explore.merge_only_child or parent == self._current:
            return False
        visited = [c for c in self.tree.children(parent) if self.tree.nodes[c].visited]
        return visited == [self._current]

    def _merge_only_child(self, parent: int) -> None:
        """Put the current node's map onto its parent's, no return (``_only_child_returns``).

        As after an induced loop closing that ICP did not confirm (``_arrive_revisit``): the
        maps merged on the current poses, the attempt counted, no loop closing recorded.
        """
        self.tree.mark_induced_attempt(parent)
        self._merge_nodes(self._loop_nodes(parent, self._current))
        LOG.info('node %d is the only visited child of %d: maps merged without the return',
                 self._current, parent)

    def _finish(
        self, reason: str, t0: float, *, complete: bool, obs: Observation,
        closure: LoopClosure | None = None, new_nodes: list[int] | None = None,
    ) -> Decision:
        return Decision(
            complete=complete, target_node=None, reason=reason,
            path=np.zeros((0, 2)), goal_pose=None, path_length_m=0.0,
            current_node=self._current, new_nodes=new_nodes or [], loop_closure=closure,
            decision_time_ms=1e3 * (time.perf_counter() - t0),
        )

    def _final_sweep(self) -> list[int]:
        """Register the frontiers still reachable on the merged maps as new nodes.

        The tree's own rule can end an exploration with frontiers left: a frontier node marked
        unreachable after drift, or known on a map that was merged with a pose error. Before
        saying "complete", the frontiers of the global map (every local map in the root frame)
        that the robot can reach and that lie away from the targets given up (unreachable, or
        with little to see from them, ``_little_to_see``) become children of
        the nearest visited node. Returns their ids (empty: nothing left).
        """
        cfg = self.config
        grid = self.global_map()
        states = grid.states(cfg.grid.free_probability, cfg.grid.occupied_probability)
        radius = cfg.robot.radius + cfg.robot.inflation_margin
        traversable = planning.inflate(states, grid.resolution, radius)
        strict = planning.inflate(states, grid.resolution, radius, unknown_is_obstacle=True)
        poses = self._poses()
        here = compose(poses[self._current], self._robot_in_node)
        robot_cell = grid.world_to_cell(here[None, :2])[0]
        if not grid.inside(robot_cell[None, :])[0]:
            return []
        reach_cells = int(math.ceil(radius / grid.resolution)) + 1
        reachable = fr.reachable_region(traversable, robot_cell, reach_cells)
        # where the robot may stand: clear of unknown cells too if it can, else clear of walls
        components = [fr.robot_component(strict, robot_cell),
                      fr.robot_component(traversable, robot_cell)]
        mask = fr.frontier_cells(states, reachable)
        # not again where a target was given up: unreachable, or with little to see from it
        blocked = [poses[n][:2] for n, node in self.tree.nodes.items()
                   if node.explored_reason in ('unreachable', 'little_to_see')]
        visited = [n for n, node in self.tree.nodes.items() if node.visited]
        new: list[int] = []
        for cells in connected_groups(mask):
            if fr.extent_cells(cells) < cfg.frontier.min_group_cells:
                continue
            middle = cells[np.argmin(np.hypot(*(cells - cells.mean(axis=0)).T))]
            rep_cell = fr.standing_place(
                states, middle, components, SWEEP_REACH / grid.resolution
            )
            if rep_cell is None:
                continue  # no standing place near this frontier
            rep = grid.cell_to_world(rep_cell[None, :])[0]
            near_blocked = np.hypot(*(np.array(blocked).reshape(-1, 2) - rep).T)
            if near_blocked.size and near_blocked.min() < DUPLICATE_NODE_DISTANCE:
                continue
            parent = min(visited, key=lambda n: float(np.hypot(*(poses[n][:2] - rep))))
            local = transform_points(inverse(poses[parent]), rep)[0]
            pose = np.array([local[0], local[1], math.atan2(local[1], local[0])])
            size_m = fr.extent_cells(cells) * grid.resolution
            child = self.tree.add_child(parent, pose, float(np.hypot(*local)), size_m)
            self._frontier_points[child] = transform_points(
                inverse(poses[parent]), grid.cell_to_world(middle[None, :])
            )[0]
            new.append(child)
        if new:
            self._pose_cache = None
            LOG.info('final sweep: %d frontiers left on the merged maps', len(new))
        return new

    def _plan_to(
        self, target: int, escape: NDArray[np.float64] | None = None
    ) -> _Plan | None:
        """Plan from the robot to ``target`` over the local maps along the tree's edges.

        With ``escape`` (2,) (current node's frame) the path first goes straight there.
        """
        poses = self._poses()
        here = compose(poses[self._current], self._robot_in_node)[:2]  # root frame
        _, route = self.tree.shortest_travel(self._start_node(here, poses), target)
        if not route:
            return None
        pieces = [here[None, :]]
        length = 0.0
        if escape is not None:
            out = transform_points(poses[self._current], escape)
            length = float(np.hypot(*(out[0] - here)))
            pieces.append(out)
            here = out[0]
        i = 0
        while i < len(route) - 1:
            maps = self._maps_for_hop(route[i], route[i + 1])
            j = i + 1
            while j + 1 < len(route) and self._maps_for_hop(route[j], route[j + 1])[0] == maps[0]:
                j += 1
            leg = self._plan_on_map(maps[0], here, poses[route[j]][:2])
            if leg is None:
                j = i + 1
                for map_id in maps:
                    leg = self._plan_on_map(map_id, here, poses[route[j]][:2])
                    if leg is not None:
                        break
            if leg is None:
                return None
            pts, leg_len = leg
            pieces.append(pts)
            length += leg_len
            here = pts[-1]
            i = j
        root_pts = np.vstack(pieces)
        return _Plan(transform_points(inverse(poses[self._current]), root_pts), length)

    def _start_node(self, here: NDArray[np.float64], poses: dict[int, NDArray[np.float64]]) -> int:
        """The node a plan starts from: the current one if its map's grid spans the robot.

        A path blocked far from where it began leaves the robot off its current node's map
        (``here`` (2,), root frame): every leg from there would start outside its grid, and
        each target in turn would be marked unreachable (DFS on the hall, start 9, seed 1: 12
        targets, coverage 0.90). Then the plan starts from the nearest visited node whose map's
        grid holds the robot, the current node when there is none.
        """
        if self._map_holds(self.tree.nodes[self._current].map_id, here):
            return self._current
        best, best_d = self._current, math.inf
        for nid, node in self.tree.nodes.items():
            if node.visited and nid in poses and self._map_holds(node.map_id, here):
                d = float(np.hypot(*(poses[nid][:2] - here)))
                if d < best_d:
                    best, best_d = nid, d
        return best

    def _map_holds(self, map_id: int | None, xy: NDArray[np.float64]) -> bool:
        """Whether map ``map_id``'s grid spans the root-frame point ``xy`` (2,)."""
        if map_id is None:
            return False
        return _cell_on(self.tree.maps[map_id].grid, self._map_in_root(map_id), xy) is not None

    def _maps_for_hop(self, a: int, b: int) -> list[int]:
        """The maps to try for the hop ``a -> b``: a's, the parents' (siblings), b's."""
        nodes = self.tree.nodes
        out = []
        for n in (a, nodes[a].parent, nodes[b].parent, b, self._current):
            if n is not None and nodes[n].map_id is not None and nodes[n].map_id not in out:
                out.append(nodes[n].map_id)
        return out

    def _plan_on_map(
        self, map_id: int, start_xy: NDArray[np.float64], goal_xy: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], float] | None:
        """A* on map ``map_id`` between two root-frame points; ``(points, length)`` or None."""
        rec = self.tree.maps[map_id]
        map_in_root = self._map_in_root(map_id)
        grid: LocalGrid = rec.grid
        local = transform_points(inverse(map_in_root), np.vstack([start_xy, goal_xy]))
        cells = grid.world_to_cell(local)
        if not grid.inside(cells).all():
            return None
        _, _, cost = self._traversable(map_id)
        res = grid.resolution
        traversable = self._traversable_from(map_id, cells[0], map_in_root)
        result, lo = _astar_near(traversable, cost, cells, res)
        if not result.found and planning.cut_off(traversable, cells[0], START_RELAX / res):
            # The robot can stand where the map has no room for its body: pressed against the
            # wall it bumped into, or by a wall drawn a few centimetres off by a pose error. Its
            # cell is then cut off from every traversable one, each target in turn fails from
            # there and is marked unreachable (explore_bench corner start 2, DFS: 25 targets,
            # coverage 0.977). Once more, with the map's free cells near the robot open: the
            # path leaves the wall the shortest way it can. Not the unknown ones: a robot
            # whose estimate lies in unknown space is lost, not pressed against a wall.
            opened = planning.relax_around(
                traversable, self._map_states(map_id) == FREE, cells[0], START_RELAX / res
            )
            result, lo = _astar_near(opened, cost, cells, res)
        if not result.found:
            return None
        pts = grid.cell_to_world(result.cells + lo)
        return transform_points(map_in_root, pts), float(result.length_m)

    def _traversable_from(
        self, map_id: int, cell: NDArray[np.int64], map_in_root: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Map ``map_id``'s traversable cells for a path from ``cell`` (2,): the robot's
        surroundings opened where its body fits, the remembered bumps closed."""
        traversable, body, _ = self._traversable(map_id)
        grid = self.tree.maps[map_id].grid
        traversable = planning.relax_around(traversable, body, cell, START_RELAX / grid.resolution)
        bumped = self._bump_cells(grid, map_in_root)
        traversable[bumped[:, 0], bumped[:, 1]] = False
        traversable[cell[0], cell[1]] = True  # the robot stands where it stands
        return traversable

    def _traversable(
        self, map_id: int
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.float64]]:
        """The traversable and body-fits masks and the clearance cost of a map (cached)."""
        if map_id not in self._traversable_cache:
            cfg = self.config
            grid = self.tree.maps[map_id].grid
            radius = cfg.robot.radius + cfg.robot.inflation_margin
            # the cost also keeps paths off unknown space, which may hide a wall
            masks = planning.plan_masks(
                self._map_states(map_id), grid.resolution, radius, cfg.robot.radius,
                radius + PATH_COMFORT_CLEARANCE,
            )
            self._traversable_cache[map_id] = (masks.traversable, masks.body, masks.cost)
        return self._traversable_cache[map_id]

    def _count_closures(self, kind: str) -> int:
        return sum(1 for c in self.loop_closures if c.kind == kind)


def _cell_on(
    grid: LocalGrid, grid_in_root: NDArray[np.float64], xy: NDArray[np.float64]
) -> NDArray[np.int64] | None:
    """The ``[row, col]`` cell (2,) of ``grid`` (placed at ``grid_in_root`` (3,)) holding the
    root-frame point ``xy`` (2,), or None when the grid does not span it."""
    cell = grid.world_to_cell(transform_points(inverse(grid_in_root), xy))
    return cell[0] if grid.inside(cell)[0] else None


def _astar_near(
    traversable: NDArray[np.bool_], cost: NDArray[np.float64], cells: NDArray[np.int64],
    resolution: float,
) -> tuple[planning.PathResult, NDArray[np.int64]]:
    """A* from ``cells[0]`` to ``cells[1]`` (2, 2) in a window around them, else on the whole
    grid: the result and the window's first cell (2,), which its path's cells are offset by."""
    margin = int(PLAN_WINDOW_MARGIN / resolution)
    lo = np.maximum(cells.min(axis=0) - margin, 0)
    hi = np.minimum(cells.max(axis=0) + margin + 1, traversable.shape)
    window = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
    result = planning.astar(
        traversable[window], cells[0] - lo, cells[1] - lo, resolution=resolution,
        cell_cost=cost[window],
    )
    if result.found:
        return result, lo
    result = planning.astar(
        traversable, cells[0], cells[1], resolution=resolution, cell_cost=cost
    )
    return result, np.zeros(2, dtype=np.int64)


class _NearestFrontier:
    """The explore_lite baseline: one global grid, frontier clusters, cost = distance - gain size.

    What explore_lite does (DESIGN.md §3): frontiers grown 8-connected on one global grid built
    from odometry poses (no loop closing), frontiers under ``min_frontier_size`` dropped, cost
    ``potential_scale * distance - gain_scale * size``, goal = the frontier's centroid. Where the
    centroid is not traversable, the goal is the reachable traversable cell nearest to it (what
    Nav2 does when asked for a goal in an obstacle); a goal that cannot be reached or on which the
    robot is blocked is blacklisted and never chosen again.
    """

    def __init__(self, config: ExplorerConfig) -> None:
        self.config = config
        self.grid: LocalGrid | None = None
        self.blacklist: list[NDArray[np.float64]] = []
        self.goals: list[NDArray[np.float64]] = []
        self.unreachable = 0
        self._last_goal: NDArray[np.float64] | None = None
        # every step's (odometry pose (3,), cloud (N, 2), free ends (M, 2) or None): render_map
        self._scans: list[tuple[NDArray, NDArray, NDArray | None]] = []

    def step(self, obs: Observation, t0: float) -> Decision:
        cfg = self.config
        free_ends = obs.free_endpoints if cfg.scan.clear_out_of_range else None
        local = LocalGrid.from_scan(
            obs.cloud, free_ends, cfg.grid, half_size=cfg.scan.max_range + cfg.grid.margin
        )
        pose = np.asarray(obs.odom_pose, dtype=float)
        self._scans.append((pose.copy(), np.asarray(obs.cloud, dtype=float), free_ends))
        if self.grid is None:
            self.grid = merge_grids([local], [pose])
        else:
            self.grid = merge_grids(
                [self.grid, local], [np.zeros(3), pose],
                log_odds_min=cfg.grid.log_odds_min, log_odds_max=cfg.grid.log_odds_max,
            )
        grid = self.grid
        states = grid.states(cfg.grid.free_probability, cfg.grid.occupied_probability)
        radius = cfg.robot.radius + cfg.robot.inflation_margin
        masks = planning.plan_masks(
            states, grid.resolution, radius, cfg.robot.radius, radius + PATH_COMFORT_CLEARANCE
        )
        traversable, body, cost = masks.traversable, masks.body, masks.cost
        robot_cell = grid.world_to_cell(pose[None, :2])[0]
        traversable = planning.relax_around(
            traversable, body, robot_cell, START_RELAX / grid.resolution
        )
        reach_cells = int(math.ceil(radius / grid.resolution)) + 1
        reachable = fr.reachable_region(traversable, robot_cell, reach_cells)
        mask = fr.frontier_cells(states, reachable)
        groups = []
        for cells in connected_groups(mask):
            xy = grid.cell_to_world(cells)
            groups.append(_Cluster(xy, len(cells) * grid.resolution, xy.mean(axis=0)))
        field = planning.distance_field(traversable, robot_cell)
        graph = None  # built once, on the first query that needs Dijkstra
        while True:
            index = select_nearest_frontier(
                groups, pose[:2],
                potential_scale=cfg.explore.potential_scale,
                gain_scale=cfg.explore.gain_scale,
                min_frontier_size=cfg.explore.min_frontier_size,
                blacklist=self.blacklist,
            )
            if index is None:
                return _empty_decision(True, 'complete', t0)
            goal_cell = self._reachable_goal(groups[index].centroid, grid, field)
            result = None
            if goal_cell is not None:
                if graph is None:
                    graph = planning.GridGraph(traversable, cost)
                result = planning.astar(traversable, robot_cell, goal_cell,
                                        resolution=grid.resolution, cell_cost=cost, graph=graph)
            if result is not None and result.found and len(result.cells) > 1:
                break
            self.blacklist.append(groups[index].centroid)
            self.unreachable += 1
        pts = grid.cell_to_world(result.cells)
        goal = pts[-1]
        self._last_goal = goal
        self.goals.append(np.array([goal[0], goal[1], 0.0]))
        heading = math.atan2(pts[-1, 1] - pts[0, 1], pts[-1, 0] - pts[0, 0])
        return Decision(
            complete=False, target_node=len(self.goals) - 1, reason='nearest_frontier',
            path=pts, goal_pose=np.array([goal[0], goal[1], heading]),
            path_length_m=float(result.length_m), current_node=None, new_nodes=[],
            loop_closure=None, decision_time_ms=1e3 * (time.perf_counter() - t0),
        )

    @staticmethod
    def _reachable_goal(
        centroid: NDArray[np.float64], grid: LocalGrid, field: NDArray[np.float64]
    ) -> NDArray[np.int64] | None:
        """The reachable cell nearest to ``centroid`` (as Nav2 plans to the nearest one)."""
        reach = np.argwhere(np.isfinite(field))
        if not len(reach):
            return None
        centre = grid.world_to_cell(centroid[None, :])[0]
        d = np.hypot(*(reach - centre).T)
        return reach[int(np.argmin(d))]

    def report_unreachable(self) -> NDArray[np.float64] | None:
        """Blacklist the last goal; return it (None: there was none)."""
        if self._last_goal is None:
            return None
        self.blacklist.append(self._last_goal)
        self.unreachable += 1
        return self._last_goal

    def forgive(self, goal: NDArray[np.float64]) -> None:
        """Take ``goal`` (as ``report_unreachable`` returned it) off the blacklist."""
        kept = [g for g in self.blacklist if g is not goal]
        self.unreachable -= len(self.blacklist) - len(kept)
        self.blacklist = kept

    def goal_poses(self) -> dict[int, NDArray[np.float64]]:
        return dict(enumerate(self.goals))

    def render_map(
        self, root_pose: ArrayLike | None = None, like: LocalGrid | None = None
    ) -> LocalGrid:
        """Every step's scan at its odometry pose in one grid (``Explorer.render_map``)."""
        place = np.zeros(3) if root_pose is None else as_pose(root_pose)
        return render_scans(
            [compose(place, p) for p, _, _ in self._scans], [c for _, c, _ in self._scans],
            [e for _, _, e in self._scans], self.config, like,
        )

    def stats(self) -> dict[str, float | int]:
        return {
            'nodes': len(self.goals), 'active_nodes': len(self.goals),
            'unexplored_nodes': 0, 'accidental_loop_closings': 0, 'induced_loop_closings': 0,
            'induced_failures': 0, 'local_maps': 1, 'unreachable_targets': self.unreachable,
        }


@dataclasses.dataclass
class _Cluster:
    cells_xy: NDArray[np.float64]  # (K, 2) [m]
    size_m: float
    centroid: NDArray[np.float64]  # (2,) [m]


def render_scans(
    poses: list[NDArray[np.float64]],
    clouds: list[NDArray[np.float64] | None],
    free_ends: list[NDArray[np.float64] | None],
    config: ExplorerConfig,
    like: LocalGrid | None = None,
) -> LocalGrid:
    """Ray-cast clouds taken at ``poses`` (3,) into one grid; the grid.

    ``clouds[i]`` (N, 2) and ``free_ends[i]`` (M, 2) or None are in the frame of ``poses[i]``.
    ``like`` gives the output lattice (resolution, origin, shape); without it the grid spans
    every pose's sensor range at ``grid.resolution``. Log-odds as ``LocalGrid.from_scan``, but
    every scan's evidence summed and clamped once at the end: clamped after each scan, the map
    depended on the scans' order, a few stray hits of a late scan overriding tens of earlier
    free passes (on 19 stored runs the walls came out more complete on all, coverage higher on
    14; ``docs/ARCHITECTURE.md``).
    """
    cfg = config.grid
    if like is not None:
        grid = LocalGrid(np.zeros(like.shape, dtype=np.float32), like.resolution,
                         np.asarray(like.origin, dtype=float).copy())
    else:
        xy = np.array([p[:2] for p in poses]).reshape(-1, 2)
        reach = config.scan.max_range + cfg.margin
        lo = np.floor((xy.min(axis=0) - reach) / cfg.resolution) * cfg.resolution
        hi = np.ceil((xy.max(axis=0) + reach) / cfg.resolution) * cfg.resolution
        cols, rows = np.round((hi - lo) / cfg.resolution).astype(int)
        grid = LocalGrid(np.zeros((rows, cols), dtype=np.float32), cfg.resolution, lo)
    for pose, cloud, ends in zip(poses, clouds, free_ends, strict=True):
        grid.insert_scan(
            pose[:2],
            np.zeros((0, 2)) if cloud is None else transform_points(pose, cloud),
            None if ends is None else transform_points(pose, ends),
            log_odds_free=cfg.log_odds_free, log_odds_occupied=cfg.log_odds_occupied,
            log_odds_min=-np.inf, log_odds_max=np.inf, hit_depth=0.5 * grid.resolution,
        )
    np.clip(grid.log_odds, cfg.log_odds_min, cfg.log_odds_max, out=grid.log_odds)
    return grid


def connected_groups(mask: NDArray[np.bool_]) -> list[NDArray[np.int64]]:
    """The ``(K, 2)`` cells of each 8-connected group of ``mask`` (one labelling, one sort)."""
    labels, count = ndimage.label(mask, structure=np.ones((3, 3)))
    cells = np.argwhere(labels > 0)
    order = np.argsort(labels[cells[:, 0], cells[:, 1]], kind='stable')
    sizes = np.bincount(labels[cells[:, 0], cells[:, 1]], minlength=count + 1)[1:]
    return np.split(cells[order], np.cumsum(sizes)[:-1]) if count else []


def constrained_correction(
    est: NDArray[np.float64],
    matched: NDArray[np.float64],
    cloud: NDArray[np.float64],
    reference: NDArray[np.float64],
    distance: float,
    *,
    reference_tree: cKDTree | None = None,
) -> tuple[NDArray[np.float64], int]:
    """Apply a match's correction of ``est`` only along the directions the match pins down.

    In a corridor a scan constrains the position across it but not along it, and ICP's answer
    along it is noise (or the pull of the range limit's edge). The translation correction is
    split on the eigenvectors of the normal information (``normal_information``) of the part of
    ``cloud`` that lies within ``distance`` of the ``reference`` at ``matched``
    (``overlap``): a corner that only the new scan sees pins nothing. The part along a
    direction with less than ``DEGENERATE_RATIO`` of the largest eigenvalue is dropped; the
    heading correction is kept (walls pin the heading). ``reference_tree``: the reference's
    cKDTree if already built. Returns the corrected pose (3,) and how many directions (0-2)
    the match pins down.
    """
    seen = sm.overlap(reference, cloud, matched, distance, reference_tree=reference_tree)
    info = sm.normal_information(cloud, mask=seen)
    vals, vecs = np.linalg.eigh(info)
    if vals[-1] <= 0:
        return est, 0
    # the correction in the robot frame, where the scan's normals are
    delta = transform_points(inverse(est), matched[None, :2])[0]
    pinned = [i for i in range(2) if vals[i] >= DEGENERATE_RATIO * vals[-1]]
    kept = sum((vecs[:, i] @ delta) * vecs[:, i] for i in pinned)
    corrected = compose(est, np.array([kept[0], kept[1], 0.0]))
    corrected[2] = matched[2]
    return corrected, len(pinned)


def _end_heading(points: NDArray[np.float64]) -> float:
    """Heading [rad] over the last few waypoints of a ``(K, 2)`` path."""
    tail = points[max(len(points) - 5, 0)]
    return math.atan2(points[-1, 1] - tail[1], points[-1, 0] - tail[0])


def _empty_decision(complete: bool, reason: str, t0: float) -> Decision:
    return Decision(
        complete=complete, target_node=None, reason=reason, path=np.zeros((0, 2)),
        goal_pose=None, path_length_m=0.0, current_node=None, new_nodes=[], loop_closure=None,
        decision_time_ms=1e3 * (time.perf_counter() - t0),
    )


