"""Regenerate the bundled ground-truth maps (``frontier_tree_explorer/maps/``) deterministically.

Each map is drawn from axis-aligned rectangles in metres at 0.05 m per cell: the building's
inside is carved free out of unknown space, walls (>= 0.2 m thick) and furniture are drawn
occupied, doors (1.2 m wide, above the benchmark's 0.9 m minimum) are carved free through walls.
Everything is enclosed by an outer wall. Run ``python -m frontier_tree_explorer.tools.make_maps``
(``--out DIR`` to write elsewhere, ``--check`` to verify the bundled files are up to date).

- ``hall``: 40 x 30 m, in the spirit of the paper's Fig. 6(a): a large hall with 12 pillars and
  two blocks, five rooms below and four above (two rooms joined by an inner door: a loop).
- ``office``: 30 x 20 m, a corridor with five rooms below and four above, desks, a lobby at the
  east end with a side room; inner and double doors make loops.
- ``small_room``: a 6 x 5 m room with one box, for fast tests.
"""

from __future__ import annotations

import argparse
import importlib.resources
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from frontier_tree_explorer.sim.maps import IMAGE_FREE, IMAGE_OCCUPIED, IMAGE_UNKNOWN, write_pgm

RESOLUTION = 0.05  # [m]
DOOR = 1.2  # door width [m]
WALL = 0.2  # inner wall thickness [m]
OUTER = 0.3  # outer wall thickness [m]


class Canvas:
    """A grid of image states drawn with rectangles given in metres (row 0 = bottom)."""

    def __init__(self, width: float, height: float, resolution: float = RESOLUTION) -> None:
        self.resolution = resolution
        rows = round(height / resolution)
        cols = round(width / resolution)
        self.state: NDArray[np.int8] = np.full((rows, cols), IMAGE_UNKNOWN, dtype=np.int8)

    def _fill(self, x0: float, y0: float, x1: float, y1: float, value: int) -> None:
        r = self.resolution
        c0, c1 = round(min(x0, x1) / r), round(max(x0, x1) / r)
        r0, r1 = round(min(y0, y1) / r), round(max(y0, y1) / r)
        self.state[r0:r1, c0:c1] = value

    def free(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Carve ``[x0, x1] x [y0, y1]`` [m] free."""
        self._fill(x0, y0, x1, y1, IMAGE_FREE)

    def wall(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Draw ``[x0, x1] x [y0, y1]`` [m] occupied."""
        self._fill(x0, y0, x1, y1, IMAGE_OCCUPIED)

    def building(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Draw an outer wall ``OUTER`` thick around a free inside ``[x0, x1] x [y0, y1]`` [m]."""
        self.wall(x0 - OUTER, y0 - OUTER, x1 + OUTER, y1 + OUTER)
        self.free(x0, y0, x1, y1)

    def hwall(self, y: float, x0: float, x1: float, doors: tuple[float, ...] = ()) -> None:
        """Draw a horizontal wall from ``y`` up, with doors centred at the given x [m]."""
        self.wall(x0, y, x1, y + WALL)
        for xc in doors:
            self.free(xc - DOOR / 2, y, xc + DOOR / 2, y + WALL)

    def vwall(self, x: float, y0: float, y1: float, doors: tuple[float, ...] = ()) -> None:
        """Draw a vertical wall from ``x`` right, with doors centred at the given y [m]."""
        self.wall(x, y0, x + WALL, y1)
        for yc in doors:
            self.free(x, yc - DOOR / 2, x + WALL, yc + DOOR / 2)

    def box(self, xc: float, yc: float, w: float, h: float) -> None:
        """Draw a ``w x h`` [m] occupied block centred at ``(xc, yc)``."""
        self.wall(xc - w / 2, yc - h / 2, xc + w / 2, yc + h / 2)


def make_hall() -> Canvas:
    """Return the 40 x 30 m hall with pillars and rooms (cf. the paper's Fig. 6(a))."""
    cv = Canvas(40.0, 30.0)
    x0, y0, x1, y1 = 0.55, 0.55, 39.45, 29.45
    cv.building(x0, y0, x1, y1)
    # five rooms along the south side, doors into the hall; rooms 2 and 3 joined (a loop)
    cv.hwall(7.0, x0, x1, doors=(4.0, 12.0, 20.0, 28.0, 36.0))
    for x in (8.0, 16.0, 24.0, 32.0):
        cv.vwall(x, y0, 7.0, doors=(2.6,) if x == 16.0 else ())
    # four rooms along the north side
    cv.hwall(22.8, x0, x1, doors=(5.0, 15.0, 25.0, 35.0))
    for x in (10.0, 20.0, 30.0):
        cv.vwall(x, 23.0, y1)
    cv.vwall(34.0, 26.2, y1)  # a partial wall splitting the north-east room
    # the hall: 2 x 6 pillars of 0.6 m, a central block and a counter
    for xc in (6.0, 12.0, 18.0, 24.0, 30.0, 36.0):
        for yc in (11.5, 18.5):
            cv.box(xc, yc, 0.6, 0.6)
    cv.box(22.0, 15.0, 3.0, 1.6)
    cv.box(3.0, 15.0, 2.4, 0.6)
    # furniture in some rooms
    cv.box(3.0, 3.0, 2.0, 1.2)
    cv.box(25.0, 26.2, 4.0, 1.4)
    cv.box(14.0, 27.5, 1.2, 1.2)
    return cv


def make_office() -> Canvas:
    """Return the 30 x 20 m office: a corridor, rooms on both sides, a lobby at the east end."""
    cv = Canvas(30.0, 20.0)
    x0, y0, x1, y1 = 0.55, 0.55, 29.45, 19.45
    cv.building(x0, y0, x1, y1)
    east = 25.0  # the corridor opens into the lobby east of here
    # corridor y in [8.8, 11.2]; south rooms with doors, rooms 4 and 5 joined by an inner door
    cv.hwall(8.6, x0, east + WALL, doors=(2.8, 7.6, 12.6, 17.6, 22.6))
    for x in (5.0, 10.0, 15.0, 20.0):
        cv.vwall(x, y0, 8.6, doors=(3.6,) if x == 20.0 else ())
    # north rooms; the second one has two doors onto the corridor
    cv.hwall(11.2, x0, east + WALL, doors=(3.4, 8.0, 11.2, 15.6, 21.9))
    for x in (6.25, 12.5, 18.75):
        cv.vwall(x, 11.4, y1)
    # the lobby's west wall, open to the corridor; a side room in its north-east
    cv.vwall(east, y0, 8.6)
    cv.vwall(east, 11.4, y1)
    cv.hwall(15.0, east + WALL, 27.9)
    cv.box(27.2, 5.0, 0.6, 0.6)
    cv.box(27.2, 9.0, 0.6, 0.6)
    # desks
    for xc, yc in ((2.8, 4.0), (12.6, 3.0), (17.6, 5.0), (3.4, 16.0), (15.6, 17.0)):
        cv.box(xc, yc, 1.6, 0.8)
    cv.box(9.4, 16.5, 0.8, 2.0)
    return cv


def make_small_room() -> Canvas:
    """Return a 6 x 5 m room (inside) with one 1.0 x 0.8 m box."""
    cv = Canvas(6.6, 5.6)
    cv.building(0.3, 0.3, 6.3, 5.3)
    cv.box(4.3, 3.2, 1.0, 0.8)
    return cv


MAKERS: dict[str, Callable[[], Canvas]] = {
    'hall': make_hall,
    'office': make_office,
    'small_room': make_small_room,
}


def yaml_text(name: str, canvas: Canvas) -> str:
    """Return the map_server YAML of a generated map; its origin puts (0, 0) at the centre."""
    rows, cols = canvas.state.shape
    ox = -0.5 * cols * canvas.resolution
    oy = -0.5 * rows * canvas.resolution
    return (
        f'# generated by frontier_tree_explorer/tools/make_maps.py; do not edit\n'
        f'image: {name}.pgm\n'
        f'mode: trinary\n'
        f'resolution: {canvas.resolution}\n'
        f'origin: [{ox:.3f}, {oy:.3f}, 0.0]\n'
        f'negate: 0\n'
        f'occupied_thresh: 0.65\n'
        f'free_thresh: 0.196\n'
    )


def write_maps(out_dir: Path) -> list[Path]:
    """Write every bundled map's PGM and YAML into ``out_dir``; return the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in MAKERS.items():
        canvas = make()
        pgm = out_dir / f'{name}.pgm'
        write_pgm(pgm, canvas.state, comment=f'{name}: generated by make_maps.py')
        yml = out_dir / f'{name}.yaml'
        yml.write_text(yaml_text(name, canvas))
        written += [pgm, yml]
    return written


def bundled_dir() -> Path:
    """Return the package's ``maps`` directory."""
    return Path(str(importlib.resources.files('frontier_tree_explorer') / 'maps'))


def main(argv: list[str] | None = None) -> int:
    """Command line: write (or ``--check``) the bundled maps."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=None, help='directory (default: the package)')
    parser.add_argument('--check', action='store_true', help='fail if bundled files differ')
    args = parser.parse_args(argv)
    target = args.out or bundled_dir()
    if args.check:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            stale = [
                p.name
                for p in write_maps(Path(tmp))
                if not (target / p.name).is_file()
                or (target / p.name).read_bytes() != p.read_bytes()
            ]
        if stale:
            sys.stderr.write(f'out of date in {target}: {", ".join(stale)}\n')
            return 1
        return 0
    for path in write_maps(target):
        sys.stdout.write(f'wrote {path}\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
