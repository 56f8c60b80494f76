"""Microsoft 7-Scenes: ``<scene>/seq-XX/frame-XXXXXX.{color.png,pose.txt}`` plus split files.

- ``frame-XXXXXX.pose.txt``: a 4x4 camera-to-world matrix (``T_world_cam``, OpenCV camera axes,
  metres), whitespace- or tab-separated rows. ``.color.png`` is the original image; ``.color.jpg`` is
  accepted too.
- ``frame-XXXXXX.depth.png`` (optional): 16-bit z-depth in millimetres, 0 and 65535 = no measurement. It becomes
  ``Frame.depth_m`` (metres, 0 = none); a frame without the file has ``depth_m = None``. 7-Scenes does not register
  depth to colour (the Kinect's two cameras sit a few centimetres apart), so depth is a few pixels off the colour
  image; the same intrinsics serve for both. Decoding it costs more than decoding a JPEG colour image of the same
  size: ``depth=False`` skips it.
- ``TrainSplit.txt`` / ``TestSplit.txt``: one ``sequenceN`` line per sequence (``sequence2`` is ``seq-02``).
- Intrinsics are not shipped; the standard values fx = fy = 585, cx = 320, cy = 240 (640x480) are used,
  scaled to the actual image size if the images were resized.
- No timestamps: frame ``i`` is stamped ``i / rate_hz`` (the Kinect's nominal 30 Hz). No odometry:
  increments of consecutive ground-truth poses plus noise (``sequences.odometry``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ._common import DEFAULT_ODOMETRY_NOISE, OptionError, PosedImage, PosedImageSequence, parse_floats, read_text
from .base import Intrinsics
from .errors import FormatError, MissingDataError
from .geometry import check_pose
from .odometry import OdometryNoise

SEQ_DIR = re.compile(r"^seq-(\d+)$")
POSE_FILE = re.compile(r"^frame-(\d+)\.pose\.txt$")
SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
SPLIT_LINE = re.compile(r"^sequence(\d+)$")
# The standard 7-Scenes calibration (the dataset does not ship one), for 640x480 images.
DEFAULT_INTRINSICS = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480)


def is_sevenscenes(path: Path) -> bool:
    """A scene folder holding ``seq-XX`` folders of pose files, or one such ``seq-XX`` folder."""
    if not path.is_dir():
        return False
    if SEQ_DIR.match(path.name) and any(path.glob("frame-*.pose.txt")):
        return True
    return any(SEQ_DIR.match(p.name) and p.is_dir() and any(p.glob("frame-*.pose.txt"))
               for p in path.iterdir())


def read_pose_file(path: Path) -> np.ndarray:
    """A 4x4 ``T_world_cam`` text file (4 rows of 4 numbers)."""
    rows = []
    for n, line in enumerate(read_text(path).splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != 4:
            raise FormatError(path, f"expected 4 numbers per row of the 4x4 pose, got {len(tokens)}", line=n)
        rows.append(parse_floats(tokens, path, n))
    if len(rows) != 4:
        raise FormatError(path, f"expected 4 rows of 4 numbers (a 4x4 pose), got {len(rows)} rows")
    return check_pose(np.array(rows), path)


def read_split(root: Path, split: str) -> list[str]:
    """Sequence folder names (``seq-XX``) listed in a split file."""
    if split not in SPLIT_FILES:
        raise OptionError(f"{root}: split must be one of {sorted(SPLIT_FILES)} or None, got {split!r}")
    path = root / SPLIT_FILES[split]
    names = []
    for n, line in enumerate(read_text(path).splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        m = SPLIT_LINE.match(line)
        if m is None:
            raise FormatError(path, f"expected a line like 'sequence1', got {line!r}", line=n)
        names.append(f"seq-{int(m.group(1)):02d}")
    if not names:
        raise FormatError(path, "lists no sequences")
    return names


def _sequence_frames(seq_dir: Path, depth: bool) -> list[PosedImage]:
    pose_files = sorted((int(m.group(1)), p) for p in seq_dir.iterdir() if (m := POSE_FILE.match(p.name)))
    if not pose_files:
        raise MissingDataError(f"{seq_dir}: no frame-XXXXXX.pose.txt files")
    frames = []
    for _, pose_path in pose_files:
        stem = pose_path.name[: -len(".pose.txt")]
        candidates = [seq_dir / f"{stem}.color.png", seq_dir / f"{stem}.color.jpg"]
        image = next((c for c in candidates if c.exists()), None)
        if image is None:
            raise MissingDataError(f"{candidates[0]}: image file is missing (nor is there a .color.jpg)")
        depth_path = seq_dir / f"{stem}.depth.png"
        frames.append(PosedImage(image, read_pose_file(pose_path), seq_dir.name,
                                 depth_path if depth and depth_path.exists() else None))
    return frames


class SevenScenesSequence(PosedImageSequence):
    """A 7-Scenes scene (all its ``seq-XX`` folders, or those of one split) or one ``seq-XX`` folder.

    ``split``: None for every sequence in the folder (in order), ``"train"`` / ``"test"`` for those listed
    in TrainSplit.txt / TestSplit.txt. ``intrinsics``: override the standard calibration. ``depth``: read the
    ``.depth.png`` beside each colour image into ``Frame.depth_m`` (where there is one).
    ``odometry_noise``: None for exact increments. ``odometry_seed`` seeds the noise.
    """

    format = "7scenes"

    def __init__(self, path: str | Path, *, split: str | None = None, rate_hz: float = 30.0,
                 intrinsics: Intrinsics | None = None,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0,
                 depth: bool = True):
        path = Path(path)
        if not path.is_dir():
            raise MissingDataError(f"{path}: not a folder")
        if not isinstance(depth, bool):
            raise OptionError(f"{path}: option depth: expected true or false, got {depth!r}")
        if SEQ_DIR.match(path.name) and any(path.glob("frame-*.pose.txt")):
            if split is not None:
                raise OptionError(f"{path} is one sequence folder; split={split!r} applies to a scene folder")
            root, seq_names, name = path.parent, [path.name], f"{path.parent.name}/{path.name}"
        else:
            root = path
            present = sorted((p.name for p in path.iterdir() if SEQ_DIR.match(p.name) and p.is_dir()),
                             key=lambda s: int(s[4:]))
            seq_names = present if split is None else read_split(path, split)
            name = path.name if split is None else f"{path.name}/{split}"
        frames: list[PosedImage] = []
        for s in seq_names:
            if not (root / s).is_dir():
                raise MissingDataError(f"{root / s}: sequence folder is missing (listed in the split file)")
            frames.extend(_sequence_frames(root / s, depth))
        super().__init__(frames, name=name, format=self.format, intrinsics=intrinsics, rate_hz=rate_hz,
                         odometry_noise=odometry_noise, odometry_seed=odometry_seed,
                         info={"root": str(root), "split": split or "all",
                               "depth": f"{sum(f.depth_path is not None for f in frames)} of {len(frames)} frames"})

    def default_intrinsics(self, width: int, height: int) -> Intrinsics:
        return DEFAULT_INTRINSICS.scaled(width, height)
