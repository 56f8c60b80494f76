"""ROS 2 bags in MCAP: read a camera + odometry + ground-truth recording, and write one.

Topics (defaults; every one can be changed, and the reader falls back to the one channel of the
right type when a default name is absent):

    /camera/image/compressed  sensor_msgs/msg/CompressedImage (jpeg/png)   or
    /camera/image_raw         sensor_msgs/msg/Image (rgb8, bgr8, mono8)
    /camera/camera_info       sensor_msgs/msg/CameraInfo (k = fx 0 cx 0 fy cy 0 0 1; no distortion)
    /odom                     nav_msgs/msg/Odometry, CUMULATIVE pose of the robot in frame "odom"
    /ground_truth/pose        geometry_msgs/msg/PoseStamped, T_world_cam in frame "world"
    /camera/depth/image_raw   sensor_msgs/msg/Image (16UC1 mm or 32FC1 m), optional, registered to the
                              colour image (same size); no fallback by type (raw colour images share it):
                              the topic named by ``depth_topic``, else the one of ``DEPTH_TOPICS`` present

Frames and conventions: the camera frame ("camera") has OpenCV axes (x right, y down, z forward), which
is also ROS's optical-frame convention. We publish the camera's own pose as the odometry pose (base =
camera: ``child_frame_id`` is "camera"); the odometry starts at the identity, so "odom" is the first
camera pose. For bags whose odometry and ground truth describe a robot base other than the camera,
pass ``T_base_cam`` (the camera in the base frame) and poses become ``T_x_base @ T_base_cam``.

Reading: every image message is one frame, stamped with its ``header.stamp`` (log time when stamps are
unset). Ground truth and odometry are matched to each image stamp by interpolation (linear in
translation, slerp in rotation) between the bracketing messages, each at most ``max_time_gap_s`` away;
at the ends the nearest message within ``max_time_gap_s`` is used. Images with no ground truth that
close are dropped (counted in ``info()``); frames without odometry that close get
``T_prev_cur = None``. Increments: ``T_prev_cur = inv(T_odom_prev) @ T_odom_cur``. A bag without an
odometry topic gets odometry derived from ground truth plus noise, as the datasets do. Depth is not
interpolated: each frame gets the depth message nearest its stamp, if one is at most ``depth_max_gap_s``
away, else ``depth_m = None``; depth pixels are converted only when a frame is loaded.

Writing (``write_mcap``): per frame a CameraInfo, an image, a PoseStamped, (when the frame has
odometry) an Odometry and (when it has ``depth_m``) a depth Image, all stamped ``round(timestamp * 1e9)``
ns. Things ROS has no message for go in an MCAP metadata record named "cvae-reloc" (name, kidnapped
frames, odometry gaps, source info) and the true modes, when known, in an attachment "true_modes.npz".
Schemas carry complete ros2msg definitions (every dependency in a ``MSG:`` block), so any ROS 2 MCAP tool
decodes the file.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from scipy.spatial.transform import Rotation
from tqdm import tqdm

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
from .atomic import atomic_output
from .base import Frame, Intrinsics, Sequence
from .errors import FormatError, MissingDataError, SequenceError
from .geometry import check_pose, check_quat, invert_T, make_T
from .odometry import OdometryNoise, odometry_from_poses

META_NAME = "cvae-reloc"
META_VERSION = "1"
MODES_ATTACHMENT = "true_modes.npz"
WORLD_FRAME, ODOM_FRAME, CAMERA_FRAME = "world", "odom", "camera"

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


COMPRESSED_TOPIC, RAW_TOPIC = "/camera/image/compressed", "/camera/image_raw"
IMAGE_TYPES = ("sensor_msgs/CompressedImage", "sensor_msgs/Image")
# Depth topics looked for when none is named: ours, then what common drivers publish (RealSense, OpenNI,
# Azure Kinect, OAK). Not every one is registered to the colour camera: a bag holding two of them must name one.
DEPTH_TOPICS = ("/camera/depth/image_raw", "/camera/aligned_depth_to_color/image_raw",
                "/camera/camera/aligned_depth_to_color/image_raw", "/camera/depth_registered/image_raw",
                "/camera/depth_registered/image_rect", "/camera/depth/image_rect_raw",
                "/camera/camera/depth/image_rect_raw", "/depth/image_rect_raw", "/depth/image_raw",
                "/depth_to_rgb/image_raw", "/stereo/depth")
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


def _log_time_keys(log_times: list[int]) -> list[tuple[int, int]]:
    """A key per message: (log time, its rank among the messages of that log time, in file order)."""
    seen: dict[int, int] = {}
    keys = []
    for lt in log_times:
        keys.append((int(lt), seen.get(lt, 0)))
        seen[lt] = seen.get(lt, 0) + 1
    return keys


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
               metadata: dict | None = None, progress: bool = True, overwrite: bool = False) -> Path:
    """Write ``seq`` as a ROS 2 MCAP bag at ``path`` (atomically); returns ``path``.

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
    T_odom_cam = np.eye(4)  # the odometry frame starts at the first camera pose
    has_odometry = False
    pending_odometry: list[tuple[int, np.ndarray]] = []
    depth_frames = 0
    with atomic_output(path, overwrite=overwrite) as tmp, open(tmp, "wb") as stream:
        writer = Ros2Writer(stream)
        image_type = "sensor_msgs/Image" if image_format == "raw" else "sensor_msgs/CompressedImage"
        schemas = {t: writer.register_msgdef(full_name(t), ros2msg_schema(t)) for t in (
            image_type, "sensor_msgs/CameraInfo", "geometry_msgs/PoseStamped", "nav_msgs/Odometry")}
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
            writer.write_message(topics.ground_truth, schemas["geometry_msgs/PoseStamped"], {
                "header": {"stamp": _stamp(ns), "frame_id": WORLD_FRAME},
                "pose": _pose_msg(frame.T_world_cam)}, log_time=ns)
            if frame.T_prev_cur is not None:
                T_odom_cam = T_odom_cam @ frame.T_prev_cur
                has_odometry = True
            elif i > 0:
                gaps.append(i)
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
            "conventions": "ground truth = T_world_cam (OpenCV/optical camera axes); odometry = cumulative "
                           "camera pose in frame odom (base = camera), identity at the first frame",
            "source": json.dumps(json_safe(seq.info())), "metadata": json.dumps(json_safe(metadata or {}))})
        if any(m is not None for m in modes):
            buf = io.BytesIO()
            stacked, counts = pack_modes(modes)
            np.savez(buf, true_modes_M44=stacked, true_modes_count_N=counts)
            writer.add_attachment(0, 0, MODES_ATTACHMENT, "application/x-npz", buf.getvalue())
        writer.finish()
    return path


# ---- reading -------------------------------------------------------------------------------------------
def _open_reader(path: Path, stream):
    try:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
    except (McapError, ValueError, OSError, EOFError, StopIteration) as exc:
        raise FormatError(path, f"not a readable MCAP file ({type(exc).__name__}: {exc})") from None
    if summary is None:
        raise FormatError(path, "has no summary section (an unfinished recording? try `mcap recover`)")
    return reader, summary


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


class McapSequence(Sequence):
    """A ROS 2 MCAP bag (see the module doc for topics, matching and conventions).

    Topic options default to the ``McapTopics`` names; a default name that is absent falls back to the
    one channel of the right type. An explicitly named topic must exist. ``intrinsics`` overrides (or
    replaces a missing) CameraInfo. ``odometry_noise`` / ``odometry_seed`` only matter for bags without
    odometry. ``T_base_cam``: the camera's pose in the frame that odometry and ground truth describe.
    ``depth_topic``: a sensor_msgs/Image depth topic registered to the colour image (None: the one of
    ``DEPTH_TOPICS`` present, if exactly one; "": no depth); ``depth_max_gap_s``: how far from a frame's stamp
    its depth message may be.
    """

    format = "mcap"

    def __init__(self, path: str | Path, *, image_topic: str | None = None, camera_info_topic: str | None = None,
                 odometry_topic: str | None = None, ground_truth_topic: str | None = None,
                 intrinsics: Intrinsics | None = None, max_time_gap_s: float = 0.1,
                 T_base_cam: np.ndarray | None = None, depth_topic: str | None = None,
                 depth_max_gap_s: float = 0.05,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0):
        path = Path(path)
        if path.is_dir() and is_mcap(path):
            path = next(path.glob("*.mcap"))  # a rosbag2 folder: its one bag file
        self.path = path
        if not path.is_file():
            raise MissingDataError(f"{path}: no such MCAP file")
        max_time_gap_s = checked_option(path, "max_time_gap_s", max_time_gap_s, float, lo=0, lo_open=True)
        depth_max_gap_s = checked_option(path, "depth_max_gap_s", depth_max_gap_s, float, lo=0)
        if depth_topic is not None and not isinstance(depth_topic, str):
            raise OptionError(f"{path}: option depth_topic: expected a topic name, or '' for no depth, "
                              f"got {depth_topic!r}")
        T_base_cam = None if T_base_cam is None else check_pose(np.asarray(T_base_cam, float), path,
                                                                field="T_base_cam option")
        with open(path, "rb") as stream:
            reader, summary = _open_reader(path, stream)
            self._channels = {c.topic: _short(summary.schemas[c.schema_id].name) if c.schema_id else "?"
                              for c in summary.channels.values()}
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            self._counts = {c.topic: int(counts.get(cid, 0)) for cid, c in summary.channels.items()}
            meta = {}
            for record in reader.iter_metadata():
                if record.name == META_NAME:
                    meta = dict(record.metadata)
            self._meta = meta
            wanted_image = image_topic or meta.get("image_topic")
            topics = McapTopics()
            # Depth images are images too: never the colour image unless named so.
            not_colour = {t for t in self._channels if "depth" in t.lower()} | {depth_topic, meta.get("depth_topic")}
            self.image_topic = self._resolve("image", image_topic, [wanted_image, COMPRESSED_TOPIC, RAW_TOPIC],
                                             IMAGE_TYPES, required=True, exclude=not_colour)
            self.ground_truth_topic = self._resolve("ground truth", ground_truth_topic, [topics.ground_truth],
                                                    ("geometry_msgs/PoseStamped",), required=True)
            self.camera_info_topic = self._resolve("camera info", camera_info_topic, [topics.camera_info],
                                                   ("sensor_msgs/CameraInfo",), required=intrinsics is None)
            self.odometry_topic = self._resolve("odometry", odometry_topic, [topics.odometry],
                                                ("nav_msgs/Odometry",), required=False)
            self.depth_topic = self._resolve_depth(depth_topic, meta.get("depth_topic"))
            scan = [t for t in (self.image_topic, self.ground_truth_topic, self.camera_info_topic,
                                self.odometry_topic, self.depth_topic) if t]
            image_log, image_stamp, gt, odo, info_msg = [], [], [], [], None
            depth_log, depth_stamp, self._depth_encoding = [], [], None
            try:
                for _schema, channel, message, msg in reader.iter_decoded_messages(topics=scan):
                    t = channel.topic
                    if t == self.image_topic:
                        image_log.append(message.log_time)
                        image_stamp.append(_header_ns(msg.header))
                    elif t == self.ground_truth_topic:
                        gt.append((_header_ns(msg.header), message.log_time,
                                   _T_from_pose_msg(msg.pose, path, f"{t}[{len(gt)}].pose")))
                    elif t == self.odometry_topic:
                        odo.append((_header_ns(msg.header), message.log_time,
                                    _T_from_pose_msg(msg.pose.pose, path, f"{t}[{len(odo)}].pose.pose")))
                    elif t == self.depth_topic:
                        # Only where and when: the pixels are converted when a frame is loaded.
                        depth_log.append(message.log_time)
                        depth_stamp.append(_header_ns(msg.header))
                        self._depth_encoding = self._depth_encoding or str(msg.encoding)
                    elif t == self.camera_info_topic and info_msg is None:
                        info_msg = msg
            except (McapError, ValueError, IndexError, EOFError) as exc:
                raise FormatError(path, f"cannot decode messages ({type(exc).__name__}: {exc})") from None
        if not image_log:
            raise MissingDataError(f"{path}: topic {self.image_topic} has no messages")
        self.distortion: dict | None = None
        if intrinsics is None:
            intrinsics = self._intrinsics_from(info_msg)
        self._intrinsics = intrinsics

        # Frame time: header stamps, unless the recorder left them all unset.
        stamps = np.array(image_stamp if any(image_stamp) else image_log, dtype=np.int64)
        # Several images may share a log time: key each by (log time, its rank among those in file order).
        keys = _log_time_keys(image_log)
        order = np.argsort(stamps, kind="stable")
        stamps = stamps[order]
        max_gap = int(max_time_gap_s * 1e9)

        gt_stamps, gt_poses = self._track(gt)
        if T_base_cam is not None:
            gt_poses = gt_poses @ T_base_cam
        poses, valid = interpolate_poses(gt_stamps, gt_poses, stamps, max_gap)
        if not valid.any():
            raise MissingDataError(f"{path}: no image on {self.image_topic} has a {self.ground_truth_topic} "
                                   f"message within {max_time_gap_s} s")
        self.dropped_without_ground_truth = int((~valid).sum())
        self._stamps_ns, self._poses = stamps[valid], poses[valid]
        self._image_keys = [keys[k] for k, ok in zip(order, valid, strict=True) if ok]
        n = len(self._poses)

        kidnapped = set(json.loads(meta.get("kidnapped_frames", "[]")))
        self._kidnapped = np.array([i in kidnapped for i in range(n)], dtype=bool) if n == len(image_log) \
            else np.zeros(n, dtype=bool)
        if self.odometry_topic:
            odo_stamps, odo_poses = self._track(odo)
            if T_base_cam is not None:
                odo_poses = odo_poses @ T_base_cam
            T_odom, ok = interpolate_poses(odo_stamps, odo_poses, self._stamps_ns, max_gap)
            gaps = set(json.loads(meta.get("odometry_gaps", "[]"))) if n == len(image_log) else set()
            self._odometry = [None] + [
                invert_T(T_odom[i - 1]) @ T_odom[i] if ok[i - 1] and ok[i] and i not in gaps else None
                for i in range(1, n)]
            self.odometry_source = f"topic {self.odometry_topic} (cumulative poses, interpolated)"
        elif meta.get("odometry") == "none":
            self._odometry = [None] * n
            self.odometry_source = "none (the sequence written had no odometry)"
        else:
            rng = np.random.default_rng(odometry_seed)
            self._odometry = odometry_from_poses(self._poses, odometry_noise, rng)
            self.odometry_source = (f"derived from ground truth + {odometry_noise} (seed {odometry_seed}): "
                                    "the bag has no nav_msgs/Odometry topic")
        self._modes = self._read_modes(n) if n == len(image_log) else [None] * n
        self.depth_max_gap_s = depth_max_gap_s
        self._depth_keys = self._pair_depth(depth_log, depth_stamp, round(depth_max_gap_s * 1e9))
        self.name = meta.get("name") or path.stem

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

    def _pair_depth(self, log_times: list[int], header_stamps: list[int], max_gap: int) -> list:
        """Per frame, the key of the depth message nearest its stamp within ``max_gap`` ns, or None."""
        if not self.depth_topic:
            return [None] * len(self)
        keys = _log_time_keys(log_times)
        # Header stamps, unless the recorder left them all unset (as for the images).
        stamps = np.array(header_stamps if any(header_stamps) else log_times, dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        nearest = nearest_within(stamps[order], self._stamps_ns, max_gap)
        return [None if k < 0 else keys[order[k]] for k in nearest]

    @staticmethod
    def _track(msgs: list[tuple[int, int, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, poses) sorted by time: header stamps, or log times if the stamps were all left unset."""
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
            reader, _ = _open_reader(self.path, stream)
            for att in reader.iter_attachments():
                if att.name == MODES_ATTACHMENT:
                    try:
                        with np.load(io.BytesIO(att.data), allow_pickle=False) as z:
                            modes = unpack_modes(z["true_modes_M44"], z["true_modes_count_N"])
                    except (ValueError, KeyError, OSError) as exc:
                        raise FormatError(self.path, f"unreadable ({exc})", field=MODES_ATTACHMENT) from None
                    if len(modes) != n:
                        raise FormatError(self.path, f"{len(modes)} entries for {n} frames",
                                          field=MODES_ATTACHMENT)
                    return modes
        return [None] * n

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

    def _read_message(self, reader, topic: str, key: tuple[int, int], what: str):
        log_time, nth = key
        field = _message_field(topic, log_time)
        msgs = reader.iter_decoded_messages(topics=[topic], starting_at=log_time, ending_at=log_time)
        try:
            return next(m for k, m in enumerate(msgs) if k == nth)[3]
        except StopIteration:
            raise FormatError(self.path, f"{what} message vanished", field=field) from None
        except (McapError, ValueError, IndexError, EOFError) as exc:
            raise FormatError(self.path, f"cannot decode ({exc})", field=field) from None

    def _load(self, i: int) -> Frame:
        image_key, depth_key = self._image_keys[i], self._depth_keys[i]
        with open(self.path, "rb") as stream:
            reader, _ = _open_reader(self.path, stream)
            msg = self._read_message(reader, self.image_topic, image_key, "image")
            depth_msg = None if depth_key is None else self._read_message(reader, self.depth_topic, depth_key,
                                                                          "depth")
        depth = None
        if depth_msg is not None:
            depth_field = _message_field(self.depth_topic, depth_key[0])
            depth = _decode_depth(depth_msg, self.path, depth_field), depth_field
        return self._frame(i, msg, _message_field(self.image_topic, image_key[0]), depth)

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
        modes = self._modes[i]
        return Frame(image=image, T_world_cam=self._poses[i].copy(), timestamp=float(self._stamps_ns[i] / 1e9),
                     intrinsics=self.intrinsics, index=i, T_prev_cur=self._odometry[i],
                     kidnapped=bool(self._kidnapped[i]), true_modes_N44=None if modes is None else modes.copy(),
                     depth_m=depth_m)

    def __iter__(self):
        # One pass over the file instead of one indexed read per frame (about 3x faster for JPEG bags).
        index = {key: i for i, key in enumerate(self._image_keys)}
        # A depth message may be the nearest for several frames (a slower depth stream): kept until its last.
        depth_users: dict[tuple[int, int], int] = {}
        for key in self._depth_keys:
            if key is not None:
                depth_users[key] = depth_users.get(key, 0) + 1
        images: dict[int, tuple] = {}  # frame -> (image message, field), read before its turn
        depths: dict[tuple[int, int], tuple[np.ndarray, str]] = {}  # depth key -> (depth_m, field)
        topics = [self.image_topic] + ([self.depth_topic] if depth_users else [])
        nxt, seen = 0, {t: {} for t in topics}
        with open(self.path, "rb") as stream:
            reader, _ = _open_reader(self.path, stream)
            try:
                for _s, channel, message, msg in reader.iter_decoded_messages(topics=topics):
                    topic, log_time = channel.topic, message.log_time
                    nth = seen[topic].get(log_time, 0)
                    seen[topic][log_time] = nth + 1
                    field = _message_field(topic, log_time)
                    if topic == self.image_topic:
                        i = index.get((log_time, nth))
                        if i is None:
                            continue  # dropped: no ground truth near it
                        images[i] = msg, field
                    elif (log_time, nth) in depth_users:
                        depths[log_time, nth] = _decode_depth(msg, self.path, field), field
                    # Frames in order, each once its image (stamps may be out of log order) and depth are read.
                    while nxt in images and (self._depth_keys[nxt] is None or self._depth_keys[nxt] in depths):
                        yield self._frame(nxt, *images.pop(nxt), self._take_depth(nxt, depths, depth_users))
                        nxt += 1
            except (McapError, ValueError, IndexError, EOFError) as exc:
                raise FormatError(self.path, f"cannot decode {', '.join(topics)} ({exc})") from None
        if nxt != len(self):
            raise FormatError(self.path, f"only {nxt} of {len(self)} frames could be read again (their image or "
                              "depth message is gone)", field=self.image_topic)

    def _take_depth(self, i: int, depths: dict, users: dict) -> tuple[np.ndarray, str] | None:
        key = self._depth_keys[i]
        if key is None:
            return None
        users[key] -= 1
        if users[key] == 0:
            return depths.pop(key)
        depth_m, field = depths[key]
        return depth_m.copy(), field  # another frame still needs it: never hand out the same array twice

    def info(self) -> dict:
        topics = {t: {"type": s, "messages": self._counts.get(t, 0)} for t, s in sorted(self._channels.items())}
        out = {"path": str(self.path), "topics": topics, "image_topic": self.image_topic,
               "ground_truth_topic": self.ground_truth_topic, "camera_info_topic": self.camera_info_topic,
               "odometry_topic": self.odometry_topic, "odometry": self.odometry_source,
               "depth_topic": self.depth_topic or "none",
               "frames_dropped_without_ground_truth": self.dropped_without_ground_truth,
               "kidnapped_frames": np.flatnonzero(self._kidnapped).tolist()}
        if self.depth_topic:
            out["depth_encoding"] = self._depth_encoding or "none (no messages)"
            out["depth_max_gap_s"] = self.depth_max_gap_s
            out["frames_without_depth"] = sum(k is None for k in self._depth_keys)
        if self.distortion:
            out["distortion"] = self.distortion
        if self._meta:
            out["written_by"] = {k: v for k, v in self._meta.items() if k in ("version", "source_format")}
            try:
                out["metadata"] = json.loads(self._meta.get("metadata", "{}"))
            except ValueError:
                out["metadata"] = self._meta.get("metadata")
        return out
