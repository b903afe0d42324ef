"""ROS-free readers of 2D laser logs: CARMEN (``.log``, ``.clf``, gzipped or not) and Mines .dat.

CARMEN lines read (others such as ``NEFF``, ``SYNC``, ``TRUEPOS`` are counted in ``skipped``):

- ``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_ts host logger_ts`` (and ``RLASER``,
  the rear laser, alike): old-style laser; the first pose is the laser's, the second the robot's
  odometry pose. The beam geometry is not in the line; it is guessed as CARMEN's own reader does
  (``carmen_laser_guess_fov`` / ``carmen_laser_guess_angle_increment``): first beam at -90 deg
  (right), counter-clockwise, 1 deg steps for 180/181 beams, 0.5 deg for 360/361, 0.25 deg for
  400/401, else 180 deg over ``n - 1`` steps. Maximum range: ``PARAM robot_front_laser_max``
  (``robot_rear_laser_max`` for RLASER) when the log sets it, else CARMEN's guess of 80 m.
- ``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r_1..r_n
  m e_1..e_m laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv forward_safety
  side_safety turn_axis ipc_ts host logger_ts``.
- ``ODOM x y theta tv rv accel ipc_ts host logger_ts``.
- ``PARAM name value [ipc_ts host logger_ts]``; ``#`` comments and blank lines are ignored.

A line that is truncated or not numeric where a number must be raises ``BagError`` naming the
file and the 1-based line number.

The Paris Mines / BreezySLAM ``.dat`` format (``read_mines_dat``): one scan per line, token 0 the
timestamp [us], tokens 2 and 3 the left and right wheel encoder ticks, tokens 24.. the ranges
[mm] (0 = no detection); the last token is ignored, as BreezySLAM's loader does.
"""

from __future__ import annotations

import dataclasses
import gzip
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from frontier_tree_explorer.core.errors import BagError
from frontier_tree_explorer.core.geometry import compose, wrap_angle

CARMEN_DEFAULT_MAX_RANGE = 80.0  # [m] what CARMEN's reader assumes for FLASER lines

# The MinesRover of BreezySLAM's examples/mines.py and its URG-04LX (sensors.py).
MINES_WHEEL_RADIUS = 0.077  # [m]
MINES_HALF_AXLE = 0.165  # [m]
MINES_TICKS_PER_HALF_TURN = 2000  # degrees = ticks * 180 / 2000
MINES_LASER_OFFSET = 0.145  # laser ahead of the axle centre [m]
MINES_FOV_DEG = 240.0
MINES_MAX_RANGE = 5.6  # [m] URG-04LX range; the logs hold values up to 5.58 m
MINES_RANGE_OFFSET = 24  # first range token


@dataclasses.dataclass(frozen=True)
class LaserRecord:
    """One laser scan with the poses logged with it."""

    line: int  # 1-based line number in the log
    kind: str  # 'FLASER', 'RLASER', 'ROBOTLASER1' or 'MINES'
    timestamp: float  # [s] (the ipc timestamp for CARMEN)
    ranges: NDArray[np.float64]  # (n,) [m]
    angle_min: float  # bearing of the first beam in the laser frame [rad]
    angle_increment: float  # [rad], counter-clockwise
    max_range: float  # readings at or above this are "no return" [m]
    laser_pose: NDArray[np.float64]  # (3,) laser pose in the log's world frame
    odom_pose: NDArray[np.float64]  # (3,) robot pose by odometry (or as logged)

    @property
    def angles(self) -> NDArray[np.float64]:
        """Return the ``(n,)`` beam bearings [rad] in the laser frame."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def points(
        self, max_range: float | None = None, min_range: float = 0.0
    ) -> NDArray[np.float64]:
        """Return the ``(K, 2)`` returns in the laser frame [m], ordered by bearing.

        Readings that are not finite, at or below ``min_range`` or at or above ``max_range``
        (default: the record's ``max_range``, capped by the argument when given) are dropped.
        """
        limit = self.max_range if max_range is None else min(max_range, self.max_range)
        r = self.ranges
        keep = np.isfinite(r) & (r > min_range) & (r < limit)
        a = self.angles[keep]
        return np.column_stack([r[keep] * np.cos(a), r[keep] * np.sin(a)])


@dataclasses.dataclass(frozen=True)
class OdomRecord:
    """One CARMEN ``ODOM`` line."""

    line: int
    timestamp: float  # [s]
    pose: NDArray[np.float64]  # (3,) [m, m, rad]
    tv: float  # [m/s]
    rv: float  # [rad/s]
    accel: float  # [m/s^2]


@dataclasses.dataclass
class CarmenLog:
    """Everything read from a CARMEN log, in file order."""

    lasers: list[LaserRecord]
    odometry: list[OdomRecord]
    params: dict[str, str]
    skipped: dict[str, int]  # message name -> number of lines not read


def _guess_increment(n: int) -> float:
    """Return CARMEN's guessed angle increment [rad] of an n-beam old-style scan."""
    if n in (180, 181):
        return math.pi / 180.0
    if n in (360, 361):
        return math.pi / 360.0
    if n in (400, 401):
        return math.pi / 720.0
    return math.pi / max(n - 1, 1)


class _Line:
    """Tokens of one log line, read left to right with errors naming the place."""

    def __init__(self, tokens: list[str], source: str, number: int):
        self.tokens = tokens
        self.pos = 1
        self.source = source
        self.number = number

    def error(self, what: str) -> BagError:
        msg = f'{self.source}:{self.number}: malformed {self.tokens[0]} line: {what}'
        return BagError(msg)

    def floats(self, count: int, what: str) -> NDArray[np.float64]:
        if count < 0 or self.pos + count > len(self.tokens):
            raise self.error(f'truncated before {what}')
        try:
            values = np.array(self.tokens[self.pos:self.pos + count], dtype=float)
        except ValueError as exc:
            raise self.error(f'{what} is not numeric') from exc
        self.pos += count
        return values

    def float(self, what: str) -> float:
        return float(self.floats(1, what)[0])

    def int(self, what: str) -> int:
        value = self.float(what)
        if value != int(value) or value < 0:
            raise self.error(f'{what} = {value} is not a count')
        return int(value)

    def skip(self, count: int, what: str) -> None:
        if self.pos + count > len(self.tokens):
            raise self.error(f'truncated before {what}')
        self.pos += count


def parse_carmen(lines: Iterable[str], source: str = '<string>') -> CarmenLog:
    """Parse CARMEN log ``lines``; ``source`` names the input in error messages."""
    log = CarmenLog(lasers=[], odometry=[], params={}, skipped={})
    for number, raw in enumerate(lines, start=1):
        tokens = raw.split()
        if not tokens or tokens[0].startswith('#'):
            continue
        name = tokens[0]
        line = _Line(tokens, source, number)
        if name in ('FLASER', 'RLASER'):
            n = line.int('the number of readings')
            ranges = line.floats(n, 'the ranges')
            laser_pose = line.floats(3, 'the laser pose')
            odom_pose = line.floats(3, 'the odometry pose')
            stamp = line.float('the timestamp')
            key = 'robot_front_laser_max' if name == 'FLASER' else 'robot_rear_laser_max'
            try:
                max_range = float(log.params.get(key, CARMEN_DEFAULT_MAX_RANGE))
            except ValueError:
                max_range = CARMEN_DEFAULT_MAX_RANGE
            log.lasers.append(LaserRecord(
                line=number, kind=name, timestamp=stamp, ranges=ranges,
                angle_min=-math.pi / 2.0, angle_increment=_guess_increment(n),
                max_range=max_range, laser_pose=_pose(laser_pose), odom_pose=_pose(odom_pose),
            ))
        elif name == 'ROBOTLASER1':
            line.skip(1, 'the laser type')
            start, _fov, resolution, max_range = line.floats(4, 'the laser configuration')
            line.skip(2, 'accuracy and remission mode')
            n = line.int('the number of readings')
            ranges = line.floats(n, 'the ranges')
            m = line.int('the number of remissions')
            line.floats(m, 'the remissions')
            laser_pose = line.floats(3, 'the laser pose')
            robot_pose = line.floats(3, 'the robot pose')
            line.floats(5, 'tv, rv and the safety fields')
            stamp = line.float('the timestamp')
            log.lasers.append(LaserRecord(
                line=number, kind=name, timestamp=stamp, ranges=ranges,
                angle_min=float(start), angle_increment=float(resolution),
                max_range=float(max_range), laser_pose=_pose(laser_pose),
                odom_pose=_pose(robot_pose),
            ))
        elif name == 'ODOM':
            x, y, theta, tv, rv, accel = line.floats(6, 'the pose and velocities')
            stamp = line.float('the timestamp')
            log.odometry.append(OdomRecord(
                line=number, timestamp=stamp, pose=_pose([x, y, theta]),
                tv=float(tv), rv=float(rv), accel=float(accel),
            ))
        elif name == 'PARAM':
            if len(tokens) < 3:
                raise line.error('expected a name and a value')
            log.params[tokens[1]] = tokens[2]
        else:
            log.skipped[name] = log.skipped.get(name, 0) + 1
    return log


def _open_text(path: Path) -> list[str]:
    try:
        with path.open('rb') as f:
            magic = f.read(2)
        if magic == b'\x1f\x8b':
            with gzip.open(path, 'rt', encoding='ascii', errors='replace') as f:
                return f.read().splitlines()
        return path.read_text(encoding='ascii', errors='replace').splitlines()
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        msg = f'cannot read log {path}: {exc}'
        raise BagError(msg) from exc


def read_carmen(path: str | Path) -> CarmenLog:
    """Read a CARMEN log file (plain or gzip, detected by content) into a ``CarmenLog``."""
    p = Path(path)
    return parse_carmen(_open_text(p), source=str(p))


def read_mines_dat(path: str | Path) -> list[LaserRecord]:
    """Read a Paris Mines / BreezySLAM ``.dat`` log into laser records with wheel odometry.

    Beams: 682 over 240 deg, the first at -120 deg, counter-clockwise (BreezySLAM's URG04LX
    model; its ``detection_margin`` of 70 beams at each end is not applied here). Odometry is
    integrated from the wheel ticks with BreezySLAM's own ``WheeledVehicle.computePoseChange``
    (forward step ``r (dl + dr)``, turn ``r / half_axle (dr - dl)``, wheel angles from
    ``ticks * 180 / 2000`` deg), midpoint rule; ``laser_pose`` adds the 0.145 m laser offset.
    """
    p = Path(path)
    lines = _open_text(p)
    records: list[LaserRecord] = []
    pose = np.zeros(3)
    prev: tuple[float, float] | None = None
    for number, raw in enumerate(lines, start=1):
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) <= MINES_RANGE_OFFSET + 2:
            msg = f'{p}:{number}: malformed .dat line: {len(tokens)} tokens'
            raise BagError(msg)
        try:
            stamp = float(tokens[0]) * 1e-6
            left, right = float(tokens[2]), float(tokens[3])
            ranges = np.array(tokens[MINES_RANGE_OFFSET:-1], dtype=float) * 1e-3
        except ValueError as exc:
            msg = f'{p}:{number}: malformed .dat line: a field is not numeric'
            raise BagError(msg) from exc
        wheel = (
            math.radians(left * 180.0 / MINES_TICKS_PER_HALF_TURN),
            math.radians(right * 180.0 / MINES_TICKS_PER_HALF_TURN),
        )
        if prev is not None:
            dl, dr = wheel[0] - prev[0], wheel[1] - prev[1]
            step = MINES_WHEEL_RADIUS * (dl + dr)
            turn = MINES_WHEEL_RADIUS / MINES_HALF_AXLE * (dr - dl)
            mid = pose[2] + 0.5 * turn
            pose = np.array([
                pose[0] + step * math.cos(mid), pose[1] + step * math.sin(mid),
                float(wrap_angle(pose[2] + turn)),
            ])
        prev = wheel
        n = len(ranges)
        increment = math.radians(MINES_FOV_DEG) / max(n - 1, 1)
        ranges = np.where(ranges > 0, ranges, np.inf)  # 0 means no detection
        records.append(LaserRecord(
            line=number, kind='MINES', timestamp=stamp, ranges=ranges,
            angle_min=-math.radians(MINES_FOV_DEG) / 2.0, angle_increment=increment,
            max_range=MINES_MAX_RANGE, laser_pose=compose(pose, [MINES_LASER_OFFSET, 0.0, 0.0]),
            odom_pose=pose.copy(),
        ))
    return records


def _pose(values: Iterable[float]) -> NDArray[np.float64]:
    x, y, theta = (float(v) for v in values)
    return np.array([x, y, float(wrap_angle(theta))])
