"""Inflation by a distance transform, A* on the grid, and geodesic distance fields (§3.1).

The paper computes the predicted edge distance ``distance_ij`` between a node and each new
child with A* (its ref. 23) on the current local grid, and Table 2 reports travel as the A* path
length in cells. This module plans on a boolean ``traversable`` mask ``(rows, cols)``
(``inflate``), cells ``[row, col]`` as in ``core.grid``.

Moves are 8-connected with step lengths 1 (straight) and sqrt 2 (diagonal) [cells]; a diagonal
step needs both orthogonal cells it passes to be traversable (no corner cutting). With that rule
two cells are connected exactly when they are 4-connected, which ``core.frontiers`` relies on.

Why two searches: a pure-Python A* (``heapq``, octile heuristic) costs about 3 us per expanded
cell, so it is the fastest for short or open queries but too slow when it has to expand tens of
thousands of cells around obstacles. ``astar`` therefore runs A* under an expansion budget
(``max_expansions``, by default a fortieth of the traversable cells, a third of the cost of
the fallback) and, past it, finishes the query with ``scipy.sparse.csgraph.dijkstra`` (C) on the
grid graph of the traversable cells (``GridGraph``), which needs about 25 ms for a fully
traversable 400 x 400 grid and a few ms for a typical local map. Both give an optimal path
length; ties may give different cells. ``distance_field`` gives the geodesic distance from one
cell to every cell in one Dijkstra run, for one node to many candidates at once;
``GridGraph.fields`` does it for several cells on one graph (a node and its new children).
"""

from __future__ import annotations

import dataclasses
import heapq
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.sparse import csgraph, csr_matrix
from scipy.spatial import cKDTree

from frontier_tree_explorer.core.errors import PlanningError
from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN

SQRT2 = math.sqrt(2.0)
# The 8 moves as (d_row, d_col, length [cells]); diagonals last.
_MOVES = (
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (1, 1, SQRT2),
    (1, -1, SQRT2),
    (-1, 1, SQRT2),
    (-1, -1, SQRT2),
)


@dataclasses.dataclass
class PathResult:
    """The answer of a path query; ``found=False`` has empty ``cells`` and infinite lengths."""

    found: bool
    cells: NDArray[np.int64]  # (K, 2) [row, col] from the (snapped) start to the (snapped) goal
    length_cells: float  # sum of step lengths (1 or sqrt 2) [cells]
    length_m: float  # length_cells * resolution [m]
    start: NDArray[np.int64]  # (2,) cell the search started from (after snapping)
    goal: NDArray[np.int64]  # (2,) cell the search ended at (after snapping)
    start_snapped: bool = False  # the start was not traversable and was moved
    goal_snapped: bool = False  # the goal was not traversable and was moved
    method: str = 'astar'  # 'astar' | 'dijkstra' | 'none'
    expansions: int = 0  # cells expanded by the A* part

    @property
    def snapped(self) -> bool:
        """Whether the start or the goal was moved onto the nearest traversable cell."""
        return self.start_snapped or self.goal_snapped


def _check_mask(traversable: ArrayLike) -> NDArray[np.bool_]:
    mask = np.asarray(traversable)
    if mask.ndim != 2 or mask.size == 0:
        msg = f'traversable must be a non-empty (rows, cols) array, got shape {mask.shape}'
        raise PlanningError(msg)
    return mask.astype(bool, copy=False)


def check_states(states: ArrayLike) -> NDArray[np.int8]:
    """``states`` as a ``(rows, cols)`` array of cell states; ``PlanningError`` otherwise."""
    s = np.asarray(states)
    if s.ndim != 2:
        msg = f'states must be a (rows, cols) array, got shape {s.shape}'
        raise PlanningError(msg)
    return s


def _check_cell(cell: ArrayLike, shape: tuple[int, int], name: str) -> tuple[int, int]:
    rc = np.asarray(cell).reshape(-1)
    if rc.size != 2 or not np.all(np.isfinite(rc.astype(float))):
        msg = f'{name} must be a [row, col] cell, got {cell!r}'
        raise PlanningError(msg)
    r, c = int(rc[0]), int(rc[1])
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        msg = f'{name} cell {(r, c)} is outside the grid of shape {shape}'
        raise PlanningError(msg)
    return r, c


def clearance_map(
    states: ArrayLike, resolution: float, *, unknown_is_obstacle: bool = False
) -> NDArray[np.float64]:
    """Return the distance [m] from every cell centre to the nearest obstacle cell centre.

    Obstacles are ``OCCUPIED`` cells (and ``UNKNOWN`` ones, and the outside of the grid, with
    ``unknown_is_obstacle``); obstacle cells get 0, and every cell gets ``inf`` without obstacles.
    """
    s = check_states(states)
    if not (math.isfinite(resolution) and resolution > 0):
        msg = f'resolution must be > 0 and finite, got {resolution!r}'
        raise PlanningError(msg)
    if unknown_is_obstacle:
        return _clearance_from_unknown(s, resolution)
    obstacle = s == OCCUPIED
    if not obstacle.any():
        return np.full(s.shape, np.inf)
    return ndimage.distance_transform_edt(~obstacle) * resolution


def _clearance_from_unknown(states: NDArray[np.int8], resolution: float) -> NDArray[np.float64]:
    """``clearance_map`` [m] with ``UNKNOWN`` cells and the grid's outside as obstacles.

    The distance transform runs on the bounding box of the known cells (``known_window``)
    padded by one obstacle cell, for the same result as on the whole grid: outside the box
    every cell is unknown (0), and from a cell inside it no obstacle outside the box is nearer
    than the ring of cells just around the box, which the padding stands for.
    """
    out = np.zeros(states.shape)
    window = known_window(states)
    inner = states[window]
    if inner.size:
        obstacle = np.pad((inner == OCCUPIED) | (inner == UNKNOWN), 1, constant_values=True)
        out[window] = (ndimage.distance_transform_edt(~obstacle) * resolution)[1:-1, 1:-1]
    return out


def inflate_with_clearance(
    states: ArrayLike, resolution: float, radius: float, *, unknown_is_obstacle: bool = False
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Return ``(traversable (rows, cols) bool, clearance (rows, cols) [m])``.

    A cell is traversable if it is ``FREE`` and its clearance (centre to the nearest obstacle
    cell centre, ``clearance_map``) is greater than ``radius`` [m]; pass the robot radius plus
    the inflation margin.
    """
    clearance = clearance_map(states, resolution, unknown_is_obstacle=unknown_is_obstacle)
    traversable = (np.asarray(states) == FREE) & (clearance > radius)
    return traversable, clearance


def inflate(
    states: ArrayLike, resolution: float, radius: float, *, unknown_is_obstacle: bool = False
) -> NDArray[np.bool_]:
    """Return the ``(rows, cols)`` traversable mask of ``inflate_with_clearance``.

    Computed on the bounding box of the known cells (``known_window``), for the same mask as on
    the whole grid: the unknown cells outside it are not traversable, and no obstacle of the
    inflation lies there (the ring just around the box stands for those of
    ``unknown_is_obstacle``).
    """
    s = check_states(states)
    window = known_window(s)
    traversable = np.zeros(s.shape, dtype=bool)
    traversable[window] = inflate_with_clearance(
        s[window], resolution, radius, unknown_is_obstacle=unknown_is_obstacle
    )[0]
    return traversable


@dataclasses.dataclass(frozen=True)
class PlanMasks:
    """What a planner needs of a grid, all ``(rows, cols)``."""

    traversable: NDArray[np.bool_]  # FREE with clearance > the inflation radius
    body: NDArray[np.bool_]  # FREE with clearance > the robot's radius (the body fits)
    cost: NDArray[np.float64]  # clearance_cost from the clearance to occupied AND unknown cells


def known_window(states: ArrayLike) -> tuple[slice, slice]:
    """The bounding box of a grid's known (free or occupied) cells; an empty box if none."""
    known = np.asarray(states) != UNKNOWN
    rows, cols = np.flatnonzero(known.any(axis=1)), np.flatnonzero(known.any(axis=0))
    if len(rows) == 0:
        return slice(0, 0), slice(0, 0)
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def plan_masks(
    states: ArrayLike, resolution: float, radius: float, body_radius: float, comfort: float
) -> PlanMasks:
    """Return the traversable and body masks and the path cost of a grid (see ``PlanMasks``).

    ``radius`` is the robot's radius plus the inflation margin, ``body_radius`` the robot's
    radius [m]; the cost is ``clearance_cost(clearance, radius, comfort)``. The distance
    transforms run on the bounding box of the known cells only (``known_window``), which on a
    merged map is about half the grid: outside it every cell is unknown, so no obstacle of
    the inflation lies there and every cell is an obstacle of the cost, and the results are the
    same as on the whole grid.
    """
    s = np.asarray(states)
    window = known_window(s)
    inner = s[window]
    traversable = np.zeros(s.shape, dtype=bool)
    body = np.zeros(s.shape, dtype=bool)
    cost = np.full(s.shape, float(clearance_cost(0.0, radius, comfort)))
    if inner.size:
        inner_trav, clearance = inflate_with_clearance(inner, resolution, radius)
        traversable[window] = inner_trav
        body[window] = (inner == FREE) & (clearance > body_radius)
        cost[window] = clearance_cost(
            clearance_map(inner, resolution, unknown_is_obstacle=True), radius, comfort
        )
    return PlanMasks(traversable, body | traversable, cost)


def snap_to_traversable(
    traversable: ArrayLike, cell: ArrayLike, radius_cells: float = 6
) -> tuple[int, int] | None:
    """Return the traversable cell nearest to ``cell`` within ``radius_cells``, or None.

    ``cell`` itself if it is traversable; ties go to the first cell in row-major order. Raises
    ``PlanningError`` when ``cell`` lies outside the grid.
    """
    mask = _check_mask(traversable)
    r, c = _check_cell(cell, mask.shape, 'cell')
    if mask[r, c]:
        return r, c
    k = int(math.floor(radius_cells))
    if k <= 0:
        return None
    r0, r1 = max(r - k, 0), min(r + k + 1, mask.shape[0])
    c0, c1 = max(c - k, 0), min(c + k + 1, mask.shape[1])
    rr, cc = np.nonzero(mask[r0:r1, c0:c1])
    if rr.size == 0:
        return None
    d2 = (rr + r0 - r) ** 2 + (cc + c0 - c) ** 2
    best = int(np.argmin(d2))
    if d2[best] > radius_cells**2:
        return None
    return int(rr[best] + r0), int(cc[best] + c0)


class GridGraph:
    """The 8-connected, no-corner-cutting graph of a traversable mask, as a scipy CSR matrix.

    Nodes are the traversable cells only (row-major order), so a local map that is mostly
    unknown gives a small graph. Build it once per mask and query it many times
    (``distances``, ``path``); for 400 x 400 cells, all traversable, building costs about 10 ms
    and a full Dijkstra about 15 ms.
    """

    def __init__(self, traversable: ArrayLike, cell_cost: ArrayLike | None = None) -> None:
        mask = _check_mask(traversable)
        self.traversable = mask
        self.cell_cost = None if cell_cost is None else np.asarray(cell_cost, dtype=float)
        self.shape: tuple[int, int] = mask.shape  # type: ignore[assignment]
        rows, cols = self.shape
        self.cells = np.argwhere(mask)  # (n, 2) [row, col] of node i
        n = len(self.cells)
        self.ids = np.full(self.shape, -1, dtype=np.int32)  # node id of each cell, -1 if none
        self.ids[mask] = np.arange(n, dtype=np.int32)
        pad = np.pad(mask, 1, constant_values=False)
        pad_ids = np.pad(self.ids, 1, constant_values=-1)
        # (n, 8) neighbour flags and ids; nodes are in row-major order, so CSR rows come out
        # sorted without a COO sort (built by hand for that speed).
        ok = np.empty((n, 8), dtype=bool)
        nbr = np.empty((n, 8), dtype=np.int32)
        weights = np.empty(8)
        for k, (dr, dc, length) in enumerate(_MOVES):
            window = (slice(1 + dr, 1 + dr + rows), slice(1 + dc, 1 + dc + cols))
            target = pad[window]
            if dr and dc:
                target = (
                    target
                    & pad[1 + dr : 1 + dr + rows, 1 : 1 + cols]
                    & pad[1 : 1 + rows, 1 + dc : 1 + dc + cols]
                )
            ok[:, k] = target[mask]
            nbr[:, k] = pad_ids[window][mask]
            weights[k] = length
        indices = nbr[ok]
        data = np.broadcast_to(weights, (n, 8))[ok]
        degree = ok.sum(axis=1)  # edges of each node
        if self.cell_cost is not None:
            # a step costs its length times the mean cost of the two cells it joins
            node_cost = self.cell_cost[mask]
            data = data * 0.5 * (np.repeat(node_cost, degree) + node_cost[indices])
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(degree, out=indptr[1:])
        self.matrix = csr_matrix((data, indices, indptr), shape=(n, n))

    def distances(self, sources: ArrayLike, *, limit: float = np.inf) -> NDArray[np.float64]:
        """Return ``(K, rows, cols)`` geodesic distances [cells] from ``(K, 2)`` source cells.

        ``inf`` where unreachable, beyond ``limit`` [cells], or when the source is not traversable.
        """
        src = np.asarray(sources).reshape(-1, 2)
        cells = [_check_cell(s, self.shape, 'source') for s in src]
        return self._fields_of([rc if self.traversable[rc] else None for rc in cells], limit)

    def fields(
        self, starts: ArrayLike, *, snap_radius_cells: float = 6
    ) -> NDArray[np.float64]:
        """Return ``(K, rows, cols)`` geodesic distances [cells] from ``(K, 2)`` start cells.

        Each start is first snapped to the graph (``snap_to_traversable``); a start that cannot
        be snapped gets an all-``inf`` field. One Dijkstra run for all of them on this graph.
        """
        return self._fields_of([
            snap_to_traversable(self.traversable, s, snap_radius_cells)
            for s in np.asarray(starts).reshape(-1, 2)
        ])

    def _fields_of(
        self, cells: list[tuple[int, int] | None], limit: float = np.inf
    ) -> NDArray[np.float64]:
        """``(K, rows, cols)`` distances [cells] from each of ``K`` traversable cells (all
        ``inf`` for a None), one Dijkstra run written straight into the grids."""
        out = np.full((len(cells), *self.shape), np.inf)
        ok = [i for i, cell in enumerate(cells) if cell is not None]
        if ok:
            dist = csgraph.dijkstra(
                self.matrix,
                directed=True,
                indices=[int(self.ids[cells[i]]) for i in ok],
                limit=limit,
            )
            for row, i in enumerate(ok):
                out[i][self.traversable] = dist[row]
        return out

    def path(
        self, start: tuple[int, int], goal: tuple[int, int]
    ) -> tuple[float, NDArray[np.int64]]:
        """Return ``(cost [cells], (K, 2) cells start..goal)``; ``(inf, empty)`` if none.

        The cost is the length [cells] without ``cell_cost``.
        """
        empty = np.zeros((0, 2), dtype=np.int64)
        if not (self.traversable[start] and self.traversable[goal]):
            return math.inf, empty
        s, g = int(self.ids[start]), int(self.ids[goal])
        dist, pred = csgraph.dijkstra(
            self.matrix, directed=True, indices=s, return_predecessors=True
        )
        if not math.isfinite(dist[g]):
            return math.inf, empty
        out = [g]
        while out[-1] != s:
            out.append(int(pred[out[-1]]))
        out.reverse()
        return float(dist[g]), self.cells[out].astype(np.int64)


def distance_field(
    traversable: ArrayLike, start: ArrayLike, *, snap_radius_cells: float = 6
) -> NDArray[np.float64]:
    """Return the ``(rows, cols)`` geodesic distance [cells] from ``start`` to every cell.

    ``inf`` where unreachable; a non-traversable start is first snapped (``snap_to_traversable``);
    all ``inf`` when that fails. Raises ``PlanningError`` when ``start`` is outside the grid.
    """
    graph = GridGraph(traversable)
    _check_cell(start, graph.shape, 'start')
    return graph.fields([start], snap_radius_cells=snap_radius_cells)[0]


def _octile(dr: int, dc: int) -> float:
    a, b = abs(dr), abs(dc)
    return max(a, b) + (SQRT2 - 1.0) * min(a, b)


def _astar_budget(
    mask: NDArray[np.bool_],
    start: tuple[int, int],
    goal: tuple[int, int],
    max_expansions: int,
    cell_cost: NDArray[np.float64] | None = None,
) -> tuple[str, float, list[tuple[int, int]], int]:
    """A* with heapq on a padded flat grid; returns ``(status, cost, cells, expansions)``.

    ``status`` is 'found', 'none' (the start's component holds no goal) or 'budget'. Written by
    hand because scipy has no A*; the inner loop uses flat indices and precomputed offsets. With
    ``cell_cost`` (>= 1 everywhere) a step costs its length times the mean of its two cells'
    costs; the octile heuristic stays admissible.
    """
    rows, cols = mask.shape
    width = cols + 2
    free = bytes(np.pad(mask, 1, constant_values=False).astype(np.uint8).ravel())
    # the costs read through a memoryview, as Python floats: converting the whole grid to a
    # list (``tolist``) took 40-50 % of the time of the hall's queries
    weight = (
        None if cell_cost is None
        else memoryview(np.pad(np.asarray(cell_cost, dtype=float), 1, constant_values=1.0).ravel())
    )
    s = (start[0] + 1) * width + start[1] + 1
    g = (goal[0] + 1) * width + goal[1] + 1
    gr, gc = goal[0] + 1, goal[1] + 1
    moves = []
    for dr, dc, length in _MOVES:
        corner = (dr * width, dc) if (dr and dc) else None
        moves.append((dr * width + dc, length, corner))
    diag = SQRT2 - 2.0
    open_cells = bytearray(free)  # traversable and not yet expanded (one test per move)
    open_cells[s] = 1  # the search starts at s whatever the mask says
    cost = {s: 0.0}
    came: dict[int, int] = {}
    heap = [(_octile(start[0] - goal[0], start[1] - goal[1]), 0.0, s)]
    expansions = 0
    found = False
    while heap:
        _, _, u = heapq.heappop(heap)
        if not open_cells[u]:  # expanded before (a stale heap entry)
            continue
        if u == g:
            found = True
            break
        open_cells[u] = 0
        expansions += 1
        if expansions > max_expansions:
            return 'budget', math.inf, [], expansions
        gu = cost[u]
        wu = 1.0 if weight is None else weight[u]
        for off, length, corner in moves:
            v = u + off
            if not open_cells[v]:
                continue
            if corner is not None and not (free[u + corner[0]] and free[u + corner[1]]):
                continue
            ng = gu + (length if weight is None else length * 0.5 * (wu + weight[v]))
            if ng < cost.get(v, math.inf):
                cost[v] = ng
                came[v] = u
                vr, vc = divmod(v, width)
                dr, dc = abs(vr - gr), abs(vc - gc)
                h = dr + dc + diag * min(dr, dc)  # octile distance [cells]
                heapq.heappush(heap, (ng + h, h, v))
    if not found:
        return 'none', math.inf, [], expansions
    flat = [g]
    while flat[-1] != s:
        flat.append(came[flat[-1]])
    flat.reverse()
    cells = [(v // width - 1, v % width - 1) for v in flat]
    return 'found', cost[g], cells, expansions


def astar(
    traversable: ArrayLike,
    start: ArrayLike,
    goal: ArrayLike,
    *,
    resolution: float,
    snap_radius_cells: float = 6,
    max_expansions: int | None = None,
    graph: GridGraph | None = None,
    cell_cost: ArrayLike | None = None,
) -> PathResult:
    """Return the shortest 8-connected path (no corner cutting) from ``start`` to ``goal`` cells.

    With ``cell_cost`` ((rows, cols), >= 1) the path minimises length times cost instead (see
    ``clearance_cost``); ``length_cells`` / ``length_m`` are still the path's geometric length.

    A start or goal that is not traversable is moved to the nearest traversable cell within
    ``snap_radius_cells`` (``start_snapped`` / ``goal_snapped``). Runs A* (octile heuristic) for
    at most ``max_expansions`` expanded cells (None: a fortieth of the traversable cells), then
    finishes with Dijkstra on ``graph`` (built when not given; it must come from the same mask).
    No path: ``found=False``, never an exception; a start or goal outside the grid raises
    ``PlanningError``.
    """
    mask = _check_mask(traversable)
    if not (math.isfinite(resolution) and resolution > 0):
        msg = f'resolution must be > 0 and finite, got {resolution!r}'
        raise PlanningError(msg)
    s0 = _check_cell(start, mask.shape, 'start')
    g0 = _check_cell(goal, mask.shape, 'goal')
    s = snap_to_traversable(mask, s0, snap_radius_cells)
    g = snap_to_traversable(mask, g0, snap_radius_cells)
    s_used = np.array(s if s is not None else s0, dtype=np.int64)
    g_used = np.array(g if g is not None else g0, dtype=np.int64)

    def result(found: bool, cells: ArrayLike, length: float, method: str, exp: int) -> PathResult:
        arr = np.array(cells, dtype=np.int64).reshape(-1, 2)
        return PathResult(
            found=found,
            cells=arr,
            length_cells=float(length),
            length_m=float(length) * resolution,
            start=s_used,
            goal=g_used,
            start_snapped=s is not None and s != s0,
            goal_snapped=g is not None and g != g0,
            method=method,
            expansions=exp,
        )

    if s is None or g is None:
        return result(False, [], math.inf, 'none', 0)
    if s == g:
        return result(True, [s], 0.0, 'astar', 0)
    if max_expansions is None:
        # A* costs about 4 us per expansion, Dijkstra (graph build + run) about 0.3 us per
        # traversable cell: A* may take about a third of Dijkstra's time before switching.
        max_expansions = max(200, int(np.count_nonzero(mask)) // 40)
    costs = None if cell_cost is None else np.asarray(cell_cost, dtype=float)
    status, length, cells, expansions = _astar_budget(mask, s, g, max_expansions, costs)
    if status == 'found':
        return result(True, cells, _cells_length(cells), 'astar', expansions)
    if status == 'none':
        return result(False, [], math.inf, 'astar', expansions)
    if graph is None or graph.shape != mask.shape:
        graph = GridGraph(mask, costs)
    length, path = graph.path(s, g)
    if len(path) == 0:
        return result(False, [], math.inf, 'dijkstra', expansions)
    return result(True, path, _cells_length(path), 'dijkstra', expansions)


def _cells_length(cells: ArrayLike) -> float:
    """Return the length [cells] of a path of 8-connected ``(K, 2)`` cells."""
    steps = np.abs(np.diff(np.asarray(cells, dtype=np.int64).reshape(-1, 2), axis=0))
    return float(np.sum(np.where(steps.sum(axis=1) == 2, SQRT2, 1.0)))


def clearance_cost(
    clearance: ArrayLike, radius: float, comfort: float, weight: float = 4.0
) -> NDArray[np.float64]:
    """Return a ``(rows, cols)`` cell cost >= 1 that keeps paths off walls where there is room.

    1 where the clearance [m] is at least ``comfort``, rising linearly to ``1 + weight`` at
    ``radius`` (the inflation limit). A path then runs down the middle of a door or corridor
    instead of grazing its edge, which leaves room for a follower's corner cutting and odometry
    drift (Nav2's inflation cost serves the same end).
    """
    c = np.asarray(clearance, dtype=float)
    span = max(comfort - radius, 1e-9)
    return 1.0 + weight * np.clip((comfort - c) / span, 0.0, 1.0)


def relax_around(
    traversable: ArrayLike, relaxed: ArrayLike, cell: ArrayLike, radius_cells: float
) -> NDArray[np.bool_]:
    """Return ``traversable`` with the cells of ``relaxed`` within ``radius_cells`` of ``cell``.

    The robot may stand closer to a wall than the inflation allows (it bumped, or drifted); a
    path must still start where it is. Pass as ``relaxed`` the cells where the robot's body fits
    (clearance > its radius, no margin): the path then leaves the wall from the robot's cell
    instead of from a snapped cell that may lie on the wall's far side.
    """
    out = np.array(traversable, dtype=bool, copy=True)
    rel = np.asarray(relaxed, dtype=bool)
    r0, c0 = (int(v) for v in np.asarray(cell).reshape(2))
    k = int(math.ceil(radius_cells))
    rows, cols = out.shape
    lo_r, hi_r = max(r0 - k, 0), min(r0 + k + 1, rows)
    lo_c, hi_c = max(c0 - k, 0), min(c0 + k + 1, cols)
    rr, cc = np.mgrid[lo_r:hi_r, lo_c:hi_c]
    disc = (rr - r0) ** 2 + (cc - c0) ** 2 <= radius_cells**2
    out[lo_r:hi_r, lo_c:hi_c] |= disc & rel[lo_r:hi_r, lo_c:hi_c]
    return out


def cut_off(traversable: ArrayLike, cell: ArrayLike, radius_cells: float) -> bool:
    """Whether the traversable cells 8-connected to ``cell`` all lie within ``radius_cells``.

    True for a robot that stands in a pocket of a ``(rows, cols)`` traversable mask (its own
    cell, or a few cells ``relax_around`` opened) with no way out; the grid's edge leads
    nowhere. ``cell`` itself need not be traversable (then it is cut off).
    """
    mask = _check_mask(traversable)
    r, c = _check_cell(cell, mask.shape, 'cell')
    if not mask[r, c]:
        return True
    k = int(math.ceil(radius_cells)) + 1
    r0, c0 = max(r - k, 0), max(c - k, 0)
    window = mask[r0:r + k + 1, c0:c + k + 1]
    labels, _ = ndimage.label(window, structure=np.ones((3, 3), dtype=bool))
    own = labels == labels[r - r0, c - c0]
    rr, cc = np.nonzero(own)
    return bool(np.all((rr - (r - r0)) ** 2 + (cc - (c - c0)) ** 2 <= radius_cells**2))


def path_length_m(points: ArrayLike) -> float:
    """Return the length [m] of the polyline through ``(K, 2)`` points [m] (0 for K < 2)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def escape_point(
    cloud: ArrayLike,
    radius: float,
    length: float = 0.4,
    directions: int = 72,
) -> NDArray[np.float64] | None:
    """Return where (2,) [m] a robot pressed against a wall should back out to, from its scan.

    ``cloud`` (N, 2) is the scan in the robot frame. Among ``directions`` headings, the robot's
    disc of ``radius`` [m] swept ``length`` [m] straight along it must stay clear of every scan
    point (a point it already touches may be left behind); of those the end point farthest from
    the nearest scan point wins. None when no heading is free or the scan is empty. The scan,
    not the map, decides: after a bump the pose estimate is what is in doubt.
    """
    pts = np.asarray(cloud, dtype=float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if not len(pts):
        return None
    angles = np.linspace(-np.pi, np.pi, directions, endpoint=False)
    units = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (D, 2)
    along = pts @ units.T  # (N, D) projection of each point on each heading
    across = np.abs(pts @ np.stack([-units[:, 1], units[:, 0]], axis=1).T)
    ahead = (along > 0.0) & (along < length + radius)
    # a point hits the swept disc if it lies within radius of the segment [0, length]
    t = np.clip(along, 0.0, length)
    gap = np.hypot(along - t, across)
    hits = ahead & (gap < radius)
    free = ~hits.any(axis=0)
    if not free.any():
        return None
    ends = units * length
    clearance = cKDTree(pts).query(ends)[0]
    clearance[~free] = -np.inf
    return ends[int(np.argmax(clearance))]
