"""Local log-odds occupancy grids in a node's frame (§3.1).

Cells are indexed ``[row, col]``: ``row = floor((y - origin_y) / resolution)``,
``col = floor((x - origin_x) / resolution)``; ``origin`` is the corner of cell ``[0, 0]`` in the
grid's frame [m] (as map_server's ``origin``). ``states()`` classifies cells as ``UNKNOWN``,
``FREE`` or ``OCCUPIED``; frontiers and planning read only those states.

A grid is built from a scan by ray casting (``insert_scan``, ``from_scan``), re-expressed in
another frame by a rigid transform (``transformed``, the paper's ref. 22), merged with others
(``merge_grids``), scored by entropy (eq. 5, ``window_entropy``) and written as a map_server map
(``save_map_server``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, special

from frontier_tree_explorer.core.config import GridConfig

UNKNOWN = -1
FREE = 0
OCCUPIED = 1
# A wall cell's free side (``free_side``) shorter than this is two-sided or unseen.
FREE_SIDE_MIN = 0.3


@dataclasses.dataclass
class LocalGrid:
    """A log-odds occupancy grid: ``log_odds`` of shape ``(rows, cols)``, 0 meaning unknown."""

    log_odds: NDArray[np.float32]
    resolution: float  # cell side [m]
    origin: NDArray[np.float64]  # corner of cell [0, 0] in the grid's frame, shape (2,) [m]

    @classmethod
    def empty(cls, half_size: float, resolution: float) -> LocalGrid:
        """Return an all-unknown square grid centred on the frame origin, side 2 half_size [m]."""
        n = int(np.ceil(2.0 * half_size / resolution))
        origin = np.array([-0.5 * n * resolution, -0.5 * n * resolution])
        return cls(np.zeros((n, n), dtype=np.float32), float(resolution), origin)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.log_odds.shape  # type: ignore[return-value]

    def world_to_cell(self, points: ArrayLike) -> NDArray[np.int64]:
        """Return the (N, 2) [row, col] cells holding (N, 2) points [m] (may be off the grid)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        col = np.floor((pts[:, 0] - self.origin[0]) / self.resolution)
        row = np.floor((pts[:, 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], axis=1).astype(np.int64)

    def cell_to_world(self, cells: ArrayLike) -> NDArray[np.float64]:
        """Return the ``(N, 2)`` centres [m] of ``(N, 2)`` ``[row, col]`` cells."""
        rc = np.asarray(cells, dtype=float).reshape(-1, 2)
        x = self.origin[0] + (rc[:, 1] + 0.5) * self.resolution
        y = self.origin[1] + (rc[:, 0] + 0.5) * self.resolution
        return np.stack([x, y], axis=1)

    def inside(self, cells: ArrayLike) -> NDArray[np.bool_]:
        """Return which of the ``(N, 2)`` cells lie on the grid."""
        rc = np.asarray(cells).reshape(-1, 2)
        rows, cols = self.shape
        return (rc[:, 0] >= 0) & (rc[:, 0] < rows) & (rc[:, 1] >= 0) & (rc[:, 1] < cols)

    def occupancy_probability(self) -> NDArray[np.float64]:
        """Return ``P(O)`` of every cell (0.5 where unknown); ``P(E) = 1 - P(O)``."""
        return 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))

    def states(
        self, free_probability: float = 0.35, occupied_probability: float = 0.65
    ) -> NDArray[np.int8]:
        """Return ``UNKNOWN`` / ``FREE`` / ``OCCUPIED`` per cell by thresholds on ``P(O)``.

        The thresholds are compared on the log-odds themselves, at the cuts of
        ``_log_odds_cuts``, which give every cell the state that comparing its
        ``occupancy_probability`` gives, without an exponential per cell.
        """
        lo = self.log_odds
        if np.issubdtype(lo.dtype, np.floating) and free_probability < occupied_probability:
            free_cut, occupied_cut = _log_odds_cuts(
                float(free_probability), float(occupied_probability), lo.dtype.str
            )
            # UNKNOWN (-1), + 1 if free (0), + 2 if occupied (1): the two never hold together
            out = (lo < free_cut).view(np.int8) + UNKNOWN
            out += 2 * (lo > occupied_cut).view(np.int8)
            return out
        p = self.occupancy_probability()
        out = np.full(self.shape, UNKNOWN, dtype=np.int8)
        out[p < free_probability] = FREE
        out[p > occupied_probability] = OCCUPIED
        return out

    # ------------------------------------------------------------------ ray casting (§3.1)

    def insert_scan(
        self,
        origin_xy: ArrayLike,
        points: ArrayLike,
        free_endpoints: ArrayLike | None = None,
        *,
        log_odds_free: float,
        log_odds_occupied: float,
        log_odds_min: float,
        log_odds_max: float,
        hit_depth: float = 0.0,
    ) -> None:
        """Ray-cast beams from ``origin_xy`` (2,) [m] to ``(N, 2)`` hits and ``(M, 2)`` free ends.

        ``hit_depth`` [m] moves each hit that far further along its beam first: a return lies on
        the obstacle's surface, which is as often the edge of the free cell in front as of the
        obstacle cell, so half a cell of depth marks the obstacle cell and keeps the free one free.

        Every cell a beam passes through gets ``log_odds_free`` once per beam, except the end cell
        of a hit, which gets ``log_odds_occupied``; a free endpoint clears its whole beam including
        its end cell. A cell that a beam of this scan hits is not cleared by the others (the hit
        takes precedence, as in OctoMap's scan insertion): at a grazing angle a wall's cells are
        crossed by the beams that hit the wall further on, and clearing them eroded the walls
        (on one simulated room half the wall cells read free). Beams are clipped to the grid: a
        hit outside still clears the part of its beam on the grid (but marks nothing occupied).
        The cells it changes are clamped to ``[log_odds_min, log_odds_max]``. All in the grid's
        frame; non-finite targets are ignored.

        The traversal is exact (every cell the segment touches, see ``_traverse``) and vectorised
        over all beams at once.
        """
        origin = np.asarray(origin_xy, dtype=float).reshape(2)
        hits = np.asarray(points, dtype=float).reshape(-1, 2)
        if hit_depth and hits.shape[0]:
            ray = hits - origin
            length = np.hypot(ray[:, 0], ray[:, 1])
            hits = hits + ray * (hit_depth / np.maximum(length, 1e-9))[:, None]
        ends = (
            np.empty((0, 2)) if free_endpoints is None
            else np.asarray(free_endpoints, dtype=float).reshape(-1, 2)
        )
        rows, cols = self.shape
        n_hit = hits.shape[0]
        targets = np.concatenate([hits, ends])
        if targets.shape[0] == 0:
            return
        # continuous cell coordinates: u along columns (x), v along rows (y)
        inv = 1.0 / self.resolution
        ou = (origin[0] - self.origin[0]) * inv
        ov = (origin[1] - self.origin[1]) * inv
        du = (targets[:, 0] - self.origin[0]) * inv - ou
        dv = (targets[:, 1] - self.origin[1]) * inv - ov
        t0, t1 = _clip_segments(ou, ov, du, dv, float(cols), float(rows))
        on_grid = (t1 >= t0) & np.isfinite(du) & np.isfinite(dv)
        du = np.where(on_grid, du, 0.0)
        dv = np.where(on_grid, dv, 0.0)
        end_col = np.floor(ou + du).astype(np.int64)
        end_row = np.floor(ov + dv).astype(np.int64)
        is_hit = np.zeros(targets.shape[0], dtype=bool)
        is_hit[:n_hit] = True
        end_inside = (end_row >= 0) & (end_row < rows) & (end_col >= 0) & (end_col < cols)
        occupied = is_hit & end_inside & on_grid
        # keep only beams that touch the grid
        keep = on_grid
        su = ou + t0[keep] * du[keep]
        sv = ov + t0[keep] * dv[keep]
        eu = ou + t1[keep] * du[keep]
        ev = ov + t1[keep] * dv[keep]
        free_cells = _traverse(su, sv, eu, ev, rows, cols)
        occ_cells = (end_row * cols + end_col)[occupied]
        if occ_cells.size:  # a hit's end cell, and any other hit of the scan, is not cleared
            hit = np.zeros(rows * cols, dtype=bool)
            hit[occ_cells] = True
            free_cells = free_cells[~hit[free_cells]]
        # in place on the touched cells (np.add.at), then clamp: no float grid-sized temporaries
        flat_grid = self.log_odds.reshape(-1)
        if not np.shares_memory(flat_grid, self.log_odds):
            flat_grid = np.ascontiguousarray(self.log_odds).reshape(-1)
        np.add.at(flat_grid, free_cells, flat_grid.dtype.type(log_odds_free))
        np.add.at(flat_grid, occ_cells, flat_grid.dtype.type(log_odds_occupied))
        # clamp the touched cells only: on the hall's 600 x 800 lattice a whole-grid clip took
        # 0.15 ms a scan, a quarter of a second in a run's scoring and final map
        if np.isfinite(log_odds_min) or np.isfinite(log_odds_max):
            touched = np.concatenate([free_cells, occ_cells])
            flat_grid[touched] = np.clip(flat_grid[touched], log_odds_min, log_odds_max)
        self.log_odds = flat_grid.reshape(rows, cols)

    @classmethod
    def from_scan(
        cls,
        points: ArrayLike,
        free_endpoints: ArrayLike | None,
        config: GridConfig,
        half_size: float,
    ) -> LocalGrid:
        """Return a local grid centred on the node (robot at ``(0, 0)``) from one cloud [m]."""
        grid = cls.empty(half_size, config.resolution)
        grid.insert_scan(
            np.zeros(2), points, free_endpoints,
            log_odds_free=config.log_odds_free, log_odds_occupied=config.log_odds_occupied,
            log_odds_min=config.log_odds_min, log_odds_max=config.log_odds_max,
            hit_depth=0.5 * config.resolution,
        )
        return grid

    # ------------------------------------------------------------------ entropy (eq. 5)

    def entropy(self) -> NDArray[np.float64]:
        """Return the ``(rows, cols)`` cell entropy ``-P(O) ln P(O) - P(E) ln P(E)`` [nats]."""
        p = self.occupancy_probability()
        return special.entr(p) + special.entr(1.0 - p)

    def window_entropy(self, cell: ArrayLike, window: int) -> float:
        """Return ``H`` of eq. 5: the entropy summed over the ``window``-square around ``cell``.

        ``cell`` is ``[row, col]``; the window spans ``row - window // 2`` to
        ``row - window // 2 + window - 1`` (centred for odd ``window``). Cells outside the grid
        count as unknown (``ln 2`` each).
        """
        if int(window) < 1:
            msg = f'entropy window must be >= 1 cell, got {window!r}'
            raise ValueError(msg)
        w = int(window)
        r, c = (int(v) for v in np.asarray(cell).reshape(2))
        rows, cols = self.shape
        r0, c0 = r - w // 2, c - w // 2
        ra, rb = max(r0, 0), min(r0 + w, rows)
        ca, cb = max(c0, 0), min(c0 + w, cols)
        inside = max(rb - ra, 0) * max(cb - ca, 0)
        h = (w * w - inside) * math.log(2.0)  # eq. 5 over cells off the grid: unknown
        if inside:
            lo = self.log_odds[ra:rb, ca:cb].astype(np.float64)
            p = 1.0 / (1.0 + np.exp(-lo))
            # eq. 5: H = sum over W of [-P(O) ln P(O) - P(E) ln P(E)]
            h += float(np.sum(special.entr(p) + special.entr(1.0 - p)))
        return h

    # ------------------------------------------------------------------ rigid transform (ref. 22)

    def transformed(
        self, pose: ArrayLike, like: LocalGrid | None = None, *, order: int = 0
    ) -> LocalGrid:
        """Return this grid re-expressed in a target frame; ``pose`` is this grid's frame there.

        The output covers ``like``'s extent and resolution if given, else the bounding box of the
        moved grid at this grid's resolution (its origin on a multiple of the resolution).
        Resampling by ``scipy.ndimage.affine_transform``: ``order=0`` (nearest, default: keeps
        walls and free space crisp) or ``order=1`` (bilinear on log-odds); off-grid is unknown.
        """
        p = np.asarray(pose, dtype=float).reshape(3)
        if like is None:
            origin, shape = _bounding_lattice([self], [p], self.resolution)
            res = self.resolution
        else:
            origin, shape, res = np.asarray(like.origin, dtype=float), like.shape, like.resolution
        c, s = math.cos(p[2]), math.sin(p[2])
        # output index (row, col) -> target point q = origin + res (col + 0.5, row + 0.5);
        # source point R^T (q - t); source index = (point - source origin) / res_s - 0.5,
        # all in (row, col) = (y, x) order, where R^T reads [[c, -s], [s, c]]
        m = np.array([[c, -s], [s, c]])
        q0 = np.array([origin[1] + 0.5 * res - p[1], origin[0] + 0.5 * res - p[0]])
        src_origin = np.array([self.origin[1], self.origin[0]])
        matrix = m * (res / self.resolution)
        offset = (m @ q0 - src_origin) / self.resolution - 0.5
        out = ndimage.affine_transform(
            self.log_odds.astype(np.float32), matrix, offset=offset, output_shape=tuple(shape),
            order=order, mode='grid-constant', cval=0.0, prefilter=False,
        )
        return LocalGrid(out.astype(np.float32), float(res), np.asarray(origin, dtype=float))

    def crop_to_known(self, pad_cells: int = 2) -> LocalGrid:
        """Return the grid shrunk to the bounding box of its known cells plus ``pad_cells``."""
        known = self.log_odds != 0.0
        if not known.any():
            return LocalGrid(self.log_odds.copy(), self.resolution, self.origin.copy())
        rows_any = np.flatnonzero(known.any(axis=1))
        cols_any = np.flatnonzero(known.any(axis=0))
        rows, cols = self.shape
        r0 = max(int(rows_any[0]) - pad_cells, 0)
        r1 = min(int(rows_any[-1]) + pad_cells + 1, rows)
        c0 = max(int(cols_any[0]) - pad_cells, 0)
        c1 = min(int(cols_any[-1]) + pad_cells + 1, cols)
        origin = self.origin + self.resolution * np.array([c0, r0], dtype=float)
        return LocalGrid(self.log_odds[r0:r1, c0:c1].copy(), self.resolution, origin)

    # ------------------------------------------------------------------ map_server output

    def to_occupancy_values(self) -> NDArray[np.int8]:
        """Return ``(rows, cols)`` nav_msgs/OccupancyGrid data: -1 unknown, else 100 P(O).

        Row 0 is the bottom row (smallest y), as in this grid and in OccupancyGrid.
        """
        out = np.rint(100.0 * self.occupancy_probability()).astype(np.int8)
        out[self.log_odds == 0.0] = -1
        return out

    def save_map_server(
        self, stem: str | Path, free_thresh: float = 0.25, occupied_thresh: float = 0.65
    ) -> tuple[Path, Path]:
        """Write ``stem.pgm`` and ``stem.yaml`` (a trinary map_server map); return their paths.

        A cell is free (254) if ``P(O) < free_thresh``, occupied (0) if ``P(O) >
        occupied_thresh``, else unknown (205). Image row 0 is the top (largest y). The YAML holds
        the load thresholds 0.65 / 0.196 that read these three values back as they were written
        (as ROS 1's map_saver and Nav2's since 2025 write for trinary maps; with a free threshold
        of 0.25 a loader would read 205, i.e. 0.196, as free).
        """
        stem = Path(stem)
        yaml_path = Path(f'{stem}.yaml')
        pgm_path = Path(f'{stem}.pgm')
        p = self.occupancy_probability()
        image = np.full(self.shape, 205, dtype=np.uint8)
        image[p < free_thresh] = 254
        image[p > occupied_thresh] = 0
        rows, cols = self.shape
        header = f'P5\n{cols} {rows}\n255\n'.encode('ascii')
        pgm_path.write_bytes(header + np.ascontiguousarray(image[::-1]).tobytes())
        ox, oy = (float(v) for v in self.origin)
        yaml_path.write_text(
            f'image: {pgm_path.name}\n'
            f'mode: trinary\n'
            f'resolution: {self.resolution!r}\n'
            f'origin: [{ox!r}, {oy!r}, 0.0]\n'
            f'negate: 0\n'
            f'occupied_thresh: 0.65\n'
            f'free_thresh: 0.196\n'
        )
        return yaml_path, pgm_path


def free_side(
    states: NDArray[np.int8], cells: ArrayLike, reach: int = 2
) -> NDArray[np.float64]:
    """Directions ``(K, 2)`` [x, y] from each of ``(K, 2)`` [row, col] cells to free space.

    The mean of the unit vectors to the free cells within ``reach`` cells: the side of a wall
    a scanner saw it from. Near 0 (set to 0 below ``FREE_SIDE_MIN``) where free cells lie on
    both sides (a thin wall seen from both) or there are none; otherwise of length up to 1.
    Gathered at the given cells only (a filter over the whole map costs 10 times more).
    """
    rc = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    free = np.pad(states == FREE, reach, constant_values=False)
    total = np.zeros((len(rc), 2))
    count = np.zeros(len(rc))
    for dr in range(-reach, reach + 1):
        for dc in range(-reach, reach + 1):
            if dr == 0 and dc == 0:
                continue
            hit = free[rc[:, 0] + reach + dr, rc[:, 1] + reach + dc]
            norm = math.hypot(dr, dc)
            total[hit] += (dc / norm, dr / norm)
            count += hit
    side = total / np.maximum(count, 1.0)[:, None]
    side[np.hypot(side[:, 0], side[:, 1]) < FREE_SIDE_MIN] = 0.0
    return side


def beam_cells(
    resolution: float, max_range: float, beams: int
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.bool_]]:
    """The cells ``beams`` beams (evenly spread over 360 degrees) from a cell's centre cross.

    Rows and columns ``(B, L)`` relative to the start cell, in order along each beam, and which
    of them a beam enters within ``max_range`` [m] ``(B, L)`` (padded with False; every row ends
    with one). Written here (scipy has no grid traversal): each beam crosses column boundaries at
    ``(k - 1/2) / |cos a|`` and row boundaries at ``(k - 1/2) / |sin a|`` cells, and steps one
    cell at each. The same for every start cell, so traced once for many viewpoints
    (``visible_unknown``, the simulator's ``metrics.mappable_free``).
    """
    angles = np.linspace(-np.pi, np.pi, beams, endpoint=False)
    reach = max_range / resolution  # [cells]
    n = int(np.ceil(reach)) + 1
    k = np.arange(1, n + 1) - 0.5
    with np.errstate(divide='ignore'):
        t_col = k[None, :] / np.abs(np.cos(angles))[:, None]  # (B, n), inf for a vertical beam
        t_row = k[None, :] / np.abs(np.sin(angles))[:, None]
    times = np.concatenate([t_col, t_row], axis=1)
    is_col = np.concatenate([np.ones_like(t_col, bool), np.zeros_like(t_row, bool)], axis=1)
    order = np.argsort(times, axis=1, kind='stable')
    times = np.take_along_axis(times, order, axis=1)
    is_col = np.take_along_axis(is_col, order, axis=1)
    step_c = np.sign(np.round(np.cos(angles), 12)).astype(np.int32)[:, None]
    step_r = np.sign(np.round(np.sin(angles), 12)).astype(np.int32)[:, None]
    d_col = np.cumsum(is_col * step_c, axis=1, dtype=np.int32)
    d_row = np.cumsum(~is_col * step_r, axis=1, dtype=np.int32)
    zeros = np.zeros((beams, 1), dtype=np.int32)
    in_range = np.concatenate(
        [np.ones((beams, 1), bool), times <= reach, np.zeros((beams, 1), bool)], axis=1
    )
    used = int(in_range.any(axis=0).nonzero()[0].max()) + 2  # the last True, then one False
    return (np.concatenate([zeros, d_row, zeros], axis=1)[:, :used],
            np.concatenate([zeros, d_col, zeros], axis=1)[:, :used], in_range[:, :used])


def visible_unknown(
    states: NDArray[np.int8],
    cell: ArrayLike,
    beams: tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.bool_]],
) -> int:
    """How many ``UNKNOWN`` cells a 360 degree scan from ``cell``'s centre would cross.

    ``beams`` from ``beam_cells`` (the scanners' range). A beam goes through unknown cells
    (they may be free) and stops at the first ``OCCUPIED`` one; cells off the grid count as
    unknown. Each cell counts once however many beams cross it: an upper bound of the unknown
    area a scan taken there can reveal (what a frontier node still offers, beyond eq. 5).
    """
    beam_rows, beam_cols, in_range = beams
    r0, c0 = (int(v) for v in np.asarray(cell).reshape(2))
    rows, cols = states.shape
    r, c = beam_rows + r0, beam_cols + c0
    inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    seen = np.full(r.shape, UNKNOWN, dtype=np.int8)
    seen[inside] = states[r[inside], c[inside]]
    wall = (seen == OCCUPIED) | ~in_range  # every beam ends past the range
    first = np.argmax(wall, axis=1)
    ahead = np.arange(wall.shape[1])[None, :] < first[:, None]
    unknown = ahead & (seen == UNKNOWN)
    # the cells as indices of the square around ``cell`` that the range fits in
    side = 2 * int(max(np.abs(beam_rows).max(), np.abs(beam_cols).max())) + 1
    half = side // 2
    marked = np.zeros(side * side, dtype=bool)
    marked[(beam_rows[unknown] + half) * side + beam_cols[unknown] + half] = True
    return int(np.count_nonzero(marked))


# Representable values on each side of a threshold's logit that ``_log_odds_cuts`` scores.
CUT_WINDOW = 64


@functools.lru_cache(maxsize=16)
def _log_odds_cuts(
    free_probability: float, occupied_probability: float, dtype: str
) -> tuple[np.floating, np.floating]:
    """Return ``(f, o)`` in ``dtype`` with ``P(l) < free_probability`` iff ``l < f`` and
    ``P(l) > occupied_probability`` iff ``l > o``, for every log-odds ``l`` of that dtype.

    ``P`` (``LocalGrid.occupancy_probability``) is non-decreasing in ``l``, so each threshold
    cuts the dtype's values in two: ``f`` is the smallest value whose ``P`` reaches
    ``free_probability``, ``o`` the largest whose ``P`` stays at or below
    ``occupied_probability``. Both are found among the ``CUT_WINDOW`` representable values on
    each side of the logit, scored by ``occupancy_probability`` itself (the same numpy path as a
    grid's cells); the window moves on if the cut lies outside it. Written here because no
    library gives the exact cut of a rounded sigmoid.
    """
    kind = np.dtype(dtype).type

    def neighbours(centre: np.floating) -> NDArray[np.floating]:
        below = [centre]
        above = [centre]
        for _ in range(CUT_WINDOW):
            below.append(np.nextafter(below[-1], kind(-np.inf)))
            above.append(np.nextafter(above[-1], kind(np.inf)))
        return np.array(below[:0:-1] + above, dtype=kind)

    def cut(probability: float, smallest_reaching: bool) -> np.floating:
        centre = kind(math.log(probability / (1.0 - probability)))
        while True:
            values = neighbours(centre)
            p = LocalGrid(values.reshape(1, -1), 1.0, np.zeros(2)).occupancy_probability()[0]
            side = p >= probability if smallest_reaching else p > probability
            k = int(np.argmax(side)) if side.any() else len(values)  # first value past the cut
            if 0 < k < len(values):
                return values[k] if smallest_reaching else values[k - 1]
            centre = values[-1] if k == len(values) else values[0]

    return cut(free_probability, True), cut(occupied_probability, False)


def merge_grids(
    grids: Sequence[LocalGrid],
    poses: Sequence[ArrayLike],
    resolution: float | None = None,
    *,
    log_odds_min: float = GridConfig.log_odds_min,
    log_odds_max: float = GridConfig.log_odds_max,
    order: int = 0,
) -> LocalGrid:
    """Return one grid of ``grids``, each placed by its pose (its frame in the common frame).

    Rule: the log-odds of all grids are added cell by cell (each map is independent evidence)
    and clamped to ``[log_odds_min, log_odds_max]``. Unknown is 0, so a cell known in one map and
    unknown in the others keeps its value (an occupied wall stays occupied); a cell seen free in
    one map and occupied in another ends up with the sum of both. The output covers the bounding
    box of all moved grids at ``resolution`` (default: the finest input resolution), its origin
    on a multiple of the resolution in the common frame.
    """
    if not grids or len(grids) != len(poses):
        msg = f'merge_grids needs one pose per grid and >= 1 grid, got {len(grids)}, {len(poses)}'
        raise ValueError(msg)
    res = float(resolution) if resolution is not None else min(g.resolution for g in grids)
    p = [np.asarray(q, dtype=float).reshape(3) for q in poses]
    origin, shape = _bounding_lattice(grids, p, res)
    target = LocalGrid(np.zeros(shape, dtype=np.float32), res, origin)
    total = np.zeros(shape, dtype=np.float64)
    for grid, pose in zip(grids, p, strict=True):
        # Each grid is resampled onto the part of the output it covers, not the whole output:
        # merging a building's map with one node's map then costs about one local map.
        sub_origin, sub_shape = _bounding_lattice([grid], [pose], res)
        r0, c0 = (int(v) for v in np.rint((sub_origin - origin)[::-1] / res))
        r0, c0 = max(r0, 0), max(c0, 0)
        rows = min(sub_shape[0], shape[0] - r0)
        cols = min(sub_shape[1], shape[1] - c0)
        window = (slice(r0, r0 + rows), slice(c0, c0 + cols))
        total[window] += _placed(grid, pose, target, window, order)
    np.clip(total, log_odds_min, log_odds_max, out=total)
    target.log_odds = total.astype(np.float32)
    return target


def _placed(
    grid: LocalGrid,
    pose: NDArray[np.float64],
    target: LocalGrid,
    window: tuple[slice, slice],
    order: int,
) -> NDArray[np.float64]:
    """``grid``'s log-odds placed by ``pose`` on the ``window`` cells of ``target``'s lattice.

    A grid already on the lattice (no rotation, a whole number of cells away, same resolution:
    the first map of every merge) is copied, without resampling.
    """
    rows, cols = window[0].stop - window[0].start, window[1].stop - window[1].start
    origin = target.origin + target.resolution * np.array([window[1].start, window[0].start])
    shift = (grid.origin + pose[:2] - origin) / target.resolution
    if (
        abs(pose[2]) < 1e-9
        and grid.resolution == target.resolution
        and np.allclose(shift, np.rint(shift), atol=1e-6)
    ):
        out = np.zeros((rows, cols))
        dc, dr = (int(v) for v in np.rint(shift))  # output cell (r, c) = grid cell (r-dr, c-dc)
        r_lo, r_hi = max(dr, 0), min(rows, dr + grid.shape[0])
        c_lo, c_hi = max(dc, 0), min(cols, dc + grid.shape[1])
        if r_lo < r_hi and c_lo < c_hi:
            out[r_lo:r_hi, c_lo:c_hi] = grid.log_odds[r_lo - dr: r_hi - dr, c_lo - dc: c_hi - dc]
        return out
    like = LocalGrid(np.zeros((rows, cols), dtype=np.float32), target.resolution, origin)
    return grid.transformed(pose, like=like, order=order).log_odds


def _bounding_lattice(
    grids: Sequence[LocalGrid], poses: Sequence[NDArray[np.float64]], resolution: float
) -> tuple[NDArray[np.float64], tuple[int, int]]:
    """Return the origin (2,) [m] and (rows, cols) covering all moved grids, on the lattice."""
    corners = []
    for grid, pose in zip(grids, poses, strict=True):
        rows, cols = grid.shape
        w, h = cols * grid.resolution, rows * grid.resolution
        local = grid.origin + np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]])
        c, s = math.cos(pose[2]), math.sin(pose[2])
        corners.append(local @ np.array([[c, s], [-s, c]]) + pose[:2])
    pts = np.concatenate(corners)
    eps = 1e-6  # a corner on a lattice line up to rounding must not add a cell
    lo = np.floor(pts.min(axis=0) / resolution + eps)
    hi = np.ceil(pts.max(axis=0) / resolution - eps)
    size = np.maximum(hi - lo, 1).astype(np.int64)
    return lo * resolution, (int(size[1]), int(size[0]))


def _clip_segments(
    ou: float, ov: float, du: NDArray[np.float64], dv: NDArray[np.float64],
    width: float, height: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return Liang-Barsky ``(t0, t1)`` of segments ``o + t d``, t in [0, 1], on the box.

    The box is ``[0, width] x [0, height]``; a segment missing it gets ``t1 < t0``.
    """
    t0 = np.zeros(du.shape)
    t1 = np.ones(du.shape)
    for o, d, size in ((ou, du, width), (ov, dv, height)):
        with np.errstate(divide='ignore', invalid='ignore'):
            a = (0.0 - o) / d
            b = (size - o) / d
        lo = np.where(d != 0.0, np.minimum(a, b), -np.inf if 0.0 <= o <= size else np.inf)
        hi = np.where(d != 0.0, np.maximum(a, b), np.inf if 0.0 <= o <= size else -np.inf)
        np.maximum(t0, lo, out=t0)
        np.minimum(t1, hi, out=t1)
    return t0, t1


def _traverse(
    su: NDArray[np.float64], sv: NDArray[np.float64],
    eu: NDArray[np.float64], ev: NDArray[np.float64],
    rows: int, cols: int,
) -> NDArray[np.intp]:
    """Return the flat indices of the cells that segments ``s -> e`` cross, each once per segment.

    ``s``, ``e`` are in continuous cell coordinates (``u`` along columns, ``v`` along rows) inside
    ``[0, cols] x [0, rows]``. Written here rather than sampling the beams: walking the major
    axis one column (or row) at a time, a segment whose slope is at most 1 covers at most two
    cells per column, namely those holding its minor coordinate where it enters and leaves the
    column. That is exact (no cell clipped at a corner is missed) and needs fewer array elements
    (about 0.8 per cell crossed) than sampling at half a cell, all in numpy with ragged per-beam
    runs. The segments walking along columns and those walking along rows go separately, so
    that a run's strides are numbers, not arrays.
    """
    if su.size == 0:
        return np.empty(0, dtype=np.int64)
    index = np.int32 if rows * cols < 2**31 else np.int64
    xmajor = np.abs(eu - su) >= np.abs(ev - sv)
    parts = []
    for along_cols in (True, False):
        group = xmajor if along_cols else ~xmajor
        if not group.any():
            continue
        a_s, a_e, b_s, b_e = (su, eu, sv, ev) if along_cols else (sv, ev, su, eu)
        a_s, a_e, b_s, b_e = a_s[group], a_e[group], b_s[group], b_e[group]
        n_a, n_b = (cols, rows) if along_cols else (rows, cols)
        strides = (cols, 1) if along_cols else (1, cols)  # flat index per minor, major cell
        da, db = a_e - a_s, b_e - b_s
        slope = np.divide(db, da, out=np.zeros_like(db), where=da != 0.0)
        step = np.where(da >= 0.0, 1, -1).astype(index)
        c0 = np.minimum(np.floor(a_s).astype(index), n_a - 1)
        c1 = np.minimum(np.floor(a_e).astype(index), n_a - 1)
        # minor coordinate at the start, the |c1 - c0| boundaries crossed, the end
        counts = np.abs(c1 - c0) + 2
        per_beam = (counts, step, c0, a_s, b_s, b_e, slope)
        # runs of whole beams of about _CHUNK elements: small temporaries are reused by the
        # allocator instead of being mapped afresh (page faults doubled the time on one 2 x 682
        # scan)
        ends = np.cumsum(counts)
        bounds = np.searchsorted(ends, np.arange(_CHUNK, int(ends[-1]), _CHUNK), side='left') + 1
        bounds = np.unique(np.concatenate([[0], bounds, [counts.size]]))
        parts += [
            _traverse_run(*(v[i:j] for v in per_beam), n_b, strides)
            for i, j in zip(bounds[:-1], bounds[1:], strict=True)
        ]
    return np.concatenate(parts).astype(np.intp, copy=False)  # ufunc.at is slower on int32


_CHUNK = 32768  # array elements per run of beams in _traverse


def _traverse_run(
    counts: NDArray[np.integer], step: NDArray[np.integer], c0: NDArray[np.integer],
    a_s: NDArray[np.float64], b_s: NDArray[np.float64], b_e: NDArray[np.float64],
    slope: NDArray[np.float64], n_b: int, strides: tuple[int, int],
) -> NDArray[np.integer]:
    """Return the crossed cells of some segments walking the same axis (``_traverse``'s values).

    ``n_b`` is the number of cells along the minor axis, ``strides`` the flat index step of a
    minor and of a major cell.
    """
    total = int(counts.sum())
    starts = np.cumsum(counts) - counts
    last = starts + counts - 1
    k = np.arange(total, dtype=c0.dtype) - np.repeat(starts.astype(c0.dtype), counts)
    step_k = np.repeat(step, counts) * k
    # boundary k (1..m) between major cells k-1 and k lies at c0 + k (forward) or c0 - k + 1
    a_k = np.repeat(c0 + (step < 0), counts) + step_k
    b_k = a_k - np.repeat(a_s, counts)
    b_k *= np.repeat(slope, counts)
    b_k += np.repeat(b_s, counts)
    b_k[starts] = b_s
    b_k[last] = b_e
    np.floor(b_k, out=b_k)
    np.clip(b_k, 0.0, n_b - 1, out=b_k)
    minor = b_k.astype(c0.dtype)
    minor *= strides[0]
    # the major cell of the pair (k, k + 1), k <= m, at its flat index
    base = (np.repeat(c0, counts) + step_k)[:-1]
    base *= strides[1]
    enter = base + minor[:-1]  # cell where the segment enters major cell k
    leave = base + minor[1:]  # cell where it leaves it
    valid = np.ones(total - 1, dtype=bool)
    valid[last[:-1]] = False  # the pair (last of one segment, first of the next)
    keep_leave = valid & (leave != enter)
    return np.concatenate([np.compress(valid, enter), np.compress(keep_leave, leave)])
