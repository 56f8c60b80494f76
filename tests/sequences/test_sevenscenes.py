import cv2
import numpy as np
import pytest

from sequences._common import OptionError
from sequences.errors import FormatError, MissingDataError
from sequences.geometry import invert_T, rotation_angle
from sequences.sevenscenes import SevenScenesSequence
from tests.sequences._helpers import KITCHEN, H, W, make_sevenscenes, require, tiny_image


# ---- the real redkitchen frames ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def kitchen():
    return SevenScenesSequence(require(KITCHEN), odometry_noise=None)


def test_kitchen_splits_and_sizes(kitchen):
    assert len(kitchen) == 700
    assert len(SevenScenesSequence(KITCHEN, split="train")) == 500
    assert len(SevenScenesSequence(KITCHEN, split="test")) == 200
    assert len(SevenScenesSequence(KITCHEN / "seq-02")) == 200
    assert kitchen.intrinsics.K.tolist() == [[585, 0, 320], [0, 585, 240], [0, 0, 1]]
    frame = kitchen[0]
    assert frame.image.shape == (480, 640, 3) and frame.image.dtype == np.uint8
    assert kitchen.timestamps_N[30] == pytest.approx(1.0)  # nominal 30 Hz


def test_kitchen_consecutive_frames_are_millimetres_apart(kitchen):
    poses = kitchen.poses_N44[:500]  # seq-01 only: no boundary
    rel = invert_T(poses[:-1]) @ poses[1:]
    steps_mm = np.linalg.norm(rel[:, :3, 3], axis=1) * 1000
    angles = np.degrees(rotation_angle(rel[:, :3, :3]))
    # Measured: median 7.9 mm and 0.41 deg per frame, at most 36 mm and 1.4 deg (data README: ~7 mm, ~1.5 deg).
    assert 3 < np.median(steps_mm) < 15, np.median(steps_mm)
    assert 0.1 < np.median(angles) < 3.0, np.median(angles)
    assert steps_mm.max() < 60 and angles.max() < 5
    # Rotations are proper after the re-orthonormalisation of check_pose.
    R = poses[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_kitchen_odometry_is_the_gt_increment_and_restarts_per_sequence(kitchen):
    poses = kitchen.poses_N44
    assert kitchen[0].T_prev_cur is None
    assert np.allclose(kitchen[10].T_prev_cur, invert_T(poses[9]) @ poses[10], atol=1e-12)
    assert kitchen[500].T_prev_cur is None  # first frame of seq-02
    assert kitchen[500].flags["segment"] == "seq-02"


def test_kitchen_noisy_odometry_is_seeded():
    a = SevenScenesSequence(require(KITCHEN / "seq-02"), odometry_seed=3).odometry()
    b = SevenScenesSequence(KITCHEN / "seq-02", odometry_seed=3).odometry()
    c = SevenScenesSequence(KITCHEN / "seq-02", odometry_seed=4).odometry()
    exact = SevenScenesSequence(KITCHEN / "seq-02", odometry_noise=None).odometry()
    assert all(np.array_equal(x, y) for x, y in zip(a[1:], b[1:], strict=True))
    assert not np.allclose(a[5], c[5])
    err_mm = [np.linalg.norm((invert_T(e) @ n)[:3, 3]) * 1000 for e, n in zip(exact[1:], a[1:], strict=True)]
    assert 0 < np.median(err_mm) < 2  # noise grows with motion: well under a millimetre per frame here


# ---- tiny fixtures in the real layout -----------------------------------------------------------------
def test_tiny_layout_reads_poses_images_and_splits(tmp_path):
    poses = make_sevenscenes(tmp_path)
    seq = SevenScenesSequence(tmp_path, odometry_noise=None)
    assert len(seq) == 5 and seq.format == "7scenes"
    assert np.allclose(seq.poses_N44, np.concatenate([poses["seq-01"], poses["seq-02"]]), atol=1e-9)
    frame = seq[1]
    assert np.array_equal(frame.image, tiny_image(1))
    assert tuple(frame.image[0, 0]) == (255, 0, 0)  # RGB, not BGR
    # Default calibration scaled to the 32x24 images.
    assert (seq.intrinsics.fx, seq.intrinsics.cx, seq.intrinsics.width) == (585 * W / 640, 320 * W / 640, W)
    assert seq.intrinsics.height == H
    assert len(SevenScenesSequence(tmp_path, split="train")) == 3
    test = SevenScenesSequence(tmp_path, split="test", odometry_noise=None)
    assert len(test) == 2 and np.allclose(test.poses_N44, poses["seq-02"], atol=1e-9)


def test_jpg_images_are_accepted(tmp_path):
    make_sevenscenes(tmp_path, {"seq-01": 2}, ext="jpg")
    seq = SevenScenesSequence(tmp_path)
    assert seq[1].image.shape == (H, W, 3)
    assert np.abs(seq[1].image.astype(int) - tiny_image(1)).mean() < 12  # lossy, but the same picture


@pytest.mark.parametrize("content, message", [
    ("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n", ":2: expected 4 numbers per row"),
    ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "expected 4 rows"),
    ("1 0 0 0\n0 2 0 0\n0 0 1 0\n0 0 0 1\n", "not orthonormal"),
    ("1 0 0 0\n0 1 0 nan\n0 0 1 0\n0 0 0 1\n", "NaN"),
    ("1 0 0 0\n0 1 0 x\n0 0 1 0\n0 0 0 1\n", ":2: expected numbers"),
])
def test_bad_pose_files(tmp_path, content, message):
    make_sevenscenes(tmp_path, {"seq-01": 3})
    bad = tmp_path / "seq-01" / "frame-000001.pose.txt"
    bad.write_text(content)
    with pytest.raises(FormatError, match=message) as exc:
        SevenScenesSequence(tmp_path)
    assert str(bad) in str(exc.value)


def test_missing_image(tmp_path):
    make_sevenscenes(tmp_path, {"seq-01": 3})
    (tmp_path / "seq-01" / "frame-000002.color.png").unlink()
    with pytest.raises(MissingDataError, match="frame-000002.color.png"):
        SevenScenesSequence(tmp_path)


def test_corrupt_image_fails_on_load_naming_the_file(tmp_path):
    make_sevenscenes(tmp_path, {"seq-01": 3})
    bad = tmp_path / "seq-01" / "frame-000002.color.png"
    bad.write_bytes(b"\x89PNG not really")
    seq = SevenScenesSequence(tmp_path)
    seq[1]  # the others still load
    with pytest.raises(FormatError, match="not a decodable image") as exc:
        seq[2]
    assert str(bad) in str(exc.value)


def test_bad_split_files(tmp_path):
    make_sevenscenes(tmp_path)
    (tmp_path / "TestSplit.txt").write_text("sequence2\nseq3\n")
    with pytest.raises(FormatError, match=r"TestSplit.txt:2: expected a line like 'sequence1'"):
        SevenScenesSequence(tmp_path, split="test")
    (tmp_path / "TestSplit.txt").write_text("sequence7\n")
    with pytest.raises(MissingDataError, match="seq-07"):
        SevenScenesSequence(tmp_path, split="test")


# ---- depth ------------------------------------------------------------------------------------------
def write_depth(path, depth_mm: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", depth_mm)
    assert ok
    path.write_bytes(buf.tobytes())


def test_depth_png_becomes_metres_with_invalid_as_zero(tmp_path):
    make_sevenscenes(tmp_path, {"seq-01": 2})
    depth_mm = np.full((H, W), 1500, np.uint16)
    depth_mm[0, :5] = 0  # no measurement
    depth_mm[1, :5] = 65535  # the Kinect's other "no measurement"
    depth_mm[2, 3] = 4321
    write_depth(tmp_path / "seq-01" / "frame-000000.depth.png", depth_mm)
    seq = SevenScenesSequence(tmp_path)
    depth = seq[0].depth_m
    assert depth.dtype == np.float32 and depth.shape == (H, W)
    assert np.all(depth[:2, :5] == 0)
    assert depth[2, 3] == pytest.approx(4.321) and depth[5, 5] == pytest.approx(1.5)
    assert seq[1].depth_m is None  # no depth file beside this frame: no depth, no error
    assert seq.info()["depth"] == "1 of 2 frames"
    assert SevenScenesSequence(tmp_path, depth=False)[0].depth_m is None


@pytest.mark.parametrize("content, message", [
    (np.zeros((H, W), np.uint8), "expected a single-channel 16-bit depth image.*uint8"),
    (np.zeros((H, W, 3), np.uint16), "expected a single-channel 16-bit depth image.*3 channel"),
    (np.zeros((H, W + 1), np.uint16), f"depth image is {W + 1}x{H} but its colour image is {W}x{H}"),
    (b"\x89PNG not really", "not a decodable depth image"),
])
def test_bad_depth_file_names_the_file(tmp_path, content, message):
    make_sevenscenes(tmp_path, {"seq-01": 2})
    bad = tmp_path / "seq-01" / "frame-000001.depth.png"
    if isinstance(content, bytes):
        bad.write_bytes(content)
    else:
        write_depth(bad, content)
    seq = SevenScenesSequence(tmp_path)
    assert seq.poses_N44.shape == (2, 4, 4)  # poses need no image decoding
    with pytest.raises(FormatError, match=message) as exc:
        seq[1]
    assert str(bad) in str(exc.value)


def test_depth_option_must_be_a_boolean(tmp_path):
    make_sevenscenes(tmp_path, {"seq-01": 2})
    with pytest.raises(OptionError, match="option depth: expected true or false"):
        SevenScenesSequence(tmp_path, depth="no")


def test_kitchen_depth_is_plausible(kitchen):
    depth = kitchen[0].depth_m
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    valid = depth > 0
    # Measured on frame 0: 89 % of the pixels have a depth, 0.80-3.49 m (a kitchen seen from 1-3 m).
    assert 0.7 < valid.mean() < 0.99
    assert 0.3 < depth[valid].min() and depth[valid].max() < 5.0
    assert 1.0 < np.median(depth[valid]) < 3.0
