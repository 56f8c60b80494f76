"""Shared by the format tests: the real-data location, tiny fixtures in each layout, an in-memory sequence."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sequences.base import Frame, Intrinsics, Sequence
from sequences.cambridge import cambridge_line_from_T
from sequences.geometry import make_T, quat_wxyz_from_R

# CI clones the repo with shared/ beside it; here the repo is /work/main and the data /work/shared/data.
SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
KITCHEN = SHARED_DATA / "7scenes" / "redkitchen"
CASTLE = SHARED_DATA / "cambridge" / "Castle"

W, H = 32, 24


def require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real fixture {path} is absent (expected shared/data beside the repository clone)")
    return path


def tiny_image(k: int) -> np.ndarray:
    """A 32x24 RGB image, different for each k, with a pure-red top-left block (to catch BGR/RGB swaps)."""
    rng = np.random.default_rng(k)
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.stack([xx * 255 // (W - 1), yy * 255 // (H - 1), np.full_like(xx, 40 * (k % 6))], axis=2)
    for _ in range(3):  # a few flat blocks so that frames differ in structure, not only in colour
        x, y = rng.integers(0, W - 8), rng.integers(0, H - 8)
        img[y:y + 8, x:x + 8] = rng.integers(0, 256, 3)
    img = img.astype(np.uint8)
    img[:4, :4] = (255, 0, 0)
    return img


def write_image(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # OpenCV writes BGR channel order: swap so the file holds the RGB content asked for.
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def smooth_poses(n: int, seed: int = 0) -> np.ndarray:
    """Camera-to-world poses a few centimetres and degrees apart, valid rotations."""
    rng = np.random.default_rng(seed)
    poses, T = [], make_T(Rotation.from_rotvec(rng.normal(0, 1, 3)).as_matrix(), rng.normal(0, 1, 3))
    for _ in range(n):
        poses.append(T.copy())
        T = T @ make_T(Rotation.from_rotvec(rng.normal(0, 0.03, 3)).as_matrix(), rng.normal(0, 0.02, 3))
    return np.stack(poses)


def matrix_text(T: np.ndarray) -> str:
    return "".join("\t".join(f"{v:.10e}" for v in row) + "\t\n" for row in T)


class MemorySequence(Sequence):
    """Frames held in memory (a stand-in source for writer tests)."""

    format = "memory"

    def __init__(self, frames: list[Frame], name: str = "memory"):
        self.frames, self.name = frames, name

    @property
    def intrinsics(self) -> Intrinsics:
        return self.frames[0].intrinsics

    def __len__(self) -> int:
        return len(self.frames)

    def _load(self, i: int) -> Frame:
        return self.frames[i]

    @property
    def poses_N44(self) -> np.ndarray:
        return np.stack([f.T_world_cam for f in self.frames])

    @property
    def timestamps_N(self) -> np.ndarray:
        return np.array([f.timestamp for f in self.frames])

    @property
    def kidnapped_N(self) -> np.ndarray:
        return np.array([f.kidnapped for f in self.frames])

    def info(self) -> dict:
        return {"note": "in-memory test sequence"}


def subset(seq: Sequence, n: int) -> MemorySequence:
    """The first ``n`` frames of ``seq``, loaded."""
    return MemorySequence([seq[i] for i in range(n)], name=f"{seq.name}[:{n}]")


# ---- tiny fixtures in each dataset's real layout ------------------------------------------------------
def make_sevenscenes(root, frames=None, ext="png", seed=0):
    frames = frames or {"seq-01": 3, "seq-02": 2}
    poses = {}
    for s, (name, n) in enumerate(frames.items()):
        poses[name] = smooth_poses(n, seed=seed + s)
        for i in range(n):
            write_image(root / name / f"frame-{i:06d}.color.{ext}", tiny_image(10 * s + i))
            (root / name / f"frame-{i:06d}.pose.txt").write_text(matrix_text(poses[name][i]))
    (root / "TrainSplit.txt").write_text("sequence1\n")
    (root / "TestSplit.txt").write_text("sequence2\n")
    return poses


CAMBRIDGE_HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"


def make_cambridge(root, n_train=3, n_test=2, intrinsics=True):
    poses = smooth_poses(n_train + n_test)
    lines = []
    for i, T in enumerate(poses):
        write_image(root / "seq1" / f"frame{i:05d}.png", tiny_image(i))
        c, q = cambridge_line_from_T(T)
        lines.append(f"seq1/frame{i:05d}.png " + " ".join(f"{v:.9f}" for v in [*c, *q]) + "\n")
    (root / "dataset_train.txt").write_text(CAMBRIDGE_HEADER + "".join(lines[:n_train]))
    (root / "dataset_test.txt").write_text(CAMBRIDGE_HEADER + "".join(lines[n_train:]))
    if intrinsics:
        (root / "intrinsics.txt").write_text(f"fx fy cx cy w h\n30.0 31.0 16.5 12.5 {W} {H}\n")
    return poses


CAMERA_YAML = f"""image_width: {W}
image_height: {H}
camera_name: kinect
camera_matrix:
  rows: 3
  cols: 3
  data: [28.5, 0, 15.5, 0, 29.0, 11.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.01, -0.02, 0, 0, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [28.5, 0, 15.5, 0, 0, 29.0, 11.5, 0, 0, 0, 1, 0]
"""


def pose_lines(seq_id, poses):
    out = []
    for i, T in enumerate(poses):
        q = quat_wxyz_from_R(T[:3, :3])
        out.append(", ".join([str(seq_id), str(i), *(f"{v:.10f}" for v in [*q, *T[:3, 3]])]) + "\n")
    return "".join(out)


def make_ambiguous(dataset, scene="blue_chairs"):
    """train/seq00 (3 frames, poses inside the seq folder), test/seq01 (2 frames, poses beside it)."""
    (dataset / "camera.yaml").parent.mkdir(parents=True, exist_ok=True)
    (dataset / "camera.yaml").write_text(CAMERA_YAML)
    root = dataset / scene
    poses = {"train": smooth_poses(3, seed=1), "test": smooth_poses(2, seed=2)}
    for split, seq, where in (("train", "seq00", "inside"), ("test", "seq01", "beside")):
        seq_dir = root / split / seq
        for i in range(len(poses[split])):
            write_image(seq_dir / "rgb_matched" / f"frame-color-{i:04d}.png", tiny_image(i + 10 * (split == "test")))
        pose_file = (seq_dir if where == "inside" else seq_dir.parent) / f"poses_{seq}.txt"
        pose_file.write_text(pose_lines(int(seq[3:]), poses[split]))
    return root, poses


def assert_camera_at_123_looking_along_world_x(T: np.ndarray) -> None:
    """The hand-computed camera of the mapping-tool tests: centre (1, 2, 3), optical axis along world +x, image
    down along world -z, image right along world -y (OpenCV camera axes)."""
    assert np.allclose(T[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # optical axis (OpenCV +z) -> world +x
    assert np.allclose(T[:3, :3] @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # image down -> world down
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # image right -> world -y
    assert np.allclose(T[:3, 3], [1, 2, 3], atol=1e-12)
    assert np.allclose(T @ [0, 0, 2, 1], [3, 2, 3, 1], atol=1e-12)  # 2 m ahead of the camera
