"""COLMAP sparse models written here from COLMAP's own definition of the files, then read back."""

import re
import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sequences._common import OptionError
from sequences.base import Intrinsics
from sequences.colmap import ColmapSequence
from sequences.errors import FormatError, MissingDataError, UnknownFormatError
from sequences.factory import detect_format, open_sequence
from sequences.geometry import make_T
from tests.sequences._helpers import H, W, assert_camera_at_123_looking_along_world_x, tiny_image, write_image

# COLMAP's binary model ids (src/colmap/sensor/models.h) of the models these tests write.
MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4, "OPENCV_FISHEYE": 5}
PINHOLE = (1, "PINHOLE", W, H, (30.0, 31.0, 16.5, 12.5))  # CAMERA_ID MODEL WIDTH HEIGHT PARAMS
# The same camera in OpenCV's pixel convention: COLMAP's top-left pixel centre is (0.5, 0.5), OpenCV's (0, 0).
PINHOLE_INTRINSICS = Intrinsics(30.0, 31.0, 16.0, 12.0, W, H)


def known_poses() -> np.ndarray:
    """Six ``T_world_cam``: rotations about x, y, z, mixed axes and near a half turn, a few metres apart."""
    rotvecs = [(0, 0, 0), (0.7, 0, 0), (0, -1.1, 0), (0, 0, 2.5), (0.4, -0.9, 1.3), (2.9, 0.6, -0.3)]
    centres = [(0, 0, 0), (1.5, -0.2, 0.3), (-2.0, 4.0, 1.0), (0.1, 0.2, -3.0), (5.0, 5.0, 5.0), (-1.0, 0.5, 2.5)]
    return np.stack([make_T(Rotation.from_rotvec(r).as_matrix(), c) for r, c in zip(rotvecs, centres, strict=True)])


def colmap_pose(T_world_cam: np.ndarray) -> tuple[tuple, np.ndarray]:
    """(qvec w first, tvec) as COLMAP stores a camera: the world-to-camera rotation and translation."""
    R_cam_world = T_world_cam[:3, :3].T
    x, y, z, w = Rotation.from_matrix(R_cam_world).as_quat()
    return (w, x, y, z), -R_cam_world @ T_world_cam[:3, 3]


# Image ids and names, listed out of name order: the reader orders frames by NAME.
IMAGES = [(7, "frame_002.png"), (3, "frame_000.png"), (12, "frame_005.png"), (1, "frame_001.png"),
          (4, "frame_004.png"), (9, "frame_003.png")]


def image_rows(poses, cameras_of=None):
    """(IMAGE_ID, qvec, tvec, CAMERA_ID, NAME, points2D) per image; frame k (by name) has pose k."""
    rows = []
    for image_id, name in IMAGES:
        k = int(name[6:9])
        q, t = colmap_pose(poses[k])
        points = [(1.5, 2.5, -1), (10.25, 3.0, 17)] if k % 2 else []  # some images have 2D points, some none
        rows.append((image_id, q, t, (cameras_of or {}).get(name, 1), name, points))
    return rows


def write_text_model(folder, cameras, images):
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(cameras)}"]
    lines += [" ".join([str(cid), model, str(w), str(h), *map(repr, params)]) for cid, model, w, h, params in cameras]
    (folder / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {len(images)}, mean observations per image: 1"]
    for image_id, q, t, cid, name, points in images:
        lines.append(" ".join([str(image_id), *map(repr, map(float, (*q, *t))), str(cid), name]))
        lines.append(" ".join(f"{x!r} {y!r} {p}" for x, y, p in points))
    (folder / "images.txt").write_text("\n".join(lines) + "\n")
    (folder / "points3D.txt").write_text("# 3D point list (not read)\n17 1.0 2.0 3.0 255 0 0 0.5 4 1\n")


def cameras_bin(cameras) -> bytes:
    out = struct.pack("<Q", len(cameras))
    for cid, model, w, h, params in cameras:
        out += struct.pack("<iiQQ", cid, MODEL_IDS[model], w, h) + struct.pack(f"<{len(params)}d", *params)
    return out


def images_bin(images) -> bytes:
    out = struct.pack("<Q", len(images))
    for image_id, q, t, cid, name, points in images:
        out += struct.pack("<i4d3di", image_id, *q, *t, cid) + name.encode() + b"\0"
        out += struct.pack("<Q", len(points)) + b"".join(struct.pack("<ddq", *p) for p in points)
    return out


def write_binary_model(folder, cameras, images):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.bin").write_bytes(cameras_bin(cameras))
    (folder / "images.bin").write_bytes(images_bin(images))


def make_project(root, kind="text", cameras=(PINHOLE,), cameras_of=None, model_dir="sparse/0"):
    """A COLMAP project: ``root/images/frame_00k.png`` and the model in ``root/sparse/0``; returns the poses."""
    poses = known_poses()
    for k in range(len(poses)):
        write_image(root / "images" / f"frame_{k:03d}.png", tiny_image(k))
    write = write_text_model if kind == "text" else write_binary_model
    write(root / model_dir, list(cameras), image_rows(poses, cameras_of))
    return poses


# ---- reading back what was written ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["text", "binary"])
def test_model_reads_back(tmp_path, kind):
    poses = make_project(tmp_path / "proj", kind)
    seq = open_sequence(tmp_path / "proj", odometry_noise=None)
    assert type(seq) is ColmapSequence and seq.format == "colmap" and seq.name == "proj"
    assert len(seq) == 6
    assert np.abs(seq.poses_N44 - poses).max() < 1e-9  # frames in NAME order, whatever the file's order
    assert seq.intrinsics == PINHOLE_INTRINSICS
    for k in (0, 3, 5):
        frame = seq[k]
        assert np.array_equal(frame.image, tiny_image(k)) and frame.intrinsics == PINHOLE_INTRINSICS
        assert frame.flags["image_path"].endswith(f"images/frame_{k:03d}.png")
    assert np.allclose(seq.timestamps_N, np.arange(6) / 30.0)
    assert seq[0].T_prev_cur is None
    assert np.allclose(seq[2].T_prev_cur, np.linalg.inv(poses[1]) @ poses[2], atol=1e-9)
    info = seq.info()
    assert info["model_format"] == kind and info["distortion"] == "none" and info["points3D"] == "not read"
    assert info["timestamps"] == "none in a COLMAP model: frame index / 30 Hz"
    assert info["image_dir"] == str(tmp_path / "proj" / "images")


def test_text_and_binary_give_the_same_sequence_from_any_model_path(tmp_path):
    make_project(tmp_path / "t", "text")
    make_project(tmp_path / "b", "binary")
    reference = ColmapSequence(tmp_path / "t")
    for path in (tmp_path / "t" / "sparse" / "0", tmp_path / "b", tmp_path / "b" / "sparse" / "0"):
        seq = open_sequence(path)
        assert seq.name in ("t", "b")
        assert np.array_equal(seq.poses_N44, reference.poses_N44) and seq.intrinsics == reference.intrinsics
        assert np.array_equal(seq[4].image, tiny_image(4))


def test_pose_written_by_hand(tmp_path):
    """A camera at C = (1, 2, 3) looking along world +x, image rows going down world -z (world z up).

    Its camera-to-world rotation has columns x_cam = -y_world, y_cam = -z_world, z_cam = +x_world; COLMAP stores the
    transpose R_cam_world = [[0, -1, 0], [0, 0, -1], [1, 0, 0]], whose quaternion (trace 0: w = 1/2, then
    x = (R32 - R23) / 4w, y = (R13 - R31) / 4w, z = (R21 - R12) / 4w) is (1/2, 1/2, -1/2, 1/2), and
    t = -R_cam_world C = -(-2, -3, 1) = (2, 3, -1).
    """
    write_image(tmp_path / "images" / "a.png", tiny_image(0))
    write_text_model(tmp_path / "sparse" / "0", [PINHOLE], [(1, (0.5, 0.5, -0.5, 0.5), (2.0, 3.0, -1.0), 1, "a.png",
                                                             [])])
    T = open_sequence(tmp_path).poses_N44[0]
    assert_camera_at_123_looking_along_world_x(T)


@pytest.mark.parametrize("kind", ["text", "binary"])
@pytest.mark.parametrize("model, params, intrinsics, distortion", [
    ("SIMPLE_PINHOLE", (29.0, 16.5, 12.5), Intrinsics(29.0, 29.0, 16.0, 12.0, W, H), None),
    ("PINHOLE", (30.0, 31.0, 15.25, 11.75), Intrinsics(30.0, 31.0, 14.75, 11.25, W, H), None),
    ("SIMPLE_RADIAL", (29.0, 16.5, 12.5, -0.03), Intrinsics(29.0, 29.0, 16.0, 12.0, W, H), {"k": -0.03}),
    ("RADIAL", (29.0, 16.5, 12.5, -0.03, 0.004), Intrinsics(29.0, 29.0, 16.0, 12.0, W, H),
     {"k1": -0.03, "k2": 0.004}),
    ("OPENCV", (30.0, 31.0, 16.5, 12.5, -0.1, 0.02, 0.001, -0.002), PINHOLE_INTRINSICS,
     {"k1": -0.1, "k2": 0.02, "p1": 0.001, "p2": -0.002}),
])
def test_camera_models(tmp_path, kind, model, params, intrinsics, distortion):
    make_project(tmp_path, kind, cameras=[(1, model, W, H, params)])
    seq = open_sequence(tmp_path)
    assert seq.intrinsics == intrinsics
    info = seq.info()
    if distortion is None:
        assert info["distortion"] == "none" and "undistortion" not in info
    else:
        assert info["distortion"] == {"model": model, **distortion}
        assert info["undistortion"] == "none: images are used as they are"
    assert np.array_equal(seq[1].image, tiny_image(1))


# ---- where the model and images are -------------------------------------------------------------------------
def test_detection(tmp_path):
    make_project(tmp_path / "proj")
    make_project(tmp_path / "flat", model_dir=".")  # cameras.txt, images.txt and images/ in one folder
    make_project(tmp_path / "nozero", "binary", model_dir="sparse")  # the model directly in sparse/
    for path in (tmp_path / "proj", tmp_path / "proj" / "sparse" / "0", tmp_path / "flat", tmp_path / "nozero",
                 tmp_path / "nozero" / "sparse"):
        assert detect_format(path) == "colmap", path
        assert len(open_sequence(path)) == 6
    assert open_sequence(tmp_path / "nozero" / "sparse").name == "nozero"
    # A COLMAP project that also holds a transforms.json reads as COLMAP (open the json for the other).
    (tmp_path / "proj" / "transforms.json").write_text('{"frames": []}')
    assert detect_format(tmp_path / "proj") == "colmap"
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "cameras.txt").write_text("1 PINHOLE 32 24 30 31 16 12\n")  # no images.txt beside it
    with pytest.raises(UnknownFormatError, match=r"sparse/0 or sparse \(COLMAP\)"):
        open_sequence(tmp_path / "half")


def test_other_models_are_listed(tmp_path):
    make_project(tmp_path)
    make_project(tmp_path, model_dir="sparse/1")
    assert ColmapSequence(tmp_path).info()["other_models"] == [str(tmp_path / "sparse" / "1")]
    assert ColmapSequence(tmp_path / "sparse" / "1").info()["model"] == str(tmp_path / "sparse" / "1")


def test_image_dir(tmp_path):
    make_project(tmp_path)
    (tmp_path / "images").rename(tmp_path / "pics")
    with pytest.raises(MissingDataError, match=r"no image folder for the COLMAP model .*images.*pass image_dir="):
        open_sequence(tmp_path)
    seq = open_sequence(tmp_path, image_dir="pics")  # relative to the path opened
    assert np.array_equal(seq[2].image, tiny_image(2)) and seq.info()["image_dir"] == str(tmp_path / "pics")
    seq = open_sequence(tmp_path / "sparse" / "0", image_dir=tmp_path / "pics")  # absolute
    assert np.array_equal(seq[2].image, tiny_image(2))
    with pytest.raises(MissingDataError, match=r"nothing: image folder is missing \(option image_dir='nothing'\)"):
        open_sequence(tmp_path, image_dir="nothing")
    with pytest.raises(OptionError, match=r"option image_dir: expected a folder path, got 5"):
        open_sequence(tmp_path, image_dir=5)
    with pytest.raises(OptionError, match=r"option rate_hz: expected a number > 0, got -1"):
        open_sequence(tmp_path, image_dir="pics", rate_hz=-1)
    with pytest.raises(OptionError, match=r"the colmap reader takes no option split \(it takes: image_dir, rate_hz"):
        open_sequence(tmp_path, split="train")


def test_subfolders_are_recordings(tmp_path):
    """NAMEs in folders (cam0/..., cam1/...): odometry starts afresh in each."""
    poses = known_poses()[:4]
    names = ["cam1/b.png", "cam0/b.png", "cam1/a.png", "cam0/a.png"]  # sorted: cam0/a cam0/b cam1/a cam1/b
    order = sorted(names)
    rows = []
    for image_id, name in enumerate(names, start=1):
        write_image(tmp_path / "images" / name, tiny_image(order.index(name)))
        q, t = colmap_pose(poses[order.index(name)])
        rows.append((image_id, q, t, 1, name, []))
    write_binary_model(tmp_path / "sparse" / "0", [PINHOLE], rows)
    seq = open_sequence(tmp_path, odometry_noise=None)
    assert np.abs(seq.poses_N44 - poses).max() < 1e-9
    assert seq.segment_starts() == [0, 2] and seq[2].T_prev_cur is None and seq[3].T_prev_cur is not None
    assert seq[2].flags["segment"] == "cam1" and np.array_equal(seq[2].image, tiny_image(2))


def test_several_cameras(tmp_path):
    same = (2, "PINHOLE", W, H, PINHOLE[4])
    make_project(tmp_path / "same", cameras=[PINHOLE, same], cameras_of={"frame_003.png": 2})
    seq = open_sequence(tmp_path / "same")  # two cameras, one calibration: fine
    assert seq.intrinsics == PINHOLE_INTRINSICS and seq.info()["cameras_in_model"] == 2
    other = (2, "PINHOLE", W, H, (40.0, 40.0, 16.5, 12.5))
    make_project(tmp_path / "other", cameras=[PINHOLE, other], cameras_of={"frame_003.png": 2})
    with pytest.raises(FormatError, match=re.escape("images.txt:") + r"\d+ \[CAMERA_ID\]: image 'frame_003.png' "
                       r"uses camera 2: PINHOLE 32x24, fx 40.*unlike the first image 'frame_000.png' \(camera 1"):
        open_sequence(tmp_path / "other")
    make_project(tmp_path / "bin", "binary", cameras=[PINHOLE, other], cameras_of={"frame_001.png": 2})
    with pytest.raises(FormatError, match=re.escape("images.bin [image 1 camera_id]: image 'frame_001.png' uses "
                                                    "camera 2")):
        open_sequence(tmp_path / "bin")
    make_project(tmp_path / "undefined", cameras=[PINHOLE], cameras_of={"frame_004.png": 5})
    with pytest.raises(FormatError, match=r"\[CAMERA_ID\]: image 'frame_004.png' uses camera 5, which the cameras "
                       r"file does not define \(it has: 1\)"):
        open_sequence(tmp_path / "undefined")


# ---- malformed input: one test per kind -------------------------------------------------------------------
GOOD_IMAGE = "1 1 0 0 0 0.5 0.25 2 1 frame_000.png"


@pytest.mark.parametrize("file, text, error, message", [
    ("images.txt", "1 0.5 0.5 0.5 0.1 0 0 0 1 frame_000.png\n\n", FormatError,
     "images.txt:1 [QW QX QY QZ]: quaternion is not unit length (norm 0.8718)"),
    ("images.txt", "1 nan 0 0 0 0 0 0 1 frame_000.png\n\n", FormatError,
     "images.txt:1 [QW QX QY QZ]: quaternion contains NaN"),
    ("images.txt", "1 1 0 0 0 0 0 1 frame_000.png\n\n", FormatError,
     "images.txt:1: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME' (10 fields), got 9"),
    ("images.txt", "1 1 0 0 0 0 zero 0 1 frame_000.png\n\n", FormatError, "images.txt:1: expected numbers, got"),
    ("images.txt", "1 1 0 0 0 0 0 inf 1 frame_000.png\n\n", FormatError,
     "images.txt:1 [TX TY TZ]: translation contains NaN or inf"),
    ("images.txt", "one 1 0 0 0 0 0 0 1 frame_000.png\n\n", FormatError,
     "images.txt:1 [IMAGE_ID]: expected an integer, got 'one'"),
    ("images.txt", f"{GOOD_IMAGE}\n2 1 0 0 0 0 0 0 1 frame_001.png\n", FormatError,
     "images.txt:2 [POINTS2D]: expected the 2D points of the image on line 1 (X Y POINT3D_ID triples), got 10"),
    ("images.txt", f"{GOOD_IMAGE}\n\n{GOOD_IMAGE.replace('1 1', '2 1', 1)}\n\n", FormatError,
     "images.txt:3 [NAME]: image name 'frame_000.png' is listed twice (image ids 1 and 2)"),
    ("images.txt", "# only comments\n", FormatError, "images.txt: lists no images"),
    ("images.txt", "1 1 0 0 0 0 0 0 1 missing.png\n\n", MissingDataError,
     "missing.png: image file is missing (NAME of image 1 in "),
    ("cameras.txt", "1 OPENCV_FISHEYE 32 24 30 31 16 12 0 0 0 0\n", FormatError,
     "cameras.txt:1 [MODEL]: camera 1: model OPENCV_FISHEYE is not supported (this reader takes SIMPLE_PINHOLE, "
     "PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV)"),
    ("cameras.txt", "1 PINHOLE 32 24 30 31 16\n", FormatError,
     "cameras.txt:1 [PARAMS]: camera 1: a PINHOLE camera has 4 parameters (fx fy cx cy), got 3"),
    ("cameras.txt", "1 PINHOLE 32 24 -30 31 16 12\n", FormatError,
     "cameras.txt:1 [PARAMS]: camera 1: expected finite parameters and positive focal lengths"),
    ("cameras.txt", "1 PINHOLE 32\n", FormatError,
     "cameras.txt:1: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]', got 3 values"),
    ("cameras.txt", "1 PINHOLE 32.5 24 30 31 16 12\n", FormatError,
     "cameras.txt:1 [WIDTH]: expected an integer, got '32.5'"),
    ("cameras.txt", "1 PINHOLE 32 24 30 31 16 12\n1 PINHOLE 32 24 30 31 16 12\n", FormatError,
     "cameras.txt:2 [CAMERA_ID]: camera 1 is defined twice"),
])
def test_malformed_text_model(tmp_path, file, text, error, message):
    make_project(tmp_path)
    (tmp_path / "sparse" / "0" / file).write_text(text)
    with pytest.raises(error) as exc:
        open_sequence(tmp_path)
    assert message in str(exc.value)
    if error is MissingDataError:  # the image is named, and the line of the model that lists it
        assert str(exc.value).startswith(str(tmp_path / "images" / "missing.png"))
        assert str(exc.value).endswith(f"{tmp_path / 'sparse' / '0' / 'images.txt'}:1)")
    else:
        assert str(exc.value).startswith(str(tmp_path / "sparse" / "0" / file))


def _one_image(q=(1.0, 0.0, 0.0, 0.0), name="frame_000.png"):
    return [(1, q, (0.0, 0.0, 0.0), 1, name, [(1.0, 2.0, 3)])]


@pytest.mark.parametrize("file, data, message", [
    ("cameras.bin", struct.pack("<QiiQQ", 1, 1, 5, W, H) + struct.pack("<8d", 30, 31, 16, 12, 0, 0, 0, 0),
     "cameras.bin [camera 1 model_id]: camera 1: model OPENCV_FISHEYE (model_id 5) is not supported"),
    ("cameras.bin", struct.pack("<QiiQQ", 1, 1, 42, W, H), "cameras.bin [camera 1 model_id]: camera 1: model_id 42 "
     "(no COLMAP camera model has it) is not supported"),
    ("cameras.bin", cameras_bin([PINHOLE])[:-8], "cameras.bin [camera 1 params]: file ends at byte"),
    ("cameras.bin", cameras_bin([PINHOLE]) + b"\0\0", "cameras.bin [count]: 2 bytes after the last entry"),
    ("images.bin", images_bin(_one_image(q=(0.5, 0.5, 0.5, 0.1))),
     "images.bin [image 1 qvec]: quaternion is not unit length (norm 0.8718)"),
    ("images.bin", images_bin(_one_image())[:-10], "images.bin [image 1 points2D]: file ends at byte"),
    ("images.bin", images_bin(_one_image())[:80], "images.bin [image 1 name]: file ends inside a name"),
    ("images.bin", struct.pack("<Q", 2) + images_bin(_one_image())[8:],
     "images.bin [image 2 of 2]: file ends at byte"),
])
def test_malformed_binary_model(tmp_path, file, data, message):
    make_project(tmp_path, "binary")
    (tmp_path / "sparse" / "0" / file).write_bytes(data)
    with pytest.raises(FormatError) as exc:
        open_sequence(tmp_path)
    assert message in str(exc.value)
    assert str(exc.value).startswith(str(tmp_path / "sparse" / "0" / file))
