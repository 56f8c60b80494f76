"""Ambiguous Relocalization (Deng et al., "Deep Bingham Networks", IJCV 2022; data by Bui et al.).

Layout of one scene (``blue_chairs``, ``meeting_table``, ``staircase``, ...)::

    <dataset>/camera.yaml                       camera calibration, optional (may also sit in the scene folder)
    <dataset>/<scene>/{train,test}/seqXX/rgb_matched/frame-color-XXXX.png
    <dataset>/<scene>/{train,test}/seqXX/poses_seqXX.txt

``poses_seqXX.txt`` has one comma-separated line per image: ``seq_id, frame_id, qw, qx, qy, qz, tx, ty,
tz``, the camera-to-world pose (quaternion w first, translation in metres). The authors' loader reads
it from inside the sequence folder (``<seq_dir>/poses_<seq>.txt``); a copy beside the sequence folder
(in the split folder) is accepted too. Line ``k`` belongs to image ``frame-color-{frame_id}``.

The path may be the scene folder, one split folder or one sequence folder. No timestamps: frame ``i``
is stamped ``i / rate_hz`` (nominal 30 Hz). Odometry: increments of ground truth plus noise, never
across sequences.

``camera.yaml`` is a ROS camera-info YAML or an OpenCV FileStorage YAML (``%YAML:1.0``, ``!!opencv-matrix``
nodes); lens distortion in it is reported by ``info()`` but not undone. Without it (and without
``intrinsics=``) the sequence still opens: poses, timestamps and odometry read as usual, ``info()`` says
the calibration is missing, and what needs it (``intrinsics``, loading a frame) raises MissingDataError.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import yaml

from ._common import DEFAULT_ODOMETRY_NOISE, OptionError, PosedImage, PosedImageSequence, parse_floats, read_text
from .base import Intrinsics
from .errors import FormatError, MissingDataError
from .geometry import T_from_quat_wxyz, check_pose, check_quat
from .odometry import OdometryNoise

SPLITS = ("train", "test")
SEQ_DIR = re.compile(r"^seq(\d+)$")
IMAGE_FILE = re.compile(r"^frame-color-(\d+)\.(png|jpg)$")
IMAGE_DIR = "rgb_matched"


def _is_seq_dir(p: Path) -> bool:
    return SEQ_DIR.match(p.name) is not None and (p / IMAGE_DIR).is_dir()


def _is_split_dir(p: Path) -> bool:
    return p.is_dir() and any(_is_seq_dir(c) for c in p.iterdir() if c.is_dir())


def is_ambiguous(path: Path) -> bool:
    """A scene folder (with train/ or test/), a split folder, or one ``seqXX`` folder."""
    if not path.is_dir():
        return False
    return _is_seq_dir(path) or any(_is_split_dir(path / s) for s in SPLITS) or (
        path.name in SPLITS and _is_split_dir(path))


class _CameraYamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also reads OpenCV's ``!!opencv-matrix`` nodes, as their plain mapping."""


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    if not isinstance(node, yaml.MappingNode):
        raise yaml.constructor.ConstructorError(None, None, "expected !!opencv-matrix to hold rows, cols, dt, data",
                                                node.start_mark)
    return loader.construct_mapping(node, deep=True)


# "!!opencv-matrix" is the secondary handle "!!" expanded to YAML's own tag prefix.
_CameraYamlLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)


def read_camera_yaml(path: Path) -> tuple[Intrinsics, dict]:
    """Intrinsics from a ROS camera-info or OpenCV FileStorage YAML, plus its distortion fields (reported,
    not applied)."""
    text = read_text(path)
    if text.startswith("%YAML"):  # OpenCV FileStorage writes a "%YAML:1.0" directive PyYAML rejects
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        doc = yaml.load(text, Loader=_CameraYamlLoader)  # a SafeLoader: no arbitrary objects
    except yaml.YAMLError as exc:
        raise FormatError(path, f"not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise FormatError(path, "expected a mapping of camera-info fields")

    def need(key):
        if key not in doc:
            raise FormatError(path, "missing", field=key)
        return doc[key]

    matrix = need("camera_matrix")
    data = matrix.get("data") if isinstance(matrix, dict) else None
    if isinstance(matrix, dict) and (matrix.get("rows", 3), matrix.get("cols", 3)) != (3, 3):
        raise FormatError(path, f"expected a 3x3 matrix, got rows {matrix.get('rows', 3)}, cols "
                          f"{matrix.get('cols', 3)}", field="camera_matrix")
    if not isinstance(data, list) or len(data) != 9:
        raise FormatError(path, "expected 9 numbers (3x3, row-major)", field="camera_matrix.data")
    try:
        K = np.array(data, dtype=float).reshape(3, 3)
        width, height = int(need("image_width")), int(need("image_height"))
    except (TypeError, ValueError):
        raise FormatError(path, "expected numbers", field="camera_matrix / image_width / image_height") from None
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or width < 1 or height < 1:
        raise FormatError(path, f"unusable calibration fx={K[0, 0]}, fy={K[1, 1]}, size {width}x{height}",
                          field="camera_matrix")
    coefficients = doc.get("distortion_coefficients")
    distortion = {"model": doc.get("distortion_model"),
                  "coefficients": coefficients.get("data") if isinstance(coefficients, dict) else coefficients}
    return Intrinsics(*(float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])), width, height), distortion


def read_poses_file(path: Path) -> dict[int, np.ndarray]:
    """``frame_id -> T_world_cam`` from a ``poses_seqXX.txt`` file."""
    poses: dict[int, np.ndarray] = {}
    for n, line in enumerate(read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        tokens = [t.strip() for t in line.split(",")]
        if len(tokens) != 9:
            raise FormatError(path, "expected 'seq_id, frame_id, qw, qx, qy, qz, tx, ty, tz' (9 values), "
                              f"got {len(tokens)}", line=n)
        values = parse_floats(tokens, path, n)
        frame_id = values[1]
        if not (np.isfinite(frame_id) and frame_id == int(frame_id)):
            raise FormatError(path, f"frame_id must be an integer, got {tokens[1]!r}", line=n, field="frame_id")
        q = check_quat(values[2:6], path, line=n)
        T = check_pose(T_from_quat_wxyz(q, values[6:9]), path, line=n)
        if int(frame_id) in poses:
            raise FormatError(path, f"frame_id {int(frame_id)} appears twice", line=n, field="frame_id")
        poses[int(frame_id)] = T
    if not poses:
        raise FormatError(path, "holds no poses")
    return poses


def _sequence_frames(seq_dir: Path) -> list[PosedImage]:
    candidates = [seq_dir / f"poses_{seq_dir.name}.txt", seq_dir.parent / f"poses_{seq_dir.name}.txt"]
    pose_path = next((c for c in candidates if c.is_file()), None)
    if pose_path is None:
        raise MissingDataError(f"{candidates[0]}: pose file is missing (nor is it beside the folder, "
                               f"{candidates[1]})")
    poses = read_poses_file(pose_path)
    images = {int(m.group(1)): p for p in (seq_dir / IMAGE_DIR).iterdir() if (m := IMAGE_FILE.match(p.name))}
    frames = []
    for frame_id in sorted(poses):
        if frame_id not in images:
            raise MissingDataError(f"{seq_dir / IMAGE_DIR / f'frame-color-{frame_id:04d}.png'}: image file is "
                                   f"missing (frame_id {frame_id} of {pose_path})")
        frames.append(PosedImage(images[frame_id], poses[frame_id], f"{seq_dir.parent.name}/{seq_dir.name}"))
    return frames


def _find_camera_yaml(path: Path, levels: int) -> Path | None:
    """camera.yaml in ``path`` or up to ``levels`` folders above it (the dataset root)."""
    for p in [path, *path.parents][: levels + 1]:
        if (p / "camera.yaml").is_file():
            return p / "camera.yaml"
    return None


def _seq_dirs(split_dir: Path) -> list[Path]:
    return sorted((p for p in split_dir.iterdir() if p.is_dir() and _is_seq_dir(p)),
                  key=lambda p: int(SEQ_DIR.match(p.name).group(1)))


class AmbiguousRelocSequence(PosedImageSequence):
    """One Ambiguous Relocalization scene, split or sequence.

    ``split``: for a scene folder, "train", "test", or None for both (train first).
    ``intrinsics``: override camera.yaml (frames cannot be loaded without one or the other).
    """

    format = "ambiguous"

    def __init__(self, path: str | Path, *, split: str | None = None, rate_hz: float = 30.0,
                 intrinsics: Intrinsics | None = None,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0):
        path = Path(path)
        if split is not None and split not in SPLITS:
            raise OptionError(f"{path}: split must be one of {list(SPLITS)} or None, got {split!r}")
        if _is_seq_dir(path) or (path.name in SPLITS and _is_split_dir(path)):
            if split is not None:
                raise OptionError(f"{path}: split={split!r} applies to a scene folder, not to this one")
            seq_dirs = [path] if _is_seq_dir(path) else _seq_dirs(path)
            scene_dir = path.parent.parent if _is_seq_dir(path) else path.parent
            name = f"{scene_dir.name}/{path.relative_to(scene_dir)}"
        else:
            scene_dir = path
            splits = [split] if split is not None else [s for s in SPLITS if (path / s).is_dir()]
            for s in splits:
                if not _is_split_dir(path / s):
                    raise MissingDataError(f"{path / s}: no seqXX/{IMAGE_DIR}/ folders")
            seq_dirs = [d for s in splits for d in _seq_dirs(path / s)]
            name = path.name if split is None else f"{path.name}/{split}"
        if not seq_dirs:
            raise MissingDataError(f"{path}: no {{train,test}}/seqXX/{IMAGE_DIR}/ folders")
        frames = [f for d in seq_dirs for f in _sequence_frames(d)]
        info = {"root": str(scene_dir), "split": split or "all", "intrinsics_source": "given by the caller"}
        # Where a missing calibration is expected: the dataset root (the scene's parent).
        self._camera_yaml = scene_dir.parent / "camera.yaml"
        if intrinsics is None:
            # Searched from the first sequence folder up to the dataset root; nearer copies win.
            cam_path = _find_camera_yaml(seq_dirs[0], levels=len(seq_dirs[0].relative_to(scene_dir).parts) + 1)
            if cam_path is not None:
                intrinsics, distortion = read_camera_yaml(cam_path)
                info.update(intrinsics_source=str(cam_path), distortion=distortion)
            else:
                info["intrinsics_source"] = (f"none: no camera.yaml from {seq_dirs[0]} up to "
                                             f"{self._camera_yaml.parent}; pass intrinsics= to load frames")
        super().__init__(frames, name=name, format=self.format, intrinsics=intrinsics, rate_hz=rate_hz,
                         odometry_noise=odometry_noise, odometry_seed=odometry_seed, info=info)

    @property
    def intrinsics(self) -> Intrinsics:
        if self._intrinsics is None:
            raise MissingDataError(f"{self._camera_yaml}: camera calibration is missing "
                                   "(pass intrinsics= to override)")
        return self._intrinsics
