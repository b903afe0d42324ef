"""Map refinement: a pose graph over the visited nodes, solved by least squares.

Beyond the paper. The IEKF (§3.2, ``iekf``) corrects the actual edges around each closed loop,
but the poses it leaves still carry every edge's odometry and ICP error off the loops: in the
simulator the nodes of a finished run were 5-10 cm and 0.5 degree (median) off the truth, and a
map drawn from them shows walls doubled by a cell or two. Before the final map is drawn
(``Explorer.render_map``), every pair of visited nodes closer than ``refine.max_pair_distance``
(``close_pairs``), and each keyframe (a scan taken while tracking between nodes) with its
nearest nodes and keyframes (``keyframe_pairs``), is matched by ICP from its current relative
pose (``scan_matching.refine_pose``), and the poses that agree best with all accepted matches
and, weakly, with the tree's actual edges and the keyframes' odometry links are found by
``scipy.optimize.least_squares`` with a robust loss, the root held fixed. The nodes alone, 5-10
m apart, leave the map locally right and globally bent (ARCHITECTURE.md, Keyframes).

A match is accepted on eq. 3's ratio, or on its free-space consistency
(``scan_matching.consistency_counts``): enough points matched, and few walls of either scan
in the other's free space. Eq. 3 alone rejects most matches across a door or between the two
ends of a room, where the scans share a small part of what they saw; on the hall (start 3)
it left the match graph in ten groups joined only by odometry, their headings 1-3 degrees
apart, and the final map turned by 1.5 degrees.

A match pins the translation only across the walls it sees: its translational information is
the ``normal_information`` of the part of the second cloud that the first also saw (a
corridor's length stays free), so a corridor match cannot pull nodes along the corridor.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import logging
import pickle
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from frontier_tree_explorer.core import processes
from frontier_tree_explorer.core import scan_matching as sm
from frontier_tree_explorer.core.config import RefineConfig
from frontier_tree_explorer.core.errors import ScanMatchError
from frontier_tree_explorer.core.geometry import inverse, relative, relative_many, wrap_angle

# Standard deviations of a pairwise match along a pinned direction [m] and of its heading [rad]:
# with point-to-line ICP (``match_pair``) the node matches of the hall's start 0 were 0.6 cm and
# 0.033 degree off the truth (90th percentile); point to point (1.35 cm, 0.087 degree) these
# were 2 cm and 0.005 rad
MATCH_SIGMA_M = 0.01
MATCH_SIGMA_RAD = 0.0025
# A match whose surfaces lie nearer than this to where they turn it (``scan_matching.lever_arm``)
# has its heading's standard deviation raised by this over the lever arm: on
# ipa_room_segmentation/lab_a start 5 (with ``explore.induce_from_keyframes``) every one of the
# 10 of 1922 matches more than 0.3 degree off the truth (up to 0.8) had a lever arm under 1 m
# (76 did: median 0.07, 90th percentile 0.33 degree), none of the 1841 at 1 m or more above 0.24
# degree; the root's match with one of them turned the whole final map by 0.38 degree [m]
LEVER_ARM_M = 1.5
# Added to an actual edge's odometry standard deviations (its covariance can be near 0) [m], [rad].
EDGE_FLOOR_M = 0.02
EDGE_FLOOR_RAD = 0.005
# A direction a match does not pin keeps this share of the information of the best one.
INFORMATION_FLOOR = 0.01
# Robust loss scale in standard deviations (scipy's soft_l1): larger residuals count less.
LOSS_SCALE = 2.0
# A pair's match whose whitened residual in a first solution exceeds this many standard
# deviations is dropped before the final one (``solve``). At 5, two matches half a degree off
# (room_with_corner start 1, BFS: pairs 6 m apart sharing a tenth of their points, 4.9 sigma
# at the true poses) bent the first solution until they sat at 2.2 sigma and kept a wing of
# the map turned by 0.2 degree (coverage 0.980; 0.990 at 2). The right matches sit far below
# (median 0.17, 90th percentile 0.52 there): at 2 the benchmark set's BFS final maps reach
# 0.99 on 127 of 140 runs instead of 126 (docs/RESULTS.md, twenty-fifth session)
OUTLIER_SIGMAS = 2.0
# ``MatchWorkers``: fewer pairs are matched in this process (a refinement of the hall matches
# about 1500 per round); the pairs go to the processes in this many parts per process
MIN_PARALLEL_PAIRS = 200
CHUNKS_PER_PROCESS = 4
# ``MatchMemory``: a pair whose relative pose moved less than this share of a match's standard
# deviations since its last match keeps that match (or its rejection)
KEEP_SHARE = 0.5
# ``MatchAhead``: scans with fewer finite points are not matched (as in ``match_constraints``)
MIN_SCAN_POINTS = 10
# ``SharedMatching``: the pairs go out in parts of this many, and the match-ahead process holds
# this many parts at a time (one it matches, one waiting, so that it does not idle)
SHARE_PART = 16
SHARE_QUEUED = 2
# ``disagreements``: an edge whose whitened residual in the refined graph exceeds this many
# standard deviations is logged (the map and the odometry there do not agree)
DISAGREEMENT_SIGMAS = 10.0
# ``loop_pairs``: a pair closer than the scanners' range whose shortest way over the matched and
# linked pairs is longer than this many times their distance closes a loop
LOOP_DETOUR = 3.0
LOOP_PAIRS_PER_SCAN = 2

LOG = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Constraint:
    """A measured pose ``z`` (3,) of node ``j`` in node ``i``'s frame and its whitening (3, 3)."""

    i: int
    j: int
    z: NDArray[np.float64]
    sqrt_information: NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class ScanFeatures:
    """What matching needs of one scan: its finite points (N, 2) in its own frame, their range
    profile, cKDTree and normals (``scan_matching.surface_normals``)."""

    cloud: NDArray[np.float64]
    profile: sm.RangeProfile
    tree: cKDTree
    normals: sm.Normals


class ScanSet:
    """The scans a refinement matches, each's ``ScanFeatures`` computed once when first needed.

    ``clouds`` (N, 2) and ``free_endpoints`` (M, 2) (the readings without a return), each in
    its scan's frame. One set serves every round of a refinement (``refine.rounds``): the
    normals alone took a tenth of a two-round refinement when computed per round.
    """

    def __init__(
        self,
        clouds: Mapping[int, NDArray[np.float64]],
        free_endpoints: Mapping[int, NDArray[np.float64] | None] | None = None,
    ) -> None:
        self.clouds: dict[int, NDArray[np.float64]] = {}
        self.free_endpoints: dict[int, NDArray[np.float64] | None] = {}
        self._features: dict[int, ScanFeatures] = {}
        self.add(clouds, free_endpoints)

    def add(
        self,
        clouds: Mapping[int, NDArray[np.float64]],
        free_endpoints: Mapping[int, NDArray[np.float64] | None] | None = None,
    ) -> None:
        """Add scans (a scan already held is replaced, its features computed again)."""
        for n, cloud in clouds.items():
            self.clouds[n] = sm.finite_points(cloud)  # finite only: the normals must fit ICP's
            self._features.pop(n, None)
        self.free_endpoints.update(free_endpoints or {})

    def features(self, n: int) -> ScanFeatures:
        """The features of scan ``n``."""
        if n not in self._features:
            cloud = self.clouds[n]
            self._features[n] = ScanFeatures(
                cloud, sm.RangeProfile.of(cloud, self.free_endpoints.get(n)), cKDTree(cloud),
                sm.surface_normals(cloud),
            )
        return self._features[n]


@dataclasses.dataclass(frozen=True)
class MatchSettings:
    """How a refinement matches a pair: ``RefineConfig`` (acceptance, ``voxel_pyramid``) and the
    correspondence distance of ICP and eq. 3 [m]."""

    config: RefineConfig
    correspondence_distance: float = 0.1  # [m]


def match_constraints(
    poses: Mapping[int, NDArray[np.float64]],
    clouds: Mapping[int, NDArray[np.float64]] | ScanSet,
    config: RefineConfig,
    *,
    free_endpoints: Mapping[int, NDArray[np.float64] | None] | None = None,
    correspondence_distance: float = 0.1,
    pairs: Sequence[tuple[int, int]] | None = None,
    workers: MatchWorkers | SharedMatching | None = None,
    memory: MatchMemory | None = None,
) -> list[Constraint]:
    """Match ``pairs`` of scans (every two closer than ``max_pair_distance`` when None).

    ``poses`` (3,) of the visited nodes (and keyframes); their scans as a ``ScanSet`` or as
    ``clouds`` (N, 2) and ``free_endpoints`` (M, 2) (the readings without a return; all in the
    scan's frame). A match within ``max_correction_m`` / ``max_correction_rad`` of the current
    relative pose is accepted with a matching ratio (eq. 3) of at least ``min_ratio``, or when
    it is consistent both ways (``_consistent``); the accepted constraints. Both tests count a
    point as matched only on a wall face turned the same way (``scan_matching.same_face``): on
    explore_bench's 0.1 m walls ICP slid one face of a wall onto the other (10-30 cm, up to 5
    degrees off) and the matches passed on the points of the two faces; room_with_corner start
    2 kept its final map 8.6 cm off the truth (coverage 0.969), 1.4 cm with faces (0.990).
    ``workers`` (made for the same scans and settings, else ``ValueError``) match the pairs in
    other processes (``MatchWorkers``, ``SharedMatching``); the constraints are the same.
    ``memory`` (one per refinement) keeps each pair's match and hands back the ones still valid
    (``MatchMemory``) instead of matching them again.
    """
    scans = clouds if isinstance(clouds, ScanSet) else ScanSet(clouds, free_endpoints)
    ids = sorted(
        n for n in poses if n in scans.clouds and len(scans.clouds[n]) >= MIN_SCAN_POINTS
    )
    if len(ids) < 2:
        return []
    if pairs is None:
        pairs = close_pairs({n: poses[n] for n in ids}, config.max_pair_distance)
    usable = set(ids)
    jobs = [(i, j, relative(poses[i], poses[j])) for i, j in pairs
            if i in usable and j in usable]
    settings = MatchSettings(config, correspondence_distance)
    if workers is not None and (workers.settings != settings or workers.scans is not scans):
        msg = f'match workers made for other scans or settings ({workers.settings}): {settings}'
        raise ValueError(msg)
    kept = memory.recall(jobs) if memory is not None else [None] * len(jobs)
    todo = [job for job, known in zip(jobs, kept, strict=True) if known is None]
    found = workers.match(todo) if workers is not None else None
    if found is None:
        found = [match_pair(scans, i, j, guess, settings) for i, j, guess in todo]
    if memory is not None:
        memory.remember(todo, found)
    matched = iter(found)
    results = [next(matched) if known is None else known.constraint for known in kept]
    return [c for c in results if c is not None]


@dataclasses.dataclass(frozen=True)
class PairMatch:
    """What matching a pair found: the relative pose (3,) ICP started from and the accepted
    constraint, or None when the match was rejected; ``ahead``: matched during the
    exploration (``MatchAhead``)."""

    guess: NDArray[np.float64]
    constraint: Constraint | None
    ahead: bool = False


class MatchMemory:
    """Each pair's last match in a refinement, kept while the pair's relative pose stays put.

    A round after the first (``refine.rounds``) starts each pair's ICP from the poses the last
    round's solve found. Most pairs' solved relative pose lies where their last match put it,
    and ICP from its own result finds it again: on the hall (start 0) 987 of 1261 accepted
    pairs started within 5 mm and 0.03 degree of their first match, and the second round moved
    those by 0.12 mm (median). Such a pair keeps its match: one whose relative pose moved less
    than ``KEEP_SHARE`` of a match's standard deviations (``MATCH_SIGMA_M``,
    ``MATCH_SIGMA_RAD``) from the accepted match, or, for a rejected pair, from the guess it
    was rejected from. The rest, the pairs the solve moved, are matched again.

    A pair matched during the exploration (``MatchAhead``, ``ahead``) was matched from its
    relative pose then, not from a solve's: it holds while its relative pose stays within the
    same share of the deviations of the pose it was matched from (ICP from there finds the
    same match), and once recalled it is a match like the others for the later rounds. Its
    acceptance (``max_correction_m`` from the pose it was matched from) is not tested again:
    the pose moved less than a match's deviation.
    """

    def __init__(self, last: Mapping[tuple[int, int], PairMatch] | None = None) -> None:
        """``last``: each pair's match found before (``MatchAhead.memory``), if any."""
        self._last: dict[tuple[int, int], PairMatch] = dict(last or {})

    def recall(
        self, jobs: Sequence[tuple[int, int, NDArray[np.float64]]]
    ) -> list[PairMatch | None]:
        """For each ``(i, j, guess)`` job the last match if it still holds, else None."""
        kept = [self._holding(i, j, guess) for i, j, guess in jobs]
        for (i, j, _guess), last in zip(jobs, kept, strict=True):
            if last is not None and last.ahead:
                self._last[(i, j)] = dataclasses.replace(last, ahead=False)
        return kept

    def remember(
        self,
        jobs: Sequence[tuple[int, int, NDArray[np.float64]]],
        found: Sequence[Constraint | None],
    ) -> None:
        """Keep what matching each ``(i, j, guess)`` job found."""
        for (i, j, guess), constraint in zip(jobs, found, strict=True):
            self._last[(i, j)] = PairMatch(np.asarray(guess, dtype=float), constraint)

    def _holding(self, i: int, j: int, guess: NDArray[np.float64]) -> PairMatch | None:
        last = self._last.get((i, j))
        if last is None:
            return None
        anchor = last.guess if last.constraint is None or last.ahead else last.constraint.z
        moved = relative(anchor, guess)
        if (
            np.hypot(moved[0], moved[1]) < KEEP_SHARE * MATCH_SIGMA_M
            and abs(moved[2]) < KEEP_SHARE * MATCH_SIGMA_RAD
        ):
            return last
        return None


def match_pair(
    scans: ScanSet, i: int, j: int, guess: NDArray[np.float64], settings: MatchSettings
) -> Constraint | None:
    """Match scan ``j`` on scan ``i`` by ICP from the relative pose ``guess`` (3,); the
    constraint if the match is accepted (``match_constraints``), else None.

    The kiss-icp pyramid (``refine.voxel_pyramid``) ends in point-to-line ICP
    (``scan_matching.align_point_to_line``): point to point, the matches of the hall's nodes
    (start 0) were 0.28 cm (median) and 1.35 cm (90th percentile) off the truth, and the final
    map's walls a cell thicker where two scans disagreed by that much (coverage 0.9939);
    with it 0.16 and 0.61 cm (0.9981). The pair's poses are within ``max_correction_m`` of each
    other, so the coarse levels of the loop closing's pyramid are not needed.
    """
    first, second = scans.features(i), scans.features(j)
    config, distance = settings.config, settings.correspondence_distance
    try:
        result = sm.refine_pose(
            first.cloud, second.cloud, guess,
            correspondence_distance=distance, voxel_pyramid=tuple(config.voxel_pyramid),
            both_clouds=True, normals=(first.normals, second.normals),
            reference_tree=first.tree, same_face_ratio=True, point_to_line=True,
        )
    except ScanMatchError:
        return None
    off = relative(guess, result.transform)
    if (
        np.hypot(off[0], off[1]) > config.max_correction_m
        or abs(off[2]) > config.max_correction_rad
    ):
        return None
    if result.matching_ratio < config.min_ratio and not _consistent(
        first, second, result.transform, config, distance,
    ):
        return None
    seen = sm.overlap(first.cloud, second.cloud, result.transform, distance,
                      reference_tree=first.tree)
    return Constraint(i, j, np.asarray(result.transform, dtype=float),
                      _match_whitening(second.cloud, seen, second.normals))


class MatchWorkers:
    """Processes that match a refinement's pairs (``match_pair``) in parallel.

    Each pair's match is independent of the others, so the constraints come back in pair order
    exactly as one process finds them. ICP (kiss-icp) holds Python's lock, so threads would not
    help; the processes (``processes.worker_context``) start when first asked, take the scans once,
    keep each scan's features for every round, and stop with ``close`` (or the ``with``
    block). ``match`` returns None when the job is too small to be worth the processes' start
    (about half a second), or when the processes cannot start or fail; the caller then matches
    in its own process.
    """

    def __init__(
        self,
        scans: ScanSet,
        settings: MatchSettings,
        processes: int,
        min_pairs: int = MIN_PARALLEL_PAIRS,
    ) -> None:
        self._scans = scans
        self._settings = settings
        self._processes = processes
        self._min_pairs = min_pairs
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None
        self._folder: tempfile.TemporaryDirectory[str] | None = None
        self._failed = False

    def match(
        self, jobs: Sequence[tuple[int, int, NDArray[np.float64]]]
    ) -> list[Constraint | None] | None:
        """``match_pair`` of each ``(i, j, guess)`` job, in order; None if not done here."""
        if self._processes < 2 or len(jobs) < self._min_pairs or self._failed:
            return None
        chunk = -(-len(jobs) // (CHUNKS_PER_PROCESS * self._processes))
        try:
            if self._executor is None:
                self._executor = self._start()
            with processes.main_script_hidden():  # the processes start here, in map
                parts = self._executor.map(
                    _match_jobs, [jobs[k:k + chunk] for k in range(0, len(jobs), chunk)]
                )
            return [c for part in parts for c in part]
        except (OSError, RuntimeError, concurrent.futures.process.BrokenProcessPool) as exc:
            LOG.warning('matching in %d processes failed (%s); matching here instead',
                        self._processes, exc)
            self._failed = True
            self.close()
            return None

    def _start(self) -> concurrent.futures.ProcessPoolExecutor:
        """Start the processes; they read the scans from a file in a temporary directory.

        Handed over in the processes' start arguments instead, the scans (13 MB on the hall)
        went down a pipe that each process empties only once it has imported this package,
        one process after the other: 0.75 s each.
        """
        self._folder = tempfile.TemporaryDirectory(prefix='frontier_tree_scans_')
        path = Path(self._folder.name) / 'scans.pickle'
        with path.open('wb') as out:
            pickle.dump((self._scans.clouds, self._scans.free_endpoints), out,
                        protocol=pickle.HIGHEST_PROTOCOL)
        return concurrent.futures.ProcessPoolExecutor(
            max_workers=self._processes, mp_context=processes.worker_context(),
            initializer=_start_worker, initargs=(str(path), self._settings),
        )

    @property
    def settings(self) -> MatchSettings:
        """What the processes match with."""
        return self._settings

    @property
    def scans(self) -> ScanSet:
        """The scans the processes match."""
        return self._scans

    @property
    def started(self) -> bool:
        """Whether the processes are running."""
        return self._executor is not None

    def close(self) -> None:
        """Stop the processes."""
        if self._executor is not None:
            self._executor.shutdown(cancel_futures=True)
            self._executor = None
        if self._folder is not None:
            self._folder.cleanup()
            self._folder = None

    def __enter__(self) -> MatchWorkers:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


# A worker process's scans and settings (``_start_worker``).
_WORKER: dict[str, object] = {}


def _start_worker(path: str, settings: MatchSettings) -> None:
    processes.leave_interrupts_to_parent()
    with Path(path).open('rb') as scans:  # written by MatchWorkers._start
        clouds, free_endpoints = pickle.load(scans)
    _WORKER['scans'] = ScanSet(clouds, free_endpoints)
    _WORKER['settings'] = settings


def _match_jobs(
    jobs: Sequence[tuple[int, int, NDArray[np.float64]]],
) -> list[Constraint | None]:
    scans, settings = _WORKER['scans'], _WORKER['settings']
    return [match_pair(scans, i, j, guess, settings) for i, j, guess in jobs]


class MatchAhead:
    """The refinement's pairs matched while the robot explores, in one process of their own.

    During an exploration one core idles: the explorer holds Python's lock. A pair of scans
    (``close_pairs``, ``keyframe_pairs``) is there to match once both scans exist and lie close,
    and its relative pose then rarely moves again: on the hall (start 0) 1243 of the 1521 pairs
    of the final refinement were within 5 mm and 0.07 degree of their relative pose when they
    first came close. ``submit`` hands each new pair, once, with its relative pose then, and the
    scans the process does not yet hold, to the process; ``memory`` waits for what it found and
    returns it as a ``MatchMemory`` for the refinement, whose first round matches only the pairs
    that moved since (``MatchMemory``). Which pairs are matched from which poses depends on the
    exploration's steps alone, not on the process's speed: the refinement is the same on a slow
    machine. A process that cannot start or dies is logged and its pairs left to the refinement.
    """

    def __init__(self, settings: MatchSettings) -> None:
        self._settings = settings
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None
        self._sent: set[int] = set()  # the scans the process holds
        self._usable: set[int] = set()  # those with enough points to match
        self._submitted: set[tuple[int, int]] = set()
        self._pending: list[tuple[list[tuple[int, int, NDArray[np.float64]]],
                                  concurrent.futures.Future]] = []
        self._found: dict[tuple[int, int], PairMatch] = {}
        self._stopped = False  # closed, or the process failed

    def submit(
        self,
        poses: Mapping[int, NDArray[np.float64]],
        clouds: Mapping[int, NDArray[np.float64]],
        free_endpoints: Mapping[int, NDArray[np.float64] | None],
        pairs: Sequence[tuple[int, int]],
    ) -> int:
        """Match the ``pairs`` not submitted before from their relative ``poses`` (3,) now.

        ``clouds`` (N, 2) and ``free_endpoints`` (M, 2) as for ``ScanSet``; a scan is sent once
        (a node's or keyframe's scan does not change). Returns how many pairs were submitted.
        """
        if self._stopped:
            return 0
        new = {n: sm.finite_points(clouds[n]) for n in {n for p in pairs for n in p}
               if n not in self._sent and n in clouds}
        self._usable.update(n for n, cloud in new.items() if len(cloud) >= MIN_SCAN_POINTS)
        jobs = [(i, j, relative(poses[i], poses[j])) for i, j in pairs
                if (i, j) not in self._submitted and i in self._usable and j in self._usable]
        if not jobs:
            return 0
        scans = ({n: new[n] for n in sorted(new)},
                 {n: free_endpoints.get(n) for n in sorted(new)})
        try:
            if self._executor is None:
                self._executor = concurrent.futures.ProcessPoolExecutor(
                    max_workers=1, mp_context=processes.worker_context(),
                    initializer=_start_ahead, initargs=(self._settings,),
                )
            with processes.main_script_hidden():  # the process starts here
                future = self._executor.submit(_match_ahead_jobs, scans, jobs)
        except (OSError, RuntimeError, concurrent.futures.process.BrokenProcessPool) as exc:
            self.fail(exc)
            return 0
        self._sent.update(new)
        self._submitted.update((i, j) for i, j, _ in jobs)
        self._pending.append((jobs, future))
        return len(jobs)

    def memory(self) -> MatchMemory:
        """Wait for the pairs submitted; a ``MatchMemory`` that holds what matching them found."""
        pending, self._pending = self._pending, []
        for jobs, future in pending:
            try:
                found = future.result()
            except concurrent.futures.CancelledError:  # closed before it ran
                continue
            except (OSError, RuntimeError, concurrent.futures.process.BrokenProcessPool) as exc:
                self.fail(exc)
                break
            for (i, j, guess), constraint in zip(jobs, found, strict=True):
                self._found[(i, j)] = PairMatch(guess, constraint, ahead=True)
        return MatchMemory(self._found)

    @property
    def matched(self) -> int:
        """How many pairs the process has matched (after ``memory``)."""
        return len(self._found)

    @property
    def running(self) -> bool:
        """Whether the process runs and takes pairs (started, not closed, not failed)."""
        return self._executor is not None and not self._stopped

    def holds(self, i: int, j: int) -> bool:
        """Whether the process holds both scans ``i`` and ``j`` and can match them."""
        return self.running and i in self._usable and j in self._usable

    def match_part(
        self, jobs: Sequence[tuple[int, int, NDArray[np.float64]]]
    ) -> concurrent.futures.Future | None:
        """Hand ``match_pair`` of each ``(i, j, guess)`` job (scans it ``holds``) to the
        process; the future of their constraints in order, or None if it cannot take them."""
        if not self.running:
            return None
        try:
            return self._executor.submit(_match_jobs, jobs)
        except (RuntimeError, concurrent.futures.process.BrokenProcessPool) as exc:
            self.fail(exc)
            return None

    def close(self) -> None:
        """Stop the process for good: what it found stays for ``memory``, the pairs it had not
        matched yet are left to the refinement, and ``submit`` does nothing any more."""
        self._stopped = True
        if self._executor is not None:
            self._executor.shutdown(cancel_futures=True)
            self._executor = None

    def fail(self, exc: BaseException) -> None:
        """Log the process's failure ``exc`` and stop it: its pending pairs are dropped."""
        if self._stopped:  # closed, or a failure already logged
            return
        LOG.warning('matching ahead in another process failed (%s); the refinement matches '
                    'those pairs', exc)
        self._pending = []
        self.close()


class SharedMatching:
    """A refinement's pairs matched in the match-ahead process and in this one at once.

    At the end of an exploration with ``refine.match_ahead`` the process of ``MatchAhead``
    holds every scan with its features, and this process has nothing else to do while the
    refinement matches. Instead of starting ``MatchWorkers`` (each process imports this
    package, reads the scans and computes their features again: on the hall about a second of
    a 2.1-3.0 s refinement), the pairs are cut into parts of ``SHARE_PART``: the process takes
    parts from the front, ``SHARE_QUEUED`` at a time, and this process matches from the back
    until none is left, and first the parts with a scan the process does not hold. Each part's
    constraints come back in pair order, so they are those of one process; a process that fails
    is logged (``MatchAhead.fail``) and its parts are matched here. Same interface as
    ``MatchWorkers`` (``match``, ``settings``, ``scans``, a ``with`` block that stops nothing:
    the explorer closes the match-ahead process).
    """

    def __init__(self, ahead: MatchAhead, scans: ScanSet, settings: MatchSettings) -> None:
        self._ahead = ahead
        self._scans = scans
        self._settings = settings

    @property
    def settings(self) -> MatchSettings:
        """What the pairs are matched with."""
        return self._settings

    @property
    def scans(self) -> ScanSet:
        """The scans matched in this process."""
        return self._scans

    def match(
        self, jobs: Sequence[tuple[int, int, NDArray[np.float64]]]
    ) -> list[Constraint | None]:
        """``match_pair`` of each ``(i, j, guess)`` job, in order."""
        parts = [list(jobs[k:k + SHARE_PART]) for k in range(0, len(jobs), SHARE_PART)]
        found: list[list[Constraint | None] | None] = [None] * len(parts)
        shared = [all(self._ahead.holds(i, j) for i, j, _ in part) for part in parts]
        here = [k for k, ok in enumerate(shared) if not ok]
        queue = collections.deque(k for k, ok in enumerate(shared) if ok)
        running: dict[int, concurrent.futures.Future] = {}
        while here or queue or running:
            self._collect(running, found, here, wait=not (here or queue))
            while queue and len(running) < SHARE_QUEUED and self._ahead.running:
                k = queue.popleft()
                future = self._ahead.match_part(parts[k])
                if future is None:
                    here.append(k)
                    break
                running[k] = future
            k = here.pop() if here else queue.pop() if queue else None
            if k is not None:
                found[k] = [match_pair(self._scans, i, j, guess, self._settings)
                            for i, j, guess in parts[k]]
        return [c for part in found for c in part]

    def _collect(
        self,
        running: dict[int, concurrent.futures.Future],
        found: list[list[Constraint | None] | None],
        here: list[int],
        *,
        wait: bool,
    ) -> None:
        """Take the process's finished parts into ``found`` (after waiting for one if
        ``wait``); a part it failed on, and those it still held, go to ``here``."""
        if not running:
            return
        if wait:
            concurrent.futures.wait(running.values(),
                                    return_when=concurrent.futures.FIRST_COMPLETED)
        for k, future in list(running.items()):
            if not future.done():
                continue
            del running[k]
            try:
                found[k] = future.result()
            except (OSError, RuntimeError, concurrent.futures.CancelledError,
                    concurrent.futures.process.BrokenProcessPool) as exc:
                self._ahead.fail(exc)
                here.append(k)
        if not self._ahead.running:
            here.extend(running)
            running.clear()

    def __enter__(self) -> SharedMatching:
        return self

    def __exit__(self, *_exc: object) -> None:
        """Nothing to stop: the match-ahead process is the explorer's (``Explorer.close``)."""


def _start_ahead(settings: MatchSettings) -> None:
    processes.leave_interrupts_to_parent()
    _WORKER['scans'] = ScanSet({})
    _WORKER['settings'] = settings


def _match_ahead_jobs(
    scans: tuple[dict[int, NDArray[np.float64]], dict[int, NDArray[np.float64] | None]],
    jobs: Sequence[tuple[int, int, NDArray[np.float64]]],
) -> list[Constraint | None]:
    """``MatchAhead``'s process: add the new ``scans`` (clouds, free endpoints); match ``jobs``."""
    _WORKER['scans'].add(*scans)
    return _match_jobs(jobs)


def close_pairs(
    poses: Mapping[int, NDArray[np.float64]], distance: float
) -> list[tuple[int, int]]:
    """Every two ids whose poses (3,) lie closer than ``distance`` [m], ``(lower, higher)``."""
    ids = sorted(poses)
    if len(ids) < 2:
        return []
    xy = np.array([poses[n][:2] for n in ids])
    close = cKDTree(xy).query_pairs(distance, output_type='ndarray')
    return [(ids[a], ids[b]) for a, b in close]


def loop_pairs(
    poses: Mapping[int, NDArray[np.float64]],
    joined: Iterable[tuple[int, int]],
    distance: float,
    *,
    detour: float = LOOP_DETOUR,
    per_scan: int = LOOP_PAIRS_PER_SCAN,
) -> list[tuple[int, int]]:
    """The pairs closer than ``distance`` [m] that the ``joined`` pairs link only the long way.

    ``poses`` (3,) of every node and keyframe; ``joined``: the pairs already matched or linked
    by odometry. A pair is chosen when the shortest way between its two over ``joined`` (each
    pair as long as its two poses lie apart) is more than ``detour`` times their distance, or
    there is none: two scans a loop apart that see the same walls. Each scan gets at most
    ``per_scan`` of them, the nearest first. ``(lower, higher)`` ids.
    """
    ids = sorted(poses)
    n = len(ids)
    if n < 2:
        return []
    index = {v: i for i, v in enumerate(ids)}
    xy = np.array([poses[v][:2] for v in ids])
    edges = np.array([(index[a], index[b]) for a, b in joined if a in index and b in index],
                     dtype=np.int64).reshape(-1, 2)
    near = cKDTree(xy).query_pairs(distance, output_type='ndarray').reshape(-1, 2)
    near = near[~np.isin(near.min(axis=1) * n + near.max(axis=1),
                         edges.min(axis=1) * n + edges.max(axis=1))]
    if len(near) == 0:
        return []
    length = np.hypot(*(xy[edges[:, 0]] - xy[edges[:, 1]]).T)
    graph = csr_matrix((np.maximum(length, 1e-6), (edges[:, 0], edges[:, 1])), shape=(n, n))
    gap = np.hypot(*(xy[near[:, 0]] - xy[near[:, 1]]).T)
    sources, row = np.unique(near[:, 0], return_inverse=True)
    way = dijkstra(graph, directed=False, indices=sources, limit=detour * distance)
    far = way[row, near[:, 1]] > detour * gap
    chosen: list[tuple[int, int]] = []
    taken = np.zeros(n, dtype=np.int64)
    for k in np.flatnonzero(far)[np.argsort(gap[far], kind='stable')]:
        a, b = near[k]
        if taken[a] < per_scan and taken[b] < per_scan:
            taken[a] += 1
            taken[b] += 1
            chosen.append((min(ids[a], ids[b]), max(ids[a], ids[b])))
    return chosen


def keyframe_pairs(
    nodes: Mapping[int, NDArray[np.float64]],
    keyframes: Mapping[int, NDArray[np.float64]],
    linked: set[tuple[int, int]],
    config: RefineConfig,
) -> list[tuple[int, int]]:
    """The pairs to match for keyframes: each with its nearest nodes and nearest keyframes.

    ``nodes`` and ``keyframes`` map ids to poses (3,) (keyframe ids distinct from node ids);
    ``keyframe_node_matches`` nearest nodes and ``keyframe_matches`` nearest other keyframes
    within ``keyframe_radius`` [m], each pair once, leaving out the ``linked`` pairs
    ``(min id, max id)`` (consecutive keyframes, which odometry joins already).
    """
    if not keyframes or config.keyframe_node_matches == 0:
        return []
    kf_ids = sorted(keyframes)
    kf_xy = np.array([keyframes[k][:2] for k in kf_ids])
    chosen: dict[tuple[int, int], None] = {}
    wanted = ((nodes, config.keyframe_node_matches), (keyframes, config.keyframe_matches))
    for pool, count in wanted:
        ids = sorted(pool)
        if count == 0 or not ids:
            continue
        tree = cKDTree(np.array([pool[n][:2] for n in ids]))
        # a keyframe is its own nearest keyframe, and linked pairs are skipped: ask for more
        extra = 1 + 2 * (pool is keyframes)
        dist, index = tree.query(kf_xy, k=min(count + extra, len(ids)),
                                 distance_upper_bound=config.keyframe_radius)
        for k, row_d, row_i in zip(kf_ids, dist.reshape(len(kf_ids), -1),
                                   index.reshape(len(kf_ids), -1), strict=True):
            taken = 0
            for d, i in zip(row_d, row_i, strict=True):
                if taken == count or not np.isfinite(d):
                    break
                key = (min(k, ids[i]), max(k, ids[i]))
                if ids[i] == k or key in linked:
                    continue
                chosen.setdefault(key, None)
                taken += 1
    return list(chosen)


def _consistent(
    first: ScanFeatures,
    second: ScanFeatures,
    transform: NDArray[np.float64],
    config: RefineConfig,
    distance: float,
) -> bool:
    """Whether the match ``transform`` (3,) of ``second`` in ``first`` is consistent both ways.

    In each direction at least ``min_consistent_points`` points match on faces turned the same
    way, and of the matched and seen-through points (``scan_matching.consistency_counts``) at
    least ``min_consistency`` are matched.
    """
    for ref, cur, pose in ((first, second, transform), (second, first, inverse(transform))):
        matched, through = sm.consistency_counts(
            ref.cloud, ref.profile, cur.cloud, pose, distance=distance, reference_tree=ref.tree,
            normals=(ref.normals, cur.normals),
        )
        if matched < config.min_consistent_points:
            return False
        if matched < config.min_consistency * (matched + through):
            return False
    return True


def edge_constraints(
    edges: Mapping[tuple[int, int], tuple[NDArray[np.float64], NDArray[np.float64]]],
) -> list[Constraint]:
    """The tree's actual edges ``(i, j) -> (transform (3,), covariance (3, 3))`` as constraints.

    The edges as they were made on arrival (odometry corrected by localization), with their
    odometry covariance (``odometry.edge_covariance``, in ``i``'s frame) plus a floor of
    ``EDGE_FLOOR_M`` / ``EDGE_FLOOR_RAD``: not the IEKF's corrected edges, whose zero
    covariance would make each loop's correction final.
    """
    out = []
    floor = np.diag([EDGE_FLOOR_M**2, EDGE_FLOOR_M**2, EDGE_FLOOR_RAD**2])
    for (i, j), (z, cov) in edges.items():
        z = np.asarray(z, dtype=float)
        c, s = np.cos(z[2]), np.sin(z[2])
        to_j = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # i's axes -> j's axes
        cov_j = to_j @ (np.asarray(cov, dtype=float) + floor) @ to_j.T
        out.append(Constraint(i, j, z, np.linalg.inv(np.linalg.cholesky(cov_j))))
    return out


def _match_whitening(
    cloud: NDArray[np.float64], seen: NDArray[np.bool_], normals: sm.Normals
) -> NDArray[np.float64]:
    """The (3, 3) whitening of a match: normal information across, heading by its sigma.

    The normal information and the lever arm (``LEVER_ARM_M``) are those of the ``seen`` (N,)
    part of ``cloud`` (N, 2): the points the other cloud also saw (``scan_matching.overlap``);
    ``normals`` are the cloud's.
    """
    line = sm.line_information(cloud, mask=seen, normals=normals)
    arm = sm.lever_arm_of(line)
    heading_sigma = MATCH_SIGMA_RAD * max(1.0, LEVER_ARM_M / max(arm, 1e-3))
    info = line[:2, :2]  # the normal information (scan_matching.normal_information)
    vals, vecs = np.linalg.eigh(info)
    top = max(float(vals[-1]), 1e-12)
    scaled = np.maximum(vals / top, INFORMATION_FLOOR)
    sqrt_info = (vecs * np.sqrt(scaled)) @ vecs.T / MATCH_SIGMA_M
    out = np.zeros((3, 3))
    out[:2, :2] = sqrt_info
    out[2, 2] = 1.0 / heading_sigma
    return out


def solve(
    poses: Mapping[int, NDArray[np.float64]],
    matches: Sequence[Constraint],
    edges: Sequence[Constraint],
    fixed: int,
) -> tuple[dict[int, NDArray[np.float64]], int]:
    """The refined poses from pair ``matches`` and tree ``edges``; and how many matches failed.

    ``optimize`` on all of them first; the matches whose whitened residual there exceeds
    ``OUTLIER_SIGMAS`` are dropped, and ``optimize`` runs again from ``poses`` without them.
    The robust loss lets a wrong match (ICP turned by a degree or two, which the consistency
    test lets through in rooms that repeat) still pull with a constant force; on
    ipa_room_segmentation/lab_a start 5 some 30 of 460 matches were more than 0.6 degree off,
    and the refinement lowered the coverage from 0.910 to 0.884; without the outliers, 0.914.
    """
    first = optimize(poses, [*matches, *edges], fixed)
    norms = residual_norms(first, matches)
    kept = [c for c, r in zip(matches, norms, strict=True) if r <= OUTLIER_SIGMAS]
    if len(kept) == len(matches):
        return first, 0
    return optimize(poses, [*kept, *edges], fixed), len(matches) - len(kept)


def residual_norms(
    poses: Mapping[int, NDArray[np.float64]], constraints: Sequence[Constraint]
) -> NDArray[np.float64]:
    """The (K,) norms of the constraints' whitened residuals (``optimize``) at ``poses``."""
    if not constraints:
        return np.zeros(0)
    pi = np.array([poses[c.i] for c in constraints], dtype=float)
    pj = np.array([poses[c.j] for c in constraints], dtype=float)
    z = np.array([c.z for c in constraints], dtype=float)
    w = np.array([c.sqrt_information for c in constraints], dtype=float)
    err = relative_many(z, relative_many(pi, pj))
    return np.linalg.norm(np.einsum('kij,kj->ki', w, err), axis=1)


@dataclasses.dataclass(frozen=True)
class Disagreement:
    """An edge ``i -> j`` the refined poses do not keep: its whitened residual ``sigmas``, and
    how far the refined pose of ``j`` lies from the edge's [m] and turned from it [rad]."""

    i: int
    j: int
    sigmas: float
    offset_m: float
    offset_rad: float


def disagreements(
    poses: Mapping[int, NDArray[np.float64]],
    edges: Sequence[Constraint],
    sigmas: float = DISAGREEMENT_SIGMAS,
    *,
    norms: NDArray[np.float64] | None = None,
) -> list[Disagreement]:
    """The ``edges`` whose whitened residual at ``poses`` exceeds ``sigmas``, largest first.

    After ``solve`` the matches have placed the nodes; an odometry edge they pull far from
    its own measurement means that the matches or the odometry are wrong there: a corridor's
    matches slid along it, or a wheel that slipped. ``norms``: the edges' ``residual_norms``
    at ``poses`` if already computed.
    """
    if norms is None:
        norms = residual_norms(poses, edges)
    out = []
    for c, r in zip(edges, norms, strict=True):
        if r > sigmas:
            err = relative(c.z, relative(poses[c.i], poses[c.j]))
            out.append(Disagreement(c.i, c.j, float(r), float(np.hypot(err[0], err[1])),
                                    abs(float(wrap_angle(err[2])))))
    return sorted(out, key=lambda d: -d.sigmas)


def optimize(
    poses: Mapping[int, NDArray[np.float64]],
    constraints: Sequence[Constraint],
    fixed: int,
) -> dict[int, NDArray[np.float64]]:
    """Return the poses (3,) that minimise the robust whitened residuals; ``fixed`` stays put.

    Residual of a constraint: the error pose ``relative(z, relative(P_i, P_j))`` (in node
    ``j``'s measured frame, where its cloud's normals are), whitened. Nodes no constraint
    touches keep their pose.
    """
    used = sorted({c.i for c in constraints} | {c.j for c in constraints})
    free = [n for n in used if n != fixed]
    out = {n: np.asarray(p, dtype=float).copy() for n, p in poses.items()}
    if not free or fixed not in poses:
        return out
    index = {n: k for k, n in enumerate(free)}
    x0 = np.concatenate([out[n] for n in free])
    # every used node's row in one (M, 3) pose array: the free ones from x, the rest fixed
    rows = {n: k for k, n in enumerate(used)}
    base = np.array([out[n] for n in used], dtype=float)
    free_rows = np.array([rows[n] for n in free])
    ci = np.array([rows[c.i] for c in constraints])
    cj = np.array([rows[c.j] for c in constraints])
    z = np.array([c.z for c in constraints], dtype=float)
    w = np.array([c.sqrt_information for c in constraints], dtype=float)

    def poses_of(x: NDArray[np.float64]) -> NDArray[np.float64]:
        p = base.copy()
        p[free_rows] = x.reshape(-1, 3)
        return p

    def residuals(x: NDArray[np.float64]) -> NDArray[np.float64]:
        p = poses_of(x)
        err = relative_many(z, relative_many(p[ci], p[cj]))
        return np.einsum('kij,kj->ki', w, err).ravel()

    # the Jacobian's non-zero (3, 3) blocks: constraint k's rows, node i's and node j's columns
    # where they are free (the fixed node has none)
    col_of = np.full(len(used), -1)
    col_of[free_rows] = np.arange(len(free))
    blocks_i, blocks_j = col_of[ci] >= 0, col_of[cj] >= 0
    k_all = np.arange(len(constraints))
    block_rows = np.concatenate([k_all[blocks_i], k_all[blocks_j]])
    block_cols = np.concatenate([col_of[ci][blocks_i], col_of[cj][blocks_j]])
    r3, c3 = np.meshgrid(np.arange(3), np.arange(3), indexing='ij')
    rows_nz = (3 * block_rows[:, None, None] + r3).ravel()
    cols_nz = (3 * block_cols[:, None, None] + c3).ravel()
    shape = (3 * len(constraints), 3 * len(free))

    def jacobian(x: NDArray[np.float64]) -> csr_matrix:
        """The residuals' Jacobian (analytic: scipy's finite differences took a third of
        ``solve``), from ``e = relative(z, d)``, ``d = relative(P_i, P_j)``."""
        p = poses_of(x)
        pi, pj = p[ci], p[cj]
        d = relative_many(pi, pj)
        a = pi[:, 2] + z[:, 2]  # e's translation is R(-theta_i - theta_z) (t_j - t_i - ...)
        ca, sa = np.cos(a), np.sin(a)
        cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
        j_i = np.zeros((len(z), 3, 3))
        j_i[:, 0, 0], j_i[:, 0, 1], j_i[:, 1, 0], j_i[:, 1, 1] = -ca, -sa, sa, -ca
        # d(R(-theta_i) (t_j - t_i)) / d theta_i = (d_y, -d_x), turned by R(-theta_z)
        j_i[:, 0, 2] = cz * d[:, 1] - sz * d[:, 0]
        j_i[:, 1, 2] = -sz * d[:, 1] - cz * d[:, 0]
        j_i[:, 2, 2] = -1.0
        j_j = np.zeros((len(z), 3, 3))
        j_j[:, :2, :2] = -j_i[:, :2, :2]
        j_j[:, 2, 2] = 1.0
        data = np.concatenate([(w @ j_i)[blocks_i], (w @ j_j)[blocks_j]]).ravel()
        return csr_matrix((data, (rows_nz, cols_nz)), shape=shape)

    solution = least_squares(
        residuals, x0, jac=jacobian, loss='soft_l1', f_scale=LOSS_SCALE,
        method='trf', x_scale='jac', max_nfev=50,
    )
    for n in free:
        pose = solution.x[3 * index[n]: 3 * index[n] + 3].copy()
        pose[2] = wrap_angle(pose[2])
        out[n] = pose
    return out
