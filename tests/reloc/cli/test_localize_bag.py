"""`reloc localize --bag`: the estimate as ROS 2 messages, read back by an independent reader (rosbags)."""

from __future__ import annotations

import json
from collections import Counter, defaultdict

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from reloc.cli import main
from sequences.mcap_bag import write_mcap
from sequences.synthetic import make_scene

FRAMES = 30


def T_of(position, orientation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([orientation.x, orientation.y, orientation.z, orientation.w]).as_matrix()
    T[:3, 3] = [position.x, position.y, position.z]
    return T


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bag")
    seq = make_scene("ceiling").sequence(FRAMES, seed=4)
    bag = write_mcap(seq, tmp / "robot.mcap", progress=False)
    out = tmp / "estimate.mcap"
    rc = main(["localize", "--checkpoint", "oracle", "--sequence", str(bag), "--bag", str(out), "--bag-with-input",
               "--json", str(tmp / "run.json"), "--particles", "800", "--samples", "300", "--no-progress",
               "--bag-particles", "200"])
    assert rc == 0
    messages = defaultdict(list)
    with AnyReader([out]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, raw in reader.messages():
            messages[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    return seq, json.loads((tmp / "run.json").read_text()), types, messages


def test_topics_types_and_counts(run):
    _, _, types, messages = run
    assert types["/amcl_pose"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    assert types["/particlecloud"] == "geometry_msgs/msg/PoseArray"
    assert types["/tf"] == "tf2_msgs/msg/TFMessage"
    assert types["/localization/path"] == "nav_msgs/msg/Path"
    counts = Counter({t: len(m) for t, m in messages.items()})
    assert counts["/amcl_pose"] == FRAMES and counts["/particlecloud"] == FRAMES
    assert all(len(m.poses) == 200 for m in messages["/particlecloud"])
    # The input bag's own messages came along: the camera, its calibration, the odometry, the ground truth.
    for topic in ("/camera/image/compressed", "/camera/camera_info", "/odom", "/ground_truth/pose"):
        assert counts[topic] == FRAMES, topic
    assert messages["/localization/path"][-1].poses and len(messages["/localization/path"][-1].poses) == FRAMES


def test_stamps_are_the_images_and_the_pose_is_the_json_estimate(run):
    seq, metrics, _, messages = run
    image_stamps = [stamp_ns(m.header) for m in messages["/camera/image/compressed"]]
    pose_stamps = [stamp_ns(m.header) for m in messages["/amcl_pose"]]
    assert pose_stamps == image_stamps == [round(t * 1e9) for t in seq.timestamps_N]
    for msg, row in zip(messages["/amcl_pose"], metrics["per_frame"], strict=True):
        assert msg.header.frame_id == "map"
        assert np.allclose([msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z],
                           row["estimate"]["t_xyz"], atol=1e-5)
        assert np.allclose(np.asarray(msg.pose.covariance), row["covariance_6x6"], atol=1e-8)


def test_map_to_odom_composed_with_the_odometry_gives_the_estimate(run):
    _, _, _, messages = run
    odom = {stamp_ns(m.header): T_of(m.pose.pose.position, m.pose.pose.orientation) for m in messages["/odom"]}
    est = {stamp_ns(m.header): T_of(m.pose.pose.position, m.pose.pose.orientation) for m in messages["/amcl_pose"]}
    checked = 0
    for msg in messages["/tf"]:
        for tf in msg.transforms:
            if tf.header.frame_id != "map":
                continue
            assert tf.child_frame_id == "odom"
            ns = stamp_ns(tf.header)
            T_map_odom = T_of(tf.transform.translation, tf.transform.rotation)
            assert np.allclose(T_map_odom @ odom[ns], est[ns], atol=1e-6)
            checked += 1
    assert checked >= FRAMES - 1
