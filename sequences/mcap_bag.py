"""ROS 2 bags in MCAP: read a camera + odometry + ground-truth recording, and write one.

Topics (defaults; every one can be changed, and the reader falls back to the one channel of the
right type when a default name is absent):

    /camera/image/compressed  sensor_msgs/msg/CompressedImage (jpeg/png)   or
    /camera/image_raw         sensor_msgs/msg/Image (rgb8, bgr8, mono8)
    /camera/camera_info       sensor_msgs/msg/CameraInfo (k = fx 0 cx 0 fy cy 0 0 1; no distortion)
    /odom                     nav_msgs/msg/Odometry, CUMULATIVE pose of the robot in frame "odom"
    /ground_truth/pose        geometry_msgs/msg/PoseStamped, T_world_cam in frame "world"
    /initialpose              geometry_msgs/msg/PoseWithCovarianceStamped, optional: poses an operator gave
                              (RViz / Foxglove "2D Pose Estimate"), of the base in frame "map" (or "world")
    /camera/depth/image_raw   sensor_msgs/msg/Image (16UC1 mm or 32FC1 m), optional, registered to the
                              colour image (same size); no fallback by type (raw colour images share it):
                              the topic named by ``depth_topic``, else the one of ``DEPTH_TOPICS`` present

Frames and conventions: the camera frame ("camera") has OpenCV axes (x right, y down, z forward), which
is also ROS's optical-frame convention. We publish the camera's own pose as the odometry pose (base =
camera: ``child_frame_id`` is "camera"); the odometry starts at the identity, so "odom" is the first
camera pose. For bags whose odometry and ground truth describe a robot base other than the camera,
pass ``T_base_cam`` (the camera in the base frame) and poses become ``T_x_base @ T_base_cam``.

Reading: every image message is one frame, stamped with its ``header.stamp`` (log time when stamps are
unset), in stamp order whatever order the messages were logged in. Ground truth and odometry are sorted by
stamp too and matched to each image stamp by interpolation (linear in translation, slerp in rotation) between
the bracketing messages, each at most ``max_time_gap_s`` away; at the ends the nearest message within
``max_time_gap_s`` is used.

- Ground truth is optional (a robot's own recording has none): a frame without a ground-truth message that
  close keeps its place with ``T_world_cam = None`` (a NaN row of ``poses_N44``); ``info()`` says how many
  frames have it. A ``ground_truth_topic`` named explicitly must exist.
- Odometry: ``T_prev_cur = inv(T_odom_prev) @ T_odom_cur``. A frame with no odometry message that close
  gets ``T_prev_cur = None`` and ``flags["odometry_gap"] = True``; the first frame after such a gap gets the
  motion since the LAST frame that had odometry, ``inv(T_odom[k]) @ T_odom[i]``, with
  ``flags["odometry_from"] = k``: a stall loses no motion. ``odometry_gaps`` lists the runs of frames after
  the first whose ``T_prev_cur`` is None, and ``info()`` gives their times. A bag without an odometry topic
  gets odometry derived from ground truth plus noise, as the datasets do, between consecutive frames that
  have ground truth (the same ``odometry_from`` rule across frames without); a bag with neither has none.
- Initial poses (``initial_poses``): every /initialpose message, at its stamp, moved to the camera by
  ``T_base_cam`` with its covariance; a localizer re-seeds there when the message comes, as AMCL does. No
  fallback by type: /amcl_pose, a localizer's own estimate, has the same type. ``initial_pose_topic=""``
  ignores them.
- Depth is not interpolated: each frame gets the depth message nearest its stamp, if one is at most
  ``depth_max_gap_s`` away, else ``depth_m = None``; depth pixels are converted only when a frame is loaded.
- Damaged files (a recorder that lost power, a bad disk) are read as far as they are readable: the file is
  read record by record without trusting its summary or footer (``_BagFile``). A file cut short is read up
  to its last complete record, with one ``TruncatedBagWarning`` saying where it ends and how many frames
  were read; a chunk that fails its CRC or does not decompress is skipped with one ``CorruptChunkWarning``
  naming its byte offset and the messages lost. ``info()["damage"]`` repeats both.

Writing (``write_mcap``): the sequence's initial poses (or those passed) on /initialpose, frame "map"; per
frame a CameraInfo, an image, (when the frame has ground truth) a PoseStamped,
(once some frame has odometry) an Odometry and (when it has ``depth_m``) a depth Image, all stamped
``round(timestamp * 1e9)`` ns. Things ROS has no message for go in an MCAP metadata record named
"cvae-reloc" (name, kidnapped frames, odometry gaps and the frames an increment starts from after one,
source info) and the true modes, when known, in an attachment "true_modes.npz". The Odometry of a frame in a
gap repeats the last pose (other tools see a continuous /odom); the metadata says it is a gap.
Schemas carry complete ros2msg definitions (every dependency in a ``MSG:`` block), so any ROS 2 MCAP tool
decodes the file.
"""

from __future__ import annotations

import io
import json
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
)
from mcap.stream_reader import CRCValidationError, breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from reloc_io import atomic_output

from ._common import (
    DEFAULT_ODOMETRY_NOISE,
    OptionError,
    check_image,
    checked_option,
    decode_image_rgb,
    encode_image,
    json_safe,
    pack_modes,
    unpack_modes,
)
from .base import Frame, InitialPose, Intrinsics, Sequence, ground_truth_summary
from .errors import FormatError, MissingDataError, SequenceError
from .geometry import check_pose, check_quat, invert_T, make_T, negative_eigenvalue
from .odometry import OdometryNoise, odometry_from_poses

try:  # mcap decompresses zstd chunks with it (an optional dependency of mcap's)
    from zstandard import ZstdError
except ImportError:  # pragma: no cover - then a zstd chunk is an unsupported compression, not damage
    ZstdError = McapError

META_NAME = "cvae-reloc"
META_VERSION = "1"
MODES_ATTACHMENT = "true_modes.npz"
WORLD_FRAME, ODOM_FRAME, CAMERA_FRAME, MAP_FRAME = "world", "odom", "camera", "map"
# The frames an initial pose may be given in: the model's world, which a localizer publishes as "map".
INITIAL_POSE_FRAMES = (MAP_FRAME, WORLD_FRAME, "")

# ---- ROS 2 message definitions (Humble/Jazzy), concatenated as rosbag2 writes them ----------------------
SEP = "=" * 80
MSGDEFS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "sensor_msgs/Image": ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
                          "uint8 is_bigendian\nuint32 step\nuint8[] data"),
    "sensor_msgs/RegionOfInterest": ("uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
                                     "bool do_rectify"),
    "sensor_msgs/CameraInfo": ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
                               "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
                               "uint32 binning_y\nsensor_msgs/RegionOfInterest roi"),
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "nav_msgs/Odometry": ("std_msgs/Header header\nstring child_frame_id\n"
                          "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist"),
    # What a localizer publishes (nav2 AMCL): the estimate, the particle cloud, map -> odom, the path.
    "geometry_msgs/PoseWithCovarianceStamped": "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose",
    "geometry_msgs/PoseArray": "std_msgs/Header header\ngeometry_msgs/Pose[] poses",
    "geometry_msgs/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
    "geometry_msgs/TransformStamped": ("std_msgs/Header header\nstring child_frame_id\n"
                                       "geometry_msgs/Transform transform"),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "nav_msgs/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses",
}
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
              "uint32", "int64", "uint64", "string", "wstring"}


def _dependencies(short: str) -> list[str]:
    """Every message type ``short`` uses, depth first, each once (``short`` excluded)."""
    out: list[str] = []

    def visit(t: str):
        for line in MSGDEFS[t].splitlines():
            ftype = line.split()[0].split("[")[0]
            if ftype not in PRIMITIVES and ftype not in out:
                out.append(ftype)
                visit(ftype)
    visit(short)
    return out


def ros2msg_schema(short: str) -> str:
    """The concatenated ros2msg text of ``short`` ("pkg/Type") with all its dependencies."""
    parts = [MSGDEFS[short]] + [f"{SEP}\nMSG: {dep}\n{MSGDEFS[dep]}" for dep in _dependencies(short)]
    return "\n".join(parts) + "\n"


def full_name(short: str) -> str:
    pkg, name = short.split("/")
    return f"{pkg}/msg/{name}"


def _short(schema_name: str) -> str:
    return schema_name.replace("/msg/", "/")


@dataclass(frozen=True)
class McapTopics:
    """Topic names. ``image=None``: /camera/image/compressed for jpeg/png, /camera/image_raw for raw."""

    image: str | None = None
    camera_info: str = "/camera/camera_info"
    odometry: str = "/odom"
    ground_truth: str = "/ground_truth/pose"
    depth: str = "/camera/depth/image_raw"
    initial_pose: str = "/initialpose"


COMPRESSED_TOPIC, RAW_TOPIC = "/camera/image/compressed", "/camera/image_raw"
IMAGE_TYPES = ("sensor_msgs/CompressedImage", "sensor_msgs/Image")
# Depth topics looked for when none is named: ours, then what common drivers publish (RealSense, OpenNI,
# Azure Kinect, OAK). Not every one is registered to the colour camera: a bag holding two of them must name one.
DEPTH_TOPICS = ("/camera/depth/image_raw", "/camera/aligned_depth_to_color/image_raw",
                "/camera/camera/aligned_depth_to_color/image_raw", "/camera/depth_registered/image_raw",
                "/camera/depth_registered/image_rect", "/camera/depth/image_rect_raw",
                "/camera/camera/depth/image_rect_raw", "/depth/image_rect_raw", "/depth/image_raw",
                "/depth_to_rgb/image_raw", "/stereo/depth")
# PoseStamped topics that are never ground truth: goals sent from rviz / nav2.
GOAL_TOPICS = ("/goal_pose", "/move_base_simple/goal")
DEPTH_ENCODINGS = ("16UC1", "32FC1")  # millimetres as uint16, metres as float32; 0 (or NaN for 32FC1) = none


# ---- small conversions ---------------------------------------------------------------------------------
def _stamp(ns: int) -> dict:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def _pose_msg(T: np.ndarray) -> dict:
    # ROS quaternions are x, y, z, w, as scipy's.
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"position": dict(zip("xyz", map(float, T[:3, 3]), strict=True)),
            "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}}


def _T_from_pose_msg(pose, path: Path, field: str) -> np.ndarray:
    o, p = pose.orientation, pose.position
    # ROS stores x, y, z, w; check_quat and the rest of the project take w first.
    q_wxyz = check_quat([o.w, o.x, o.y, o.z], path, field=f"{field}.orientation")
    t = np.array([p.x, p.y, p.z], dtype=float)
    if not np.all(np.isfinite(t)):
        raise FormatError(path, "position contains NaN or inf", field=f"{field}.position")
    return make_T(Rotation.from_quat([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]]).as_matrix(), t)


def _header_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def nearest_within(stamps_M: np.ndarray, query_N: np.ndarray, max_gap: int) -> np.ndarray:
    """For each query (int ns), the index of the nearest of the sorted ``stamps_M`` (the earlier on a tie),
    or -1 where none is at most ``max_gap`` away."""
    if len(stamps_M) == 0:
        return np.full(len(query_N), -1)
    j = np.searchsorted(stamps_M, query_N)  # stamps_M[j - 1] < query <= stamps_M[j]
    before, after = np.clip(j - 1, 0, len(stamps_M) - 1), np.clip(j, 0, len(stamps_M) - 1)
    d_before, d_after = np.abs(query_N - stamps_M[before]), np.abs(stamps_M[after] - query_N)
    best = np.where(d_after < d_before, after, before)
    return np.where(np.minimum(d_before, d_after) <= max_gap, best, -1)


def interpolate_poses(stamps_M: np.ndarray, poses_M44: np.ndarray, query_N: np.ndarray,
                      max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``query_N`` (int ns) from poses at sorted ``stamps_M``; returns (poses_N44, valid_N).

    Between two messages at most ``max_gap`` from the query: linear in translation, slerp in rotation.
    Outside the span: the end message if within ``max_gap``. Exact stamps return the message itself.
    """
    n = len(query_N)
    out = np.tile(np.eye(4), (n, 1, 1))
    valid = np.zeros(n, dtype=bool)
    if len(stamps_M) == 0:
        return out, valid
    j = np.searchsorted(stamps_M, query_N, side="right") - 1  # stamps_M[j] <= query
    for i, (q, k) in enumerate(zip(query_N, j, strict=True)):
        if k >= 0 and stamps_M[k] == q:
            out[i], valid[i] = poses_M44[k], True
        elif k < 0:
            if stamps_M[0] - q <= max_gap:
                out[i], valid[i] = poses_M44[0], True
        elif k == len(stamps_M) - 1:
            if q - stamps_M[k] <= max_gap:
                out[i], valid[i] = poses_M44[k], True
        elif q - stamps_M[k] <= max_gap and stamps_M[k + 1] - q <= max_gap:
            a = (q - stamps_M[k]) / (stamps_M[k + 1] - stamps_M[k])
            r0 = Rotation.from_matrix(poses_M44[k, :3, :3])
            r1 = Rotation.from_matrix(poses_M44[k + 1, :3, :3])
            # Slerp: r0 * exp(a * log(r0^-1 r1)).
            R = (r0 * Rotation.from_rotvec(a * (r0.inv() * r1).as_rotvec())).as_matrix()
            t = (1 - a) * poses_M44[k, :3, 3] + a * poses_M44[k + 1, :3, 3]
            out[i], valid[i] = make_T(R, t), True
    return out, valid


# ---- writing -------------------------------------------------------------------------------------------
def _depth_msg(depth_m, image_shape: tuple, encoding: str, header: dict, where: str) -> dict:
    """A sensor_msgs/Image of ``depth_m`` (metres, 0 = none), little-endian, rows unpadded."""
    h, w = image_shape[:2]
    if not isinstance(depth_m, np.ndarray) or depth_m.shape != (h, w) or depth_m.dtype.kind != "f":
        what = f"{depth_m.dtype} {depth_m.shape}" if isinstance(depth_m, np.ndarray) else type(depth_m).__name__
        raise FormatError(where, f"depth_m must be a float ({h}, {w}) array of metres like the image, "
                          f"got {what}", field="depth_m")
    d = depth_m.astype(np.float64)
    valid = np.isfinite(d) & (d > 0)
    if encoding == "16UC1":
        mm = np.round(np.where(valid, d, 0) * 1000)
        # Beyond 65.535 m does not fit in uint16: written as "no measurement" rather than clipped to a lie.
        data = np.where(mm <= 65535, mm, 0).astype("<u2")
    else:
        data = np.where(valid, d, np.nan).astype("<f4")  # REP 118: NaN where a float depth image has none
    return {"header": header, "height": h, "width": w, "encoding": encoding, "is_bigendian": 0,
            "step": w * data.itemsize, "data": data.tobytes()}


def write_mcap(seq: Sequence, path: str | Path, *, topics: McapTopics | None = None,
               image_format: str = "jpeg", jpeg_quality: int = 95, depth_encoding: str = "16UC1",
               metadata: dict | None = None, progress: bool = True, overwrite: bool = False,
               initial_poses: tuple[InitialPose, ...] | None = None) -> Path:
    """Write ``seq`` as a ROS 2 MCAP bag at ``path`` (atomically); returns ``path``.

    ``initial_poses``: poses given from outside, written on ``topics.initial_pose`` (None: the sequence's own).
    ``image_format``: "jpeg" (lossy, ``jpeg_quality``), "png" (lossless) or "raw" (sensor_msgs/Image rgb8).
    Frames with ``depth_m`` also get a depth Image on ``topics.depth``: ``depth_encoding`` "16UC1"
    (millimetres, rounded; 0 = none) or "32FC1" (metres; NaN = none).
    An existing ``path`` raises FileExistsError unless ``overwrite``. Timestamps must be >= 0 s.
    """
    if image_format not in ("jpeg", "png", "raw"):
        raise OptionError(f"{path}: image_format must be 'jpeg', 'png' or 'raw', got {image_format!r}")
    if depth_encoding not in DEPTH_ENCODINGS:
        raise OptionError(f"{path}: depth_encoding must be '16UC1' or '32FC1', got {depth_encoding!r}")
    topics = topics or McapTopics()
    image_topic = topics.image or (RAW_TOPIC if image_format == "raw" else COMPRESSED_TOPIC)
    path = Path(path)
    n = len(seq)
    if n == 0:
        raise SequenceError(f"{path}: refusing to write an empty sequence")
    stamps = seq.timestamps_N
    if np.any(stamps < 0) or not np.all(np.isfinite(stamps)):
        raise SequenceError(f"{path}: MCAP log times need finite timestamps >= 0 s; {seq.name} has "
                            f"{stamps.min()} s")
    intr = seq.intrinsics
    K = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    P = [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    kidnapped, gaps, modes = [], [], []
    odometry_from: dict[str, int] = {}  # frame -> the earlier frame its increment starts from (after a gap)
    T_odom_cam = np.eye(4)  # the odometry frame starts at the first camera pose
    T_odom_N: list[np.ndarray] = []  # per frame written
    has_odometry = False
    pending_odometry: list[tuple[int, np.ndarray]] = []
    depth_frames = 0
    with atomic_output(path, overwrite=overwrite) as tmp, open(tmp, "wb") as stream:
        writer = Ros2Writer(stream)
        image_type = "sensor_msgs/Image" if image_format == "raw" else "sensor_msgs/CompressedImage"
        schemas = {t: writer.register_msgdef(full_name(t), ros2msg_schema(t)) for t in (
            image_type, "sensor_msgs/CameraInfo", "nav_msgs/Odometry")}
        given = seq.initial_poses if initial_poses is None else tuple(initial_poses)
        if given:
            pose_type = "geometry_msgs/PoseWithCovarianceStamped"
            schemas[pose_type] = writer.register_msgdef(full_name(pose_type), ros2msg_schema(pose_type))
            for k, p in enumerate(given):
                if not (np.isfinite(p.timestamp) and p.timestamp >= 0):
                    raise SequenceError(f"{path}: initial pose {k}: timestamp {p.timestamp} s, expected >= 0")
                ns_p = int(round(float(p.timestamp) * 1e9))
                cov = np.asarray(p.covariance_66, dtype=float)
                writer.write_message(topics.initial_pose, schemas[pose_type], {
                    "header": {"stamp": _stamp(ns_p), "frame_id": MAP_FRAME},
                    "pose": {"pose": _pose_msg(np.asarray(p.T_world_cam, dtype=float)),
                             "covariance": [float(v) for v in cov.reshape(36)]}}, log_time=ns_p)
        for i, frame in enumerate(tqdm(seq, total=n, desc=f"writing {path.name}", unit="frame",
                                       disable=not progress)):
            check_image(frame.image, intr, f"{seq.name} frame {i}")
            ns = int(round(float(stamps[i]) * 1e9))
            h, w = frame.image.shape[:2]
            header = {"stamp": _stamp(ns), "frame_id": CAMERA_FRAME}
            writer.write_message(topics.camera_info, schemas["sensor_msgs/CameraInfo"], {
                "header": header, "height": h, "width": w, "distortion_model": "plumb_bob",
                "d": [0.0] * 5, "k": K, "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "p": P}, log_time=ns)
            if image_format == "raw":
                msg = {"header": header, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0,
                       "step": 3 * w, "data": np.ascontiguousarray(frame.image).tobytes()}
            else:
                ext = ".jpg" if image_format == "jpeg" else ".png"
                msg = {"header": header, "format": image_format,
                       "data": encode_image(frame.image, ext, jpeg_quality=jpeg_quality)}
            writer.write_message(image_topic, schemas[image_type], msg, log_time=ns)
            if frame.depth_m is not None:
                depth = _depth_msg(frame.depth_m, frame.image.shape, depth_encoding, header, f"{seq.name} frame {i}")
                if "sensor_msgs/Image" not in schemas:  # registered on first use: bags without depth lack it
                    schemas["sensor_msgs/Image"] = writer.register_msgdef(full_name("sensor_msgs/Image"),
                                                                          ros2msg_schema("sensor_msgs/Image"))
                writer.write_message(topics.depth, schemas["sensor_msgs/Image"], depth, log_time=ns)
                depth_frames += 1
            # A frame without ground truth gets no PoseStamped (a sequence without any: no topic, no schema).
            if frame.T_world_cam is not None and np.all(np.isfinite(frame.T_world_cam)):
                if "geometry_msgs/PoseStamped" not in schemas:
                    schemas["geometry_msgs/PoseStamped"] = writer.register_msgdef(
                        full_name("geometry_msgs/PoseStamped"), ros2msg_schema("geometry_msgs/PoseStamped"))
                writer.write_message(topics.ground_truth, schemas["geometry_msgs/PoseStamped"], {
                    "header": {"stamp": _stamp(ns), "frame_id": WORLD_FRAME},
                    "pose": _pose_msg(frame.T_world_cam)}, log_time=ns)
            if frame.T_prev_cur is not None:
                # After an odometry gap the increment may start before the previous frame (flags["odometry_from"]).
                start = frame.flags.get("odometry_from", i - 1)
                start = start if isinstance(start, int | np.integer) and 0 <= start < i else i - 1
                if start != i - 1:
                    odometry_from[str(i)] = int(start)
                T_odom_cam = (T_odom_N[start] if i > 0 else T_odom_cam) @ frame.T_prev_cur
                has_odometry = True
            elif i > 0:
                gaps.append(i)
            T_odom_N.append(T_odom_cam.copy())
            modes.append(frame.true_modes_N44)
            kidnapped.append(bool(frame.kidnapped))
            # Odometry is published for every frame (a gap repeats the last pose, and the metadata lists
            # the gap), but only once some frame has odometry: sequences without any get no /odom topic.
            pending_odometry.append((ns, T_odom_cam.copy()))
            if has_odometry:
                for ns_k, T_k in pending_odometry:
                    writer.write_message(topics.odometry, schemas["nav_msgs/Odometry"], {
                        "header": {"stamp": _stamp(ns_k), "frame_id": ODOM_FRAME},
                        "child_frame_id": CAMERA_FRAME,
                        "pose": {"pose": _pose_msg(T_k), "covariance": [0.0] * 36}}, log_time=ns_k)
                pending_odometry.clear()
        writer.add_metadata(META_NAME, {
            "version": META_VERSION, "name": seq.name, "source_format": seq.format, "n_frames": str(n),
            "image_topic": image_topic, "odometry": "topic" if has_odometry else "none",
            **({"depth_topic": topics.depth, "depth_encoding": depth_encoding} if depth_frames else {}),
            "kidnapped_frames": json.dumps([i for i, k in enumerate(kidnapped) if k]),
            "odometry_gaps": json.dumps(gaps if has_odometry else []),
            "odometry_from": json.dumps(odometry_from if has_odometry else {}),
            "conventions": "ground truth = T_world_cam (OpenCV/optical camera axes); odometry = cumulative "
                           "camera pose in frame odom (base = camera), identity at the first frame",
            "source": json.dumps(json_safe(seq.info())), "metadata": json.dumps(json_safe(metadata or {})),
            **({} if seq.recall_gamma is None else {"recall_gamma": repr(float(seq.recall_gamma))})})
        if any(m is not None for m in modes):
            buf = io.BytesIO()
            stacked, counts = pack_modes(modes)
            np.savez(buf, true_modes_M44=stacked, true_modes_count_N=counts)
            writer.add_attachment(0, 0, MODES_ATTACHMENT, "application/x-npz", buf.getvalue())
        writer.finish()
    return path


# ---- reading: the file, record by record ---------------------------------------------------------------
MAGIC = b"\x89MCAP0\r\n"
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_OPCODES = {int(op) for op in Opcode}
# What a damaged chunk raises while it is decompressed, CRC-checked and split into records.
_CHUNK_ERRORS = (McapError, ValueError, struct.error, RuntimeError, EOFError, ZstdError)


class DamagedBagWarning(UserWarning):
    """A bag is damaged: what could be read is used, and the warning says what was lost."""


class TruncatedBagWarning(DamagedBagWarning):
    """The bag ends early (a recorder that lost power): it is read up to its last complete record."""


class CorruptChunkWarning(DamagedBagWarning):
    """A chunk fails its CRC or does not decompress: it is skipped and the rest of the bag is read."""


class _Loc(NamedTuple):
    """Where a message lies in the file, so that it can be read again without keeping its bytes."""

    offset: int  # byte offset of its record: the chunk that holds it, or the message record itself
    slot: int  # its place among the chunk's records (as breakup_chunk lists them); -1: not in a chunk


@dataclass
class _BadChunk:
    offset: int  # byte offset of the chunk record
    reason: str
    lost: dict[int, int] | None = None  # messages per channel id, from the message indexes after it; None: unknown


class _Window:
    """The next ``length`` bytes of a stream: a record's fields can never read past the record's end."""

    def __init__(self, stream, length: int):
        self._stream, self._left = stream, length

    def read(self, n: int) -> bytes:
        data = self._stream.read(min(n, self._left))
        self._left -= len(data)
        return data


def _parse(opcode: int, rds: ReadDataStream, length: int):
    """The record of ``opcode`` (its body in ``rds``); an attachment gives only its name (its data stays on disk)."""
    if opcode == Opcode.CHUNK:
        return Chunk.read(rds)
    if opcode == Opcode.MESSAGE:
        if length < 22:
            raise ValueError(f"{length} bytes cannot hold a message header")
        return Message.read(rds, length)
    if opcode == Opcode.SCHEMA:
        return Schema.read(rds)
    if opcode == Opcode.CHANNEL:
        return Channel.read(rds)
    if opcode == Opcode.MESSAGE_INDEX:
        return MessageIndex.read(rds)
    if opcode == Opcode.METADATA:
        return Metadata.read(rds)
    if opcode == Opcode.ATTACHMENT:
        rds.read8(), rds.read8()  # log time, create time
        return rds.read_prefixed_string()
    return None  # header, summary records, private records: not needed


def _chunk_records(path: Path, offset: int, chunk: Chunk) -> list:
    """A chunk's records, decompressed and CRC-checked (raises what ``_CHUNK_ERRORS`` lists when damaged)."""
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except UnsupportedCompressionError:
        # Not damage: this machine lacks the decompressor.
        raise FormatError(path, f"the chunk at byte {offset} is {chunk.compression}-compressed and the Python package "
                          f"for {chunk.compression} is not installed") from None


def _damage_reason(exc: Exception) -> str:
    if isinstance(exc, CRCValidationError):
        return f"CRC mismatch: its data gives {exc.actual:#010x}, the chunk records {exc.expected:#010x}"
    return f"{type(exc).__name__}: {exc}"


class _BagFile:
    """An MCAP file read record by record, the way a recovery tool reads it: nothing relies on its index.

    ``scan`` reads the data section in file order (chunks decompressed and CRC-checked), stops at the first
    record that is incomplete or invalid (a file cut short), and skips a damaged chunk. ``read`` reads chosen
    messages again from the byte offsets of their records (``_Loc``), one chunk at a time: opening a long bag
    keeps no image bytes in memory, and loading one frame decompresses one chunk, as the summary-indexed
    reader did. A readable summary only tells the channels up front; without one, a first scan finds them.
    """

    def __init__(self, path: Path, stream):
        self.path = path
        self.size = stream.seek(0, io.SEEK_END)
        stream.seek(0)
        if stream.read(len(MAGIC)) != MAGIC:
            raise FormatError(path, "not a readable MCAP file (it does not begin with the MCAP magic bytes)")
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict] = {}  # name -> its key-value pairs
        self.attachments: dict[str, int] = {}  # name -> byte offset of its record
        self.summary = self._read_summary(stream)  # "ok", "none" (a valid file without one), "missing", "unreadable"
        self._decoders: dict[int, object] = {}
        self._reset()

    def _reset(self):
        self.counts: dict[str, int] = {}  # messages per topic, in the readable part
        self.bad_chunks: list[_BadChunk] = []
        self.orphans = 0  # messages whose channel record was lost (in a damaged chunk)
        self.complete = False  # the data section's end was reached
        self.data_end = len(MAGIC)  # where the readable records end
        self.stop_reason = ""

    @property
    def channels_known(self) -> bool:
        return self.summary == "ok"

    def _read_summary(self, stream) -> str:
        """Seeds the schemas, channels, metadata and attachments from the summary section, if the file ends
        with a footer (the data section holds them all too: ``scan`` finds them where there is no summary)."""
        tail_at = self.size - _FOOTER_BYTES - len(MAGIC)
        if tail_at < len(MAGIC):
            return "missing"
        stream.seek(tail_at)
        tail = stream.read(_FOOTER_BYTES + len(MAGIC))
        opcode, length, summary_start = struct.unpack_from("<BQQ", tail)
        if tail[-len(MAGIC):] != MAGIC or opcode != Opcode.FOOTER or length != _FOOTER_BYTES - 9:
            return "missing"
        if summary_start == 0:
            return "none"
        schemas, channels, metadata, attachments, offset = {}, {}, {}, {}, summary_start
        if not len(MAGIC) <= offset <= tail_at:
            return "unreadable"
        try:
            while offset < tail_at:
                stream.seek(offset)
                opcode, length = struct.unpack("<BQ", stream.read(9))
                if length > tail_at - offset - 9:
                    return "unreadable"
                body = ReadDataStream(_Window(stream, length))
                if opcode == Opcode.SCHEMA:
                    record = Schema.read(body)
                    schemas[record.id] = record
                elif opcode == Opcode.CHANNEL:
                    record = Channel.read(body)
                    channels[record.id] = record
                elif opcode == Opcode.METADATA_INDEX:
                    record = MetadataIndex.read(body)
                    metadata[record.name] = record.offset
                elif opcode == Opcode.ATTACHMENT_INDEX:
                    record = AttachmentIndex.read(body)
                    attachments.setdefault(record.name, record.offset)
                offset += 9 + length
            for name, at in metadata.items():
                stream.seek(at)
                opcode, length = struct.unpack("<BQ", stream.read(9))
                if opcode != Opcode.METADATA or length > self.size - at - 9:
                    return "unreadable"
                metadata[name] = dict(Metadata.read(ReadDataStream(_Window(stream, length))).metadata)
        except (McapError, ValueError, struct.error):
            return "unreadable"
        self.schemas.update(schemas)
        self.channels.update(channels)
        self.metadata.update(metadata)
        self.attachments.update(attachments)
        return "ok"

    def scan(self, stream, topics: set | frozenset = frozenset()):
        """Yields (channel, message, loc) of the messages on ``topics``, in file order; every record also updates
        the channels, metadata, attachments, counts and damage found. Channel and schema records may repeat
        (per chunk, in the summary): the last one read wins."""
        self._reset()
        offset, bad = len(MAGIC), None
        while True:
            stream.seek(offset)
            head = stream.read(9)
            if len(head) < 9:
                self.stop_reason = "the file ends" if not head else "a record is cut short"
                break
            opcode, length = struct.unpack("<BQ", head)
            if opcode not in _OPCODES and opcode < 0x80:  # 0x80 and up: private records, skipped
                self.stop_reason = f"no record starts there (opcode {opcode:#04x})"
                break
            if length > self.size - offset - 9:
                self.stop_reason = "a record is cut short"
                break
            try:
                record = _parse(opcode, ReadDataStream(_Window(stream, length)), length)
            except (McapError, ValueError, struct.error) as exc:
                self.stop_reason = f"unreadable {Opcode(opcode).name.lower()} record ({exc})"
                break
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                self.complete, self.data_end = True, offset + 9 + length
                return
            if opcode == Opcode.MESSAGE_INDEX and bad is not None:  # the index of a damaged chunk: what it held
                bad.lost = bad.lost or {}
                bad.lost[record.channel_id] = bad.lost.get(record.channel_id, 0) + len(record.records)
            elif opcode == Opcode.CHUNK:
                try:
                    records = _chunk_records(self.path, offset, record)
                except _CHUNK_ERRORS as exc:
                    bad = _BadChunk(offset, _damage_reason(exc))
                    self.bad_chunks.append(bad)
                else:
                    bad = None
                    for slot, r in enumerate(records):
                        found = self._take(r, topics)
                        if found is not None:
                            yield found, r, _Loc(offset, slot)
            else:
                bad = None
                if opcode == Opcode.METADATA:
                    self.metadata[record.name] = dict(record.metadata)
                elif opcode == Opcode.ATTACHMENT:
                    self.attachments.setdefault(record, offset)
                elif record is not None:
                    found = self._take(record, topics)
                    if found is not None:
                        yield found, record, _Loc(offset, -1)
            offset += 9 + length
            self.data_end = offset

    def _take(self, record, topics) -> Channel | None:
        """Keeps a schema or channel; counts a message, and returns its channel when its topic is wanted."""
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                self.orphans += 1
                return None
            self.counts[channel.topic] = self.counts.get(channel.topic, 0) + 1
            return channel if channel.topic in topics else None
        return None

    def topics(self) -> dict[str, str]:
        """Topic -> message type ("pkg/Type"; "?" without a schema)."""
        out = {}
        for c in self.channels.values():
            schema = self.schemas.get(c.schema_id)
            out[c.topic] = _short(schema.name) if schema is not None else "?"
        return out

    def read(self, stream, locs):
        """Yields (loc, channel, message) for ``locs`` (messages found by ``scan``), in file order."""
        slots: dict[int, set[int]] = {}
        for loc in locs:
            slots.setdefault(loc.offset, set()).add(loc.slot)
        for offset in sorted(slots):
            try:
                stream.seek(offset)
                opcode, length = struct.unpack("<BQ", stream.read(9))
                record = _parse(opcode, ReadDataStream(_Window(stream, length)), length)
                records = _chunk_records(self.path, offset, record) if opcode == Opcode.CHUNK else [record]
                found = [(slot, records[max(slot, 0)]) for slot in sorted(slots[offset])]
                found = [(slot, self.channels[m.channel_id], m) for slot, m in found]
            except (*_CHUNK_ERRORS, IndexError, KeyError, AttributeError) as exc:
                raise FormatError(self.path, f"the record at byte {offset} no longer reads as it did ("
                                  f"{_damage_reason(exc)}); was the file changed?") from None
            for slot, channel, message in found:
                yield _Loc(offset, slot), channel, message

    def attachment(self, stream, name: str) -> Attachment | None:
        offset = self.attachments.get(name)
        if offset is None:
            return None
        stream.seek(offset)
        _, length = struct.unpack("<BQ", stream.read(9))
        return Attachment.read(ReadDataStream(_Window(stream, length)))

    def decode(self, channel: Channel, message: Message):
        decoder = self._decoders.get(channel.id)
        if decoder is None:
            decoder = DecoderFactory().decoder_for(channel.message_encoding, self.schemas.get(channel.schema_id))
            if decoder is None:
                raise McapError(f"no ros2msg schema for message encoding {channel.message_encoding!r}")
            self._decoders[channel.id] = decoder
        return decoder(message.data)

    def __getstate__(self):  # decoders are generated code: rebuilt where the sequence is unpickled
        return {**self.__dict__, "_decoders": {}}


class BagRecords:
    """Every complete message of a bag however it ended (cut short, a damaged chunk): what copying a recording
    as it is needs. ``schemas`` / ``channels`` by id, ``metadata`` (name -> key-value pairs), ``attachments``
    (records), ``statistics`` None; ``iter_messages()`` yields (schema, channel, message) in file order."""

    statistics = None

    def __init__(self, path: str | Path):
        self.path = Path(path)
        with open(self.path, "rb") as stream:
            self._bag = _BagFile(self.path, stream)
            if not self._bag.channels_known:
                for _ in self._bag.scan(stream):  # learns the channels, schemas, metadata and attachments
                    pass
            self.attachments = [a for a in (self._bag.attachment(stream, name) for name in self._bag.attachments)
                                if a is not None]
        self.schemas, self.channels, self.metadata = self._bag.schemas, self._bag.channels, self._bag.metadata

    def iter_messages(self):
        with open(self.path, "rb") as stream:
            topics = {c.topic for c in self.channels.values()}
            for channel, message, _loc in self._bag.scan(stream, topics):
                yield self.schemas.get(channel.schema_id), channel, message


def is_mcap(path: Path) -> bool:
    """A ``.mcap`` file, or a rosbag2 folder (metadata.yaml beside one ``.mcap`` file)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file() and len(list(path.glob("*.mcap"))) == 1
    return path.is_file() and path.suffix.lower() == ".mcap"


def _decode_image(msg, schema_short: str, path: Path, field: str) -> np.ndarray:
    if schema_short == "sensor_msgs/CompressedImage":
        # The format string ("jpeg", "png", "rgb8; jpeg compressed bgr8") only names what imdecode sniffs.
        return decode_image_rgb(bytes(msg.data), path, field=field)
    h, w, step, enc = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(enc)
    if channels is None:
        raise FormatError(path, f"image encoding {msg.encoding!r} is not supported (rgb8, bgr8, mono8)",
                          field=f"{field}.encoding")
    # A bytearray, not bytes: numpy views of bytes are read-only, and torch warns when it wraps one.
    data = np.frombuffer(bytearray(msg.data), dtype=np.uint8)
    if step < w * channels or data.size < h * step:
        raise FormatError(path, f"{data.size} bytes do not hold {h} rows of step {step} for a {w}x{h} "
                          f"{enc} image", field=f"{field}.data")
    img = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if enc == "bgr8":
        img = img[..., ::-1]  # BGR -> RGB
    elif enc == "mono8":
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img)


def _message_field(topic: str, log_time: int) -> str:
    return f"{topic} message at log time {log_time} ns"


def _decode_depth(msg, path: Path, field: str) -> np.ndarray:
    """A 16UC1 (mm) or 32FC1 (m) sensor_msgs/Image as float32 metres, 0 where it has no measurement."""
    h, w, step, enc = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding)
    kind = {"16UC1": "u2", "32FC1": "f4"}.get(enc.upper())
    if kind is None:
        raise FormatError(path, f"depth encoding {enc!r} is not supported (16UC1 millimetres, 32FC1 metres)",
                          field=f"{field}.encoding")
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if step < w * dtype.itemsize or data.size < h * step:
        raise FormatError(path, f"{data.size} bytes do not hold {h} rows of step {step} for a {w}x{h} "
                          f"{enc} depth image", field=f"{field}.data")
    # Rows may be padded beyond w pixels: keep the first w of each, then read them in the message's byte order.
    rows = np.ascontiguousarray(data[: h * step].reshape(h, step)[:, : w * dtype.itemsize])
    raw = rows.view(dtype).reshape(h, w)
    if kind == "u2":
        return raw.astype(np.float32) / np.float32(1000)  # 0 mm stays 0: no measurement
    depth = raw.astype(np.float32)
    # 32FC1 marks "none" with NaN (REP 118: +-inf for out of range); negative or zero is no depth either.
    depth[~np.isfinite(depth) | (depth <= 0)] = 0
    return depth



def _runs(indices) -> list[tuple[int, int]]:
    """Sorted indices as runs of consecutive ones, (first, last) inclusive."""
    runs: list[list[int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return [(a, b) for a, b in runs]


def odometry_increments(T_odom_N44: np.ndarray, has_N: np.ndarray, *, none_at=frozenset(),
                        since: dict | None = None) -> tuple[list[np.ndarray | None], dict[int, int]]:
    """``T_prev_cur`` per frame from cumulative odometry poses ``T_odom_N44``, where ``has_N`` (a pose exists).

    A frame without a pose gets None; the next frame with one gets the motion since the last frame that had
    one (``inv(T_odom[last]) @ T_odom[i]``), not since its previous frame: odometry lost in a stall is not
    lost motion. Returns the increments and, for frames whose increment does not start at the previous frame,
    the frame it starts from. ``none_at``: frames whose increment is None although they have a pose (a written
    bag's gaps); ``since``: frame -> the frame its increment starts from, as a written bag records it.
    """
    out: list[np.ndarray | None] = [None] * len(T_odom_N44)
    start_of: dict[int, int] = {}
    last = None
    for i in range(len(T_odom_N44)):
        if not has_N[i]:
            continue
        if last is not None and i not in none_at:
            j = (since or {}).get(i, last)
            j = j if 0 <= j < i and has_N[j] else last
            out[i] = invert_T(T_odom_N44[j]) @ T_odom_N44[i]
            if j != i - 1:
                start_of[i] = j
        last = i
    return out, start_of


class McapSequence(Sequence):
    """A ROS 2 MCAP bag (see the module doc for topics, matching, conventions and damaged files).

    Topic options default to the ``McapTopics`` names; a default name that is absent falls back to the
    one channel of the right type. An explicitly named topic must exist. ``intrinsics`` overrides (or
    replaces a missing) CameraInfo. ``odometry_noise`` / ``odometry_seed`` only matter for bags without
    odometry. ``T_base_cam``: the camera's pose in the frame that odometry and ground truth describe.
    ``depth_topic``: a sensor_msgs/Image depth topic registered to the colour image (None: the one of
    ``DEPTH_TOPICS`` present, if exactly one; "": no depth); ``depth_max_gap_s``: how far from a frame's stamp
    its depth message may be. ``initial_pose_topic``: poses given from outside (None: /initialpose where
    present; "": none read).
    """

    format = "mcap"

    def __init__(self, path: str | Path, *, image_topic: str | None = None, camera_info_topic: str | None = None,
                 odometry_topic: str | None = None, ground_truth_topic: str | None = None,
                 intrinsics: Intrinsics | None = None, max_time_gap_s: float = 0.1,
                 T_base_cam: np.ndarray | None = None, depth_topic: str | None = None,
                 depth_max_gap_s: float = 0.05, initial_pose_topic: str | None = None,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0):
        path = Path(path)
        if path.is_dir() and is_mcap(path):
            path = next(path.glob("*.mcap"))  # a rosbag2 folder: its one bag file
        self.path = path
        if not path.is_file():
            raise MissingDataError(f"{path}: no such MCAP file")
        max_time_gap_s = checked_option(path, "max_time_gap_s", max_time_gap_s, float, lo=0, lo_open=True)
        depth_max_gap_s = checked_option(path, "depth_max_gap_s", depth_max_gap_s, float, lo=0)
        if initial_pose_topic is not None and not isinstance(initial_pose_topic, str):
            raise OptionError(f"{path}: option initial_pose_topic: expected a topic name, or '' for none, "
                              f"got {initial_pose_topic!r}")
        if depth_topic is not None and not isinstance(depth_topic, str):
            raise OptionError(f"{path}: option depth_topic: expected a topic name, or '' for no depth, "
                              f"got {depth_topic!r}")
        T_base_cam = None if T_base_cam is None else check_pose(np.asarray(T_base_cam, float), path,
                                                                field="T_base_cam option")
        with open(path, "rb") as stream:
            bag = self._bag = _BagFile(path, stream)
            if not bag.channels_known:
                for _ in bag.scan(stream):  # no summary to list the channels: they are in the data section
                    pass
                if not bag.complete and not bag.counts:
                    raise FormatError(path, f"truncated at byte {bag.data_end} of {bag.size} ({bag.stop_reason}) "
                                      "before any complete message: nothing to read")
            self._channels = bag.topics()
            meta = self._meta = dict(bag.metadata.get(META_NAME, {}))
            self._resolve_topics(image_topic, camera_info_topic, odometry_topic, ground_truth_topic, depth_topic,
                                 intrinsics is None)
            self.initial_pose_topic = self._resolve_initial_pose(initial_pose_topic)
            scan = {t for t in (self.image_topic, self.ground_truth_topic, self.camera_info_topic,
                                self.odometry_topic, self.depth_topic, self.initial_pose_topic) if t}
            images, depth, gt, odo, info_msg = [], [], [], [], None  # images, depth: (loc, log time, stamp)
            given = []  # initial poses: (stamp, log time, T_world_base, covariance)
            self._depth_encoding = None
            for channel, message, loc in bag.scan(stream, scan):
                t = channel.topic
                if t == self.camera_info_topic and info_msg is not None:
                    continue  # only the first CameraInfo is used: the others need no decoding
                msg = self._decode(channel, message)
                if t == self.image_topic:
                    images.append((loc, message.log_time, _header_ns(msg.header)))
                elif t == self.ground_truth_topic:
                    gt.append((_header_ns(msg.header), message.log_time,
                               _T_from_pose_msg(msg.pose, path, f"{t}[{len(gt)}].pose")))
                elif t == self.odometry_topic:
                    odo.append((_header_ns(msg.header), message.log_time,
                                _T_from_pose_msg(msg.pose.pose, path, f"{t}[{len(odo)}].pose.pose")))
                elif t == self.initial_pose_topic:
                    given.append(self._initial_pose(msg, message.log_time, f"{t}[{len(given)}]"))
                elif t == self.depth_topic:
                    # Only where and when: the pixels are converted when a frame is loaded.
                    depth.append((loc, message.log_time, _header_ns(msg.header)))
                    self._depth_encoding = self._depth_encoding or str(msg.encoding)
                elif t == self.camera_info_topic:
                    info_msg = msg
        self._counts = bag.counts
        if not images:
            raise MissingDataError(f"{path}: topic {self.image_topic} has no messages")
        self.distortion: dict | None = None
        if intrinsics is None:
            intrinsics = self._intrinsics_from(info_msg)
        self._intrinsics = intrinsics

        # Frame time: header stamps, unless the recorder left them all unset. Every image is a frame.
        locs, log_times, header_stamps = zip(*images, strict=True)
        stamps = np.array(header_stamps if any(header_stamps) else log_times, dtype=np.int64)
        order = np.argsort(stamps, kind="stable")  # stamp order; ties in file order
        self._stamps_ns = stamps[order]
        self._image_locs = [locs[k] for k in order]
        n = len(order)
        max_gap = int(max_time_gap_s * 1e9)

        # The metadata's per-frame lists (by index) hold for the frames written: all of them, or the first n of a
        # file cut short; not once a damaged chunk lost frames in the middle.
        n_written = int(meta["n_frames"]) if meta.get("n_frames", "").isdigit() else -1
        fits = n == n_written or (not bag.complete and not bag.bad_chunks and not bag.orphans and n < n_written)

        gt_stamps, gt_poses = self._track(gt)
        if T_base_cam is not None:
            gt_poses = gt_poses @ T_base_cam
        # A bag we wrote has each frame's ground truth at the frame's own stamp, or none: nothing to interpolate.
        gt_gap = 0 if meta.get("version") == META_VERSION else max_gap
        poses, has_gt = interpolate_poses(gt_stamps, gt_poses, self._stamps_ns, gt_gap)
        poses[~has_gt] = np.nan  # no ground truth within max_time_gap_s: the frame stays, its pose unknown
        self._poses = poses
        kidnapped = set(json.loads(meta.get("kidnapped_frames", "[]"))) if fits else set()
        self._kidnapped = np.array([i in kidnapped for i in range(n)], dtype=bool)
        self._odometry, self._odometry_from, has_odometry = self._odometry_track(
            odo, T_base_cam, max_gap, meta if fits else {}, odometry_noise, odometry_seed)
        self._gaps = _runs(i for i in range(1, n) if self._odometry[i] is None) if has_odometry else []
        self._modes = self._read_modes(n_written)[:n] if fits else [None] * n
        self.depth_max_gap_s = depth_max_gap_s
        self._depth_locs = self._pair_depth(depth, round(depth_max_gap_s * 1e9))
        self._initial_poses = self._initial_poses_at_camera(given, T_base_cam)
        self.name = meta.get("name") or path.stem
        try:  # a synthetic scene's evaluation protocol, where the bag was written from one
            self.recall_gamma = float(meta["recall_gamma"]) if "recall_gamma" in meta else None
        except ValueError:
            raise FormatError(path, f"expected a number, got {meta['recall_gamma']!r}",
                              field=f"metadata {META_NAME}.recall_gamma") from None
        self._damage = self._report_damage(bag)

    # -- opening --
    def _resolve_topics(self, image_topic, camera_info_topic, odometry_topic, ground_truth_topic, depth_topic,
                        need_camera_info: bool):
        meta, topics = self._meta, McapTopics()
        wanted_image = image_topic or meta.get("image_topic")
        # Depth images are images too: never the colour image unless named so.
        not_colour = {t for t in self._channels if "depth" in t.lower()} | {depth_topic, meta.get("depth_topic")}
        self.image_topic = self._resolve("image", image_topic, [wanted_image, COMPRESSED_TOPIC, RAW_TOPIC],
                                         IMAGE_TYPES, required=True, exclude=not_colour)
        # Optional: a robot's own recording has none. Goals sent from rviz / nav2 are PoseStamped too.
        self.ground_truth_topic = self._resolve("ground truth", ground_truth_topic, [topics.ground_truth],
                                                ("geometry_msgs/PoseStamped",), required=False,
                                                exclude=set(GOAL_TOPICS))
        self.camera_info_topic = self._resolve("camera info", camera_info_topic, [topics.camera_info],
                                               ("sensor_msgs/CameraInfo",), required=need_camera_info)
        self.odometry_topic = self._resolve("odometry", odometry_topic, [topics.odometry],
                                            ("nav_msgs/Odometry",), required=False)
        self.depth_topic = self._resolve_depth(depth_topic, meta.get("depth_topic"))

    def _decode(self, channel: Channel, message: Message):
        try:
            return self._bag.decode(channel, message)
        except (McapError, ValueError, IndexError, EOFError, struct.error) as exc:
            raise FormatError(self.path, f"cannot decode ({type(exc).__name__}: {exc})",
                              field=_message_field(channel.topic, message.log_time)) from None

    def _odometry_track(self, odo: list, T_base_cam, max_gap: int, meta: dict, noise, seed: int):
        """(increments, frame -> the frame its increment starts from, whether the bag has odometry).

        ``meta``: our metadata record where its per-frame lists apply to these frames, else empty."""
        n = len(self._stamps_ns)
        self._T_odom = [None] * n
        if self.odometry_topic:
            odo_stamps, odo_poses = self._track(odo)
            if T_base_cam is not None:
                odo_poses = odo_poses @ T_base_cam
            T_odom, has = interpolate_poses(odo_stamps, odo_poses, self._stamps_ns, max_gap)
            # The bag's own odometry pose per frame (frame.flags["T_odom_cam"]): a localizer's map -> odom is
            # the estimate against it, in the frame the robot's /odom uses.
            self._T_odom = [T.copy() if ok else None for T, ok in zip(T_odom, has, strict=True)]
            # A bag we wrote lists the frames whose source had no increment (their pose repeats the last one).
            none_at = set(json.loads(meta.get("odometry_gaps", "[]")))
            since = {int(k): int(v) for k, v in json.loads(meta.get("odometry_from", "{}")).items()}
            self.odometry_source = f"topic {self.odometry_topic} (cumulative poses, interpolated)"
            return (*odometry_increments(T_odom, has, none_at=none_at, since=since), True)
        has_gt, written_without = self.has_ground_truth_N, self._meta.get("odometry") == "none"
        if written_without or not has_gt.any():
            self.odometry_source = ("none (the sequence written had no odometry)" if written_without
                                    else "none: the bag has no nav_msgs/Odometry topic and no ground truth to "
                                         "derive it from")
            return [None] * n, {}, False
        # Derived from consecutive frames that have ground truth: each increment spans from the last one.
        with_gt = np.flatnonzero(has_gt)
        derived = odometry_from_poses(self._poses[with_gt], noise, np.random.default_rng(seed))
        out: list[np.ndarray | None] = [None] * n
        start_of = {}
        for k in range(1, len(with_gt)):
            i, j = int(with_gt[k]), int(with_gt[k - 1])
            out[i] = derived[k]
            if j != i - 1:
                start_of[i] = j
        what = "every frame" if has_gt.all() else f"the {len(with_gt)} frames with ground truth"
        self.odometry_source = (f"derived from ground truth + {noise} (seed {seed}) on {what}: "
                                "the bag has no nav_msgs/Odometry topic")
        return out, start_of, True

    def _report_damage(self, bag: _BagFile) -> dict:
        """Warns once per damage found (a cut end, each skipped chunk) and returns it for ``info()``."""
        out: dict = {}
        if bag.bad_chunks:
            out["chunks_skipped"] = []
        for bad in bag.bad_chunks:
            lost = None if bad.lost is None else sum(bad.lost.values())
            frames = None if bad.lost is None else sum(k for cid, k in bad.lost.items() if cid in bag.channels
                                                       and bag.channels[cid].topic == self.image_topic)
            out["chunks_skipped"].append({"at_byte": bad.offset, "reason": bad.reason, "messages_lost": lost,
                                          "images_lost": frames})
            what = ("an unknown number of messages (no message index follows it)" if lost is None
                    else f"its {lost} messages ({frames} on {self.image_topic})")
            warnings.warn(f"{self.path}: chunk at byte {bad.offset} is damaged ({bad.reason}): skipped {what}; "
                          "the rest of the bag is read", CorruptChunkWarning, stacklevel=3)
        if bag.orphans:
            out["messages_without_channel"] = bag.orphans
        if bag.complete and bag.summary in ("missing", "unreadable"):
            out.update(truncated_at_byte=None, file_bytes=bag.size, summary=bag.summary)
            warnings.warn(f"{self.path}: its summary or footer is {bag.summary} (messages end at byte {bag.data_end} "
                          f"of {bag.size}): read all {len(self)} frames, every message complete",
                          TruncatedBagWarning, stacklevel=3)
        elif not bag.complete:
            out.update(truncated_at_byte=bag.data_end, file_bytes=bag.size, summary=bag.summary,
                       stop_reason=bag.stop_reason)
            where = "no summary or footer" if bag.summary == "missing" else bag.stop_reason
            warnings.warn(f"{self.path}: truncated at byte {bag.data_end} of {bag.size} ({where}): read {len(self)} "
                          "frames up to the last complete message", TruncatedBagWarning, stacklevel=3)
        return out

    # -- helpers --
    def _topic_list(self) -> str:
        return ", ".join(f"{t} ({s})" for t, s in sorted(self._channels.items())) or "none"

    def _explicit(self, role: str, topic: str, types: tuple) -> str:
        """A topic named by an option: it must exist and have one of ``types``."""
        option = f"{role.replace(' ', '_')}_topic"
        if topic not in self._channels:
            raise MissingDataError(f"{self.path}: option {option}: {role} topic {topic} is not in the file; "
                                   f"topics: {self._topic_list()}")
        if self._channels[topic] not in types:
            raise FormatError(self.path, f"option {option}: {role} topic {topic} has type "
                              f"{self._channels[topic]}, expected {' or '.join(types)}", field=topic)
        return topic

    def _resolve(self, role: str, explicit: str | None, defaults: list, types: tuple, *,
                 required: bool, exclude: set = frozenset()) -> str | None:
        """The topic named, else the first default present, else the one channel of ``types`` not in ``exclude``."""
        if explicit is not None:
            return self._explicit(role, explicit, types)
        for d in defaults:
            if d and self._channels.get(d) in types:
                return d
        candidates = [t for t, s in self._channels.items() if s in types and t not in exclude]
        if len(candidates) == 1:
            return candidates[0]
        if not required:
            if len(candidates) > 1:
                raise MissingDataError(f"{self.path}: several {role} topics ({', '.join(candidates)}); "
                                       f"choose one with the {role.replace(' ', '_')}_topic option")
            return None
        what = "several" if candidates else "no"
        raise MissingDataError(f"{self.path}: {what} {role} topic of type {' or '.join(types)} "
                               f"({', '.join(candidates) or 'none found'}); topics: {self._topic_list()}")

    def _resolve_initial_pose(self, explicit: str | None) -> str | None:
        """The initial-pose topic: the one named ("" for none), else the default where present. No fallback by
        type: a localizer's own estimate (/amcl_pose) is a PoseWithCovarianceStamped too."""
        if explicit == "":
            return None
        types = ("geometry_msgs/PoseWithCovarianceStamped",)
        if explicit is not None:
            return self._explicit("initial pose", explicit, types)
        default = McapTopics().initial_pose
        return default if self._channels.get(default) in types else None

    def _initial_pose(self, msg, log_time: int, field: str) -> tuple[int, np.ndarray, np.ndarray]:
        """(stamp ns, T_world_base, covariance) of one /initialpose message, checked."""
        frame_id = str(msg.header.frame_id).lstrip("/")
        if frame_id not in INITIAL_POSE_FRAMES:
            raise FormatError(self.path, f"frame_id {msg.header.frame_id!r}: an initial pose must be given in the "
                              f"map the model was trained in ({', '.join(repr(f) for f in INITIAL_POSE_FRAMES)})",
                              field=f"{field}.header.frame_id")
        T = _T_from_pose_msg(msg.pose.pose, self.path, f"{field}.pose.pose")
        cov = np.asarray(msg.pose.covariance, dtype=float)
        if cov.shape != (36,) or not np.all(np.isfinite(cov)):
            raise FormatError(self.path, "expected 36 finite numbers", field=f"{field}.pose.covariance")
        cov = cov.reshape(6, 6)
        bad = negative_eigenvalue(cov)
        if bad is not None:
            raise FormatError(self.path, f"not positive semi-definite (eigenvalue {bad:.3g})",
                              field=f"{field}.pose.covariance")
        return _header_ns(msg.header) or log_time, T, cov

    @staticmethod
    def _initial_poses_at_camera(given: list, T_base_cam: np.ndarray | None) -> tuple[InitialPose, ...]:
        """The base poses moved to the camera, T_world_cam = T_world_base @ T_base_cam, in stamp order. A
        rotation phi of the base about world axes moves the camera by phi x (R_world_base t_base_cam): the
        covariance is carried through that Jacobian."""
        out = []
        for ns, T_base, cov in sorted(given, key=lambda g: g[0]):
            if T_base_cam is not None:
                a = T_base[:3, :3] @ T_base_cam[:3, 3]
                J = np.eye(6)
                J[:3, 3:] = -np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
                T_cam, cov = T_base @ T_base_cam, J @ cov @ J.T
            else:
                T_cam = T_base
            out.append(InitialPose(ns / 1e9, T_cam, cov))
        return tuple(out)

    @property
    def initial_poses(self) -> tuple[InitialPose, ...]:
        return self._initial_poses

    def _resolve_depth(self, explicit: str | None, written: str | None) -> str | None:
        """The depth topic: the one named ("" for none), else the one we wrote, else the one of DEPTH_TOPICS.

        Unlike the other roles there is no fallback to "the one channel of the type": raw colour images
        are sensor_msgs/Image too.
        """
        if explicit == "":
            return None
        if explicit is not None:
            if self._channels.get(explicit) == "sensor_msgs/CompressedImage":
                raise FormatError(self.path, f"option depth_topic: {explicit} is a sensor_msgs/CompressedImage "
                                  "topic; compressed depth (compressedDepth) is not supported: record the raw "
                                  "sensor_msgs/Image depth topic instead", field=explicit)
            return self._explicit("depth", explicit, ("sensor_msgs/Image",))
        if written and self._channels.get(written) == "sensor_msgs/Image":
            return written
        candidates = [t for t in DEPTH_TOPICS if self._channels.get(t) == "sensor_msgs/Image" and t != self.image_topic]
        if len(candidates) > 1:
            raise MissingDataError(f"{self.path}: several depth topics ({', '.join(candidates)}); choose the one "
                                   "registered to the colour image with the depth_topic option ('' for no depth)")
        return candidates[0] if candidates else None

    def _pair_depth(self, depth: list[tuple[_Loc, int, int]], max_gap: int) -> list[_Loc | None]:
        """Per frame, the depth message nearest its stamp within ``max_gap`` ns, or None."""
        if not self.depth_topic or not depth:
            return [None] * len(self)
        locs, log_times, header_stamps = zip(*depth, strict=True)
        # Header stamps, unless the recorder left them all unset (as for the images).
        stamps = np.array(header_stamps if any(header_stamps) else log_times, dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        nearest = nearest_within(stamps[order], self._stamps_ns, max_gap)
        return [None if k < 0 else locs[order[k]] for k in nearest]

    @staticmethod
    def _track(msgs: list[tuple[int, int, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, poses) sorted by time: header stamps, or log times if the stamps were all left unset.

        Sorting here is what makes messages logged out of order (or written out of order) harmless."""
        if not msgs:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4))
        key = 0 if any(m[0] for m in msgs) else 1
        msgs = sorted(msgs, key=lambda m: m[key])
        return np.array([m[key] for m in msgs], dtype=np.int64), np.stack([m[2] for m in msgs])

    def _intrinsics_from(self, info) -> Intrinsics:
        field = f"{self.camera_info_topic}[0]"
        if info is None:
            raise MissingDataError(f"{self.path}: topic {self.camera_info_topic} has no messages "
                                   "(pass intrinsics= instead)")
        k = np.asarray(info.k, dtype=float)
        if k.shape != (9,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
            raise FormatError(self.path, f"unusable camera matrix {k.tolist()}", field=f"{field}.k")
        if int(info.width) < 1 or int(info.height) < 1:
            raise FormatError(self.path, f"image size {info.width}x{info.height}", field=f"{field}.width")
        self.distortion = {"model": info.distortion_model, "d": list(info.d)}
        return Intrinsics(*(float(k[j]) for j in (0, 4, 2, 5)), int(info.width), int(info.height))

    def _read_modes(self, n: int) -> list[np.ndarray | None]:
        with open(self.path, "rb") as stream:
            try:
                att = self._bag.attachment(stream, MODES_ATTACHMENT)
            except (McapError, ValueError, struct.error) as exc:
                raise FormatError(self.path, f"unreadable ({exc})", field=MODES_ATTACHMENT) from None
        if att is None:
            return [None] * n
        try:
            with np.load(io.BytesIO(att.data), allow_pickle=False) as z:
                modes = unpack_modes(z["true_modes_M44"], z["true_modes_count_N"])
        except (ValueError, KeyError, OSError) as exc:
            raise FormatError(self.path, f"unreadable ({exc})", field=MODES_ATTACHMENT) from None
        if len(modes) != n:
            raise FormatError(self.path, f"{len(modes)} entries for {n} frames", field=MODES_ATTACHMENT)
        return modes

    # -- Sequence interface --
    @property
    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def poses_N44(self) -> np.ndarray:
        return self._poses.copy()

    @property
    def timestamps_N(self) -> np.ndarray:
        return self._stamps_ns / 1e9

    @property
    def kidnapped_N(self) -> np.ndarray:
        return self._kidnapped.copy()

    @property
    def odometry_gaps(self) -> list[tuple[int, int]]:
        return list(self._gaps)

    def _load(self, i: int) -> Frame:
        image_loc, depth_loc = self._image_locs[i], self._depth_locs[i]
        with open(self.path, "rb") as stream:
            got = {loc: (channel, message) for loc, channel, message in
                   self._bag.read(stream, [image_loc] + ([depth_loc] if depth_loc is not None else []))}
        channel, message = got[image_loc]
        msg, field = self._decode(channel, message), _message_field(channel.topic, message.log_time)
        depth = None
        if depth_loc is not None:
            channel, message = got[depth_loc]
            depth_field = _message_field(channel.topic, message.log_time)
            depth = _decode_depth(self._decode(channel, message), self.path, depth_field), depth_field
        return self._frame(i, msg, field, depth)

    def _frame(self, i: int, msg, field: str, depth: tuple[np.ndarray, str] | None) -> Frame:
        """Frame ``i`` from its decoded image message and its depth map (with the field it came from)."""
        image = check_image(_decode_image(msg, self._channels[self.image_topic], self.path, field),
                            self.intrinsics, self.path, field=field)
        depth_m = None
        if depth is not None:
            depth_m, depth_field = depth
            if depth_m.shape != image.shape[:2]:
                (dh, dw), (h, w) = depth_m.shape, image.shape[:2]
                raise FormatError(self.path, f"depth is {dw}x{dh} but the colour image is {w}x{h}: depth must be "
                                  "registered to the colour camera first (e.g. a driver's aligned_depth_to_color "
                                  "topic); it is not resized here", field=depth_field)
        modes, T = self._modes[i], self._poses[i]
        flags: dict = {}
        if i in self._odometry_from:
            flags["odometry_from"] = self._odometry_from[i]
        if i > 0 and self._odometry[i] is None and self._gaps:
            flags["odometry_gap"] = True
        if self._T_odom[i] is not None:
            flags["T_odom_cam"] = self._T_odom[i].copy()
        increment = self._odometry[i]
        return Frame(image=image, T_world_cam=T.copy() if np.isfinite(T).all() else None,
                     timestamp=float(self._stamps_ns[i] / 1e9), intrinsics=self.intrinsics, index=i,
                     T_prev_cur=None if increment is None else increment.copy(), kidnapped=bool(self._kidnapped[i]),
                     true_modes_N44=None if modes is None else modes.copy(), flags=flags, depth_m=depth_m)

    def __iter__(self):
        # One pass over the file instead of one indexed read per frame (about 3x faster for JPEG bags).
        frame_of = {loc: i for i, loc in enumerate(self._image_locs)}
        # A depth message may be the nearest for several frames (a slower depth stream): kept until its last.
        depth_users: dict[_Loc, int] = {}
        for loc in self._depth_locs:
            if loc is not None:
                depth_users[loc] = depth_users.get(loc, 0) + 1
        images: dict[int, tuple] = {}  # frame -> (image message, field), read before its turn
        depths: dict[_Loc, tuple[np.ndarray, str]] = {}  # depth loc -> (depth_m, field)
        nxt = 0
        with open(self.path, "rb") as stream:
            for loc, channel, message in self._bag.read(stream, [*frame_of, *depth_users]):
                field = _message_field(channel.topic, message.log_time)
                msg = self._decode(channel, message)
                if loc in frame_of:
                    images[frame_of[loc]] = msg, field
                else:
                    depths[loc] = _decode_depth(msg, self.path, field), field
                # Frames in order, each once its image (stamps may be out of file order) and depth are read.
                while nxt in images and (self._depth_locs[nxt] is None or self._depth_locs[nxt] in depths):
                    yield self._frame(nxt, *images.pop(nxt), self._take_depth(nxt, depths, depth_users))
                    nxt += 1
        if nxt != len(self):
            raise FormatError(self.path, f"only {nxt} of {len(self)} frames could be read again (their image or "
                              "depth message is gone)", field=self.image_topic)

    def _take_depth(self, i: int, depths: dict, users: dict) -> tuple[np.ndarray, str] | None:
        loc = self._depth_locs[i]
        if loc is None:
            return None
        users[loc] -= 1
        if users[loc] == 0:
            return depths.pop(loc)
        depth_m, field = depths[loc]
        return depth_m.copy(), field  # another frame still needs it: never hand out the same array twice

    def info(self) -> dict:
        topics = {t: {"type": s, "messages": self._counts.get(t, 0)} for t, s in sorted(self._channels.items())}
        stamps = self.timestamps_N
        gaps = []
        for a, b in self._gaps:
            # As sequences.factory.odometry_gap_rows counts it for every format: from the last frame that had
            # odometry (a - 1) to the last frame without it (b).
            gaps.append({"frames": [a, b], "seconds": [round(float(stamps[a]), 3), round(float(stamps[b]), 3)],
                         "duration_s": round(float(stamps[b] - stamps[max(a - 1, 0)]), 3)})
        out = {"path": str(self.path), "topics": topics, "image_topic": self.image_topic,
               "ground_truth_topic": self.ground_truth_topic, "ground_truth": ground_truth_summary(self),
               "frames_without_ground_truth": int(np.count_nonzero(~self.has_ground_truth_N)),
               "camera_info_topic": self.camera_info_topic,
               "odometry_topic": self.odometry_topic, "odometry": self.odometry_source, "odometry_gaps": gaps,
               "depth_topic": self.depth_topic or "none",
               "initial_pose_topic": self.initial_pose_topic or "none",
               "initial_poses": [{"seconds": round(p.timestamp, 3),
                                  "position_m": [round(float(v), 3) for v in p.T_world_cam[:3, 3]]}
                                 for p in self._initial_poses],
               "kidnapped_frames": np.flatnonzero(self._kidnapped).tolist()}
        if self.depth_topic:
            out["depth_encoding"] = self._depth_encoding or "none (no messages)"
            out["depth_max_gap_s"] = self.depth_max_gap_s
            out["frames_without_depth"] = sum(loc is None for loc in self._depth_locs)
        if self.distortion:
            out["distortion"] = self.distortion
        if self._damage:
            out["damage"] = self._damage
        if self._meta:
            out["written_by"] = {k: v for k, v in self._meta.items() if k in ("version", "source_format")}
            try:
                out["metadata"] = json.loads(self._meta.get("metadata", "{}"))
            except ValueError:
                out["metadata"] = self._meta.get("metadata")
        return out
