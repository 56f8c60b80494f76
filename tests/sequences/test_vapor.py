import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sequences.base import Intrinsics
from sequences.errors import FormatError, MissingDataError, SequenceError, UnknownFormatError
from sequences.factory import detect_format, open_sequence
from sequences.geometry import make_T
from sequences.vapor import VaporSequence
from tests.sequences._helpers import H, W, tiny_image, write_image

INTRINSICS = Intrinsics(30.0, 30.0, 15.5, 11.5, W, H)
HEADER = "# seq image tx ty tz qw qx qy qz\n"


def row(seq_id, image, T) -> str:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()  # scipy gives x y z w; the file wants w x y z
    return " ".join([str(seq_id), str(image), *(f"{v:.17g}" for v in [*T[:3, 3], w, x, y, z])]) + "\n"


def make_vapor(root, ext="png"):
    """Six frames in two sequences: seq 1 lists its images by index (0 -> images/000000.png), seq "lab" by stem.

    poses.txt: a comment on line 1, seq 1 on lines 2-4, a blank line 5, seq "lab" on lines 6-8.
    """
    rng = np.random.default_rng(7)
    rots = Rotation.from_quat(rng.normal(size=(6, 4))).as_matrix()  # normalised Gaussian: uniform rotations
    poses = make_T(rots, rng.normal(0, 2, (6, 3)))
    for k in range(6):
        write_image(root / "images" / f"{k:06d}.{ext}", tiny_image(k))
    text = HEADER + "".join(row(1, k, poses[k]) for k in range(3)) + "\n"
    text += "".join(row("lab", f"{k:06d}", poses[k]) for k in range(3, 6))
    (root / "poses.txt").write_text(text)
    return root, poses


def test_round_trip(tmp_path):
    root, poses = make_vapor(tmp_path / "ceiling")
    seq = VaporSequence(root, intrinsics=INTRINSICS, odometry_noise=None)
    assert len(seq) == 6 and seq.format == "vapor" and seq.name == "ceiling"
    assert np.abs(seq.poses_N44 - poses).max() < 1e-9
    R = seq.poses_N44[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(R), 1)
    for k in range(6):
        frame = seq[k]
        assert np.array_equal(frame.image, tiny_image(k))  # PNG: exact pixels, RGB order kept
        assert np.abs(frame.T_world_cam - poses[k]).max() < 1e-9
        assert frame.timestamp == pytest.approx(k / 10.0)  # no times in the format: 10 Hz by default
    assert [seq[k].flags["segment"] for k in range(6)] == ["1", "1", "1", "lab", "lab", "lab"]
    # Odometry: exact increments within a sequence, none where a new one starts.
    odometry = seq.odometry()
    assert odometry[0] is None and odometry[3] is None
    assert np.allclose(odometry[1], np.linalg.inv(poses[0]) @ poses[1], atol=1e-9)
    assert np.allclose(odometry[5], np.linalg.inv(poses[4]) @ poses[5], atol=1e-9)
    assert seq.info()["seqs_in_file"] == {"1": 3, "lab": 3}
    assert np.allclose(VaporSequence(root, rate_hz=4).timestamps_N, np.arange(6) / 4)


def test_jpg_images(tmp_path):
    root, _ = make_vapor(tmp_path, ext="jpg")
    image = VaporSequence(root, intrinsics=INTRINSICS)[4].image
    assert image.shape == (H, W, 3) and np.abs(image.astype(int) - tiny_image(4)).mean() < 10  # lossy


def test_quaternion_is_w_first(tmp_path):
    write_image(tmp_path / "images" / "000000.png", tiny_image(0))
    c = np.sqrt(0.5)
    (tmp_path / "poses.txt").write_text(f"0 0 1 2 3 {c} 0 0 {c}\n")  # w x y z: 90 degrees about z
    T = VaporSequence(tmp_path).poses_N44[0]
    assert np.allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    assert np.array_equal(T[:3, 3], [1, 2, 3])
    # Read as x y z w, the same numbers would be 90 degrees about x: the check tells the orders apart.
    assert not np.allclose(T[:3, :3], Rotation.from_quat([c, 0, 0, c]).as_matrix(), atol=1e-3)


def test_near_unit_quaternion_is_normalised(tmp_path):
    write_image(tmp_path / "images" / "000000.png", tiny_image(0))
    (tmp_path / "poses.txt").write_text("0 0 1 2 3 1.0008 0 0 0\n")
    assert np.allclose(VaporSequence(tmp_path).poses_N44[0], make_T(np.eye(3), [1, 2, 3]), atol=1e-15)


def test_detection(tmp_path):
    root, poses = make_vapor(tmp_path / "ceiling")
    assert detect_format(root) == "vapor" and detect_format(root / "poses.txt") == "vapor"
    seq = open_sequence(root / "poses.txt", intrinsics=INTRINSICS.to_dict(), seq="lab", rate_hz=5)
    assert type(seq) is VaporSequence and len(seq) == 3 and seq.timestamps_N[1] == 0.2
    assert np.array_equal(seq[0].image, tiny_image(3))
    with pytest.raises(SequenceError, match=r"the vapor reader takes no option split \(it takes: seq, "):
        open_sequence(root, split="test")
    (tmp_path / "no_images").mkdir()
    (tmp_path / "no_images" / "poses.txt").write_text(row(1, 0, poses[0]))
    with pytest.raises(UnknownFormatError, match="poses.txt beside images/"):
        detect_format(tmp_path / "no_images")


def test_seq_option(tmp_path):
    root, poses = make_vapor(tmp_path / "ceiling")
    for wanted in (1, "1", "01"):
        one = VaporSequence(root, seq=wanted, odometry_noise=None)
        assert len(one) == 3 and one.name == "ceiling/1" and np.abs(one.poses_N44 - poses[:3]).max() < 1e-9
    lab = VaporSequence(root, seq="lab", odometry_noise=None)
    assert np.abs(lab.poses_N44 - poses[3:]).max() < 1e-9 and lab.odometry()[0] is None
    assert lab.info()["seq"] == "lab"
    with pytest.raises(SequenceError, match=r"option seq: no sequence '7' in .*poses.txt \(it has: 1, lab\)"):
        VaporSequence(root, seq=7)
    with pytest.raises(SequenceError, match="option seq: expected a sequence id"):
        open_sequence(root, seq=True)


def test_without_intrinsics(tmp_path):
    root, poses = make_vapor(tmp_path / "ceiling")
    seq = open_sequence(root)
    assert len(seq) == 6 and np.abs(seq.poses_N44 - poses).max() < 1e-9  # poses need no calibration
    assert seq.info()["intrinsics_source"].startswith("none")
    with pytest.raises(MissingDataError, match=f"^{re.escape(str(root))}: VaPoR data carries no camera calibration"):
        _ = seq.intrinsics
    with pytest.raises(MissingDataError, match="carries no camera calibration"):
        _ = seq[0]


@pytest.mark.parametrize("line, message", [
    ("1 1 1 2 3 1 0 0\n", "expected 'seq image tx ty tz qw qx qy qz' (9 values), got 8"),
    ("lab 000004 1 x 3 1 0 0 0\n", "[ty]: expected a number, got 'x'"),
    ("lab 000004 1 2 nan 1 0 0 0\n", "[tz]: expected a finite number, got 'nan'"),
    ("lab 000004 1 2 3 inf 0 0 0\n", "[qw]: expected a finite number, got 'inf'"),
    ("lab 000004 1 2 3 1.01 0 0 0\n", "[qw qx qy qz]: quaternion has norm 1.01; expected unit length"),
    ("lab 000004 1 2 3 0 0 0 0\n", "[qw qx qy qz]: quaternion has norm 0;"),
    ("lab 99 1 2 3 1 0 0 0\n", "[image]: no image file images/99{.jpg,.png} or images/000099{.jpg,.png}"),
    ("lab 0 1 2 3 1 0 0 0\n", "[image]: image 000000.png is already listed on line 2"),
])
def test_bad_rows(tmp_path, line, message):
    root, _ = make_vapor(tmp_path)
    path = root / "poses.txt"
    lines = path.read_text().splitlines(keepends=True)
    lines[6] = line  # line 7 of the file
    path.write_text("".join(lines))
    with pytest.raises(FormatError) as exc:
        VaporSequence(root)
    assert exc.value.path == path and exc.value.line == 7
    assert str(exc.value).startswith(f"{path}:7") and message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_bad_files(tmp_path):
    root, _ = make_vapor(tmp_path)
    write_image(root / "images" / "000003.jpg", tiny_image(3))  # beside 000003.png
    with pytest.raises(FormatError, match=r"poses.txt:6 \[image\]: '000003' names several images"):
        VaporSequence(root)
    (root / "poses.txt").write_text(HEADER)
    with pytest.raises(FormatError, match="poses.txt: holds no poses"):
        VaporSequence(root)
    (root / "poses.txt").unlink()
    with pytest.raises(MissingDataError, match="poses.txt: file is missing"):
        VaporSequence(root)


def test_reloc_info_reports_no_calibration(tmp_path, capsys):
    from reloc.cli import main

    root, _ = make_vapor(tmp_path / "ceiling")
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "format: vapor" in out and "intrinsics: none" in out
