"""ROS 2 bags in MCAP: read a camera + odometry + ground-truth recording, and write one.

Topics (defaults; every one can be changed, and the reader falls back to the one channel of the
right type when a default name is absent):

    /camera/image/compressed  sensor_msgs/msg/CompressedImage (jpeg/png)   or
    /camera/image_raw         sensor_msgs/msg/Image (rgb8, bgr8, mono8)
    /camera/camera_info       sensor_msgs/msg/CameraInfo (k = fx 0 cx 0 fy cy 0 0 1; no distortion)
    /odom                     nav_msgs/msg/Odometry, CUMULATIVE pose of the robot in frame "odom"
    /ground_truth/pose        geometry_msgs/msg/PoseStamped, T_world_cam in frame "world"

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
odometry topic gets odometry derived from ground truth plus noise, as the datasets do.

Writing (``write_mcap``): per frame a CameraInfo, an image, a PoseStamped and (when the frame has
odometry) an Odometry, all stamped ``round(timestamp * 1e9)`` ns. Things ROS has no message for go in an
MCAP metadata record named "cvae-reloc" (name, kidnapped frames, odometry gaps, source info) and the
true modes, when known, in an attachment "true_modes.npz". Schemas carry complete ros2msg definitions
(every dependency in a ``MSG:`` block), so any ROS 2 MCAP tool decodes the file.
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


COMPRESSED_TOPIC, RAW_TOPIC = "/camera/image/compressed", "/camera/image_raw"
IMAGE_TYPES = ("sensor_msgs/CompressedImage", "sensor_msgs/Image")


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
def write_mcap(seq: Sequence, path: str | Path, *, topics: McapTopics | None = None,
               image_format: str = "jpeg", jpeg_quality: int = 95, metadata: dict | None = None,
               progress: bool = True, overwrite: bool = False) -> Path:
    """Write ``seq`` as a ROS 2 MCAP bag at ``path`` (atomically); returns ``path``.

    ``image_format``: "jpeg" (lossy, ``jpeg_quality``), "png" (lossless) or "raw" (sensor_msgs/Image rgb8).
    An existing ``path`` raises FileExistsError unless ``overwrite``. Timestamps must be >= 0 s.
    """
    if image_format not in ("jpeg", "png", "raw"):
        raise OptionError(f"{path}: image_format must be 'jpeg', 'png' or 'raw', got {image_format!r}")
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


class McapSequence(Sequence):
    """A ROS 2 MCAP bag (see the module doc for topics, matching and conventions).

    Topic options default to the ``McapTopics`` names; a default name that is absent falls back to the
    one channel of the right type. An explicitly named topic must exist. ``intrinsics`` overrides (or
    replaces a missing) CameraInfo. ``odometry_noise`` / ``odometry_seed`` only matter for bags without
    odometry. ``T_base_cam``: the camera's pose in the frame that odometry and ground truth describe.
    """

    format = "mcap"

    def __init__(self, path: str | Path, *, image_topic: str | None = None, camera_info_topic: str | None = None,
                 odometry_topic: str | None = None, ground_truth_topic: str | None = None,
                 intrinsics: Intrinsics | None = None, max_time_gap_s: float = 0.1,
                 T_base_cam: np.ndarray | None = None,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0):
        path = Path(path)
        if path.is_dir() and is_mcap(path):
            path = next(path.glob("*.mcap"))  # a rosbag2 folder: its one bag file
        self.path = path
        if not path.is_file():
            raise MissingDataError(f"{path}: no such MCAP file")
        max_time_gap_s = checked_option(path, "max_time_gap_s", max_time_gap_s, float, lo=0, lo_open=True)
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
            self.image_topic = self._resolve("image", image_topic, [wanted_image, COMPRESSED_TOPIC, RAW_TOPIC],
                                             IMAGE_TYPES, required=True)
            self.ground_truth_topic = self._resolve("ground truth", ground_truth_topic, [topics.ground_truth],
                                                    ("geometry_msgs/PoseStamped",), required=True)
            self.camera_info_topic = self._resolve("camera info", camera_info_topic, [topics.camera_info],
                                                   ("sensor_msgs/CameraInfo",), required=intrinsics is None)
            self.odometry_topic = self._resolve("odometry", odometry_topic, [topics.odometry],
                                                ("nav_msgs/Odometry",), required=False)
            scan = [t for t in (self.image_topic, self.ground_truth_topic, self.camera_info_topic,
                                self.odometry_topic) if t]
            image_log, image_stamp, gt, odo, info_msg = [], [], [], [], None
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
        seen: dict[int, int] = {}
        keys = []
        for lt in image_log:
            keys.append((int(lt), seen.get(lt, 0)))
            seen[lt] = seen.get(lt, 0) + 1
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
        self.name = meta.get("name") or path.stem

    # -- helpers --
    def _topic_list(self) -> str:
        return ", ".join(f"{t} ({s})" for t, s in sorted(self._channels.items())) or "none"

    def _resolve(self, role: str, explicit: str | None, defaults: list, types: tuple, *,
                 required: bool) -> str | None:
        if explicit is not None:
            if explicit not in self._channels:
                raise MissingDataError(f"{self.path}: {role} topic {explicit} is not in the file; "
                                       f"topics: {self._topic_list()}")
            if self._channels[explicit] not in types:
                raise FormatError(self.path, f"{role} topic {explicit} has type {self._channels[explicit]}, "
                                  f"expected {' or '.join(types)}", field=explicit)
            return explicit
        for d in defaults:
            if d and self._channels.get(d) in types:
                return d
        candidates = [t for t, s in self._channels.items() if s in types]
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

    def _load(self, i: int) -> Frame:
        log_time, nth = self._image_keys[i]
        field = f"{self.image_topic} message at log time {log_time} ns"
        with open(self.path, "rb") as stream:
            reader, _ = _open_reader(self.path, stream)
            msgs = reader.iter_decoded_messages(topics=[self.image_topic], starting_at=log_time,
                                                ending_at=log_time)
            try:
                _schema, channel, _m, msg = next(m for k, m in enumerate(msgs) if k == nth)
            except StopIteration:
                raise FormatError(self.path, "image message vanished", field=field) from None
            except (McapError, ValueError, IndexError, EOFError) as exc:
                raise FormatError(self.path, f"cannot decode ({exc})", field=field) from None
        return self._frame(i, msg, channel.topic, field)

    def _frame(self, i: int, msg, topic: str, field: str) -> Frame:
        image = check_image(_decode_image(msg, self._channels[topic], self.path, field), self.intrinsics,
                            self.path, field=field)
        modes = self._modes[i]
        return Frame(image=image, T_world_cam=self._poses[i].copy(), timestamp=float(self._stamps_ns[i] / 1e9),
                     intrinsics=self.intrinsics, index=i, T_prev_cur=self._odometry[i],
                     kidnapped=bool(self._kidnapped[i]), true_modes_N44=None if modes is None else modes.copy())

    def __iter__(self):
        # One pass over the file instead of one indexed read per frame (about 3x faster for JPEG bags).
        index = {key: i for i, key in enumerate(self._image_keys)}
        pending: dict[int, Frame] = {}  # frames decoded before their turn (image stamps out of log order)
        nxt, seen = 0, {}
        with open(self.path, "rb") as stream:
            reader, _ = _open_reader(self.path, stream)
            try:
                for _s, channel, message, msg in reader.iter_decoded_messages(topics=[self.image_topic]):
                    nth = seen.get(message.log_time, 0)
                    seen[message.log_time] = nth + 1
                    i = index.get((message.log_time, nth))
                    if i is None:
                        continue  # dropped: no ground truth near it
                    field = f"{self.image_topic} message at log time {message.log_time} ns"
                    pending[i] = self._frame(i, msg, channel.topic, field)
                    while nxt in pending:
                        yield pending.pop(nxt)
                        nxt += 1
            except (McapError, ValueError, IndexError, EOFError) as exc:
                raise FormatError(self.path, f"cannot decode {self.image_topic} ({exc})") from None
        if nxt != len(self):
            raise FormatError(self.path, f"only {nxt} of {len(self)} image messages could be read again",
                              field=self.image_topic)

    def info(self) -> dict:
        topics = {t: {"type": s, "messages": self._counts.get(t, 0)} for t, s in sorted(self._channels.items())}
        out = {"path": str(self.path), "topics": topics, "image_topic": self.image_topic,
               "ground_truth_topic": self.ground_truth_topic, "camera_info_topic": self.camera_info_topic,
               "odometry_topic": self.odometry_topic, "odometry": self.odometry_source,
               "frames_dropped_without_ground_truth": self.dropped_without_ground_truth,
               "kidnapped_frames": np.flatnonzero(self._kidnapped).tolist()}
        if self.distortion:
            out["distortion"] = self.distortion
        if self._meta:
            out["written_by"] = {k: v for k, v in self._meta.items() if k in ("version", "source_format")}
            try:
                out["metadata"] = json.loads(self._meta.get("metadata", "{}"))
            except ValueError:
                out["metadata"] = self._meta.get("metadata")
        return out
