"""nerfstudio / instant-ngp ``transforms.json`` written here from the format's definition, then read back."""

import json
import math
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sequences._common import OptionError
from sequences.base import Intrinsics
from sequences.errors import FormatError, MissingDataError, UnknownFormatError
from sequences.factory import detect_format, open_sequence
from sequences.geometry import make_T
from sequences.nerfstudio import NerfstudioSequence
from tests.sequences._helpers import H, W, assert_camera_at_123_looking_along_world_x, tiny_image, write_image

# The format's camera (OpenGL / Blender axes: x right, y up, z backwards) seen from an OpenCV camera
# (x right, y down, z forward): the same x, the opposite y and z.
CV_TO_GL_44 = np.diag([1.0, -1.0, -1.0, 1.0])
CAMERA = {"fl_x": 30.0, "fl_y": 31.0, "cx": 16.5, "cy": 12.5, "w": W, "h": H}
# The same camera in OpenCV's pixel convention: nerfstudio's top-left pixel centre is (0.5, 0.5), OpenCV's (0, 0).
INTRINSICS = Intrinsics(30.0, 31.0, 16.0, 12.0, W, H)
ORDER = [3, 0, 4, 1, 2]  # the file lists frames in this order of their names; the reader keeps it


def known_poses() -> np.ndarray:
    """Five ``T_world_cam`` (OpenCV axes) with rotations about x, y, z and mixed axes, a few metres apart."""
    rotvecs = [(0.8, 0, 0), (0, 1.2, 0), (0, 0, -2.2), (0.5, -0.7, 1.1), (-2.8, 0.4, 0.9)]
    centres = [(0, 0, 1), (2.0, -1.0, 0.5), (-3.0, 0.5, 2.0), (1.0, 4.0, -1.0), (0.2, -0.3, 0.4)]
    return np.stack([make_T(Rotation.from_rotvec(r).as_matrix(), c) for r, c in zip(rotvecs, centres, strict=True)])


def make_transforms(root, per_frame=False, extra=None) -> np.ndarray:
    """``root/transforms.json`` and ``root/images/frame_0000k.png``; returns the poses in the file's order."""
    poses = known_poses()
    frames = []
    for j, k in enumerate(ORDER):
        write_image(root / "images" / f"frame_{k:05d}.png", tiny_image(k))
        # transform_matrix is camera-to-world with the camera in OpenGL axes.
        frame = {"file_path": f"images/frame_{k:05d}.png", "transform_matrix": (poses[j] @ CV_TO_GL_44).tolist()}
        frames.append({**frame, **CAMERA} if per_frame else frame)
    doc = {"camera_model": "OPENCV", "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": frames}
    doc.update({} if per_frame else CAMERA)
    doc.update(extra or {})
    write_json(root / "transforms.json", doc)
    return poses


def write_json(path, doc):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2))


def load(root):
    return json.loads((root / "transforms.json").read_text())


# ---- reading back what was written ------------------------------------------------------------------------
@pytest.mark.parametrize("per_frame", [False, True])
def test_transforms_read_back(tmp_path, per_frame):
    poses = make_transforms(tmp_path / "scene", per_frame=per_frame)
    for path in (tmp_path / "scene", tmp_path / "scene" / "transforms.json"):
        seq = open_sequence(path, odometry_noise=None)
        assert type(seq) is NerfstudioSequence and seq.format == "nerfstudio" and seq.name == "scene"
        assert len(seq) == 5
        assert np.abs(seq.poses_N44 - poses).max() < 1e-9  # file order, in OpenCV camera axes
        assert seq.intrinsics == INTRINSICS
        for j in (0, 2, 4):
            frame = seq[j]
            assert np.array_equal(frame.image, tiny_image(ORDER[j])) and frame.intrinsics == INTRINSICS
        assert np.allclose(seq.timestamps_N, np.arange(5) / 30.0)
        assert np.allclose(seq[3].T_prev_cur, np.linalg.inv(poses[2]) @ poses[3], atol=1e-9)
        info = seq.info()
        assert info["timestamps"] == "none in transforms.json: frame index / 30 Hz"
        assert info["camera_model"] == "OPENCV" and info["distortion"] == "none" and "applied_transform" not in info


def test_pose_written_by_hand(tmp_path):
    """A camera at C = (1, 2, 3) whose OpenGL -z looks along world +x, its up (OpenGL +y) world +z.

    Then OpenGL +z (backwards) is world -x and OpenGL +x (right) = y cross z = z_world cross -x_world = -y_world:
    transform_matrix has the columns (0, -1, 0), (0, 0, 1), (-1, 0, 0) and C.
    """
    write_image(tmp_path / "a.png", tiny_image(0))
    matrix = [[0, 0, -1, 1], [-1, 0, 0, 2], [0, 1, 0, 3], [0, 0, 0, 1]]
    write_json(tmp_path / "transforms.json", {**CAMERA, "frames": [{"file_path": "a.png", "transform_matrix": matrix}]})
    T = open_sequence(tmp_path).poses_N44[0]
    assert_camera_at_123_looking_along_world_x(T)


def test_per_frame_calibrations_are_kept(tmp_path):
    make_transforms(tmp_path, per_frame=True)
    doc = load(tmp_path)
    doc["frames"][2].update(fl_x=40.0, cx=15.5)
    write_json(tmp_path / "transforms.json", doc)
    seq = open_sequence(tmp_path)
    assert seq.intrinsics == INTRINSICS and seq[0].intrinsics == INTRINSICS
    assert seq[2].intrinsics == Intrinsics(40.0, 31.0, 15.0, 12.0, W, H)
    assert "2 calibrations" in seq.info()["intrinsics_source"]


def test_instant_ngp_camera_angle_and_bare_paths(tmp_path):
    """instant-ngp's Blender scenes: camera_angle_x only (no fl, c or size), file paths without an extension."""
    angle = 0.6911112070083618
    frames = []
    for k, ext in enumerate([".png", ".jpg", ".png"]):
        write_image(tmp_path / "train" / f"r_{k}{ext}", tiny_image(k))
        frames.append({"file_path": f"./train/r_{k}", "rotation": 0.0126,
                       "transform_matrix": (known_poses()[k] @ CV_TO_GL_44).tolist()})
    write_json(tmp_path / "transforms_train.json", {"camera_angle_x": angle, "frames": frames})
    assert detect_format(tmp_path / "transforms_train.json") == "nerfstudio"
    seq = open_sequence(tmp_path / "transforms_train.json")
    f = 0.5 * W / math.tan(angle / 2)
    assert seq.intrinsics == Intrinsics(f, f, W / 2 - 0.5, H / 2 - 0.5, W, H)
    assert seq.name == f"{tmp_path.name}/transforms_train"
    assert np.array_equal(seq[0].image, tiny_image(0)) and seq[1].image.shape == (H, W, 3)  # .jpg is lossy
    assert seq[1].flags["image_path"].endswith("r_1.jpg")
    assert np.abs(seq.poses_N44 - known_poses()[:3]).max() < 1e-9


def test_fl_y_and_centre_defaults(tmp_path):
    make_transforms(tmp_path)
    doc = load(tmp_path)
    for key in ("fl_y", "cx", "cy"):
        del doc[key]
    doc["camera_angle_y"] = 1.0
    write_json(tmp_path / "transforms.json", doc)
    fy = 0.5 * H / math.tan(0.5)
    assert open_sequence(tmp_path).intrinsics == Intrinsics(30.0, fy, W / 2 - 0.5, H / 2 - 0.5, W, H)


def test_applied_transform_is_reported_not_undone(tmp_path):
    applied = [[0.0, 1.0, 0.0, 0.5], [1.0, 0.0, 0.0, -0.25], [0.0, 0.0, -1.0, 2.0]]
    poses = make_transforms(tmp_path, extra={"applied_transform": applied})
    seq = open_sequence(tmp_path)
    assert np.abs(seq.poses_N44 - poses).max() < 1e-9
    assert seq.info()["applied_transform"] == applied and "not undone" in seq.info()["applied_transform_note"]


def test_distortion_is_reported(tmp_path):
    make_transforms(tmp_path, extra={"k1": -0.05, "p2": 0.001})
    info = open_sequence(tmp_path).info()
    assert info["distortion"] == {"k1": -0.05, "p2": 0.001}
    assert info["undistortion"] == "none: images are used as they are"


def test_detection_and_options(tmp_path):
    make_transforms(tmp_path / "scene")
    assert detect_format(tmp_path / "scene") == "nerfstudio"
    (tmp_path / "blender").mkdir()
    (tmp_path / "blender" / "transforms_test.json").write_text("{}")  # only split files: open them by path
    (tmp_path / "blender" / "notes.json").write_text("{}")
    with pytest.raises(UnknownFormatError, match=r"transforms.json \(nerfstudio / instant-ngp\)"):
        open_sequence(tmp_path / "blender")
    with pytest.raises(UnknownFormatError):
        open_sequence(tmp_path / "blender" / "notes.json")
    with pytest.raises(OptionError, match=r"the nerfstudio reader takes no option image_dir \(it takes: rate_hz, "):
        open_sequence(tmp_path / "scene", image_dir="images")
    with pytest.raises(OptionError, match=r"option odometry_seed: expected an integer >= 0, got -3"):
        open_sequence(tmp_path / "scene", odometry_seed=-3)
    assert open_sequence(tmp_path / "scene", rate_hz=10).timestamps_N[1] == pytest.approx(0.1)


# ---- malformed input: one test per kind -------------------------------------------------------------------
def _drop(key):
    return lambda doc: doc.pop(key)


def _frame(i, **changes):
    def edit(doc):
        for key, value in changes.items():
            if value is None:
                del doc["frames"][i][key]
            else:
                doc["frames"][i][key] = value
    return edit


@pytest.mark.parametrize("edit, field, message", [
    (_drop("frames"), "frames", "expected a non-empty list of frames, got no such key"),
    (lambda doc: doc.update(frames=[]), "frames", "expected a non-empty list of frames, got list []"),
    (_frame(1, transform_matrix=None), "frames[1].transform_matrix", "frame has no transform_matrix"),
    (_frame(0, file_path=None), "frames[0].file_path", "frame has no file_path"),
    (_drop("fl_x"), "frames[0].fl_x", "no focal length: expected fl_x (or instant-ngp's camera_angle_x)"),
    (_drop("h"), "h", "gives w but not h: expected both or neither"),
    (lambda doc: (doc.pop("h"), doc["frames"][0].update(h=H), doc["frames"][1].update(w=W)), "frames[1].h",
     "gives w but not h: expected both or neither"),
    (lambda doc: doc.update(fl_x="30"), "fl_x", "expected a positive number, got '30'"),
    (_frame(2, fl_x=-1.0), "frames[2].fl_x", "expected a positive number, got -1.0"),
    (_frame(3, w=64), "frames[3].w", "frame 3 ('images/frame_00001.png') is 64x24, but the first frame is 32x24"),
    (lambda doc: doc.update(camera_model="OPENCV_FISHEYE"), "camera_model",
     "camera model 'OPENCV_FISHEYE' is not supported"),
    (_frame(2, transform_matrix=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "frames[2].transform_matrix",
     "expected a 4x4 matrix (a list of 4 rows of 4 numbers)"),
    (_frame(2, transform_matrix=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     "frames[2].transform_matrix", "rotation is not orthonormal"),
    (lambda doc: doc.update(applied_transform=[[1, 0, 0, 0]]), "applied_transform", "expected a 3x4 matrix"),
])
def test_malformed_transforms(tmp_path, edit, field, message):
    make_transforms(tmp_path)
    doc = load(tmp_path)
    edit(doc)
    write_json(tmp_path / "transforms.json", doc)
    with pytest.raises(FormatError, match=re.escape(f"{tmp_path / 'transforms.json'} [{field}]: {message}")):
        open_sequence(tmp_path)


def test_invalid_json_and_missing_image(tmp_path):
    make_transforms(tmp_path)
    text = (tmp_path / "transforms.json").read_text()
    (tmp_path / "transforms.json").write_text(text.replace('"frames"', "frames", 1))
    with pytest.raises(FormatError, match=re.escape(f"{tmp_path / 'transforms.json'}:") + r"\d+: not valid JSON"):
        open_sequence(tmp_path)
    (tmp_path / "transforms.json").write_text(text)
    (tmp_path / "images" / "frame_00004.png").unlink()
    with pytest.raises(MissingDataError, match=re.escape(
            f"{tmp_path / 'images' / 'frame_00004.png'}: image file is missing (frames[2].file_path in "
            f"{tmp_path / 'transforms.json'})")):
        open_sequence(tmp_path)
    doc = json.loads(text)
    doc["frames"][2]["file_path"] = "images/frame_00004"  # no extension: .png, then .jpg, are tried
    write_json(tmp_path / "transforms.json", doc)
    with pytest.raises(MissingDataError, match=r"frame_00004: image file is missing \(nor frame_00004.png, "
                       r"frame_00004.jpg\) \(frames\[2\].file_path in "):
        open_sequence(tmp_path)
