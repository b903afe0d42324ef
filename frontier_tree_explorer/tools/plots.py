"""Pictures of a run: the map with the frontier tree (the paper's Fig. 6(b)); coverage curves.

``render_run`` draws the merged map in metres (grey unknown, white free, black occupied), the
node ids, parent-child edges in red, predicted sibling edges green dotted, inactive (never visited)
nodes blue, visited nodes orange, the root as a square, and the travelled path. It reads the tree
by duck typing (``tree.nodes`` ``{id: node}`` with ``parent``, ``children``, ``visited``, and
optionally ``tree.predicted`` ``{(a, b): edge}``), so it serves ``core.tree.FrontierTree`` and any
record with those fields. Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no
display, no global backend change).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

PARENT_EDGE = 'red'
SIBLING_EDGE = 'green'
INACTIVE_NODE = 'blue'
VISITED_NODE = 'darkorange'
PATH_COLOUR = 'tab:purple'
# states UNKNOWN=-1, FREE=0, OCCUPIED=1 shifted to 0, 1, 2: grey, white, black
_MAP_CMAP = ListedColormap([(0.62, 0.62, 0.62), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)])


def _sibling_pairs(tree: Any) -> list[tuple[int, int]]:
    """Return the sibling pairs to draw: predicted edges between two children of one parent."""
    nodes = tree.nodes
    pairs: list[tuple[int, int]] = []
    predicted = getattr(tree, 'predicted', None)
    if predicted is not None:
        for a, b in predicted:
            pa, pb = nodes[a].parent, nodes[b].parent
            if pa is not None and pa == pb:
                pairs.append((a, b))
        return pairs
    for node in nodes.values():  # no edge DB: join consecutive children
        kids = list(node.children)
        pairs.extend(zip(kids[:-1], kids[1:], strict=True))
    return pairs


def _draw_map(ax: Any, grid: Any) -> None:
    states = np.asarray(grid.states()) + 1
    rows, cols = states.shape
    ox, oy = (float(v) for v in grid.origin)
    res = float(grid.resolution)
    ax.imshow(
        states,
        cmap=_MAP_CMAP,
        vmin=0,
        vmax=2,
        origin='lower',  # row 0 is the smallest y
        extent=(ox, ox + cols * res, oy, oy + rows * res),
        interpolation='nearest',
    )


def render_run(
    out_png: str | Path,
    grid: Any,
    tree: Any,
    node_poses: Mapping[int, ArrayLike],
    path_xy: ArrayLike | None,
    title: str = '',
) -> Path:
    """Write the final map, the frontier tree and the path to ``out_png``; return its path.

    ``grid`` is a ``core.grid.LocalGrid`` in the map frame, ``node_poses`` the ``(3,)`` (or
    ``(2,)``) pose of each node in that frame [m], ``path_xy`` the ``(K, 2)`` travelled path in
    that frame [m] (or None). Nodes without a pose are left out.
    """
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    xy = {int(k): np.asarray(v, dtype=float).reshape(-1)[:2] for k, v in node_poses.items()}
    rows, cols = grid.shape
    aspect = float(np.clip(cols / max(rows, 1), 0.5, 2.0))  # width / height of the map
    fig = Figure(figsize=(8.0, 8.0 / aspect + 0.8), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    _draw_map(ax, grid)
    if path_xy is not None:
        path = np.asarray(path_xy, dtype=float).reshape(-1, 2)
        if path.shape[0]:
            ax.plot(
                path[:, 0],
                path[:, 1],
                '-',
                color=PATH_COLOUR,
                lw=1.5,
                alpha=0.8,
                label='travelled path',
                zorder=2,
            )
    nodes = tree.nodes
    first = True
    for a, b in _sibling_pairs(tree):
        if a in xy and b in xy:
            ax.plot(
                [xy[a][0], xy[b][0]],
                [xy[a][1], xy[b][1]],
                ':',
                color=SIBLING_EDGE,
                lw=1.8,
                label='sibling edge' if first else None,
                zorder=3,
            )
            first = False
    first = True
    for nid, node in nodes.items():
        p = node.parent
        if p is not None and p in xy and nid in xy:
            ax.plot(
                [xy[p][0], xy[nid][0]],
                [xy[p][1], xy[nid][1]],
                '-',
                color=PARENT_EDGE,
                lw=1.6,
                label='parent-child edge' if first else None,
                zorder=4,
            )
            first = False
    _draw_nodes(ax, tree, xy)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_aspect('equal')
    if title:
        ax.set_title(title)
    ax.legend(loc='upper right', fontsize=7, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(out)
    return out


def _draw_nodes(ax: Any, tree: Any, xy: Mapping[int, np.ndarray]) -> None:
    root = getattr(tree, 'root', None)
    groups: dict[str, list[int]] = {'visited': [], 'inactive': []}
    for nid, node in tree.nodes.items():
        if nid in xy:
            groups['visited' if node.visited else 'inactive'].append(nid)
    for key, colour, label in (
        ('visited', VISITED_NODE, 'visited node'),
        ('inactive', INACTIVE_NODE, 'inactive node'),
    ):
        ids = groups[key]
        if not ids:
            continue
        pts = np.array([xy[i] for i in ids])
        ax.scatter(
            pts[:, 0],
            pts[:, 1],
            s=28,
            c=colour,
            edgecolors='k',
            linewidths=0.4,
            label=label,
            zorder=5,
        )
    if root is not None and root in xy:
        ax.scatter(
            [xy[root][0]],
            [xy[root][1]],
            s=70,
            marker='s',
            facecolors='none',
            edgecolors='k',
            linewidths=1.2,
            label='root',
            zorder=6,
        )
    for nid in (i for ids in groups.values() for i in ids):
        ax.annotate(
            str(nid), xy[nid], xytext=(3, 3), textcoords='offset points', fontsize=7, zorder=7
        )


def render_coverage_curves(
    out_png: str | Path,
    curves: Mapping[str, tuple[Sequence[float] | ArrayLike, Sequence[float] | ArrayLike]],
    title: str = 'coverage against distance travelled',
) -> Path:
    """Write coverage (0..1) against distance travelled [m], a curve per name; return the path."""
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(7, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for name, (distance, coverage) in curves.items():
        d = np.asarray(distance, dtype=float).reshape(-1)
        c = np.asarray(coverage, dtype=float).reshape(-1)
        if d.size != c.size:
            msg = f'curve {name!r}: {d.size} distances but {c.size} coverages'
            raise ValueError(msg)
        ax.step(d, c, where='post', label=name)
    ax.set_xlabel('distance travelled [m]')
    ax.set_ylabel('coverage')
    ax.set_ylim(0.0, 1.02)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    if curves:
        ax.legend(loc='lower right')
    fig.tight_layout()
    fig.savefig(out)
    return out
