"""Ground-truth maps: map_server YAML + image loading, start poses, reachable free space.

A ``GroundTruthMap`` is what the simulator drives and scans in. Following the benchmark's rule
(``shared/data/maps/BENCHMARK.md``), every cell the image does not call free (occupied *and*
unknown) is a wall, and so is the one-cell ring at the image border, so that every map is closed
(Stage bitmaps leave the outside of a building free). Row 0 of the arrays is the *bottom* row of
the image (map_server's convention: the image's first row is the top, at high y).

``load_map`` reads ``NAME.yaml`` + its image (P5/P2 PGM parsed here with numpy, other formats
through Pillow) with map_server's ``negate``, ``occupied_thresh``, ``free_thresh`` and ``mode``
(``trinary`` default, ``scale``, ``raw``); a bare name such as ``hall`` resolves to the package's
bundled ``frontier_tree_explorer/maps/hall.yaml``.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from frontier_tree_explorer.core.errors import MapFileError, PlanningError

BUNDLED_MAPS = ('hall', 'office', 'small_room')
MODES = ('trinary', 'scale', 'raw')
START_CLEARANCE_MARGIN = 0.15  # start poses keep radius + this from walls [m]

# image states before the "unknown is a wall" rule
IMAGE_UNKNOWN = -1
IMAGE_FREE = 0
IMAGE_OCCUPIED = 1


@dataclasses.dataclass
class GroundTruthMap:
    """A ground-truth grid in the world frame: ``occupied`` and ``free`` are ``(rows, cols)`` bool.

    ``occupied == ~free`` everywhere (unknown image cells and the border ring are walls);
    ``image_state`` keeps what the image said (``IMAGE_FREE`` / ``IMAGE_OCCUPIED`` /
    ``IMAGE_UNKNOWN``), with row 0 at the bottom like the other arrays.
    """

    occupied: NDArray[np.bool_]
    free: NDArray[np.bool_]
    resolution: float  # cell side [m]
    origin: NDArray[np.float64]  # (3,) map_server origin: corner of cell [0, 0] [m], yaw 0
    image_state: NDArray[np.int8] | None = None
    name: str = ''
    _clearance: NDArray[np.float64] | None = dataclasses.field(default=None, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.occupied.shape  # type: ignore[return-value]

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent ``(width along x, height along y)`` [m]."""
        rows, cols = self.shape
        return cols * self.resolution, rows * self.resolution

    def clearance(self) -> NDArray[np.float64]:
        """Return the ``(rows, cols)`` distance [m] from each cell centre to the nearest wall's.

        Zero on walls; computed once (scipy's Euclidean distance transform) and cached.
        """
        if self._clearance is None:
            self._clearance = ndimage.distance_transform_edt(~self.occupied) * self.resolution
        return self._clearance

    def world_to_cell(self, points: ArrayLike) -> NDArray[np.int64]:
        """Return the ``(N, 2)`` ``[row, col]`` cells of ``(N, 2)`` world points [m], maybe off."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        col = np.floor((pts[:, 0] - self.origin[0]) / self.resolution)
        row = np.floor((pts[:, 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], axis=1).astype(np.int64)

    def cell_to_world(self, cells: ArrayLike) -> NDArray[np.float64]:
        """Return the ``(N, 2)`` world centres [m] of ``(N, 2)`` ``[row, col]`` cells."""
        rc = np.asarray(cells, dtype=float).reshape(-1, 2)
        x = self.origin[0] + (rc[:, 1] + 0.5) * self.resolution
        y = self.origin[1] + (rc[:, 0] + 0.5) * self.resolution
        return np.stack([x, y], axis=1)

    def inside(self, cells: ArrayLike) -> NDArray[np.bool_]:
        """Return which of the ``(N, 2)`` cells lie on the grid."""
        rc = np.asarray(cells).reshape(-1, 2)
        rows, cols = self.shape
        return (rc[:, 0] >= 0) & (rc[:, 0] < rows) & (rc[:, 1] >= 0) & (rc[:, 1] < cols)


def from_image_state(
    image_state: ArrayLike, resolution: float, origin: ArrayLike = (0.0, 0.0, 0.0), name: str = ''
) -> GroundTruthMap:
    """Build a map from ``(rows, cols)`` image states (row 0 = bottom); unknown, border: walls."""
    state = np.asarray(image_state, dtype=np.int8)
    if state.ndim != 2 or min(state.shape) < 3:
        msg = f'map {name or "<array>"}: need a 2D grid of at least 3 x 3 cells, got {state.shape}'
        raise MapFileError(msg)
    free = state == IMAGE_FREE
    free[0, :] = free[-1, :] = False
    free[:, 0] = free[:, -1] = False
    org = np.asarray(origin, dtype=float).reshape(3)
    return GroundTruthMap(~free, free, float(resolution), org, state.copy(), name)


# ----------------------------------------------------------------------------------------------
# loading


def resolve_map_path(path_or_name: str | Path) -> Path:
    """Return the YAML path of a file path or of a bundled map's name (``hall``, ...)."""
    text = str(path_or_name)
    path = Path(text)
    if path.suffix == '' and path.name == text and not path.exists():
        if text not in BUNDLED_MAPS:
            names = ', '.join(BUNDLED_MAPS)
            msg = f'{text!r} is neither a map YAML file nor a bundled map ({names})'
            raise MapFileError(msg)
        resource = importlib.resources.files('frontier_tree_explorer') / 'maps' / f'{text}.yaml'
        return Path(str(resource))
    return path


def load_map(path_or_name: str | Path) -> GroundTruthMap:
    """Load a map_server map (YAML + PGM/PNG) or a bundled map by name; raise ``MapFileError``."""
    path = resolve_map_path(path_or_name)
    try:
        text = path.read_text()
    except OSError as exc:
        msg = f'map file {path}: cannot read: {exc}'
        raise MapFileError(msg) from exc
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        msg = f'map file {path}: bad YAML: {exc}'
        raise MapFileError(msg) from exc
    if not isinstance(meta, dict):
        msg = f'map file {path}: YAML must hold a mapping, got {type(meta).__name__}'
        raise MapFileError(msg)
    params = _map_parameters(path, meta)
    image_path = Path(params['image'])
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    pixels, maxval = read_image(image_path)
    state = classify_pixels(pixels, maxval, **{k: params[k] for k in _CLASSIFY_KEYS})
    # map_server: the image's first row is the top of the map (high y): flip to row 0 = bottom
    state = np.ascontiguousarray(state[::-1])
    if min(state.shape) < 3:
        msg = f'map file {path}: image {image_path} is too small ({state.shape})'
        raise MapFileError(msg)
    return from_image_state(state, params['resolution'], params['origin'], path.stem)


_CLASSIFY_KEYS = ('negate', 'occupied_thresh', 'free_thresh', 'mode')


def _map_parameters(path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Check the YAML's keys and values; return them with defaults filled in."""

    def bad(key: str, rule: str) -> MapFileError:
        return MapFileError(f'map file {path}: {key!r} = {meta.get(key)!r} is invalid: {rule}')

    for key in ('image', 'resolution', 'origin'):
        if key not in meta:
            msg = f'map file {path}: missing required key {key!r}'
            raise MapFileError(msg)
    out: dict[str, Any] = {}
    if not isinstance(meta['image'], str) or not meta['image']:
        raise bad('image', 'must be a file name')
    out['image'] = meta['image']
    res = meta['resolution']
    if not _is_number(res) or not (math.isfinite(res) and res > 0):
        raise bad('resolution', 'must be a finite number > 0 [m]')
    out['resolution'] = float(res)
    org = meta['origin']
    if not (isinstance(org, list | tuple) and len(org) == 3 and all(map(_is_number, org))):
        raise bad('origin', 'must be [x, y, yaw]')
    if not all(math.isfinite(v) for v in org):
        raise bad('origin', 'must be finite')
    if abs(float(org[2])) > 1e-9:
        raise bad('origin', 'a rotated map (yaw != 0) is not supported')
    out['origin'] = [float(v) for v in org]
    negate = meta.get('negate', 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise bad('negate', 'must be 0 or 1')
    out['negate'] = bool(negate)
    for key, default in (('occupied_thresh', 0.65), ('free_thresh', 0.196)):
        value = meta.get(key, default)
        if not _is_number(value) or not (0.0 <= value <= 1.0):
            raise bad(key, 'must be a number in [0, 1]')
        out[key] = float(value)
    if not out['free_thresh'] < out['occupied_thresh']:
        raise bad('free_thresh', 'must be below occupied_thresh')
    mode = meta.get('mode', 'trinary')
    if mode not in MODES:
        raise bad('mode', f'must be one of {MODES}')
    out['mode'] = mode
    return out


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def classify_pixels(
    pixels: NDArray[np.int64],
    maxval: int,
    *,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
    mode: str,
) -> NDArray[np.int8]:
    """Return image states (``IMAGE_*``) of grey pixels ``(rows, cols)`` as map_server reads them.

    ``trinary``/``scale``: occupancy ``p = (maxval - v) / maxval`` (``v / maxval`` if negated);
    occupied if ``p > occupied_thresh``, free if ``p < free_thresh``, else unknown (scale mode's
    grey levels count as unknown here: the simulator needs a binary world). ``raw``: the pixel is
    the occupancy in percent (0 free, 100 occupied, anything above 100 unknown).
    """
    out = np.full(pixels.shape, IMAGE_UNKNOWN, dtype=np.int8)
    if mode == 'raw':
        percent = pixels.astype(float)
        valid = percent <= 100.0
        out[valid & (percent / 100.0 < free_thresh)] = IMAGE_FREE
        out[valid & (percent / 100.0 > occupied_thresh)] = IMAGE_OCCUPIED
        return out
    p = pixels.astype(float) / float(maxval)
    if not negate:
        p = 1.0 - p
    out[p > occupied_thresh] = IMAGE_OCCUPIED
    out[p < free_thresh] = IMAGE_FREE
    return out


def read_image(path: Path) -> tuple[NDArray[np.int64], int]:
    """Return the grey ``(rows, cols)`` pixels of an image (first row = top) and their maximum.

    PGM (P5 binary, P2 ASCII) is parsed here; other formats go through Pillow (colour channels
    are averaged, as map_server does; an alpha channel is ignored).
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        msg = f'map image {path}: cannot read: {exc}'
        raise MapFileError(msg) from exc
    if data[:2] in (b'P5', b'P2'):
        return _read_pgm(path, data)
    try:
        from PIL import Image, UnidentifiedImageError
    except ImportError as exc:  # pragma: no cover - Pillow comes with matplotlib
        msg = f'map image {path}: only PGM can be read without Pillow'
        raise MapFileError(msg) from exc
    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            if mode in ('I;16', 'I;16B', 'I'):
                arr = np.asarray(img, dtype=np.int64)
                return arr, 65535 if mode.startswith('I;16') else int(max(arr.max(), 1))
            rgb = img.convert('RGBA' if 'A' in mode or mode == 'P' else 'RGB')
            arr = np.asarray(rgb, dtype=np.int64)
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        msg = f'map image {path}: cannot decode: {exc}'
        raise MapFileError(msg) from exc
    grey = np.rint(arr[..., :3].mean(axis=2)).astype(np.int64)
    return grey, 255


def _read_pgm(path: Path, data: bytes) -> tuple[NDArray[np.int64], int]:
    """Parse a P5 or P2 PGM with ``#`` comments in its header."""
    magic = data[:2]
    header: list[int] = []
    pos = 2
    n = len(data)
    while len(header) < 3:
        while pos < n and data[pos : pos + 1].isspace():
            pos += 1
        if pos < n and data[pos : pos + 1] == b'#':
            while pos < n and data[pos : pos + 1] not in (b'\n', b'\r'):
                pos += 1
            continue
        start = pos
        while pos < n and not data[pos : pos + 1].isspace() and data[pos : pos + 1] != b'#':
            pos += 1
        token = data[start:pos]
        if not token.isdigit():
            msg = f'map image {path}: bad PGM header (token {token[:20]!r})'
            raise MapFileError(msg)
        header.append(int(token))
    width, height, maxval = header
    if width < 1 or height < 1 or not 0 < maxval < 65536:
        msg = f'map image {path}: bad PGM size {width} x {height} or maxval {maxval}'
        raise MapFileError(msg)
    count = width * height
    if magic == b'P5':
        pos += 1  # exactly one whitespace byte ends the header
        dtype = np.dtype('>u2') if maxval > 255 else np.dtype(np.uint8)
        raw = data[pos : pos + count * dtype.itemsize]
        if len(raw) < count * dtype.itemsize:
            msg = (
                f'map image {path}: truncated PGM: {len(raw)} bytes of pixels, '
                f'{count * dtype.itemsize} expected for {width} x {height}'
            )
            raise MapFileError(msg)
        pixels = np.frombuffer(raw, dtype=dtype).astype(np.int64)
    else:
        try:
            pixels = np.array(data[pos:].split(), dtype=np.int64)
        except ValueError as exc:
            msg = f'map image {path}: bad ASCII PGM pixel data: {exc}'
            raise MapFileError(msg) from exc
        if pixels.size < count:
            msg = f'map image {path}: truncated PGM: {pixels.size} of {count} pixels'
            raise MapFileError(msg)
        pixels = pixels[:count]
    if pixels.max(initial=0) > maxval:
        msg = f'map image {path}: pixel values exceed maxval {maxval}'
        raise MapFileError(msg)
    return pixels.reshape(height, width), maxval


def write_pgm(path: Path, image_state: ArrayLike, comment: str = '') -> None:
    """Write image states (row 0 = bottom) as a P5 PGM: 0 occupied, 254 free, 205 unknown."""
    state = np.asarray(image_state)
    grey = np.full(state.shape, 205, dtype=np.uint8)
    grey[state == IMAGE_FREE] = 254
    grey[state == IMAGE_OCCUPIED] = 0
    rows, cols = state.shape
    head = b'P5\n'
    if comment:
        head += b'# ' + comment.encode('ascii') + b'\n'
    head += f'{cols} {rows}\n255\n'.encode('ascii')
    path.write_bytes(head + np.ascontiguousarray(grey[::-1]).tobytes())


# ----------------------------------------------------------------------------------------------
# start poses and reachable space


def robot_space(gt: GroundTruthMap, robot_radius: float) -> NDArray[np.bool_]:
    """Return the ``(rows, cols)`` cells where the robot's centre may be (clearance > radius)."""
    return gt.clearance() > robot_radius


def start_poses(
    gt: GroundTruthMap, k: int = 10, robot_radius: float = 0.27, seed: int = 0
) -> NDArray[np.float64]:
    """Return ``(k, 3)`` well-spread free start poses [m, m, rad] (heading 0), deterministic.

    Candidates: cells with clearance >= ``robot_radius + 0.15`` m inside the largest 8-connected
    component of the robot's space (clearance > radius), so every start can reach every other.
    Farthest-point sampling (Euclidean) begins at the candidate nearest the component's centroid
    (``seed`` 0), or at a candidate drawn with ``seed`` otherwise. Fewer than ``k`` rows come back
    only when there are fewer candidates; none raises ``MapFileError``.
    """
    space = robot_space(gt, robot_radius)
    labels, count = ndimage.label(space, structure=np.ones((3, 3), dtype=bool))
    if count == 0:
        msg = f'map {gt.name!r}: no free space for a robot of radius {robot_radius} m'
        raise MapFileError(msg)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    component = labels == int(np.argmax(sizes))
    cand = np.argwhere(component & (gt.clearance() >= robot_radius + START_CLEARANCE_MARGIN))
    if cand.shape[0] == 0:
        msg = (
            f'map {gt.name!r}: no cell keeps {robot_radius + START_CLEARANCE_MARGIN:.2f} m '
            'from walls for a start pose'
        )
        raise MapFileError(msg)
    pts = cand.astype(float)
    if seed == 0:
        centroid = np.argwhere(component).mean(axis=0)
        first = int(np.argmin(np.sum((pts - centroid) ** 2, axis=1)))
    else:
        first = int(np.random.default_rng(seed).integers(cand.shape[0]))
    chosen = [first]
    dist = np.sum((pts - pts[first]) ** 2, axis=1)
    while len(chosen) < min(k, cand.shape[0]):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.sum((pts - pts[nxt]) ** 2, axis=1))
    xy = gt.cell_to_world(cand[chosen])
    return np.column_stack([xy, np.zeros(len(chosen))])


def reachable_free(
    gt: GroundTruthMap, start_xy: ArrayLike, robot_radius: float = 0.27
) -> NDArray[np.bool_]:
    """Return the ``(rows, cols)`` free cells the robot can map from ``start_xy`` [m].

    Definition: the robot's reachable region is the flood from the start over cells with
    clearance > ``robot_radius``; the reachable free space is every free cell 8-connected
    through free cells to that region, that is, the free component that holds the start. Free
    cells behind openings narrower than the robot count (it can see into them through the
    opening); disconnected free islands (inside pillars, outside the building) do not. Raises
    ``PlanningError`` if the start is off the map or the robot does not fit there.
    """
    cell = gt.world_to_cell(start_xy)
    if not gt.inside(cell)[0]:
        msg = f'start {np.asarray(start_xy).tolist()} is outside map {gt.name!r}'
        raise PlanningError(msg)
    r, c = (int(v) for v in cell[0])
    if not gt.clearance()[r, c] > robot_radius:
        msg = (
            f'start {np.asarray(start_xy).tolist()} on map {gt.name!r} is closer than the '
            f'robot radius {robot_radius} m to a wall'
        )
        raise PlanningError(msg)
    labels, _ = ndimage.label(gt.free, structure=np.ones((3, 3), dtype=bool))
    return labels == labels[r, c]
