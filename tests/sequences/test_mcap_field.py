"""What robots actually record: no ground truth, part of it, odometry stalls, a bag cut short by power loss, a
damaged chunk, messages logged out of order. Each recording is written here by hand, as a robot's recorder writes
it (mcap_ros2's Writer, our ros2msg schemas); ``write_mcap`` only where what we write is itself under test."""

import random
import warnings
import zlib

import cv2
import numpy as np
import pytest
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, MessageIndex
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from scipy.spatial.transform import Rotation

from sequences.base import Frame, Intrinsics
from sequences.errors import FormatError, MissingDataError
from sequences.geometry import invert_T, make_T
from sequences.mcap_bag import (
    MAGIC,
    CorruptChunkWarning,
    DamagedBagWarning,
    McapSequence,
    TruncatedBagWarning,
    full_name,
    ros2msg_schema,
    write_mcap,
)
from tests.sequences._helpers import MemorySequence

IMAGE_TOPIC = "/camera/image/compressed"
W, H = 48, 36
RATE = 30.0  # images per second
T0 = 1.0  # first image stamp, s


def T_odom(t):
    """The odometry pose at time t: x = 0.5 t, y = 0.1 t, yaw = 0.3 t (linear: interpolation is exact)."""
    return make_T(Rotation.from_euler("z", 0.3 * t).as_matrix(), [0.5 * t, 0.1 * t, 0.0])


def T_world(t):
    """The ground-truth camera pose at time t (another linear motion, far from the odometry frame)."""
    return make_T(Rotation.from_euler("y", 0.2 * t).as_matrix(), [3.0 + t, -1.0, 0.25 * t])


def image(k):
    rng = np.random.default_rng(k)
    img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    img[0, 0] = (k % 256, 255 - k % 256, 7)
    return img


def frame_time(k):
    return T0 + k / RATE


def _stamp(t):
    ns = round(t * 1e9)
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}, ns


def _pose(T):
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"position": dict(zip("xyz", map(float, T[:3, 3]), strict=True)),
            "orientation": {"x": x, "y": y, "z": z, "w": w}}


def robot_events(n, *, ground_truth=lambda k: False, odometry=lambda k: True, gt_rate=None):
    """(stamp s, topic, type, message) of ``n`` frames at 30 Hz, each frame's odometry and ground truth (when the
    predicates say so) at its own stamp and BEFORE its image in file order, then its CameraInfo and PNG image.
    ``gt_rate``: ground truth on its own clock instead (every 1/gt_rate s where ``ground_truth(k)`` of the
    nearest frame holds)."""
    events = []
    for k in range(n):
        t = frame_time(k)
        if odometry(k):
            events.append((t, "/odom", "nav_msgs/Odometry", {
                "header": {"stamp": _stamp(t)[0], "frame_id": "odom"}, "child_frame_id": "base_link",
                "pose": {"pose": _pose(T_odom(t))}}))
        if gt_rate is None and ground_truth(k):
            events.append((t, "/mocap/pose", "geometry_msgs/PoseStamped", {
                "header": {"stamp": _stamp(t)[0], "frame_id": "world"}, "pose": _pose(T_world(t))}))
        events.append((t, "/camera/camera_info", "sensor_msgs/CameraInfo", {
            "header": {"stamp": _stamp(t)[0], "frame_id": "camera"}, "height": H, "width": W,
            "distortion_model": "plumb_bob", "d": [0.0] * 5, "k": [40.0, 0, 24, 0, 40.0, 18, 0, 0, 1]}))
        _, png = cv2.imencode(".png", cv2.cvtColor(image(k), cv2.COLOR_RGB2BGR))
        events.append((t, IMAGE_TOPIC, "sensor_msgs/CompressedImage", {
            "header": {"stamp": _stamp(t)[0], "frame_id": "camera"}, "format": "png", "data": png.tobytes()}))
    if gt_rate is not None:
        for j in range(int((n - 1) / RATE * gt_rate) + 1):
            t = T0 + j / gt_rate
            if ground_truth(round((t - T0) * RATE)):
                events.append((t, "/mocap/pose", "geometry_msgs/PoseStamped", {
                    "header": {"stamp": _stamp(t)[0], "frame_id": "world"}, "pose": _pose(T_world(t))}))
        events.sort(key=lambda e: e[0])  # stable: a frame's own messages keep their order
    return events


def write_bag(path, events, *, log_times=None, chunk_size=1024 * 1024, compression=CompressionType.ZSTD):
    """``events`` in the order given, logged at their stamps (or at ``log_times``), as a recorder writes them."""
    with open(path, "wb") as f:
        w = Ros2Writer(f, chunk_size=chunk_size, compression=compression)
        schemas = {}
        for k, (t, topic, type_, msg) in enumerate(events):
            if type_ not in schemas:
                schemas[type_] = w.register_msgdef(full_name(type_), ros2msg_schema(type_))
            w.write_message(topic, schemas[type_], msg,
                            log_time=_stamp(t)[1] if log_times is None else log_times[k])
        w.finish()
    return path


def plain_flags(frame) -> dict:
    """A frame's flags without the odometry pose every frame with odometry carries."""
    return {k: v for k, v in frame.flags.items() if k != "T_odom_cam"}


def _frames_equal(a, b):
    assert a.timestamp == b.timestamp and np.array_equal(a.image, b.image)
    assert (a.T_world_cam is None) == (b.T_world_cam is None) and (a.T_prev_cur is None) == (b.T_prev_cur is None)
    if a.T_world_cam is not None:
        assert np.array_equal(a.T_world_cam, b.T_world_cam)
    if a.T_prev_cur is not None:
        assert np.array_equal(a.T_prev_cur, b.T_prev_cur)
    odom_a, odom_b = a.flags.get("T_odom_cam"), b.flags.get("T_odom_cam")
    assert (odom_a is None) == (odom_b is None) and (odom_a is None or np.array_equal(odom_a, odom_b))
    assert {k: v for k, v in a.flags.items() if k != "T_odom_cam"} == {k: v for k, v in b.flags.items()
                                                                         if k != "T_odom_cam"}


# ---- ground truth: none, or part of the run ------------------------------------------------------------
def test_bag_without_ground_truth_opens_with_every_image_and_true_odometry(tmp_path):
    seq = McapSequence(write_bag(tmp_path / "robot.mcap", robot_events(20)))
    assert len(seq) == 20 and seq.ground_truth_topic is None
    assert np.isnan(seq.poses_N44).all() and not seq.has_ground_truth_N.any()
    info = seq.info()
    assert info["ground_truth_topic"] is None and info["ground_truth"] == "none"
    assert info["frames_without_ground_truth"] == 20
    assert info["odometry"].startswith("topic /odom") and info["odometry_gaps"] == [] and seq.odometry_gaps == []
    frames = list(seq)
    assert [f.index for f in frames] == list(range(20)) and frames[0].T_prev_cur is None
    for k, f in enumerate(frames):
        assert f.T_world_cam is None and np.array_equal(f.image, image(k))
        assert f.timestamp == pytest.approx(frame_time(k), abs=1e-9)
        if k:
            expected = invert_T(T_odom(frame_time(k - 1))) @ T_odom(frame_time(k))
            assert np.allclose(f.T_prev_cur, expected, atol=1e-12) and set(f.flags) == {"T_odom_cam"}
        # The bag's own odometry pose rides along (a localizer's map -> odom is taken against it).
        assert np.allclose(f.flags["T_odom_cam"], T_odom(frame_time(k)), atol=1e-12)
        _frames_equal(f, seq[k])


def test_partial_ground_truth_keeps_every_frame(tmp_path):
    # Motion capture sees the robot only over frames 10..29 (its own 100 Hz clock); images run over 0..39.
    events = robot_events(40, ground_truth=lambda k: 10 <= k <= 29, gt_rate=100.0)
    seq = McapSequence(write_bag(tmp_path / "partial.mcap", events), max_time_gap_s=0.02)
    gt_times = np.array([e[0] for e in events if e[1] == "/mocap/pose"])
    # Expected independently: a frame has ground truth where a message lies within 0.02 s of it.
    expected = [bool(np.min(np.abs(gt_times - frame_time(k))) <= 0.02 + 1e-9) for k in range(40)]
    assert len(seq) == 40 and seq.has_ground_truth_N.tolist() == expected
    k_gt = sum(expected)
    assert 20 <= k_gt < 40
    assert seq.info()["ground_truth"] == f"{k_gt} of 40 frames"
    assert seq.info()["frames_without_ground_truth"] == 40 - k_gt
    for k in range(40):
        T = seq.poses_N44[k]
        if expected[k]:  # interpolated inside the span; beyond its ends, the end message within 0.02 s
            t = np.clip(frame_time(k), gt_times.min(), gt_times.max())
            assert np.allclose(T, T_world(t), atol=1e-9)
            assert seq[k].T_world_cam is not None
        else:
            assert np.isnan(T).all() and seq[k].T_world_cam is None
    # Odometry is on every frame, whatever the ground truth.
    assert all(seq[k].T_prev_cur is not None for k in range(1, 40)) and seq.odometry_gaps == []


def test_bag_with_neither_odometry_nor_ground_truth_has_no_odometry(tmp_path):
    seq = McapSequence(write_bag(tmp_path / "camera_only.mcap", robot_events(6, odometry=lambda k: False)))
    assert len(seq) == 6 and all(f.T_prev_cur is None and f.T_world_cam is None for f in seq)
    info = seq.info()
    assert info["odometry_topic"] is None and info["odometry"].startswith("none: the bag has no nav_msgs/Odometry")
    assert info["ground_truth"] == "none" and info["odometry_gaps"] == [] and seq.odometry_gaps == []


def test_odometry_derived_from_partial_ground_truth_spans_its_holes(tmp_path):
    # No odometry topic; ground truth on frames 0..4 and 8..11 only (at the image stamps).
    has = [k <= 4 or k >= 8 for k in range(12)]
    events = robot_events(12, ground_truth=lambda k: has[k], odometry=lambda k: False)
    bag = write_bag(tmp_path / "gt_only.mcap", events)
    seq = McapSequence(bag, odometry_noise=None, max_time_gap_s=0.01)
    assert seq.has_ground_truth_N.tolist() == has and seq.info()["odometry"].startswith("derived from ground truth")
    frames = list(seq)
    for k in (1, 2, 3, 4, 9, 10, 11):
        expected = invert_T(T_world(frame_time(k - 1))) @ T_world(frame_time(k))
        assert np.allclose(frames[k].T_prev_cur, expected, atol=1e-9) and "odometry_from" not in frames[k].flags
    # Frames 5..7 have no ground truth, so no odometry; frame 8 gets the motion since frame 4.
    assert all(frames[k].T_prev_cur is None and plain_flags(frames[k]) == {"odometry_gap": True} for k in (5, 6, 7))
    assert plain_flags(frames[8]) == {"odometry_from": 4}
    assert np.allclose(frames[8].T_prev_cur, invert_T(T_world(frame_time(4))) @ T_world(frame_time(8)), atol=1e-9)
    assert seq.odometry_gaps == [(5, 7)]


def test_explicit_ground_truth_topic_must_exist(tmp_path):
    bag = write_bag(tmp_path / "robot.mcap", robot_events(3))
    with pytest.raises(MissingDataError, match=r"option ground_truth_topic: ground truth topic /gt is not in the "
                                               r"file; topics: /camera/camera_info \(sensor_msgs/CameraInfo\)"):
        McapSequence(bag, ground_truth_topic="/gt")


def test_rviz_goals_are_not_taken_for_ground_truth(tmp_path):
    events = robot_events(4) + [(T0, "/goal_pose", "geometry_msgs/PoseStamped", {
        "header": {"stamp": _stamp(T0)[0], "frame_id": "map"}, "pose": _pose(np.eye(4))})]
    seq = McapSequence(write_bag(tmp_path / "goal.mcap", sorted(events, key=lambda e: e[0])))
    assert seq.ground_truth_topic is None and not seq.has_ground_truth_N.any()


# ---- writing what has no ground truth ----------------------------------------------------------------------
def _memory_frames(n, with_gt):
    intr = Intrinsics(40.0, 40.0, 24.0, 18.0, W, H)
    frames = []
    for k in range(n):
        t = frame_time(k)
        inc = None if k == 0 else invert_T(T_odom(frame_time(k - 1))) @ T_odom(t)
        frames.append(Frame(image=image(k), T_world_cam=T_world(t) if with_gt(k) else None, timestamp=t,
                            intrinsics=intr, index=k, T_prev_cur=inc))
    return frames


def test_written_bag_has_ground_truth_only_where_frames_have_it(tmp_path):
    class Partial(MemorySequence):  # a sequence whose frames lack ground truth reports NaN rows
        @property
        def poses_N44(self):
            return np.stack([np.full((4, 4), np.nan) if f.T_world_cam is None else f.T_world_cam
                             for f in self.frames])

    for name, with_gt, count in (("part", lambda k: k % 3 == 0, 3), ("none", lambda k: False, 0)):
        path = write_mcap(Partial(_memory_frames(8, with_gt)), tmp_path / f"{name}.mcap", image_format="png",
                          progress=False)
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        topics = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
        schemas = {s.name for s in summary.schemas.values()}
        if count:
            assert topics["/ground_truth/pose"] == count and "geometry_msgs/msg/PoseStamped" in schemas
        else:  # no ground truth at all: no topic and no schema
            assert "/ground_truth/pose" not in topics and "geometry_msgs/msg/PoseStamped" not in schemas
        back = McapSequence(path)
        assert back.has_ground_truth_N.tolist() == [bool(with_gt(k)) for k in range(8)]
        for a, b in zip(_memory_frames(8, with_gt), back, strict=True):
            assert np.array_equal(a.image, b.image) and (a.T_world_cam is None) == (b.T_world_cam is None)
            assert a.T_world_cam is None or np.allclose(a.T_world_cam, b.T_world_cam, atol=1e-12)
            assert (a.T_prev_cur is None) == (b.T_prev_cur is None)
            assert a.T_prev_cur is None or np.allclose(a.T_prev_cur, b.T_prev_cur, atol=1e-9)


# ---- odometry stalls -------------------------------------------------------------------------------------
STALL = range(40, 90)  # 50 frames at 30 Hz: the odometry is silent for 1.7 s (from frame 39's message to frame 90's)


def test_odometry_stall_is_reported_and_no_motion_is_lost(tmp_path):
    bag = write_bag(tmp_path / "stall.mcap", robot_events(120, odometry=lambda k: k not in STALL))
    seq = McapSequence(bag)  # max_time_gap_s 0.1 s: a 1.7 s hole cannot be bridged
    first, last = STALL[0], STALL[-1]
    assert seq.odometry_gaps == [(first, last)]
    (gap,) = seq.info()["odometry_gaps"]
    assert gap["frames"] == [first, last]
    assert gap["seconds"] == pytest.approx([frame_time(first), frame_time(last)], abs=1e-3)
    assert gap["duration_s"] == pytest.approx(50 / RATE, abs=1e-3)  # last frame with odometry to last without
    frames = list(seq)
    for k in STALL:
        assert frames[k].T_prev_cur is None and plain_flags(frames[k]) == {"odometry_gap": True}
    resumed = frames[last + 1]
    assert plain_flags(resumed) == {"odometry_from": first - 1}
    true_motion = invert_T(T_odom(frame_time(first - 1))) @ T_odom(frame_time(last + 1))
    assert np.allclose(resumed.T_prev_cur, true_motion, atol=1e-12)
    assert np.linalg.norm(true_motion[:3, 3]) > 0.8  # 1.7 s of motion, not one frame's
    for k in (first - 1, last + 2):
        assert plain_flags(frames[k]) == {} and np.allclose(
            frames[k].T_prev_cur, invert_T(T_odom(frame_time(k - 1))) @ T_odom(frame_time(k)), atol=1e-12)
    for k in (first, last + 1, 100):
        _frames_equal(frames[k], seq[k])

    # Written back (our metadata lists the gap and where the resumption starts), it reads the same.
    back = McapSequence(write_mcap(seq, tmp_path / "again.mcap", image_format="png", progress=False))
    assert back.odometry_gaps == seq.odometry_gaps and back.info()["odometry_gaps"] == seq.info()["odometry_gaps"]
    assert back.ground_truth_topic is None and "/ground_truth/pose" not in back.info()["topics"]
    again = list(back)
    assert plain_flags(again[last + 1]) == {"odometry_from": first - 1}
    assert np.allclose(again[last + 1].T_prev_cur, true_motion, atol=1e-9)
    assert all(again[k].T_prev_cur is None and plain_flags(again[k]) == {"odometry_gap": True} for k in STALL)


# ---- messages logged out of order ---------------------------------------------------------------------------
def test_messages_logged_out_of_order_read_as_the_ordered_bag(tmp_path):
    events = robot_events(30, ground_truth=lambda k: k < 12 or k > 20, gt_rate=45.0)
    ordered = McapSequence(write_bag(tmp_path / "ordered.mcap", events), max_time_gap_s=0.05)
    shuffled_events = events[:]
    random.Random(3).shuffle(shuffled_events)
    # Logged in the shuffled order, at log times that say nothing about the stamps.
    log_times = sorted(random.Random(4).sample(range(10**9, 2 * 10**9), len(events)))
    shuffled = McapSequence(write_bag(tmp_path / "shuffled.mcap", shuffled_events, log_times=log_times),
                            max_time_gap_s=0.05)
    with open(tmp_path / "shuffled.mcap", "rb") as f:  # really out of order: log-time order is not stamp order
        logged = [d.header.stamp.nanosec for *_, d in make_reader(f, decoder_factories=[DecoderFactory()])
                  .iter_decoded_messages(topics=["/odom", "/mocap/pose", IMAGE_TOPIC])]
    assert len(logged) == len(events) - 30 and logged != sorted(logged)
    assert np.array_equal(ordered.timestamps_N, shuffled.timestamps_N)
    assert np.array_equal(ordered.poses_N44, shuffled.poses_N44, equal_nan=True)
    assert ordered.has_ground_truth_N.tolist() == shuffled.has_ground_truth_N.tolist()
    assert ordered.has_ground_truth_N.any() and not ordered.has_ground_truth_N.all()
    for a, b, c in zip(ordered, shuffled, [shuffled[i] for i in range(len(shuffled))], strict=True):
        _frames_equal(a, b)
        _frames_equal(b, c)


# ---- a bag cut short ------------------------------------------------------------------------------------------
def _record_layout(path):
    """Per record of a sound file (mcap's own stream reader): (start, end, the image messages it holds)."""
    out, topics = [], {}
    with open(path, "rb") as f:
        start = 8
        for record in StreamReader(f, emit_chunks=True).records:
            end = f.tell()
            inner = breakup_chunk(record) if isinstance(record, Chunk) else [record]
            for r in inner:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
            images = sum(isinstance(r, Message) and topics[r.channel_id] == IMAGE_TOPIC for r in inner)
            out.append((start, end, images))
            start = end
    return out


@pytest.mark.parametrize("chunk_size", [16000, 1])  # a few frames per chunk; every message its own chunk
def test_bag_cut_short_is_read_up_to_its_last_complete_message(tmp_path, chunk_size):
    events = robot_events(60, ground_truth=lambda k: True)
    whole = write_bag(tmp_path / "whole.mcap", events, chunk_size=chunk_size)
    data = whole.read_bytes()
    cut_at = int(len(data) * 0.9)
    cut = tmp_path / "run.mcap"
    cut.write_bytes(data[:cut_at])
    # Expected from mcap's reader over the sound file: what lies wholly before the cut.
    layout = _record_layout(whole)
    readable_end = max(end for _, end, _ in layout if end <= cut_at)
    n_expected = sum(images for _, end, images in layout if end <= cut_at)
    assert 0 < n_expected < 60
    with pytest.warns(DamagedBagWarning) as caught:
        seq = McapSequence(cut)
    assert [(w.category, str(w.message)) for w in caught] == [(TruncatedBagWarning, (
        f"{cut}: truncated at byte {readable_end} of {cut_at} (no summary or footer): read {n_expected} frames up "
        "to the last complete message"))]
    assert len(seq) == n_expected
    assert seq.info()["damage"]["truncated_at_byte"] == readable_end
    sound = McapSequence(whole)
    assert np.array_equal(seq.poses_N44, sound.poses_N44[:n_expected])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # reading frames again warns no more
        recovered = list(seq)
        assert len(recovered) == n_expected
        for i, f in enumerate(recovered):
            _frames_equal(f, sound[i])
            _frames_equal(f, seq[i])


def test_bag_cut_before_any_message_says_so(tmp_path):
    whole = write_bag(tmp_path / "whole.mcap", robot_events(10))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[:200])
    with pytest.raises(FormatError, match=r"cut.mcap: truncated at byte \d+ of 200 .*before any complete message"):
        McapSequence(cut)


# ---- a damaged chunk --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD])
def test_chunk_failing_its_crc_is_skipped(tmp_path, compression):
    whole = write_bag(tmp_path / "whole.mcap", robot_events(40, ground_truth=lambda k: True), chunk_size=4000,
                      compression=compression)
    with open(whole, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 4
    bad = chunks[len(chunks) // 2]
    data = bytearray(whole.read_bytes())
    data[bad.chunk_start_offset + bad.chunk_length - bad.compressed_size // 2] ^= 0xFF  # inside its data
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    # What the chunk held, from mcap's reader over the sound file.
    with open(whole, "rb") as f:
        channels = {c.id: c.topic for c in make_reader(f).get_summary().channels.values()}
        f.seek(bad.chunk_start_offset + 9)
        held = [r for r in breakup_chunk(Chunk.read(ReadDataStream(f))) if isinstance(r, Message)]
    lost_images = [m for m in held if channels[m.channel_id] == IMAGE_TOPIC]
    assert lost_images
    with pytest.warns(DamagedBagWarning) as caught:
        seq = McapSequence(damaged)
    assert len(caught) == 1 and caught[0].category is CorruptChunkWarning
    text = str(caught[0].message)
    assert text.startswith(f"{damaged}: chunk at byte {bad.chunk_start_offset} is damaged (")
    assert text.endswith(f"): skipped its {len(held)} messages ({len(lost_images)} on {IMAGE_TOPIC}); the rest of "
                         "the bag is read")
    if compression == CompressionType.NONE:
        assert "CRC" in text
    assert seq.info()["damage"]["chunks_skipped"][0]["at_byte"] == bad.chunk_start_offset
    sound = McapSequence(whole)
    lost_stamps = {m.log_time for m in lost_images}
    kept = [i for i in range(len(sound)) if round(sound.timestamps_N[i] * 1e9) not in lost_stamps]
    assert len(seq) == len(kept) == 40 - len(lost_images)
    assert np.array_equal(seq.timestamps_N, sound.timestamps_N[kept])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for f, i in zip(seq, kept, strict=True):
            assert np.array_equal(f.image, sound[i].image)
            assert np.array_equal(seq[f.index].image, f.image)


# ---- other writers' layouts ------------------------------------------------------------------------------------
def test_schemas_and_channels_repeated_in_every_chunk_without_a_summary(tmp_path):
    """Some recorders repeat the schema and channel records in every chunk and write no summary (a valid file:
    the footer says so). Built here record by record from a sound bag's messages."""
    sound = write_bag(tmp_path / "sound.mcap", robot_events(12, ground_truth=lambda k: k % 2 == 0))
    with open(sound, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [m for _, _, m in reader.iter_messages(log_time_order=False)]
    out = RecordBuilder()
    Header(profile="ros2", library="a recorder").write(out)
    for start in range(0, len(messages), 10):
        chunk = RecordBuilder()
        for record in [*summary.schemas.values(), *summary.channels.values()]:
            record.write(chunk)
        indexes = {}
        for m in messages[start:start + 10]:
            indexes.setdefault(m.channel_id, []).append((m.log_time, chunk.count))
            m.write(chunk)
        data = chunk.end()
        times = [m.log_time for m in messages[start:start + 10]]
        Chunk(compression="", data=data, message_start_time=min(times), message_end_time=max(times),
              uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data)).write(out)
        for channel_id, records in indexes.items():
            MessageIndex(channel_id=channel_id, records=records).write(out)
    DataEnd(data_section_crc=0).write(out)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(out)
    rebuilt = tmp_path / "rebuilt.mcap"
    rebuilt.write_bytes(MAGIC + out.end() + MAGIC)
    with open(rebuilt, "rb") as f:  # what mcap itself makes of it: every message, no summary
        assert make_reader(f).get_summary() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing is damaged
        seq = McapSequence(rebuilt)
        assert "damage" not in seq.info()
        assert seq.info()["topics"] == McapSequence(sound).info()["topics"]
        for a, b in zip(McapSequence(sound), seq, strict=True):
            _frames_equal(a, b)
        _frames_equal(seq[7], McapSequence(sound)[7])


# ---- poses given from outside: /initialpose ----------------------------------------------------------------
def _initial_pose_event(t, T, cov, frame_id="map", topic="/initialpose"):
    return (t, topic, "geometry_msgs/PoseWithCovarianceStamped", {
        "header": {"stamp": _stamp(t)[0], "frame_id": frame_id},
        "pose": {"pose": _pose(T), "covariance": list(np.asarray(cov, float).ravel())}})


def test_initial_poses_are_read_at_their_stamps_and_moved_to_the_camera(tmp_path):
    """An operator's "2D Pose Estimate" of the base (x, y, yaw) before the run and another one during it; the
    camera sits 1 m ahead of the base, so the base's yaw spread moves the camera sideways (its y)."""
    yaw_var = 0.02
    cov = np.zeros((6, 6))
    cov[0, 0], cov[1, 1], cov[5, 5] = 0.25, 0.25, yaw_var
    T_base = make_T(np.eye(3), [2.0, 1.0, 0.0])
    T_base_cam = make_T(np.eye(3), [1.0, 0.0, 0.0])
    events = robot_events(6) + [_initial_pose_event(T0 - 0.5, T_base, cov),
                                _initial_pose_event(frame_time(3) + 0.001, T_base @ T_base_cam, cov),
                                _initial_pose_event(frame_time(1), np.eye(4), np.eye(6), topic="/amcl_pose")]
    seq = McapSequence(write_bag(tmp_path / "op.mcap", sorted(events, key=lambda e: e[0])), T_base_cam=T_base_cam)
    assert seq.initial_pose_topic == "/initialpose"  # /amcl_pose, a localizer's own estimate, is not one
    first, second = seq.initial_poses
    assert first.timestamp == pytest.approx(T0 - 0.5) and second.timestamp == pytest.approx(frame_time(3) + 0.001)
    assert np.allclose(first.T_world_cam, T_base @ T_base_cam)
    c = first.covariance_66
    assert c[1, 1] == pytest.approx(0.25 + yaw_var) and c[1, 5] == pytest.approx(yaw_var)  # phi_z x (1, 0, 0)
    assert c[0, 0] == pytest.approx(0.25) and c[2, 2] == 0.0 and c[5, 5] == pytest.approx(yaw_var)
    assert [p["seconds"] for p in seq.info()["initial_poses"]] == [round(T0 - 0.5, 3), round(frame_time(3) + 0.001, 3)]
    assert McapSequence(tmp_path / "op.mcap", initial_pose_topic="").initial_poses == ()
    from sequences.views import WithoutGroundTruth

    assert WithoutGroundTruth(seq).initial_poses == seq.initial_poses  # an operator's input is not ground truth


@pytest.mark.parametrize("frame_id, cov, field", [
    ("odom", np.eye(6) * 0.1, r"/initialpose\[0\]\.header\.frame_id"),
    ("map", -np.eye(6), r"/initialpose\[0\]\.pose\.covariance")])
def test_a_bad_initial_pose_names_its_field(tmp_path, frame_id, cov, field):
    events = robot_events(3) + [_initial_pose_event(T0, np.eye(4), cov, frame_id=frame_id)]
    bag = write_bag(tmp_path / "bad.mcap", sorted(events, key=lambda e: e[0]))
    with pytest.raises(FormatError, match=field):
        McapSequence(bag)


def test_written_initial_poses_read_back_by_rosbags_and_by_us(tmp_path):
    from rosbags.highlevel import AnyReader

    from sequences.base import InitialPose

    given = (InitialPose(frame_time(0), T_world(frame_time(0)), np.diag([0.01, 0.01, 0.0, 0.0, 0.0, 0.004])),
             InitialPose(frame_time(4), T_world(frame_time(4)), np.diag([0.04] * 3 + [0.01] * 3)))
    path = write_mcap(MemorySequence(_memory_frames(6, lambda k: True)), tmp_path / "w.mcap", progress=False,
                      initial_poses=given)
    with AnyReader([path]) as reader:
        got = [(c.msgtype, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()
               if c.topic == "/initialpose"]
    assert [g[0] for g in got] == ["geometry_msgs/msg/PoseWithCovarianceStamped"] * 2
    for (_, log_time, msg), p in zip(got, given, strict=True):
        assert msg.header.frame_id == "map" and log_time == _stamp(p.timestamp)[1]
        o, q = msg.pose.pose.orientation, msg.pose.pose.position
        T = make_T(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(), [q.x, q.y, q.z])
        assert np.allclose(T, p.T_world_cam) and np.allclose(np.reshape(msg.pose.covariance, (6, 6)), p.covariance_66)
    back = McapSequence(path).initial_poses
    assert [b.timestamp for b in back] == pytest.approx([p.timestamp for p in given])
    assert all(np.allclose(b.T_world_cam, p.T_world_cam) for b, p in zip(back, given, strict=True))
