"""Laser scans to points, and two scans plus odometry to one 360 degree cloud.

``ScanData`` holds the fields of a ``sensor_msgs/LaserScan`` that the core needs, without any ROS
import (``ScanData.from_message`` reads an rclpy message or a rosbags dataclass alike).
``scan_to_points`` turns one scan into hits and max-range "free endpoints" in the scanner frame;
``merge_scans`` places several scans, each taken at its own time, into the robot frame at one
reference time using interpolated odometry, so motion between the scans does not smear the cloud.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontier_tree_explorer.core.errors import ScanError
from frontier_tree_explorer.core.geometry import compose, relative, wrap_angle


@dataclasses.dataclass
class ScanData:
    """One planar laser scan: beam ``i`` points at ``angle_min + i angle_increment`` [rad]."""

    angle_min: float  # [rad]
    angle_increment: float  # [rad]
    range_min: float  # [m]
    range_max: float  # [m]
    ranges: NDArray[np.float64]  # (B,) [m]
    stamp: float = 0.0  # [s]

    def __post_init__(self) -> None:
        self.ranges = np.asarray(self.ranges, dtype=float).reshape(-1)

    @classmethod
    def from_message(cls, msg: Any, stamp: float | None = None) -> ScanData:
        """Read any object with the LaserScan field names (rclpy message or rosbags dataclass)."""
        if stamp is None:
            try:
                st = msg.header.stamp
                stamp = float(st.sec) + 1e-9 * float(st.nanosec)
            except AttributeError as exc:
                msg_text = f'scan message has no header.stamp.sec/nanosec: {exc}'
                raise ScanError(msg_text) from exc
        try:
            return cls(
                angle_min=float(msg.angle_min),
                angle_increment=float(msg.angle_increment),
                range_min=float(msg.range_min),
                range_max=float(msg.range_max),
                ranges=np.asarray(msg.ranges, dtype=float),
                stamp=float(stamp),
            )
        except (AttributeError, TypeError, ValueError) as exc:
            msg_text = f'object is not a LaserScan (needs angle_min, ..., ranges): {exc}'
            raise ScanError(msg_text) from exc

    def angles(self) -> NDArray[np.float64]:
        """Return the ``(B,)`` beam angles [rad] in the scanner frame."""
        return self.angle_min + self.angle_increment * np.arange(self.ranges.size)

    def validate(self) -> None:
        """Raise ``ScanError`` if the fields cannot describe a scan."""
        inc = self.angle_increment
        if not (math.isfinite(inc) and inc > 0.0):
            msg = f'scan angle_increment must be finite and > 0, got {inc!r}'
            raise ScanError(msg)
        if not math.isfinite(self.angle_min):
            msg = f'scan angle_min must be finite, got {self.angle_min!r}'
            raise ScanError(msg)
        if not (self.range_min < self.range_max):
            msg = (
                f'scan range_min must be < range_max, got range_min={self.range_min!r}, '
                f'range_max={self.range_max!r}'
            )
            raise ScanError(msg)
        if not (math.isfinite(self.range_min) and math.isfinite(self.range_max)):
            msg = (
                f'scan range_min and range_max must be finite, got {self.range_min!r}, '
                f'{self.range_max!r}'
            )
            raise ScanError(msg)
        if self.ranges.size == 0:
            msg = 'scan has no ranges'
            raise ScanError(msg)


@dataclasses.dataclass
class ScanPoints:
    """Hits and free beam ends of one or more scans, in one frame."""

    points: NDArray[np.float64]  # (N, 2) valid hits [m]
    free_endpoints: NDArray[np.float64]  # (M, 2) ends of beams that returned nothing in range [m]

    @property
    def empty(self) -> bool:
        """True when there is neither a hit nor a free endpoint."""
        return self.points.shape[0] == 0 and self.free_endpoints.shape[0] == 0


def scan_to_points(scan: ScanData, *, max_range: float | None = None) -> ScanPoints:
    """Return the hits and free endpoints of ``scan`` in the scanner frame.

    A reading is a hit (a point) when it is finite, ``>= range_min``, ``<= range_max`` and
    ``<= max_range`` (if given). NaN, -inf and readings below ``range_min`` are dropped. A beam
    that returned nothing in range (+inf, above ``range_max``, or above ``max_range``) gives a
    free endpoint at ``min(range_max, max_range)`` along the beam; the caller decides whether to
    clear free space with it (``scan.clear_out_of_range``). Raises ``ScanError`` on bad fields or
    when no reading gives either.
    """
    scan.validate()
    r = scan.ranges
    limit = scan.range_max if max_range is None else min(scan.range_max, float(max_range))
    if not limit > 0.0:
        msg = f'max_range must be > 0, got {max_range!r}'
        raise ScanError(msg)
    with np.errstate(invalid='ignore'):
        hit = np.isfinite(r) & (r >= scan.range_min) & (r <= limit)
        # +inf, or a finite reading beyond the range used: nothing in range along this beam
        out = (r > limit) & ~np.isnan(r)
    if not (hit.any() or out.any()):
        msg = (
            f'scan at t={scan.stamp:.3f} s has no valid reading among {r.size} beams '
            f'(range {scan.range_min:g}..{limit:g} m)'
        )
        raise ScanError(msg)
    angles = scan.angles()
    c, s = np.cos(angles), np.sin(angles)
    points = np.stack([r[hit] * c[hit], r[hit] * s[hit]], axis=1)
    free = np.stack([limit * c[out], limit * s[out]], axis=1)
    return ScanPoints(points, free)


def _transform(pose: NDArray[np.float64], pts: NDArray[np.float64]) -> NDArray[np.float64]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = np.empty_like(pts)
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + pose[0]
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + pose[1]
    return out


class PoseInterpolator:
    """Robot poses over time (odometry): linear in x, y and in angle the short way round."""

    def __init__(
        self,
        stamps: ArrayLike = (),
        poses: ArrayLike = (),
        *,
        max_length: int | None = None,
    ) -> None:
        """Hold ``(K,)`` strictly increasing stamps [s] and their ``(K, 3)`` poses.

        ``max_length`` (optional) keeps only the newest entries when appending. Querying an empty
        interpolator raises ``ScanError``.
        """
        t = np.asarray(stamps, dtype=float).reshape(-1)
        p = np.asarray(poses, dtype=float).reshape(-1, 3) if t.size else np.empty((0, 3))
        if p.shape[0] != t.size:
            msg = (
                f'PoseInterpolator needs one pose per stamp, got {t.size} stamps, '
                f'{p.shape[0]} poses'
            )
            raise ScanError(msg)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            msg = 'PoseInterpolator stamps and poses must be finite'
            raise ScanError(msg)
        if t.size > 1 and np.any(np.diff(t) <= 0.0):
            k = int(np.argmax(np.diff(t) <= 0.0))
            msg = (
                f'PoseInterpolator stamps must be strictly increasing: '
                f'stamp[{k + 1}]={t[k + 1]!r} after stamp[{k}]={t[k]!r}'
            )
            raise ScanError(msg)
        if max_length is not None and max_length < 2:
            msg = f'PoseInterpolator max_length must be >= 2, got {max_length!r}'
            raise ScanError(msg)
        self._max_length = max_length
        capacity = max(16, 2 * t.size)
        self._t = np.empty(capacity)
        self._p = np.empty((capacity, 3))
        self._n = t.size
        self._t[: t.size] = t
        self._p[: t.size] = p
        self._p[: t.size, 2] = wrap_angle(p[:, 2]) if t.size else 0.0

    def __len__(self) -> int:
        return self._n

    @property
    def stamps(self) -> NDArray[np.float64]:
        """The ``(K,)`` stamps [s] (a view)."""
        return self._t[: self._n]

    @property
    def poses(self) -> NDArray[np.float64]:
        """The ``(K, 3)`` poses (a view)."""
        return self._p[: self._n]

    def append(self, t: float, pose: ArrayLike) -> None:
        """Add a pose at ``t`` [s]; an equal stamp replaces the newest, an older one raises."""
        p = np.asarray(pose, dtype=float).reshape(3)
        t = float(t)
        if not (math.isfinite(t) and np.all(np.isfinite(p))):
            msg = f'PoseInterpolator.append needs a finite stamp and pose, got {t!r}, {p!r}'
            raise ScanError(msg)
        p = np.array([p[0], p[1], wrap_angle(p[2])])
        if self._n:
            last = self._t[self._n - 1]
            if t < last:
                msg = f'PoseInterpolator.append: stamp {t!r} is older than the newest {last!r}'
                raise ScanError(msg)
            if t == last:
                self._p[self._n - 1] = p
                return
        if self._max_length is not None and self._n >= self._max_length:
            keep = self._max_length - 1
            self._t[:keep] = self._t[self._n - keep : self._n]
            self._p[:keep] = self._p[self._n - keep : self._n]
            self._n = keep
        if self._n == self._t.size:
            self._t = np.concatenate([self._t, np.empty(self._t.size)])
            self._p = np.concatenate([self._p, np.empty((self._p.shape[0], 3))])
        self._t[self._n] = t
        self._p[self._n] = p
        self._n += 1

    def at(self, t: float) -> NDArray[np.float64]:
        """Return the ``(3,)`` pose at ``t`` [s]; clamped to the first / last pose outside."""
        n = self._n
        if n == 0:
            msg = 'PoseInterpolator has no poses to interpolate'
            raise ScanError(msg)
        stamps = self._t[:n]
        if n == 1 or t <= stamps[0]:
            return self._p[0].copy()
        if t >= stamps[n - 1]:
            return self._p[n - 1].copy()
        k = int(np.searchsorted(stamps, t, side='right'))  # stamps[k-1] <= t < stamps[k]
        a, b = self._p[k - 1], self._p[k]
        f = (t - stamps[k - 1]) / (stamps[k] - stamps[k - 1])
        dtheta = wrap_angle(b[2] - a[2])
        return np.array(
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), wrap_angle(a[2] + f * dtheta)]
        )


def merge_scans(
    scans: Sequence[ScanData],
    mounts: Sequence[ArrayLike],
    odometry: PoseInterpolator,
    reference_stamp: float,
    *,
    max_range: float | None = None,
) -> ScanPoints:
    """Return the hits and free endpoints of ``scans`` in the robot frame at ``reference_stamp``.

    Scan ``i`` was taken at ``scans[i].stamp`` by a scanner mounted at ``mounts[i]`` (3,) on the
    robot. With ``pose(t)`` the robot's odometry pose, each point is placed by
    ``p_ref = relative(pose(t_ref), pose(t_scan)) (+) mount (+) p``, removing the smear of the
    motion between the scans. A scan without any valid reading is skipped; ``ScanError`` is
    raised only if no scan gives anything (or a scan's fields are malformed).
    """
    if len(scans) != len(mounts):
        msg = f'merge_scans needs one mount per scan, got {len(scans)} scans, {len(mounts)} mounts'
        raise ScanError(msg)
    if not scans:
        msg = 'merge_scans needs at least one scan'
        raise ScanError(msg)
    ref = odometry.at(reference_stamp)
    points: list[NDArray[np.float64]] = []
    free: list[NDArray[np.float64]] = []
    failures: list[str] = []
    for scan, mount in zip(scans, mounts, strict=True):
        scan.validate()  # malformed fields are an error even when another scan is fine
        try:
            local = scan_to_points(scan, max_range=max_range)
        except ScanError as exc:
            failures.append(str(exc))
            continue
        moved = compose(relative(ref, odometry.at(scan.stamp)), np.asarray(mount, dtype=float))
        points.append(_transform(moved, local.points))
        free.append(_transform(moved, local.free_endpoints))
    if not points:
        msg = 'merge_scans: no scan gave a point or free endpoint: ' + '; '.join(failures)
        raise ScanError(msg)
    return ScanPoints(np.concatenate(points), np.concatenate(free))
