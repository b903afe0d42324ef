"""Tests of the run picture and the coverage curves: PNGs whose pixels show the content."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from frontier_tree_explorer.core.grid import LocalGrid
from frontier_tree_explorer.core.tree import FrontierTree
from frontier_tree_explorer.tools import plots


def _grid() -> LocalGrid:
    # 10 m x 6 m at 0.1 m: x < 5 m free, a wall at x in [5.0, 5.3), the rest unknown
    log_odds = np.zeros((60, 100), dtype=np.float32)
    log_odds[:, :50] = -3.0
    log_odds[:, 50:53] = 3.0
    return LocalGrid(log_odds, 0.1, np.array([0.0, 0.0]))


def _tree(visit_all: bool = False) -> tuple[FrontierTree, dict[int, np.ndarray]]:
    tree = FrontierTree()
    root = tree.add_root()
    kids = [tree.add_child(root, [1.0, dy, 0.0], 1.2) for dy in (-1.5, 0.0, 1.5)]
    tree.add_predicted_edge(kids[0], kids[1], 1.5, [0.0, 1.5, 0.0])
    tree.add_predicted_edge(kids[1], kids[2], 1.5, [0.0, 1.5, 0.0])
    grandchild = tree.add_child(kids[1], [1.0, 0.0, 0.0], 1.0)
    tree.mark_visited(root, None)
    tree.mark_visited(kids[1], None)
    if visit_all:
        for n in (kids[0], kids[2], grandchild):
            tree.mark_visited(n, None)
    poses = {
        root: np.array([1.0, 3.0, 0.0]),
        kids[0]: np.array([2.0, 1.5, 0.0]),
        kids[1]: np.array([2.0, 3.0, 0.0]),
        kids[2]: np.array([2.0, 4.5, 0.0]),
        grandchild: np.array([3.5, 3.0, 0.0]),
    }
    return tree, poses


def _colour_mask(
    img: np.ndarray, rgb: tuple[float, float, float], tol: float = 0.06
) -> np.ndarray:
    return np.all(np.abs(img[..., :3] - np.asarray(rgb)) < tol, axis=-1)


def _dominant(img: np.ndarray, channel: int, margin: float = 0.25) -> np.ndarray:
    """Pixels where one channel exceeds both others by ``margin`` (antialiased lines count)."""
    rgb = img[..., :3]
    others = [c for c in range(3) if c != channel]
    return (rgb[..., channel] - rgb[..., others[0]] > margin) & (
        rgb[..., channel] - rgb[..., others[1]] > margin
    )


def _unknown_grid() -> LocalGrid:
    return LocalGrid(np.zeros((60, 100), dtype=np.float32), 0.1, np.array([0.0, 0.0]))


def test_render_run_shows_map_tree_and_path(tmp_path: Path) -> None:
    tree, poses = _tree()
    path = np.array([[1.0, 3.0], [2.0, 3.0], [2.0, 1.5]])
    out = plots.render_run(tmp_path / 'sub' / 'run.png', _grid(), tree, poses, path, title='t')
    assert out.is_file() and out.stat().st_size > 1000
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    img = imread(out)
    blank = imread(plots.render_run(tmp_path / 'blank.png', _unknown_grid(), tree, poses, path))
    assert img.shape == blank.shape
    white = _colour_mask(img, (1.0, 1.0, 1.0))
    black = _colour_mask(img, (0.0, 0.0, 0.0))
    grey = _colour_mask(img, (0.62, 0.62, 0.62), tol=0.02)
    # the free half of the map is white where the all-unknown map is grey
    new_white = white & _colour_mask(blank, (0.62, 0.62, 0.62), tol=0.02)
    assert new_white.sum() > 10_000
    assert black.sum() > _colour_mask(blank, (0.0, 0.0, 0.0)).sum() + 1000  # the wall
    assert grey.sum() > 10_000
    # free space (x < 5 m) lies left of the unknown part (x > 5.3 m) in the picture
    assert np.nonzero(new_white)[1].mean() < np.nonzero(grey)[1].mean()
    assert _dominant(img, 0).sum() > 50  # parent-child edges red (and orange nodes)
    assert _dominant(img, 1, 0.15).sum() > 20  # sibling edges green (dotted)
    assert _dominant(img, 2).sum() > 20  # inactive nodes blue
    orange = (1.0, 140 / 255, 0.0)  # 'darkorange': visited nodes
    assert _colour_mask(img, orange, 0.1).sum() > 10


def test_all_visited_has_no_blue_node(tmp_path: Path) -> None:
    tree, poses = _tree(visit_all=True)
    img = imread(plots.render_run(tmp_path / 'run.png', _grid(), tree, poses, None))
    assert _dominant(img, 2).sum() == 0
    assert _colour_mask(img, (1.0, 140 / 255, 0.0), 0.1).sum() > 10


def test_duck_typed_tree_without_edge_db(tmp_path: Path) -> None:
    class N:
        def __init__(self, parent: int | None, children: list[int], visited: bool) -> None:
            self.parent, self.children, self.visited = parent, children, visited

    class T:
        nodes = {0: N(None, [1, 2], True), 1: N(0, [], False), 2: N(0, [], False)}

    poses = {0: [1.0, 3.0], 1: [3.0, 2.0], 2: [3.0, 4.0]}
    assert plots._sibling_pairs(T()) == [(1, 2)]
    img = imread(plots.render_run(tmp_path / 'run.png', _grid(), T(), poses, np.zeros((0, 2))))
    assert _dominant(img, 1, 0.15).sum() > 20


def test_sibling_pairs_come_from_predicted_edges_between_children() -> None:
    tree, _ = _tree()
    assert sorted(plots._sibling_pairs(tree)) == [(1, 2), (2, 3)]


def test_coverage_curves(tmp_path: Path) -> None:
    curves = {
        'bfs': ([0.0, 10.0, 20.0], [0.1, 0.6, 0.99]),
        'dfs': (np.array([0.0, 15.0, 30.0]), np.array([0.1, 0.5, 0.99])),
    }
    out = plots.render_coverage_curves(tmp_path / 'cov.png', curves)
    img = imread(out)
    assert img.shape[0] > 100 and img.shape[1] > 100
    blue = _colour_mask(img, (31 / 255, 119 / 255, 180 / 255), 0.08)  # tab:blue, first curve
    orange = _colour_mask(img, (1.0, 127 / 255, 14 / 255), 0.08)  # tab:orange, second
    assert blue.sum() > 50 and orange.sum() > 50


def test_coverage_curves_refuse_mismatched_lengths(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='bfs'):
        plots.render_coverage_curves(tmp_path / 'c.png', {'bfs': ([0.0, 1.0], [0.5])})
