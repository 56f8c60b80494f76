import dataclasses
import re
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from scipy.spatial.transform import Rotation

from sequences import mcap_bag
from sequences._common import OptionError
from sequences.base import Frame, Intrinsics
from sequences.errors import FormatError, MissingDataError
from sequences.geometry import make_T
from sequences.mcap_bag import (
    PRIMITIVES,
    McapSequence,
    _decode_depth,
    _decode_image,
    full_name,
    ros2msg_schema,
    write_mcap,
)
from sequences.sevenscenes import SevenScenesSequence
from sequences.synthetic import make_scene
from tests.sequences._helpers import KITCHEN, MemorySequence, require, subset


@pytest.fixture(scope="module")
def synthetic():
    return subset(make_scene("ceiling").sequence(n_frames=10, seed=2, kidnap_at=5), 10)


@pytest.fixture(scope="module")
def bag_jpeg(tmp_path_factory, synthetic):
    return write_mcap(synthetic, tmp_path_factory.mktemp("bags") / "s.mcap", progress=False)


def _T(pose) -> np.ndarray:
    o, p = pose.orientation, pose.position
    return make_T(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(), [p.x, p.y, p.z])


# ---- what other tools see --------------------------------------------------------------------------
def test_schemas_are_complete_ros2msg(bag_jpeg):
    with open(bag_jpeg, "rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    names = {s.name for s in schemas}
    assert names == {"sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo",
                     "geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"}
    for schema in schemas:
        assert schema.encoding == "ros2msg"
        blocks = schema.data.decode().split("=" * 80 + "\n")
        defined = {re.match(r"MSG: (\S+)", b).group(1) for b in blocks[1:]}
        used = {line.split()[0].split("[")[0] for b in blocks for line in b.splitlines()
                if line.strip() and not line.startswith("MSG:")}
        assert used - PRIMITIVES <= defined, f"{schema.name}: undefined {used - PRIMITIVES - defined}"
    assert "MSG: builtin_interfaces/Time" in ros2msg_schema("nav_msgs/Odometry")
    assert "MSG: sensor_msgs/RegionOfInterest" in ros2msg_schema("sensor_msgs/CameraInfo")


def test_written_bag_decodes_with_mcap_ros2(bag_jpeg, synthetic):
    with open(bag_jpeg, "rb") as f:
        msgs = [(c.topic, m.log_time, d) for _, c, m, d in
                make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    by_topic = {}
    for topic, log_time, msg in msgs:
        by_topic.setdefault(topic, []).append((log_time, msg))
    assert {t: len(v) for t, v in by_topic.items()} == {
        "/camera/image/compressed": 10, "/camera/camera_info": 10, "/ground_truth/pose": 10, "/odom": 10}
    intr = synthetic.intrinsics
    info = by_topic["/camera/camera_info"][0][1]
    assert list(info.k) == [intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1]
    assert (info.width, info.height) == (intr.width, intr.height)
    odom_prev = None
    for k, frame in enumerate(synthetic):
        log_time, img = by_topic["/camera/image/compressed"][k]
        assert log_time == round(frame.timestamp * 1e9)
        assert img.header.stamp.sec * 10**9 + img.header.stamp.nanosec == log_time
        assert img.format == "jpeg"
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        assert np.abs(rgb.astype(int) - frame.image).mean() < 3
        gt = by_topic["/ground_truth/pose"][k][1]
        assert gt.header.frame_id == "world"
        assert np.allclose(_T(gt.pose), frame.T_world_cam, atol=1e-12)
        odom = by_topic["/odom"][k][1]
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "camera")
        T_odom = _T(odom.pose.pose)
        if odom_prev is None:
            assert np.allclose(T_odom, np.eye(4))  # odometry starts at the identity
        else:  # cumulative: each pose is the previous one moved by the frame's increment
            assert np.allclose(T_odom, odom_prev @ frame.T_prev_cur, atol=1e-12)
        odom_prev = T_odom


# ---- round trips through our reader ------------------------------------------------------------------
@pytest.mark.parametrize("image_format", ["png", "raw"])
def test_lossless_round_trip(tmp_path, synthetic, image_format):
    back = McapSequence(write_mcap(synthetic, tmp_path / "s.mcap", image_format=image_format, progress=False))
    assert len(back) == 10 and back.name == synthetic.name
    assert back.intrinsics == synthetic.intrinsics
    assert np.allclose(back.timestamps_N, synthetic.timestamps_N, atol=1e-9)
    assert np.allclose(back.poses_N44, synthetic.poses_N44, atol=1e-12)
    assert back.kidnapped_N.tolist() == synthetic.kidnapped_N.tolist()
    for a, b in zip(synthetic, back, strict=True):
        assert np.array_equal(a.image, b.image)
        assert (a.T_prev_cur is None) == (b.T_prev_cur is None)
        if a.T_prev_cur is not None:
            assert np.allclose(a.T_prev_cur, b.T_prev_cur, atol=1e-9)
        assert np.array_equal(a.true_modes_N44, b.true_modes_N44)


def test_real_kitchen_round_trip_jpeg(tmp_path):
    src = subset(SevenScenesSequence(require(KITCHEN / "seq-02")), 4)
    back = McapSequence(write_mcap(src, tmp_path / "k.mcap", progress=False))
    assert np.array_equal(back.poses_N44[:, :3, 3], src.poses_N44[:, :3, 3])  # centres: float64 fields
    assert np.allclose(back.poses_N44[:, :3, :3], src.poses_N44[:, :3, :3], atol=1e-12)  # via quaternions
    assert np.abs(back[2].image.astype(int) - src[2].image).mean() < 3  # JPEG: close, not equal
    assert np.allclose(back[2].T_prev_cur, src[2].T_prev_cur, atol=1e-9)


def test_sequence_without_odometry_writes_no_odometry_topic(tmp_path):
    seq = make_scene("ceiling").training_set(4, seed=0)
    back = McapSequence(write_mcap(seq, tmp_path / "t.mcap", image_format="png", progress=False))
    assert "/odom" not in back.info()["topics"]
    assert all(f.T_prev_cur is None for f in back)


def test_existing_bag_is_kept_and_failures_leave_nothing(tmp_path, synthetic, bag_jpeg):
    size = bag_jpeg.stat().st_size
    with pytest.raises(FileExistsError):
        write_mcap(synthetic, bag_jpeg, progress=False)
    assert bag_jpeg.stat().st_size == size
    bad = subset(synthetic, 3)
    # A new frame: subset shares the fixture's frames, which later tests read.
    bad.frames[2] = dataclasses.replace(bad.frames[2], image=bad.frames[2].image[:10])
    with pytest.raises(FormatError, match="frame 2"):
        write_mcap(bad, tmp_path / "bad.mcap", progress=False)
    assert list(tmp_path.iterdir()) == []


# ---- a bag as a robot would record it ----------------------------------------------------------------
def _robot_bag(path, *, with_ground_truth=True, with_odometry=True, width=8, height=6, extra=()):
    """Images (bgr8, padded rows) at 10 Hz from 0.05 s, ground truth at 100 Hz over [0.1, 0.5] s moving
    x = t m and yaw = t rad, odometry at 50 Hz over [0, 0.6] s moving x = 2t in its own frame; ``extra``:
    more (t, topic, type, message) events."""
    def stamp(t):
        ns = round(t * 1e9)
        return {"sec": ns // 10**9, "nanosec": ns % 10**9}, ns

    def pose(x, yaw):
        q = Rotation.from_euler("z", yaw).as_quat()
        return {"position": {"x": x, "y": 0.0, "z": 0.0}, "orientation": dict(zip("xyzw", q, strict=True))}

    with open(path, "wb") as f:
        w = Ros2Writer(f)
        s = {t: w.register_msgdef(full_name(t), ros2msg_schema(t)) for t in (
            "sensor_msgs/Image", "sensor_msgs/CameraInfo", "geometry_msgs/PoseStamped", "nav_msgs/Odometry")}
        if any(e[2] == "sensor_msgs/CompressedImage" for e in extra):
            s["sensor_msgs/CompressedImage"] = w.register_msgdef(full_name("sensor_msgs/CompressedImage"),
                                                                 ros2msg_schema("sensor_msgs/CompressedImage"))
        events = list(extra)
        for k in range(6):
            t = 0.05 + 0.1 * k
            bgr = np.zeros((height, width * 3 + 4), np.uint8)  # 4 bytes of row padding
            bgr[:, 0:3 * width:3] = 10 * k  # blue
            bgr[:, 2:3 * width:3] = 200  # red
            events.append((t, "/cam/image_raw", "sensor_msgs/Image", {
                "header": {"stamp": stamp(t)[0], "frame_id": "cam"}, "height": height, "width": width,
                "encoding": "bgr8", "step": width * 3 + 4, "data": bgr.tobytes()}))
            events.append((t, "/cam/info", "sensor_msgs/CameraInfo", {
                "header": {"stamp": stamp(t)[0]}, "height": height, "width": width,
                "k": [10.0, 0, 4, 0, 10.0, 3, 0, 0, 1]}))
        if with_ground_truth:
            for k in range(41):
                t = 0.1 + 0.01 * k
                events.append((t, "/mocap/pose", "geometry_msgs/PoseStamped",
                               {"header": {"stamp": stamp(t)[0], "frame_id": "world"}, "pose": pose(t, t)}))
        for k in range(31 if with_odometry else 0):
            t = 0.02 * k
            events.append((t, "/wheel/odom", "nav_msgs/Odometry",
                           {"header": {"stamp": stamp(t)[0], "frame_id": "odom"}, "child_frame_id": "base",
                            "pose": {"pose": pose(2 * t, 0.0)}}))
        for t, topic, type_, msg in sorted(events, key=lambda e: e[0]):
            w.write_message(topic, s[type_], msg, log_time=stamp(t)[1])
        w.finish()
    return path


def test_robot_bag_is_matched_by_interpolation(tmp_path):
    seq = McapSequence(_robot_bag(tmp_path / "robot.mcap"), max_time_gap_s=0.02)
    # Topics found by type; the images at 0.05 s and 0.55 s have no ground truth within 0.02 s: kept, NaN.
    assert (seq.image_topic, seq.ground_truth_topic, seq.odometry_topic) == ("/cam/image_raw", "/mocap/pose",
                                                                             "/wheel/odom")
    assert len(seq) == 6 and np.allclose(seq.timestamps_N, [0.05, 0.15, 0.25, 0.35, 0.45, 0.55])
    assert seq.has_ground_truth_N.tolist() == [False, True, True, True, True, False]
    info = seq.info()
    assert (info["ground_truth"], info["frames_without_ground_truth"]) == ("4 of 6 frames", 2)
    assert "frames_dropped_without_ground_truth" not in info
    assert np.isnan(seq.poses_N44[[0, 5]]).all() and seq[0].T_world_cam is None and seq[5].T_world_cam is None
    for T, t in zip(seq.poses_N44[1:5], seq.timestamps_N[1:5], strict=True):
        assert np.allclose(T[:3, 3], [t, 0, 0], atol=1e-9)
        assert np.allclose(T[:3, :3], Rotation.from_euler("z", t).as_matrix(), atol=1e-9)
    assert np.array_equal(seq[3].T_world_cam, seq.poses_N44[3])
    # Odometry (x = 2t over [0, 0.6] s) covers every frame, ground truth or not: 0.2 m per frame, from odometry.
    assert seq[0].T_prev_cur is None and seq.odometry_gaps == [] and info["odometry_gaps"] == []
    for i in range(1, 6):
        assert np.allclose(seq[i].T_prev_cur[:3, 3], [0.2, 0, 0], atol=1e-9)
    frame = seq[2]
    assert frame.image.shape == (6, 8, 3)
    assert tuple(frame.image[0, 0]) == (200, 0, 20)  # bgr8 turned into RGB, padding skipped
    assert seq.intrinsics.fx == 10.0 and seq.intrinsics.width == 8


def test_iteration_matches_indexed_loading(tmp_path, bag_jpeg):
    for seq in (McapSequence(bag_jpeg), McapSequence(_robot_bag(tmp_path / "r.mcap"), max_time_gap_s=0.02)):
        frames = list(seq)
        assert len(frames) == len(seq)
        for i, f in enumerate(frames):
            assert f.index == i and np.array_equal(f.image, seq[i].image) and f.timestamp == seq[i].timestamp


def test_images_sharing_a_log_time_are_ordered_by_stamp(tmp_path):
    """A recorder that logged every image at the same time, in reverse stamp order."""
    path = tmp_path / "same_time.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        s = {t: w.register_msgdef(full_name(t), ros2msg_schema(t))
             for t in ("sensor_msgs/Image", "geometry_msgs/PoseStamped")}
        for k in (2, 1, 0):
            w.write_message("/img", s["sensor_msgs/Image"], {
                "header": {"stamp": {"sec": 1, "nanosec": k * 1000}}, "height": 1, "width": 1, "encoding": "mono8",
                "step": 1, "data": bytes([k])}, log_time=5)
        w.write_message("/gt", s["geometry_msgs/PoseStamped"], {
            "header": {"stamp": {"sec": 1, "nanosec": 1000}}, "pose": {"orientation": {"w": 1.0}}}, log_time=5)
        w.finish()
    seq = McapSequence(path, intrinsics=Intrinsics(1, 1, 0, 0, 1, 1))
    assert [seq[i].image[0, 0, 0] for i in range(3)] == [0, 1, 2]
    assert [f.image[0, 0, 0] for f in seq] == [0, 1, 2]


def test_missing_topics_are_named_with_the_topics_present(tmp_path):
    path = _robot_bag(tmp_path / "no_gt.mcap", with_ground_truth=False)
    # Ground truth is optional, but one asked for by name must be there.
    with pytest.raises(MissingDataError, match="option ground_truth_topic: ground truth topic /mocap/pose is not "
                                               "in the file; topics: ") as exc:
        McapSequence(path, ground_truth_topic="/mocap/pose")
    message = str(exc.value)
    assert str(path) in message and "/cam/image_raw (sensor_msgs/Image)" in message and "\n" not in message
    with pytest.raises(MissingDataError, match=r"image topic /camera/left is not in the file; topics: /cam/"):
        McapSequence(path, image_topic="/camera/left")


def test_bag_without_odometry_derives_it_from_ground_truth(tmp_path):
    path = _robot_bag(tmp_path / "no_odom.mcap", with_odometry=False)
    exact = McapSequence(path, max_time_gap_s=0.02, odometry_noise=None)
    assert exact.odometry_topic is None and exact.info()["odometry"].startswith("derived from ground truth")
    poses = exact.poses_N44
    assert np.allclose(exact[2].T_prev_cur, np.linalg.inv(poses[1]) @ poses[2], atol=1e-12)
    # Only between frames with ground truth (1..4): frame 1 has none before it, frame 5 has none itself.
    assert [exact[i].T_prev_cur is None for i in range(6)] == [True, True, False, False, False, True]
    assert exact.odometry_gaps == [(1, 1), (5, 5)]
    noisy = McapSequence(path, max_time_gap_s=0.02, odometry_seed=1)
    assert not np.allclose(noisy[2].T_prev_cur, exact[2].T_prev_cur)
    assert np.allclose(noisy[2].T_prev_cur, exact[2].T_prev_cur, atol=0.05)


def test_corrupt_files(tmp_path, bag_jpeg):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(FormatError, match="junk.mcap: not a readable MCAP file"):
        McapSequence(junk)
    cut = tmp_path / "cut.mcap"  # halfway through its one chunk: no complete message before the cut
    cut.write_bytes(bag_jpeg.read_bytes()[: bag_jpeg.stat().st_size // 2])
    with pytest.raises(FormatError, match=rf"cut.mcap: truncated at byte \d+ of {bag_jpeg.stat().st_size // 2} "
                                          r"\(a record is cut short\) before any complete message: nothing to read"):
        McapSequence(cut)


def test_image_decoding_of_raw_encodings():
    mono = SimpleNamespace(height=2, width=3, step=3, encoding="mono8", data=bytes(range(6)))
    img = _decode_image(mono, "sensor_msgs/Image", "x.mcap", "/img")
    assert img.shape == (2, 3, 3) and img[1, 2].tolist() == [5, 5, 5]
    rgb = SimpleNamespace(height=1, width=1, step=3, encoding="rgb8", data=bytes([1, 2, 3]))
    assert _decode_image(rgb, "sensor_msgs/Image", "x.mcap", "/img")[0, 0].tolist() == [1, 2, 3]
    bad = SimpleNamespace(height=1, width=1, step=4, encoding="rgba8", data=bytes(4))
    with pytest.raises(FormatError, match=r"x.mcap \[/img.encoding\]: image encoding 'rgba8' is not supported"):
        _decode_image(bad, "sensor_msgs/Image", "x.mcap", "/img")


# ---- depth ---------------------------------------------------------------------------------------------
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
FRAME_TIMES = [0.05, 0.15, 0.25, 0.35, 0.45, 0.55]  # the robot bag's images (ground truth or not)


def _depth_event(t, values_HW, *, topic=DEPTH_TOPIC, encoding="16UC1", bigendian=False, pad=0):
    """A depth Image as a driver publishes it: ``values_HW`` in the encoding's unit, ``pad`` junk bytes per row."""
    dtype = np.dtype((">" if bigendian else "<") + {"16UC1": "u2", "32FC1": "f4"}.get(encoding, "u1"))
    h, w = values_HW.shape
    rows = np.full((h, w * dtype.itemsize + pad), 0xAB, np.uint8)  # the padding must be skipped
    rows[:, : w * dtype.itemsize] = np.ascontiguousarray(values_HW.astype(dtype)).view(np.uint8).reshape(h, -1)
    ns = round(t * 1e9)
    return (t, topic, "sensor_msgs/Image", {
        "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "cam"}, "height": h,
        "width": w, "encoding": encoding, "is_bigendian": int(bigendian), "step": rows.shape[1],
        "data": rows.tobytes()})


def _with_depth(seq, seed=0):
    """``seq``'s frames with random depth in [0.3, 9] m, 10 % of pixels without a measurement (0)."""
    rng = np.random.default_rng(seed)
    frames = []
    for f in seq:
        d = rng.uniform(0.3, 9.0, f.image.shape[:2]).astype(np.float32)
        d[rng.random(d.shape) < 0.1] = 0
        frames.append(dataclasses.replace(f, depth_m=d))
    return MemorySequence(frames, name=seq.name)


def _depth_values(seq) -> list:
    """Each frame's depth as its one constant value (None where the frame has no depth)."""
    out = []
    for f in seq:
        if f.depth_m is not None:
            assert np.unique(f.depth_m).size == 1
        out.append(None if f.depth_m is None else round(float(f.depth_m[0, 0]), 6))
    return out


@pytest.mark.parametrize("encoding, image_format", [("16UC1", "png"), ("32FC1", "raw")])
def test_depth_round_trip(tmp_path, synthetic, encoding, image_format):
    src = _with_depth(synthetic)
    path = write_mcap(src, tmp_path / "d.mcap", image_format=image_format, depth_encoding=encoding,
                      progress=False)
    with open(path, "rb") as f:  # what other tools see
        raw = [(m.log_time, d) for _, c, m, d in make_reader(f, decoder_factories=[DecoderFactory()])
               .iter_decoded_messages(topics=["/camera/depth/image_raw"])]
    assert [lt for lt, _ in raw] == [round(t * 1e9) for t in src.timestamps_N]
    for (_, msg), frame in zip(raw, src, strict=True):
        assert (msg.encoding, msg.is_bigendian, msg.height, msg.width) == (encoding, 0, *frame.depth_m.shape)
        if encoding == "16UC1":
            mm = np.frombuffer(msg.data, "<u2").reshape(frame.depth_m.shape)
            assert np.array_equal(mm, np.round(frame.depth_m.astype(np.float64) * 1000))
        else:  # float depth marks "no measurement" with NaN
            metres = np.frombuffer(msg.data, "<f4").reshape(frame.depth_m.shape)
            assert np.array_equal(np.isnan(metres), frame.depth_m == 0)
    back = McapSequence(path)
    assert back.depth_topic == "/camera/depth/image_raw"
    info = back.info()
    assert (info["depth_topic"], info["depth_encoding"], info["frames_without_depth"]) == (
        "/camera/depth/image_raw", encoding, 0)
    iterated = list(back)
    for i, (a, b) in enumerate(zip(src, iterated, strict=True)):
        assert b.depth_m.dtype == np.float32 and b.depth_m.shape == a.depth_m.shape
        assert np.array_equal(b.depth_m == 0, a.depth_m == 0)
        if encoding == "16UC1":  # millimetres: rounded to the nearest
            assert np.abs(b.depth_m - a.depth_m).max() <= 0.0005 + 1e-6
        else:
            assert np.array_equal(b.depth_m, a.depth_m)
        assert np.array_equal(back[i].depth_m, b.depth_m)


def test_real_kitchen_depth_round_trips_to_the_millimetre(tmp_path):
    seq_dir = require(KITCHEN / "seq-01")
    frames, mms = [], []
    for i in range(2):
        rgb = cv2.cvtColor(cv2.imread(str(seq_dir / f"frame-{i:06d}.color.jpg")), cv2.COLOR_BGR2RGB)
        mm = cv2.imread(str(seq_dir / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        mm[mm == 65535] = 0  # 7-Scenes marks "no measurement" with 65535
        frames.append(Frame(image=rgb, T_world_cam=np.loadtxt(seq_dir / f"frame-{i:06d}.pose.txt"),
                            timestamp=i / 30, intrinsics=Intrinsics(585, 585, 320, 240, 640, 480), index=i,
                            depth_m=mm.astype(np.float32) / 1000))
        mms.append(mm)
    assert (mms[0] == 0).any() and mms[0].max() > 1000  # real holes and metres of range
    back = McapSequence(write_mcap(MemorySequence(frames), tmp_path / "k.mcap", progress=False))
    for frame, mm in zip(back, mms, strict=True):
        assert np.array_equal(np.round(frame.depth_m.astype(np.float64) * 1000).astype(np.uint16), mm)
    # The same real map published big-endian with padded rows decodes to the same metres.
    h, w = mms[0].shape
    rows = np.zeros((h, 2 * w + 64), np.uint8)
    rows[:, : 2 * w] = mms[0].astype(">u2").view(np.uint8).reshape(h, -1)
    msg = SimpleNamespace(height=h, width=w, step=2 * w + 64, encoding="16UC1", is_bigendian=1, data=rows.tobytes())
    assert np.array_equal(_decode_depth(msg, "k.mcap", "/d"), back[0].depth_m)


@pytest.mark.parametrize("encoding, bigendian, pad", [("16UC1", False, 0), ("16UC1", True, 6),
                                                      ("32FC1", True, 4), ("32FC1", False, 12)])
def test_recorded_depth_byte_order_and_row_padding(tmp_path, encoding, bigendian, pad):
    mm = (np.arange(48).reshape(6, 8) * 137 + 300).astype(np.uint16)  # > 255: both bytes matter
    mm[0, :3] = 0
    values = mm if encoding == "16UC1" else mm.astype(np.float32) / 1000
    depth = [_depth_event(0.05 + 0.1 * k, values, encoding=encoding, bigendian=bigendian, pad=pad)
             for k in range(6)]
    seq = McapSequence(_robot_bag(tmp_path / "r.mcap", extra=depth), max_time_gap_s=0.02)
    assert seq.depth_topic == DEPTH_TOPIC  # found by its usual name
    expected = mm.astype(np.float32) / np.float32(1000)
    for frame in [seq[0], *seq]:
        assert frame.depth_m.dtype == np.float32
        assert np.array_equal(frame.depth_m, expected)


def test_invalid_depth_values_become_zero(tmp_path):
    # Recorded as float metres: NaN, +-inf, negative and zero are "no measurement".
    metres = np.array([[1.5, np.nan, np.inf], [-np.inf, -0.5, 0.0]], dtype=np.float32)
    msg = SimpleNamespace(height=2, width=3, step=12, encoding="32FC1", is_bigendian=0, data=metres.tobytes())
    depth = _decode_depth(msg, "x.mcap", "/d")
    assert depth.tolist() == [[1.5, 0, 0], [0, 0, 0]]
    # Written as millimetres: the same, and what uint16 cannot hold (beyond 65.535 m) is not clipped.
    frame = subset(make_scene("ceiling").training_set(1, seed=0), 1)[0]
    d = np.full(frame.image.shape[:2], 2.0, np.float32)
    d[0, :5] = [np.nan, np.inf, -1.0, 70.0, 65.535]
    back = McapSequence(write_mcap(MemorySequence([dataclasses.replace(frame, depth_m=d)]), tmp_path / "i.mcap",
                                   image_format="png", progress=False))
    got = back[0].depth_m
    assert got[0, :5].tolist() == [0, 0, 0, 0, np.float32(65.535)] and np.all(got[1:] == 2.0)


def test_depth_of_another_size_is_refused(tmp_path):
    depth = [_depth_event(0.05 + 0.1 * k, np.full((3, 4), 1000)) for k in range(6)]
    seq = McapSequence(_robot_bag(tmp_path / "r.mcap", extra=depth), max_time_gap_s=0.02)
    assert len(seq) == 6  # opening does not look at the pixels
    pattern = rf"\[{DEPTH_TOPIC} message at log time 150000000 ns\]: depth is 4x3 but the colour image is 8x6"
    with pytest.raises(FormatError, match=pattern) as exc:
        seq[1]
    assert "registered" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(FormatError, match=pattern.replace("150000000", "50000000")):
        list(seq)


def test_unsupported_depth_encoding_is_named(tmp_path):
    depth = [_depth_event(0.05 + 0.1 * k, np.full((6, 8), 7), encoding="8UC1") for k in range(6)]
    seq = McapSequence(_robot_bag(tmp_path / "r.mcap", extra=depth), max_time_gap_s=0.02)
    with pytest.raises(FormatError, match=rf"\[{DEPTH_TOPIC} message at log time \d+ ns.encoding\]: depth "
                                          r"encoding '8UC1' is not supported \(16UC1 millimetres, 32FC1 metres\)"):
        seq[1]


def test_named_depth_topic_must_exist_and_be_raw_depth(tmp_path):
    compressed = [(0.05 + 0.1 * k, "/camera/depth/image_raw/compressedDepth", "sensor_msgs/CompressedImage",
                   {"header": {}, "format": "16UC1; compressedDepth", "data": b"\0" * 12}) for k in range(6)]
    path = _robot_bag(tmp_path / "r.mcap", extra=compressed)
    with pytest.raises(MissingDataError, match=r"r.mcap: option depth_topic: depth topic /camera/depth is not in "
                                               r"the file; topics: /cam/image_raw \(sensor_msgs/Image\)"):
        McapSequence(path, depth_topic="/camera/depth")
    with pytest.raises(FormatError, match=r"\[/mocap/pose\]: option depth_topic: depth topic /mocap/pose has type "
                                          r"geometry_msgs/PoseStamped, expected sensor_msgs/Image"):
        McapSequence(path, depth_topic="/mocap/pose")
    with pytest.raises(FormatError, match=r"option depth_topic: /camera/depth/image_raw/compressedDepth is a "
                                          r"sensor_msgs/CompressedImage topic; compressed depth .* not supported"):
        McapSequence(path, depth_topic="/camera/depth/image_raw/compressedDepth")
    assert McapSequence(path, max_time_gap_s=0.02).depth_topic is None  # never picked by itself


def test_bag_without_depth_has_none(tmp_path, bag_jpeg):
    # The robot bag's colour images are sensor_msgs/Image, the depth type: they must not be taken for depth.
    for seq in (McapSequence(_robot_bag(tmp_path / "r.mcap"), max_time_gap_s=0.02), McapSequence(bag_jpeg)):
        assert seq.depth_topic is None and seq.info()["depth_topic"] == "none"
        assert "frames_without_depth" not in seq.info()
        assert seq[1].depth_m is None and all(f.depth_m is None for f in seq)


def test_depth_can_be_turned_off_and_several_candidates_must_be_chosen(tmp_path):
    values = np.full((6, 8), 1000)
    depth = [_depth_event(0.05 + 0.1 * k, values, topic=topic) for k in range(6)
             for topic in (DEPTH_TOPIC, "/camera/depth/image_rect_raw")]
    path = _robot_bag(tmp_path / "r.mcap", extra=depth)
    with pytest.raises(MissingDataError, match=rf"several depth topics \({DEPTH_TOPIC}, /camera/depth/image_rect_raw\)"
                                               r"; choose the one registered .* with the depth_topic option"):
        McapSequence(path)
    chosen = McapSequence(path, max_time_gap_s=0.02, depth_topic="/camera/depth/image_rect_raw")
    assert chosen.depth_topic == "/camera/depth/image_rect_raw" and chosen[0].depth_m[0, 0] == 1.0
    off = McapSequence(path, max_time_gap_s=0.02, depth_topic="")
    assert off.depth_topic is None and off[0].depth_m is None


def test_depth_is_paired_by_nearest_stamp_within_the_tolerance(tmp_path):
    # Frames at 0.15, 0.25, 0.35, 0.45 s; each depth map is constant, its value naming the message.
    times = {0.14: 1, 0.18: 2, 0.26: 3, 0.43: 4, 0.46: 5}
    depth = [_depth_event(t, np.full((6, 8), v * 1000)) for t, v in times.items()]
    path = _robot_bag(tmp_path / "r.mcap", extra=depth)
    tight = McapSequence(path, max_time_gap_s=0.02, depth_max_gap_s=0.02)
    assert np.allclose(tight.timestamps_N, FRAME_TIMES)
    # 0.15 -> 0.14 (not 0.18), 0.25 -> 0.26 (logged after the image), 0.35: none within 0.02 s, 0.45 -> 0.46;
    # 0.05 and 0.55: none.
    assert _depth_values(tight) == [None, 1.0, 3.0, None, 5.0, None]
    assert [tight[i].depth_m is None for i in range(6)] == [True, False, False, True, False, True]
    assert tight.info()["frames_without_depth"] == 3
    loose = McapSequence(path, max_time_gap_s=0.02, depth_max_gap_s=0.1)
    # 0.35 -> 0.43 (0.08 s) rather than 0.26 (0.09 s); 0.05 -> 0.14, 0.55 -> 0.46 (0.09 s).
    assert _depth_values(loose) == [1.0, 1.0, 3.0, 4.0, 5.0, 5.0]


def test_one_depth_message_serves_several_frames(tmp_path):
    depth = [_depth_event(t, np.full((6, 8), v * 1000)) for t, v in ((0.14, 1), (0.30, 2))]
    seq = McapSequence(_robot_bag(tmp_path / "r.mcap", extra=depth), max_time_gap_s=0.02, depth_max_gap_s=0.1)
    frames = list(seq)
    assert _depth_values(frames) == [1.0, 1.0, 2.0, 2.0, None, None] == [_depth_values([seq[i]])[0]
                                                                         for i in range(6)]
    assert not np.shares_memory(frames[2].depth_m, frames[3].depth_m)
    assert not np.shares_memory(frames[0].depth_m, frames[1].depth_m)


def test_opening_does_not_decode_depth(tmp_path, monkeypatch):
    calls = []
    real = mcap_bag._decode_depth
    monkeypatch.setattr(mcap_bag, "_decode_depth", lambda *a: calls.append(a[2]) or real(*a))
    depth = [_depth_event(0.05 + 0.1 * k, np.full((6, 8), 1000)) for k in range(6)]
    seq = McapSequence(_robot_bag(tmp_path / "r.mcap", extra=depth), max_time_gap_s=0.02)
    assert len(seq.poses_N44) == len(seq.timestamps_N) == 6 and seq.info()["frames_without_depth"] == 0
    assert calls == []
    assert seq[3].depth_m[0, 0] == 1.0
    assert calls == [f"{DEPTH_TOPIC} message at log time 350000000 ns"]


def test_depth_options_are_checked(tmp_path, synthetic):
    path = _robot_bag(tmp_path / "r.mcap")
    with pytest.raises(OptionError, match=r"r.mcap: option depth_max_gap_s: expected a number >= 0, got -0.1"):
        McapSequence(path, depth_max_gap_s=-0.1)
    with pytest.raises(OptionError, match=r"option depth_topic: expected a topic name.*got 3"):
        McapSequence(path, depth_topic=3)
    with pytest.raises(OptionError, match=r"depth_encoding must be '16UC1' or '32FC1', got '16UC2'"):
        write_mcap(_with_depth(synthetic), tmp_path / "e.mcap", depth_encoding="16UC2", progress=False)
    bad = _with_depth(synthetic)
    bad.frames[1].depth_m = bad.frames[1].depth_m[:, :5]
    with pytest.raises(FormatError, match=r"frame 1 \[depth_m\]: depth_m must be a float \(128, 128\) array"):
        write_mcap(bad, tmp_path / "bad.mcap", progress=False)
    assert not (tmp_path / "bad.mcap").exists() and not (tmp_path / "e.mcap").exists()
