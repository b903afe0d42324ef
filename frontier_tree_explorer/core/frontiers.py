"""Frontier cells, the two-map rule (§3.1, Fig. 1) and polar-histogram segmentation into nodes.

A *frontier cell* is a ``FREE`` cell with an ``UNKNOWN`` 4-neighbour; a ``FREE`` cell on the
grid's border counts too (outside a finite local grid is unknown). It is *reachable* when it lies
within a reach distance of a traversable cell in the robot's 4-connected traversable component
(``reachable_region``; 4-connectivity is exactly the connectivity of ``core.planning``'s
8-connected moves without corner cutting).

The two-map rule (Fig. 1): a cell is a frontier only if it is one on the current local map *and*
on the merged map (current + previous node's + parent's maps, in the current node's frame).

Segmentation (§3.1, the paper's ref. 21 gives no numbers; our rule):

1. Polar histogram: every frontier cell is binned by its bearing from the robot into bins of
   ``bin_width_deg``; runs of adjacent non-empty bins form one bin group (wrapping at +-180 deg).
2. Range split: the frontier mask is dilated by ``link_cells`` (1) cells and labelled with
   8-connectivity, so frontier cells within ``2 link_cells + 1`` cells (Chebyshev) of each other
   are linked; a group is a (bin group, linked component) pair. Two frontiers in one direction at
   different ranges are therefore two groups, and one curved frontier stays one group.
3. Groups shorter than ``min_group_cells`` cells are dropped, the length being the group's
   extent (``extent_cells``: its bounding box's diagonal plus one cell), not its cell count: a
   door seen at a slant leaves a diagonal frontier of 12 cells that spans 0.85 m, while a
   two-cell-thick frontier of 16 cells spans 0.4 m.
4. Representative: the group's *middle* is its frontier cell nearest to its centroid; the ideal
   point lies ``standoff`` [m] from the middle toward the robot. The representative is the cell
   nearest to that point (less half its clearance, capped at ``standoff``, when a clearance map is
   given) among the cells that are traversable, in the robot's component, within ``standoff`` plus
   ``search_margin_cells`` of the middle cell (or, failing that, of any cell of the group) and
   connected to the group through free cells inside that window (no representative behind a thin
   wall). Groups without one are dropped and counted.

Defaults (``frontier.bin_width_deg = 5.0``, ``frontier.min_group_cells = 16`` in the config; the
function's own default is 8): at 5 deg a bin is
0.35 m wide at 4 m (about the robot's diameter, 0.54 m, at 6 m), so two doorways a robot could
tell apart at mid range fall into different bins, while bins stay wide enough that a continuous
frontier farther than 0.6 m (11.5 cells: 1 cell subtends less than 5 deg) never shows an empty
bin inside it (nearer, one may be split in two). 8 cells are 0.4 m at 0.05 m cells,
less than the robot's width (0.54 m): a shorter frontier is a gap the robot cannot pass or scan
noise, and would only add nodes. 16 cells (0.8 m, under the narrowest door of the bundled maps)
halved the nodes registered on the hall map for the same coverage (3 starts). 30 cells (1.5 m)
cut BFS travel by 10-35 % on six maps at the same coverage, but dropped the door frontiers of
lab_a's small rooms (coverage 0.91 -> 0.75): not the default.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from frontier_tree_explorer.core.errors import PlanningError
from frontier_tree_explorer.core.grid import FREE, OCCUPIED, UNKNOWN, LocalGrid
from frontier_tree_explorer.core.planning import (
    GridGraph,
    check_states,
    inflate_with_clearance,
    snap_to_traversable,
)

_EIGHT = np.ones((3, 3), dtype=bool)
_FOUR = ndimage.generate_binary_structure(2, 1)


@dataclasses.dataclass
class FrontierGroup:
    """One segmented frontier: a candidate frontier node (§3.1)."""

    cells: NDArray[np.int64]  # (K, 2) [row, col] frontier cells
    size: int  # K [cells]
    size_m: float  # extent of the frontier (``extent_cells``) [m]
    centroid: NDArray[np.float64]  # (2,) mean of the cell centres [m]
    middle: NDArray[np.float64]  # (2,) centre of the frontier cell nearest the centroid [m]
    representative: NDArray[np.float64]  # (2,) traversable, reachable point standing off [m]
    representative_cell: NDArray[np.int64]  # (2,) [row, col] of the representative
    bearing_range: NDArray[np.float64]  # (2,) [first, last] bearing seen from the robot,
    # counterclockwise, each in (-pi, pi] (first > last when the group spans +-pi) [rad]


@dataclasses.dataclass
class SegmentationStats:
    """Counts from one segmentation, for logs and the benchmark."""

    frontier_cells: int = 0  # frontier cells given
    occupied_bins: int = 0  # non-empty polar-histogram bins
    groups_found: int = 0  # groups before any were dropped
    dropped_small: int = 0  # groups shorter than min_group_cells cells (extent_cells)
    dropped_no_representative: int = 0  # groups without a traversable reachable point
    groups: int = 0  # groups returned


def extent_cells(cells: ArrayLike) -> float:
    """The extent [cells] of a group of ``(K, 2)`` cells: its bounding box's diagonal plus one."""
    c = np.asarray(cells).reshape(-1, 2)
    if len(c) == 0:
        return 0.0
    span = c.max(axis=0) - c.min(axis=0)
    return float(math.hypot(span[0], span[1])) + 1.0


def robot_component(
    traversable: ArrayLike, robot_cell: ArrayLike, *, snap_radius_cells: float = 6
) -> NDArray[np.bool_]:
    """Return the ``(rows, cols)`` mask of traversable cells 4-connected to the robot's cell.

    A robot cell that is not traversable (drift into the inflation) is snapped to the nearest
    traversable cell within ``snap_radius_cells``; all False when there is none. Raises
    ``PlanningError`` when the robot cell is outside the grid.
    """
    mask = np.asarray(traversable, dtype=bool)
    cell = snap_to_traversable(mask, robot_cell, snap_radius_cells)
    if cell is None:
        return np.zeros(mask.shape, dtype=bool)
    labels, _ = ndimage.label(mask)  # default structure: 4-connectivity
    return labels == labels[cell]


def reachable_region(
    traversable: ArrayLike,
    robot_cell: ArrayLike,
    reach_cells: float,
    *,
    snap_radius_cells: float = 6,
    component: NDArray[np.bool_] | None = None,
) -> NDArray[np.bool_]:
    """Return the cells within ``reach_cells`` (Euclidean) of the robot's traversable component.

    Pass ``component`` (``robot_component``) when it is already known.
    """
    comp = (
        robot_component(traversable, robot_cell, snap_radius_cells=snap_radius_cells)
        if component is None
        else np.asarray(component, dtype=bool)
    )
    if not comp.any():
        return comp
    # Dilation by a Euclidean disc as a distance threshold (cheaper than binary_dilation), on
    # the component's bounding box grown by the reach only.
    win = _bbox(comp, int(math.ceil(reach_cells)) + 1)
    out = np.zeros(comp.shape, dtype=bool)
    out[win] = ndimage.distance_transform_edt(~comp[win]) <= reach_cells
    return out


def _bbox(mask: NDArray[np.bool_], margin: int) -> tuple[slice, slice]:
    """Return the bounding box of a non-empty mask grown by ``margin`` cells, clipped."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return (
        slice(max(int(rows[0]) - margin, 0), min(int(rows[-1]) + margin + 1, mask.shape[0])),
        slice(max(int(cols[0]) - margin, 0), min(int(cols[-1]) + margin + 1, mask.shape[1])),
    )


def frontier_cells(
    states: ArrayLike,
    reachable: ArrayLike | None = None,
    *,
    outside_unknown: bool = True,
) -> NDArray[np.bool_]:
    """Return the ``(rows, cols)`` mask of FREE cells with an UNKNOWN 4-neighbour (and reachable).

    With ``outside_unknown`` the cells beyond the grid's border count as UNKNOWN, so FREE border
    cells are frontiers. ``reachable`` (``reachable_region``) restricts the result when given.
    """
    s = check_states(states)
    unknown = np.pad(s == UNKNOWN, 1, constant_values=outside_unknown)
    near = unknown[:-2, 1:-1] | unknown[2:, 1:-1] | unknown[1:-1, :-2] | unknown[1:-1, 2:]
    out = (s == FREE) & near
    if reachable is not None:
        reach = np.asarray(reachable, dtype=bool)
        if reach.shape != s.shape:
            msg = f'reachable has shape {reach.shape}, states {s.shape}'
            raise PlanningError(msg)
        out &= reach
    return out


def confirmed_frontiers(current: ArrayLike, merged: ArrayLike) -> NDArray[np.bool_]:
    """Return the two-map rule (§3.1, Fig. 1): frontier on the current AND on the merged map.

    Both are frontier masks (``frontier_cells``) of the same shape in the current node's frame.
    """
    a = np.asarray(current, dtype=bool)
    b = np.asarray(merged, dtype=bool)
    if a.shape != b.shape:
        msg = f'current frontiers have shape {a.shape}, merged {b.shape}; align the maps first'
        raise PlanningError(msg)
    return a & b


def _bin_runs(occupied: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Return a run id per bin: adjacent occupied bins share one, wrapping around the circle."""
    nb = len(occupied)
    if occupied.all():
        return np.zeros(nb, dtype=np.int64)
    first_empty = int(np.argmin(occupied))
    rolled = np.roll(occupied, -first_empty)  # starts with an empty bin: no run wraps
    starts = rolled & ~np.concatenate([[False], rolled[:-1]])
    run = np.cumsum(starts)
    return np.roll(run, first_empty)


def _pick(
    grid: LocalGrid,
    window: tuple[slice, slice],
    allowed: NDArray[np.bool_],
    free_window: NDArray[np.bool_],
    seeds: NDArray[np.bool_],
    ideal: NDArray[np.float64],
    clearance: NDArray[np.float64] | None,
    standoff: float,
) -> NDArray[np.int64] | None:
    """Return the allowed cell nearest ``ideal`` [m] that free cells link to the seeds."""
    if not allowed.any():
        return None
    ok = allowed
    if not free_window.all():  # free cells may be split: keep the parts that hold a seed
        labels, nlab = ndimage.label(free_window, structure=_FOUR)
        keep = np.zeros(nlab + 1, dtype=bool)
        keep[labels[seeds]] = True
        keep[0] = False
        ok = allowed & keep[labels]
    rr, cc = np.nonzero(ok)
    if rr.size == 0:
        return None
    rr += window[0].start
    cc += window[1].start
    # cell centres [m] minus the ideal point, without building (N, 2) world points
    dx = grid.origin[0] + (cc + 0.5) * grid.resolution - ideal[0]
    dy = grid.origin[1] + (rr + 0.5) * grid.resolution - ideal[1]
    score = np.hypot(dx, dy)
    if clearance is not None:
        score -= 0.5 * np.minimum(clearance[rr, cc], standoff)
    best = int(np.argmin(score))
    return np.array([rr[best], cc[best]], dtype=np.int64)


def _representative(
    group: NDArray[np.int64],
    middle: NDArray[np.int64],
    ideal: NDArray[np.float64],
    grid: LocalGrid,
    states: NDArray[np.bool_],
    component: NDArray[np.bool_],
    clearance: NDArray[np.float64] | None,
    standoff: float,
    radius_cells: int,
) -> NDArray[np.int64] | None:
    rows, cols = component.shape
    # Stage 1: a disc of radius_cells around the middle cell.
    r, c = int(middle[0]), int(middle[1])
    win = (
        slice(max(r - radius_cells, 0), min(r + radius_cells + 1, rows)),
        slice(max(c - radius_cells, 0), min(c + radius_cells + 1, cols)),
    )
    k = radius_cells
    offsets = np.arange(-k, k + 1) ** 2
    disc = (offsets[:, None] + offsets[None, :] <= k * k)[
        win[0].start - r + k : win[0].stop - r + k, win[1].start - c + k : win[1].stop - c + k
    ]
    seeds = np.zeros(disc.shape, dtype=bool)
    seeds[r - win[0].start, c - win[1].start] = True
    pick = _pick(grid, win, component[win] & disc, states[win], seeds, ideal, clearance, standoff)
    if pick is not None:
        return pick
    # Stage 2: within radius_cells of any cell of the group.
    lo = np.maximum(group.min(axis=0) - radius_cells, 0)
    hi = np.minimum(group.max(axis=0) + radius_cells + 1, [rows, cols])
    win = (slice(int(lo[0]), int(hi[0])), slice(int(lo[1]), int(hi[1])))
    seeds = np.zeros((win[0].stop - win[0].start, win[1].stop - win[1].start), dtype=bool)
    seeds[group[:, 0] - win[0].start, group[:, 1] - win[1].start] = True
    near = ndimage.distance_transform_edt(~seeds) <= radius_cells
    return _pick(grid, win, component[win] & near, states[win], seeds, ideal, clearance, standoff)


def standing_place(
    states: ArrayLike,
    middle: ArrayLike,
    components: list[NDArray[np.bool_]],
    reach_cells: float,
) -> NDArray[np.int64] | None:
    """Return the cell of the first of ``components`` nearest a frontier cell through free space.

    ``middle`` is a frontier cell ``[row, col]``; ``components`` are masks of cells where the
    robot may stand, in order of preference (for example the strict then the plain traversable
    part connected to the robot). The distance runs over ``FREE`` cells that do not touch an
    ``OCCUPIED`` one (8-neighbours), up to ``reach_cells``: Euclidean nearness would pick a cell
    on the near side of a thin wall (or through a gap of a cell or two in it, left by beams at a
    grazing angle) for a frontier in the room behind it, and a robot standing there would see
    the same frontier again. None when no cell of any component is within reach.
    """
    s = np.asarray(states)
    r, c = (int(v) for v in np.asarray(middle).reshape(2))
    k = int(math.ceil(reach_cells)) + 1
    win = (slice(max(r - k, 0), min(r + k + 1, s.shape[0])),
           slice(max(c - k, 0), min(c + k + 1, s.shape[1])))
    near_wall = ndimage.binary_dilation(s[win] == OCCUPIED, _EIGHT)
    free = (s[win] == FREE) & ~near_wall
    seed = (r - win[0].start, c - win[1].start)
    free[seed] = True
    dist = GridGraph(free).distances([seed], limit=reach_cells)[0]
    reached = np.isfinite(dist)
    for component in components:
        ok = component[win] & reached
        if ok.any():
            rr, cc = np.nonzero(ok)
            best = int(np.argmin(dist[rr, cc]))
            return np.array([rr[best] + win[0].start, cc[best] + win[1].start], dtype=np.int64)
    return None


def segment_frontiers_with_stats(
    mask: ArrayLike,
    grid: LocalGrid,
    robot_xy: ArrayLike,
    *,
    traversable: ArrayLike,
    bin_width_deg: float = 5.0,
    min_group_cells: int = 8,
    standoff: float = 0.5,
    clearance: ArrayLike | None = None,
    states: ArrayLike | None = None,
    component: ArrayLike | None = None,
    snap_radius_cells: float = 6,
    link_cells: int = 1,
    search_margin_cells: int = 3,
) -> tuple[list[FrontierGroup], SegmentationStats]:
    """Segment a frontier mask into groups by the polar histogram (module docstring).

    ``robot_xy`` (2,) [m] is in the grid's frame; ``traversable`` is the inflated mask and
    ``component`` its part connected to the robot (computed when None); ``clearance`` [m] pulls
    representatives away from walls; ``states`` (the grid's states, computed from ``grid`` when
    None) checks that the representative connects to the group through free space (``FREE`` or
    traversable cells). Groups come ordered by their middle's bearing, from -pi. Raises
    ``PlanningError`` on mismatched shapes, or a robot outside the grid when ``component`` is None.
    """
    front = np.asarray(mask, dtype=bool)
    trav = np.asarray(traversable, dtype=bool)
    if front.shape != grid.shape or trav.shape != grid.shape:
        msg = f'mask {front.shape} and traversable {trav.shape} must match grid {grid.shape}'
        raise PlanningError(msg)
    if not (0 < bin_width_deg <= 360):
        msg = f'bin_width_deg must be in (0, 360], got {bin_width_deg!r}'
        raise PlanningError(msg)
    stats = SegmentationStats()
    cells = np.argwhere(front)
    stats.frontier_cells = len(cells)
    if len(cells) == 0:
        return [], stats
    robot = np.asarray(robot_xy, dtype=float).reshape(2)
    if component is None:
        robot_cell = grid.world_to_cell(robot)[0]
        comp = robot_component(trav, robot_cell, snap_radius_cells=snap_radius_cells)
    else:
        comp = np.asarray(component, dtype=bool) & trav
    # Free for the window test: FREE on these states, or traversable (inflated from a map that
    # may know more, such as the merged map).
    free = (np.asarray(states) == FREE if states is not None else grid.states() == FREE) | trav
    clear = None if clearance is None else np.asarray(clearance, dtype=float)

    # 1. Polar histogram of bearings [rad] from the robot.
    xy = grid.cell_to_world(cells)
    bearing = np.arctan2(xy[:, 1] - robot[1], xy[:, 0] - robot[0])
    width = math.radians(bin_width_deg)
    nbins = max(int(math.ceil(2.0 * math.pi / width - 1e-9)), 1)
    bins = np.clip(np.floor((bearing + math.pi) / width).astype(np.int64), 0, nbins - 1)
    occupied = np.bincount(bins, minlength=nbins) > 0
    stats.occupied_bins = int(occupied.sum())
    run = _bin_runs(occupied)[bins]

    # 2. Range split: linked components of the dilated frontier mask (8-connectivity).
    win = _bbox(front, link_cells + 1)
    linked = front[win]
    if link_cells:
        linked = ndimage.binary_dilation(linked, _EIGHT, iterations=link_cells)
    labels, nlab = ndimage.label(linked, structure=_EIGHT)
    key = run * (nlab + 1) + labels[cells[:, 0] - win[0].start, cells[:, 1] - win[1].start]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    stats.groups_found = len(counts)
    order = np.argsort(inverse, kind='stable')
    bounds = np.concatenate([[0], np.cumsum(counts)])

    radius_cells = int(math.ceil(standoff / grid.resolution)) + search_margin_cells
    groups: list[tuple[float, FrontierGroup]] = []
    for gi, n in enumerate(counts):
        idx = order[bounds[gi] : bounds[gi + 1]]
        gcells, gxy, gbear = cells[idx], xy[idx], bearing[idx]
        extent = extent_cells(gcells)
        if extent < min_group_cells:  # 3. too short
            stats.dropped_small += 1
            continue
        centroid = gxy.mean(axis=0)
        m = int(np.argmin(np.sum((gxy - centroid) ** 2, axis=1)))
        middle = gxy[m]
        # 4. Representative: standoff from the middle toward the robot.
        toward = robot - middle
        dist = float(np.hypot(*toward))
        ideal = middle + (toward / dist) * min(standoff, dist) if dist > 1e-9 else middle
        rep = _representative(
            gcells, gcells[m], ideal, grid, free, comp, clear, standoff, radius_cells
        )
        if rep is None:
            stats.dropped_no_representative += 1
            continue
        # Bearing range: the circle minus the largest gap between the group's bearings.
        b = np.sort(gbear)
        gaps = np.diff(np.append(b, b[0] + 2.0 * math.pi))
        widest = int(np.argmax(gaps))
        span = np.array([b[(widest + 1) % len(b)], b[widest]])
        group = FrontierGroup(
            cells=gcells,
            size=int(n),
            size_m=extent * grid.resolution,
            centroid=centroid,
            middle=middle,
            representative=grid.cell_to_world(rep)[0],
            representative_cell=rep.astype(np.int64),
            bearing_range=span,
        )
        groups.append((float(gbear[m]), group))
    groups.sort(key=lambda t: t[0])
    out = [g for _, g in groups]
    stats.groups = len(out)
    return out, stats


def segment_frontiers(
    mask: ArrayLike,
    grid: LocalGrid,
    robot_xy: ArrayLike,
    *,
    traversable: ArrayLike,
    bin_width_deg: float = 5.0,
    min_group_cells: int = 8,
    standoff: float = 0.5,
    clearance: ArrayLike | None = None,
    states: ArrayLike | None = None,
    component: ArrayLike | None = None,
) -> list[FrontierGroup]:
    """Return the frontier groups of ``segment_frontiers_with_stats`` without the counts."""
    return segment_frontiers_with_stats(
        mask,
        grid,
        robot_xy,
        traversable=traversable,
        bin_width_deg=bin_width_deg,
        min_group_cells=min_group_cells,
        standoff=standoff,
        clearance=clearance,
        states=states,
        component=component,
    )[0]


def find_frontier_groups(
    grid: LocalGrid,
    robot_xy: ArrayLike,
    *,
    radius: float,
    merged_states: ArrayLike | None = None,
    states: ArrayLike | None = None,
    bin_width_deg: float = 5.0,
    min_group_cells: int = 8,
    standoff: float = 0.5,
    unknown_is_obstacle: bool = False,
    snap_radius_cells: float = 6,
) -> tuple[list[FrontierGroup], SegmentationStats]:
    """Run the whole chain on a local grid: inflate, reach, frontiers, two-map rule, segment.

    ``radius`` [m] is the inflation radius (robot radius plus margin); the reach is that radius
    plus 1.5 cells. ``merged_states`` (same shape, current node's frame) applies the two-map
    rule when given; ``states`` defaults to ``grid.states()``.
    """
    s = check_states(grid.states() if states is None else states)
    traversable, clearance = inflate_with_clearance(
        s, grid.resolution, radius, unknown_is_obstacle=unknown_is_obstacle
    )
    robot_cell = grid.world_to_cell(np.asarray(robot_xy, dtype=float))[0]
    comp = robot_component(traversable, robot_cell, snap_radius_cells=snap_radius_cells)
    reach = reachable_region(
        traversable, robot_cell, radius / grid.resolution + 1.5, component=comp
    )
    front = frontier_cells(s, reach)
    if merged_states is not None:
        front = confirmed_frontiers(front, frontier_cells(check_states(merged_states)))
    return segment_frontiers_with_stats(
        front,
        grid,
        robot_xy,
        traversable=traversable,
        bin_width_deg=bin_width_deg,
        min_group_cells=min_group_cells,
        standoff=standoff,
        clearance=clearance,
        states=s,
        component=comp,
    )
