"""Tests of core.grid: ray casting, entropy (eq. 5), rigid transforms, merging, map files."""

import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from frontier_tree_explorer.core.config import GridConfig
from frontier_tree_explorer.core.grid import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    LocalGrid,
    _traverse,
    beam_cells,
    free_side,
    merge_grids,
    visible_unknown,
)

LO = dict(log_odds_free=-1.0, log_odds_occupied=2.0, log_odds_min=-5.0, log_odds_max=5.0)


def small_grid(rows=5, cols=15):
    """0.1 m cells; the point (0, 0) is the centre of cell [2, 2]."""
    return LocalGrid(np.zeros((rows, cols), np.float32), 0.1, np.array([-0.25, -0.25]))


# ----------------------------------------------------------------------------- cell states


def states_from_probability(grid, free_probability, occupied_probability):
    """The thresholds on ``occupancy_probability`` itself (what ``states`` must equal)."""
    p = grid.occupancy_probability()
    out = np.full(grid.shape, UNKNOWN, dtype=np.int8)
    out[p < free_probability] = FREE
    out[p > occupied_probability] = OCCUPIED
    return out


@pytest.mark.parametrize('dtype', [np.float32, np.float64, np.float16])
@pytest.mark.parametrize('thresholds', [(0.42, 0.65), (0.35, 0.65), (0.1, 0.9), (0.49, 0.51)])
def test_states_equal_the_probability_thresholds_next_to_the_cuts(dtype, thresholds):
    fp, op = thresholds
    values = [np.random.default_rng(0).uniform(-5.0, 5.0, 20000).astype(dtype)]
    for p in thresholds:  # every representable value within 200 steps of each logit
        centre = np.array([math.log(p / (1.0 - p))], dtype=dtype)
        up, down = centre.copy(), centre.copy()
        for _ in range(200):
            up, down = np.nextafter(up, dtype(np.inf)), np.nextafter(down, dtype(-np.inf))
            values += [up, down]
    special_values = np.array([np.nan, np.inf, -np.inf, 0.0, -4.0, 4.0], dtype=dtype)
    grid = LocalGrid(np.concatenate([*values, special_values]).reshape(1, -1), 0.05, np.zeros(2))
    np.testing.assert_array_equal(grid.states(fp, op), states_from_probability(grid, fp, op))
    assert grid.states(fp, op)[0, -6] == UNKNOWN  # nan


def test_states_hand_computed():
    grid = LocalGrid(np.array([[-1.0, -0.2, 0.0, 0.5, 1.0]], np.float32), 0.1, np.zeros(2))
    # P(O) = 0.27, 0.45, 0.5, 0.62, 0.73 against 0.42 / 0.65
    np.testing.assert_array_equal(
        grid.states(0.42, 0.65), [[FREE, UNKNOWN, UNKNOWN, UNKNOWN, OCCUPIED]]
    )


# ----------------------------------------------------------------------------- ray casting


def test_single_beam_hand_computed():
    g = small_grid()
    g.insert_scan([0.0, 0.0], [[1.0, 0.0]], None, **LO)
    expected = np.zeros((5, 15))
    expected[2, 2:12] = -1.0  # cells x = 0.0 .. 0.9 m: free, once each
    expected[2, 12] = 2.0  # the end cell x = 1.0 m: occupied
    np.testing.assert_array_equal(g.log_odds, expected)
    assert g.log_odds.dtype == np.float32


def test_beam_along_cell_boundary_and_backwards():
    g = LocalGrid(np.zeros((4, 12), np.float32), 0.1, np.array([-0.6, -0.2]))
    g.insert_scan([0.0, 0.0], [[-0.45, 0.0]], None, **LO)  # y = 0 is a row boundary
    expected = np.zeros((4, 12))
    expected[2, 2:6] = -1.0  # floor convention: y = 0 belongs to row 2, x in [-0.4, 0.0)
    expected[2, 6] = -1.0  # start cell x in [0.0, 0.1)
    expected[2, 1] = 2.0  # x = -0.45 in [-0.5, -0.4)
    np.testing.assert_array_equal(g.log_odds, expected)


def test_free_endpoint_clears_to_its_end_and_clamps():
    g = small_grid()
    g.insert_scan([0.0, 0.0], np.empty((0, 2)), [[1.0, 0.0]], **LO)
    expected = np.zeros((5, 15))
    expected[2, 2:13] = -1.0  # including the end cell
    np.testing.assert_array_equal(g.log_odds, expected)
    for _ in range(10):
        g.insert_scan([0.0, 0.0], [[1.0, 0.0]], None, **LO)
    assert g.log_odds[2, 2] == -5.0 and g.log_odds[2, 12] == 5.0


def test_once_per_beam_and_per_beam_accumulation():
    g = small_grid()
    # two beams to the same cell: the shared cells get two free updates, the end two hits
    g.insert_scan([0.0, 0.0], [[0.5, 0.0], [0.52, 0.01]], None, **LO)
    assert g.log_odds[2, 2] == -2.0
    assert g.log_odds[2, 7] == 4.0
    # a diagonal beam touches each cell once (never twice), whatever the slope
    g = LocalGrid(np.zeros((30, 30), np.float32), 0.1, np.array([-1.5, -1.5]))
    g.insert_scan([0.0, 0.0], [[1.0, 0.7]], None, **LO)
    assert set(np.unique(g.log_odds)) <= {0.0, -1.0, 2.0}


def test_points_outside_are_clipped_but_clear_their_beam():
    g = small_grid()
    g.insert_scan([0.0, 0.0], [[5.0, 0.0]], None, **LO)
    expected = np.zeros((5, 15))
    expected[2, 2:] = -1.0  # free up to the grid edge, nothing occupied
    np.testing.assert_array_equal(g.log_odds, expected)
    g = small_grid()
    g.insert_scan([-3.0, 0.0], [[0.0, 0.0]], None, **LO)  # origin outside the grid
    expected = np.zeros((5, 15))
    expected[2, :2] = -1.0
    expected[2, 2] = 2.0
    np.testing.assert_array_equal(g.log_odds, expected)
    g = small_grid()
    g.insert_scan([0.0, 0.0], [[np.nan, 1.0], [0.0, 5.0]], None, **LO)  # NaN ignored
    assert np.count_nonzero(g.log_odds) == 3  # rows 2, 3, 4 of column 2: free
    g = small_grid()
    g.insert_scan([0.0, 3.0], [[1.0, 3.0]], None, **LO)  # beam misses the grid
    assert not g.log_odds.any()


def reference_cells(s, e, rows, cols):
    """All cells that a dense sampling of the segment (1e-4 cells apart) lands in."""
    n = int(np.ceil(np.hypot(*(e - s)) * 1e4)) + 1
    t = np.linspace(0.0, 1.0, n)
    u = s[0] + t * (e[0] - s[0])
    v = s[1] + t * (e[1] - s[1])
    c = np.clip(np.floor(u).astype(int), 0, cols - 1)
    r = np.clip(np.floor(v).astype(int), 0, rows - 1)
    return set((r * cols + c).tolist())


@settings(max_examples=60, deadline=None)
@given(st.lists(
    st.tuples(*[st.floats(0.0, 12.0, allow_nan=False)] * 2, *[st.floats(0.0, 9.0)] * 2),
    min_size=1, max_size=4,
))
def test_traverse_is_exact(segments):
    rows, cols = 9, 12
    seg = np.array(segments)
    su, eu, sv, ev = seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3]
    cells = _traverse(su, sv, eu, ev, rows, cols)
    counts = np.bincount(cells, minlength=rows * cols)
    want = np.zeros(rows * cols, int)
    for i in range(len(seg)):
        ref = reference_cells(np.array([su[i], sv[i]]), np.array([eu[i], ev[i]]), rows, cols)
        mine = set(_traverse(su[i:i + 1], sv[i:i + 1], eu[i:i + 1], ev[i:i + 1], rows,
                             cols).tolist())
        assert ref <= mine  # every cell the segment visits
        # and nothing else than cells the segment touches (at most a corner point extra)
        for cell in mine - ref:
            r, c = divmod(cell, cols)
            d = _segment_box_distance(su[i], sv[i], eu[i], ev[i], c, r)
            assert d < 1e-6
        want[list(mine)] += 1
    np.testing.assert_array_equal(counts, want)  # each cell once per segment


def _segment_box_distance(u0, v0, u1, v1, c, r):
    t = np.linspace(0.0, 1.0, 20001)
    u = u0 + t * (u1 - u0)
    v = v0 + t * (v1 - v0)
    du = np.maximum(np.maximum(c - u, u - (c + 1)), 0.0)
    dv = np.maximum(np.maximum(r - v, v - (r + 1)), 0.0)
    return float(np.min(np.hypot(du, dv)) - np.hypot(u1 - u0, v1 - v0) / 20000)


def test_from_scan_uses_config_and_centres_the_robot():
    cfg = GridConfig(resolution=0.1)
    g = LocalGrid.from_scan(np.array([[1.0, 0.0]]), np.array([[0.0, -2.0]]), cfg, 3.0)
    assert g.shape == (60, 60) and g.resolution == 0.1
    np.testing.assert_allclose(g.origin, [-3.0, -3.0])
    r0, c0 = g.world_to_cell([[0.0, 0.0]])[0]
    rh, ch = g.world_to_cell([[1.0, 0.0]])[0]
    assert g.log_odds[rh, ch] == pytest.approx(cfg.log_odds_occupied)
    assert g.log_odds[r0, c0] == pytest.approx(2 * cfg.log_odds_free)  # two beams start here
    re, ce = g.world_to_cell([[0.0, -2.0]])[0]
    assert g.log_odds[re, ce] == pytest.approx(cfg.log_odds_free)
    states = g.states(cfg.free_probability, cfg.occupied_probability)
    assert states[rh, ch] == OCCUPIED and states[r0, c0] == FREE and states[0, 0] == UNKNOWN


# ----------------------------------------------------------------------------- entropy (eq. 5)


def test_entropy_unknown_is_ln2_and_window_counts_off_grid_as_unknown():
    g = LocalGrid.empty(1.0, 0.1)
    np.testing.assert_allclose(g.entropy(), math.log(2.0))
    assert g.window_entropy((5, 5), 7) == pytest.approx(49 * math.log(2.0))
    assert g.window_entropy((0, 0), 7) == pytest.approx(49 * math.log(2.0))
    g.log_odds[:] = -4.0
    p = 1.0 / (1.0 + math.exp(4.0))
    h = -p * math.log(p) - (1 - p) * math.log(1 - p)
    np.testing.assert_allclose(g.entropy(), h, rtol=1e-6)
    assert g.window_entropy((5, 5), 3) == pytest.approx(9 * h, rel=1e-6)
    # at the corner (0, 0) a 3 x 3 window has 4 cells on the grid, 5 off it
    assert g.window_entropy((0, 0), 3) == pytest.approx(4 * h + 5 * math.log(2.0), rel=1e-6)
    assert g.window_entropy((-10, -10), 3) == pytest.approx(9 * math.log(2.0))
    with pytest.raises(ValueError, match='window'):
        g.window_entropy((0, 0), 0)


def test_entropy_saturated_cells_are_zero_not_nan():
    g = LocalGrid(np.array([[100.0, -100.0, 0.0]], np.float32), 0.1, np.zeros(2))
    h = g.entropy()
    assert np.all(np.isfinite(h))
    np.testing.assert_allclose(h, [[0.0, 0.0, math.log(2.0)]], atol=1e-12)


# ----------------------------------------------------------------------------- transforms


def random_grid(rng, rows=20, cols=24, res=0.1, origin=(-1.0, -1.2)):
    lo = rng.choice([-4.0, 0.0, 4.0], size=(rows, cols)).astype(np.float32)
    return LocalGrid(lo, res, np.array(origin))


def test_translation_by_whole_cells_equals_roll():
    g = random_grid(np.random.default_rng(1))
    k_col, k_row = 3, -2
    out = g.transformed([k_col * 0.1, k_row * 0.1, 0.0], like=g)
    rolled = np.roll(np.roll(g.log_odds, k_col, axis=1), k_row, axis=0)
    np.testing.assert_array_equal(out.log_odds[:-2, 3:], rolled[:-2, 3:])  # interior
    assert not out.log_odds[:, :3].any() and not out.log_odds[-2:, :].any()  # moved in: unknown
    # without like: the bounding box of the moved grid, which is the grid itself, moved
    free = g.transformed([k_col * 0.1, k_row * 0.1, 0.0])
    assert free.shape == g.shape
    np.testing.assert_allclose(free.origin, g.origin + [0.3, -0.2], atol=1e-12)
    np.testing.assert_array_equal(free.log_odds, g.log_odds)


def test_rotation_by_90_degrees_moves_a_cell_where_expected():
    g = LocalGrid.empty(1.0, 0.1)
    cell = g.world_to_cell([[0.55, 0.25]])[0]
    g.log_odds[cell[0], cell[1]] = 4.0
    pose = [0.5, -0.3, math.pi / 2]
    out = g.transformed(pose)
    # (x, y) -> (-y, x) + t
    target = out.world_to_cell([[-0.25 + 0.5, 0.55 - 0.3]])[0]
    assert out.log_odds[target[0], target[1]] == 4.0
    assert np.count_nonzero(out.log_odds) == 1
    np.testing.assert_allclose(out.origin, [-0.5, -1.3], atol=1e-12)
    assert out.shape == (20, 20)
    # back again: identity
    back = out.transformed([0.3, 0.5, -math.pi / 2], like=g)  # inverse of pose
    np.testing.assert_array_equal(back.log_odds, g.log_odds)


def test_transformed_like_changes_resolution_and_order1():
    g = LocalGrid(np.full((10, 10), -4.0, np.float32), 0.1, np.zeros(2))
    like = LocalGrid(np.zeros((4, 4), np.float32), 0.2, np.array([0.2, 0.2]))
    out = g.transformed(np.zeros(3), like=like)
    np.testing.assert_array_equal(out.log_odds[:, :], -4.0)
    assert out.resolution == 0.2
    lin = g.transformed(np.zeros(3), like=LocalGrid.empty(1.0, 0.1), order=1)
    assert lin.log_odds.min() == pytest.approx(-4.0) and lin.log_odds.max() == 0.0


def test_merge_of_two_half_maps_equals_the_union():
    g = random_grid(np.random.default_rng(2))
    left = LocalGrid(g.log_odds.copy(), g.resolution, g.origin.copy())
    left.log_odds[:, 12:] = 0.0
    right = LocalGrid(g.log_odds[:, 12:].copy(), g.resolution, np.array([0.0, 0.0]))
    # right lives in its own frame: its cell [0, 0] corner is that frame's origin
    right_pose = [g.origin[0] + 1.2, g.origin[1], 0.0]
    merged = merge_grids([left, right], [np.zeros(3), right_pose])
    assert merged.shape == g.shape
    np.testing.assert_allclose(merged.origin, g.origin, atol=1e-12)
    np.testing.assert_array_equal(merged.log_odds, g.log_odds)


def test_merge_rule_sums_and_clamps():
    a = LocalGrid(np.array([[4.0, 0.0, -1.0, 4.0]], np.float32), 0.1, np.zeros(2))
    b = LocalGrid(np.array([[0.0, -4.0, -1.0, 4.0]], np.float32), 0.1, np.zeros(2))
    m = merge_grids([a, b], [np.zeros(3), np.zeros(3)], log_odds_min=-5.0, log_odds_max=5.0)
    np.testing.assert_array_equal(m.log_odds, [[4.0, -4.0, -2.0, 5.0]])
    assert m.states()[0, 0] == OCCUPIED  # occupied in one, unknown in the other: occupied
    shifted = merge_grids([a, b], [np.zeros(3), [0.2, 0.0, 0.0]])
    assert shifted.shape == (1, 6)
    np.testing.assert_array_equal(shifted.log_odds, [[4.0, 0.0, -1.0, 0.0, -1.0, 4.0]])
    with pytest.raises(ValueError):
        merge_grids([a], [])


def test_crop_to_known():
    g = LocalGrid.empty(1.0, 0.1)
    g.log_odds[5, 7] = 1.0
    g.log_odds[8, 9] = -1.0
    c = g.crop_to_known(pad_cells=1)
    assert c.shape == (6, 5)
    np.testing.assert_allclose(c.origin, g.origin + [0.6, 0.4])
    np.testing.assert_allclose(c.cell_to_world([[1, 1]]), g.cell_to_world([[5, 7]]), atol=1e-12)
    assert c.log_odds[1, 1] == 1.0 and c.log_odds[4, 3] == -1.0
    corner = g.crop_to_known(pad_cells=50)
    assert corner.shape == g.shape
    assert LocalGrid.empty(0.5, 0.1).crop_to_known().shape == (10, 10)


# ----------------------------------------------------------------------------- map_server


def read_pgm(path):
    data = path.read_bytes()
    parts = data.split(maxsplit=4)
    assert parts[0] == b'P5'
    cols, rows, maxval = int(parts[1]), int(parts[2]), int(parts[3])
    assert maxval == 255
    pixels = np.frombuffer(parts[4], dtype=np.uint8)
    assert pixels.size == rows * cols
    return pixels.reshape(rows, cols)


def test_occupancy_values():
    g = LocalGrid(np.array([[0.0, -4.0], [4.0, 1.0]], np.float32), 0.1, np.zeros(2))
    v = g.to_occupancy_values()
    assert v.dtype == np.int8
    np.testing.assert_array_equal(v, [[-1, 2], [98, 73]])


def test_save_map_server_round_trip(tmp_path):
    lo = np.zeros((3, 4), np.float32)
    lo[0, 0] = -4.0  # bottom-left: free
    lo[2, 3] = 4.0  # top-right: occupied
    lo[1, 1] = 0.3  # P(O) = 0.574: between the thresholds, unknown
    g = LocalGrid(lo, 0.05, np.array([-1.5, 2.25]))
    yaml_path, pgm_path = g.save_map_server(tmp_path / 'map')
    assert yaml_path == tmp_path / 'map.yaml' and pgm_path == tmp_path / 'map.pgm'
    meta = yaml.safe_load(yaml_path.read_text())
    assert meta['image'] == 'map.pgm' and meta['mode'] == 'trinary' and meta['negate'] == 0
    assert meta['resolution'] == 0.05
    assert meta['origin'] == [-1.5, 2.25, 0.0]
    img = read_pgm(pgm_path)
    assert img.shape == (3, 4)
    assert img[2, 0] == 254  # image row 0 is the top: grid row 0 is image row 2
    assert img[0, 3] == 0
    assert img[1, 1] == 205 and img[0, 0] == 205
    # reading it back as map_server does gives the states we wrote
    occ = (255.0 - img[::-1]) / 255.0
    states = np.full(img.shape, UNKNOWN)
    states[occ > meta['occupied_thresh']] = OCCUPIED
    states[occ < meta['free_thresh']] = FREE
    np.testing.assert_array_equal(states, g.states(0.25, 0.65))


def test_free_side_points_from_a_wall_to_where_it_was_seen_from() -> None:
    states = np.full((12, 9), UNKNOWN, dtype=np.int8)
    states[:4] = FREE  # rows 0-3 (y below the wall) seen free
    states[4] = OCCUPIED  # a wall seen from below only
    states[8] = FREE  # a thin wall (row 9) seen from both sides
    states[9] = OCCUPIED
    states[10] = FREE
    sides = free_side(states, [[4, 4], [9, 4]])
    assert sides[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert sides[0, 1] < -0.5  # towards smaller rows, i.e. -y
    assert sides[1] == pytest.approx([0.0, 0.0])  # two-sided: no preferred face


def test_a_wall_seen_at_a_grazing_angle_stays_occupied() -> None:
    """Beams hitting a wall further on cross its nearer cells: the hits still win there."""
    grid = LocalGrid.empty(8.0, 0.05)
    xs = np.arange(1.0, 7.0, 0.01)
    wall = np.column_stack([xs, np.full_like(xs, 0.62)])  # inside a row of cells, seen from (0, 0)
    grid.insert_scan(np.zeros(2), wall, None, hit_depth=0.025, **LO)
    cells = np.unique(grid.world_to_cell(wall), axis=0)
    assert (grid.log_odds[cells[:, 0], cells[:, 1]] > 0).all()


@pytest.mark.parametrize('pose', [[0.0, 0.0, 0.0], [1.25, -0.5, 0.0], [0.37, 2.11, 0.7]])
def test_merge_places_each_grid_on_its_part_as_on_the_whole_lattice(pose: list[float]) -> None:
    """Resampling a grid onto the window it covers (or copying it when on the lattice) gives
    the same cells as resampling it onto the whole output."""
    rng = np.random.default_rng(5)
    big = LocalGrid(rng.normal(size=(120, 100)).astype(np.float32), 0.05, np.array([-3.0, -2.0]))
    small = LocalGrid(rng.normal(size=(40, 30)).astype(np.float32), 0.05, np.array([-1.0, -1.0]))
    poses = [np.zeros(3), np.array(pose)]
    merged = merge_grids([big, small], poses, log_odds_min=-100.0, log_odds_max=100.0)
    pairs = zip([big, small], poses, strict=True)
    whole = sum(g.transformed(p, like=merged).log_odds for g, p in pairs)
    np.testing.assert_allclose(merged.log_odds, whole, atol=1e-5)


# ----------------------------------------------------------------------------- what a scan sees


def test_visible_unknown_counts_the_unknown_cells_a_scan_reaches_before_a_wall():
    beams = beam_cells(0.1, 2.0, 720)  # a 20-cell range
    # all unknown, off the grid too: about the disc of the range, each cell once
    assert visible_unknown(np.full((5, 5), UNKNOWN, np.int8), (2, 2), beams) == pytest.approx(
        math.pi * 20**2, rel=0.1)
    # a closed room of free cells: nothing to see; one unknown cell in it: that one
    room = np.full((60, 60), OCCUPIED, np.int8)
    room[20:40, 20:40] = FREE
    assert visible_unknown(room, (30, 30), beams) == 0
    room[25, 33] = UNKNOWN
    assert visible_unknown(room, (30, 30), beams) == 1
    # unknown space behind the wall is not seen, through a door it is
    room[:, :19] = UNKNOWN
    assert visible_unknown(room, (30, 30), beams) == 1
    room[28:32, 19] = FREE
    behind = visible_unknown(room, (30, 30), beams)
    assert 10 < behind < 19 * 60  # a fan of cells through the door, not the whole region
    assert visible_unknown(room, (30, 25), beams) > behind  # nearer the door: a wider fan
