"""Loop-closing scan matching (§3.2): direction histograms, eqs. 1 to 3, and ICP.

A cloud's *direction histogram* counts, for each point, the direction of the line fitted to it
and its two neighbours (mod 180 deg, 180 one-degree bins, normalised to sum 1). Two clouds of one
place seen with headings differing by ``theta`` have histograms shifted by ``theta`` bins, so the
best circular shift (eq. 2) is a rotation guess, up to the 180 deg ambiguity of a line direction:
``theta`` and ``theta + pi`` are both tried.

``match_scans`` then, for each heading guess, runs a correlative translation search on a
likelihood field of the reference cloud (DESIGN.md §5: translation matters as much as heading),
refines the best guesses with kiss-icp on a coarse-to-fine voxel pyramid (points lifted to 3D with
``z = 0``; the result is projected back to SE(2)) and keeps the transform with the highest
matching ratio (eq. 3).

Convention: ``MatchResult.transform`` is the pose of the current cloud's frame in the reference
cloud's frame, so ``reference ~ transform_points(transform, current)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence

import numpy as np
from kiss_icp.pybind import kiss_icp_pybind
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from frontier_tree_explorer.core.errors import ScanMatchError
from frontier_tree_explorer.core.geometry import (
    compose,
    inverse,
    rotation_matrix,
    transform_points,
    wrap_angle,
)

HISTOGRAM_BINS = 180
MIN_POINTS = 10
# D_B when the histograms share no bin (sum sqrt(h1 h2) = 0): -ln(1e-12), finite.
MAX_BHATTACHARYYA = float(-np.log(1e-12))
# Neighbourhood of a surface normal (``normal_information``) [m]: many times the range noise.
NORMAL_RADIUS = 0.3
# How many clouds' normals ``surface_normals`` keeps: a cloud of 1000 points takes about 33 kB
# (its bytes as the key, and the normals), 17 MB for all; the hall's refinement holds 333 scans.
NORMALS_MEMO = 512

FloatArray = NDArray[np.float64]
# A cloud's surface normals (N, 2) and which of them are defined (N,): ``surface_normals``.
Normals = tuple[FloatArray, NDArray[np.bool_]]


@dataclasses.dataclass
class MatchResult:
    """The outcome of ``match_scans``."""

    transform: FloatArray  # (3,) pose of the current frame in the reference frame [m, m, rad]
    matching_ratio: float  # Cor(i, j) of eq. 3 at the requested correspondence distance
    bhattacharyya_distance: float  # min over shifts of D_B (eq. 2's inverse similarity)
    rotation_guess: float  # heading guess from the histograms [rad] (theta or theta + pi)
    candidates_tried: int  # number of start poses refined by ICP
    rmse: float  # RMS distance of the corresponding point pairs [m] (nan if none)


# --------------------------------------------------------------------------------------------
# Direction histogram (§3.2, Fig. 3)


def sort_by_bearing(points: ArrayLike) -> FloatArray:
    """Return ``(N, 2)`` points sorted by bearing ``atan2(y, x)`` about the frame's origin [m].

    A merged cloud in the robot frame (front and rear scanners) is then in scan order, which the
    direction histogram needs: it fits a line to each point and its two bearing neighbours.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return pts[np.argsort(np.arctan2(pts[:, 1], pts[:, 0]), kind='stable')]


def direction_histogram(
    points: ArrayLike,
    bins: int = HISTOGRAM_BINS,
    *,
    max_gap: float = 0.3,
    gap_factor: float = 5.0,
    min_spacing: float = 0.05,
    sort: bool = True,
) -> FloatArray:
    """Return the ``(bins,)`` direction histogram of ``(N, 2)`` points [m], summing to 1.

    For each point with neighbours ``i - 1`` and ``i + 1`` (circularly, in bearing order: the
    points are sorted by ``atan2`` about the origin unless ``sort`` is False), the direction of
    the least-squares line through the three points (principal axis of their scatter) is taken
    mod 180 deg and counted in one of ``bins`` equal bins (bin ``k`` holds ``[k, k + 1)`` deg for
    180 bins). Triples with a neighbour farther than ``max_gap`` [m] or than ``gap_factor`` times
    the median neighbour spacing are skipped: there the three points are not on one surface.
    Returns all zeros when no triple is usable.

    Before that, the ordered points are thinned so that consecutive points are at least
    ``min_spacing`` [m] apart (0 keeps all): with range noise of ~1 cm, three points a centimetre
    apart give a random direction, and where two scanners overlap their points interleave. The
    thinning is greedy from the first point in bearing order, so a rotated cloud gives the
    shifted histogram exactly only when no thinning happens (``min_spacing = 0``, or points
    spaced more widely), and nearly so otherwise.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if sort:
        pts = sort_by_bearing(pts)
    if min_spacing > 0 and len(pts) > 1:
        pts = pts[_thin_indices(pts, min_spacing)]
    hist = np.zeros(bins)
    if len(pts) < 3:
        return hist
    prev = np.roll(pts, 1, axis=0)
    nxt = np.roll(pts, -1, axis=0)
    gap_next = np.linalg.norm(nxt - pts, axis=1)  # spacing i -> i + 1
    gap_prev = np.roll(gap_next, 1)  # spacing i - 1 -> i
    limit = min(max_gap, gap_factor * float(np.median(gap_next)))
    ok = (gap_prev <= limit) & (gap_next <= limit)
    # Scatter matrix of each triple; its principal direction is 0.5 atan2(2 sxy, sxx - syy).
    mean = (prev + pts + nxt) / 3.0
    d = np.stack([prev - mean, pts - mean, nxt - mean])  # (3, N, 2)
    sxx = np.sum(d[..., 0] ** 2, axis=0)
    syy = np.sum(d[..., 1] ** 2, axis=0)
    sxy = np.sum(d[..., 0] * d[..., 1], axis=0)
    ok &= (sxx + syy) > 1e-18  # three coincident points have no direction
    angle = 0.5 * np.arctan2(2.0 * sxy[ok], sxx[ok] - syy[ok])  # (-pi/2, pi/2]
    k = np.floor(np.mod(np.degrees(angle), 180.0) * bins / 180.0).astype(int) % bins
    hist = np.bincount(k, minlength=bins).astype(float)
    total = hist.sum()
    return hist / total if total > 0 else hist


def _thin_indices(points: FloatArray, spacing: float) -> list[int]:
    """Return indices of a greedy thinning: each kept point ``spacing`` [m] from the last kept."""
    # Sequential by nature (each decision depends on the last kept point); a plain loop over
    # Python floats costs well under a millisecond for a few thousand points.
    xs = points[:, 0].tolist()
    ys = points[:, 1].tolist()
    keep = [0]
    lx, ly = xs[0], ys[0]
    limit = spacing * spacing
    for i in range(1, len(xs)):
        dx, dy = xs[i] - lx, ys[i] - ly
        if dx * dx + dy * dy >= limit:
            keep.append(i)
            lx, ly = xs[i], ys[i]
    return keep


def bhattacharyya_distance(h1: ArrayLike, h2: ArrayLike) -> float:
    """Return ``D_B(H1, H2) = -ln sum_k sqrt(h1(k) h2(k))`` (eq. 1), clipped to a finite range.

    The result lies in ``[0, MAX_BHATTACHARYYA]``: histograms sharing no bin give the maximum.
    """
    bc = float(np.sum(np.sqrt(np.asarray(h1, dtype=float) * np.asarray(h2, dtype=float))))
    return float(min(max(-np.log(max(bc, 1e-12)), 0.0), MAX_BHATTACHARYYA))


def _shift_coefficients(root_h: FloatArray, root_stored: FloatArray) -> FloatArray:
    """Return ``(M, bins)``: ``c[m, s] = sum_k sqrt(h(k)) sqrt(stored_m(k - s))`` (circular)."""
    n = root_h.shape[-1]
    # Circular cross-correlation by FFT: ifft(F(a) conj(F(b)))[s] = sum_k a(k) b(k - s).
    spec = np.fft.rfft(root_h)[None, :] * np.conj(np.fft.rfft(root_stored, axis=1))
    return np.fft.irfft(spec, n=n, axis=1)


def search_histograms(h: ArrayLike, stored: ArrayLike) -> tuple[FloatArray, NDArray[np.int64]]:
    """Return ``(distances (M,), shifts (M,))``: eq. 2's minimum over shifts for each stored row.

    ``distances[m] = min_s D_B(h, roll(stored[m], s))`` and ``shifts[m]`` is the minimising
    ``s`` in ``1..bins`` (``bins`` meaning no shift), so that ``h ~ roll(stored[m], s)``: when
    ``h`` is the reference and ``stored`` the current histograms, ``s`` [deg] is the rotation of
    the current cloud into the reference frame, mod 180 deg. Vectorised over rows and shifts.
    """
    hh = np.asarray(h, dtype=float)
    st = np.asarray(stored, dtype=float)
    if st.ndim == 1:
        st = st[None, :]
    if st.shape[0] == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    bins = hh.shape[-1]
    coeff = _shift_coefficients(np.sqrt(np.clip(hh, 0.0, None)), np.sqrt(np.clip(st, 0.0, None)))
    best = np.argmax(coeff, axis=1)
    bc = coeff[np.arange(len(st)), best]
    distances = np.clip(-np.log(np.maximum(bc, 1e-12)), 0.0, MAX_BHATTACHARYYA)  # eq. 1
    shifts = np.where(best == 0, bins, best).astype(np.int64)
    return distances, shifts


def similarity(h1: ArrayLike, h2: ArrayLike) -> tuple[float, int, float]:
    """Return ``(SimD, best_shift_deg, best_distance)`` of eq. 2 for two histograms.

    ``SimD(H1, H2) = [min over dtheta = 1..180 of D_B(H1, H2 shifted by dtheta)]^-1`` (inf when
    the best distance is 0); ``H1 ~ roll(H2, best_shift)``.
    """
    distances, shifts = search_histograms(h1, np.asarray(h2, dtype=float)[None, :])
    best = float(distances[0])
    sim = math.inf if best <= 0.0 else 1.0 / best  # eq. 2
    return sim, int(shifts[0]), best


def _heading_guesses(
    h_ref: FloatArray, h_cur: FloatArray, count: int, separation: int = 10
) -> tuple[list[float], float]:
    """Return up to ``2 count`` heading guesses [rad] (best shifts and +pi) and the best D_B."""
    coeff = _shift_coefficients(np.sqrt(h_ref), np.sqrt(h_cur)[None, :])[0]
    bins = len(coeff)
    # Local maxima of the Bhattacharyya coefficient over the circular shift axis, strongest
    # first, keeping only peaks at least ``separation`` bins from a stronger kept one (noise
    # splits one peak into neighbouring maxima; rectilinear rooms give peaks 90 deg apart).
    maxima = np.flatnonzero((coeff >= np.roll(coeff, 1)) & (coeff >= np.roll(coeff, -1)))
    maxima = maxima[np.argsort(-coeff[maxima], kind='stable')]
    kept: list[int] = []
    for s in maxima:
        if len(kept) == count:
            break
        if all(min(abs(s - k), bins - abs(s - k)) >= separation for k in kept):
            kept.append(int(s))
    peaks = np.array(kept, dtype=int)
    if len(peaks) == 0:
        peaks = np.array([int(np.argmax(coeff))])
    best = float(np.clip(-np.log(max(float(coeff[peaks[0]]), 1e-12)), 0.0, MAX_BHATTACHARYYA))
    guesses: list[float] = []
    for s in peaks:
        theta = math.radians(float(s) * 180.0 / bins)
        guesses.extend([float(wrap_angle(theta)), float(wrap_angle(theta + math.pi))])
    return guesses, best


# --------------------------------------------------------------------------------------------
# Matching ratio (eq. 3)


def matching_ratio(
    reference: ArrayLike, current_transformed: ArrayLike, correspondence_distance: float = 0.1
) -> float:
    """Return ``Cor(i, j) = C_ij / min(N_i, N_j)`` (eq. 3), clipped to at most 1.

    ``C_ij`` is the number of points of ``current_transformed`` (already in the reference frame)
    with a ``reference`` point within ``correspondence_distance`` [m].
    """
    ref = np.asarray(reference, dtype=float).reshape(-1, 2)
    cur = np.asarray(current_transformed, dtype=float).reshape(-1, 2)
    if len(ref) == 0 or len(cur) == 0:
        return 0.0
    return _ratio(cKDTree(ref), len(ref), cur, correspondence_distance)


def _ratio(
    tree: cKDTree, n_ref: int, moved: FloatArray, distance: float,
    faces: tuple[Normals, Normals, FloatArray] | None = None,
    nearest: tuple[FloatArray, NDArray[np.int64]] | None = None,
) -> float:
    """Eq. 3 with the reference's ``tree``; ``faces`` = (reference normals, current normals,
    transform): count only the pairs on faces turned the same way (``same_face``). ``nearest``:
    the tree's answer for ``moved`` within ``distance`` if already asked (``_rmse`` shares it)."""
    dist, index = nearest or tree.query(moved, k=1, distance_upper_bound=distance)
    hit = np.isfinite(dist)
    if faces is not None:
        hit[hit] = same_face(faces[0], index[hit], faces[1], np.flatnonzero(hit), faces[2])
    c = int(np.count_nonzero(hit))
    return min(1.0, c / min(n_ref, len(moved)))  # eq. 3


# --------------------------------------------------------------------------------------------
# Translation search on a likelihood field


class _LikelihoodField:
    """A truncated-Gaussian likelihood field of the reference points on a raster [m]."""

    def __init__(self, reference: FloatArray, resolution: float, margin: float, sigma: float):
        self.resolution = resolution
        self.origin = reference.min(axis=0) - margin
        shape = np.ceil((reference.max(axis=0) + margin - self.origin) / resolution).astype(int)
        shape = shape + 1
        occupied = np.zeros((shape[1], shape[0]), dtype=bool)  # [row = y, col = x]
        cells = np.floor((reference - self.origin) / resolution).astype(int)
        occupied[cells[:, 1], cells[:, 0]] = True
        # scipy's EDT of the free cells is the distance to the nearest reference cell.
        dist = ndimage.distance_transform_edt(~occupied) * resolution
        self.field = np.exp(-0.5 * (dist / sigma) ** 2)
        self.field[dist > 3.0 * sigma] = 0.0

    def best_offsets(
        self, points: FloatArray, window: float, count: int
    ) -> tuple[FloatArray, FloatArray]:
        """Score every ``(dx, dy)`` on the raster within ``+-window`` [m]; return the best."""
        res = self.resolution
        steps = int(round(window / res))
        offs = np.arange(-steps, steps + 1)
        cells = np.floor((points - self.origin) / res).astype(int)  # (M, 2) [col, row]
        rows, cols = self.field.shape
        # Pad the field with zeros so that every shifted cell of a point that can reach the
        # field stays inside the array; points farther out score 0 whatever the shift.
        pad = 2 * steps + 1
        field = np.pad(self.field, pad)
        inside = (
            (cells[:, 0] >= -steps - 1) & (cells[:, 0] <= cols + steps)
            & (cells[:, 1] >= -steps - 1) & (cells[:, 1] <= rows + steps)
        )
        c = cells[inside, 0] + pad
        r = cells[inside, 1] + pad
        # score[i, j] = sum over points of field[r + offs[i], c + offs[j]], vectorised.
        sub = field[r[:, None, None] + offs[None, :, None], c[:, None, None] + offs[None, None, :]]
        score = sub.sum(axis=0) / max(len(points), 1)  # mean likelihood per point
        flat = np.argsort(score, axis=None)[::-1][:count]
        ii, jj = np.unravel_index(flat, score.shape)
        return np.stack([offs[jj] * res, offs[ii] * res], axis=1), score[ii, jj]


# --------------------------------------------------------------------------------------------
# ICP with kiss-icp on a voxel pyramid


def _lift(points: FloatArray) -> FloatArray:
    return np.column_stack([points, np.zeros(len(points))])


def _se2_to_matrix(pose: ArrayLike) -> FloatArray:
    x, y, t = np.asarray(pose, dtype=float)
    m = np.eye(4)
    c, s = math.cos(t), math.sin(t)
    m[:2, :2] = [[c, -s], [s, c]]
    m[0, 3], m[1, 3] = x, y
    return m


def _matrix_to_se2(m: FloatArray) -> FloatArray:
    """Project a 4x4 rigid transform onto SE(2): ``(x, y, yaw)``."""
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


class _Pyramid:
    """kiss-icp voxel hash maps of one reference cloud, coarse to fine, and a registration."""

    def __init__(self, reference: FloatArray, voxel_sizes: Sequence[float]):
        self.voxel_sizes = [float(v) for v in voxel_sizes]
        ref3 = kiss_icp_pybind._Vector3dVector(_lift(reference))
        self.maps = []
        for v in self.voxel_sizes:
            vmap = kiss_icp_pybind._VoxelHashMap(
                voxel_size=v, max_distance=1e6, max_points_per_voxel=20
            )
            vmap._add_points(ref3)
            self.maps.append(vmap)
        # One thread: the machine's cores are shared; the clouds are small.
        self.registration = kiss_icp_pybind._Registration(
            max_num_iterations=15, convergence_criterion=1e-3, max_num_threads=1
        )

    def sources(self, current: FloatArray) -> list[kiss_icp_pybind._Vector3dVector]:
        """Return ``current`` lifted to 3D and downsampled to half of each stage's voxel size."""
        cur3 = kiss_icp_pybind._Vector3dVector(_lift(current))
        return [kiss_icp_pybind._voxel_down_sample(cur3, 0.5 * v) for v in self.voxel_sizes]

    def align(
        self,
        sources: list[kiss_icp_pybind._Vector3dVector],
        start: ArrayLike,
        stages: slice = slice(None),
    ) -> FloatArray:
        """Refine the SE(2) pose ``start`` of the current cloud in the reference frame.

        ``sources`` come from ``sources``; ``stages`` selects the pyramid levels to run.
        """
        m = _se2_to_matrix(start)
        levels = list(zip(self.voxel_sizes, self.maps, sources, strict=True))[stages]
        for v, vmap, src in levels:
            # kiss-icp looks for neighbours only in the 27 voxels around a point, so each stage
            # corrects errors up to about one voxel; the next, finer stage starts from its result.
            m = self.registration._align_points_to_map(
                points=src,
                voxel_map=vmap,
                initial_guess=m,
                max_correspondance_distance=2.0 * v,
                kernel=v / 3.0,
            )
        pose = _matrix_to_se2(m)
        pose[2] = wrap_angle(pose[2])
        return pose


def _rmse(
    reference_tree: cKDTree, moved: FloatArray, distance: float,
    nearest: tuple[FloatArray, NDArray[np.int64]] | None = None,
) -> float:
    dist, _ = nearest or reference_tree.query(moved, k=1, distance_upper_bound=distance)
    good = np.isfinite(dist)
    return float(np.sqrt(np.mean(dist[good] ** 2))) if np.any(good) else math.nan


def finite_points(cloud: ArrayLike) -> FloatArray:
    """The finite rows of a cloud, as an ``(N, 2)`` array."""
    points = np.asarray(cloud, dtype=float).reshape(-1, 2)
    return points[np.all(np.isfinite(points), axis=1)]


def _finite_clouds(reference: ArrayLike, current: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The finite points of both clouds as ``(N, 2)`` arrays; ``ScanMatchError`` if too few."""
    ref, cur = finite_points(reference), finite_points(current)
    if len(ref) < MIN_POINTS or len(cur) < MIN_POINTS:
        msg = (
            f'cannot match clouds of {len(ref)} and {len(cur)} points: '
            f'need at least {MIN_POINTS} each'
        )
        raise ScanMatchError(msg)
    return ref, cur


def match_scans(
    reference: ArrayLike,
    current: ArrayLike,
    initial_guess: ArrayLike | None = None,
    *,
    correspondence_distance: float = 0.1,
    voxel_pyramid: Sequence[float] = (0.5, 0.25, 0.1, 0.05),
    translation_search: bool = True,
    translation_window: float = 1.0,
    translation_resolution: float = 0.1,
    heading_peaks: int = 2,
    refine_starts: int = 2,
    both_clouds: bool = False,
    same_face_ratio: bool = False,
) -> MatchResult:
    """Match ``current`` (M, 2) against ``reference`` (N, 2) [m]; return the best ``MatchResult``.

    Start poses: ``initial_guess`` (3,) if given, and the histogram's ``heading_peaks`` best
    shifts, each as ``theta`` and ``theta + pi``. With ``translation_search`` each start's
    translation is first chosen by a correlative search on the reference's likelihood field
    (raster ``translation_resolution`` [m], offsets within ``+-translation_window`` [m] of the
    start); the ``max_icp_starts`` best-scoring starts (plus ``initial_guess``) are refined by
    kiss-icp on ``voxel_pyramid`` [m] and the result with the highest matching ratio (eq. 3, at
    ``correspondence_distance`` [m]) wins. ``both_clouds`` (with ``initial_guess``): the
    reference is one scan taken at its origin, and ICP uses only the wall faces both scanners
    face at the guess (``visible_to_both``); the ratio still counts all points. With
    ``same_face_ratio`` (both clouds seen from their frames' origins) the refined starts' ratio
    counts only the points matched on a wall face turned the same way (``same_face``), as
    ``refine_pose``'s: a thin wall's two faces seen from its two sides lie within the
    correspondence distance when one is slid onto the other, and the near side's dense points
    then fill eq. 3's count on their own. Raises ``ScanMatchError`` for fewer than 10 points.
    """
    ref, cur = _finite_clouds(reference, current)
    if not voxel_pyramid:
        msg = 'voxel_pyramid must hold at least one voxel size [m]'
        raise ScanMatchError(msg)

    h_ref = direction_histogram(ref)
    h_cur = direction_histogram(cur)
    headings, best_db = _heading_guesses(h_ref, h_cur, max(1, heading_peaks))

    starts: list[tuple[FloatArray, float]] = []  # (pose, rotation guess [rad])
    centre = np.zeros(2) if initial_guess is None else np.asarray(initial_guess, float)[:2]
    if translation_search:
        field = _LikelihoodField(
            ref, translation_resolution, translation_window + 0.5, sigma=translation_resolution
        )
        # A raster of translation_resolution needs no more than a few hundred points.
        thin = cur[:: max(1, len(cur) // 200)]
        for theta in headings:
            moved = transform_points([centre[0], centre[1], theta], thin)
            offs, _ = field.best_offsets(moved, translation_window, 1)
            pose = np.array([centre[0] + offs[0, 0], centre[1] + offs[0, 1], theta])
            starts.append((pose, theta))
    else:
        starts = [(np.array([centre[0], centre[1], theta]), theta) for theta in headings]
    if initial_guess is not None:
        guess = np.asarray(initial_guess, dtype=float).reshape(3)
        starts.insert(0, (guess, float(guess[2])))

    # Coarse levels (voxels above 0.15 m, at least the first) for every start; the finer levels
    # only for the ``refine_starts`` starts with the best matching ratio after the coarse ones.
    ref_icp, cur_icp = (
        visible_to_both(ref, cur, initial_guess)
        if both_clouds and initial_guess is not None else (ref, cur)
    )
    pyramid = _Pyramid(ref_icp, voxel_pyramid)
    sources = pyramid.sources(cur_icp)
    tree = cKDTree(ref)
    n_coarse = max(1, sum(1 for v in pyramid.voxel_sizes if v > 0.15))
    coarse = []
    for start, theta in starts:
        pose = pyramid.align(sources, start, slice(0, n_coarse))
        ratio = _ratio(tree, len(ref), transform_points(pose, cur), correspondence_distance)
        coarse.append((ratio, pose, theta))
    coarse.sort(key=lambda item: -item[0])
    normals = (surface_normals(ref), surface_normals(cur)) if same_face_ratio else None
    best: tuple[float, FloatArray, float] | None = None
    for _, pose0, theta in coarse[: max(1, refine_starts)]:
        pose = pyramid.align(sources, pose0, slice(n_coarse, None))
        faces = None if normals is None else (normals[0], normals[1], pose)
        ratio = _ratio(
            tree, len(ref), transform_points(pose, cur), correspondence_distance, faces
        )
        if best is None or ratio > best[0]:
            best = (ratio, pose, theta)
    assert best is not None
    ratio, pose, theta = best
    rmse = _rmse(tree, transform_points(pose, cur), correspondence_distance)
    return MatchResult(
        transform=pose,
        matching_ratio=ratio,
        bhattacharyya_distance=best_db,
        rotation_guess=theta,
        candidates_tried=len(starts),
        rmse=rmse,
    )


def refine_pose(
    reference: ArrayLike,
    current: ArrayLike,
    initial_guess: ArrayLike,
    *,
    correspondence_distance: float = 0.1,
    voxel_pyramid: Sequence[float] = (0.5, 0.25, 0.1, 0.05),
    both_clouds: bool = False,
    normals: tuple[Normals, Normals] | None = None,
    reference_tree: cKDTree | None = None,
    same_face_ratio: bool = False,
    point_to_line: bool = False,
) -> MatchResult:
    """ICP of ``current`` on ``reference`` from ``initial_guess`` only: localization, not search.

    The cheap sibling of ``match_scans`` for a robot that knows roughly where it is (odometry
    over a few metres): one start, the kiss-icp pyramid, no histogram or translation search.
    ``rotation_guess`` is the guess's heading. ``both_clouds``: the reference is one scan taken
    at its frame's origin, and ICP uses only the wall faces both scanners face
    (``visible_to_both``, with the two clouds' ``normals`` when given); the matching ratio still
    counts all points (eq. 3). ``reference_tree``: the reference's cKDTree if already built
    (``tree_of``). ``same_face_ratio`` (both clouds seen from their frames' origins): the ratio
    counts only the points matched on a wall face turned the same way (``same_face``), not a
    thin wall's other face. ``point_to_line``: the pyramid's pose is refined by
    ``align_point_to_line`` last. Raises ``ScanMatchError`` for fewer than 10 points.
    """
    ref, cur = _finite_clouds(reference, current)
    guess = np.asarray(initial_guess, dtype=float).reshape(3)
    ref_icp, cur_icp = (
        visible_to_both(ref, cur, guess, normals=normals) if both_clouds else (ref, cur)
    )
    pyramid = _Pyramid(ref_icp, voxel_pyramid)
    pose = pyramid.align(pyramid.sources(cur_icp), guess, slice(0, None))
    tree = tree_of(ref, reference_tree)
    both_normals = None
    if same_face_ratio or point_to_line:
        given = (None, None) if normals is None else normals
        both_normals = (_normals_of(ref, given[0]), _normals_of(cur, given[1]))
    if point_to_line:
        pose = align_point_to_line(
            ref, both_normals[0], cur, both_normals[1], pose,
            distance=correspondence_distance, reference_tree=tree,
        )
    moved = transform_points(pose, cur)
    faces = None
    if same_face_ratio:
        faces = (both_normals[0], both_normals[1], pose)
    nearest = tree.query(moved, k=1, distance_upper_bound=correspondence_distance)
    return MatchResult(
        transform=pose,
        matching_ratio=_ratio(tree, len(ref), moved, correspondence_distance, faces, nearest),
        bhattacharyya_distance=float('nan'),
        rotation_guess=float(guess[2]),
        candidates_tried=1,
        rmse=_rmse(tree, moved, correspondence_distance, nearest),
    )


# Point-to-line refinement: the Huber scale of a residual [m] (the range noise) and when to stop.
LINE_HUBER_M = 0.01
LINE_ITERATIONS = 4  # on the hall's refinement 3 were as good as 6, their limit
LINE_STEP_M = 5e-4
LINE_STEP_RAD = 5e-5
# Damping of the normal equations, a share of their mean diagonal: a direction no wall pins
# (a corridor's length) keeps the pose it came with instead of a step on noise.
LINE_DAMPING = 1e-3


def align_point_to_line(
    reference: FloatArray,
    reference_normals: Normals,
    current: FloatArray,
    current_normals: Normals,
    start: ArrayLike,
    *,
    distance: float,
    reference_tree: cKDTree | None = None,
) -> FloatArray:
    """Refine the pose ``start`` (3,) of ``current`` (M, 2) on ``reference`` (N, 2), point to line.

    Gauss-Newton on the distances of the current points to the tangent lines of their nearest
    reference points (within ``distance`` [m], on a wall face turned the same way,
    ``same_face``), with a Huber weight (``LINE_HUBER_M``). Written here because kiss-icp
    registers point to point only: two scans sample a wall at different places, and a point
    that lies between two of the other scan's points pulls along the wall as well as onto it.
    On the hall's refinement (start 0) the matches between nodes were 0.28 cm (median) and
    1.35 cm (90th percentile) off the truth after the kiss-icp pyramid, 0.16 and 0.61 cm after
    this; their headings 0.031 and 0.087 degrees, then 0.010 and 0.033. Both normals are
    ``surface_normals``; a reference point without a defined normal is not used.
    """
    ref_vectors, ref_defined = reference_normals
    tree = tree_of(reference, reference_tree)
    pose = np.asarray(start, dtype=float).reshape(3).copy()
    for _ in range(LINE_ITERATIONS):
        moved = transform_points(pose, current)
        dist, index = tree.query(moved, k=1, distance_upper_bound=distance)
        matched = np.flatnonzero(np.isfinite(dist))
        near = index[matched]
        keep = ref_defined[near] & same_face(
            reference_normals, near, current_normals, matched, pose
        )
        if np.count_nonzero(keep) < MIN_POINTS:
            break
        p, n = moved[matched[keep]], ref_vectors[near[keep]]
        residual = np.einsum('ki,ki->k', n, p - reference[near[keep]])
        # d(residual)/d(dx, dy, dtheta) of a small motion applied in the reference frame
        jacobian = np.column_stack([n[:, 0], n[:, 1], n[:, 1] * p[:, 0] - n[:, 0] * p[:, 1]])
        weight = LINE_HUBER_M / np.maximum(np.abs(residual), LINE_HUBER_M)
        hessian = jacobian.T @ (jacobian * weight[:, None])
        hessian += LINE_DAMPING * np.trace(hessian) / 3.0 * np.eye(3)
        step = -np.linalg.solve(hessian, jacobian.T @ (weight * residual))
        pose = compose(step, pose)  # the small motion applied in the reference frame
        if np.hypot(step[0], step[1]) < LINE_STEP_M and abs(step[2]) < LINE_STEP_RAD:
            break
    return pose


def surface_normals(
    points: ArrayLike, neighbours: int = 16, radius: float = NORMAL_RADIUS
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Unit normals ``(N, 2)`` of ``(N, 2)`` points, and which of them are defined ``(N,)``.

    Each normal is perpendicular to the principal direction of the point and its nearest
    ``neighbours`` within ``radius`` [m] (defined with at least 3 of them), pointing to the
    cloud's origin (the scanner, which saw that face of the wall). A neighbourhood must span
    well over the range noise: over 6 points 1 cm apart, 1 cm of noise turns the normals enough
    to make a corridor look pinned along its length.

    Memoized on the points' values (the last ``NORMALS_MEMO`` clouds; the arrays returned are
    read-only): a node's or keyframe's cloud is matched many times, on arrival, in loop
    closings and tracking, and again in the final refinement (the hall, start 0: 660 calls
    for 335 clouds).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return _surface_normals(pts.tobytes(), int(neighbours), float(radius))


@functools.lru_cache(maxsize=NORMALS_MEMO)
def _surface_normals(data: bytes, neighbours: int, radius: float) -> Normals:
    """``surface_normals`` of the ``(N, 2)`` float64 points held in ``data`` (read-only)."""
    pts = np.frombuffer(data, dtype=float).reshape(-1, 2)
    k = min(neighbours, len(pts))
    if k < 3:
        return _read_only(np.zeros_like(pts), np.zeros(len(pts), dtype=bool))
    dist, idx = cKDTree(pts).query(pts, k=k, distance_upper_bound=radius)
    weight = np.isfinite(dist)  # (N, k): neighbours within the radius
    near = pts[np.where(weight, idx, 0)]  # (N, k, 2)
    count = weight.sum(axis=1, keepdims=True)
    mean = (near * weight[..., None]).sum(axis=1) / count
    local = (near - mean[:, None, :]) * weight[..., None]
    sxx = np.einsum('nk,nk->n', local[..., 0], local[..., 0])
    syy = np.einsum('nk,nk->n', local[..., 1], local[..., 1])
    sxy = np.einsum('nk,nk->n', local[..., 0], local[..., 1])
    # the principal direction of the 2 x 2 scatter in closed form (a stacked eigh is slower);
    # the normal is perpendicular to it
    along = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    normals = np.column_stack([-np.sin(along), np.cos(along)])
    towards_origin = np.einsum('ni,ni->n', normals, -pts) < 0
    normals[towards_origin] *= -1.0
    return _read_only(normals, count[:, 0] >= 3)


def _read_only(normals: FloatArray, defined: NDArray[np.bool_]) -> Normals:
    """The normals (N, 2) and their mask (N,), made read-only: memoized, they are shared."""
    normals.setflags(write=False)
    defined.setflags(write=False)
    return normals, defined


def normal_information(
    points: ArrayLike, *, mask: NDArray[np.bool_] | None = None, normals: Normals | None = None
) -> FloatArray:
    """Return the ``(2, 2)`` mean of ``n n^T`` over the surface normals ``n`` of ``(N, 2)`` points.

    The normals are ``surface_normals``. The eigenvalues say how well a match pins each
    direction: in a corridor every normal points across it, the eigenvalue along the corridor
    is near 0, and a point-to-point match slides along it freely. ``mask`` (N,) averages over
    those points only (the part of a scan a match saw, ``overlap``); their normals still come
    from all the points. ``normals`` are the points' ``surface_normals`` if already computed.
    """
    vectors, defined = _normals_of(points, normals)
    if mask is not None:
        defined = defined & mask
    vectors = vectors[defined]
    if len(vectors) == 0:
        return np.zeros((2, 2))
    return vectors.T @ vectors / len(vectors)


def line_information(
    points: ArrayLike, *, mask: NDArray[np.bool_] | None = None, normals: Normals | None = None
) -> FloatArray:
    """Return point-to-line ICP's ``(3, 3)`` information (x, y, heading) of ``(N, 2)`` points.

    The mean of ``J^T J`` over the points with a defined normal ``n``, ``J = [n_x, n_y,
    n . perp(p)]``: what a match on these surfaces pins, the heading about the frame's origin.
    Its translation block is ``normal_information``. ``mask`` and ``normals`` as there; zeros
    without points.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    vectors, defined = _normals_of(p, normals)
    if mask is not None:
        defined = defined & mask
    n, p = vectors[defined], p[defined]
    if len(n) == 0:
        return np.zeros((3, 3))
    jac = np.column_stack([n[:, 0], n[:, 1], n[:, 1] * p[:, 0] - n[:, 0] * p[:, 1]])
    return jac.T @ jac / len(jac)


def lever_arm(
    points: ArrayLike, *, mask: NDArray[np.bool_] | None = None, normals: Normals | None = None
) -> float:
    """Return how far [m] the ``(N, 2)`` points' surfaces lie from where they turn a match.

    ``lever_arm_of`` their ``line_information``: a heading error of ``d`` moves the surfaces by
    about ``lever_arm * d``. Points spread over a room give metres; a few metres of one wall
    and a door frame seen through a door, tens of centimetres. ``mask`` and ``normals`` as in
    ``normal_information``; 0 without points.
    """
    return lever_arm_of(line_information(points, mask=mask, normals=normals))


def lever_arm_of(information: ArrayLike) -> float:
    """The lever arm [m] of a ``(3, 3)`` ``line_information``: its heading information with
    the translation marginalized out (the Schur complement, the same about any centre) over
    the largest translation information, square-rooted; 0 when nothing is pinned."""
    info = np.asarray(information, dtype=float).reshape(3, 3)
    translation, coupling = info[:2, :2], info[:2, 2]
    top = float(np.linalg.eigvalsh(translation)[-1])
    if top <= 0.0:
        return 0.0
    heading = info[2, 2] - coupling @ np.linalg.pinv(translation) @ coupling
    return math.sqrt(max(float(heading), 0.0) / top)


def _normals_of(points: ArrayLike, normals: Normals | None) -> Normals:
    """``normals`` (checked against the points) or the ``surface_normals`` of ``points``."""
    if normals is None:
        return surface_normals(points)
    count = len(np.asarray(points).reshape(-1, 2))
    if len(normals[0]) != count:
        msg = f'{len(normals[0])} normals given for {count} points'
        raise ValueError(msg)
    return normals


def facing(
    points: ArrayLike, viewpoint: ArrayLike, *, normals: Normals | None = None
) -> NDArray[np.bool_]:
    """Mask (N,) of the points whose wall face, seen from the origin, also faces ``viewpoint``.

    ``points`` (N, 2) were seen from their frame's origin; ``viewpoint`` (2,) is another
    scanner's position in that frame. A thin wall's two faces lie a wall's thickness apart:
    two scans from its two sides share no point of it, and ICP of one face onto the other
    (0.1-0.3 m off) is the best match it can find. Points without a defined normal are kept.
    ``normals`` are the points' ``surface_normals`` if already computed.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    vectors, defined = _normals_of(pts, normals)
    ahead = np.einsum('ni,ni->n', vectors, np.asarray(viewpoint, dtype=float)[:2] - pts) > 0.0
    return ahead | ~defined


def visible_to_both(
    reference: FloatArray,
    current: FloatArray,
    guess: ArrayLike,
    *,
    normals: tuple[Normals, Normals] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The points of each cloud on wall faces the other scanner faces too (``facing``).

    ``guess`` (3,) is the current frame's pose in the reference frame; falls back to a whole
    cloud when fewer than ``MIN_POINTS`` of it would be left. ``normals``: the reference's and
    the current cloud's ``surface_normals`` if already computed (a cloud matched many times).
    """
    pose = np.asarray(guess, dtype=float).reshape(3)
    ref_normals, cur_normals = (None, None) if normals is None else normals
    ref_keep = facing(reference, pose[:2], normals=ref_normals)
    cur_keep = facing(current, inverse(pose)[:2], normals=cur_normals)
    ref = reference[ref_keep] if ref_keep.sum() >= MIN_POINTS else reference
    cur = current[cur_keep] if cur_keep.sum() >= MIN_POINTS else current
    return ref, cur


def overlap(
    reference: ArrayLike, current: ArrayLike, transform: ArrayLike, distance: float,
    *, reference_tree: cKDTree | None = None,
) -> NDArray[np.bool_]:
    """Mask (N,) of the ``current`` points with a ``reference`` point within ``distance`` [m].

    ``current`` (N, 2) is moved by ``transform`` (3,) into the reference frame first. What a
    match pins down is what both clouds see: a corner only the current scan sees constrains
    nothing (a corridor seen by both still slides along its length). ``reference_tree``: the
    reference's cKDTree if already built (``tree_of``).
    """
    moved = transform_points(transform, np.asarray(current, dtype=float).reshape(-1, 2))
    dist, _ = tree_of(reference, reference_tree).query(moved, distance_upper_bound=distance)
    return np.isfinite(dist)


def same_face(
    reference_normals: Normals,
    reference_index: NDArray[np.int64],
    current_normals: Normals,
    current_index: NDArray[np.int64],
    transform: ArrayLike,
) -> NDArray[np.bool_]:
    """Mask (K,) of the K point pairs whose wall faces turn the same way (or lack a normal).

    Pair k is reference point ``reference_index[k]`` and current point ``current_index[k]``;
    ``transform`` (3,) turns the current normals into the reference frame. Each normal points
    to its own scanner, so the two faces of a thin wall have opposite normals: within 0.1 m of
    each other on a 0.1 m wall, they would count as the same wall when only the distance is
    checked, and a match sliding one face onto the other would look consistent.
    """
    ref_vectors, ref_defined = reference_normals
    cur_vectors, cur_defined = current_normals
    angle = float(np.asarray(transform, dtype=float).reshape(3)[2])
    turned = cur_vectors[current_index] @ rotation_matrix(angle).T
    aligned = np.einsum('ki,ki->k', ref_vectors[reference_index], turned) > 0.0
    return aligned | ~ref_defined[reference_index] | ~cur_defined[current_index]


def tree_of(points: ArrayLike, tree: cKDTree | None = None) -> cKDTree:
    """The cKDTree of ``(N, 2)`` points: ``tree`` when given (it must hold N points), else built.

    A cloud matched against many others (the refinement's pairs) builds its tree once.
    """
    if tree is None:
        return cKDTree(np.asarray(points, dtype=float).reshape(-1, 2))
    count = len(np.asarray(points).reshape(-1, 2))
    if tree.n != count:
        msg = f'a cKDTree of {tree.n} points given for {count} points'
        raise ValueError(msg)
    return tree


# --------------------------------------------------------------------------------------------
# Free-space consistency of a match (beyond the paper; the final map's refinement)

# Bearing bins of a scan's range profile [rad]: a few of a Hokuyo's beams each.
PROFILE_BIN = np.deg2rad(0.5)


@dataclasses.dataclass(frozen=True)
class RangeProfile:
    """How far a scan saw in each bearing bin: its nearest point there [m] (NaN: no reading).

    A bin without a point but with a reading that had no return (a free endpoint at the
    scanner's range) holds that range: the scanner saw free space out to it.
    """

    ranges: FloatArray  # (B,) [m], B = 2 pi / PROFILE_BIN

    @classmethod
    def of(cls, points: ArrayLike, free_endpoints: ArrayLike | None = None) -> RangeProfile:
        """The profile of ``points`` (N, 2) and ``free_endpoints`` (M, 2), both seen from the
        origin of their frame."""
        ranges = np.full(_profile_bins(), np.nan)
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        r = np.hypot(pts[:, 0], pts[:, 1])
        bins = _bearing_bins(pts)
        order = np.argsort(-r)  # written far to near: the nearest point of a bin stays
        ranges[bins[order]] = r[order]
        if free_endpoints is not None and len(free_endpoints):
            ends = np.asarray(free_endpoints, dtype=float).reshape(-1, 2)
            end_bins = _bearing_bins(ends)
            empty = np.isnan(ranges[end_bins])
            ranges[end_bins[empty]] = np.hypot(ends[empty, 0], ends[empty, 1])
        return cls(ranges)


def _profile_bins() -> int:
    return int(round(2.0 * np.pi / PROFILE_BIN))


def _bearing_bins(points: FloatArray) -> NDArray[np.int64]:
    angle = np.arctan2(points[:, 1], points[:, 0]) + np.pi
    return (angle / PROFILE_BIN).astype(np.int64) % _profile_bins()


def consistency_counts(
    reference: ArrayLike,
    profile: RangeProfile,
    current: ArrayLike,
    transform: ArrayLike,
    *,
    distance: float,
    tolerance: float = 0.1,
    reference_tree: cKDTree | None = None,
    normals: tuple[Normals, Normals] | None = None,
) -> tuple[int, int]:
    """``(matched, seen_through)``: how a match's ``current`` points sit in the reference scan.

    ``current`` (N, 2) is moved by ``transform`` (3,) into the frame of ``reference`` (K, 2),
    whose ``profile`` says how far its scanner saw. ``matched`` counts the moved points with a
    reference point within ``distance`` [m]; ``seen_through`` those the reference scanner saw
    past by more than ``tolerance`` [m] in their bearing, that is walls of the current scan
    standing in the reference scan's free space. The points the reference scanner could not see
    (behind its walls, beyond its range) count as neither: a scan through a door shares few
    points with the room behind it, and none of them contradicts it. Eq. 3 divides by all the
    points, which rejects such a correct match. ``reference_tree``: the reference's cKDTree if
    already built (``tree_of``). ``normals``: the reference's and the current cloud's
    ``surface_normals``; with them a point matches only a reference point on a wall face
    turned the same way (``same_face``).
    """
    moved = transform_points(transform, np.asarray(current, dtype=float).reshape(-1, 2))
    dist, index = tree_of(reference, reference_tree).query(moved, distance_upper_bound=distance)
    matched = np.isfinite(dist)
    if normals is not None:
        matched[matched] = same_face(
            normals[0], index[matched], normals[1], np.flatnonzero(matched), transform
        )
    seen_range = profile.ranges[_bearing_bins(moved)]
    with np.errstate(invalid='ignore'):  # NaN: the reference saw nothing in that bin
        through = ~matched & (seen_range > np.hypot(moved[:, 0], moved[:, 1]) + tolerance)
    return int(np.count_nonzero(matched)), int(np.count_nonzero(through))
