"""VaPoR's real ceiling sequences (Zangeneh et al. 2023), the real data behind the CVAE paper's ceiling scene.

Layout::

    <folder>/poses.txt             one row per image: ``seq image tx ty tz qw qx qy qz``
    <folder>/images/000123.jpg     (or ``.png``)

From the format's definition: a row is the camera-to-world pose ``T_world_cam``, translation ``tx ty tz``
in metres, quaternion ``qw qx qy qz`` with the scalar first; ``seq`` is a sequence id (an integer or a
name) and ``image`` the image's file stem or index: ``images/<image>.jpg`` or ``.png``, an integer also
matching its 6-digit zero-padded name (``123`` -> ``000123``). Lines starting with ``#`` and blank lines
are skipped.

Choices of this reader, not in the definition: values are separated by whitespace (commas are taken as
whitespace); integer ids are compared as integers (``007`` is sequence ``7``); a quaternion within 1e-3 of
unit length is normalised, one further off is refused; the camera is taken to use OpenCV axes (x right,
y down, z forward), as everywhere in this project; frames keep the file's order. No timestamps: frame
``i`` is stamped ``i / rate_hz`` (10 Hz unless told). No odometry: increments of consecutive ground-truth
poses plus noise, starting afresh wherever ``seq`` changes. No calibration: pass ``intrinsics=`` to load
frames (without it, poses, timestamps and odometry are readable and ``intrinsics`` raises).
"""

from __future__ import annotations

import math
import numbers
import re
from pathlib import Path

import numpy as np

from ._common import DEFAULT_ODOMETRY_NOISE, OptionError, PosedImage, PosedImageSequence, read_text
from .base import Intrinsics
from .errors import FormatError, MissingDataError
from .geometry import T_from_quat_wxyz
from .odometry import OdometryNoise

POSES_FILE = "poses.txt"
IMAGE_DIR = "images"
IMAGE_EXTS = (".jpg", ".png")
COLUMNS = ("seq", "image", "tx", "ty", "tz", "qw", "qx", "qy", "qz")
QUAT_NORM_TOL = 1e-3  # |norm - 1| up to this is rounding in the file (normalised); beyond, a broken row
_INTEGER = re.compile(r"^[+-]?\d+$")


def is_vapor(path: Path) -> bool:
    """A folder holding ``poses.txt`` and ``images/``, or that ``poses.txt`` itself."""
    folder = path.parent if path.is_file() and path.name == POSES_FILE else path
    return folder.is_dir() and (folder / POSES_FILE).is_file() and (folder / IMAGE_DIR).is_dir()


def seq_key(seq_id: str) -> str:
    """A sequence id as written in a row, as the reader keys it: integers without a plus sign or leading zeros."""
    return str(int(seq_id)) if _INTEGER.match(seq_id) else seq_id


def _image_file(token: str, files: dict[str, Path], path: Path, line: int) -> Path:
    """The one file of ``images/`` a row's ``image`` names (its stem, or an index's 6-digit name)."""
    stems = [token]
    if _INTEGER.match(token) and int(token) >= 0 and f"{int(token):06d}" != token:
        stems.append(f"{int(token):06d}")
    found = [files[s + ext] for s in stems for ext in IMAGE_EXTS if s + ext in files]
    if not found:
        tried = " or ".join(f"{IMAGE_DIR}/{s}{{{','.join(IMAGE_EXTS)}}}" for s in stems)
        raise FormatError(path, f"no image file {tried}", line=line, field="image")
    if len(found) > 1:
        raise FormatError(path, f"{token!r} names several images ({', '.join(p.name for p in found)}); "
                          "expected one", line=line, field="image")
    return found[0]


def _row_pose(tokens: list[str], path: Path, line: int) -> np.ndarray:
    """``T_world_cam`` from the numeric fields of one row (``tx ty tz qw qx qy qz``)."""
    values = []
    for name, token in zip(COLUMNS[2:], tokens[2:], strict=True):
        try:
            value = float(token)
        except ValueError:
            raise FormatError(path, f"expected a number, got {token!r}", line=line, field=name) from None
        if not math.isfinite(value):
            raise FormatError(path, f"expected a finite number, got {token!r}", line=line, field=name)
        values.append(value)
    t_3, q_wxyz = np.array(values[:3]), np.array(values[3:])
    norm = float(np.linalg.norm(q_wxyz))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise FormatError(path, f"quaternion has norm {norm:.6g}; expected unit length (within {QUAT_NORM_TOL:g})",
                          line=line, field="qw qx qy qz")
    # The file gives camera-to-world with w first, which is what T_from_quat_wxyz takes.
    return T_from_quat_wxyz(q_wxyz / norm, t_3)


def read_poses_file(path: Path, images_dir: Path) -> list[PosedImage]:
    """Every row of ``poses.txt`` as a posed image, in file order; its segment is the row's sequence id."""
    text = read_text(path)
    if not images_dir.is_dir():
        raise MissingDataError(f"{images_dir}: image folder is missing (beside {path.name})")
    files = {p.name: p for p in images_dir.iterdir() if p.suffix in IMAGE_EXTS}
    frames: list[PosedImage] = []
    listed: dict[Path, int] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = line.replace(",", " ").split()
        if len(tokens) != len(COLUMNS):
            raise FormatError(path, f"expected '{' '.join(COLUMNS)}' ({len(COLUMNS)} values), got {len(tokens)}",
                              line=n)
        T_world_cam = _row_pose(tokens, path, n)
        image = _image_file(tokens[1], files, path, n)
        if image in listed:
            raise FormatError(path, f"image {image.name} is already listed on line {listed[image]}", line=n,
                              field="image")
        listed[image] = n
        frames.append(PosedImage(image, T_world_cam, seq_key(tokens[0])))
    if not frames:
        raise FormatError(path, f"holds no poses (expected rows '{' '.join(COLUMNS)}')")
    return frames


def _seq_option(where: Path, seq) -> str:
    if isinstance(seq, numbers.Integral) and not isinstance(seq, bool):
        return str(int(seq))
    if isinstance(seq, str) and seq.strip():
        return seq_key(seq.strip())
    raise OptionError(f"{where}: option seq: expected a sequence id (an integer or a name), got {seq!r}")


class VaporSequence(PosedImageSequence):
    """A VaPoR folder (or its ``poses.txt``): every sequence in file order, or the one ``seq`` names.

    ``intrinsics``: the camera's calibration, which the format does not carry (needed to load frames).
    """

    format = "vapor"

    def __init__(self, path: str | Path, *, seq: int | str | None = None, rate_hz: float = 10.0,
                 intrinsics: Intrinsics | None = None,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0):
        path = Path(path)
        poses_path = path if path.is_file() else path / POSES_FILE
        root = poses_path.parent
        wanted = None if seq is None else _seq_option(path, seq)
        frames = read_poses_file(poses_path, root / IMAGE_DIR)
        counts: dict[str, int] = {}
        for f in frames:
            counts[f.segment] = counts.get(f.segment, 0) + 1
        if wanted is not None:
            if wanted not in counts:
                raise OptionError(f"{path}: option seq: no sequence {wanted!r} in {poses_path} "
                                  f"(it has: {', '.join(counts)})")
            frames = [f for f in frames if f.segment == wanted]
        self._root = root
        source = "given by the caller" if intrinsics is not None else (
            "none: the format carries no calibration; pass intrinsics= to load frames")
        super().__init__(frames, name=root.name if wanted is None else f"{root.name}/{wanted}",
                         format=self.format, intrinsics=intrinsics, rate_hz=rate_hz,
                         odometry_noise=odometry_noise, odometry_seed=odometry_seed,
                         info={"root": str(root), "seq": wanted or "all", "seqs_in_file": counts,
                               "intrinsics_source": source})

    @property
    def intrinsics(self) -> Intrinsics:
        if self._intrinsics is None:
            raise MissingDataError(f"{self._root}: VaPoR data carries no camera calibration "
                                   "(pass intrinsics={fx, fy, cx, cy, width, height})")
        return self._intrinsics
