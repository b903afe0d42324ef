"""Tests of sim/maps.py: map_server loading, bundled maps, start poses, reachable space."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from frontier_tree_explorer.core.errors import MapFileError, PlanningError
from frontier_tree_explorer.sim.maps import (
    BUNDLED_MAPS,
    IMAGE_FREE,
    IMAGE_OCCUPIED,
    IMAGE_UNKNOWN,
    from_image_state,
    load_map,
    reachable_free,
    robot_space,
    start_poses,
)
from frontier_tree_explorer.tools import make_maps

SHARED_MAPS = Path(__file__).resolve().parents[2] / '..' / 'shared' / 'data' / 'maps'

BENCHMARK_SET = [
    'explore_bench/room',
    'explore_bench/corridor',
    'explore_bench/corner',
    'explore_bench/loop',
    'explore_bench/loop_with_corridor',
    'explore_bench/room_with_corner',
    'aws_small_house/map',
    'nav2/depot',
    'ipa_room_segmentation/Freiburg52_scan',
    'ipa_room_segmentation/lab_a_scan',
    'ipa_room_segmentation/lab_d_scan',
]
SCALE_SET = [
    'ipa_room_segmentation/office_i',
    'ipa_room_segmentation/Freiburg101_scan',
    'nav2/warehouse',
    'bc_exploration/big_retail',
    'stage/hospital',
]

# a 6 x 5 image, first row = top: 0 black (occupied), 254 white (free), 205 grey (unknown)
IMAGE = np.array(
    [
        [0, 0, 0, 0, 0, 0],
        [0, 254, 254, 0, 254, 0],
        [0, 254, 205, 254, 254, 0],
        [0, 254, 254, 254, 128, 0],
        [0, 0, 0, 0, 0, 0],
    ],
    dtype=np.uint8,
)


def write_p5(path: Path, img: np.ndarray, comment: bool = True) -> None:
    rows, cols = img.shape
    head = b'P5\n' + (b'# a comment\n' if comment else b'') + f'{cols} {rows}\n255\n'.encode()
    path.write_bytes(head + img.tobytes())


def write_yaml(path: Path, image: str = 'm.pgm', **overrides: object) -> Path:
    meta = {
        'image': image,
        'resolution': 0.5,
        'origin': '[1.0, -2.0, 0.0]',
        'negate': 0,
        'occupied_thresh': 0.65,
        'free_thresh': 0.196,
    }
    meta.update(overrides)
    lines = [f'{k}: {v}' for k, v in meta.items() if v is not None]
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    write_p5(tmp_path / 'm.pgm', IMAGE)
    return write_yaml(tmp_path / 'm.yaml')


def test_trinary_load_and_row_flip(tiny: Path) -> None:
    gt = load_map(tiny)
    assert gt.shape == (5, 6)
    assert gt.resolution == 0.5
    np.testing.assert_allclose(gt.origin, [1.0, -2.0, 0.0])
    # image row 1 (second from top) is array row 3 (second from bottom)
    expected_state = np.full((5, 6), IMAGE_OCCUPIED, dtype=np.int8)
    expected_state[3, [1, 2, 4]] = IMAGE_FREE
    expected_state[2, [1, 3, 4]] = IMAGE_FREE
    expected_state[2, 2] = IMAGE_UNKNOWN
    expected_state[1, [1, 2, 3]] = IMAGE_FREE
    expected_state[1, 4] = IMAGE_UNKNOWN  # 128: p = 0.498, between the thresholds
    np.testing.assert_array_equal(gt.image_state, expected_state)
    np.testing.assert_array_equal(gt.free, expected_state == IMAGE_FREE)
    np.testing.assert_array_equal(gt.occupied, ~gt.free)  # unknown counts as a wall
    # the wall cell at the top of the image's interior (image row 1, col 3) is at high y
    xy = gt.cell_to_world([[3, 3]])[0]
    np.testing.assert_allclose(xy, [1.0 + 3.5 * 0.5, -2.0 + 3.5 * 0.5])
    assert gt.occupied[3, 3] and gt.free[1, 3]
    np.testing.assert_array_equal(gt.world_to_cell([[2.9, 0.1]]), [[4, 3]])


def test_negate_inverts(tmp_path: Path) -> None:
    write_p5(tmp_path / 'm.pgm', IMAGE)
    gt = load_map(write_yaml(tmp_path / 'm.yaml', negate=1))
    # negated: 0 -> p = 0 free, 254 -> p ~ 1 occupied; the border ring stays a wall
    assert gt.image_state[0, 0] == IMAGE_FREE
    assert gt.image_state[3, 1] == IMAGE_OCCUPIED
    assert not gt.free[0, 0]  # the border ring is always a wall
    # the one black interior pixel (image row 1, col 3) is the only free cell
    assert np.argwhere(gt.free).tolist() == [[3, 3]]


def test_thresholds(tmp_path: Path) -> None:
    write_p5(tmp_path / 'm.pgm', IMAGE)
    gt = load_map(write_yaml(tmp_path / 'm.yaml', occupied_thresh=0.4))
    assert gt.image_state[1, 4] == IMAGE_OCCUPIED  # p = 0.498 > 0.4
    assert gt.image_state[2, 2] == IMAGE_UNKNOWN  # 205: p = 0.196 (not > 0.4, not < 0.196)
    gt = load_map(write_yaml(tmp_path / 'm.yaml', free_thresh=0.6, occupied_thresh=0.9))
    assert gt.image_state[1, 4] == IMAGE_FREE and gt.image_state[2, 2] == IMAGE_FREE


def test_ascii_pgm_and_png_read_like_binary(tmp_path: Path, tiny: Path) -> None:
    rows, cols = IMAGE.shape
    body = '\n'.join(' '.join(str(v) for v in row) for row in IMAGE)
    (tmp_path / 'a.pgm').write_text(f'P2\n# c\n{cols} {rows}\n255\n{body}\n')
    from PIL import Image

    Image.fromarray(IMAGE).save(tmp_path / 'p.png')
    rgb = np.stack([IMAGE] * 3, axis=2)
    Image.fromarray(rgb).save(tmp_path / 'rgb.png')
    ref = load_map(tiny)
    for image in ('a.pgm', 'p.png', 'rgb.png'):
        gt = load_map(write_yaml(tmp_path / f'{image}.yaml', image=image))
        np.testing.assert_array_equal(gt.image_state, ref.image_state)


def test_raw_mode(tmp_path: Path) -> None:
    img = np.array([[0, 0, 0, 0], [0, 0, 100, 0], [0, 255, 50, 0], [0, 0, 0, 0]], np.uint8)
    write_p5(tmp_path / 'm.pgm', img)
    gt = load_map(write_yaml(tmp_path / 'm.yaml', mode='raw'))
    # raw: percent occupancy; 0 free, 100 occupied, 255 unknown, 50 between thresholds
    assert gt.image_state[2, 1] == IMAGE_FREE
    assert gt.image_state[2, 2] == IMAGE_OCCUPIED
    assert gt.image_state[1, 1] == IMAGE_UNKNOWN
    assert gt.image_state[1, 2] == IMAGE_UNKNOWN


@pytest.mark.parametrize(
    ('overrides', 'fragment'),
    [
        ({'image': 'missing.pgm'}, 'missing.pgm'),
        ({'image': None}, "'image'"),
        ({'resolution': None}, "'resolution'"),
        ({'origin': None}, "'origin'"),
        ({'resolution': -0.05}, 'resolution'),
        ({'resolution': 'fine'}, 'resolution'),
        ({'origin': '[0.0, 0.0]'}, 'origin'),
        ({'origin': '[0.0, 0.0, 0.5]'}, 'yaw'),
        ({'negate': 2}, 'negate'),
        ({'occupied_thresh': 1.5}, 'occupied_thresh'),
        ({'free_thresh': 0.7}, 'free_thresh'),
        ({'mode': 'fancy'}, 'mode'),
    ],
)
def test_bad_yaml_raises_map_file_error(
    tmp_path: Path, overrides: dict[str, object], fragment: str
) -> None:
    write_p5(tmp_path / 'm.pgm', IMAGE)
    path = write_yaml(tmp_path / 'bad.yaml', **overrides)
    with pytest.raises(MapFileError) as info:
        load_map(path)
    assert fragment in str(info.value)
    assert 'bad.yaml' in str(info.value) or 'missing.pgm' in str(info.value)


def test_bad_files_raise_map_file_error(tmp_path: Path) -> None:
    with pytest.raises(MapFileError, match='nope.yaml'):
        load_map(tmp_path / 'nope.yaml')
    (tmp_path / 'syntax.yaml').write_text('image: [unclosed\n')
    with pytest.raises(MapFileError, match='bad YAML'):
        load_map(tmp_path / 'syntax.yaml')
    (tmp_path / 'list.yaml').write_text('- 1\n- 2\n')
    with pytest.raises(MapFileError, match='mapping'):
        load_map(tmp_path / 'list.yaml')
    # truncated binary PGM
    (tmp_path / 't.pgm').write_bytes(b'P5\n6 5\n255\n' + bytes(10))
    with pytest.raises(MapFileError, match='truncated'):
        load_map(write_yaml(tmp_path / 't.yaml', image='t.pgm'))
    # garbage image
    (tmp_path / 'g.png').write_bytes(b'not an image at all')
    with pytest.raises(MapFileError, match='g.png'):
        load_map(write_yaml(tmp_path / 'g.yaml', image='g.png'))
    # bad header
    (tmp_path / 'h.pgm').write_bytes(b'P5\n6 x\n255\n' + bytes(30))
    with pytest.raises(MapFileError, match='header'):
        load_map(write_yaml(tmp_path / 'h.yaml', image='h.pgm'))
    with pytest.raises(MapFileError, match='bundled'):
        load_map('no_such_map')


@pytest.mark.parametrize('name', BUNDLED_MAPS)
def test_bundled_maps(name: str) -> None:
    gt = load_map(name)
    assert gt.resolution == 0.05
    # enclosed: the image's free cells never touch the image border
    state = gt.image_state
    assert state is not None
    ring = np.concatenate([state[0], state[-1], state[:, 0], state[:, -1]])
    assert not np.any(ring == IMAGE_FREE)
    # doors are wide enough: the space of a robot inflated for planning (0.27 + 0.08 m) is one
    # connected piece, up to slivers (corners behind furniture)
    from scipy import ndimage

    space = robot_space(gt, 0.35)
    labels, _ = ndimage.label(space, structure=np.ones((3, 3)))
    sizes = np.bincount(labels.ravel())[1:]
    assert sizes.max() >= 0.99 * space.sum()


def test_bundled_sizes() -> None:
    assert load_map('hall').size_m == pytest.approx((40.0, 30.0))
    assert load_map('office').size_m == pytest.approx((30.0, 20.0))
    w, h = load_map('small_room').size_m
    assert 6.0 < w < 7.0 and 5.0 < h < 6.0


def test_make_maps_is_deterministic(tmp_path: Path) -> None:
    written = make_maps.write_maps(tmp_path)
    bundled = make_maps.bundled_dir()
    for path in written:
        assert path.read_bytes() == (bundled / path.name).read_bytes(), path.name
    assert make_maps.main(['--check']) == 0


def two_rooms() -> np.ndarray:
    """A 0.1 m grid: a 4 x 2 m room and, apart from it, a 1 x 1 m room."""
    state = np.full((40, 80), IMAGE_OCCUPIED, dtype=np.int8)
    state[5:25, 5:45] = IMAGE_FREE  # 4 m x 2 m
    state[5:15, 60:70] = IMAGE_FREE  # 1 m x 1 m
    return state


def test_start_poses_spread_in_largest_component() -> None:
    gt = from_image_state(two_rooms(), 0.1)
    poses = start_poses(gt, k=4, robot_radius=0.27)
    assert poses.shape == (4, 3)
    np.testing.assert_array_equal(poses[:, 2], 0.0)
    cells = gt.world_to_cell(poses[:, :2])
    assert np.all(cells[:, 1] < 45)  # all in the big room
    assert np.all(gt.clearance()[cells[:, 0], cells[:, 1]] >= 0.42 - 1e-9)
    # the first is nearest the room's centre (x = 2.5, y = 1.5), the next ones at its ends
    assert np.hypot(poses[0, 0] - 2.5, poses[0, 1] - 1.5) < 0.15
    assert {round(x) for x in poses[1:3, 0]} == {1, 4}
    np.testing.assert_array_equal(poses, start_poses(gt, k=4, robot_radius=0.27))


def test_start_poses_on_hall_are_well_spread() -> None:
    gt = load_map('hall')
    poses = start_poses(gt)
    assert poses.shape == (10, 3)
    d = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
    assert d[~np.eye(10, dtype=bool)].min() > 5.0


def test_start_poses_without_room_raise() -> None:
    state = np.full((10, 10), IMAGE_OCCUPIED, dtype=np.int8)
    state[3:6, 3:6] = IMAGE_FREE
    with pytest.raises(MapFileError):
        start_poses(from_image_state(state, 0.1))


def test_reachable_free_is_the_start_component() -> None:
    state = two_rooms()
    gt = from_image_state(state, 0.1)
    mask = reachable_free(gt, [1.0, 1.0], robot_radius=0.27)
    expected = np.zeros_like(mask)
    expected[5:25, 5:45] = True
    np.testing.assert_array_equal(mask, expected)
    # a niche narrower than the robot still counts: it is seen, not entered
    state[25:28, 20:22] = IMAGE_FREE
    gt = from_image_state(state, 0.1)
    assert reachable_free(gt, [1.0, 1.0]).sum() == expected.sum() + 6
    with pytest.raises(PlanningError):
        reachable_free(gt, [0.1, 0.1])
    with pytest.raises(PlanningError):
        reachable_free(gt, [100.0, 1.0])


def _shared(rel: str) -> Path:
    path = SHARED_MAPS / f'{rel}.yaml'
    if not path.is_file():
        pytest.skip(f'shared map {rel} not available')
    return path


@pytest.mark.parametrize('rel', BENCHMARK_SET)
def test_benchmark_maps_load_with_starts(rel: str) -> None:
    gt = load_map(_shared(rel))
    assert gt.free.sum() > 1000
    poses = start_poses(gt)
    assert poses.shape == (10, 3)
    mask = reachable_free(gt, poses[0, :2])
    assert mask.sum() > 0.3 * gt.free.sum()
    for pose in poses[1:]:
        assert mask[tuple(gt.world_to_cell(pose[:2])[0])]


@pytest.mark.parametrize('rel', SCALE_SET)
def test_scale_maps_load(rel: str) -> None:
    gt = load_map(_shared(rel))
    assert gt.free.sum() > 10000
    assert not gt.free[0].any() and not gt.free[:, -1].any()
