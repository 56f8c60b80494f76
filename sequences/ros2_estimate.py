"""A localizer's output as ROS 2 messages in an MCAP file, streamed frame by frame, the way nav2's AMCL publishes.

Topics (``EstimateTopics``; nav2's names where nav2 has one):

    /amcl_pose          geometry_msgs/msg/PoseWithCovarianceStamped  the estimate T_map_base, frame "map"
    /particlecloud      geometry_msgs/msg/PoseArray                  the particles (at most ``max_particles``)
    /tf                 tf2_msgs/msg/TFMessage                       the correction map -> odom
    /localization/path  nav_msgs/msg/Path                            the estimates so far (nav2 has no such topic:
                                                                     the name is ours, under /localization)

Per ``write(stamp_ns, ...)`` every message is stamped ``stamp_ns`` (header stamps, MCAP log and publish times):
- the estimate, if there is one: ``pose`` = T_map_base, ``covariance`` = ``cov_6x6`` row-major. Its order and
  units are ROS's (and AMCL's): x, y, z (m) in the map frame, then rotations (rad) about the map's fixed X, Y, Z
  axes (roll, pitch, yaw for small angles). The caller computes it; it is written as given (None: zeros).
- the particles, if given: all of them when there are at most ``max_particles``, else ``max_particles`` drawn
  by systematic resampling on their weights with the writer's own generator (``rng_seed``), so runs repeat.
  Particles are published on frames without an estimate too (AMCL publishes its cloud before it converges).
- map -> odom on /tf: ``T_map_odom = T_map_base @ inv(T_odom_base)``, so that map -> odom composed with the
  odometry's odom -> base gives the estimate. A frame without odometry (``T_odom_base`` None) republishes the
  last correction, if there is one, else nothing. Only map -> odom is published: odom -> base is the odometry's.
- the path: on every ``path_every``-th estimate (the 1st, the 1+path_every-th, ...) and, at ``close()``, once
  more if the last estimate was not yet in one; it holds the last ``max_path_poses`` estimates. Each message
  repeats the whole path (72 bytes a pose; 0.7 MB once 10000 are held). The chunks' zstd compression takes most
  of that away, but not its time: with ``path_every=1`` the path makes up most of a long run's file and a growing
  share of each frame's writing time. For long runs raise ``path_every`` (30 at 30 Hz: one a second).
- a frame without an estimate (``T_map_base`` None) publishes nothing on the pose, tf and path topics.

Frames are written in the order given; they are expected in stamp order (MCAP readers sort by log time through
the file's index, so a stamp out of order is still read in its place).

``copy_from(bag)`` copies every message of another MCAP bag (with its schemas, channels, metadata records and
attachments, as raw bytes), so that one file holds the recording and the estimate. Called before the first frame,
the copy is merged: each ``write`` first copies the input's messages logged up to its stamp, and ``close()`` the
rest, so the whole file is in log-time order. Called later, what is older than the last frame is copied at once
(after the frames already written), the rest merged as before. An input topic that is one of ours must be /tf
of type tf2_msgs/msg/TFMessage (the copy and our map -> odom then share one channel, as publishers share /tf in
ROS); any other clash is an OptionError.

Every schema is a complete ros2msg definition (every dependency in a ``MSG:`` block), so any ROS 2 tool decodes
the file. The messages are encoded here (little-endian CDR, the layout ROS 2 uses) with numpy: a 10000-pose Path
is encoded thousands of times faster than by mcap_ros2's generic encoder. A metadata record named
"cvae-reloc-estimate" lists the topics, frames, conventions and counts.

The file is written under a temporary name beside ``path`` and renamed into place by ``close()`` (or the end of
a ``with`` block); an exception inside the ``with``, or ``abort()``, removes the temporary, so nothing is ever
left at ``path`` half-written. Inside a ``reloc_io.OutputSet``, pass its ``tmp(flag)`` path with
``overwrite=True`` (that temporary already exists).
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import json
import numbers
import struct
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from scipy.spatial.transform import Rotation

from reloc_io import atomic_output, output_error

from ._common import OptionError, checked_option
from .errors import FormatError, MissingDataError
from .geometry import check_pose, invert_T
from .mcap_bag import BagRecords, full_name, ros2msg_schema

META_NAME = "cvae-reloc-estimate"
META_VERSION = "1"
MAX_PATH_POSES = 10000
TYPES = {"pose": "geometry_msgs/PoseWithCovarianceStamped", "particles": "geometry_msgs/PoseArray",
         "tf": "tf2_msgs/TFMessage", "path": "nav_msgs/Path"}
_MAX_STAMP_NS = 2**31 * 10**9  # builtin_interfaces/Time holds the seconds in an int32
_ROTATION_TOL = 1e-3  # as geometry.check_pose


@dataclass(frozen=True)
class EstimateTopics:
    """Topic and frame names (nav2's by default; nav2 has no path topic, so that name is ours)."""

    pose: str = "/amcl_pose"  # geometry_msgs/msg/PoseWithCovarianceStamped
    particles: str = "/particlecloud"  # geometry_msgs/msg/PoseArray
    tf: str = "/tf"  # tf2_msgs/msg/TFMessage, map -> odom
    path: str = "/localization/path"  # nav_msgs/msg/Path of the estimates so far
    map_frame: str = "map"
    odom_frame: str = "odom"
    base_frame: str = "camera"  # the frame the estimate is the pose of (our odometry's child frame)


# ---- CDR: the serialization of ROS 2 messages --------------------------------------------------------
class _Cdr:
    """A little-endian plain-CDR message; alignment counts from the end of the 4-byte encapsulation header."""

    def __init__(self, pad: int = 0):
        self.buf = bytearray(b"\x00\x01\x00\x00" + bytes(pad))

    def _align(self, n: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % n)

    def uint32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def string(self, s: str) -> None:
        data = s.encode() + b"\x00"  # the length counts the terminating NUL
        self.uint32(len(data))
        self.buf += data

    def header(self, ns: int, frame_id: str) -> None:
        sec, nanosec = divmod(ns, 1_000_000_000)
        self._align(4)
        self.buf += struct.pack("<iI", sec, nanosec)
        self.string(frame_id)

    def float64s(self, values) -> None:
        self._align(8)
        self.buf += np.ascontiguousarray(values, dtype="<f8").tobytes()

    def raw(self, data: bytes) -> None:
        self.buf += data


def _pose7(T: np.ndarray) -> np.ndarray:
    """geometry_msgs/Pose as 7 floats: position x y z, orientation x y z w (ROS and scipy put w last)."""
    return np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat()])


def _pose_stamped(ns: int, frame_id: str, pose7: np.ndarray, offset: int) -> bytes:
    """A PoseStamped starting at payload offset ``offset`` (mod 8): its padding depends on where it starts."""
    c = _Cdr(pad=offset)
    c.header(ns, frame_id)
    c.float64s(pose7)
    return bytes(c.buf[4 + offset:])


class _PathPoses:
    """The latest ``cap`` estimates of the path, each also kept as its PoseStamped bytes laid out from an 8-aligned
    start (as every element of a Path but the first starts: each ends with a float64), side by side in one array
    so that a Path message is one copy, not ten thousand encodings."""

    def __init__(self, cap: int, frame_id: str):
        self.cap, self.frame_id = cap, frame_id
        self.row_len = len(_pose_stamped(0, frame_id, np.zeros(7), 0))
        self._alloc(min(2 * cap, 1024))
        self.start = self.end = 0

    def _alloc(self, size: int) -> None:
        self.rows = np.empty((size, self.row_len), np.uint8)
        self.stamps = np.empty(size, np.int64)
        self.poses = np.empty((size, 7))

    def __len__(self) -> int:
        return self.end - self.start

    def append(self, ns: int, pose7: np.ndarray) -> None:
        if self.end == len(self.stamps):  # full: grow up to twice the cap, then move the latest to the front
            keep = slice(self.end - min(len(self), self.cap - 1), self.end)
            old = self.rows[keep], self.stamps[keep], self.poses[keep]
            if len(self.stamps) < 2 * self.cap:
                self._alloc(min(2 * len(self.stamps), 2 * self.cap))
            n = len(old[1])
            self.rows[:n], self.stamps[:n], self.poses[:n] = old
            self.start, self.end = 0, n
        self.rows[self.end] = np.frombuffer(_pose_stamped(ns, self.frame_id, pose7, 0), np.uint8)
        self.stamps[self.end], self.poses[self.end] = ns, pose7
        self.end += 1
        self.start = max(self.start, self.end - self.cap)

    def message(self, ns: int) -> bytearray:
        """The nav_msgs/Path stamped ``ns`` holding these poses."""
        c = _Cdr()
        c.header(ns, self.frame_id)
        c.uint32(len(self))
        if len(self):
            offset = (len(c.buf) - 4) % 8
            c.raw(_pose_stamped(int(self.stamps[self.start]), self.frame_id, self.poses[self.start], offset))
            c.raw(self.rows[self.start + 1:self.end].data)
        return c.buf

    @property
    def last_stamp(self) -> int:
        return int(self.stamps[self.end - 1])


def _systematic_indices(w_N: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """``m`` indices drawn by systematic resampling: index i about m * w_i times (floor or ceil)."""
    cdf = np.cumsum(w_N)
    cdf /= cdf[-1]
    u = (rng.random() + np.arange(m)) / m
    return np.minimum(np.searchsorted(cdf, u, side="right"), len(w_N) - 1)


# ---- the writer ----------------------------------------------------------------------------------------
class _Discarded(Exception):
    """Thrown into the atomic output to make it remove its temporary."""


class EstimateBagWriter:
    """Streams a localizer's estimates into an MCAP bag at ``path`` (see the module doc).

    ``max_particles``: the most poses per PoseArray. ``path_every``: a Path on every that many estimates.
    ``max_path_poses``: the most poses a Path holds (the latest). ``overwrite``: replace an existing ``path``
    (else OutputExistsError, before anything is written). ``rng_seed``: seeds the particle decimation.
    """

    def __init__(self, path: str | Path, *, topics: EstimateTopics | None = None, max_particles: int = 500,
                 path_every: int = 1, max_path_poses: int = MAX_PATH_POSES, overwrite: bool = False,
                 rng_seed: int = 0):
        self.path = Path(path)
        self.topics = topics or EstimateTopics()
        self.max_particles = checked_option(self.path, "max_particles", max_particles, int, lo=1)
        self.path_every = checked_option(self.path, "path_every", path_every, int, lo=1)
        self.max_path_poses = checked_option(self.path, "max_path_poses", max_path_poses, int, lo=1)
        self.rng_seed = rng_seed
        self._check_topics()
        self._rng = np.random.default_rng(rng_seed)
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._channel_ids: dict[str, int] = {}  # our kinds ("pose", ...) -> channel id
        self._copied_channel_ids: dict[tuple, int] = {}
        self._sequence = dict.fromkeys(TYPES, 0)
        self._counts = dict.fromkeys(TYPES, 0)
        self._frames = self._estimates = 0
        self._last_stamp: int | None = None
        self._T_map_odom: np.ndarray | None = None
        self._path = _PathPoses(self.max_path_poses, self.topics.map_frame)
        self._path_stale = False  # estimates since the last Path
        self._pending = iter(())  # messages of copied bags not yet written, in log-time order
        self._head = None
        self._sources: list[dict] = []
        self._state = "open"
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_output(self.path, overwrite=overwrite))
        try:
            stream = self._stack.enter_context(open(tmp, "wb"))
            self._mcap = McapWriter(stream, compression=CompressionType.ZSTD)
            self._mcap.start(profile="ros2", library="cvae-reloc sequences.ros2_estimate")
        except BaseException as exc:
            self._state = "aborted"
            self._stack.__exit__(type(exc), exc, exc.__traceback__)
            raise

    def _check_topics(self) -> None:
        t = self.topics
        names = [t.pose, t.particles, t.tf, t.path]
        for name in [*names, t.map_frame, t.odom_frame, t.base_frame]:
            if not isinstance(name, str) or not name:
                raise OptionError(f"{self.path}: option topics: names must be non-empty strings, got {t}")
        if len(set(names)) < len(names):
            raise OptionError(f"{self.path}: option topics: the four topics must differ, got {', '.join(names)}")

    # -- the API --
    def write(self, stamp_ns: int, T_map_base: np.ndarray | None, cov_6x6: np.ndarray | None = None,
              particles: np.ndarray | tuple[np.ndarray, np.ndarray] | None = None,
              weights_N: np.ndarray | None = None, T_odom_base: np.ndarray | None = None) -> None:
        """Publish one frame stamped ``stamp_ns`` (int ns since the epoch of the recording's header stamps).

        ``T_map_base``: the estimate (4x4) or None (none yet). ``cov_6x6``: its covariance (see the module doc;
        None: zeros). ``particles``: (N, 4, 4) poses T_map_base, or a tuple (R_N33, t_N3), or None;
        ``weights_N``: their weights (None: equal). ``T_odom_base``: the odometry's pose for this frame, or None.
        Every value is checked before anything is written: a bad one raises FormatError naming it and the stamp,
        and the frame writes nothing.
        """
        self._check_open()
        ns = self._checked_stamp(stamp_ns)
        T = self._checked_T(T_map_base, "T_map_base", ns)
        T_odom = self._checked_T(T_odom_base, "T_odom_base", ns)
        cov = self._checked_cov(cov_6x6, ns) if T is not None else None
        cloud = None if particles is None else self._checked_particles(particles, weights_N, ns)
        with self._writing():
            self._drain(until=ns)
            if cloud is not None:
                self._write_particles(ns, *cloud)
            if T is not None:
                self._write_estimate(ns, T, cov, T_odom)
            self._frames += 1
            self._last_stamp = ns if self._last_stamp is None else max(self._last_stamp, ns)

    def copy_from(self, input_mcap_path: str | Path) -> int:
        """Copy every message of another MCAP bag (a ``.mcap`` file or a rosbag2 folder holding one) into this
        one, with its schemas, channels, metadata records and attachments; returns how many messages it holds
        (all are written by ``close()`` at the latest; see the module doc for the order)."""
        self._check_open()
        src = Path(input_mcap_path)
        if src.is_dir():
            found = sorted(src.glob("*.mcap"))
            if len(found) != 1:
                raise MissingDataError(f"{src}: a rosbag2 folder to copy must hold one .mcap file, found "
                                       f"{len(found)}")
            src = found[0]
        if not src.is_file():
            raise MissingDataError(f"{src}: no such MCAP file to copy")
        try:
            stream = open(src, "rb")
        except OSError as exc:
            raise FormatError(src, f"cannot open the MCAP file to copy ({exc.strerror or exc})") from None
        try:
            try:
                reader, summary = self._open_input(src, stream)
                with self._input_errors(src):
                    stats = summary.statistics
                    count = stats.message_count if stats is not None else sum(1 for _ in reader.iter_messages())
                    metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata() if m.name != META_NAME]
                    attachments = list(reader.iter_attachments())
            except FormatError:
                # A bag cut short or with a damaged chunk (its reader warned already): every complete message.
                reader = summary = BagRecords(src)
                count = sum(1 for _ in reader.iter_messages())
                metadata = [(k, v) for k, v in reader.metadata.items() if k != META_NAME]
                attachments = reader.attachments
            channel_ids = self._register_copied_channels(src, summary)
        except BaseException:
            stream.close()
            raise
        self._stack.enter_context(stream)  # read as the frames come; closed with the output
        source = {"path": str(src), "messages": count}
        self._sources.append(source)
        with self._writing():
            for name, pairs in metadata:
                self._mcap.add_metadata(name, pairs)
            for a in attachments:
                self._mcap.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            messages = self._input_messages(src, reader, channel_ids)
            rest = self._pending if self._head is None else itertools.chain([self._head], self._pending)
            self._pending = heapq.merge(rest, messages, key=lambda item: item[0])
            self._head = next(self._pending, None)
            if self._last_stamp is not None:
                self._drain(until=self._last_stamp)
        return count

    def close(self) -> Path:
        """Write what is left (the copied messages after the last frame, the final path, the metadata), finish
        the file and rename it into place; returns ``path``."""
        if self._state == "closed":
            return self.path
        self._check_open()
        with self._writing():
            if self._path_stale:
                self._write_path(self._path.last_stamp)
            self._drain()
            self._mcap.add_metadata(META_NAME, self._metadata())
            self._mcap.finish()
        self._state = "closed"
        try:
            self._stack.close()  # closes the files, renames the temporary into place
        except BaseException:
            self._state = "aborted"  # the temporary is gone (atomic_output removed it)
            raise
        return self.path

    def abort(self) -> None:
        """Give up: remove the temporary; nothing is left at ``path`` (an existing file there is kept)."""
        if self._state != "open":
            return
        self._state = "aborted"
        self._stack.__exit__(_Discarded, _Discarded(), None)

    def __enter__(self) -> EstimateBagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is None:
            self.close()
        else:
            self.abort()
        return False

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far on each of our topics (by kind: pose, particles, tf, path)."""
        return dict(self._counts)

    # -- checks (before anything is written) --
    def _check_open(self) -> None:
        if self._state != "open":
            raise ValueError(f"{self.path}: the estimate writer is already {self._state}")

    def _checked_stamp(self, stamp_ns) -> int:
        ok = isinstance(stamp_ns, numbers.Integral) and not isinstance(stamp_ns, bool)
        if not ok or not 0 <= int(stamp_ns) < _MAX_STAMP_NS:
            raise FormatError(self.path, "expected an integer number of nanoseconds in [0, 2**31 s), got "
                              f"{stamp_ns!r}", field="stamp_ns")
        return int(stamp_ns)

    def _checked_T(self, T, name: str, ns: int) -> np.ndarray | None:
        if T is None:
            return None
        return check_pose(np.asarray(T, dtype=float), self.path, field=f"{name} at stamp {ns} ns")

    def _checked_cov(self, cov, ns: int) -> np.ndarray:
        field = f"cov_6x6 at stamp {ns} ns"
        if cov is None:
            return np.zeros(36)
        c = np.asarray(cov, dtype=float)
        if c.shape not in ((6, 6), (36,)):
            raise FormatError(self.path, f"expected a 6x6 covariance, got shape {c.shape}", field=field)
        if not np.all(np.isfinite(c)):
            raise FormatError(self.path, "covariance contains NaN or inf", field=field)
        c = c.reshape(36)
        if np.any(c[::7] < 0):
            raise FormatError(self.path, f"negative variances on the diagonal {c[::7].tolist()}", field=field)
        return c

    def _checked_particles(self, particles, weights_N, ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_M33, t_M3) of the particles to publish: all, or ``max_particles`` resampled on the weights."""
        field = f"particles at stamp {ns} ns"
        if isinstance(particles, tuple):
            if len(particles) != 2:
                raise FormatError(self.path, f"expected (R_N33, t_N3), got a tuple of {len(particles)}", field=field)
            R, t = (np.asarray(a, dtype=float) for a in particles)
        else:
            T = np.asarray(particles, dtype=float)
            if T.ndim != 3 or T.shape[1:] != (4, 4):
                raise FormatError(self.path, f"expected (N, 4, 4) poses, got shape {T.shape}", field=field)
            R, t = T[:, :3, :3], T[:, :3, 3]
        n = len(R)
        if R.shape != (n, 3, 3) or t.shape != (n, 3):
            raise FormatError(self.path, f"expected R (N, 3, 3) and t (N, 3), got {R.shape} and {t.shape}",
                              field=field)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise FormatError(self.path, "poses contain NaN or inf", field=field)
        if weights_N is None:
            w = np.full(n, 1.0)
        else:
            w = np.asarray(weights_N, dtype=float)
            wfield = f"weights_N at stamp {ns} ns"
            if w.shape != (n,):
                raise FormatError(self.path, f"expected {n} weights, got shape {w.shape}", field=wfield)
            if not np.all(np.isfinite(w)) or np.any(w < 0) or (n and w.sum() <= 0):
                raise FormatError(self.path, "weights must be finite, >= 0 and not all 0", field=wfield)
        state = self._rng.bit_generator.state  # a refused frame leaves the draws of the next ones as they were
        if n > self.max_particles:
            keep = _systematic_indices(w, self.max_particles, self._rng)
            R, t = R[keep], t[keep]
        # Only the rotations published are checked (all of 2000 particles would be a large share of a frame's writing).
        err = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(initial=0.0)
        if err > _ROTATION_TOL or np.any(np.linalg.det(R) < 0):
            self._rng.bit_generator.state = state
            raise FormatError(self.path, f"rotations are not orthonormal (|R^T R - I| up to {err:.2g})", field=field)
        return R, t

    # -- messages --
    def _write_particles(self, ns: int, R_M33: np.ndarray, t_M3: np.ndarray) -> None:
        c = _Cdr()
        c.header(ns, self.topics.map_frame)
        c.uint32(len(R_M33))
        if len(R_M33):
            c.float64s(np.hstack([t_M3, Rotation.from_matrix(R_M33).as_quat()]))
        self._emit("particles", ns, c.buf)

    def _write_estimate(self, ns: int, T: np.ndarray, cov_36: np.ndarray, T_odom: np.ndarray | None) -> None:
        pose7 = _pose7(T)
        c = _Cdr()
        c.header(ns, self.topics.map_frame)
        c.float64s(np.concatenate([pose7, cov_36]))
        self._emit("pose", ns, c.buf)

        if T_odom is not None:
            self._T_map_odom = T @ invert_T(T_odom)
        if self._T_map_odom is not None:  # without odometry for this frame: the last correction, once more
            c = _Cdr()
            c.uint32(1)
            c.header(ns, self.topics.map_frame)
            c.string(self.topics.odom_frame)
            c.float64s(_pose7(self._T_map_odom))  # Transform: translation, then rotation x y z w, as a Pose
            self._emit("tf", ns, c.buf)

        self._path.append(ns, pose7)
        self._path_stale = True
        if self._estimates % self.path_every == 0:
            self._write_path(ns)
        self._estimates += 1

    def _write_path(self, ns: int) -> None:
        self._emit("path", ns, self._path.message(ns))
        self._path_stale = False

    def _emit(self, kind: str, ns: int, data: bytearray) -> None:
        self._mcap.add_message(self._channel(kind), log_time=ns, data=bytes(data), publish_time=ns,
                               sequence=self._sequence[kind])
        self._sequence[kind] += 1
        self._counts[kind] += 1

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        if key not in self._schema_ids:
            self._schema_ids[key] = self._mcap.register_schema(name, encoding, data)
        return self._schema_ids[key]

    def _channel(self, kind: str) -> int:
        """Our channel for ``kind``, registered on first use (a topic never published gets none)."""
        if kind not in self._channel_ids:
            short = TYPES[kind]
            sid = self._schema_id(full_name(short), SchemaEncoding.ROS2, ros2msg_schema(short).encode())
            self._channel_ids[kind] = self._mcap.register_channel(getattr(self.topics, kind), MessageEncoding.CDR,
                                                                  sid)
        return self._channel_ids[kind]

    def _metadata(self) -> dict[str, str]:
        t = self.topics
        return {
            "version": META_VERSION,
            "topics": json.dumps({k: getattr(t, k) for k in TYPES}),
            "types": json.dumps({k: full_name(v) for k, v in TYPES.items()}),
            "frames": json.dumps({"map": t.map_frame, "odom": t.odom_frame, "base": t.base_frame}),
            "estimate": f"pose of {t.base_frame} in {t.map_frame} (T_map_base)",
            "covariance": "row-major 6x6 over x, y, z (m, map frame) and rotations about the map's fixed X, Y, Z "
                          "axes (rad), as AMCL; as given by the localizer, zeros where it gave none",
            "tf": f"{t.map_frame} -> {t.odom_frame} = T_map_base @ inv(T_odom_base); a frame without odometry "
                  "republishes the last correction",
            "particles": f"all, or {self.max_particles} by systematic resampling on the weights "
                         f"(seed {self.rng_seed})",
            "path": f"every {self.path_every} estimates and after the last, the latest {self.max_path_poses} poses",
            "frames_written": str(self._frames),
            "frames_with_estimate": str(self._estimates),
            "message_counts": json.dumps({getattr(t, k): n for k, n in self._counts.items()}),
            "copied_from": json.dumps(self._sources),
            "settings": json.dumps({**asdict(t), "max_particles": self.max_particles, "path_every": self.path_every,
                                    "max_path_poses": self.max_path_poses, "rng_seed": self.rng_seed}),
        }

    # -- copying --
    @contextlib.contextmanager
    def _input_errors(self, src: Path):
        try:
            yield
        except (McapError, ValueError, EOFError, StopIteration, struct.error) as exc:
            raise FormatError(src, f"cannot read the MCAP file to copy ({type(exc).__name__}: {exc})") from None
        except OSError as exc:
            raise FormatError(src, f"cannot read the MCAP file to copy ({exc.strerror or exc})") from None

    def _open_input(self, src: Path, stream):
        with self._input_errors(src):
            reader = make_reader(stream)
            summary = reader.get_summary()
        if summary is None:
            raise FormatError(src, "has no summary section (an unfinished recording? `mcap recover` rebuilds it)")
        return reader, summary

    def _register_copied_channels(self, src: Path, summary) -> dict[int, int]:
        """Input channel id -> ours; each input schema and channel registered once, as raw bytes."""
        ours = {getattr(self.topics, k): k for k in TYPES}
        for ch in summary.channels.values():  # every clash first, so that a refused input registers nothing
            schema = summary.schemas.get(ch.schema_id)
            type_name = schema.name if schema is not None else "no schema"
            shares_tf = (ours.get(ch.topic) == "tf" and type_name == full_name(TYPES["tf"])
                         and ch.message_encoding == MessageEncoding.CDR)
            if ch.topic in ours and not shares_tf:
                raise OptionError(f"{src}: topic {ch.topic} ({type_name}) is one this writer publishes "
                                  f"({full_name(TYPES[ours[ch.topic]])}); name another in EstimateTopics("
                                  f"{ours[ch.topic]}=...)")
        out = {}
        with self._writing():
            for cid, ch in summary.channels.items():
                if ours.get(ch.topic) == "tf":
                    out[cid] = self._channel("tf")  # one /tf channel, as one /tf topic in ROS
                    continue
                schema = summary.schemas.get(ch.schema_id)
                sid = 0 if schema is None else self._schema_id(schema.name, schema.encoding, schema.data)
                key = (ch.topic, ch.message_encoding, sid, tuple(sorted(ch.metadata.items())))
                if key not in self._copied_channel_ids:
                    self._copied_channel_ids[key] = self._mcap.register_channel(ch.topic, ch.message_encoding, sid,
                                                                                dict(ch.metadata))
                out[cid] = self._copied_channel_ids[key]
        return out

    def _input_messages(self, src: Path, reader, channel_ids: dict[int, int]):
        """The input's messages in log-time order as (log time, our channel id, message)."""
        with self._input_errors(src):
            # A damaged bag's messages come in file order (recorders log in time order; a merge needs sorted input).
            ordered = {} if isinstance(reader, BagRecords) else {"log_time_order": True}
            for _schema, channel, message in reader.iter_messages(**ordered):
                yield message.log_time, channel_ids[channel.id], message

    def _drain(self, until: int | None = None) -> None:
        """Write the copied messages logged up to ``until`` (all of them without)."""
        while self._head is not None and (until is None or self._head[0] <= until):
            _, cid, m = self._head
            self._mcap.add_message(cid, log_time=m.log_time, data=m.data, publish_time=m.publish_time,
                                   sequence=m.sequence)
            self._head = next(self._pending, None)

    @contextlib.contextmanager
    def _writing(self):
        """A failed write (no space, a size limit) leaves a broken file: remove it, and say which output."""
        try:
            yield
        except OSError as exc:
            self.abort()
            raise output_error(exc, self.path) from None
