"""The estimate bag: read back with rosbags (an independent ROS 2 bag reader), not with the code that wrote it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2Writer
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from reloc_io import OutputExistsError
from sequences._common import OptionError
from sequences.errors import FormatError, MissingDataError
from sequences.geometry import make_T
from sequences.mcap_bag import McapSequence, full_name, ros2msg_schema, write_mcap
from sequences.ros2_estimate import META_NAME, TYPES, EstimateBagWriter, EstimateTopics
from sequences.synthetic import make_scene
from tests.sequences._helpers import subset

N_FRAMES, FIRST_ESTIMATE = 20, 3
NO_ODOMETRY = (3, 10, 11)  # the first estimate (no correction yet: no /tf) and two later frames (kept)
T0 = 1_700_000_000 * 10**9 + 123  # stamps near today's epoch, not a round second
TOPIC_TYPES = {"/amcl_pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
               "/particlecloud": "geometry_msgs/msg/PoseArray", "/tf": "tf2_msgs/msg/TFMessage",
               "/localization/path": "nav_msgs/msg/Path"}


def random_T(rng) -> np.ndarray:
    return make_T(Rotation.from_rotvec(rng.normal(0, 1, 3)).as_matrix(), rng.normal(0, 3, 3))


def make_frames(n: int = N_FRAMES, seed: int = 0) -> list[dict]:
    """What a localizer hands the writer per frame: no estimate at first, odometry with gaps, varied clouds."""
    rng = np.random.default_rng(seed)
    frames = []
    T_odom = random_T(rng)
    for i in range(n):
        T_odom = T_odom @ make_T(Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix(), rng.normal(0, 0.1, 3))
        A = rng.normal(0, 0.1, (6, 6))
        n_particles = (800, 120, 500, 0)[i % 4]
        frames.append({
            "stamp_ns": T0 + i * 33_333_333,
            "T_map_base": random_T(rng) if i >= FIRST_ESTIMATE else None,
            "cov_6x6": A @ A.T + 1e-4 * np.eye(6),
            "particles": np.stack([random_T(rng) for _ in range(n_particles)]) if n_particles else np.zeros((0, 4, 4)),
            "weights_N": rng.random(n_particles),
            "T_odom_base": None if i in NO_ODOMETRY else T_odom.copy(),
        })
    return frames


def write_frames(path: Path, frames: list[dict], **kwargs) -> Path:
    with EstimateBagWriter(path, **kwargs) as w:
        for f in frames:
            w.write(**f)
    return path


def read_bag(path: Path) -> dict:
    """{topic: [(log time, message)]} and {topic: type} as rosbags reads them, from the definitions in the file."""
    by_topic, types = {}, {}
    with AnyReader([Path(path)]) as reader:
        for c in reader.connections:
            types[c.topic] = c.msgtype
        for c, t, raw in reader.messages():
            by_topic.setdefault(c.topic, []).append((t, reader.deserialize(raw, c.msgtype)))
    return {"messages": by_topic, "types": types}


def stamp_ns(header) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def T_of(position, orientation) -> np.ndarray:
    o, p = orientation, position
    return make_T(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(), [p.x, p.y, p.z])


@pytest.fixture(scope="module")
def frames():
    return make_frames()


@pytest.fixture(scope="module")
def bag(tmp_path_factory, frames):
    path = write_frames(tmp_path_factory.mktemp("estimate") / "estimate.mcap", frames)
    return path, read_bag(path)


# ---- what ROS 2 tools see ---------------------------------------------------------------------------
def test_topics_types_and_counts(bag):
    _, got = bag
    assert got["types"] == TOPIC_TYPES
    counts = {t: len(m) for t, m in got["messages"].items()}
    n_estimates = N_FRAMES - FIRST_ESTIMATE
    assert counts == {"/amcl_pose": n_estimates, "/particlecloud": N_FRAMES,
                      "/tf": n_estimates - 1,  # the first estimate has no odometry, so no correction yet
                      "/localization/path": n_estimates}


def test_stamps_are_the_inputs_and_the_log_times(bag, frames):
    _, got = bag
    stamps = [f["stamp_ns"] for f in frames]
    estimated = stamps[FIRST_ESTIMATE:]
    expected = {"/particlecloud": stamps, "/amcl_pose": estimated, "/localization/path": estimated,
                "/tf": estimated[1:]}
    for topic, want in expected.items():
        msgs = got["messages"][topic]
        assert [t for t, _ in msgs] == want, topic
        headers = [m.transforms[0].header if topic == "/tf" else m.header for _, m in msgs]
        assert [stamp_ns(h) for h in headers] == want, topic
        assert {h.frame_id for h in headers} == {"map"}
    with open(bag[0], "rb") as f:
        assert all(m.publish_time == m.log_time for _, _, m in make_reader(f).iter_messages())


def test_pose_and_covariance_round_trip(bag, frames):
    _, got = bag
    for (_, msg), f in zip(got["messages"]["/amcl_pose"], frames[FIRST_ESTIMATE:], strict=True):
        np.testing.assert_allclose(T_of(msg.pose.pose.position, msg.pose.pose.orientation), f["T_map_base"],
                                   atol=1e-12)
        np.testing.assert_array_equal(np.asarray(msg.pose.covariance).reshape(6, 6), f["cov_6x6"])  # row-major


def test_tf_map_odom_composed_with_odometry_is_the_estimate(bag, frames):
    _, got = bag
    tfs = dict(got["messages"]["/tf"])
    last = None
    for f in frames[FIRST_ESTIMATE:]:
        if f["stamp_ns"] not in tfs:
            assert last is None and f["T_odom_base"] is None  # no correction known yet
            continue
        (tf,) = tfs[f["stamp_ns"]].transforms
        assert (tf.header.frame_id, tf.child_frame_id) == ("map", "odom")
        T_map_odom = T_of(tf.transform.translation, tf.transform.rotation)
        if f["T_odom_base"] is not None:
            np.testing.assert_allclose(T_map_odom @ f["T_odom_base"], f["T_map_base"], atol=1e-9)
        else:  # no odometry this frame: the last correction, republished at this frame's stamp
            np.testing.assert_allclose(T_map_odom, last, atol=1e-12)
        last = T_map_odom
    assert any(f["T_odom_base"] is None and f["stamp_ns"] in tfs for f in frames)  # the kept case was exercised


def test_particles_are_capped_and_others_kept_as_given(bag, frames):
    _, got = bag
    for (_, msg), f in zip(got["messages"]["/particlecloud"], frames, strict=True):
        poses = np.stack([T_of(p.position, p.orientation) for p in msg.poses]) if msg.poses else np.zeros((0, 4, 4))
        n = len(f["particles"])
        assert len(poses) == min(n, 500)
        if n <= 500:
            np.testing.assert_allclose(poses, f["particles"], atol=1e-12)
        else:  # every one published is one of the input particles
            d = np.abs(poses[:, None] - f["particles"][None]).max(axis=(2, 3))
            assert d.min(axis=1).max() < 1e-12


def test_path_holds_the_estimates_so_far(bag, frames):
    _, got = bag
    estimates = frames[FIRST_ESTIMATE:]
    for k, (_, path) in enumerate(got["messages"]["/localization/path"]):
        assert stamp_ns(path.header) == estimates[k]["stamp_ns"]
        assert len(path.poses) == k + 1
        for ps, f in zip(path.poses, estimates[:k + 1], strict=True):
            assert ps.header.frame_id == "map" and stamp_ns(ps.header) == f["stamp_ns"]
            np.testing.assert_allclose(T_of(ps.pose.position, ps.pose.orientation), f["T_map_base"], atol=1e-12)


def test_path_every_and_cap_keep_the_latest_and_end_complete(tmp_path, frames):
    got = read_bag(write_frames(tmp_path / "p.mcap", frames, path_every=5, max_path_poses=4))
    estimates = frames[FIRST_ESTIMATE:]  # 17: paths on the 1st, 6th, 11th, 16th and, at close, the 17th
    paths = got["messages"]["/localization/path"]
    assert [stamp_ns(p.header) for _, p in paths] == [estimates[k]["stamp_ns"] for k in (0, 5, 10, 15, 16)]
    assert [len(p.poses) for _, p in paths] == [1, 4, 4, 4, 4]
    assert [stamp_ns(ps.header) for ps in paths[-1][1].poses] == [f["stamp_ns"] for f in estimates[-4:]]


@pytest.mark.parametrize("map_frame", ["m", "mapx", "a_longer_map_frame"])
def test_cdr_equals_what_rosbags_serializes(tmp_path, frames, map_frame):
    """Byte for byte as an independent CDR encoder writes the same message (padding depends on name lengths)."""
    topics = EstimateTopics(map_frame=map_frame, odom_frame="od")
    path = write_frames(tmp_path / "b.mcap", frames[:8], topics=topics, max_particles=50)
    with AnyReader([path]) as reader:
        seen = set()
        for c, _, raw in reader.messages():
            msg = reader.deserialize(raw, c.msgtype)
            assert bytes(reader.typestore.serialize_cdr(msg, c.msgtype, little_endian=True)) == bytes(raw), c.topic
            seen.add(c.topic)
        paths = [reader.deserialize(r, c.msgtype) for c, _, r in reader.messages()
                 if c.topic == "/localization/path"]
    assert seen == set(TOPIC_TYPES)
    assert paths[-1].poses[0].header.frame_id == map_frame and len(paths[-1].poses) == 5


def test_schemas_are_complete_and_match_ros(bag):
    with open(bag[0], "rb") as f:
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    assert set(schemas) == set(TOPIC_TYPES.values())
    ros = get_typestore(Stores.ROS2_HUMBLE)
    for name, schema in schemas.items():
        assert schema.encoding == "ros2msg"
        ours = get_typestore(Stores.EMPTY)
        ours.register(get_types_from_msg(schema.data.decode(), name))  # fails on an undefined dependency
        assert ours.hash_rihs01(name) == ros.hash_rihs01(name), name  # the same definitions as ROS 2 itself


def test_metadata_record(bag):
    with open(bag[0], "rb") as f:
        records = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    meta = records[META_NAME]
    assert json.loads(meta["topics"]) == {"pose": "/amcl_pose", "particles": "/particlecloud", "tf": "/tf",
                                          "path": "/localization/path"}
    assert json.loads(meta["frames"]) == {"map": "map", "odom": "odom", "base": "camera"}
    assert json.loads(meta["types"]) == {k: full_name(v) for k, v in TYPES.items()}
    assert (meta["frames_written"], meta["frames_with_estimate"]) == (str(N_FRAMES), str(N_FRAMES - FIRST_ESTIMATE))
    assert json.loads(meta["message_counts"])["/tf"] == N_FRAMES - FIRST_ESTIMATE - 1
    assert "x, y, z" in meta["covariance"] and json.loads(meta["copied_from"]) == []


# ---- particle decimation ------------------------------------------------------------------------------
def particle_bytes(path: Path) -> list[bytes]:
    with open(path, "rb") as f:
        return [m.data for _, c, m in make_reader(f).iter_messages(topics=["/particlecloud"])]


def test_decimation_follows_the_weights_and_repeats_with_the_seed(tmp_path):
    rng = np.random.default_rng(3)
    n, m = 1000, 100
    t = np.arange(n, dtype=float)[:, None] * [1.0, 0, 0]  # particle i sits at x = i
    R = np.tile(np.eye(3), (n, 1, 1))
    w = np.zeros(n)
    w[[7, 70, 700]] = [0.5, 0.3, 0.2]
    w[rng.choice(n, 50, replace=False)] += 0.001  # a few light ones
    out = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        with EstimateBagWriter(tmp_path / f"{name}.mcap", max_particles=m, rng_seed=seed) as wr:
            wr.write(T0, None, particles=(R, t), weights_N=w)
        out[name] = particle_bytes(tmp_path / f"{name}.mcap")
    assert out["a"] == out["b"]
    got = read_bag(tmp_path / "a.mcap")["messages"]["/particlecloud"][0][1]
    x = np.array([p.position.x for p in got.poses]).round().astype(int)
    assert len(x) == m and set(x) <= set(np.flatnonzero(w))
    counts = np.bincount(x, minlength=n)
    assert np.all(np.abs(counts - m * w / w.sum()) < 1)  # systematic resampling: floor or ceil of m * w


# ---- checked values ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("field, bad", [
    ("T_map_base", {"T_map_base": np.full((4, 4), np.nan)}),
    ("T_map_base", {"T_map_base": np.eye(4) * 2}),
    ("T_odom_base", {"T_odom_base": np.where(np.eye(4) > 0, np.inf, 0)}),
    ("cov_6x6", {"cov_6x6": np.full((6, 6), np.nan)}),
    ("cov_6x6", {"cov_6x6": np.eye(5)}),
    ("particles", {"particles": np.full((3, 4, 4), np.nan)}),
    ("particles", {"particles": (np.tile(np.eye(3), (2, 1, 1)), np.zeros((3, 3)))}),
    ("weights_N", {"particles": np.tile(np.eye(4), (3, 1, 1)), "weights_N": np.array([1.0, np.nan, 1.0])}),
    ("weights_N", {"particles": np.tile(np.eye(4), (3, 1, 1)), "weights_N": np.zeros(3)}),
])
def test_bad_values_name_the_field_and_stamp_and_write_nothing(tmp_path, field, bad):
    path = tmp_path / "bad.mcap"
    with EstimateBagWriter(path) as w:
        w.write(T0, np.eye(4), np.eye(6), T_odom_base=np.eye(4))
        frame = {"stamp_ns": T0 + 1, "T_map_base": np.eye(4), "cov_6x6": np.eye(6), "T_odom_base": np.eye(4)}
        with pytest.raises(FormatError, match=rf"\[{field} at stamp {T0 + 1} ns\]") as info:
            w.write(**{**frame, **bad})
        assert info.value.path == path
        assert w.counts == {"pose": 1, "particles": 0, "tf": 1, "path": 1}
        w.write(**{**frame, "stamp_ns": T0 + 2})  # the writer goes on
    assert {t: len(m) for t, m in read_bag(path)["messages"].items()} == {
        "/amcl_pose": 2, "/tf": 2, "/localization/path": 2}


@pytest.mark.parametrize("stamp", [-1, 1.5e9, 2**31 * 10**9, True])
def test_bad_stamps(tmp_path, stamp):
    with EstimateBagWriter(tmp_path / "s.mcap") as w, pytest.raises(FormatError, match=r"\[stamp_ns\]"):
        w.write(stamp, np.eye(4))


@pytest.mark.parametrize("option", [{"max_particles": 0}, {"path_every": 0}, {"max_path_poses": 1.5},
                                    {"topics": EstimateTopics(path="/tf")}, {"topics": EstimateTopics(map_frame="")}])
def test_bad_options(tmp_path, option):
    with pytest.raises(OptionError):
        EstimateBagWriter(tmp_path / "o.mcap", **option)
    assert list(tmp_path.iterdir()) == []


# ---- the output policy -----------------------------------------------------------------------------------
def test_an_exception_inside_with_leaves_nothing(tmp_path, frames):
    with pytest.raises(ZeroDivisionError), EstimateBagWriter(tmp_path / "e.mcap") as w:
        for f in frames[:5]:
            w.write(**f)
        assert len(list(tmp_path.iterdir())) == 1 and not (tmp_path / "e.mcap").exists()  # only the temporary
        raise ZeroDivisionError
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="aborted"):
        w.write(**frames[5])


def test_existing_output_is_refused_or_kept_on_failure(tmp_path, frames):
    path = tmp_path / "e.mcap"
    path.write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        EstimateBagWriter(path)
    with pytest.raises(KeyboardInterrupt), EstimateBagWriter(path, overwrite=True) as w:
        w.write(**frames[4])
        raise KeyboardInterrupt
    assert path.read_bytes() == b"old" and list(tmp_path.iterdir()) == [path]
    w = EstimateBagWriter(path, overwrite=True)
    w.write(**frames[4])
    assert w.close() == path and w.close() == path
    assert len(read_bag(path)["messages"]["/amcl_pose"]) == 1 and list(tmp_path.iterdir()) == [path]


def test_abort_without_with(tmp_path, frames):
    w = EstimateBagWriter(tmp_path / "e.mcap")
    w.write(**frames[4])
    w.abort()
    assert list(tmp_path.iterdir()) == []


# ---- copying a recording in ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    seq = subset(make_scene("ceiling").sequence(n_frames=6, seed=2), 6)
    path = write_mcap(seq, tmp_path_factory.mktemp("rec") / "rec.mcap", progress=False)
    return seq, path


def estimates_for(seq) -> list[dict]:
    frames = make_frames(len(seq), seed=5)
    for f, ts in zip(frames, seq.timestamps_N, strict=True):
        f["stamp_ns"] = round(float(ts) * 1e9)  # the recording's header stamps
    return frames


RECORDED = {"/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
            "/camera/camera_info": "sensor_msgs/msg/CameraInfo", "/ground_truth/pose": "geometry_msgs/msg/PoseStamped",
            "/odom": "nav_msgs/msg/Odometry"}


@pytest.mark.parametrize("when", ["before", "after"])
def test_copy_from_a_recording(tmp_path, recording, when):
    seq, rec = recording
    frames = estimates_for(seq)
    out = tmp_path / "both.mcap"
    with EstimateBagWriter(out) as w:
        if when == "before":
            assert w.copy_from(rec) == 4 * len(seq)
        for f in frames:
            w.write(**f)
        if when == "after":
            assert w.copy_from(rec) == 4 * len(seq)
    got = read_bag(out)
    assert got["types"] == {**RECORDED, **TOPIC_TYPES}
    counts = {t: len(m) for t, m in got["messages"].items()}
    assert {t: counts[t] for t in RECORDED} == dict.fromkeys(RECORDED, len(seq))
    assert counts["/amcl_pose"] == len(seq) - FIRST_ESTIMATE
    gt = got["messages"]["/ground_truth/pose"]
    assert [t for t, _ in gt] == [f["stamp_ns"] for f in frames]
    np.testing.assert_allclose([T_of(m.pose.position, m.pose.orientation) for _, m in gt], seq.poses_N44, atol=1e-12)
    with open(out, "rb") as f:
        reader = make_reader(f)
        file_order = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
        records = {m.name for m in reader.iter_metadata()}
    if when == "before":
        assert file_order == sorted(file_order)  # merged: the whole file is in log-time order
    assert records == {"cvae-reloc", META_NAME}
    # The recording is intact: it still reads as a sequence, its metadata copied along.
    back = McapSequence(out)
    assert len(back) == len(seq)
    np.testing.assert_allclose(back.poses_N44, seq.poses_N44, atol=1e-9)
    np.testing.assert_array_equal(back.kidnapped_N, seq.kidnapped_N)


def ros2_bag(path: Path, topic: str, short: str, messages: list[tuple[int, dict]], **writer_kwargs) -> Path:
    with open(path, "wb") as stream:
        writer = Ros2Writer(stream, **writer_kwargs)
        schema = writer.register_msgdef(full_name(short), ros2msg_schema(short))
        for t, msg in messages:
            writer.write_message(topic, schema, msg, log_time=t)
        writer.finish()
    return path


def tf_msg(t: int, parent: str, child: str) -> dict:
    return {"transforms": [{"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": parent},
                            "child_frame_id": child,
                            "transform": {"translation": {"x": 1.0, "y": 0.0, "z": 0.0},
                                          "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}]}


def test_copied_tf_shares_the_one_tf_channel(tmp_path, frames):
    src = ros2_bag(tmp_path / "odom_tf.mcap", "/tf", "tf2_msgs/TFMessage",
                   [(f["stamp_ns"], tf_msg(f["stamp_ns"], "odom", "camera")) for f in frames])
    out = tmp_path / "out.mcap"
    with EstimateBagWriter(out) as w:
        assert w.copy_from(src) == len(frames)
        for f in frames:
            w.write(**f)
    with AnyReader([out]) as reader:
        assert [(c.topic, c.msgcount) for c in reader.connections if c.topic == "/tf"] == [
            ("/tf", len(frames) + N_FRAMES - FIRST_ESTIMATE - 1)]
        pairs = [(m.transforms[0].header.frame_id, m.transforms[0].child_frame_id) for m in
                 (reader.deserialize(r, c.msgtype) for c, _, r in reader.messages() if c.topic == "/tf")]
    assert pairs.count(("odom", "camera")) == len(frames)
    assert pairs.count(("map", "odom")) == N_FRAMES - FIRST_ESTIMATE - 1


def test_copy_refuses_a_clash_and_copies_what_a_truncated_bag_holds(tmp_path, recording, frames):
    clash = ros2_bag(tmp_path / "clash.mcap", "/amcl_pose", "geometry_msgs/PoseWithCovarianceStamped", [(T0, {
        "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "map"},
        "pose": {"pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"w": 1.0}},
                 "covariance": [0.0] * 36}})])
    _, rec = recording
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(rec.read_bytes()[: rec.stat().st_size // 2])
    out = tmp_path / "out.mcap"
    with EstimateBagWriter(out) as w:
        with pytest.raises(OptionError, match=r"/amcl_pose .*EstimateTopics\(pose=\.\.\.\)"):
            w.copy_from(clash)
        # A recorder that lost power: no summary, no footer; every complete message is copied, none invented.
        copied = w.copy_from(cut)  # (the sequence's reader says it is truncated; the copy takes what is complete)
        full = sum(1 for _ in make_reader(open(rec, "rb")).iter_messages())
        assert 0 <= copied < full
        with pytest.raises(MissingDataError):
            w.copy_from(tmp_path / "absent.mcap")
        w.write(**frames[5])
    got = read_bag(out)
    assert got["types"] == {t: TOPIC_TYPES[t] for t in ("/amcl_pose", "/particlecloud", "/tf", "/localization/path")}


def test_copy_from_a_bag_without_statistics(tmp_path, frames):
    path = tmp_path / "nostats.mcap"
    with open(path, "wb") as stream:
        writer = McapWriter(stream, use_statistics=False)
        writer.start(profile="ros2", library="test")
        sid = writer.register_schema(full_name("geometry_msgs/PoseStamped"), "ros2msg",
                                     ros2msg_schema("geometry_msgs/PoseStamped").encode())
        cid = writer.register_channel("/gt", "cdr", sid)
        src = ros2_bag(tmp_path / "one.mcap", "/gt", "geometry_msgs/PoseStamped", [(T0, {
            "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "world"},
            "pose": {"position": {"x": 1.0, "y": 2.0, "z": 3.0}, "orientation": {"w": 1.0}}})])
        with open(src, "rb") as f:
            data = next(iter(make_reader(f).iter_messages()))[2].data
        for k in range(3):
            writer.add_message(cid, log_time=T0 + k, data=data, publish_time=T0 + k)
        writer.finish()
    out = tmp_path / "out.mcap"
    with EstimateBagWriter(out) as w:
        assert w.copy_from(path) == 3
    got = read_bag(out)
    assert [t for t, _ in got["messages"]["/gt"]] == [T0, T0 + 1, T0 + 2]
    assert got["messages"]["/gt"][0][1].pose.position.y == 2.0


def test_copy_from_a_rosbag2_folder(tmp_path, recording):
    seq, rec = recording
    folder = tmp_path / "rosbag2_run"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: {storage_identifier: mcap}\n")
    (folder / "run_0.mcap").write_bytes(rec.read_bytes())
    out = tmp_path / "out.mcap"
    with EstimateBagWriter(out) as w:
        assert w.copy_from(folder) == 4 * len(seq)
    with open(out, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}[META_NAME]
    assert json.loads(meta["copied_from"]) == [{"path": str(folder / "run_0.mcap"), "messages": 4 * len(seq)}]
    assert {t: len(m) for t, m in read_bag(out)["messages"].items()} == dict.fromkeys(RECORDED, len(seq))
