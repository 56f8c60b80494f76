import re

import cv2
import numpy as np
import pytest

from sequences.ambiguous import AmbiguousRelocSequence
from sequences.base import Intrinsics
from sequences.errors import FormatError, MissingDataError
from sequences.factory import open_sequence
from tests.sequences._helpers import CAMERA_YAML, H, W, make_ambiguous, tiny_image


def test_scene_split_and_sequence_paths(tmp_path):
    root, poses = make_ambiguous(tmp_path)
    seq = AmbiguousRelocSequence(root, odometry_noise=None)
    assert len(seq) == 5 and seq.format == "ambiguous"
    assert np.allclose(seq.poses_N44, np.concatenate([poses["train"], poses["test"]]), atol=1e-8)
    assert np.array_equal(seq[3].image, tiny_image(10))
    assert seq[3].T_prev_cur is None  # a new sequence starts
    assert seq.intrinsics == Intrinsics(28.5, 29.0, 15.5, 11.5, W, H)
    assert seq.info()["distortion"]["coefficients"] == [0.01, -0.02, 0, 0, 0]
    test = AmbiguousRelocSequence(root, split="test", odometry_noise=None)
    assert len(test) == 2 and np.allclose(test.poses_N44, poses["test"], atol=1e-8)
    assert len(AmbiguousRelocSequence(root / "train")) == 3
    one = AmbiguousRelocSequence(root / "train" / "seq00")
    assert len(one) == 3 and one.name == "blue_chairs/train/seq00"


def test_frames_follow_frame_id_not_line_order(tmp_path):
    root, poses = make_ambiguous(tmp_path)
    path = root / "train" / "seq00" / "poses_seq00.txt"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[::-1]))
    seq = AmbiguousRelocSequence(root, split="train", odometry_noise=None)
    assert np.allclose(seq.poses_N44, poses["train"], atol=1e-8)


@pytest.mark.parametrize("line, message", [
    ("0, 1, 1, 0, 0, 0, 1, 2\n", ":2: expected 'seq_id, frame_id, qw, qx, qy, qz, tx, ty, tz' (9 values)"),
    ("0, 1, 1, 0, 0, 0, 1, 2, nan\n", ":2 [pose]: pose contains NaN"),
    ("0, 1, 0.6, 0.6, 0, 0, 1, 2, 3\n", ":2 [quaternion]: quaternion is not unit length"),
    ("0, 1.5, 1, 0, 0, 0, 1, 2, 3\n", ":2 [frame_id]: frame_id must be an integer"),
])
def test_bad_pose_lines(tmp_path, line, message):
    root, _ = make_ambiguous(tmp_path)
    path = root / "train" / "seq00" / "poses_seq00.txt"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(lines[0] + line + lines[2])
    with pytest.raises(FormatError) as exc:
        AmbiguousRelocSequence(root)
    assert str(path) + message in str(exc.value)


def test_missing_pieces(tmp_path):
    root, _ = make_ambiguous(tmp_path)
    (root / "train" / "seq00" / "rgb_matched" / "frame-color-0002.png").unlink()
    with pytest.raises(MissingDataError, match="frame-color-0002.png: image file is missing"):
        AmbiguousRelocSequence(root)
    (root / "test" / "poses_seq01.txt").unlink()
    with pytest.raises(MissingDataError, match="poses_seq01.txt: pose file is missing"):
        AmbiguousRelocSequence(root, split="test")


def test_without_camera_yaml(tmp_path):
    """No camera.yaml: poses, timestamps and odometry still read; what needs the calibration says it is missing."""
    root, poses = make_ambiguous(tmp_path)
    (tmp_path / "camera.yaml").unlink()
    for seq in (AmbiguousRelocSequence(root, odometry_noise=None), open_sequence(root, odometry_noise=None)):
        assert len(seq) == 5
        assert np.allclose(seq.poses_N44, np.concatenate([poses["train"], poses["test"]]), atol=1e-8)
        assert np.allclose(seq.timestamps_N, np.arange(5) / 30.0) and seq.odometry()[3] is None
        assert seq.info()["intrinsics_source"].startswith("none: no camera.yaml")
        with pytest.raises(MissingDataError, match=f"^{re.escape(str(tmp_path / 'camera.yaml'))}: camera "
                                                   "calibration is missing"):
            _ = seq.intrinsics
        with pytest.raises(MissingDataError, match="camera.yaml: camera calibration is missing"):
            _ = seq[0]
    one = AmbiguousRelocSequence(root / "train" / "seq00", intrinsics=Intrinsics(20, 20, 16, 12, W, H))
    assert np.array_equal(one[2].image, tiny_image(2)) and one.info()["intrinsics_source"] == "given by the caller"


# The calibration of CAMERA_YAML as OpenCV's FileStorage writes it (cv::FileStorage, YAML).
OPENCV_CAMERA_YAML = f"""%YAML:1.0
---
image_width: {W}
image_height: {H}
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 2.8500000000000000e+01, 0., 1.5500000000000000e+01, 0.,
       2.9000000000000000e+01, 1.1500000000000000e+01, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 1.0000000000000000e-02, -2.0000000000000000e-02, 0., 0., 0. ]
"""


def _write_with_opencv(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", W)
    fs.write("image_height", H)
    fs.write("camera_matrix", np.array([[28.5, 0, 15.5], [0, 29.0, 11.5], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[0.01, -0.02, 0, 0, 0]]))
    fs.release()


@pytest.mark.parametrize("kind", ["ros", "opencv text", "written by cv2.FileStorage"])
def test_camera_yaml_kinds(tmp_path, kind):
    root, _ = make_ambiguous(tmp_path)
    path = tmp_path / "camera.yaml"
    if kind == "opencv text":
        path.write_text(OPENCV_CAMERA_YAML)
    elif kind == "written by cv2.FileStorage":
        _write_with_opencv(path)
        assert path.read_text().startswith("%YAML") and "!!opencv-matrix" in path.read_text()
    seq = AmbiguousRelocSequence(root)
    assert seq.intrinsics == Intrinsics(28.5, 29.0, 15.5, 11.5, W, H)
    assert seq.info()["distortion"]["coefficients"] == pytest.approx([0.01, -0.02, 0, 0, 0])
    assert seq.info()["intrinsics_source"] == str(path)
    assert np.array_equal(seq[0].image, tiny_image(0))


def test_bad_opencv_camera_yaml(tmp_path):
    root, _ = make_ambiguous(tmp_path)
    (tmp_path / "camera.yaml").write_text(OPENCV_CAMERA_YAML.replace("rows: 3", "rows: 2", 1))
    with pytest.raises(FormatError, match=r"camera.yaml \[camera_matrix\]: expected a 3x3 matrix, got rows 2"):
        AmbiguousRelocSequence(root)
    (tmp_path / "camera.yaml").write_text(f"%YAML:1.0\n---\nimage_width: {W}\nimage_height: {H}\n"
                                          "camera_matrix: !!opencv-matrix [1, 2]\n")
    with pytest.raises(FormatError, match=r"camera.yaml: not valid YAML \(expected !!opencv-matrix to hold rows"):
        AmbiguousRelocSequence(root)


def test_bad_camera_yaml(tmp_path):
    root, _ = make_ambiguous(tmp_path)
    (tmp_path / "camera.yaml").write_text(CAMERA_YAML.replace("[28.5, 0, 15.5, 0, 29.0, 11.5, 0, 0, 1]", "[1, 2]"))
    with pytest.raises(FormatError, match=r"camera.yaml \[camera_matrix.data\]: expected 9 numbers"):
        AmbiguousRelocSequence(root)
    # An explicit calibration needs no camera.yaml.
    seq = AmbiguousRelocSequence(root, intrinsics=Intrinsics(20, 20, 16, 12, W, H))
    assert seq.intrinsics.fx == 20
