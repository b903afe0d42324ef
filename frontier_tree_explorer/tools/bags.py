"""Reading and writing bags with ``rosbags`` (no ROS install needed).

``BagReader`` opens a rosbag2 recording (a directory with ``metadata.yaml``, or a bare ``.mcap`` /
``.db3`` file) or a ROS 1 ``.bag`` through ``rosbags.highlevel.AnyReader`` and yields the messages
of chosen topics in log-time order, deserialised to ``rosbags`` dataclasses (whose field names
match rclpy messages, so ``core.scan.ScanData.from_message`` reads them). ``BagWriter`` writes a
rosbag2 (mcap storage) with the ROS 2 Jazzy type store, from ``rosbags`` messages (``write``) or
already serialised CDR bytes (``write_raw``, as ``rclpy.serialization.serialize_message`` gives).
Every failure to read or write (missing file, corrupt or truncated bag, a missing topic, a topic of
the wrong type) raises ``core.errors.BagError`` with a message that says which.

The ``laser_scan``, ``odometry``, ``twist``, ``twist_stamped`` and ``pose_stamped`` helpers build
Jazzy messages from plain numbers; ``odometry_pose`` and ``stamp_seconds`` read them back.
"""

from __future__ import annotations

import functools
import math
import struct
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.highlevel import AnyReader
from rosbags.highlevel.anyreader import AnyReaderError
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import TypesysError

from frontier_tree_explorer.core.errors import BagError

SCAN_TYPE = 'sensor_msgs/msg/LaserScan'
ODOM_TYPE = 'nav_msgs/msg/Odometry'
TWIST_TYPE = 'geometry_msgs/msg/Twist'
TWIST_STAMPED_TYPE = 'geometry_msgs/msg/TwistStamped'
POSE_STAMPED_TYPE = 'geometry_msgs/msg/PoseStamped'

# Everything rosbags (or a damaged file behind it) raises while reading; turned into BagError.
_READ_ERRORS: tuple[type[BaseException], ...] = (
    AnyReaderError,
    Ros1ReaderError,
    Ros2ReaderError,
    SerdeError,
    TypesysError,
    struct.error,
    EOFError,
    OSError,
    ValueError,
    KeyError,
    IndexError,
    AssertionError,
    OverflowError,
    MemoryError,
    UnicodeDecodeError,
)


@functools.cache
def jazzy_typestore() -> Any:
    """Return the (shared) ROS 2 Jazzy type store."""
    return get_typestore(Stores.ROS2_JAZZY)


@functools.cache
def noetic_typestore() -> Any:
    """Return the (shared) ROS 1 Noetic type store."""
    return get_typestore(Stores.ROS1_NOETIC)


def is_ros1_bag(path: str | Path) -> bool:
    """True for a ROS 1 bag (a file named ``*.bag``), False for a rosbag2 recording (a
    directory, whatever its name, or a ``.mcap`` / ``.db3`` file)."""
    return Path(path).suffix == '.bag' and not Path(path).is_dir()


class BagMessage(NamedTuple):
    """One deserialised message and where it came from."""

    topic: str
    log_time_ns: int  # time the recorder received it [ns]
    msgtype: str  # e.g. 'sensor_msgs/msg/LaserScan'
    msg: Any  # rosbags dataclass with the ROS field names


def ns_to_time(stamp_ns: int) -> tuple[int, int]:
    """Split a stamp [ns] into ``(sec, nanosec)`` as ``builtin_interfaces/Time`` holds it."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nanosec


def seconds_to_ns(t: float) -> int:
    """Return ``t`` [s] as an integer stamp [ns] (rounded to the nearest ns)."""
    return round(float(t) * 1e9)


def stamp_seconds(msg: Any) -> float:
    """Return ``msg.header.stamp`` [s] (0.0 when the stamp is unset)."""
    st = msg.header.stamp
    return float(st.sec) + 1e-9 * float(st.nanosec)


def yaw_from_quaternion(q: Any) -> float:
    """Return the rotation about z [rad] of a ``geometry_msgs/Quaternion``."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odometry_pose(msg: Any) -> NDArray[np.float64]:
    """Return the ``(3,)`` pose ``[x [m], y [m], theta [rad]]`` of a ``nav_msgs/Odometry``."""
    p = msg.pose.pose
    return np.array([float(p.position.x), float(p.position.y), yaw_from_quaternion(p.orientation)])


class BagReader:
    """A bag opened for reading; use as a context manager.

    ``topics`` maps every topic to its message type; ``message_count(topics)`` counts messages
    (for a progress bar); ``messages(topics)`` yields ``BagMessage`` in log-time order.
    """

    def __init__(self, path: str | Path) -> None:
        """Prepare to read the bag at ``path`` (nothing is opened until ``open`` / ``with``)."""
        self.path = Path(path)
        self._reader: AnyReader | None = None
        self._alias: tempfile.TemporaryDirectory | None = None

    def open(self) -> BagReader:
        """Open the bag; raises ``BagError`` if it is missing, unreadable or corrupt."""
        if not self.path.exists():
            msg = f'bag {self.path} does not exist'
            raise BagError(msg)
        store = noetic_typestore() if is_ros1_bag(self.path) else jazzy_typestore()
        try:
            reader = AnyReader([self._readable_path()], default_typestore=store)
            reader.open()
        except _READ_ERRORS as exc:
            self._drop_alias()
            msg = f'cannot open bag {self.path}: {type(exc).__name__}: {exc}'
            raise BagError(msg) from exc
        self._reader = reader
        return self

    def _readable_path(self) -> Path:
        """``path``, or for a rosbag2 directory named ``*.bag`` a link to it without the suffix.

        ``AnyReader`` reads every path named ``*.bag`` as a ROS 1 bag file, and a rosbag2
        directory named so (``frontier-tree-carmen2bag LOG out.bag``) failed with "Is a
        directory".
        """
        if self.path.suffix != '.bag' or not self.path.is_dir():
            return self.path
        self._alias = tempfile.TemporaryDirectory(prefix='frontier-tree-bag-')
        link = Path(self._alias.name) / self.path.stem
        link.symlink_to(self.path.resolve(), target_is_directory=True)
        return link

    def _drop_alias(self) -> None:
        alias, self._alias = self._alias, None
        if alias is not None:
            alias.cleanup()

    def close(self) -> None:
        """Close the bag (a no-op when it is not open)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            try:
                reader.close()
            except _READ_ERRORS:  # closing a damaged file: nothing more to report
                pass
        self._drop_alias()

    def __enter__(self) -> BagReader:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def reader(self) -> AnyReader:
        """The open ``AnyReader``; raises ``BagError`` when the bag is not open."""
        if self._reader is None:
            msg = f'bag {self.path} is not open'
            raise BagError(msg)
        return self._reader

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: message type}`` of every topic in the bag."""
        return {c.topic: c.msgtype for c in self.reader.connections}

    def topics_of_type(self, msgtype: str) -> list[str]:
        """Return the sorted topics whose message type is ``msgtype``."""
        return sorted(t for t, m in self.topics.items() if m == msgtype)

    def require(self, topics: Mapping[str, str | None]) -> None:
        """Raise ``BagError`` unless every topic exists (with the given type, when not None)."""
        have = self.topics
        missing = [t for t in topics if t not in have]
        if missing:
            listing = ', '.join(f'{t} ({m})' for t, m in sorted(have.items())) or 'none'
            msg = f'bag {self.path} lacks topic(s) {", ".join(missing)}; it has: {listing}'
            raise BagError(msg)
        wrong = [(t, m, have[t]) for t, m in topics.items() if m is not None and have[t] != m]
        if wrong:
            text = '; '.join(f'{t} is {got}, expected {want}' for t, want, got in wrong)
            msg = f'bag {self.path}: wrong message type: {text}'
            raise BagError(msg)

    def _connections(self, topics: Iterable[str]) -> list[Any]:
        wanted = set(topics)
        self.require(dict.fromkeys(wanted))
        return [c for c in self.reader.connections if c.topic in wanted]

    def message_count(self, topics: Iterable[str]) -> int:
        """Return the number of messages on ``topics`` (from the bag's index)."""
        return sum(c.msgcount for c in self._connections(topics))

    def messages(self, topics: Sequence[str]) -> Iterator[BagMessage]:
        """Yield the messages on ``topics`` in log-time order; ``BagError`` on a damaged bag."""
        reader = self.reader
        connections = self._connections(topics)
        expected = sum(c.msgcount for c in connections)
        count = 0
        try:
            for connection, log_time, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, connection.msgtype)
                count += 1
                yield BagMessage(connection.topic, int(log_time), connection.msgtype, msg)
        except _READ_ERRORS as exc:
            msg = (
                f'bag {self.path} is corrupt or truncated (after {count} good messages): '
                f'{type(exc).__name__}: {exc}'
            )
            raise BagError(msg) from exc
        # a damaged mcap chunk can end the stream early without an error: compare with the index
        if count < expected:
            msg = (
                f'bag {self.path} is corrupt or truncated: read {count} of the {expected} '
                f'messages its index lists on {", ".join(sorted(set(topics)))}'
            )
            raise BagError(msg)


def read_messages(path: str | Path, topics: Sequence[str]) -> Iterator[BagMessage]:
    """Yield the messages on ``topics`` of the bag at ``path`` in log-time order."""
    with BagReader(path) as bag:
        yield from bag.messages(topics)


class BagWriter:
    """A rosbag2 (mcap, format version 9) being written; use as a context manager.

    ``topics`` maps each topic to its ROS 2 message type; the message definitions come from the
    Jazzy type store, so ``ros2 bag`` and ``rosbags`` can read the result without the sources.
    """

    def __init__(self, path: str | Path, topics: Mapping[str, str]) -> None:
        """Prepare a new bag directory ``path`` (it must not exist) with ``topics``."""
        self.path = Path(path)
        self._topics = dict(topics)
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = dict.fromkeys(self._topics, 0)

    def open(self) -> BagWriter:
        """Create the bag; ``BagError`` when the path exists or a type is unknown."""
        store = jazzy_typestore()
        unknown = [m for m in self._topics.values() if m not in store.types]
        if unknown:
            msg = f'unknown message type(s) for bag {self.path}: {", ".join(unknown)}'
            raise BagError(msg)
        try:
            writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            writer.open()
            for topic, msgtype in self._topics.items():
                self._connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
        except (WriterError, OSError) as exc:
            msg = f'cannot write bag {self.path}: {exc}'
            raise BagError(msg) from exc
        self._writer = writer
        return self

    def close(self) -> None:
        """Finish the bag (writes its index and metadata.yaml); a no-op when not open."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except (WriterError, OSError) as exc:
                msg = f'cannot finish bag {self.path}: {exc}'
                raise BagError(msg) from exc

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> None:
        self.close()

    def write_raw(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Write one message already serialised as CDR on ``topic`` at ``log_time_ns`` [ns]."""
        if self._writer is None:
            msg = f'bag {self.path} is not open for writing'
            raise BagError(msg)
        if topic not in self._connections:
            msg = f'bag {self.path} has no topic {topic!r} (has {sorted(self._connections)})'
            raise BagError(msg)
        try:
            self._writer.write(self._connections[topic], int(log_time_ns), data)
        except (WriterError, OSError) as exc:
            msg = f'cannot write to bag {self.path}: {exc}'
            raise BagError(msg) from exc
        self.counts[topic] += 1

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialise a ``rosbags`` message (of the topic's type) and write it."""
        msgtype = self._topics.get(topic)
        if msgtype is None:
            text = f'bag {self.path} has no topic {topic!r} (has {sorted(self._topics)})'
            raise BagError(text)
        self.write_raw(topic, log_time_ns, jazzy_typestore().serialize_cdr(msg, msgtype))


# --- message builders (ROS 2 Jazzy, rosbags dataclasses) -------------------------------------


def _types() -> Any:
    return jazzy_typestore().types


def header(stamp_ns: int, frame_id: str) -> Any:
    """Return a ``std_msgs/Header`` at ``stamp_ns`` [ns] in ``frame_id``."""
    t = _types()
    sec, nanosec = ns_to_time(stamp_ns)
    return t['std_msgs/msg/Header'](
        stamp=t['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def laser_scan(
    stamp_ns: int,
    frame_id: str,
    *,
    angle_min: float,
    angle_increment: float,
    ranges: ArrayLike,
    range_min: float,
    range_max: float,
    scan_time: float = 0.0,
    intensities: ArrayLike | None = None,
) -> Any:
    """Return a ``sensor_msgs/LaserScan``; beam ``i`` at ``angle_min + i increment`` [rad]."""
    r = np.asarray(ranges, dtype=np.float32).reshape(-1)
    inten = (
        np.zeros(0, dtype=np.float32)
        if intensities is None
        else np.asarray(intensities, dtype=np.float32).reshape(-1)
    )
    n = r.size
    return _types()[SCAN_TYPE](
        header=header(stamp_ns, frame_id),
        angle_min=float(angle_min),
        angle_max=float(angle_min + angle_increment * max(n - 1, 0)),
        angle_increment=float(angle_increment),
        time_increment=float(scan_time / n) if n and scan_time > 0.0 else 0.0,
        scan_time=float(scan_time),
        range_min=float(range_min),
        range_max=float(range_max),
        ranges=r,
        intensities=inten,
    )


def _pose_msg(pose: ArrayLike) -> Any:
    t = _types()
    x, y, theta = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
    return t['geometry_msgs/msg/Pose'](
        position=t['geometry_msgs/msg/Point'](x=x, y=y, z=0.0),
        orientation=t['geometry_msgs/msg/Quaternion'](
            x=0.0, y=0.0, z=math.sin(0.5 * theta), w=math.cos(0.5 * theta)
        ),
    )


def _twist_msg(linear: float, angular: float) -> Any:
    t = _types()
    vec = t['geometry_msgs/msg/Vector3']
    return t[TWIST_TYPE](
        linear=vec(x=float(linear), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=float(angular))
    )


def odometry(
    stamp_ns: int,
    pose: ArrayLike,
    *,
    frame_id: str = 'odom',
    child_frame_id: str = 'base_link',
    linear: float = 0.0,
    angular: float = 0.0,
    pose_covariance: ArrayLike | None = None,
) -> Any:
    """Return a ``nav_msgs/Odometry`` with the ``(3,)`` pose and the twist ``[m/s]``, ``[rad/s]``.

    ``pose_covariance`` is the ``(6, 6)`` (or 36) row-major covariance; zeros when omitted.
    """
    t = _types()
    cov = (
        np.zeros(36)
        if pose_covariance is None
        else np.asarray(pose_covariance, dtype=float).reshape(36)
    )
    return t[ODOM_TYPE](
        header=header(stamp_ns, frame_id),
        child_frame_id=child_frame_id,
        pose=t['geometry_msgs/msg/PoseWithCovariance'](pose=_pose_msg(pose), covariance=cov),
        twist=t['geometry_msgs/msg/TwistWithCovariance'](
            twist=_twist_msg(linear, angular), covariance=np.zeros(36)
        ),
    )


def twist(linear: float, angular: float) -> Any:
    """Return a ``geometry_msgs/Twist`` [m/s], [rad/s]."""
    return _twist_msg(linear, angular)


def twist_stamped(stamp_ns: int, linear: float, angular: float, frame_id: str = '') -> Any:
    """Return a ``geometry_msgs/TwistStamped`` [m/s], [rad/s]."""
    return _types()[TWIST_STAMPED_TYPE](
        header=header(stamp_ns, frame_id), twist=_twist_msg(linear, angular)
    )


def pose_stamped(stamp_ns: int, pose: ArrayLike, frame_id: str = 'map') -> Any:
    """Return a ``geometry_msgs/PoseStamped`` of the ``(3,)`` pose."""
    return _types()[POSE_STAMPED_TYPE](header=header(stamp_ns, frame_id), pose=_pose_msg(pose))
